//! The motion corpus: quality filters, versioned memory-mapped shards, normalization statistics,
//! the held-out split, nested scale subsets and the window sampler. Humanoid joint-state sources
//! enter through a per-robot adapter supplied by the caller ([`humanoid`]).

pub mod bench;
pub mod build;
pub mod config;
pub mod filters;
pub mod humanoid;
pub mod report;
pub mod sampler;
pub mod split;
pub mod stats;
pub mod store;
