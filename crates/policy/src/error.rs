//! The one error type of the crate: every variant names what it is about (URL, key, dtype, shape, the
//! server's own message) so that an evaluator's log line says which server and which field went wrong.

use std::io;
use std::time::Duration;

/// Everything that can go wrong between an observation and an action chunk.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The URL is not a `ws://host:port` URL this client can use.
    #[error("policy server URL {url:?} is not usable: {reason} (expected ws://host:port)")]
    InvalidUrl {
        /// The URL as given.
        url: String,
        /// Why it is not usable.
        reason: String,
    },

    /// The TCP connection failed with an error that retrying would not fix (not "connection refused").
    #[error("could not connect to the policy server at {url}: {source}")]
    Connect {
        /// The server URL.
        url: String,
        /// The I/O error of the connection attempt.
        source: io::Error,
    },

    /// No server answered within the connect timeout (the last attempt's error is kept).
    #[error("no policy server answered at {url} within {timeout:?} (last error: {last_error})")]
    ConnectTimeout {
        /// The server URL.
        url: String,
        /// The connect timeout that ran out.
        timeout: Duration,
        /// The last connection attempt's error, as text.
        last_error: String,
    },

    /// The TCP connection opened but the websocket upgrade failed.
    #[error("websocket handshake with the policy server at {url} failed: {source}")]
    Handshake {
        /// The server URL.
        url: String,
        /// The websocket error of the failed upgrade.
        source: Box<tungstenite::Error>,
    },

    /// A socket-level failure after the handshake (reset, protocol violation, socket options).
    #[error("websocket error talking to the policy server at {url}: {source}")]
    Transport {
        /// The server URL.
        url: String,
        /// The websocket error.
        source: Box<tungstenite::Error>,
    },

    /// The server did not reply to a request within the reply timeout.
    #[error("the policy server at {url} sent no reply within {timeout:?}")]
    ReplyTimeout {
        /// The server URL.
        url: String,
        /// The reply timeout that ran out.
        timeout: Duration,
    },

    /// The server sent a text message: in the openpi protocol that is the traceback of a server-side error.
    #[error("the policy server at {url} reported an error:\n{message}")]
    Server {
        /// The server URL.
        url: String,
        /// The server's text message (its traceback).
        message: String,
    },

    /// An in-process policy could not answer an observation.
    #[error("policy {policy}: {message}")]
    Local {
        /// The policy's name.
        policy: String,
        /// What went wrong.
        message: String,
    },

    /// The server closed the connection (its close code and reason, when it gave them).
    #[error("the policy server at {url} closed the connection: {reason}")]
    Closed {
        /// The server URL.
        url: String,
        /// The close code and reason, or why the connection is known to be closed.
        reason: String,
    },

    /// The server sent a message nobody asked for, or of a kind the protocol does not use.
    #[error("the policy server at {url} broke the protocol: {detail}")]
    Protocol {
        /// The server URL.
        url: String,
        /// What the server sent that the protocol does not allow.
        detail: String,
    },

    /// An earlier error left the connection unusable; `WebsocketPolicy::connect` makes a new one.
    #[error("the connection to the policy server at {url} was dropped after an earlier error")]
    Disconnected {
        /// The server URL.
        url: String,
    },

    /// After reconnecting to a server that had closed an idle connection, its metadata differed: it is
    /// not the same policy any more.
    #[error("the policy server at {url} came back with different metadata: was {before}, now {after}")]
    MetadataChanged {
        /// The server URL.
        url: String,
        /// The metadata of the first connection, as JSON text.
        before: String,
        /// The metadata after reconnecting, as JSON text.
        after: String,
    },

    /// The bytes are not one complete msgpack value.
    #[error("malformed msgpack: {detail}")]
    Msgpack {
        /// What the msgpack decoder reported.
        detail: String,
    },

    /// A message that must be a msgpack map (the reply, the metadata) is something else.
    #[error("the {what} is not a msgpack map but {found}")]
    NotAMap {
        /// Which message it is, e.g. "reply" or "metadata".
        what: &'static str,
        /// A short description of the value found instead.
        found: String,
    },

    /// A required key is missing from a map.
    #[error("missing key {key:?} (keys present: {present:?})")]
    MissingKey {
        /// The key that is missing.
        key: String,
        /// The keys the map does hold.
        present: Vec<String>,
    },

    /// A value that must be a msgpack_numpy ndarray is something else.
    #[error("{key}: expected a msgpack_numpy ndarray (a map marked __ndarray__), found {found}")]
    NotAnArray {
        /// The key of the value.
        key: String,
        /// A short description of the value found instead.
        found: String,
    },

    /// A map marked `__ndarray__` / `__npgeneric__` lacks a field or holds a field of the wrong type.
    #[error("{key}: malformed msgpack_numpy value: {detail}")]
    MalformedArray {
        /// The key of the value.
        key: String,
        /// Which field is missing or of the wrong type.
        detail: String,
    },

    /// An ndarray whose bytes do not match its dtype and shape, or whose dtype string is not numpy's.
    #[error("invalid ndarray (dtype {dtype:?}, shape {shape:?}, {bytes} bytes): {reason}")]
    InvalidArray {
        /// The dtype string as sent, e.g. "<f4".
        dtype: String,
        /// The shape as sent.
        shape: Vec<usize>,
        /// The length of the data, in bytes.
        bytes: usize,
        /// What does not match.
        reason: String,
    },

    /// Actions must be floating point; integer (or other) dtypes are refused rather than converted.
    #[error("{key}: dtype {dtype:?} is not accepted for actions (accepted: float32 or float64, either byte order)")]
    ActionDtype {
        /// The key of the actions array.
        key: String,
        /// The dtype string as sent, e.g. "<i4".
        dtype: String,
    },

    /// Actions must be a non-empty (horizon, dim) array.
    #[error("{key}: shape {shape:?}, expected (horizon >= 1, dim >= 1)")]
    ActionShape {
        /// The key of the actions array.
        key: String,
        /// The shape as sent.
        shape: Vec<usize>,
    },

    /// An image whose byte count is not width * height * 3.
    #[error("RGB image {width}x{height} holds {len} bytes, expected {width} * {height} * 3")]
    ImageSize {
        /// The image width, in pixels.
        width: usize,
        /// The image height, in pixels.
        height: usize,
        /// The length of the pixel data, in bytes.
        len: usize,
    },

    /// A motion history that is not `HISTORY` rows of the state's length.
    #[error("state history is {found}, expected ({}, {}): HISTORY rows of the state's {} values", expected[0], expected[1], expected[1])]
    HistoryShape {
        /// What it is instead, e.g. "16 rows of lengths [36, 36, 35, ...]" or "shape [8, 36]".
        found: String,
        /// (HISTORY, state length).
        expected: [usize; 2],
    },

    /// A state, history or action value that is NaN or infinite (or a float64 beyond the f32 range):
    /// no policy input or output holds one.
    #[error("{key}: element {index} is {value}, not a finite float32")]
    NonFinite {
        /// The key of the array.
        key: String,
        /// The element's index in C order.
        index: usize,
        /// The value, as decoded (float64 as sent).
        value: f64,
    },

    /// An observation field (on the server side of the wire) of the wrong dtype, shape or kind.
    #[error("{key}: {reason}")]
    ObservationField {
        /// The key of the field.
        key: String,
        /// What is wrong with it.
        reason: String,
    },

    /// An action chunk that is empty or whose value count is not horizon * dim.
    #[error("action chunk ({horizon}, {dim}) must have horizon, dim >= 1 and horizon * dim values, got {len}")]
    ChunkSize {
        /// The number of actions (time steps) in the chunk.
        horizon: usize,
        /// The number of values per action.
        dim: usize,
        /// The number of values given.
        len: usize,
    },

    /// A metadata value that has no JSON form (a msgpack extension type).
    #[error("{key}: msgpack extension type {ext_type} has no JSON form")]
    UnsupportedMetadata {
        /// The dotted path of the metadata value, e.g. "metadata.t".
        key: String,
        /// The msgpack extension type code.
        ext_type: i8,
    },
}
