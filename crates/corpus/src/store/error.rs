//! The store's error type: every variant names the file or value at fault.

use safetensors::tensor::SafeTensorError;
use std::path::{Path, PathBuf};
use wbwam_atomic::AtomicError;
use wbwam_motion::CANONICAL_FPS;

/// Errors of writing, reading and merging corpora. Every variant names the file or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file system operation failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Writing the corpus folder or a file in it atomically failed.
    #[error("I/O error on {0}")]
    Atomic(#[from] AtomicError),
    /// A JSON file did not parse or did not match the expected structure.
    #[error("bad JSON in {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// A line of `index.jsonl` did not parse.
    #[error("bad JSON in {path} line {line}: {source}")]
    JsonLine {
        /// The index file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// A shard is not a valid safetensors file (or could not be serialised).
    #[error("safetensors error on {path}: {source}")]
    SafeTensors {
        /// The shard.
        path: PathBuf,
        /// The safetensors crate's error.
        source: SafeTensorError,
    },
    /// The directory has no `meta/info.json`.
    #[error("{path} is not a corpus or an interrupted build: it has no meta/info.json")]
    NotACorpus {
        /// The directory.
        path: PathBuf,
    },
    /// `write_corpus` will not replace a directory that is neither empty nor a corpus.
    #[error("refusing to replace {path}: it exists, is not empty and has no meta/info.json")]
    RefuseOverwrite {
        /// The output directory.
        path: PathBuf,
    },
    /// The output path has no final component to name the temporary siblings after.
    #[error("bad output directory {path}: it must end in a directory name")]
    BadDir {
        /// The path given.
        path: PathBuf,
    },
    /// `meta/info.json` declares another format version.
    #[error("{path}: format_version {found:?}, this reader supports {expected}")]
    UnsupportedVersion {
        /// The info file.
        path: PathBuf,
        /// Version in the file (`None` if missing or not an integer).
        found: Option<u64>,
        /// [`FORMAT_VERSION`](super::FORMAT_VERSION).
        expected: u32,
    },
    /// A file parsed but disagrees with the layout or with another file.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong, with the values.
        reason: String,
    },
    /// A tensor's data is not 4-byte aligned in the map, so it cannot be viewed as f32.
    #[error("{path}: tensor {tensor} starts at byte {offset}, not 4-byte aligned")]
    Misaligned {
        /// The shard.
        path: PathBuf,
        /// Tensor name.
        tensor: String,
        /// Byte offset of its data in the file.
        offset: usize,
    },
    /// Shards are little-endian f32; zero-copy views need a little-endian target.
    #[error("the corpus reader needs a little-endian target")]
    BigEndian,
    /// A shard's bytes do not match the SHA-256 recorded in `meta/info.json`.
    #[error("{path}: sha256 {found}, info.json records {expected}")]
    Checksum {
        /// The shard.
        path: PathBuf,
        /// Digest of the file.
        found: String,
        /// Digest in info.json.
        expected: String,
    },
    /// A shard holds a NaN or an infinity (its checksum may well match: the digest says the file
    /// is the one written, not that what was written is a motion).
    #[error("{path}: tensor {tensor} row {row} column {column} holds {value}, not a finite number")]
    ShardNonFinite {
        /// The shard.
        path: PathBuf,
        /// `poses`, `root_orient` or `trans`.
        tensor: &'static str,
        /// Row (frame) within the shard.
        row: usize,
        /// Column within the row.
        column: usize,
        /// The value.
        value: f32,
    },
    /// Two records share an id.
    #[error("duplicate sequence id {id:?}")]
    DuplicateId {
        /// The id.
        id: String,
    },
    /// A record's arrays disagree in length.
    #[error("sequence {id:?}: {array} has {len} floats, expected {expected}")]
    BadShape {
        /// Sequence id.
        id: String,
        /// `poses`, `root_orient` or `trans`.
        array: &'static str,
        /// Its length.
        len: usize,
        /// The length it should have.
        expected: usize,
    },
    /// A record has no frames.
    #[error("sequence {id:?} has no frames")]
    EmptySequence {
        /// Sequence id.
        id: String,
    },
    /// A record is not at the canonical frame rate.
    #[error("sequence {id:?} is at {fps} fps, the corpus stores {CANONICAL_FPS} fps")]
    WrongFps {
        /// Sequence id.
        id: String,
        /// Its rate.
        fps: f64,
    },
    /// A record holds a NaN or infinity.
    #[error("sequence {id:?}: {array}[{index}] = {value} is not finite")]
    NonFinite {
        /// Sequence id.
        id: String,
        /// `poses`, `root_orient` or `trans`.
        array: &'static str,
        /// Flat index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A record's sampling weight is negative or not finite.
    #[error("sequence {id:?}: weight {weight} must be finite and >= 0")]
    BadWeight {
        /// Sequence id.
        id: String,
        /// The weight.
        weight: f64,
    },
    /// Write options out of range.
    #[error("bad write options: {reason}")]
    BadOptions {
        /// What is wrong, with the value.
        reason: String,
    },
    /// Parts given to `merge_corpora` cannot be merged.
    #[error("cannot merge {path}: {reason}")]
    Merge {
        /// The part at fault.
        path: PathBuf,
        /// Why, with the values.
        reason: String,
    },
}

/// Shorthand for an I/O error on `path`.
pub(super) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io { path: path.to_path_buf(), source }
}
