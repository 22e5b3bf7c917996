//! The pretraining loop: flow matching on corpus windows with AdamW, exactly resumable.
//!
//! Every random draw of step `k` (flow times, noise, text choices, mirroring) comes from a generator
//! seeded by `(seed, k)`, and the window sampler is replayed to the number of windows drawn,
//! so a resumed run takes the same steps as an uninterrupted one.

use std::path::{Path, PathBuf};

use serde::Serialize;
use wbwam_corpus::sampler::{WindowSampler, FUTURE, WINDOW};
use wbwam_corpus::store::Corpus;
use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionActs, MotionExpert, MotionInputs, MotionScratch, TextInputs};
use wbwam_motion::mirror::mirror_poses_in_place;
use wbwam_motion::skeleton::POSE_DIM;

use crate::batch::{MotionBatch, Normalizer, TextBatch, TextTable};
use crate::checkpoint::{self, TrainState};
use crate::config::Stage1Config;
use crate::eval::{evaluate, heldout_windows, EvalOptions, EvalReport};
use crate::{Result, Stage1Error};
use wbwam_train::{step_rng, LoopConfig, LoopEvent, MetricsLog, RunSummary, Schedule, StepFigures};

pub use wbwam_train::StepReport;

/// A periodic held-out check.
#[derive(Clone, Debug, Serialize)]
pub struct HeldoutReport {
    /// Step.
    pub step: u64,
    /// Flow-matching loss on fixed held-out windows, times and noise.
    pub heldout_loss: f32,
    /// Quick MPJRE table (4 Euler steps, a subset of the held-out windows).
    pub mpjre: EvalReport,
}

impl HeldoutReport {
    /// The check in one line (model at H32 beside Static), when the table has both rows.
    pub fn summary(&self) -> Option<String> {
        let (m, s) = self.mpjre.headline()?;
        Some(format!(
            "step {:>6}: held-out loss {:.4}, MPJRE H32 {:.2} deg (Static {:.2}, {:+.1} %) on {} windows",
            self.step, self.heldout_loss, m.h32, s.h32, m.reduction_h32, self.mpjre.windows
        ))
    }
}

/// What the loop reports as it goes.
pub type Event<'a> = LoopEvent<'a, HeldoutReport>;

/// A training run in memory.
pub struct Trainer<'c> {
    /// The run's config.
    pub config: Stage1Config,
    /// The model.
    pub model: MotionExpert,
    /// Its parameters.
    pub store: ParamStore,
    opt: AdamW,
    corpus: &'c Corpus,
    text: TextTable,
    /// The pose normalization (from the corpus stats).
    pub normalizer: Normalizer,
    sampler: WindowSampler<'c>,
    schedule: Schedule,
    /// Steps done.
    pub step: u64,
    windows_drawn: u64,
    acts: MotionActs,
    scratch: MotionScratch,
    batch: MotionBatch,
    /// One window `(48, 63)` being mirrored.
    mirror_window: Vec<f32>,
    text_batch: TextBatch,
    heldout: Vec<(usize, usize)>,
}


impl<'c> Trainer<'c> {
    /// A fresh run, or the continuation of the checkpoint in `resume`.
    pub fn new(config: &Stage1Config, corpus: &'c Corpus, resume: Option<&Path>) -> Result<Trainer<'c>> {
        let mc = config.model_config().map_err(|source| Stage1Error::Model { path: PathBuf::from("[model]"), source })?;
        let text = TextTable::open(corpus, &config.data.encoder, config.data.mirror)?;
        if text.dim() != mc.text_dim {
            return Err(Stage1Error::TextDim { encoder: text.encoder().to_string(), dim: text.dim(), expected: mc.text_dim });
        }
        let train_idx = corpus.subset(config.data.subset);
        if train_idx.is_empty() {
            return Err(Stage1Error::EmptySubset { dir: corpus.dir().to_path_buf(), subset: config.data.subset, subsets: corpus.info().subset_percents.clone() });
        }
        let t = &config.train;
        let mut sampler = WindowSampler::new(corpus, &train_idx, t.seed)?;
        let mut store = ParamStore::new();
        let model = MotionExpert::new(mc, &mut store);
        let (opt, normalizer, step, windows_drawn) = match resume {
            None => {
                model.init(&mut store, t.seed);
                let fitted = Normalizer::fit(corpus, &train_idx, config.data.future, t.seed)?;
                let normalizer = if config.data.mirror { fitted.mirror_symmetric() } else { fitted };
                (AdamW::new(store.len(), t.betas[0], t.betas[1], t.weight_decay), normalizer, 0, 0)
            }
            Some(dir) => {
                let ck = checkpoint::load(dir)?;
                if ck.model_config != model.config {
                    return Err(Stage1Error::Checkpoint { path: dir.to_path_buf(), message: "its model config differs from this run's".into() });
                }
                store = ck.store;
                let opt = checkpoint::load_optimizer(dir, store.len())?;
                for _ in 0..ck.state.windows_drawn {
                    sampler.sample();
                }
                (opt, ck.normalizer, ck.state.step, ck.state.windows_drawn)
            }
        };
        let schedule = Schedule::new(t.lr, t.steps, t.warmup, t.restart_period, t.min_lr_ratio);
        let heldout = heldout_windows(corpus, 16, Some(t.eval_windows));
        Ok(Trainer {
            config: config.clone(),
            model,
            store,
            opt,
            corpus,
            text_batch: text.batch(t.batch),
            text,
            normalizer,
            sampler,
            schedule,
            step,
            windows_drawn,
            acts: MotionActs::default(),
            scratch: MotionScratch::default(),
            batch: MotionBatch::new(t.batch),
            mirror_window: vec![0.0; WINDOW * POSE_DIM],
            heldout,
        })
    }

    /// Draws the step's batch, noise and times; returns (x_sigma, target, sigma).
    fn prepare(&mut self, rng: &mut InitRng) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let b = self.config.train.batch;
        for i in 0..b {
            let w = self.sampler.sample();
            // Drawn only when mirroring is on, so runs without it keep their random stream.
            let mirrored = self.config.data.mirror && rng.below(2) == 1;
            if mirrored {
                self.mirror_window.copy_from_slice(w.poses);
                mirror_poses_in_place(&mut self.mirror_window);
                self.batch.set(i, &self.mirror_window, &self.normalizer);
            } else {
                self.batch.set(i, w.poses, &self.normalizer);
            }
            let choice = rng.below(u32::MAX);
            self.text.fill(w.seq, Some(choice), mirrored, i, &mut self.text_batch);
        }
        self.windows_drawn += b as u64;
        let per = FUTURE * POSE_DIM;
        let sigma: Vec<f32> = (0..b).map(|_| flow::shift_time(rng.unit(), self.config.train.time_shift)).collect();
        let mut eps = vec![0.0f32; b * per];
        rng.normal(&mut eps, 1.0);
        let (mut x_sigma, mut target) = (vec![0.0f32; b * per], vec![0.0f32; b * per]);
        for i in 0..b {
            let r = i * per..(i + 1) * per;
            flow::interpolate(&self.batch.future[r.clone()], &eps[r.clone()], sigma[i], &mut x_sigma[r.clone()]);
            flow::target(&self.batch.future[r.clone()], &eps[r.clone()], &mut target[r]);
        }
        (x_sigma, target, sigma)
    }

    /// Loss, and gradients into the store when `backward`.
    fn loss(&mut self, x_sigma: &[f32], target: &[f32], sigma: &[f32], b: usize, backward: bool, history: &[f32], text: &TextBatch) -> f32 {
        let p = self.store.values();
        self.model.encode_text(p, &TextInputs { tokens: &text.tokens, mask: &text.mask, len: text.len }, b, &mut self.acts);
        self.model.forward(p, &MotionInputs { batch: b, history, noisy_future: x_sigma, sigma }, &mut self.acts);
        let mut d_vel = vec![0.0f32; target.len()];
        let loss = flow::mse_with_grad(self.acts.velocity(), target, &mut d_vel);
        if backward {
            self.store.zero_grad();
            let (p, mut g) = self.store.split();
            self.model.backward(p, &mut g, &self.acts, &d_vel, &mut self.scratch);
        }
        loss
    }

    /// One optimizer step.
    fn step_once(&mut self) -> Result<StepFigures> {
        let mut rng = step_rng(self.config.train.seed, self.step);
        let (x_sigma, target, sigma) = self.prepare(&mut rng);
        let b = self.config.train.batch;
        let history = std::mem::take(&mut self.batch.history);
        let text = std::mem::take(&mut self.text_batch);
        let loss = self.loss(&x_sigma, &target, &sigma, b, true, &history, &text);
        self.batch.history = history;
        self.text_batch = text;
        if !loss.is_finite() {
            return Err(Stage1Error::NonFinite { step: self.step });
        }
        let grad_norm = clip_grad_norm(&mut self.store.grad, self.config.train.clip);
        let lr = self.schedule.at(self.step);
        self.opt.update(&mut self.store.data, &self.store.grad, lr);
        self.step += 1;
        Ok(StepFigures { loss, lr, grad_norm, extra: Default::default() })
    }

    /// Flow loss on fixed held-out windows with fixed times and noise (comparable across steps).
    pub fn heldout_loss(&mut self) -> f32 {
        let windows = self.heldout.clone();
        if windows.is_empty() {
            return f32::NAN;
        }
        let per = FUTURE * POSE_DIM;
        let (mut total, mut count) = (0.0f64, 0usize);
        for (c, chunk) in windows.chunks(self.config.train.batch).enumerate() {
            let b = chunk.len();
            let mut mb = MotionBatch::new(b);
            let mut tb = self.text.batch(b);
            for (i, &(seq, start)) in chunk.iter().enumerate() {
                mb.set(i, &self.corpus.poses(seq)[start * POSE_DIM..(start + 48) * POSE_DIM], &self.normalizer);
                self.text.fill(seq, None, false, i, &mut tb);
            }
            let mut rng = InitRng::new(0xE7A1 + c as u64);
            let sigma: Vec<f32> = (0..b).map(|i| (i as f32 + 0.5) / b as f32).collect();
            let mut eps = vec![0.0f32; b * per];
            rng.normal(&mut eps, 1.0);
            let (mut x_sigma, mut target) = (vec![0.0f32; b * per], vec![0.0f32; b * per]);
            for i in 0..b {
                let r = i * per..(i + 1) * per;
                flow::interpolate(&mb.future[r.clone()], &eps[r.clone()], sigma[i], &mut x_sigma[r.clone()]);
                flow::target(&mb.future[r.clone()], &eps[r.clone()], &mut target[r]);
            }
            total += self.loss(&x_sigma, &target, &sigma, b, false, &mb.history, &tb) as f64 * b as f64;
            count += b;
        }
        // The training batch's buffers were replaced by held-out sizes; restore on next step.
        self.acts = MotionActs::default();
        (total / count as f64) as f32
    }

    /// The periodic check: held-out loss and a quick 4-step MPJRE table.
    pub fn heldout_check(&mut self) -> HeldoutReport {
        let heldout_loss = self.heldout_loss();
        let opts = EvalOptions { steps: vec![4], noise_scales: vec![1.0], max_windows: Some(self.config.train.eval_windows), ..EvalOptions::default() };
        let mpjre = evaluate(&self.model, &self.store, self.corpus, &self.text, &self.normalizer, &opts, &mut |_| {});
        HeldoutReport { step: self.step, heldout_loss, mpjre }
    }

    /// Writes the checkpoint of the current step.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let state = TrainState {
            step: self.step,
            seed: self.config.train.seed,
            windows_drawn: self.windows_drawn,
            encoder: self.text.encoder().to_string(),
            corpus: self.corpus.dir().to_path_buf(),
        };
        checkpoint::save(dir, &self.config, &self.model, &self.store, &self.opt, &self.normalizer, &state)
    }

    /// The text table (for evaluation after training).
    pub fn text(&self) -> &TextTable {
        &self.text
    }
}

/// Figures of a finished run.
pub type TrainSummary = RunSummary;

impl wbwam_train::Trainer for Trainer<'_> {
    type Error = Stage1Error;
    type Heldout = HeldoutReport;

    fn step(&self) -> u64 {
        self.step
    }

    fn train_step(&mut self) -> Result<StepFigures> {
        self.step_once()
    }

    fn heldout(&mut self) -> Result<(HeldoutReport, serde_json::Value)> {
        let h = self.heldout_check();
        let mut line = serde_json::json!({ "step": h.step, "heldout_loss": h.heldout_loss });
        for row in &h.mpjre.rows {
            line[format!("mpjre_h32/{}", row.method)] = serde_json::json!(row.h32);
        }
        Ok((h, line))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        Trainer::save(self, dir)
    }
}

/// Runs (or resumes) pretraining to `config.train.steps`, writing `metrics.jsonl` and the
/// checkpoint under `config.train.out`.
pub fn pretrain(config: &Stage1Config, corpus: &Corpus, resume: bool, on_event: &mut dyn FnMut(Event<'_>)) -> Result<TrainSummary> {
    let out = &config.train.out;
    std::fs::create_dir_all(out).map_err(crate::io_err(out))?;
    let ck_dir = checkpoint::dir_of(out);
    let metrics_path = out.join("metrics.jsonl");
    let (mut trainer, metrics) = if resume {
        let t = Trainer::new(config, corpus, Some(&ck_dir))?;
        let log = MetricsLog::resumed(&metrics_path, t.step)?;
        (t, log)
    } else {
        (Trainer::new(config, corpus, None)?, MetricsLog::fresh(&metrics_path)?)
    };
    let t = &config.train;
    let loop_config = LoopConfig { steps: t.steps, eval_every: t.eval_every, checkpoint_every: t.checkpoint_every };
    wbwam_train::run(&mut trainer, &loop_config, &metrics, &ck_dir, on_event)
}
