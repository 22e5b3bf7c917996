//! Stage II checkpoints: one directory, built beside its target and renamed over it, holding
//! everything the policy needs besides the text encoder.
//!
//! ```text
//! checkpoint/
//!   config.toml                  the run's stage2.toml, paths resolved
//!   model.json                   the WamConfig (every expert's sizes, the attention pattern)
//!   model.safetensors            every expert's tensors, under `video.`, `motion.`, `action.`
//!   optimizer.{video,motion,action}.safetensors   each expert's AdamW state
//!   motion_normalizer.json       the Stage I checkpoint's motion normalizer
//!   actions.json                 action names, mean and std (the z-scoring)
//!   codec.safetensors            the video codec
//!   adapter/                     G_e
//!   state.json                   step, seed (what --resume needs)
//! ```

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_atomic::PartialDir;
use wbwam_engine::optim::AdamW;
use wbwam_engine::params::ParamStore;
use wbwam_models::wam::{WamConfig, WorldActionModel};
use wbwam_stage1::batch::Normalizer;
use wbwam_train::optimizer;
use wbwam_video::codec::PcaCodec;

use crate::config::Stage2Config;
use crate::{Result, Stage2Error};

/// The experts in checkpoint order, with their parameter prefixes.
pub const EXPERTS: [&str; 3] = ["video", "motion", "action"];

/// The z-scoring of the actions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionStats {
    /// The 34 names.
    pub names: Vec<String>,
    /// Mean per dimension.
    pub mean: Vec<f32>,
    /// Standard deviation per dimension.
    pub std: Vec<f32>,
}

/// Progress saved with a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimizer steps done.
    pub step: u64,
    /// The run's seed.
    pub seed: u64,
}

/// A loaded checkpoint.
pub struct Checkpoint {
    /// The run's config.
    pub config: Stage2Config,
    /// The joint model.
    pub model: WorldActionModel,
    /// Its parameters.
    pub store: ParamStore,
    /// The motion normalizer.
    pub normalizer: Normalizer,
    /// The action z-scoring.
    pub actions: ActionStats,
    /// The video codec.
    pub codec: PcaCodec,
    /// G_e.
    pub adapter: AdapterCheckpoint,
    /// Progress.
    pub state: TrainState,
}

fn cerr(path: &Path, message: impl Into<String>) -> Stage2Error {
    Stage2Error::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

/// What [`save`] writes.
pub struct Contents<'a> {
    /// The run's config.
    pub config: &'a Stage2Config,
    /// The joint model.
    pub model: &'a WorldActionModel,
    /// Its parameters.
    pub store: &'a ParamStore,
    /// One optimizer per expert, in [`EXPERTS`] order (the motion one absent without motion).
    pub optimizers: &'a [AdamW],
    /// The motion normalizer.
    pub normalizer: &'a Normalizer,
    /// The action z-scoring.
    pub actions: &'a ActionStats,
    /// The codec.
    pub codec: &'a PcaCodec,
    /// G_e.
    pub adapter: &'a AdapterCheckpoint,
    /// Progress.
    pub state: &'a TrainState,
}

fn json<T: Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(value).expect("serializes")
}

/// Writes a checkpoint to `dir` atomically.
pub fn save(dir: &Path, c: &Contents<'_>) -> Result<()> {
    let partial = PartialDir::create(dir).map_err(|e| cerr(dir, e.to_string()))?;
    let write = |name: &str, bytes: &[u8]| partial.write(name, bytes).map_err(|e| cerr(dir, e.to_string()));
    write("config.toml", toml::to_string_pretty(c.config).map_err(|e| cerr(dir, e.to_string()))?.as_bytes())?;
    write("model.json", &json(&c.model.config))?;
    let meta = HashMap::from([("format".to_string(), "wbwam-stage2".to_string()), ("step".to_string(), c.state.step.to_string())]);
    write("model.safetensors", &c.store.to_safetensors(Some(meta)))?;
    for (name, opt) in present_experts(c.model).iter().zip(c.optimizers) {
        write(&format!("optimizer.{name}.safetensors"), &optimizer::to_bytes(opt))?;
    }
    write("motion_normalizer.json", &json(c.normalizer))?;
    write("actions.json", &json(c.actions))?;
    write("codec.safetensors", &c.codec.to_bytes())?;
    write("state.json", &json(c.state))?;
    c.adapter.save(&partial.path().join("adapter"))?;
    partial.commit().map_err(|e| cerr(dir, e.to_string()))?;
    Ok(())
}

/// The experts a model has, in [`EXPERTS`] order.
pub fn present_experts(model: &WorldActionModel) -> Vec<&'static str> {
    EXPERTS.into_iter().filter(|e| *e != "motion" || model.motion.is_some()).collect()
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| Stage2Error::Io { path: path.to_path_buf(), source })?;
    serde_json::from_str(&text).map_err(|e| cerr(path, e.to_string()))
}

/// The run config saved in a checkpoint.
pub fn load_config(dir: &Path) -> Result<Stage2Config> {
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path).map_err(|source| Stage2Error::Io { path: path.clone(), source })?;
    toml::from_str(&text).map_err(|e| cerr(&path, e.to_string()))
}

/// Loads a checkpoint (without its optimizers: [`load_optimizers`]).
pub fn load(dir: &Path) -> Result<Checkpoint> {
    if !dir.join("model.safetensors").is_file() {
        return Err(cerr(dir, "no model.safetensors: not a Stage II checkpoint directory"));
    }
    let config = load_config(dir)?;
    let wam: WamConfig = read_json(&dir.join("model.json"))?;
    let mut store = ParamStore::new();
    let model = WorldActionModel::new(wam, &mut store)?;
    store.load(&dir.join("model.safetensors"))?;
    Ok(Checkpoint {
        config,
        model,
        store,
        normalizer: read_json(&dir.join("motion_normalizer.json"))?,
        actions: read_json(&dir.join("actions.json"))?,
        codec: PcaCodec::load(&dir.join("codec.safetensors"))?,
        adapter: AdapterCheckpoint::load(&dir.join("adapter"))?,
        state: read_json(&dir.join("state.json"))?,
    })
}

/// Each present expert's AdamW state, sized by its scalars.
pub fn load_optimizers(dir: &Path, model: &WorldActionModel, sizes: &[usize]) -> Result<Vec<AdamW>> {
    present_experts(model)
        .iter()
        .zip(sizes)
        .map(|(name, &n)| {
            let path = dir.join(format!("optimizer.{name}.safetensors"));
            optimizer::load(&path, n).map_err(|e| cerr(&e.path, e.message))
        })
        .collect()
}
