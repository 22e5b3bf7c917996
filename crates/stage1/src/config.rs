//! `stage1.toml`: which model, which data, how to optimize.
//!
//! ```toml
//! [model]
//! preset = "small"        # tiny | small | paper | reference-train | reference-infer
//! depth = 6               # any MotionExpertConfig field overrides the preset
//!
//! [data]
//! corpus = "corpus/"      # built by `wbwam corpus build`, embedded by `wbwam text embed`
//! subset = 100            # percent of the training hours (the corpus's nested subsets)
//!
//! [train]
//! steps = 4000
//! batch = 64
//! lr = 3e-4
//! ```
//!
//! Relative paths are resolved against the config file's folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wbwam_models::motion_expert::MotionExpertConfig;

use crate::batch::FutureTarget;
use crate::{Result, Stage1Error};

/// The model section: a preset and field overrides.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ModelSection {
    /// Preset name.
    pub preset: String,
    /// Overrides of [`MotionExpertConfig`] fields.
    #[serde(flatten)]
    pub overrides: toml::Table,
}

/// The data section.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// Corpus directory.
    pub corpus: PathBuf,
    /// Percent of training hours: one of the corpus's nested subsets.
    #[serde(default = "default_subset")]
    pub subset: u32,
    /// Text encoder whose cached embeddings condition the model.
    #[serde(default = "default_encoder")]
    pub encoder: String,
    /// What the model predicts for the future: `delta` (from the last history frame) or `absolute`.
    #[serde(default = "default_target")]
    pub future: FutureTarget,
    /// Left-right mirroring as an augmentation: each training window is mirrored with
    /// probability 1/2 ([`wbwam_motion::mirror`]) and conditioned on its text's mirror image;
    /// the normalization is made symmetric to match. Held-out windows are never mirrored.
    #[serde(default)]
    pub mirror: bool,
}

fn default_target() -> FutureTarget {
    FutureTarget::Delta
}

fn default_subset() -> u32 {
    100
}

fn default_encoder() -> String {
    wbwam_text::fetch::MINILM_DIR.to_string()
}

/// The optimization section; every field has the issue's default.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSection {
    /// Optimizer steps.
    pub steps: u64,
    /// Windows per step.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f32,
    /// Fraction of the steps spent in linear warmup.
    pub warmup: f64,
    /// Cosine period in steps after warmup (0: one cosine over the remaining steps).
    pub restart_period: u64,
    /// Floor of the cosine as a fraction of `lr`.
    pub min_lr_ratio: f32,
    /// AdamW betas.
    pub betas: [f32; 2],
    /// AdamW decoupled weight decay.
    pub weight_decay: f32,
    /// Global gradient-norm clip.
    pub clip: f32,
    /// Timestep shift k of the flow (1 = uniform s).
    pub time_shift: f32,
    /// Seed of initialization, sampling and noise.
    pub seed: u64,
    /// Held-out evaluation every this many steps (0: never).
    pub eval_every: u64,
    /// Held-out windows scored at each periodic evaluation.
    pub eval_windows: usize,
    /// Checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Output directory (checkpoint, metrics.jsonl).
    pub out: PathBuf,
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            steps: 2000,
            batch: 64,
            lr: 3e-4,
            warmup: 0.05,
            restart_period: 0,
            min_lr_ratio: 0.05,
            betas: [0.9, 0.95],
            weight_decay: 0.02,
            clip: 1.0,
            time_shift: 1.0,
            seed: 0,
            eval_every: 500,
            eval_windows: 256,
            checkpoint_every: 1000,
            out: PathBuf::from("runs/stage1"),
        }
    }
}

/// The whole file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Stage1Config {
    /// Model.
    pub model: ModelSection,
    /// Data.
    pub data: DataSection,
    /// Optimization.
    #[serde(default)]
    pub train: TrainSection,
}

impl Stage1Config {
    /// Reads and validates a config; relative paths become relative to its folder.
    pub fn load(path: &Path) -> Result<Stage1Config> {
        let text = std::fs::read_to_string(path).map_err(crate::io_err(path))?;
        let mut c = Self::parse(&text, path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut c.data.corpus, &mut c.train.out] {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        Ok(c)
    }

    /// Parses TOML text (`path` only names the source in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Stage1Config> {
        let err = |message: String| Stage1Error::Config { path: path.to_path_buf(), message };
        let c: Stage1Config = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        c.model_config().map_err(|source| Stage1Error::Model { path: path.to_path_buf(), source })?;
        if c.train.batch == 0 || c.train.steps == 0 {
            return Err(err("train.batch and train.steps must be positive".into()));
        }
        if !(0.0..1.0).contains(&c.train.warmup) {
            return Err(err(format!("train.warmup = {} must be in [0, 1)", c.train.warmup)));
        }
        let t = &c.train;
        if !(t.min_lr_ratio.is_finite() && (0.0..=1.0).contains(&t.min_lr_ratio)) {
            return Err(err(format!("train.min_lr_ratio = {} must be in [0, 1]", t.min_lr_ratio)));
        }
        if !(t.time_shift.is_finite() && t.time_shift > 0.0) {
            return Err(err(format!("train.time_shift = {} must be finite and > 0", t.time_shift)));
        }
        if let Some(message) = wbwam_train::optimizer::settings_error(&[("train.lr", t.lr)], t.betas, t.weight_decay, t.clip) {
            return Err(err(message));
        }
        Ok(c)
    }

    /// The main job's config (`wbwam demo`): `preset` for `steps` steps of batch 32 on `corpus`, four
    /// held-out checks, no intermediate checkpoints, the run in `out`.
    pub fn demo(preset: &str, corpus: &Path, steps: u64, out: &Path) -> Result<Stage1Config> {
        let toml = format!(
            "[model]\npreset = {preset:?}\n[data]\ncorpus = {:?}\n[train]\nsteps = {steps}\nbatch = 32\nlr = 1e-3\neval_every = {}\neval_windows = 64\ncheckpoint_every = 0\nout = {:?}\n",
            corpus.to_string_lossy(),
            (steps / 4).max(1),
            out.to_string_lossy()
        );
        Self::parse(&toml, Path::new("<built-in demo config>"))
    }

    /// The model config: the preset with the overrides applied.
    pub fn model_config(&self) -> std::result::Result<MotionExpertConfig, ModelConfigError> {
        resolve_model(&self.model.preset, &self.model.overrides)
    }
}

/// Why `[model]` does not make a model config.
#[derive(Debug, thiserror::Error)]
pub enum ModelConfigError {
    /// The preset is unknown.
    #[error(transparent)]
    Preset(#[from] wbwam_models::ModelsError),
    /// An override names no field of the model config.
    #[error("model.{field} is not a model field (fields: {})", fields.join(", "))]
    NotAField {
        /// The override's key.
        field: String,
        /// The fields there are.
        fields: Vec<String>,
    },
    /// An override has the wrong type.
    #[error("model: {0}")]
    Value(#[from] toml::de::Error),
    /// The preset could not be turned into a table (a bug).
    #[error("model: {0}")]
    Table(#[from] toml::ser::Error),
}

/// A preset with field overrides; unknown fields and wrong types are errors.
pub fn resolve_model(preset: &str, overrides: &toml::Table) -> std::result::Result<MotionExpertConfig, ModelConfigError> {
    let base = MotionExpertConfig::named(preset)?;
    let mut table = toml::Table::try_from(&base)?;
    for (k, v) in overrides {
        if !table.contains_key(k) {
            return Err(ModelConfigError::NotAField { field: k.clone(), fields: table.keys().cloned().collect() });
        }
        table.insert(k.clone(), v.clone());
    }
    Ok(table.try_into()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preset_overrides_and_errors() {
        let c = Stage1Config::parse("[model]\npreset = \"tiny\"\ndepth = 3\n[data]\ncorpus = \"c\"\n[train]\nsteps = 10\n", Path::new("x.toml")).unwrap();
        let m = c.model_config().unwrap();
        assert_eq!((m.depth, m.dim), (3, 64));
        assert_eq!(c.train.batch, 64);
        assert_eq!(c.train.betas, [0.9, 0.95]);
        for bad in [
            "[model]\npreset = \"huge\"\n[data]\ncorpus = \"c\"\n",
            "[model]\npreset = \"tiny\"\ndepht = 3\n[data]\ncorpus = \"c\"\n",
            "[model]\npreset = \"tiny\"\ndepth = \"three\"\n[data]\ncorpus = \"c\"\n",
            "[model]\npreset = \"tiny\"\n[data]\ncorpus = \"c\"\n[train]\nstepz = 1\n",
        ] {
            let e = Stage1Config::parse(bad, Path::new("bad.toml")).unwrap_err().to_string();
            assert!(e.starts_with("bad.toml"), "{e}");
        }
    }

    /// Issue 20: settings that can only train to NaN are refused when the config is read, naming the field.
    #[test]
    fn absurd_optimizer_settings_name_the_field() {
        for (line, field) in [
            ("lr = nan", "train.lr"),
            ("lr = 1e30", "train.lr"),
            ("lr = 0.0", "train.lr"),
            ("betas = [-0.1, 0.95]", "train.betas"),
            ("weight_decay = -1.0", "train.weight_decay"),
            ("clip = inf", "train.clip"),
            ("min_lr_ratio = 2.0", "train.min_lr_ratio"),
            ("time_shift = nan", "train.time_shift"),
        ] {
            let text = format!("[model]\npreset = \"tiny\"\n[data]\ncorpus = \"c\"\n[train]\nsteps = 10\n{line}\n");
            let e = Stage1Config::parse(&text, Path::new("bad.toml")).unwrap_err().to_string();
            assert!(e.starts_with("bad.toml") && e.contains(field), "{line}: {e}");
        }
    }
}
