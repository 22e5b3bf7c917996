//! wbwam-models: the models of WholeBodyWAM, built on `wbwam-engine`.
//!
//! - [`adapter`]: the per-robot adapter G_e (robot joint state -> 63-D), a three-layer MLP.
//! - [`dit`]: the Wan2.2-style DiT block (modulated self-attention, cross-attention to text,
//!   modulated FFN), forward and backward, shared by every expert.
//! - [`motion_expert`]: Stage I, the language-conditioned Motion Expert.
//! - [`flow`]: flow matching (the time convention lives there, once).
//! - [`bench`]: train-step and sampling benchmarks on the PyTorch reference's protocol.
//! - [`init`]: seeded initialization matching PyTorch's defaults.

pub mod action_expert;
pub mod adapter;
pub mod bench;
pub mod conditioning;
pub mod dit;
pub mod flow;
pub mod init;
pub mod mot;
pub mod motion_expert;
pub mod video_expert;
pub mod wam;

/// Errors of the models crate.
#[derive(Debug, thiserror::Error)]
pub enum ModelsError {
    /// A model preset name that is not one of [`motion_expert::PRESETS`].
    #[error("unknown model preset {name:?} (known: {})", motion_expert::PRESETS.join(", "))]
    UnknownPreset {
        /// The name given.
        name: String,
    },
    /// A configuration value that cannot work, by its field.
    #[error("{field}: {message}")]
    Config {
        /// The field, as `expert.name`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// bf16 inference asked for where it cannot run.
    #[error(transparent)]
    Bf16(#[from] wbwam_engine::bf16::Bf16Error),
}
