//! Post-training the joint model on the demonstrations: flow matching on every stream
//! (L_video over the future latent frames + L_motion over the future motion frames + L_action over
//! the action steps, weights 1, padding masked; the FastWAM-like model has no L_motion), one AdamW
//! per part of the model (so the pretrained Motion Expert can take a lower rate), warmup then
//! cosine, on [`wbwam_train::run`].
//!
//! Every draw of step `k` (the samples, flow times, noise) comes from `step_rng(seed, k)`, so a
//! resumed run takes the same steps as an uninterrupted one.

use std::ops::Range;
use std::path::Path;

use serde::Serialize;
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;
use wbwam_models::action_expert::ActionExpertConfig;
use wbwam_models::init::InitRng;
use wbwam_models::video_expert::VideoExpertConfig;
use wbwam_models::wam::{AttentionPattern, LatentShape, StateTokenConfig, WamActs, WamConfig, WamOutputGrads, WamScratch, WorldActionModel};
use wbwam_stage1::batch::Normalizer;
use wbwam_train::{step_rng, LoopConfig, LoopEvent, MetricsLog, RunSummary, Schedule, StepFigures};
use wbwam_video::codec::{PcaCodec, VideoCodec};

use crate::batch::Batch;
use crate::checkpoint::{self, Contents, TrainState};
use crate::config::{Stage2Config, Variant};
use crate::data::{ColumnStats, Demos, Split, FUTURE_LATENTS, JOINTS};
use crate::eval::{offline_metrics, EvalModel, OfflineMetrics};
use crate::{Result, Stage2Error};

/// The per-stream losses of a batch.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StreamLosses {
    /// Future latent frames.
    pub video: f32,
    /// Future motion frames (absent without a motion stream).
    pub motion: Option<f32>,
    /// Action steps.
    pub action: f32,
}

impl StreamLosses {
    /// Their sum (the objective, all weights 1).
    pub fn total(&self) -> f32 {
        self.video + self.motion.unwrap_or(0.0) + self.action
    }

    /// `(name, loss)` of the streams the model has.
    pub fn named(&self) -> Vec<(&'static str, f32)> {
        [("video", Some(self.video)), ("motion", self.motion), ("action", Some(self.action))].into_iter().filter_map(|(n, l)| l.map(|l| (n, l))).collect()
    }
}

/// A held-out check.
#[derive(Clone, Debug, Serialize)]
pub struct HeldoutReport {
    /// Steps done.
    pub step: u64,
    /// Losses on the fixed held-out samples (fixed flow times and noise).
    pub losses: StreamLosses,
    /// Samples scored.
    pub samples: usize,
    /// The sampled figures on the first `eval_sampled` of them.
    pub offline: OfflineMetrics,
}

impl HeldoutReport {
    /// The check in two lines.
    pub fn summary(&self) -> String {
        let l = &self.losses;
        let parts: Vec<String> = l.named().iter().map(|(n, v)| format!("{n} {v:.4}")).collect();
        format!("step {:>6}: held-out loss {:.4} ({}) on {} samples\n    {}", self.step, l.total(), parts.join(", "), self.samples, self.offline.summary())
    }
}

/// What the loop reports as it goes.
pub type Event<'a> = LoopEvent<'a, HeldoutReport>;

/// The joint model's config for a run: the Stage I Motion Expert's sizes fix every expert's depth
/// and heads (and, as Wan's q is `Linear(D, D)`, the Video Expert's width) in every variant; the
/// presets give the rest; the codec gives the latent; the variant gives the attention pattern,
/// and whether the model has the motion stream or, in its place, the state token of the joints.
pub fn wam_config(config: &Stage2Config, motion: wbwam_models::motion_expert::MotionExpertConfig, codec: &PcaCodec) -> Result<WamConfig> {
    let unknown = |field: &str, name: &str| Stage2Error::Config { path: "[model]".into(), message: format!("model.{field}: unknown preset {name:?}") };
    let mut video = VideoExpertConfig::preset(&config.model.video).ok_or_else(|| unknown("video", &config.model.video))?;
    let mut action = ActionExpertConfig::preset(&config.model.action).ok_or_else(|| unknown("action", &config.model.action))?;
    (video.depth, video.heads, video.head_dim, video.dim) = (motion.depth, motion.heads, motion.head_dim, motion.heads * motion.head_dim);
    (action.depth, action.heads, action.head_dim) = (motion.depth, motion.heads, motion.head_dim);
    video.text_dim = motion.text_dim;
    action.text_dim = motion.text_dim;
    action.first_position = motion.history;
    video.in_channels = codec.latent_channels();
    video.out_channels = codec.latent_channels();
    let (attention, motion, state_token) = match config.model.variant {
        Variant::Full => (AttentionPattern::paper(), Some(motion), None),
        Variant::NoMotionToAction => (AttentionPattern::without_motion_to_action(), Some(motion), None),
        Variant::Fastwam => (AttentionPattern::without_motion(), None, Some(StateTokenConfig { state_dim: JOINTS })),
    };
    let side = codec.latent_side();
    Ok(WamConfig { video, motion, action, latent: LatentShape { height: side, width: side, future_frames: FUTURE_LATENTS }, attention, state_token })
}

/// A post-training run in progress.
pub struct PostTrainer<'d> {
    /// The run's config.
    pub config: Stage2Config,
    /// The joint model.
    pub model: WorldActionModel,
    /// Its parameters.
    pub store: ParamStore,
    /// One per part of the model ([`WorldActionModel::parts`]), over its scalars.
    optimizers: Vec<AdamW>,
    schedules: Vec<Schedule>,
    scopes: Vec<Range<usize>>,
    demos: &'d Demos,
    codec: PcaCodec,
    adapter: AdapterCheckpoint,
    /// The Stage I checkpoint's motion normalizer.
    pub normalizer: Normalizer,
    /// Steps done.
    pub step: u64,
    train: Vec<(usize, usize)>,
    heldout: Vec<(usize, usize)>,
    acts: WamActs,
    scratch: WamScratch,
}

impl<'d> PostTrainer<'d> {
    /// A fresh run (the Motion Expert from the Stage I checkpoint, or from scratch), or the run
    /// resumed from the checkpoint `resume`.
    pub fn new(config: &Stage2Config, demos: &'d Demos, codec: PcaCodec, adapter: AdapterCheckpoint, resume: Option<&Path>) -> Result<PostTrainer<'d>> {
        let stage1 = wbwam_stage1::checkpoint::load(&config.model.stage1)?;
        let wam = wam_config(config, stage1.model_config.clone(), &codec)?;
        let mut store = ParamStore::new();
        let model = WorldActionModel::new(wam, &mut store)?;
        let t = &config.train;
        let scopes: Vec<Range<usize>> = model.parts().iter().map(|(_, s)| s.scalars(&store)).collect();
        let rates: Vec<f32> = model.parts().iter().map(|(name, _)| if *name == "motion" { t.lr_motion } else { t.lr }).collect();
        let schedules = rates.iter().map(|&lr| Schedule::new(lr, t.steps, t.warmup, 0, 0.0)).collect();
        let (optimizers, step) = match resume {
            None => {
                model.init(&mut store, t.seed);
                if config.model.pretrained_motion && model.motion.is_some() {
                    let path = config.model.stage1.join("model.safetensors");
                    let bytes = std::fs::read(&path).map_err(|source| Stage2Error::Io { path: path.clone(), source })?;
                    store.load_scope(&bytes, &path, "motion.")?;
                }
                (scopes.iter().map(|r| AdamW::new(r.len(), t.betas[0], t.betas[1], t.weight_decay)).collect(), 0)
            }
            Some(dir) => {
                let ck = checkpoint::load(dir)?;
                if ck.model.config != model.config {
                    return Err(Stage2Error::Checkpoint { path: dir.to_path_buf(), message: "its model config differs from this run's".into() });
                }
                store = ck.store;
                let sizes: Vec<usize> = scopes.iter().map(|r| r.len()).collect();
                (checkpoint::load_optimizers(dir, &model, &sizes)?, ck.state.step)
            }
        };
        let train = demos.samples(Split::Train);
        let all_heldout = demos.samples(Split::Heldout);
        if train.is_empty() || all_heldout.is_empty() {
            return Err(Stage2Error::Data { path: config.data.demos[0].clone(), message: format!("{} training and {} held-out samples: both sides need some", train.len(), all_heldout.len()) });
        }
        let n = t.eval_samples.min(all_heldout.len());
        let heldout = (0..n).map(|i| all_heldout[i * all_heldout.len() / n]).collect();
        Ok(PostTrainer {
            config: config.clone(),
            model,
            store,
            optimizers,
            schedules,
            scopes,
            demos,
            codec,
            adapter,
            normalizer: stage1.normalizer,
            step,
            train,
            heldout,
            acts: WamActs::default(),
            scratch: WamScratch::default(),
        })
    }

    /// The losses of `x`; with `backward`, the gradients land in the store.
    fn losses(&mut self, x: &Batch, backward: bool) -> StreamLosses {
        let b = x.batch;
        let p = self.store.values();
        self.model.encode_text(p, &x.text_inputs(), Some(&x.state), b, &mut self.acts);
        self.model.forward(p, &x.inputs(), &mut self.acts);
        let (mut dv, mut dm, mut da) = (vec![], vec![], vec![]);
        let losses = StreamLosses {
            video: x.video.loss(&self.acts.video_future.out, &mut dv),
            motion: self.model.motion.as_ref().map(|_| x.motion.loss(self.acts.motion.velocity(), &mut dm)),
            action: x.action.loss(self.acts.action.velocity(), &mut da),
        };
        if backward {
            self.store.zero_grad();
            let (p, mut g) = self.store.split();
            let motion = losses.motion.map(|_| &dm[..]);
            self.model.backward(p, &mut g, &self.acts, &WamOutputGrads { video: &dv, motion, action: &da }, &mut self.scratch);
        }
        losses
    }

    /// Losses on the fixed held-out samples, flow times and noise seeded per chunk.
    pub fn heldout_check(&mut self) -> HeldoutReport {
        let samples = self.heldout.clone();
        let (mut sum, mut n) = (StreamLosses { motion: self.model.motion.as_ref().map(|_| 0.0), ..StreamLosses::default() }, 0.0f32);
        for (c, chunk) in samples.chunks(self.config.train.batch).enumerate() {
            let mut rng = InitRng::new(0x5747_0000 + c as u64);
            let x = Batch::build(self.demos, &self.normalizer, chunk, self.config.train.shifts, &mut rng);
            let l = self.losses(&x, false);
            let w = chunk.len() as f32;
            sum = StreamLosses { video: sum.video + w * l.video, motion: sum.motion.zip(l.motion).map(|(s, l)| s + w * l), action: sum.action + w * l.action };
            n += w;
        }
        self.acts = WamActs::default();
        let t = &self.config.train;
        let m = EvalModel { model: &self.model, store: &self.store, normalizer: &self.normalizer, codec: &self.codec, shifts: t.shifts, steps: 4 };
        let offline = offline_metrics(&m, self.demos, &samples[..t.eval_sampled.min(samples.len())], t.batch);
        HeldoutReport { step: self.step, losses: StreamLosses { video: sum.video / n, motion: sum.motion.map(|s| s / n), action: sum.action / n }, samples: samples.len(), offline }
    }

    fn actions(&self) -> ColumnStats {
        ColumnStats { names: self.demos.action_names.clone(), mean: self.demos.action_mean.clone(), std: self.demos.action_std.clone() }
    }
}

impl wbwam_train::Trainer for PostTrainer<'_> {
    type Error = Stage2Error;
    type Heldout = HeldoutReport;

    fn step(&self) -> u64 {
        self.step
    }

    fn train_step(&mut self) -> Result<StepFigures> {
        let t = &self.config.train;
        let mut rng = step_rng(t.seed, self.step);
        let n = self.train.len() as u32;
        let samples: Vec<(usize, usize)> = (0..t.batch).map(|_| self.train[rng.below(n) as usize]).collect();
        let x = Batch::build(self.demos, &self.normalizer, &samples, t.shifts, &mut rng);
        let losses = self.losses(&x, true);
        let loss = losses.total();
        if !loss.is_finite() {
            return Err(Stage2Error::NonFinite { step: self.step });
        }
        let names: Vec<&str> = self.model.parts().iter().map(|(name, _)| *name).collect();
        let mut extra: std::collections::BTreeMap<String, f64> = losses.named().into_iter().map(|(k, v)| (format!("loss/{k}"), v as f64)).collect();
        for (name, r) in names.iter().zip(&self.scopes) {
            let sq: f64 = self.store.grad[r.clone()].iter().map(|&g| (g as f64) * (g as f64)).sum();
            extra.insert(format!("grad_norm/{name}"), sq.sqrt());
        }
        let grad_norm = clip_grad_norm(&mut self.store.grad, self.config.train.clip);
        // The report's `lr` is the video and action experts' rate; each part's is in `lr/NAME`.
        let mut lr = 0.0;
        for (((opt, r), s), name) in self.optimizers.iter_mut().zip(&self.scopes).zip(&self.schedules).zip(&names) {
            let rate = s.at(self.step);
            opt.update(&mut self.store.data[r.clone()], &self.store.grad[r.clone()], rate);
            extra.insert(format!("lr/{name}"), rate as f64);
            if *name != "motion" {
                lr = rate;
            }
        }
        self.step += 1;
        Ok(StepFigures { loss, lr, grad_norm, extra })
    }

    fn heldout(&mut self) -> Result<(HeldoutReport, serde_json::Value)> {
        let h = self.heldout_check();
        let l = &h.losses;
        let o = &h.offline;
        // A figure the model has no stream for (the FastWAM-like model's motion) is left out.
        let mut line = serde_json::json!({
            "step": h.step, "heldout_loss": l.total(),
            "heldout/grip_accuracy": o.grip_accuracy, "heldout/mode_accuracy": o.mode_accuracy,
            "heldout/static_h16": o.static_h16, "heldout/static_h32": o.static_h32, "heldout/latent_psnr_db": o.latent_psnr_db,
        });
        for (name, loss) in l.named() {
            line[format!("heldout/{name}")] = serde_json::json!(loss);
        }
        for (key, v) in [("heldout/mpjre_h16", o.mpjre_h16), ("heldout/mpjre_h32", o.mpjre_h32)] {
            if let Some(v) = v {
                line[key] = serde_json::json!(v);
            }
        }
        for (g, e) in &o.action_error {
            line[format!("heldout/action_error/{g}")] = serde_json::json!(e);
        }
        Ok((h, line))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let state = TrainState { step: self.step, seed: self.config.train.seed };
        let actions = self.actions();
        let joints = self.model.state_token.as_ref().map(|_| &self.demos.joints);
        checkpoint::save(
            dir,
            &Contents { config: &self.config, model: &self.model, store: &self.store, optimizers: &self.optimizers, normalizer: &self.normalizer, actions: &actions, joints, codec: &self.codec, adapter: &self.adapter, state: &state },
        )
    }
}

/// Runs (or resumes) post-training to `config.train.steps`, writing `metrics.jsonl` and the
/// checkpoint under `config.train.out`.
pub fn posttrain(config: &Stage2Config, demos: &Demos, codec: PcaCodec, adapter: AdapterCheckpoint, resume: bool, on_event: &mut dyn FnMut(Event<'_>)) -> Result<RunSummary> {
    let out = &config.train.out;
    std::fs::create_dir_all(out).map_err(|source| Stage2Error::Io { path: out.clone(), source })?;
    let ck_dir = out.join("checkpoint");
    let metrics_path = out.join("metrics.jsonl");
    let (mut trainer, metrics) = if resume {
        let t = PostTrainer::new(config, demos, codec, adapter, Some(&ck_dir))?;
        let log = MetricsLog::resumed(&metrics_path, t.step)?;
        (t, log)
    } else {
        (PostTrainer::new(config, demos, codec, adapter, None)?, MetricsLog::fresh(&metrics_path)?)
    };
    let t = &config.train;
    let loop_config = LoopConfig { steps: t.steps, eval_every: t.eval_every, checkpoint_every: t.checkpoint_every };
    wbwam_train::run(&mut trainer, &loop_config, &metrics, &ck_dir, on_event)
}
