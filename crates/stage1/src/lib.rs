//! wbwam-stage1: Stage I of WholeBodyWAM, the Motion Expert pretrained on a motion corpus.
//!
//! - [`config`]: the `stage1.toml` file (model preset and overrides, data, optimization).
//! - [`batch`]: normalization and the training/evaluation batches (windows + text tokens).
//! - [`checkpoint`]: checkpoint directories, written atomically.
//! - [`train`]: the pretraining loop, resumable exactly.
//! - [`curve`]: the learning curve of a run's `metrics.jsonl`, as a PNG.
//! - [`eval`]: MPJRE on the held-out split against Static and constant velocity.
//! - [`study`]: the scaling study over nested subsets.

pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod curve;
pub mod eval;
pub mod study;
pub mod train;

use std::path::PathBuf;

/// Errors of Stage I.
#[derive(Debug, thiserror::Error)]
pub enum Stage1Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The config file is not valid.
    #[error("{path}: {message}")]
    Config {
        /// File.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The `[model]` section does not make a model config.
    #[error("{path}: {source}")]
    Model {
        /// The config file (or `[model]` for a config built in memory).
        path: PathBuf,
        /// What is wrong.
        source: crate::config::ModelConfigError,
    },
    /// The corpus could not be opened.
    #[error("corpus: {0}")]
    Corpus(#[from] wbwam_corpus::store::StoreError),
    /// bf16 inference asked for where it cannot run.
    #[error(transparent)]
    Bf16(#[from] wbwam_engine::bf16::Bf16Error),
    /// The corpus could not be sampled.
    #[error("corpus: {0}")]
    Sampler(#[from] wbwam_corpus::sampler::SamplerError),
    /// The training subset holds no sequence.
    #[error("corpus: {dir}: subset {subset} % is empty (subsets: {subsets:?})")]
    EmptySubset {
        /// The corpus.
        dir: PathBuf,
        /// The subset asked for.
        subset: u32,
        /// The subsets the corpus was built with.
        subsets: Vec<u32>,
    },
    /// The text embeddings could not be opened.
    #[error("text embeddings: {0}\n  (run `wbwam text embed --corpus DIR` first)")]
    Text(#[from] wbwam_text::TextError),
    /// A text of the corpus has no row in the cache.
    #[error("text embeddings: {cache}: {what}\n  (run `wbwam text embed --corpus DIR` first)")]
    TextMissing {
        /// The cache folder.
        cache: PathBuf,
        /// Which text, of which sequence.
        what: String,
    },
    /// The encoder's token width is not the model's.
    #[error("text embeddings: encoder {encoder} gives {dim}-d tokens, the model expects text_dim = {expected}")]
    TextDim {
        /// The encoder.
        encoder: String,
        /// Its token width.
        dim: usize,
        /// The model's `text_dim`.
        expected: usize,
    },
    /// A picture could not be drawn or written.
    #[error(transparent)]
    Picture(#[from] wbwam_viz::VizError),
    /// `metrics.jsonl` could not be written.
    #[error(transparent)]
    Metrics(#[from] wbwam_train::MetricsError),
    /// A result could not be written atomically.
    #[error(transparent)]
    Write(#[from] wbwam_atomic::AtomicError),
    /// Parameters could not be read or written.
    #[error(transparent)]
    Params(#[from] wbwam_engine::params::ParamError),
    /// A checkpoint is incomplete or does not fit.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// Directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Training diverged.
    #[error("loss is not finite at step {step}")]
    NonFinite {
        /// Step.
        step: u64,
    },
}

/// `Result` with [`Stage1Error`].
pub type Result<T> = std::result::Result<T, Stage1Error>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Stage1Error {
    let path = path.into();
    move |source| Stage1Error::Io { path, source }
}
