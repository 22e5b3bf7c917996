//! wbwam-train: the training loop's scaffolding, one copy shared by every trainer (Stage I's
//! Motion Expert, the adapter G_e, Stage II's joint model).
//!
//! - [`schedule`]: linear warmup, then cosine decay (with optional restarts).
//! - [`metrics`]: the per-step report and `metrics.jsonl`, cut back on resume.
//! - [`optimizer`]: AdamW moments saved beside a checkpoint and loaded back.
//! - [`step_rng`]: every random draw of step `k` comes from a generator seeded by `(seed, k)`,
//!   so a resumed run takes the same steps as an uninterrupted one.
//! - [`run`]: the loop itself: steps, held-out checks, checkpoints, events for a progress bar.

pub mod metrics;
pub mod optimizer;
pub mod schedule;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use wbwam_models::init::InitRng;

pub use metrics::{MetricsError, MetricsLog, StepReport};
pub use schedule::Schedule;

/// The generator of step `step`'s draws (flow times, noise, sample choices).
pub fn step_rng(seed: u64, step: u64) -> InitRng {
    InitRng::new(seed ^ (step + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// What one optimizer step reports to the loop.
#[derive(Clone, Debug, Default)]
pub struct StepFigures {
    /// The objective on the step's batch.
    pub loss: f32,
    /// The learning rate used (the trainer's [`Schedule`] at the step).
    pub lr: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
    /// Trainer-specific figures (per-stream losses, per-expert gradient norms, ...).
    pub extra: std::collections::BTreeMap<String, f64>,
}

/// A model being trained, as [`run`] drives it.
pub trait Trainer {
    /// Its error type.
    type Error: From<MetricsError>;
    /// Its held-out report.
    type Heldout;
    /// Optimizer steps done.
    fn step(&self) -> u64;
    /// One optimizer step (its draws from [`step_rng`], its rate from its [`Schedule`]);
    /// advances `step`.
    fn train_step(&mut self) -> Result<StepFigures, Self::Error>;
    /// The held-out check: the report and its `metrics.jsonl` line (an object with `step`).
    fn heldout(&mut self) -> Result<(Self::Heldout, serde_json::Value), Self::Error>;
    /// Writes a checkpoint of the current step to `dir` (atomically).
    fn save(&self, dir: &Path) -> Result<(), Self::Error>;
}

/// How long a run is and how often it checks and saves.
#[derive(Clone, Copy, Debug)]
pub struct LoopConfig {
    /// Total optimizer steps.
    pub steps: u64,
    /// Held-out check every this many steps (and at the end); 0: only at the end.
    pub eval_every: u64,
    /// Checkpoint every this many steps (and at the end); 0: only at the end.
    pub checkpoint_every: u64,
}

/// What the loop reports as it goes.
pub enum LoopEvent<'a, H> {
    /// After every step.
    Step(&'a StepReport),
    /// After a held-out check.
    Heldout(&'a H),
    /// After a checkpoint was written.
    Checkpoint(&'a Path),
}

/// Figures of a finished (or resumed and finished) run.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// Steps done.
    pub steps: u64,
    /// Loss of the last step.
    pub final_loss: f32,
    /// Wall-clock seconds of this invocation.
    pub seconds: f64,
    /// Checkpoint directory.
    pub checkpoint: PathBuf,
}

/// Runs `trainer` from its current step to `config.steps`: one line of `metrics` per step and
/// per held-out check, a checkpoint in `checkpoint` every `checkpoint_every` steps and at the end.
pub fn run<T: Trainer>(trainer: &mut T, config: &LoopConfig, metrics: &MetricsLog, checkpoint: &Path, on_event: &mut dyn FnMut(LoopEvent<'_, T::Heldout>)) -> Result<RunSummary, T::Error> {
    let started = Instant::now();
    let at_start = trainer.step();
    let mut final_loss = f32::NAN;
    let every = |n: u64, step: u64| n > 0 && step.is_multiple_of(n);
    while trainer.step() < config.steps {
        let f = trainer.train_step()?;
        let step = trainer.step();
        final_loss = f.loss;
        let elapsed = started.elapsed().as_secs_f64().max(1e-9);
        let report = StepReport { step, loss: f.loss, lr: f.lr, grad_norm: f.grad_norm, steps_per_s: (step - at_start) as f64 / elapsed, extra: f.extra };
        metrics.append(&report)?;
        on_event(LoopEvent::Step(&report));
        let done = step == config.steps;
        if every(config.eval_every, step) || done {
            let (h, line) = trainer.heldout()?;
            metrics.append(&line)?;
            on_event(LoopEvent::Heldout(&h));
        }
        if every(config.checkpoint_every, step) || done {
            trainer.save(checkpoint)?;
            on_event(LoopEvent::Checkpoint(checkpoint));
        }
    }
    Ok(RunSummary { steps: trainer.step(), final_loss, seconds: started.elapsed().as_secs_f64(), checkpoint: checkpoint.to_path_buf() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A trainer whose "model" is a counter: checks the loop's order of steps, checks and saves.
    struct Counter {
        step: u64,
        checked: Vec<u64>,
    }

    impl Trainer for Counter {
        type Error = MetricsError;
        type Heldout = u64;
        fn step(&self) -> u64 {
            self.step
        }
        fn train_step(&mut self) -> Result<StepFigures, MetricsError> {
            let lr = Schedule::new(1.0, 10, 0.0, 0, 0.0).at(self.step);
            self.step += 1;
            Ok(StepFigures { loss: lr, lr, grad_norm: 0.0, extra: [("loss/video".to_string(), 2.0)].into() })
        }
        fn heldout(&mut self) -> Result<(u64, serde_json::Value), MetricsError> {
            self.checked.push(self.step);
            Ok((self.step, serde_json::json!({ "step": self.step, "heldout_loss": 0.5 })))
        }
        fn save(&self, _: &Path) -> Result<(), MetricsError> {
            Ok(())
        }
    }

    #[test]
    fn the_loop_checks_saves_and_logs_in_order_and_resumes_where_it_stopped() {
        let tmp = tempfile::tempdir().unwrap();
        let log = MetricsLog::fresh(&tmp.path().join("metrics.jsonl")).unwrap();
        let schedule = Schedule::new(1.0, 10, 0.0, 0, 0.0);
        let config = LoopConfig { steps: 10, eval_every: 4, checkpoint_every: 3 };
        let mut t = Counter { step: 6, checked: vec![] };
        let mut events = vec![];
        let summary = run(&mut t, &config, &log, tmp.path(), &mut |e| {
            events.push(match e {
                LoopEvent::Step(r) => format!("s{}", r.step),
                LoopEvent::Heldout(h) => format!("h{h}"),
                LoopEvent::Checkpoint(_) => "c".to_string(),
            })
        })
        .unwrap();
        assert_eq!(events, ["s7", "s8", "h8", "s9", "c", "s10", "h10", "c"]);
        assert_eq!(summary.steps, 10);
        assert_eq!(t.checked, [8, 10]);
        // The trainer's rate and extra figures land in the step's line.
        let lines: Vec<serde_json::Value> = std::fs::read_to_string(log.path()).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines[0]["step"], 7);
        assert!((lines[0]["lr"].as_f64().unwrap() - schedule.at(6) as f64).abs() < 1e-7);
        assert_eq!(lines[0]["loss/video"], 2.0);
        assert_eq!(lines[2]["heldout_loss"], 0.5);
    }
}
