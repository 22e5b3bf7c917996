//! WholeBodyWAM (Stage II): the Video, Motion and Action experts joined layer by layer by
//! Mixture-of-Transformers attention ([`crate::mot`]; paper III.D, A.2).
//!
//! ```text
//! stream          tokens (CPU size)        what                                  expert   RoPE
//! video_current   16  (1 x 4 x 4)          latent of the current image, sigma 0   video    3-D, frame 0
//! video_future    128 (8 x 4 x 4)          latents of frames t+1..t+32, noised    video    3-D, frames 1..8
//! motion          48                       16 clean history + 32 noised future    motion   1-D, 0..48
//! action          32                       32 noised action steps                 action   1-D, 16..48
//! ```
//!
//! Action step k sits at the temporal position of motion future frame k. Which streams each
//! stream's queries see is data, [`AttentionPattern`] (the paper's: V0 sees V0; V1:H sees all
//! video; motion and action see V0, motion and action, never V1:H). Because V0 depends on V0
//! alone, deployment runs it once per query through every layer ([`WorldActionModel::prefill`])
//! and each Euler step joins motion and action to V0's cached keys and values
//! ([`WorldActionModel::denoise`]); V1:H is not computed there at all.
//!
//! The FastWAM-like model has no motion stream ([`AttentionPattern::without_motion`]) and gives
//! its experts what FastWAM gives its model instead: the robot's current joint positions as one
//! more token of every expert's text context ([`StateToken`], `state_token.` in the store).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use wbwam_engine::attention::block_mask;
use wbwam_engine::params::{Grads, ParamStore, ParamValues};

use crate::action_expert::{ActionActs, ActionExpert, ActionExpertConfig, ActionInputs, ActionScratch};
use crate::conditioning::{StateToken, StateTokenActs};
use crate::dit::{BlockActs, BlockScratch};
use crate::init::ParamScope;
use crate::mot::{joint_layers_backward, joint_layers_forward, JointActs, JointScratch, StreamGrads, StreamLayers};
use crate::motion_expert::{MotionActs, MotionExpert, MotionExpertConfig, MotionInputs, MotionScratch, TextInputs};
use crate::video_expert::{LatentGrid, VideoActs, VideoExpert, VideoExpertConfig, VideoInputs, VideoScratch};
use crate::ModelsError;

/// A token stream of the joint model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stream {
    /// V0: the current image's latent frame.
    VideoCurrent,
    /// V1:H: the future latent frames.
    VideoFuture,
    /// The motion frames (history and future).
    Motion,
    /// The action steps.
    Action,
}

impl Stream {
    /// Every stream, in token order.
    pub const ALL: [Stream; 4] = [Stream::VideoCurrent, Stream::VideoFuture, Stream::Motion, Stream::Action];

    /// The name in configs.
    pub fn name(self) -> &'static str {
        match self {
            Stream::VideoCurrent => "video_current",
            Stream::VideoFuture => "video_future",
            Stream::Motion => "motion",
            Stream::Action => "action",
        }
    }

    fn from_name(name: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Which streams each stream's queries see: `stream name -> [stream names]`, as a config table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct AttentionPattern(pub BTreeMap<String, Vec<String>>);

impl AttentionPattern {
    fn of(rows: &[(Stream, &[Stream])]) -> AttentionPattern {
        AttentionPattern(rows.iter().map(|(q, ks)| (q.name().to_string(), ks.iter().map(|k| k.name().to_string()).collect())).collect())
    }

    /// The paper's mask (FastWAM's `_build_mot_attention_mask` with a motion stream).
    pub fn paper() -> AttentionPattern {
        use Stream::*;
        AttentionPattern::of(&[(VideoCurrent, &[VideoCurrent]), (VideoFuture, &[VideoCurrent, VideoFuture]), (Motion, &[VideoCurrent, Motion, Action]), (Action, &[VideoCurrent, Motion, Action])])
    }

    /// The ablation `w/o Motion->Action`: action queries lose the motion keys, nothing else.
    pub fn without_motion_to_action() -> AttentionPattern {
        use Stream::*;
        AttentionPattern::of(&[(VideoCurrent, &[VideoCurrent]), (VideoFuture, &[VideoCurrent, VideoFuture]), (Motion, &[VideoCurrent, Motion, Action]), (Action, &[VideoCurrent, Action])])
    }

    /// The FastWAM-like model: no motion stream.
    pub fn without_motion() -> AttentionPattern {
        use Stream::*;
        AttentionPattern::of(&[(VideoCurrent, &[VideoCurrent]), (VideoFuture, &[VideoCurrent, VideoFuture]), (Action, &[VideoCurrent, Action])])
    }

    /// Checks the pattern against the model's streams; an error names the field.
    pub fn validate(&self, present: &[Stream]) -> Result<(), ModelsError> {
        let err = |q: &str, message: String| Err(ModelsError::Config { field: format!("attention.{q}"), message });
        let names: Vec<&str> = present.iter().map(|s| s.name()).collect();
        for (q, keys) in &self.0 {
            let Some(qs) = Stream::from_name(q).filter(|s| present.contains(s)) else {
                return err(q, format!("{q:?} is not a stream of this model (streams: {})", names.join(", ")));
            };
            for k in keys {
                let Some(ks) = Stream::from_name(k).filter(|s| present.contains(s)) else {
                    return err(q, format!("{k:?} is not a stream of this model (streams: {})", names.join(", ")));
                };
                if ks == Stream::VideoFuture && qs != Stream::VideoFuture {
                    return err(q, "only video_future may see video_future: deployment does not compute it".into());
                }
            }
            if !keys.iter().any(|k| k == q) {
                return err(q, format!("{q} must see itself"));
            }
            if qs == Stream::VideoCurrent && keys.len() != 1 {
                return err(q, "video_current must see only itself, so that deployment computes it once per query".into());
            }
        }
        if let Some(missing) = present.iter().find(|s| !self.0.contains_key(s.name())) {
            return err(missing.name(), "no entry: every stream needs the list of streams it sees".into());
        }
        Ok(())
    }

    fn sees(&self, query: Stream, key: Stream) -> bool {
        self.0.get(query.name()).is_some_and(|ks| ks.iter().any(|k| k == key.name()))
    }

    /// The dense `(query tokens, key tokens)` mask for streams in the given orders.
    pub fn dense(&self, queries: &[(Stream, usize)], keys: &[(Stream, usize)]) -> Vec<bool> {
        let allowed: Vec<bool> = queries.iter().flat_map(|(q, _)| keys.iter().map(move |(k, _)| self.sees(*q, *k))).collect();
        block_mask(&queries.iter().map(|q| q.1).collect::<Vec<_>>(), &keys.iter().map(|k| k.1).collect::<Vec<_>>(), &allowed)
    }
}

/// The latent video a sample carries, in latent cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatentShape {
    /// Latent rows (image height / 16).
    pub height: usize,
    /// Latent columns.
    pub width: usize,
    /// Future latent frames (a 32-step chunk at 4 frames a latent: 8).
    pub future_frames: usize,
}

/// The FastWAM-like model's state token: the robot state it reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateTokenConfig {
    /// Floats of the state (the G1's 29 joint positions).
    pub state_dim: usize,
}

/// Sizes of the joint model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WamConfig {
    /// The Video Expert.
    pub video: VideoExpertConfig,
    /// The Motion Expert (from a Stage I checkpoint); absent in the FastWAM-like model.
    pub motion: Option<MotionExpertConfig>,
    /// The Action Expert.
    pub action: ActionExpertConfig,
    /// The latent video per sample.
    pub latent: LatentShape,
    /// Which streams each stream sees.
    pub attention: AttentionPattern,
    /// The robot state as one more text token of every expert (the FastWAM-like model; it stands
    /// in for the motion stream).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_token: Option<StateTokenConfig>,
}

impl WamConfig {
    /// The CPU size: 128 x 128 images (8 x 8 latents), the `small` Motion Expert, and the
    /// video and action experts with its depth and heads.
    pub fn cpu() -> WamConfig {
        WamConfig {
            video: VideoExpertConfig::preset("cpu").expect("preset"),
            motion: Some(MotionExpertConfig::preset("small").expect("preset")),
            action: ActionExpertConfig::preset("cpu").expect("preset"),
            latent: LatentShape { height: 8, width: 8, future_frames: 8 },
            attention: AttentionPattern::paper(),
            state_token: None,
        }
    }

    /// The paper's full size: Wan2.2-TI2V-5B beside the `paper` Motion Expert (30 blocks, 24 x 128
    /// heads) and an Action Expert of its size, reading umT5-XXL's 4096-d text.
    pub fn full_size() -> WamConfig {
        let motion = MotionExpertConfig::preset("paper").expect("preset");
        WamConfig {
            video: VideoExpertConfig::preset("wan2.2-ti2v-5b").expect("preset"),
            action: ActionExpertConfig { text_dim: motion.text_dim, ..ActionExpertConfig::preset("paper").expect("preset") },
            motion: Some(motion),
            latent: LatentShape { height: 14, width: 14, future_frames: 8 },
            attention: AttentionPattern::paper(),
            state_token: None,
        }
    }

    /// The streams of this model, in token order.
    pub fn streams(&self) -> Vec<Stream> {
        Stream::ALL.into_iter().filter(|s| *s != Stream::Motion || self.motion.is_some()).collect()
    }

    /// Checks that the experts can be joined; an error names the field and both experts.
    pub fn validate(&self) -> Result<(), ModelsError> {
        self.video.validate()?;
        let bad = |field: &str, message: String| Err(ModelsError::Config { field: field.to_string(), message });
        let (v, a) = (&self.video, &self.action);
        let mut experts = vec![("video", v.depth, v.heads, v.head_dim, v.text_dim), ("action", a.depth, a.heads, a.head_dim, a.text_dim)];
        if let Some(m) = &self.motion {
            experts.insert(1, ("motion", m.depth, m.heads, m.head_dim, m.text_dim));
            if a.first_position != m.history || a.steps != m.future {
                return bad("action.first_position", format!("action steps {}..{} must lie on the motion future's frames {}..{}", a.first_position, a.first_position + a.steps, m.history, m.history + m.future));
            }
        }
        let (first, d0, h0, hd0, t0) = experts[0];
        for &(name, d, h, hd, t) in &experts[1..] {
            if d != d0 {
                return bad(&format!("{name}.depth"), format!("{first} has {d0} blocks and {name} {d}: the experts are joined layer by layer"));
            }
            if (h, hd) != (h0, hd0) {
                return bad(&format!("{name}.heads"), format!("{first} has {h0} x {hd0} heads and {name} {h} x {hd}: the joint attention needs one head geometry"));
            }
            if t != t0 {
                return bad(&format!("{name}.text_dim"), format!("{first} reads {t0}-d text and {name} {t}-d: one text encoder feeds every expert"));
            }
        }
        if self.state_token.is_some() && self.motion.is_some() {
            return bad("state_token", "the state token stands in for the motion stream: a model has one or the other".into());
        }
        if !self.latent.height.is_multiple_of(v.patch[1]) || !self.latent.width.is_multiple_of(v.patch[2]) || v.patch[0] != 1 {
            return bad("latent", format!("a {} x {} latent does not split into {:?} patches (one latent frame per token frame)", self.latent.height, self.latent.width, v.patch));
        }
        self.attention.validate(&self.streams())
    }

    /// Floating-point operations of one deployment query (2 per multiply-add of the matrix
    /// products, attention included; norms and activations left out): V0's `current_tokens`
    /// through every video layer once, then `euler_steps` steps of motion and action over V0's
    /// cached keys; every expert's cross-attention over `text_tokens` (and the state token, in a
    /// model with one; the video expert's over its `text_len`, as Wan pads).
    pub fn query_flops(&self, current_tokens: usize, text_tokens: usize, euler_steps: usize) -> f64 {
        // One block: n query rows, m keys, l text tokens; width d, inner i, FFN f.
        let block = |n: f64, m: f64, l: f64, d: f64, i: f64, f: f64| 2.0 * (4.0 * n * d * i + 2.0 * n * m * i + 2.0 * n * d * i + 2.0 * n * l * i + 2.0 * l * d * i + 2.0 * n * d * f);
        let v = &self.video;
        let n0 = current_tokens as f64;
        let patch = 2.0 * n0 * (v.in_channels * v.patch_cells() * v.dim) as f64;
        let prefill = patch + v.depth as f64 * block(n0, n0, v.text_len as f64, v.dim as f64, v.dim as f64, v.ffn_dim as f64);
        let a = &self.action;
        let state = self.state_token.as_ref().map_or(0.0, |s| 2.0 * (s.state_dim * v.text_dim) as f64);
        let l = (text_tokens + usize::from(self.state_token.is_some())) as f64;
        let mut step = 0.0;
        let mut active = a.steps as f64;
        let mut experts = vec![(a.steps as f64, a.dim, a.heads * a.head_dim, a.ffn_dim, a.depth, a.action_dim)];
        if let Some(m) = &self.motion {
            active += m.tokens() as f64;
            experts.push((m.tokens() as f64, m.dim, m.heads * m.head_dim, m.ffn_dim, m.depth, m.motion_dim));
        }
        for (n, d, i, f, depth, io) in experts {
            step += depth as f64 * block(n, n0 + active, l, d as f64, i as f64, f as f64) + 2.0 * 2.0 * n * (io * d) as f64;
        }
        state + prefill + euler_steps as f64 * step
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        let state = self.state_token.as_ref().map_or(0, |s| (s.state_dim + 1) * self.video.text_dim);
        self.video.param_count() + self.motion.as_ref().map_or(0, |m| m.param_count()) + self.action.param_count() + state
    }
}

/// The joint model: its experts in one store, under `video.`, `motion.`, `action.` (and the
/// FastWAM-like model's `state_token.`).
#[derive(Clone, Debug)]
pub struct WorldActionModel {
    /// Sizes.
    pub config: WamConfig,
    /// The Video Expert.
    pub video: VideoExpert,
    /// The Motion Expert, if the model has one.
    pub motion: Option<MotionExpert>,
    /// The Action Expert.
    pub action: ActionExpert,
    /// The state token, if the model has one.
    pub state_token: Option<StateToken>,
}

/// One training sample batch's inputs (all normalized; text apart, [`TextInputs`]).
pub struct WamInputs<'a> {
    /// Batch size B.
    pub batch: usize,
    /// The current image's latent `(B, C, 1, h, w)`, clean.
    pub current: &'a [f32],
    /// The future latents `(B, C, F, h, w)`, noised.
    pub future: &'a [f32],
    /// The video stream's flow time `(B)`.
    pub sigma_video: &'a [f32],
    /// History, noised future and flow time of the motion stream.
    pub motion: Option<MotionInputs<'a>>,
    /// Noised actions and flow time.
    pub action: ActionInputs<'a>,
}

/// The gradients of the loss with respect to each stream's output.
pub struct WamOutputGrads<'a> {
    /// d(video velocity) `(B, C, F, h, w)`.
    pub video: &'a [f32],
    /// d(motion velocity) `(B, 32, 63)`.
    pub motion: Option<&'a [f32]>,
    /// d(action velocity) `(B, 32, 34)`.
    pub action: &'a [f32],
}

/// Saved activations of the joint model.
#[derive(Clone, Debug, Default)]
pub struct WamActs {
    /// V0.
    pub video_current: VideoActs,
    /// V1:H; its `out` is the predicted video velocity.
    pub video_future: VideoActs,
    /// The motion stream.
    pub motion: MotionActs,
    /// The action stream.
    pub action: ActionActs,
    /// The text with the state token appended (a model with one).
    pub state_token: StateTokenActs,
    joint: Vec<JointActs>,
}

/// Gradient buffers of the joint model.
#[derive(Clone, Debug, Default)]
pub struct WamScratch {
    video_current: VideoScratch,
    video_future: VideoScratch,
    motion: MotionScratch,
    action: ActionScratch,
    joint: JointScratch,
}

impl WamScratch {
    /// d(loss)/d(future video latents) `(B, C, F, h, w)` of the last backward.
    pub fn d_future_latents(&self) -> &[f32] {
        &self.video_future.d_latents
    }
}

impl WorldActionModel {
    /// Validates the config and registers the experts' tensors.
    pub fn new(config: WamConfig, store: &mut ParamStore) -> Result<WorldActionModel, ModelsError> {
        config.validate()?;
        store.set_prefix("video.");
        let video = VideoExpert::new(config.video.clone(), store)?;
        store.set_prefix("motion.");
        let motion = config.motion.clone().map(|m| MotionExpert::new(m, store));
        store.set_prefix("action.");
        let action = ActionExpert::new(config.action.clone(), store);
        store.set_prefix("");
        let state_token = config.state_token.as_ref().map(|s| StateToken::new(store, "state_token", s.state_dim, config.video.text_dim));
        Ok(WorldActionModel { config, video, motion, action, state_token })
    }

    /// The model's parameter groups in store order, by their names in checkpoints (`video`,
    /// `motion`, `action`, `state_token`): each trains with an optimizer of its own.
    pub fn parts(&self) -> Vec<(&'static str, &ParamScope)> {
        let mut parts = vec![("video", &self.video.scope)];
        if let Some(m) = &self.motion {
            parts.push(("motion", &m.scope));
        }
        parts.push(("action", &self.action.scope));
        if let Some(t) = &self.state_token {
            parts.push(("state_token", &t.scope));
        }
        parts
    }

    /// Each expert's own initialization, seeded apart.
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        self.video.init(store, seed);
        if let Some(m) = &self.motion {
            m.init(store, seed + 1);
        }
        self.action.init(store, seed + 2);
        if let Some(t) = &self.state_token {
            t.init(store, seed + 3);
        }
    }

    fn grid(&self, frames: usize) -> LatentGrid {
        LatentGrid { frames, height: self.config.latent.height, width: self.config.latent.width }
    }

    fn tokens(&self, stream: Stream) -> usize {
        match stream {
            Stream::VideoCurrent => self.video.tokens(self.grid(1)),
            Stream::VideoFuture => self.video.tokens(self.grid(self.config.latent.future_frames)),
            Stream::Motion => self.config.motion.as_ref().map_or(0, |m| m.tokens()),
            Stream::Action => self.config.action.steps,
        }
    }

    /// Projects the text for every expert and computes their cross-attention keys and values.
    /// A model with a state token first appends it to every sample's text, from `state (B,
    /// state_dim)`, standardized (a model without one ignores `state`). The Video Expert reads
    /// the text as Wan does: zero-padded to its `text_len`, nothing masked.
    pub fn encode_text(&self, p: ParamValues<'_>, text: &TextInputs<'_>, state: Option<&[f32]>, batch: usize, a: &mut WamActs) {
        let Some(token) = &self.state_token else {
            return self.encode_context(p, text, batch, a);
        };
        let mut context = std::mem::take(&mut a.state_token);
        token.forward(p, text, state.expect("a model with a state token needs the robot state"), batch, &mut context);
        self.encode_context(p, &context.text(), batch, a);
        a.state_token = context;
    }

    /// [`Self::encode_text`] of the whole context (the text, and the state token if any).
    fn encode_context(&self, p: ParamValues<'_>, text: &TextInputs<'_>, batch: usize, a: &mut WamActs) {
        let (len, dt) = (self.config.video.text_len, self.config.video.text_dim);
        assert!(text.len <= len, "{} text tokens; the video expert reads at most {len}", text.len);
        let mut padded = vec![0.0; batch * len * dt];
        for b in 0..batch {
            for i in 0..text.len {
                if text.mask[b * text.len + i] {
                    padded[(b * len + i) * dt..(b * len + i + 1) * dt].copy_from_slice(&text.tokens[(b * text.len + i) * dt..(b * text.len + i + 1) * dt]);
                }
            }
        }
        self.video.encode_text(p, &padded, batch, &mut a.video_current);
        self.video.encode_text(p, &padded, batch, &mut a.video_future);
        if let Some(m) = &self.motion {
            m.encode_text(p, text, batch, &mut a.motion);
        }
        self.action.encode_text(p, text, batch, &mut a.action);
    }

    /// The embedding of V0 (`current (B, C, 1, h, w)`, sigma 0).
    fn embed_current(&self, p: ParamValues<'_>, batch: usize, current: &[f32], a: &mut VideoActs) {
        let zeros = vec![0.0; batch];
        self.video.embed(p, &VideoInputs { batch, grid: self.grid(1), latents: current, sigma: &zeros, first_frame: 0 }, a);
    }

    /// Training forward of every stream after [`Self::encode_text`]: the velocities land in
    /// `a.video_future.out`, `a.motion.velocity()`, `a.action.velocity()`.
    pub fn forward(&self, p: ParamValues<'_>, x: &WamInputs<'_>, a: &mut WamActs) {
        let b = x.batch;
        let frames = self.config.latent.future_frames;
        self.embed_current(p, b, x.current, &mut a.video_current);
        let sigma_frames: Vec<f32> = x.sigma_video.iter().flat_map(|&s| std::iter::repeat_n(s, frames)).collect();
        self.video.embed(p, &VideoInputs { batch: b, grid: self.grid(frames), latents: x.future, sigma: &sigma_frames, first_frame: 1 }, &mut a.video_future);
        if let (Some(m), Some(mx)) = (&self.motion, &x.motion) {
            m.embed(p, mx, &mut a.motion);
        }
        self.action.embed(p, &x.action, &mut a.action);
        self.run_layers(p, &self.config.streams(), &[], a);
        self.video.head_forward(p, self.grid(frames), &mut a.video_future);
        if let Some(m) = &self.motion {
            m.head_forward(p, &mut a.motion);
        }
        self.action.head_forward(p, &mut a.action);
    }

    /// Runs the joint layers over `active` streams (in token order), with `cached` streams'
    /// keys and values first. Each stream's per-layer activations are taken out of its expert's
    /// activations for the run and put back.
    fn run_layers(&self, p: ParamValues<'_>, active: &[Stream], cached: &[Stream], a: &mut WamActs) {
        let mut taken: Vec<Vec<BlockActs>> = active.iter().map(|s| std::mem::take(self.blocks_of(*s, a))).collect();
        let cached_acts: Vec<Vec<BlockActs>> = cached.iter().map(|s| std::mem::take(self.blocks_of(*s, a))).collect();
        let mut joint = std::mem::take(&mut a.joint);
        {
            let layers: Vec<StreamLayers<'_>> = active.iter().map(|s| self.stream_layers(*s, a)).collect();
            let queries: Vec<(Stream, usize)> = active.iter().map(|s| (*s, self.tokens(*s))).collect();
            let keys: Vec<(Stream, usize)> = cached.iter().map(|s| (*s, self.tokens(*s))).chain(queries.iter().copied()).collect();
            let mask = self.config.attention.dense(&queries, &keys);
            let cached_refs: Vec<(&[BlockActs], usize)> = cached_acts.iter().zip(cached).map(|(c, s)| (&c[..], self.tokens(*s))).collect();
            joint_layers_forward(p, &layers, &mut taken, &cached_refs, &mask, &mut joint);
        }
        a.joint = joint;
        for (s, blocks) in active.iter().zip(taken).chain(cached.iter().zip(cached_acts)) {
            *self.blocks_of(*s, a) = blocks;
        }
    }

    fn blocks_of<'a>(&self, s: Stream, a: &'a mut WamActs) -> &'a mut Vec<BlockActs> {
        match s {
            Stream::VideoCurrent => &mut a.video_current.blocks,
            Stream::VideoFuture => &mut a.video_future.blocks,
            Stream::Motion => &mut a.motion.blocks,
            Stream::Action => &mut a.action.blocks,
        }
    }

    fn stream_layers<'a>(&'a self, s: Stream, a: &'a WamActs) -> StreamLayers<'a> {
        match s {
            Stream::VideoCurrent => StreamLayers { blocks: &self.video.blocks, context: self.video.block_context(&a.video_current), x0: &a.video_current.tokens, e0: &a.video_current.time.e0 },
            Stream::VideoFuture => StreamLayers { blocks: &self.video.blocks, context: self.video.block_context(&a.video_future), x0: &a.video_future.tokens, e0: &a.video_future.time.e0 },
            Stream::Motion => {
                let m = self.motion.as_ref().expect("a motion stream needs the motion expert");
                StreamLayers { blocks: &m.blocks, context: m.block_context(&a.motion), x0: &a.motion.tokens, e0: &a.motion.time.e0 }
            }
            Stream::Action => StreamLayers { blocks: &self.action.blocks, context: self.action.block_context(&a.action), x0: &a.action.tokens, e0: &a.action.time.e0 },
        }
    }

    /// Backward of [`Self::forward`] from the loss's gradients with respect to the velocities.
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &WamActs, d: &WamOutputGrads<'_>, s: &mut WamScratch) {
        let frames = self.config.latent.future_frames;
        self.video.zero_scratch(&a.video_current, &mut s.video_current);
        self.video.head_backward(p, g, self.grid(frames), &a.video_future, d.video, &mut s.video_future);
        if let (Some(m), Some(dm)) = (&self.motion, d.motion) {
            m.head_backward(p, g, &a.motion, dm, &mut s.motion);
        }
        self.action.head_backward(p, g, &a.action, d.action, &mut s.action);

        let streams = self.config.streams();
        let mut grads: Vec<StreamGrads> = streams.iter().map(|st| take_grads(*st, s)).collect();
        {
            let layers: Vec<StreamLayers<'_>> = streams.iter().map(|st| self.stream_layers(*st, a)).collect();
            let acts: Vec<&[BlockActs]> = streams.iter().map(|st| &self.blocks_ref(*st, a)[..]).collect();
            joint_layers_backward(p, g, &layers, &acts, &a.joint, &mut grads, &mut s.joint);
        }
        for (st, gr) in streams.iter().zip(grads) {
            put_grads(*st, s, gr);
        }
        let text_grad = self.state_token.is_some();
        self.video.embed_backward(p, g, self.grid(1), &a.video_current, text_grad, &mut s.video_current);
        self.video.embed_backward(p, g, self.grid(frames), &a.video_future, text_grad, &mut s.video_future);
        if let Some(m) = &self.motion {
            m.embed_backward(p, g, &a.motion, &mut s.motion);
        }
        self.action.embed_backward(p, g, &a.action, text_grad, &mut s.action);
        if let Some(t) = &self.state_token {
            let len = self.config.video.text_len;
            t.backward(p, g, &a.state_token, &[(&s.video_current.d_text[..], len), (&s.video_future.d_text[..], len), (&s.action.d_text[..], a.state_token.len)]);
        }
    }

    fn blocks_ref<'a>(&self, s: Stream, a: &'a WamActs) -> &'a Vec<BlockActs> {
        match s {
            Stream::VideoCurrent => &a.video_current.blocks,
            Stream::VideoFuture => &a.video_future.blocks,
            Stream::Motion => &a.motion.blocks,
            Stream::Action => &a.action.blocks,
        }
    }

    /// Deployment, once per query after [`Self::encode_text`]: V0 through every layer alone;
    /// its per-layer keys and values stay in `a.video_current` for [`Self::denoise`].
    pub fn prefill(&self, p: ParamValues<'_>, batch: usize, current: &[f32], a: &mut WamActs) {
        self.embed_current(p, batch, current, &mut a.video_current);
        self.run_layers(p, &[Stream::VideoCurrent], &[], a);
    }

    /// Deployment, one Euler step: motion and action over V0's cached keys and values; the
    /// velocities land in `a.motion.velocity()` and `a.action.velocity()`.
    pub fn denoise(&self, p: ParamValues<'_>, motion: Option<&MotionInputs<'_>>, action: &ActionInputs<'_>, a: &mut WamActs) {
        if let (Some(m), Some(mx)) = (&self.motion, motion) {
            m.embed(p, mx, &mut a.motion);
        }
        self.action.embed(p, action, &mut a.action);
        let active: Vec<Stream> = self.config.streams().into_iter().filter(|s| matches!(s, Stream::Motion | Stream::Action)).collect();
        self.run_layers(p, &active, &[Stream::VideoCurrent], a);
        if let Some(m) = &self.motion {
            m.head_forward(p, &mut a.motion);
        }
        self.action.head_forward(p, &mut a.action);
    }
}

/// A stream's joint-layer gradient buffers in its expert's scratch.
fn grad_slots(s: Stream, w: &mut WamScratch) -> (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>, &mut BlockScratch) {
    match s {
        Stream::VideoCurrent => (&mut w.video_current.dx, &mut w.video_current.dctx, &mut w.video_current.d_e0, &mut w.video_current.block),
        Stream::VideoFuture => (&mut w.video_future.dx, &mut w.video_future.dctx, &mut w.video_future.d_e0, &mut w.video_future.block),
        Stream::Motion => (&mut w.motion.dx, &mut w.motion.dctx, &mut w.motion.d_e0, &mut w.motion.block),
        Stream::Action => (&mut w.action.dx, &mut w.action.dctx, &mut w.action.d_e0, &mut w.action.block),
    }
}

/// Moves a stream's joint-layer gradient buffers out of its expert's scratch.
fn take_grads(s: Stream, w: &mut WamScratch) -> StreamGrads {
    let (dx, dctx, d_e0, block) = grad_slots(s, w);
    StreamGrads { dx: std::mem::take(dx), dctx: std::mem::take(dctx), d_e0: std::mem::take(d_e0), scratch: std::mem::take(block) }
}

/// The inverse of [`take_grads`].
fn put_grads(s: Stream, w: &mut WamScratch, g: StreamGrads) {
    let (dx, dctx, d_e0, block) = grad_slots(s, w);
    (*dx, *dctx, *d_e0, *block) = (g.dx, g.dctx, g.d_e0, g.scratch);
}
