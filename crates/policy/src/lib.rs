//! The policy protocol: observations in, action chunks out.
//!
//! - `Policy`: the trait an evaluator drives, for in-process policies and served ones alike;
//! - `StateHistory`: the last `HISTORY` (16) states of an episode, the motion history an `Observation` carries;
//! - `WebsocketPolicy`: a client of openpi-style policy servers (any language), speaking openpi's
//!   websocket + msgpack_numpy protocol as openpi_client does;
//! - `serve`: any `Policy` served with openpi's websocket protocol (the server side of `WebsocketPolicy`,
//!   and of openpi_client's `WebsocketClientPolicy`), with a health check on the same port;
//! - `wire` and `msgpack_numpy`: the messages and their encoding, usable on their own.

#![warn(missing_docs)]

mod error;
mod history;
pub mod msgpack_numpy;
pub mod server;
mod types;
mod websocket;
pub mod wire;

pub use error::PolicyError;
pub use history::{StateHistory, HISTORY};
pub use server::{serve, ServeOptions, Shutdown};
pub use types::{ActionChunk, Observation, Policy, PolicyMetadata, RgbImage};
pub use websocket::{ConnectOptions, WebsocketPolicy};
pub use wire::{keys, WireKeys};

/// The msgpack value type of the `msgpack_numpy` and `wire` functions.
pub use rmpv;
