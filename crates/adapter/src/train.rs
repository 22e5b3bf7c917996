//! Training G_e: AdamW on the mean squared error of normalized 63-D poses, over frames drawn
//! uniformly from the training side of a pair store.
//!
//! Every draw of step `k` comes from a generator seeded by `(seed, k)`, so a run is reproducible
//! from its config. Every `eval_every` steps (and at the end) a fixed, evenly spread set of
//! held-out frames gives the normalized MSE and the geodesic MPJRE in degrees. Each step and each
//! check is a line of `OUT/metrics.jsonl`; the checkpoint goes to `OUT/checkpoint`. Progress is
//! reported through [`Event`]s (the CLI draws the progress bar from them).

use std::path::{Path, PathBuf};

use serde::Serialize;
use wbwam_corpus::split::Split;
use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;
use wbwam_models::adapter::{Adapter, AdapterActs, AdapterConfig, AdapterScratch};
use wbwam_models::flow::mse_with_grad;
use wbwam_motion::mpjre_degrees;
use wbwam_motion::skeleton::POSE_DIM;

use crate::apply::{forward_normalized, wrap_axis_angle};
use crate::checkpoint::{AdapterCheckpoint, CheckpointConfig, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
use crate::normalize::Normalizer;
use crate::pairs::{FrameRef, PairSet};
use crate::{io_err, AdapterError, Result};
use wbwam_train::{step_rng, LoopConfig, LoopEvent, MetricsLog, Schedule, StepFigures};

pub use crate::train_config::TrainConfig;

/// AdamW's moment decays (PyTorch's defaults).
const BETAS: [f32; 2] = [0.9, 0.999];

pub use wbwam_train::StepReport;

/// A held-out check (a line of `metrics.jsonl`).
#[derive(Clone, Debug, Serialize)]
pub struct HeldoutReport {
    /// Steps done.
    pub step: u64,
    /// Normalized MSE on the fixed held-out frames.
    pub heldout_loss: f32,
    /// Geodesic MPJRE over the 21 joints, degrees, on the same frames.
    pub heldout_mpjre_deg: f64,
    /// Frames scored.
    pub frames: usize,
}

/// What the loop reports as it goes.
pub type Event<'a> = LoopEvent<'a, HeldoutReport>;

/// Figures of a finished run.
#[derive(Clone, Debug, Serialize)]
pub struct TrainSummary {
    /// Steps done.
    pub steps: u64,
    /// Trainable scalars.
    pub parameters: usize,
    /// Training frames available.
    pub train_frames: usize,
    /// Held-out frames available.
    pub heldout_frames: usize,
    /// Loss of the last step.
    pub final_loss: f32,
    /// The last held-out check.
    pub heldout: HeldoutReport,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// `OUT/checkpoint`.
    pub checkpoint: PathBuf,
    /// `OUT/metrics.jsonl`.
    pub metrics: PathBuf,
}

impl TrainSummary {
    /// The run in one line, for reports.
    pub fn summary(&self) -> String {
        format!(
            "adapter: {} steps in {:.1} s ({} parameters), final loss {:.4}, held-out MPJRE {:.2} deg; checkpoint {}, metrics {}",
            self.steps,
            self.seconds,
            self.parameters,
            self.final_loss,
            self.heldout.heldout_mpjre_deg,
            self.checkpoint.display(),
            self.metrics.display()
        )
    }
}

impl HeldoutReport {
    /// The check in one line, for reports.
    pub fn summary(&self) -> String {
        format!("step {:>6}: held-out loss {:.4}, MPJRE {:.2} deg on {} frames", self.step, self.heldout_loss, self.heldout_mpjre_deg, self.frames)
    }
}

/// The checkpoint directory of a run written to `out`.
pub fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// The fixed held-out frames of the checks: raw joint states, raw poses and normalized poses.
struct HeldoutSet {
    dof: Vec<f32>,
    poses: Vec<f32>,
    target: Vec<f32>,
}

impl HeldoutSet {
    fn gather(pairs: &PairSet, frames: &[FrameRef], normalizer: &Normalizer) -> HeldoutSet {
        let dof: Vec<f32> = frames.iter().flat_map(|&r| pairs.dof_frame(r).iter().copied()).collect();
        let poses: Vec<f32> = frames.iter().flat_map(|&r| pairs.pose_frame(r).iter().copied()).collect();
        let mut target = poses.clone();
        normalizer.normalize_output(&mut target);
        HeldoutSet { dof, poses, target }
    }

    fn check(&self, step: u64, model: &Adapter, store: &ParamStore, normalizer: &Normalizer) -> HeldoutReport {
        let mut x = self.dof.clone();
        normalizer.normalize_input(&mut x);
        let y = forward_normalized(model, store, &x);
        let mut d = vec![0.0f32; y.len()];
        let heldout_loss = mse_with_grad(&y, &self.target, &mut d);
        // The rest of `predict` (what `apply` runs) on the same outputs.
        let mut poses = y;
        normalizer.denormalize_output(&mut poses);
        wrap_axis_angle(&mut poses);
        HeldoutReport { step, heldout_loss, heldout_mpjre_deg: mpjre_degrees(&poses, &self.poses), frames: self.poses.len() / POSE_DIM }
    }
}

/// One G_e run in progress (the state [`wbwam_train::run`] drives).
struct AdapterTrainer<'p> {
    pairs: &'p PairSet,
    config: TrainConfig,
    train_frames: crate::pairs::FrameSet,
    model: Adapter,
    store: ParamStore,
    opt: AdamW,
    schedule: Schedule,
    normalizer: Normalizer,
    heldout: HeldoutSet,
    step: u64,
    x: Vec<f32>,
    target: Vec<f32>,
    dy: Vec<f32>,
    acts: AdapterActs,
    scratch: AdapterScratch,
    last_check: Option<HeldoutReport>,
}

impl wbwam_train::Trainer for AdapterTrainer<'_> {
    type Error = AdapterError;
    type Heldout = HeldoutReport;

    fn step(&self) -> u64 {
        self.step
    }

    fn train_step(&mut self) -> Result<StepFigures> {
        let (b, d) = (self.config.batch, self.pairs.d_e());
        let n_train = self.train_frames.len().min(u32::MAX as usize) as u32;
        let mut rng = step_rng(self.config.seed, self.step);
        for i in 0..b {
            let r = self.train_frames.get(rng.below(n_train) as usize);
            self.x[i * d..(i + 1) * d].copy_from_slice(self.pairs.dof_frame(r));
            self.target[i * POSE_DIM..(i + 1) * POSE_DIM].copy_from_slice(self.pairs.pose_frame(r));
        }
        self.normalizer.normalize_input(&mut self.x);
        self.normalizer.normalize_output(&mut self.target);
        self.model.forward(self.store.values(), &self.x, b, &mut self.acts);
        let loss = mse_with_grad(&self.acts.y, &self.target, &mut self.dy);
        if !loss.is_finite() {
            return Err(AdapterError::NonFinite { step: self.step });
        }
        self.store.zero_grad();
        {
            let (p, mut g) = self.store.split();
            self.model.backward(p, &mut g, &self.acts, &self.dy, &mut self.scratch);
        }
        let grad_norm = clip_grad_norm(&mut self.store.grad, self.config.clip);
        let lr = self.schedule.at(self.step);
        self.opt.update(&mut self.store.data, &self.store.grad, lr);
        self.step += 1;
        Ok(StepFigures { loss, lr, grad_norm, extra: Default::default() })
    }

    fn heldout(&mut self) -> Result<(HeldoutReport, serde_json::Value)> {
        let h = self.heldout.check(self.step, &self.model, &self.store, &self.normalizer);
        let line = serde_json::to_value(&h).expect("serializes");
        self.last_check = Some(h.clone());
        Ok((h, line))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let info = self.pairs.info();
        let ck = AdapterCheckpoint {
            config: CheckpointConfig {
                format: CHECKPOINT_FORMAT.into(),
                format_version: CHECKPOINT_VERSION,
                robot: info.robot.clone(),
                joint_names: info.joint_names.clone(),
                model: self.model.config,
                train: self.config.clone(),
                step: self.step,
                pairs: self.pairs.dir().to_path_buf(),
            },
            model: self.model.clone(),
            store: self.store.clone(),
            normalizer: self.normalizer.clone(),
        };
        ck.save(dir)
    }
}

/// Trains G_e on `pairs` (whose robot must be `robot`, compared case-insensitively), writing
/// `out/metrics.jsonl` (replaced) and the checkpoint `out/checkpoint`. Needs frames on both
/// sides of the split.
pub fn train(pairs: &PairSet, robot: &str, config: &TrainConfig, out: &Path, on_event: &mut dyn FnMut(Event<'_>)) -> Result<TrainSummary> {
    config.validate()?;
    let info = pairs.info();
    if !info.robot.eq_ignore_ascii_case(robot) {
        return Err(AdapterError::RobotMismatch { expected: robot.to_string(), found: info.robot.clone(), path: pairs.dir().join(crate::pairs::PAIRS_FILE) });
    }
    let train_frames = pairs.nonempty_frames(Split::Train)?;
    let heldout_frames = pairs.nonempty_frames(Split::Heldout)?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let metrics = MetricsLog::fresh(&out.join("metrics.jsonl"))?;

    let normalizer = Normalizer::fit(pairs, &train_frames);
    let mut store = ParamStore::new();
    let model = Adapter::new(AdapterConfig::paper(pairs.d_e()), &mut store);
    model.init(&mut store, config.seed);
    let opt = AdamW::new(store.len(), BETAS[0], BETAS[1], config.weight_decay);
    let heldout = HeldoutSet::gather(pairs, &heldout_frames.evenly(config.eval_frames), &normalizer);
    let (b, d) = (config.batch, pairs.d_e());
    let (n_train, n_heldout) = (train_frames.len(), heldout_frames.len());
    let mut trainer = AdapterTrainer {
        pairs,
        config: config.clone(),
        train_frames,
        model,
        store,
        opt,
        schedule: Schedule::new(config.lr, config.steps, 0.0, 0, 0.0),
        normalizer,
        heldout,
        step: 0,
        x: vec![0.0; b * d],
        target: vec![0.0; b * POSE_DIM],
        dy: vec![0.0; b * POSE_DIM],
        acts: AdapterActs::default(),
        scratch: AdapterScratch::default(),
        last_check: None,
    };
    let loop_config = LoopConfig { steps: config.steps, eval_every: config.eval_every, checkpoint_every: 0 };
    let run = wbwam_train::run(&mut trainer, &loop_config, &metrics, &checkpoint_dir(out), on_event)?;
    Ok(TrainSummary {
        steps: run.steps,
        parameters: trainer.store.len(),
        train_frames: n_train,
        heldout_frames: n_heldout,
        final_loss: run.final_loss,
        heldout: trainer.last_check.expect("the last step runs a check"),
        seconds: run.seconds,
        checkpoint: run.checkpoint,
        metrics: metrics.path().to_path_buf(),
    })
}
