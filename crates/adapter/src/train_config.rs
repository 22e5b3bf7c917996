//! Training settings: what a run of [`crate::train::train`] is configured with, stored in the
//! checkpoint's `config.json`.

use serde::{Deserialize, Serialize};

use crate::{AdapterError, Result};

/// Optimization settings (stored in the checkpoint's `config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Optimizer steps.
    pub steps: u64,
    /// Frames per step.
    pub batch: usize,
    /// Peak learning rate; cosine decay to 0 over `steps`, no warmup.
    pub lr: f32,
    /// AdamW decoupled weight decay (PyTorch's default 0.01).
    pub weight_decay: f32,
    /// Global gradient-norm clip.
    pub clip: f32,
    /// Seed of the initialization and of every batch draw.
    pub seed: u64,
    /// Steps between held-out checks (0: only at the end).
    pub eval_every: u64,
    /// Held-out frames of each check, spread evenly over the held-out side.
    pub eval_frames: usize,
}

impl Default for TrainConfig {
    /// lr 1e-3, 3000 steps of 256 frames, AdamW betas (0.9, 0.999), clip 1, checks every 250 steps
    /// on 8192 held-out frames.
    fn default() -> TrainConfig {
        TrainConfig { steps: 3000, batch: 256, lr: 1e-3, weight_decay: 0.01, clip: 1.0, seed: 0, eval_every: 250, eval_frames: 8192 }
    }
}

impl TrainConfig {
    /// Checks that every setting is in range.
    pub(crate) fn validate(&self) -> Result<()> {
        let bad = |reason: String| Err(AdapterError::BadOptions { reason });
        if self.steps == 0 || self.batch == 0 || self.eval_frames == 0 {
            return bad(format!("steps {}, batch {}, eval_frames {} must all be > 0", self.steps, self.batch, self.eval_frames));
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.clip.is_finite() && self.clip > 0.0) {
            return bad(format!("lr {} and clip {} must be finite and > 0", self.lr, self.clip));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad(format!("weight_decay {} must be finite and >= 0", self.weight_decay));
        }
        Ok(())
    }
}
