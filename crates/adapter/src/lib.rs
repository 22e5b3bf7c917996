//! wbwam-adapter: the per-robot adapter G_e, which maps one robot joint-state frame
//! (`d_e` joint angles, radians, the robot's model order) to one frame of the unified 63-D
//! motion space (21 canonical SMPL-X body joints, local axis-angle, root-free).
//!
//! - [`make`]: pairs made by retargeting a corpus's human sequences onto the robot.
//! - [`pairs`]: the on-disk store of (joint state, 63-D) pairs, a corpus plus aligned `dof` shards.
//! - [`joints`]: which canonical joints a robot cannot express, and the body-part groups.
//! - [`normalize`]: z-score statistics of input and output, one owner of both directions.
//! - [`train_config`]: the training settings, stored in checkpoints.
//! - [`train`]: AdamW on normalized MSE, held-out checks, `metrics.jsonl`.
//! - [`checkpoint`]: the checkpoint directory (config, weights, normalization), written atomically.
//! - [`apply`]: a loaded checkpoint applied to a `(T, d_e)` array, with input reordering.
//! - [`eval`]: geodesic MPJRE on held-out pairs beside the mean-pose and nearest-neighbour baselines.
//! - [`robot_motion`]: a checkpoint on robot motion files: the corpus's adapter, canonical motion
//!   with its root, the external check against human capture.
//!
//! The model itself (`Linear(d_e,128) - ReLU - Linear(128,128) - ReLU - Linear(128,63)`) is
//! `wbwam_models::adapter`.

pub mod apply;
pub mod checkpoint;
pub mod eval;
pub mod joints;
pub mod make;
pub mod normalize;
pub mod pairs;
pub mod robot_motion;
pub mod train;
pub mod train_config;

use std::path::PathBuf;

/// Errors of the adapter crate; each names the file, sequence or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum AdapterError {
    /// A file system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// File or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// An atomic write (of a pair store or a checkpoint) failed.
    #[error("{0}")]
    Atomic(#[from] wbwam_atomic::AtomicError),
    /// A JSON file did not parse or did not match its structure.
    #[error("{path}: bad JSON: {source}")]
    Json {
        /// File.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// The 63-D side (a corpus) could not be written or read.
    #[error(transparent)]
    Corpus(#[from] wbwam_corpus::store::StoreError),
    /// Model parameters could not be read or written.
    #[error(transparent)]
    Params(#[from] wbwam_engine::params::ParamError),
    /// A directory is not a pair store (no `pairs.json`: not one, or an interrupted write).
    #[error("{path} is not a pair store or an interrupted write: it has no pairs.json")]
    NotPairs {
        /// Directory.
        path: PathBuf,
    },
    /// `pairs.json` or a checkpoint's `config.json` declares another format version.
    #[error("{path}: format_version {found:?}, this reader supports {expected}")]
    UnsupportedVersion {
        /// File.
        path: PathBuf,
        /// Version in the file (`None` if missing or not an integer).
        found: Option<u64>,
        /// The supported version.
        expected: u32,
    },
    /// A file parsed but disagrees with the layout or with another file.
    #[error("{path}: {reason}")]
    Invalid {
        /// File at fault.
        path: PathBuf,
        /// What is wrong, with the values.
        reason: String,
    },
    /// `write_pairs` will not replace a directory that is neither empty nor a pair store.
    #[error("refusing to replace {path}: it exists, is not empty and has no pairs.json")]
    RefuseOverwrite {
        /// Output directory.
        path: PathBuf,
    },
    /// The joint names given to `write_pairs` are unusable.
    #[error("bad robot joint names: {reason}")]
    BadJointNames {
        /// What is wrong.
        reason: String,
    },
    /// A pair sequence given to `write_pairs` is inconsistent.
    #[error("pair sequence {id:?}: {reason}")]
    BadSequence {
        /// Sequence id.
        id: String,
        /// What is wrong, with the values.
        reason: String,
    },
    /// A split side the operation needs holds no frames.
    #[error("{path}: the {side} split has no frames ({hint})")]
    EmptySplit {
        /// Pair store.
        path: PathBuf,
        /// `train` or `heldout`.
        side: &'static str,
        /// What to do about it.
        hint: String,
    },
    /// Pairs and checkpoint (or command line) name different robots.
    #[error("robot mismatch: {expected:?} expected, {found:?} found in {path}")]
    RobotMismatch {
        /// The robot asked for.
        expected: String,
        /// The robot in the file.
        found: String,
        /// File.
        path: PathBuf,
    },
    /// An input joint-state array lacks joints the checkpoint needs.
    #[error("the input has no joint(s) {missing:?}; the adapter expects {expected:?}")]
    MissingJoints {
        /// Names the input lacks.
        missing: Vec<String>,
        /// The checkpoint's joint order.
        expected: Vec<String>,
    },
    /// An input array has the wrong shape or non-finite values.
    #[error("bad input: {reason}")]
    BadInput {
        /// What is wrong, with the values.
        reason: String,
    },
    /// Training options out of range.
    #[error("bad training options: {reason}")]
    BadOptions {
        /// What is wrong, with the value.
        reason: String,
    },
    /// Training diverged.
    #[error("loss is not finite at step {step}")]
    NonFinite {
        /// Step.
        step: u64,
    },
    /// `metrics.jsonl` could not be written.
    #[error(transparent)]
    Metrics(#[from] wbwam_train::MetricsError),
    /// A robot motion file could not be read, or a human one retargeted.
    #[error(transparent)]
    Pipeline(#[from] wbwam_robot::pipeline::PipelineError),
}

/// `Result` with [`AdapterError`].
pub type Result<T> = std::result::Result<T, AdapterError>;

/// An I/O error on `path`, for `map_err`.
pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> AdapterError {
    let path = path.into();
    move |source| AdapterError::Io { path, source }
}
