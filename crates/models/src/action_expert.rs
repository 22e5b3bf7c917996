//! The Action Expert: a flow-matching DiT over one chunk of robot actions (WholeBodyWAM III.D).
//!
//! ```text
//! x   = W_a (actions (B, steps, 34))                     Linear(34, D), no type embedding
//! e   = Linear(256,D) - SiLU - Linear(D,D) (sinusoid(1000 sigma))   its own timestep
//! e0  = SiLU - Linear(D,6D) (e)
//! ctx = Linear(Dt,D) - GELU(erf) - Linear(D,D) (text)    padding masked
//! x   = blocks(x, table_i + e0, ctx)                      1-D RoPE at positions first_position + k
//! out = Linear(D,34)(LN(x) * (1 + scale) + shift)         (shift, scale) = head_modulation + e
//! ```
//!
//! Action step k shares the temporal position of the Motion Expert's future frame k
//! (`first_position` = its history length), so the joint attention sees the two on one time
//! axis. The output is the flow velocity of the (z-scored) actions.

use serde::{Deserialize, Serialize};
use wbwam_engine::linear::Linear;
use wbwam_engine::norm::Segments;
use wbwam_engine::params::{Grads, ParamStore, ParamValues};
use wbwam_engine::rope::Rope;

use crate::conditioning::{Gelu, HeadActs, HeadScratch, OutputHead, Projection, ProjectionActs, SinusoidPrecision, TimestepActs, TimestepEmbedding};
use crate::dit::{backward_blocks, forward_blocks, BlockActs, BlockContext, BlockDims, BlockNames, BlockScratch, DitBlock};
use crate::init::{torch_defaults, ParamScope};
use crate::motion_expert::TextInputs;

/// Sizes of an Action Expert.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionExpertConfig {
    /// Floats per action (the G1 suite's 34-D table).
    pub action_dim: usize,
    /// Action steps per chunk.
    pub steps: usize,
    /// RoPE position of step 0 (the Motion Expert's history length).
    pub first_position: usize,
    /// Model width D_a.
    pub dim: usize,
    /// Number of blocks.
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
pub const PRESETS: [&str; 2] = ["cpu", "paper"];

impl ActionExpertConfig {
    /// A preset: `cpu` beside the `small` Motion Expert (4 blocks, 4 x 32 heads), `paper` beside
    /// the paper's (30 blocks, 24 x 128).
    pub fn preset(name: &str) -> Option<ActionExpertConfig> {
        let base = ActionExpertConfig {
            action_dim: 34,
            steps: 32,
            first_position: 16,
            dim: 128,
            depth: 4,
            heads: 4,
            head_dim: 32,
            ffn_dim: 512,
            text_dim: 384,
            freq_dim: 256,
            rope_theta: 10000.0,
            time_scale: 1000.0,
            eps: 1e-6,
        };
        Some(match name {
            "cpu" => base,
            "paper" => ActionExpertConfig { dim: 512, depth: 30, heads: 24, head_dim: 128, ffn_dim: 2048, text_dim: 4096, ..base },
            _ => return None,
        })
    }

    /// Number of trainable scalars, without allocating them.
    pub fn param_count(&self) -> usize {
        let (d, inner, f) = (self.dim, self.heads * self.head_dim, self.ffn_dim);
        let lin = |i: usize, o: usize| i * o + o;
        let attn = 3 * lin(d, inner) + lin(inner, d) + 2 * inner;
        let block = 2 * attn + 2 * d + lin(d, f) + lin(f, d) + 6 * d;
        lin(self.action_dim, d) + lin(self.text_dim, d) + lin(d, d) + lin(self.freq_dim, d) + lin(d, d) + lin(d, 6 * d) + self.depth * block + 2 * d + lin(d, self.action_dim)
    }

    fn block_dims(&self) -> BlockDims {
        BlockDims { dim: self.dim, heads: self.heads, head_dim: self.head_dim, ffn_dim: self.ffn_dim, eps: self.eps }
    }
}

/// What one forward pass reads.
pub struct ActionInputs<'a> {
    /// Batch size B.
    pub batch: usize,
    /// Noisy actions `(B, steps, action_dim)`, z-scored.
    pub noisy_actions: &'a [f32],
    /// Flow time per sample `(B)`, sigma = 1 is noise ([`crate::flow`]).
    pub sigma: &'a [f32],
}

/// The Action Expert's parameters (handles into a [`ParamStore`]).
#[derive(Clone, Debug)]
pub struct ActionExpert {
    /// Sizes.
    pub config: ActionExpertConfig,
    action_in: Linear,
    text_proj: Projection,
    time: TimestepEmbedding,
    /// The DiT blocks.
    pub blocks: Vec<DitBlock>,
    head: OutputHead,
    rope: Rope,
    /// The tensors this expert registered.
    pub scope: ParamScope,
}

/// Saved activations of a forward pass.
#[derive(Clone, Debug, Default)]
pub struct ActionActs {
    pub(crate) batch: usize,
    text_len: usize,
    segments: Segments,
    actions: Vec<f32>,
    pub(crate) tokens: Vec<f32>,
    pub(crate) time: TimestepActs,
    text: ProjectionActs,
    mask: Vec<bool>,
    pub(crate) blocks: Vec<BlockActs>,
    head: HeadActs,
}

impl ActionActs {
    /// Predicted velocity `(B, steps, action_dim)` of the last forward pass.
    pub fn velocity(&self) -> &[f32] {
        &self.head.out
    }
}

/// Gradient buffers of the backward pass.
#[derive(Clone, Debug, Default)]
pub struct ActionScratch {
    pub(crate) block: BlockScratch,
    head: HeadScratch,
    pub(crate) dx: Vec<f32>,
    pub(crate) dctx: Vec<f32>,
    d_e: Vec<f32>,
    pub(crate) d_e0: Vec<f32>,
    small: Vec<f32>,
    /// d(text context) `(B, L, text_dim)` of the last backward that asked for it.
    pub(crate) d_text: Vec<f32>,
}

impl ActionExpert {
    /// Registers `action_in`, `text_proj.{0,2}`, `time_embedding.{0,2}`, `time_projection.1`,
    /// `blocks.{i}`, `head_modulation`, `head` (under the store's prefix).
    pub fn new(config: ActionExpertConfig, store: &mut ParamStore) -> ActionExpert {
        let scope = ParamScope::open(store);
        let c = &config;
        let d = c.dim;
        let action_in = Linear::new(store, "action_in", c.action_dim, d);
        let text_proj = Projection::new(store, "text_proj", c.text_dim, d, Gelu::Erf);
        let time = TimestepEmbedding::new(store, d, c.freq_dim, c.time_scale, SinusoidPrecision::F32);
        let blocks = (0..c.depth).map(|i| DitBlock::new(store, &format!("blocks.{i}"), c.block_dims(), BlockNames::REFERENCE)).collect();
        let head = OutputHead::new(store, "head_modulation", &[2, d], "head", d, c.action_dim, c.eps);
        let rope = Rope::at_positions(c.first_position..c.first_position + c.steps, c.head_dim, c.rope_theta);
        let scope = scope.close(store);
        ActionExpert { config, action_in, text_proj, time, blocks, head, rope, scope }
    }

    /// PyTorch's default initialization ([`torch_defaults`]).
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        torch_defaults(store, &self.scope, self.config.dim, seed);
    }

    pub(crate) fn block_context<'a>(&'a self, a: &'a ActionActs) -> BlockContext<'a> {
        BlockContext { batch: a.batch, tokens: self.config.steps, segments: &a.segments, ctx: &a.text.out, ctx_tokens: a.text_len, ctx_mask: &a.mask, rope: &self.rope }
    }

    /// Projects the text and computes every block's cross-attention keys and values.
    pub fn encode_text(&self, p: ParamValues<'_>, text: &TextInputs<'_>, batch: usize, a: &mut ActionActs) {
        assert!(text.mask.chunks(text.len).all(|m| m.iter().any(|&v| v)), "every sample needs one real text token");
        let (steps, d) = (self.config.steps, self.config.dim);
        a.batch = batch;
        a.text_len = text.len;
        a.segments = Segments((0..batch).map(|b| b * steps..(b + 1) * steps).collect());
        a.mask = text.mask[..batch * text.len].to_vec();
        a.tokens.resize(batch * steps * d, 0.0);
        a.blocks.resize(self.config.depth, BlockActs::default());
        self.text_proj.forward(p, text.tokens, batch * text.len, &mut a.text);
        for (blk, ba) in self.blocks.iter().zip(a.blocks.iter_mut()) {
            blk.cross_attn.key_values(p, &a.text.out, batch * text.len, None, &mut ba.cross_kv);
        }
    }

    /// Forward pass after [`Self::encode_text`] (the expert alone, no joint attention).
    pub fn forward(&self, p: ParamValues<'_>, x: &ActionInputs<'_>, a: &mut ActionActs) {
        self.embed(p, x, a);
        let mut blocks = std::mem::take(&mut a.blocks);
        forward_blocks(&self.blocks, p, &self.block_context(a), &a.tokens, &a.time.e0, &mut blocks);
        a.blocks = blocks;
        self.head_forward(p, a);
    }

    /// Tokens `W_a actions` and the timestep rows (one per sample).
    pub(crate) fn embed(&self, p: ParamValues<'_>, x: &ActionInputs<'_>, a: &mut ActionActs) {
        assert_eq!(a.batch, x.batch, "encode_text was called for another batch size");
        let rows = x.batch * self.config.steps;
        a.actions.clear();
        a.actions.extend_from_slice(&x.noisy_actions[..rows * self.config.action_dim]);
        self.action_in.forward(p, &a.actions, rows, &mut a.tokens);
        self.time.forward(p, x.sigma, &mut a.time);
    }

    /// The output head on the last block's tokens.
    pub(crate) fn head_forward(&self, p: ParamValues<'_>, a: &mut ActionActs) {
        let last = &a.blocks[self.config.depth - 1].x_out;
        self.head.forward(p, last, &a.segments, &a.time.e, &mut a.head);
    }

    /// Backward from `d_velocity (B, steps, action_dim)` (the expert alone).
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &ActionActs, d_velocity: &[f32], s: &mut ActionScratch) {
        self.head_backward(p, g, a, d_velocity, s);
        backward_blocks(&self.blocks, p, g, &self.block_context(a), &a.blocks, &mut s.dx, &mut s.dctx, &mut s.d_e0, &mut s.block);
        self.embed_backward(p, g, a, false, s);
    }

    /// The head's backward: zeroes the scratch, then `s.dx` = d(last block output).
    pub(crate) fn head_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &ActionActs, d_velocity: &[f32], s: &mut ActionScratch) {
        let resize = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        resize(&mut s.dx, a.tokens.len());
        resize(&mut s.dctx, a.text.out.len());
        resize(&mut s.d_e, a.time.e.len());
        resize(&mut s.d_e0, a.time.e0.len());
        self.head.backward(p, g, &a.segments, &a.head, d_velocity, &mut s.dx, &mut s.d_e, &mut s.head);
    }

    /// From `s.dx` = d(tokens), `s.d_e0` and `s.dctx` to the embeddings' parameters (and
    /// `s.d_text` with `text_grad`: the text carries a trained state token).
    pub(crate) fn embed_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &ActionActs, text_grad: bool, s: &mut ActionScratch) {
        self.time.backward(p, g, &a.time, &mut s.d_e, &s.d_e0, &mut s.small);
        if text_grad {
            s.d_text.resize(a.batch * a.text_len * self.config.text_dim, 0.0);
        }
        self.text_proj.backward(p, g, &a.text, &s.dctx, text_grad.then_some(&mut s.d_text[..]), &mut s.small);
        self.action_in.backward(p, g, &a.actions, a.tokens.len() / self.config.dim, &s.dx, None, false);
    }
}
