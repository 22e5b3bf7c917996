//! wbwam-stage2: Stage II of WholeBodyWAM. The Video, Motion and Action experts
//! ([`wbwam_models::wam`]) post-trained on the simulated demonstrations, scored offline on
//! held-out episodes, and served as a closed-loop policy.
//!
//! - [`config`]: the `stage2.toml` file (data, model variant, optimization).
//! - [`data`]: the demonstrations: states, G_e motion, z-scored actions, instructions, latents.
//! - [`batch`]: a training batch: the three streams' clean targets, noise, flow times and masks.
//! - [`eval`]: offline metrics: every stream sampled, actions, motion MPJRE, latent PSNR.
//! - [`train`]: the post-training loop on [`wbwam_train`], exactly resumable.
//! - [`checkpoint`]: checkpoint directories, written atomically.
//! - [`policy`]: a checkpoint as a closed-loop [`wbwam_policy::Policy`] (V0 once, 4 Euler steps).

pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod eval;
pub mod policy;
pub mod train;

use std::path::PathBuf;

/// Errors of Stage II.
#[derive(Debug, thiserror::Error)]
pub enum Stage2Error {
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
    /// A demonstration dataset cannot be used.
    #[error("{path}: {message}")]
    Data {
        /// The file or dataset.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A checkpoint cannot be read.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The checkpoint directory or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The joint model cannot be built.
    #[error("model: {0}")]
    Model(#[from] wbwam_models::ModelsError),
    /// The LeRobot dataset could not be read.
    #[error(transparent)]
    Lerobot(#[from] wbwam_lerobot::LerobotReadError),
    /// The video codec failed.
    #[error(transparent)]
    Codec(#[from] wbwam_video::codec::CodecError),
    /// The text encoder failed.
    #[error(transparent)]
    Text(#[from] wbwam_text::TextError),
    /// A parameter file failed.
    #[error(transparent)]
    Params(#[from] wbwam_engine::params::ParamError),
    /// The metrics log failed.
    #[error(transparent)]
    Metrics(#[from] wbwam_train::MetricsError),
    /// The Stage I checkpoint failed.
    #[error("stage I: {0}")]
    Stage1(#[from] wbwam_stage1::Stage1Error),
    /// The adapter checkpoint failed.
    #[error("G_e: {0}")]
    Adapter(#[from] wbwam_adapter::AdapterError),
    /// The loss stopped being finite.
    #[error("step {step}: the loss is not finite")]
    NonFinite {
        /// The step.
        step: u64,
    },
}

/// Result of Stage II.
pub type Result<T, E = Stage2Error> = std::result::Result<T, E>;
