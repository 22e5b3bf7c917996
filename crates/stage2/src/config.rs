//! `stage2.toml`: which demonstrations, which model variant, how to optimize.
//!
//! ```toml
//! [data]
//! demos = ["runs/sim/demos-toy-pickup", "runs/sim/demos-box-transfer"]   # `wbwam sim demos`
//! codec = "runs/codec/codec.safetensors"      # the fitted linear video codec
//! adapter = "runs/adapter-g1/checkpoint"      # G_e, frozen: robot joints -> the 63-D motion space
//! fraction = 1.0                              # of every task's training episodes
//!
//! [model]
//! variant = "full"                            # full | no-motion-to-action | fastwam
//! stage1 = "runs/s17-mirror/checkpoint"       # the Motion Expert's checkpoint (and its normalizer)
//! pretrained_motion = true                    # false: the Motion Expert from scratch
//!
//! [train]
//! steps = 3000
//! batch = 32
//! ```
//!
//! Relative paths are resolved against the config file's folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Result, Stage2Error};

/// The data section.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// LeRobot datasets written by `wbwam sim demos`, one per task.
    pub demos: Vec<PathBuf>,
    /// The fitted video codec (`wbwam video fit`).
    pub codec: PathBuf,
    /// The G_e checkpoint (`wbwam adapter train`), used frozen.
    pub adapter: PathBuf,
    /// Text encoder of the instructions (the Stage I encoder).
    #[serde(default = "default_encoder")]
    pub encoder: String,
    /// Fraction of every task's training episodes used (the data-efficiency study: 0.2, 0.5, 1).
    #[serde(default = "one")]
    pub fraction: f64,
    /// Fraction of every task's episodes held out for the offline metrics.
    #[serde(default = "default_heldout")]
    pub heldout: f64,
    /// Samples start at every `stride`-th frame (1: any frame; 2 halves the latent cache).
    #[serde(default = "default_stride")]
    pub stride: usize,
}

fn default_encoder() -> String {
    "all-MiniLM-L6-v2".into()
}
fn one() -> f64 {
    1.0
}
fn default_heldout() -> f64 {
    0.1
}
fn default_stride() -> usize {
    2
}

/// Which model is trained.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// WholeBodyWAM: video, motion and action, the paper's attention pattern.
    Full,
    /// The ablation `w/o Motion->Action`: action queries do not see the motion keys.
    NoMotionToAction,
    /// The FastWAM-like baseline: video and action, no motion stream; the current 29 joint
    /// positions (standardized, no root pose) as one more token of each expert's text context.
    Fastwam,
}

/// The model section.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// The variant.
    #[serde(default = "default_variant")]
    pub variant: Variant,
    /// The Stage I checkpoint: the Motion Expert's preset (whose depth and heads every expert
    /// takes, in every variant), normalizer and future target, and its weights when
    /// `pretrained_motion`.
    pub stage1: PathBuf,
    /// Initialize the Motion Expert from `stage1`'s weights (false: from scratch, same normalizer;
    /// no effect in `fastwam`, which has none).
    #[serde(default = "yes")]
    pub pretrained_motion: bool,
    /// Video Expert preset (`cpu`).
    #[serde(default = "default_cpu")]
    pub video: String,
    /// Action Expert preset (`cpu`).
    #[serde(default = "default_cpu")]
    pub action: String,
}

fn default_variant() -> Variant {
    Variant::Full
}
fn yes() -> bool {
    true
}
fn default_cpu() -> String {
    "cpu".into()
}

/// The optimization section.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    /// Optimizer steps.
    pub steps: u64,
    /// Samples per step.
    #[serde(default = "default_batch")]
    pub batch: usize,
    /// Peak learning rate of the video and action experts.
    #[serde(default = "default_lr")]
    pub lr: f32,
    /// Peak learning rate of the Motion Expert (lower when it is pretrained).
    #[serde(default = "default_lr_motion")]
    pub lr_motion: f32,
    /// Warmup as a fraction of the steps.
    #[serde(default = "default_warmup")]
    pub warmup: f64,
    /// AdamW's moment decays.
    #[serde(default = "default_betas")]
    pub betas: [f32; 2],
    /// Decoupled weight decay.
    #[serde(default = "default_wd")]
    pub weight_decay: f32,
    /// Global gradient-norm clip.
    #[serde(default = "one_f32")]
    pub clip: f32,
    /// Timestep shifts `phi_s(u) = s u / (1 + (s - 1) u)` per stream: video, motion, action.
    #[serde(default = "default_shifts")]
    pub shifts: [f32; 3],
    /// Seed of the initialization and every step's draws.
    #[serde(default)]
    pub seed: u64,
    /// Held-out metrics every this many steps (and at the end).
    #[serde(default = "default_eval_every")]
    pub eval_every: u64,
    /// Held-out samples scored per check.
    #[serde(default = "default_eval_samples")]
    pub eval_samples: usize,
    /// Of those, the first this many are also sampled (4 Euler steps) for the offline metrics.
    #[serde(default = "default_eval_sampled")]
    pub eval_sampled: usize,
    /// Checkpoint every this many steps (and at the end).
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Output folder: `metrics.jsonl`, `checkpoint/`.
    pub out: PathBuf,
}

fn default_batch() -> usize {
    32
}
fn default_lr() -> f32 {
    3e-4
}
fn default_lr_motion() -> f32 {
    1e-4
}
fn default_warmup() -> f64 {
    0.05
}
fn default_betas() -> [f32; 2] {
    [0.9, 0.95]
}
fn default_wd() -> f32 {
    0.01
}
fn one_f32() -> f32 {
    1.0
}
fn default_shifts() -> [f32; 3] {
    [5.0, 1.0, 5.0]
}
fn default_eval_every() -> u64 {
    500
}
fn default_eval_samples() -> usize {
    256
}
fn default_eval_sampled() -> usize {
    64
}
fn default_checkpoint_every() -> u64 {
    500
}

/// A whole `stage2.toml`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Stage2Config {
    /// Data.
    pub data: DataSection,
    /// Model.
    pub model: ModelSection,
    /// Optimization.
    pub train: TrainSection,
}

impl Stage2Config {
    /// Parses `text` (from `path`, against whose folder relative paths resolve) and checks it.
    pub fn parse(text: &str, path: &Path) -> Result<Stage2Config> {
        let bad = |message: String| Stage2Error::Config { path: path.to_path_buf(), message };
        let mut c: Stage2Config = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &mut PathBuf| {
            if p.is_relative() && !p.as_os_str().is_empty() {
                *p = base.join(&*p);
            }
        };
        c.data.demos.iter_mut().for_each(resolve);
        for p in [&mut c.data.codec, &mut c.data.adapter, &mut c.model.stage1, &mut c.train.out] {
            resolve(p);
        }
        let checks: [(bool, &str); 7] = [
            (c.data.demos.is_empty(), "data.demos: name at least one demonstration dataset"),
            (!(c.data.fraction > 0.0 && c.data.fraction <= 1.0), "data.fraction must be in (0, 1]"),
            (!(c.data.heldout > 0.0 && c.data.heldout < 1.0), "data.heldout must be in (0, 1)"),
            (![1, 2, 4].contains(&c.data.stride), "data.stride must be 1, 2 or 4 (it must divide a latent's 4 frames)"),
            (c.train.batch == 0 || c.train.steps == 0, "train.batch and train.steps must be at least 1"),
            (c.train.shifts.iter().any(|&s| !(s.is_finite() && s > 0.0)), "train.shifts must be finite and positive"),
            (!(0.0..1.0).contains(&c.train.warmup), "train.warmup must be in [0, 1)"),
        ];
        if let Some((_, message)) = checks.iter().find(|(bad, _)| *bad) {
            return Err(bad(message.to_string()));
        }
        let t = &c.train;
        let lrs = [("train.lr", t.lr), ("train.lr_motion", t.lr_motion)];
        if let Some(message) = wbwam_train::optimizer::settings_error(&lrs, t.betas, t.weight_decay, t.clip) {
            return Err(bad(message));
        }
        Ok(c)
    }

    /// Reads and parses a config file.
    pub fn load(path: &Path) -> Result<Stage2Config> {
        let text = std::fs::read_to_string(path).map_err(|source| Stage2Error::Io { path: path.to_path_buf(), source })?;
        Stage2Config::parse(&text, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[data]\ndemos = [\"d\"]\ncodec = \"c\"\nadapter = \"a\"\n[model]\nstage1 = \"s\"\n[train]\nsteps = 10\nout = \"o\"\n";

    #[test]
    fn defaults_and_paths_resolve_against_the_file() {
        let c = Stage2Config::parse(MINIMAL, Path::new("/cfg/stage2.toml")).unwrap();
        assert_eq!(c.data.demos, [PathBuf::from("/cfg/d")]);
        assert_eq!(c.model.stage1, PathBuf::from("/cfg/s"));
        assert_eq!((c.model.variant, c.train.batch, c.train.shifts, c.train.betas), (Variant::Full, 32, [5.0, 1.0, 5.0], [0.9, 0.95]));
        let c = Stage2Config::parse(&MINIMAL.replace("stage1 = \"s\"", "stage1 = \"s\"\nvariant = \"fastwam\""), Path::new("x.toml")).unwrap();
        assert_eq!(c.model.variant, Variant::Fastwam);
    }

    #[test]
    fn the_shipped_configs_parse_and_name_every_variant() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for name in ["stage2-sim.toml", "stage2-sim-2task.toml"] {
            let text = std::fs::read_to_string(dir.join(name)).unwrap();
            Stage2Config::parse(&text, &dir.join(name)).unwrap();
            assert!(text.contains("# full | no-motion-to-action | fastwam"), "{name}");
        }
    }

    #[test]
    fn bad_values_name_the_field_and_the_file() {
        let e = Stage2Config::parse(&MINIMAL.replace("[model]", "fraction = 0.0\n[model]"), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("data.fraction"), "{e}");
        let e = Stage2Config::parse(&MINIMAL.replace("stage1 = \"s\"", "stage1 = \"s\"\nvariant = \"half\""), Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("variant") && e.contains("half"), "{e}");
        // Issue 20: optimizer settings that can only train to NaN are refused when the config is read.
        for (field, line, shown) in [
            ("train.lr", "lr = nan", "NaN"),
            ("train.lr_motion", "lr_motion = -1e-4", "-0.0001"),
            ("train.betas", "betas = [0.9, 1.5]", "1.5"),
            ("train.weight_decay", "weight_decay = inf", "inf"),
            ("train.shifts", "shifts = [5.0, inf, 5.0]", "finite"),
        ] {
            let text = MINIMAL.replace("[train]", &format!("[train]\n{line}"));
            let e = Stage2Config::parse(&text, Path::new("x.toml")).unwrap_err().to_string();
            assert!(e.contains("x.toml") && e.contains(field) && e.contains(shown), "{line}: {e}");
        }
    }
}
