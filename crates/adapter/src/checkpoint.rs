//! Adapter checkpoints: one directory, replaced atomically.
//!
//! ```text
//! checkpoint/
//!   config.json        format, robot, joint_names (the input order G_e expects), the
//!                      AdapterConfig, the TrainConfig, steps trained, the pair store trained on
//!   model.safetensors  the three Linear layers (net.0, net.2, net.4: PyTorch nn.Sequential names)
//!   normalizer.json    the z-score statistics of input and output (see `normalize`)
//! ```

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wbwam_atomic::PartialDir;
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterConfig};
use wbwam_motion::skeleton::POSE_DIM;

use crate::normalize::Normalizer;
use crate::train_config::TrainConfig;
use crate::{io_err, AdapterError, Result};

/// The `format` string of `config.json`.
pub const CHECKPOINT_FORMAT: &str = "wbwam-adapter";
/// Version of the checkpoint layout; [`AdapterCheckpoint::load`] refuses any other.
pub const CHECKPOINT_VERSION: u32 = 1;
/// Files of a checkpoint directory.
const CONFIG_FILE: &str = "config.json";
const MODEL_FILE: &str = "model.safetensors";
const NORMALIZER_FILE: &str = "normalizer.json";

/// Contents of `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    /// [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// [`CHECKPOINT_VERSION`].
    pub format_version: u32,
    /// Robot name (from the pair store).
    pub robot: String,
    /// The joint order of the input, `d_in` names.
    pub joint_names: Vec<String>,
    /// Model sizes.
    pub model: AdapterConfig,
    /// How it was trained.
    pub train: TrainConfig,
    /// Optimizer steps done.
    pub step: u64,
    /// The pair store it was trained on.
    pub pairs: PathBuf,
}

/// A trained adapter: its config, parameters and normalization.
pub struct AdapterCheckpoint {
    /// `config.json`.
    pub config: CheckpointConfig,
    /// Layer handles.
    pub model: Adapter,
    /// Parameter values.
    pub store: ParamStore,
    /// Input and output normalization.
    pub normalizer: Normalizer,
}

fn ck_err(path: &Path, reason: impl Into<String>) -> AdapterError {
    AdapterError::Invalid { path: path.to_path_buf(), reason: reason.into() }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    serde_json::from_slice(&bytes).map_err(|source| AdapterError::Json { path: path.to_path_buf(), source })
}

impl AdapterCheckpoint {
    /// Writes the checkpoint to `dir` atomically: into the sibling `<name>.partial`, files fsynced,
    /// then renamed over `dir` (an existing checkpoint is moved aside first and deleted after).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let partial = PartialDir::create(dir)?;
        let write = |file: &str, bytes: &[u8]| partial.write(file, bytes);
        write(CONFIG_FILE, &serde_json::to_vec_pretty(&self.config).expect("config serializes"))?;
        let meta = HashMap::from([("format".to_string(), CHECKPOINT_FORMAT.to_string()), ("step".to_string(), self.config.step.to_string())]);
        write(MODEL_FILE, &self.store.to_safetensors(Some(meta)))?;
        write(NORMALIZER_FILE, &serde_json::to_vec_pretty(&self.normalizer).expect("normalizer serializes"))?;
        partial.commit()?;
        Ok(())
    }

    /// Loads a checkpoint directory written by [`Self::save`], checking that its files agree.
    pub fn load(dir: &Path) -> Result<AdapterCheckpoint> {
        let config_path = dir.join(CONFIG_FILE);
        if !config_path.is_file() {
            return Err(ck_err(dir, "no config.json: not an adapter checkpoint directory (train writes OUT/checkpoint)"));
        }
        let raw: serde_json::Value = read_json(&config_path)?;
        if raw.get("format").and_then(|v| v.as_str()) != Some(CHECKPOINT_FORMAT) {
            return Err(ck_err(&config_path, format!("format is not {CHECKPOINT_FORMAT:?}")));
        }
        let found = raw.get("format_version").and_then(|v| v.as_u64());
        if found != Some(CHECKPOINT_VERSION as u64) {
            return Err(AdapterError::UnsupportedVersion { path: config_path, found, expected: CHECKPOINT_VERSION });
        }
        let config: CheckpointConfig = serde_json::from_value(raw).map_err(|source| AdapterError::Json { path: config_path.clone(), source })?;
        let m = config.model;
        if config.joint_names.len() != m.d_in || m.d_out != POSE_DIM {
            return Err(ck_err(&config_path, format!("{} joint names for d_in {}, d_out {} (must be {POSE_DIM})", config.joint_names.len(), m.d_in, m.d_out)));
        }
        let normalizer_path = dir.join(NORMALIZER_FILE);
        let normalizer: Normalizer = read_json(&normalizer_path)?;
        let (i, o) = (&normalizer.input, &normalizer.output);
        if i.mean.len() != m.d_in || i.std.len() != m.d_in || o.mean.len() != m.d_out || o.std.len() != m.d_out {
            return Err(ck_err(&normalizer_path, format!("statistics of widths {}/{}, the model is {} -> {}", i.dim(), o.dim(), m.d_in, m.d_out)));
        }
        if i.std.iter().chain(&o.std).any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(ck_err(&normalizer_path, "a standard deviation is not finite and positive"));
        }
        let mut store = ParamStore::new();
        let model = Adapter::new(m, &mut store);
        store.load(&dir.join(MODEL_FILE))?;
        Ok(AdapterCheckpoint { config, model, store, normalizer })
    }
}
