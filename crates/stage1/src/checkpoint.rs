//! Checkpoints: one directory per checkpoint, replaced atomically.
//!
//! ```text
//! checkpoint/
//!   config.toml            the run's stage1.toml, paths resolved
//!   model.json             the MotionExpertConfig
//!   model.safetensors      parameters, under the PyTorch reference's names
//!   optimizer.safetensors  AdamW moments `m` and `v` (flat, parameter order)
//!   normalizer.json        the corpus's mean/std used to normalize
//!   state.json             step, seed, windows drawn, AdamW step (what --resume needs)
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wbwam_engine::optim::AdamW;
use wbwam_atomic::PartialDir;
use wbwam_engine::params::ParamStore;
use wbwam_train::optimizer;
use wbwam_models::motion_expert::{MotionExpert, MotionExpertConfig};

use crate::batch::Normalizer;
use crate::config::Stage1Config;
use crate::{io_err, Result, Stage1Error};

/// Progress saved with a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimizer steps done.
    pub step: u64,
    /// The run's seed.
    pub seed: u64,
    /// Windows drawn from the sampler so far (replayed on resume).
    pub windows_drawn: u64,
    /// Encoder of the text embeddings.
    pub encoder: String,
    /// Corpus directory trained on.
    pub corpus: PathBuf,
}

/// A loaded checkpoint.
pub struct Checkpoint {
    /// The run's config.
    pub config: Stage1Config,
    /// The model's config.
    pub model_config: MotionExpertConfig,
    /// Parameter handles.
    pub model: MotionExpert,
    /// Parameter values.
    pub store: ParamStore,
    /// Normalization of the poses.
    pub normalizer: Normalizer,
    /// Progress.
    pub state: TrainState,
}

fn cerr(path: &Path, message: impl Into<String>) -> Stage1Error {
    Stage1Error::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

/// Writes a checkpoint to `dir` atomically (built as `dir.partial`, then renamed over `dir`).
pub fn save(dir: &Path, config: &Stage1Config, model: &MotionExpert, store: &ParamStore, opt: &AdamW, normalizer: &Normalizer, state: &TrainState) -> Result<()> {
    let partial = PartialDir::create(dir)?;
    partial.write("config.toml", toml::to_string_pretty(config).map_err(|e| cerr(dir, e.to_string()))?.as_bytes())?;
    partial.write("model.json", serde_json::to_string_pretty(&model.config).expect("config serializes").as_bytes())?;
    let meta = HashMap::from([("format".to_string(), "wbwam-motion-expert".to_string()), ("step".to_string(), state.step.to_string())]);
    partial.write("model.safetensors", &store.to_safetensors(Some(meta)))?;
    partial.write(optimizer::FILE, &optimizer::to_bytes(opt))?;
    partial.write("normalizer.json", serde_json::to_string_pretty(normalizer).expect("serializes").as_bytes())?;
    partial.write("state.json", serde_json::to_string_pretty(state).expect("serializes").as_bytes())?;
    partial.commit()?;
    Ok(())
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| cerr(path, e.to_string()))
}

/// Loads a checkpoint's model, normalizer and state.
pub fn load(dir: &Path) -> Result<Checkpoint> {
    if !dir.join("model.safetensors").is_file() {
        return Err(cerr(dir, "no model.safetensors: not a wbwam checkpoint directory"));
    }
    let config_path = dir.join("config.toml");
    let config: Stage1Config = toml::from_str(&std::fs::read_to_string(&config_path).map_err(io_err(&config_path))?).map_err(|e| cerr(&config_path, e.to_string()))?;
    let model_config: MotionExpertConfig = read_json(&dir.join("model.json"))?;
    let mut store = ParamStore::new();
    let model = MotionExpert::new(model_config.clone(), &mut store);
    store.load(&dir.join("model.safetensors"))?;
    let normalizer = read_json(&dir.join("normalizer.json"))?;
    let state = read_json(&dir.join("state.json"))?;
    Ok(Checkpoint { config, model_config, model, store, normalizer, state })
}

/// Loads the AdamW moments saved beside a checkpoint's model.
pub fn load_optimizer(dir: &Path, n: usize) -> Result<AdamW> {
    optimizer::load(&dir.join(optimizer::FILE), n).map_err(|e| cerr(&e.path, e.message))
}

/// The default checkpoint directory of a run.
pub fn dir_of(out: &Path) -> PathBuf {
    out.join("checkpoint")
}
