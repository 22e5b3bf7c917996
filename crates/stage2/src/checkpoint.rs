//! Stage II checkpoints: one directory, built beside its target and renamed over it, holding
//! everything the policy needs besides the text encoder.
//!
//! ```text
//! checkpoint/
//!   config.toml                  the run's stage2.toml, paths resolved
//!   model.json                   the WamConfig (every expert's sizes, the attention pattern)
//!   model.safetensors            every expert's tensors, under `video.`, `motion.`, `action.`
//!                                (the FastWAM-like model: `video.`, `action.`, `state_token.`)
//!   optimizer.{PART}.safetensors each part's AdamW state (`WorldActionModel::parts`)
//!   motion_normalizer.json       the Stage I checkpoint's motion normalizer
//!   actions.json                 action names, mean and std (the z-scoring)
//!   joints.json                  the joint positions' names, mean and std (a model with a state token)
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
use crate::data::ColumnStats;
use crate::{Result, Stage2Error};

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
    pub actions: ColumnStats,
    /// The joint positions' z-scoring, if the model has a state token.
    pub joints: Option<ColumnStats>,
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
    /// One optimizer per part of the model, in [`WorldActionModel::parts`] order.
    pub optimizers: &'a [AdamW],
    /// The motion normalizer.
    pub normalizer: &'a Normalizer,
    /// The action z-scoring.
    pub actions: &'a ColumnStats,
    /// The joint positions' z-scoring (a model with a state token).
    pub joints: Option<&'a ColumnStats>,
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
    for ((name, _), opt) in c.model.parts().iter().zip(c.optimizers) {
        write(&format!("optimizer.{name}.safetensors"), &optimizer::to_bytes(opt))?;
    }
    write("motion_normalizer.json", &json(c.normalizer))?;
    write("actions.json", &json(c.actions))?;
    if let Some(joints) = c.joints {
        write("joints.json", &json(joints))?;
    }
    write("codec.safetensors", &c.codec.to_bytes())?;
    write("state.json", &json(c.state))?;
    c.adapter.save(&partial.path().join("adapter"))?;
    partial.commit().map_err(|e| cerr(dir, e.to_string()))?;
    Ok(())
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
    let joints: Option<ColumnStats> = model.state_token.as_ref().map(|_| read_json(&dir.join("joints.json"))).transpose()?;
    if let (Some(j), Some(s)) = (&joints, &model.config.state_token) {
        if j.mean.len() != s.state_dim || j.std.len() != s.state_dim {
            return Err(cerr(&dir.join("joints.json"), format!("{} means and {} stds for the state token's {} joints", j.mean.len(), j.std.len(), s.state_dim)));
        }
    }
    Ok(Checkpoint {
        config,
        model,
        store,
        normalizer: read_json(&dir.join("motion_normalizer.json"))?,
        actions: read_json(&dir.join("actions.json"))?,
        joints,
        codec: PcaCodec::load(&dir.join("codec.safetensors"))?,
        adapter: AdapterCheckpoint::load(&dir.join("adapter"))?,
        state: read_json(&dir.join("state.json"))?,
    })
}

/// Each part's AdamW state, sized by its scalars.
pub fn load_optimizers(dir: &Path, model: &WorldActionModel, sizes: &[usize]) -> Result<Vec<AdamW>> {
    model
        .parts()
        .iter()
        .zip(sizes)
        .map(|((name, _), &n)| {
            let path = dir.join(format!("optimizer.{name}.safetensors"));
            optimizer::load(&path, n).map_err(|e| cerr(&e.path, e.message))
        })
        .collect()
}
