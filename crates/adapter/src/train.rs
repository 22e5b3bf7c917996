//! Training G_e: AdamW on the mean squared error of normalized 63-D poses, over frames drawn
//! uniformly from the training side of a pair store.
//!
//! Every draw of step `k` comes from a generator seeded by `(seed, k)`, so a run is reproducible
//! from its config. Every `eval_every` steps (and at the end) a fixed, evenly spread set of
//! held-out frames gives the normalized MSE and the geodesic MPJRE in degrees. Each step and each
//! check is a line of `OUT/metrics.jsonl`; the checkpoint goes to `OUT/checkpoint`. Progress is
//! reported through [`Event`]s (the CLI draws the progress bar from them).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use wbwam_corpus::split::Split;
use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;
use wbwam_engine::run_log::MetricsLog;
use wbwam_models::adapter::{Adapter, AdapterActs, AdapterConfig, AdapterScratch};
use wbwam_models::flow::mse_with_grad;
use wbwam_models::init::InitRng;
use wbwam_motion::mpjre_degrees;
use wbwam_motion::skeleton::POSE_DIM;

use crate::apply::{forward_normalized, wrap_axis_angle};
use crate::checkpoint::{AdapterCheckpoint, CheckpointConfig, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};
use crate::normalize::Normalizer;
use crate::pairs::{FrameRef, PairSet};
use crate::{io_err, AdapterError, Result};

pub use crate::train_config::TrainConfig;

/// AdamW's moment decays (PyTorch's defaults).
const BETAS: [f32; 2] = [0.9, 0.999];

/// Learning rate of step `step` (0-based) of `steps`: `lr * (1 + cos(pi step / steps)) / 2`.
pub fn cosine_lr(lr: f32, step: u64, steps: u64) -> f32 {
    let phase = step as f64 / steps.max(1) as f64;
    (lr as f64 * 0.5 * (1.0 + (std::f64::consts::PI * phase).cos())) as f32
}

pub use wbwam_engine::run_log::StepReport;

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
pub enum Event<'a> {
    /// After every step.
    Step(&'a StepReport),
    /// After a held-out check.
    Heldout(&'a HeldoutReport),
    /// After the checkpoint was written.
    Checkpoint(&'a Path),
}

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

/// A generator for step `step`'s draws, independent of every other step's.
fn step_rng(seed: u64, step: u64) -> InitRng {
    InitRng::new(seed ^ (step + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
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
    let mut opt = AdamW::new(store.len(), BETAS[0], BETAS[1], config.weight_decay);
    let heldout = HeldoutSet::gather(pairs, &heldout_frames.evenly(config.eval_frames), &normalizer);

    let (b, d) = (config.batch, pairs.d_e());
    let (mut x, mut target, mut dy) = (vec![0.0f32; b * d], vec![0.0f32; b * POSE_DIM], vec![0.0f32; b * POSE_DIM]);
    let (mut acts, mut scratch) = (AdapterActs::default(), AdapterScratch::default());
    let n_train = train_frames.len().min(u32::MAX as usize) as u32;
    let started = Instant::now();
    let mut final_loss = f32::NAN;
    let mut last_check = None;
    for step in 0..config.steps {
        let mut rng = step_rng(config.seed, step);
        for i in 0..b {
            let r = train_frames.get(rng.below(n_train) as usize);
            x[i * d..(i + 1) * d].copy_from_slice(pairs.dof_frame(r));
            target[i * POSE_DIM..(i + 1) * POSE_DIM].copy_from_slice(pairs.pose_frame(r));
        }
        normalizer.normalize_input(&mut x);
        normalizer.normalize_output(&mut target);
        model.forward(store.values(), &x, b, &mut acts);
        let loss = mse_with_grad(&acts.y, &target, &mut dy);
        if !loss.is_finite() {
            return Err(AdapterError::NonFinite { step });
        }
        store.zero_grad();
        {
            let (p, mut g) = store.split();
            model.backward(p, &mut g, &acts, &dy, &mut scratch);
        }
        let grad_norm = clip_grad_norm(&mut store.grad, config.clip);
        let lr = cosine_lr(config.lr, step, config.steps);
        opt.update(&mut store.data, &store.grad, lr);
        final_loss = loss;
        let done = step + 1;
        let report = StepReport { step: done, loss, lr, grad_norm, steps_per_s: done as f64 / started.elapsed().as_secs_f64().max(1e-9) };
        metrics.append(&report)?;
        on_event(Event::Step(&report));
        if (config.eval_every > 0 && done % config.eval_every == 0) || done == config.steps {
            let h = heldout.check(done, &model, &store, &normalizer);
            metrics.append(&h)?;
            on_event(Event::Heldout(&h));
            last_check = Some(h);
        }
    }

    let ck_dir = checkpoint_dir(out);
    let ck = AdapterCheckpoint {
        config: CheckpointConfig {
            format: CHECKPOINT_FORMAT.into(),
            format_version: CHECKPOINT_VERSION,
            robot: info.robot.clone(),
            joint_names: info.joint_names.clone(),
            model: model.config,
            train: config.clone(),
            step: config.steps,
            pairs: pairs.dir().to_path_buf(),
        },
        model,
        store,
        normalizer,
    };
    ck.save(&ck_dir)?;
    on_event(Event::Checkpoint(&ck_dir));
    Ok(TrainSummary {
        steps: config.steps,
        parameters: ck.store.len(),
        train_frames: train_frames.len(),
        heldout_frames: heldout_frames.len(),
        final_loss,
        heldout: last_check.expect("the last step runs a check"),
        seconds: started.elapsed().as_secs_f64(),
        checkpoint: ck_dir,
        metrics: metrics.path().to_path_buf(),
    })
}
