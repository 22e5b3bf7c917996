//! Stage I: the language-conditioned Motion Expert, a flow-matching DiT over motion frames.
//!
//! Semantics follow `../shared/reference/motion_expert_torch.py` exactly (and its parameter
//! names, so weights load from the reference's `state_dict`):
//!
//! ```text
//! frames (B, 48, 63) = [history (B, 16, 63) ; x_sigma (B, 32, 63)]
//! x   = Linear(63,D) - GELU(erf) - Linear(D,D) (frames) + pos_emb[t] + type_emb[seg(t)]
//! e   = Linear(256,D) - SiLU - Linear(D,D) (sinusoid(1000 t))    t = 0 history, sigma future
//! e0  = SiLU - Linear(D,6D) (e)                                   shared by every block
//! ctx = Linear(Dt,D) - GELU(erf) - Linear(D,D) (text)             padding masked
//! x   = blocks(x, table_i + e0, ctx)                              see `dit`
//! out = Linear(D,63)(LN(x_future) * (1 + scale) + shift)          (shift, scale) = head_modulation + e
//! ```
//!
//! The output is the flow velocity `eps - x` of the 32 future frames (see `flow` for time).

use serde::{Deserialize, Serialize};
use wbwam_engine::norm::Segments;
use wbwam_engine::params::{Grads, ParamId, ParamStore, ParamValues};
use wbwam_engine::rope::Rope;

use crate::conditioning::{Gelu, HeadActs, HeadScratch, OutputHead, Projection, ProjectionActs, SinusoidPrecision, TimestepActs, TimestepEmbedding};
use crate::dit::{backward_blocks, forward_blocks, BlockActs, BlockContext, BlockDims, BlockNames, BlockScratch, DitBlock};
use crate::init::{torch_defaults, ParamScope};

/// Sizes and constants of a Motion Expert.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionExpertConfig {
    /// Floats per frame (21 joints x axis-angle).
    pub motion_dim: usize,
    /// History frames (clean conditioning).
    pub history: usize,
    /// Future frames (predicted).
    pub future: usize,
    /// Model width D.
    pub dim: usize,
    /// Number of DiT blocks.
    pub depth: usize,
    /// Attention heads.
    pub heads: usize,
    /// Width of one head.
    pub head_dim: usize,
    /// FFN hidden width.
    pub ffn_dim: usize,
    /// Width of the text encoder's token embeddings.
    pub text_dim: usize,
    /// Size of the sinusoidal timestep embedding.
    pub freq_dim: usize,
    /// RoPE base.
    pub rope_theta: f64,
    /// The flow time is multiplied by this before the sinusoid.
    pub time_scale: f32,
    /// LayerNorm/RMSNorm epsilon.
    pub eps: f32,
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 5] = ["tiny", "small", "paper", "reference-train", "reference-infer"];

impl MotionExpertConfig {
    /// The shared defaults: 16 + 32 frames of 63 floats, 384-d text (all-MiniLM-L6-v2).
    fn base(dim: usize, depth: usize, heads: usize, head_dim: usize, ffn_dim: usize) -> MotionExpertConfig {
        MotionExpertConfig {
            motion_dim: 63,
            history: 16,
            future: 32,
            dim,
            depth,
            heads,
            head_dim,
            ffn_dim,
            text_dim: 384,
            freq_dim: 256,
            rope_theta: 10000.0,
            time_scale: 1000.0,
            eps: 1e-6,
        }
    }

    /// [`Self::preset`], or an error naming the presets there are.
    pub fn named(name: &str) -> Result<MotionExpertConfig, crate::ModelsError> {
        Self::preset(name).ok_or_else(|| crate::ModelsError::UnknownPreset { name: name.to_string() })
    }

    /// A preset by name: `tiny` and `small` train on a 2-core CPU; `paper` is the paper's
    /// expert (30 blocks, D 512, 24 x 128 heads, umT5-XXL 4096-d text); `reference-train` and
    /// `reference-infer` are the PyTorch reference's benchmark configs.
    pub fn preset(name: &str) -> Option<MotionExpertConfig> {
        Some(match name {
            "tiny" => Self::base(64, 2, 4, 16, 256),
            "small" => Self::base(128, 4, 4, 32, 512),
            "paper" => MotionExpertConfig { text_dim: 4096, ..Self::base(512, 30, 24, 128, 2048) },
            "reference-train" => Self::base(256, 6, 4, 64, 1024),
            "reference-infer" => Self::base(512, 30, 8, 64, 2048),
            _ => return None,
        })
    }

    /// Tokens per sample (history + future).
    pub fn tokens(&self) -> usize {
        self.history + self.future
    }

    /// Attention inner width.
    pub fn inner(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Number of trainable scalars, without allocating them.
    pub fn param_count(&self) -> usize {
        let (d, m, inner, f) = (self.dim, self.motion_dim, self.inner(), self.ffn_dim);
        let lin = |i: usize, o: usize| i * o + o;
        let attn = 3 * lin(d, inner) + lin(inner, d) + 2 * inner;
        let block = 2 * attn + 2 * d + lin(d, f) + lin(f, d) + 6 * d;
        lin(m, d) + lin(d, d) + self.tokens() * d + 2 * d + lin(self.text_dim, d) + lin(d, d) + lin(self.freq_dim, d) + lin(d, d) + lin(d, 6 * d)
            + self.depth * block
            + 2 * d
            + lin(d, m)
    }

    fn block_dims(&self) -> BlockDims {
        BlockDims { dim: self.dim, heads: self.heads, head_dim: self.head_dim, ffn_dim: self.ffn_dim, eps: self.eps }
    }
}

/// The inputs of one forward pass.
pub struct MotionInputs<'a> {
    /// Batch size B.
    pub batch: usize,
    /// History frames `(B, history, 63)`, normalized.
    pub history: &'a [f32],
    /// Noisy future `x_sigma (B, future, 63)`.
    pub noisy_future: &'a [f32],
    /// Flow time per sample `(B)`, sigma = 1 is noise ([`crate::flow`]).
    pub sigma: &'a [f32],
}

/// The text context of a batch: token embeddings and their mask.
pub struct TextInputs<'a> {
    /// Token embeddings `(B, L, text_dim)`.
    pub tokens: &'a [f32],
    /// `(B, L)`, true for real tokens; every sample needs at least one.
    pub mask: &'a [bool],
    /// Tokens per sample L.
    pub len: usize,
}

/// The Motion Expert's parameters (handles into a [`ParamStore`]).
#[derive(Clone, Debug)]
pub struct MotionExpert {
    /// Sizes.
    pub config: MotionExpertConfig,
    frame_proj: Projection,
    pos_emb: ParamId,
    type_emb: ParamId,
    text_proj: Projection,
    time: TimestepEmbedding,
    /// The DiT blocks.
    pub blocks: Vec<DitBlock>,
    head: OutputHead,
    rope: Rope,
    /// The tensors this expert registered.
    pub scope: ParamScope,
}

/// Saved activations of a forward pass, allocated once per (batch, text length).
#[derive(Clone, Debug, Default)]
pub struct MotionActs {
    pub(crate) batch: usize,
    text_len: usize,
    /// Per sample: the history rows, then the future rows (one timestep each).
    segments: Segments,
    head_segments: Segments,
    frames: Vec<f32>,
    frame_proj: ProjectionActs,
    /// Token embedding `(B * tokens, D)`, the first block's input.
    pub(crate) tokens: Vec<f32>,
    /// Rows `2s` (t = 0, history) and `2s + 1` (sigma_s, future).
    pub(crate) time: TimestepActs,
    text: ProjectionActs,
    mask: Vec<bool>,
    pub(crate) blocks: Vec<BlockActs>,
    head_x: Vec<f32>,
    head_e: Vec<f32>,
    head: HeadActs,
}

impl MotionActs {
    /// Predicted velocity `(B, future, 63)` of the last forward pass.
    pub fn velocity(&self) -> &[f32] {
        &self.head.out
    }
}

/// Gradient buffers reused across backward passes.
#[derive(Clone, Debug, Default)]
pub struct MotionScratch {
    pub(crate) block: BlockScratch,
    head: HeadScratch,
    pub(crate) dx: Vec<f32>,
    pub(crate) dctx: Vec<f32>,
    d_e: Vec<f32>,
    pub(crate) d_e0: Vec<f32>,
    d_head_x: Vec<f32>,
    d_head_e: Vec<f32>,
    small: Vec<f32>,
    wide: Vec<f32>,
}

impl MotionExpert {
    /// Registers every tensor under the reference's `state_dict` names (in its order, which
    /// the seeded initialization follows).
    pub fn new(config: MotionExpertConfig, store: &mut ParamStore) -> MotionExpert {
        let scope = ParamScope::open(store);
        let c = &config;
        let d = c.dim;
        let frame_proj = Projection::new(store, "frame_proj", c.motion_dim, d, Gelu::Erf);
        let pos_emb = store.add("pos_emb", &[c.tokens(), d]);
        let type_emb = store.add("type_emb", &[2, d]);
        let text_proj = Projection::new(store, "text_proj", c.text_dim, d, Gelu::Erf);
        let time = TimestepEmbedding::new(store, d, c.freq_dim, c.time_scale, SinusoidPrecision::F32);
        let blocks = (0..c.depth).map(|i| DitBlock::new(store, &format!("blocks.{i}"), c.block_dims(), BlockNames::REFERENCE)).collect();
        let head = OutputHead::new(store, "head_modulation", &[2, d], "head", d, c.motion_dim, c.eps);
        let rope = Rope::new(c.tokens(), c.head_dim, c.rope_theta);
        let scope = scope.close(store);
        MotionExpert { config, frame_proj, pos_emb, type_emb, text_proj, time, blocks, head, rope, scope }
    }

    /// PyTorch's default initialization: Linear U(+-1/sqrt(fan_in)), embeddings N(0, 0.02^2),
    /// modulation tables N(0, 1/D), norm weights 1 and biases 0.
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        torch_defaults(store, &self.scope, self.config.dim, seed);
    }

    fn ensure_acts(&self, a: &mut MotionActs, batch: usize, text_len: usize) {
        if a.batch == batch && a.text_len == text_len && !a.blocks.is_empty() {
            return;
        }
        let c = &self.config;
        let (t, d, h) = (c.tokens(), c.dim, c.history);
        let n = batch * t;
        *a = MotionActs {
            batch,
            text_len,
            segments: Segments((0..batch).flat_map(|b| [b * t..b * t + h, b * t + h..(b + 1) * t]).collect()),
            head_segments: Segments((0..batch).map(|b| b * c.future..(b + 1) * c.future).collect()),
            frames: vec![0.0; n * c.motion_dim],
            tokens: vec![0.0; n * d],
            mask: vec![false; batch * text_len],
            blocks: vec![BlockActs::default(); c.depth],
            head_x: vec![0.0; batch * c.future * d],
            head_e: vec![0.0; batch * d],
            ..MotionActs::default()
        };
    }

    pub(crate) fn block_context<'a>(&'a self, a: &'a MotionActs) -> BlockContext<'a> {
        BlockContext { batch: a.batch, tokens: self.config.tokens(), segments: &a.segments, ctx: &a.text.out, ctx_tokens: a.text_len, ctx_mask: &a.mask, rope: &self.rope }
    }

    /// Projects the text and computes every block's cross-attention keys and values. Call once
    /// per text batch; Euler steps reuse it.
    pub fn encode_text(&self, p: ParamValues<'_>, text: &TextInputs<'_>, batch: usize, a: &mut MotionActs) {
        self.ensure_acts(a, batch, text.len);
        assert!(text.mask.chunks(text.len).all(|m| m.iter().any(|&v| v)), "every sample needs one real text token");
        let rows = batch * text.len;
        a.mask.copy_from_slice(&text.mask[..rows]);
        self.text_proj.forward(p, text.tokens, rows, &mut a.text);
        let mut blocks = std::mem::take(&mut a.blocks);
        let bc = self.block_context(a);
        for (blk, ba) in self.blocks.iter().zip(blocks.iter_mut()) {
            blk.cross_key_values(p, &bc, ba);
        }
        a.blocks = blocks;
    }

    /// Forward pass after [`Self::encode_text`]; the velocity is [`MotionActs::velocity`].
    pub fn forward(&self, p: ParamValues<'_>, x: &MotionInputs<'_>, a: &mut MotionActs) {
        self.embed(p, x, a);
        let mut blocks = std::mem::take(&mut a.blocks);
        forward_blocks(&self.blocks, p, &self.block_context(a), &a.tokens, &a.time.e0, &mut blocks);
        a.blocks = blocks;
        self.head_forward(p, a);
    }

    /// The tokens `a.tokens (B * tokens, D)` and the timestep rows `a.time` of the inputs.
    pub(crate) fn embed(&self, p: ParamValues<'_>, x: &MotionInputs<'_>, a: &mut MotionActs) {
        let c = &self.config;
        let (b, t, d, m, h) = (x.batch, c.tokens(), c.dim, c.motion_dim, c.history);
        assert_eq!(a.batch, b, "encode_text was called for another batch size");
        let n = b * t;
        for s in 0..b {
            let rows = &mut a.frames[s * t * m..(s + 1) * t * m];
            rows[..h * m].copy_from_slice(&x.history[s * h * m..(s + 1) * h * m]);
            rows[h * m..].copy_from_slice(&x.noisy_future[s * c.future * m..(s + 1) * c.future * m]);
        }
        self.frame_proj.forward(p, &a.frames, n, &mut a.frame_proj);
        a.tokens.copy_from_slice(&a.frame_proj.out);
        let (pos, typ) = (p.get(self.pos_emb), p.get(self.type_emb));
        for (r, row) in a.tokens.chunks_exact_mut(d).enumerate() {
            let tok = r % t;
            let seg = usize::from(tok >= h);
            for j in 0..d {
                row[j] += pos[tok * d + j] + typ[seg * d + j];
            }
        }
        // Timestep conditioning: row 2s is t = 0 (history), row 2s + 1 is sigma_s (future).
        let times: Vec<f32> = x.sigma.iter().flat_map(|&s| [0.0, s]).collect();
        self.time.forward(p, &times, &mut a.time);
    }

    /// The output head on the last block's future tokens; every future token carries e[s, future].
    pub(crate) fn head_forward(&self, p: ParamValues<'_>, a: &mut MotionActs) {
        let c = &self.config;
        let (t, d, h) = (c.tokens(), c.dim, c.history);
        let last = &a.blocks[c.depth - 1].x_out;
        for s in 0..a.batch {
            a.head_x[s * c.future * d..(s + 1) * c.future * d].copy_from_slice(&last[(s * t + h) * d..(s + 1) * t * d]);
            a.head_e[s * d..(s + 1) * d].copy_from_slice(&a.time.e[(2 * s + 1) * d..(2 * s + 2) * d]);
        }
        self.head.forward(p, &a.head_x, &a.head_segments, &a.head_e, &mut a.head);
    }

    /// Backward from `d_velocity (B, future, 63)`, accumulating into the store's gradients.
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &MotionActs, d_velocity: &[f32], s: &mut MotionScratch) {
        self.head_backward(p, g, a, d_velocity, s);
        backward_blocks(&self.blocks, p, g, &self.block_context(a), &a.blocks, &mut s.dx, &mut s.dctx, &mut s.d_e0, &mut s.block);
        self.embed_backward(p, g, a, s);
    }

    /// The head's backward: zeroes the scratch, then `s.dx` = d(last block output), `s.d_e` its
    /// part of d(e).
    pub(crate) fn head_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &MotionActs, d_velocity: &[f32], s: &mut MotionScratch) {
        let c = &self.config;
        let (b, t, d, h, f) = (a.batch, c.tokens(), c.dim, c.history, c.future);
        let resize = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        resize(&mut s.dx, b * t * d);
        resize(&mut s.dctx, b * a.text_len * d);
        resize(&mut s.d_e, 2 * b * d);
        resize(&mut s.d_e0, 2 * b * 6 * d);
        resize(&mut s.d_head_x, b * f * d);
        resize(&mut s.d_head_e, b * d);
        self.head.backward(p, g, &a.head_segments, &a.head, d_velocity, &mut s.d_head_x, &mut s.d_head_e, &mut s.head);
        for sm in 0..b {
            s.dx[(sm * t + h) * d..(sm + 1) * t * d].copy_from_slice(&s.d_head_x[sm * f * d..(sm + 1) * f * d]);
            s.d_e[(2 * sm + 1) * d..(2 * sm + 2) * d].copy_from_slice(&s.d_head_e[sm * d..(sm + 1) * d]);
        }
    }

    /// From `s.dx` = d(tokens), `s.d_e`, `s.d_e0` and `s.dctx` to the embeddings' parameters.
    pub(crate) fn embed_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &MotionActs, s: &mut MotionScratch) {
        let c = &self.config;
        let (t, d, h) = (c.tokens(), c.dim, c.history);
        self.time.backward(p, g, &a.time, &mut s.d_e, &s.d_e0, &mut s.small);
        // The text encoder is frozen: no gradient into the token embeddings.
        self.text_proj.backward(p, g, &a.text, &s.dctx, None, &mut s.wide);
        let dpos = g.get(self.pos_emb);
        for (r, row) in s.dx.chunks_exact(d).enumerate() {
            let tok = r % t;
            for j in 0..d {
                dpos[tok * d + j] += row[j];
            }
        }
        let dtyp = g.get(self.type_emb);
        for (r, row) in s.dx.chunks_exact(d).enumerate() {
            let seg = usize::from(r % t >= h);
            for j in 0..d {
                dtyp[seg * d + j] += row[j];
            }
        }
        self.frame_proj.backward(p, g, &a.frame_proj, &s.dx, None, &mut s.wide);
    }
}
