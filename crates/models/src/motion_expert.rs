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
use wbwam_engine::act::{gelu_erf_backward, gelu_erf_forward, silu_backward, silu_forward};
use wbwam_engine::linear::Linear;
use wbwam_engine::norm::{layer_norm_modulated_backward, layer_norm_modulated_forward, Segments};
use wbwam_engine::params::{Grads, ParamId, ParamStore, ParamValues};
use wbwam_engine::rope::Rope;

use crate::dit::{BlockActs, BlockContext, BlockDims, BlockScratch, DitBlock};
use crate::init::InitRng;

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
    frame_in: Linear,
    frame_out: Linear,
    pos_emb: ParamId,
    type_emb: ParamId,
    text_in: Linear,
    text_out: Linear,
    time_in: Linear,
    time_out: Linear,
    time_projection: Linear,
    /// The DiT blocks.
    pub blocks: Vec<DitBlock>,
    head_modulation: ParamId,
    head: Linear,
    rope: Rope,
}

/// Saved activations of a forward pass, allocated once per (batch, text length).
#[derive(Clone, Debug, Default)]
pub struct MotionActs {
    batch: usize,
    text_len: usize,
    segments: Segments,
    head_segments: Segments,
    frames: Vec<f32>,
    fp_pre: Vec<f32>,
    fp_act: Vec<f32>,
    /// Token embedding `(B * tokens, D)`, the first block's input.
    tokens: Vec<f32>,
    t_freq: Vec<f32>,
    te_pre: Vec<f32>,
    te_act: Vec<f32>,
    e: Vec<f32>,
    e_act: Vec<f32>,
    e0: Vec<f32>,
    text: Vec<f32>,
    mask: Vec<bool>,
    ctx_pre: Vec<f32>,
    ctx_act: Vec<f32>,
    ctx: Vec<f32>,
    blocks: Vec<BlockActs>,
    head_x: Vec<f32>,
    head_xhat: Vec<f32>,
    head_rstd: Vec<f32>,
    head_h: Vec<f32>,
    head_shift: Vec<f32>,
    head_scale: Vec<f32>,
    /// Predicted velocity `(B, future, 63)`.
    pub velocity: Vec<f32>,
}

/// Gradient buffers reused across backward passes.
#[derive(Clone, Debug, Default)]
pub struct MotionScratch {
    block: BlockScratch,
    dx: Vec<f32>,
    dctx: Vec<f32>,
    d_e: Vec<f32>,
    d_e0: Vec<f32>,
    d_head_h: Vec<f32>,
    d_head_x: Vec<f32>,
    d_head_shift: Vec<f32>,
    d_head_scale: Vec<f32>,
    d_small: Vec<f32>,
    d_wide: Vec<f32>,
}

impl MotionExpert {
    /// Registers every tensor under the reference's `state_dict` names.
    pub fn new(config: MotionExpertConfig, store: &mut ParamStore) -> MotionExpert {
        let c = &config;
        let d = c.dim;
        let frame_in = Linear::new(store, "frame_proj.0", c.motion_dim, d);
        let frame_out = Linear::new(store, "frame_proj.2", d, d);
        let pos_emb = store.add("pos_emb", &[c.tokens(), d]);
        let type_emb = store.add("type_emb", &[2, d]);
        let text_in = Linear::new(store, "text_proj.0", c.text_dim, d);
        let text_out = Linear::new(store, "text_proj.2", d, d);
        let time_in = Linear::new(store, "time_embedding.0", c.freq_dim, d);
        let time_out = Linear::new(store, "time_embedding.2", d, d);
        let time_projection = Linear::new(store, "time_projection.1", d, 6 * d);
        let blocks = (0..c.depth).map(|i| DitBlock::new(store, &format!("blocks.{i}"), c.block_dims())).collect();
        let head_modulation = store.add("head_modulation", &[2, d]);
        let head = Linear::new(store, "head", d, c.motion_dim);
        let rope = Rope::new(c.tokens(), c.head_dim, c.rope_theta);
        MotionExpert { config, frame_in, frame_out, pos_emb, type_emb, text_in, text_out, time_in, time_out, time_projection, blocks, head_modulation, head, rope }
    }

    /// PyTorch's default initialization: Linear U(+-1/sqrt(fan_in)), embeddings N(0, 0.02^2),
    /// modulation tables N(0, 1/D), norm weights 1 and biases 0.
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        let mut rng = InitRng::new(seed);
        let d = self.config.dim;
        for i in 0..store.entries().len() {
            let e = store.entries()[i].clone();
            let id = store.id(&e.name).expect("registered");
            let v = store.get_mut(id);
            if e.name.ends_with("modulation") {
                rng.normal(v, 1.0 / (d as f32).sqrt());
            } else if e.name == "pos_emb" || e.name == "type_emb" {
                rng.normal(v, 0.02);
            } else if e.name.contains("norm") {
                v.fill(if e.name.ends_with(".weight") { 1.0 } else { 0.0 });
            } else if e.name.ends_with(".weight") {
                let fan_in = e.shape[1];
                rng.uniform(v, 1.0 / (fan_in as f32).sqrt());
            } else {
                // A Linear bias: same bound as its weight's fan-in.
                let w = store.entries().iter().find(|w| w.name == e.name.replace(".bias", ".weight")).expect("bias has a weight");
                let fan_in = w.shape[1];
                rng.uniform(store.get_mut(id), 1.0 / (fan_in as f32).sqrt());
            }
        }
    }

    fn ensure_acts(&self, a: &mut MotionActs, batch: usize, text_len: usize) {
        if a.batch == batch && a.text_len == text_len && !a.velocity.is_empty() {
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
            fp_pre: vec![0.0; n * d],
            fp_act: vec![0.0; n * d],
            tokens: vec![0.0; n * d],
            t_freq: vec![0.0; 2 * batch * c.freq_dim],
            te_pre: vec![0.0; 2 * batch * d],
            te_act: vec![0.0; 2 * batch * d],
            e: vec![0.0; 2 * batch * d],
            e_act: vec![0.0; 2 * batch * d],
            e0: vec![0.0; 2 * batch * 6 * d],
            text: vec![0.0; batch * text_len * c.text_dim],
            mask: vec![false; batch * text_len],
            ctx_pre: vec![0.0; batch * text_len * d],
            ctx_act: vec![0.0; batch * text_len * d],
            ctx: vec![0.0; batch * text_len * d],
            blocks: vec![BlockActs::default(); c.depth],
            head_x: vec![0.0; batch * c.future * d],
            head_xhat: vec![0.0; batch * c.future * d],
            head_rstd: vec![0.0; batch * c.future],
            head_h: vec![0.0; batch * c.future * d],
            head_shift: vec![0.0; batch * d],
            head_scale: vec![0.0; batch * d],
            velocity: vec![0.0; batch * c.future * c.motion_dim],
        };
    }

    /// Projects the text and computes every block's cross-attention keys and values. Call once
    /// per text batch; Euler steps reuse it.
    pub fn encode_text(&self, p: ParamValues<'_>, text: &TextInputs<'_>, batch: usize, a: &mut MotionActs) {
        self.ensure_acts(a, batch, text.len);
        let c = &self.config;
        assert!(text.mask.chunks(text.len).all(|m| m.iter().any(|&v| v)), "every sample needs one real text token");
        let rows = batch * text.len;
        a.text.copy_from_slice(&text.tokens[..rows * c.text_dim]);
        a.mask.copy_from_slice(&text.mask[..rows]);
        self.text_in.forward(p, &a.text, rows, &mut a.ctx_pre);
        gelu_erf_forward(&a.ctx_pre, &mut a.ctx_act);
        self.text_out.forward(p, &a.ctx_act, rows, &mut a.ctx);
        let (ctx, mask, rope, segs) = (std::mem::take(&mut a.ctx), std::mem::take(&mut a.mask), &self.rope, a.segments.clone());
        let bc = BlockContext { batch, tokens: c.tokens(), segments: &segs, ctx: &ctx, ctx_tokens: text.len, ctx_mask: &mask, rope };
        for (blk, ba) in self.blocks.iter().zip(a.blocks.iter_mut()) {
            blk.cross_key_values(p, &bc, ba);
        }
        a.ctx = ctx;
        a.mask = mask;
    }

    /// Forward pass after [`Self::encode_text`]; the velocity lands in `a.velocity`.
    pub fn forward(&self, p: ParamValues<'_>, x: &MotionInputs<'_>, a: &mut MotionActs) {
        let c = &self.config;
        let (b, t, d, m, h) = (x.batch, c.tokens(), c.dim, c.motion_dim, c.history);
        assert_eq!(a.batch, b, "encode_text was called for another batch size");
        let n = b * t;
        for s in 0..b {
            let rows = &mut a.frames[s * t * m..(s + 1) * t * m];
            rows[..h * m].copy_from_slice(&x.history[s * h * m..(s + 1) * h * m]);
            rows[h * m..].copy_from_slice(&x.noisy_future[s * c.future * m..(s + 1) * c.future * m]);
        }
        // Tokens.
        self.frame_in.forward(p, &a.frames, n, &mut a.fp_pre);
        gelu_erf_forward(&a.fp_pre, &mut a.fp_act);
        let x0 = &mut a.tokens;
        self.frame_out.forward(p, &a.fp_act, n, x0);
        let (pos, typ) = (p.get(self.pos_emb), p.get(self.type_emb));
        for (r, row) in x0.chunks_exact_mut(d).enumerate() {
            let tok = r % t;
            let seg = usize::from(tok >= h);
            for j in 0..d {
                row[j] += pos[tok * d + j] + typ[seg * d + j];
            }
        }
        // Timestep conditioning: row 2s is t = 0 (history), row 2s + 1 is sigma_s (future).
        self.timestep_features(x.sigma, &mut a.t_freq);
        self.time_in.forward(p, &a.t_freq, 2 * b, &mut a.te_pre);
        silu_forward(&a.te_pre, &mut a.te_act);
        self.time_out.forward(p, &a.te_act, 2 * b, &mut a.e);
        silu_forward(&a.e, &mut a.e_act);
        self.time_projection.forward(p, &a.e_act, 2 * b, &mut a.e0);
        // Blocks.
        let (ctx, mask, segs) = (std::mem::take(&mut a.ctx), std::mem::take(&mut a.mask), a.segments.clone());
        let bc = BlockContext { batch: b, tokens: t, segments: &segs, ctx: &ctx, ctx_tokens: a.text_len, ctx_mask: &mask, rope: &self.rope };
        for i in 0..c.depth {
            // Block i reads block i - 1's output in place (or the token embedding).
            let (prev, rest) = a.blocks.split_at_mut(i);
            let x_in = prev.last().map_or(&a.tokens, |b| &b.x_out);
            let blk = &self.blocks[i];
            rest[0].modulation.from_table(p.get(blk.modulation), &a.e0, d);
            blk.forward(p, &bc, x_in, &mut rest[0]);
        }
        a.ctx = ctx;
        a.mask = mask;
        // Output head on the future tokens; every future token carries e[s, future].
        let last = &a.blocks[c.depth - 1].x_out;
        for s in 0..b {
            a.head_x[s * c.future * d..(s + 1) * c.future * d].copy_from_slice(&last[(s * t + h) * d..(s + 1) * t * d]);
        }
        let hm = p.get(self.head_modulation);
        for s in 0..b {
            let e = &a.e[(2 * s + 1) * d..(2 * s + 2) * d];
            for j in 0..d {
                a.head_shift[s * d + j] = hm[j] + e[j];
                a.head_scale[s * d + j] = hm[d + j] + e[j];
            }
        }
        layer_norm_modulated_forward(&a.head_x, d, c.eps, &a.head_segments, &a.head_shift, &a.head_scale, &mut a.head_xhat, &mut a.head_rstd, &mut a.head_h);
        self.head.forward(p, &a.head_h, b * c.future, &mut a.velocity);
    }

    /// `[cos(t w_j), sin(t w_j)]`, `w_j = 10000^(-j/half)`, `t = time_scale * {0, sigma}`, in
    /// f32 as the reference computes it. Output `(2B, freq_dim)`.
    fn timestep_features(&self, sigma: &[f32], out: &mut [f32]) {
        let half = self.config.freq_dim / 2;
        let log_period = -(10000.0f64.ln() as f32);
        for (s, &sg) in sigma.iter().enumerate() {
            for seg in 0..2 {
                let t = if seg == 0 { 0.0 } else { sg * self.config.time_scale };
                let row = &mut out[(2 * s + seg) * 2 * half..(2 * s + seg + 1) * 2 * half];
                for j in 0..half {
                    let w = (log_period * j as f32 / half as f32).exp();
                    let arg = t * w;
                    row[j] = arg.cos();
                    row[half + j] = arg.sin();
                }
            }
        }
    }

    /// Backward from `d_velocity (B, future, 63)`, accumulating into the store's gradients.
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &MotionActs, d_velocity: &[f32], s: &mut MotionScratch) {
        let c = &self.config;
        let (b, t, d, h, f) = (a.batch, c.tokens(), c.dim, c.history, c.future);
        let n = b * t;
        let rows_text = b * a.text_len;
        let resize = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        resize(&mut s.dx, n * d);
        resize(&mut s.dctx, rows_text * d);
        resize(&mut s.d_e, 2 * b * d);
        resize(&mut s.d_e0, 2 * b * 6 * d);
        resize(&mut s.d_head_h, b * f * d);
        resize(&mut s.d_head_x, b * f * d);
        resize(&mut s.d_head_shift, b * d);
        resize(&mut s.d_head_scale, b * d);

        // Head.
        self.head.backward(p, g, &a.head_h, b * f, d_velocity, Some(&mut s.d_head_h), false);
        layer_norm_modulated_backward(&s.d_head_h, &a.head_xhat, &a.head_rstd, d, &a.head_segments, &a.head_scale, &mut s.d_head_x, &mut s.d_head_shift, &mut s.d_head_scale);
        let dhm = g.get(self.head_modulation);
        for sm in 0..b {
            for j in 0..d {
                let (dsh, dsc) = (s.d_head_shift[sm * d + j], s.d_head_scale[sm * d + j]);
                dhm[j] += dsh;
                dhm[d + j] += dsc;
                s.d_e[(2 * sm + 1) * d + j] += dsh + dsc;
            }
        }
        for sm in 0..b {
            s.dx[(sm * t + h) * d..(sm + 1) * t * d].copy_from_slice(&s.d_head_x[sm * f * d..(sm + 1) * f * d]);
        }

        // Blocks, last to first.
        let bc = BlockContext { batch: b, tokens: t, segments: &a.segments, ctx: &a.ctx, ctx_tokens: a.text_len, ctx_mask: &a.mask, rope: &self.rope };
        for i in (0..c.depth).rev() {
            let blk = &self.blocks[i];
            blk.backward(p, g, &bc, &a.blocks[i], &mut s.dx, &mut s.dctx, &mut s.block);
            s.block.d_modulation.to_table_grad(g.get(blk.modulation), &mut s.d_e0, d);
        }

        // Timestep conditioning: e0 = Linear(SiLU(e)); e = Linear(SiLU(Linear(freq))).
        resize(&mut s.d_small, 2 * b * d);
        self.time_projection.backward(p, g, &a.e_act, 2 * b, &s.d_e0, Some(&mut s.d_small), false);
        silu_backward(&a.e, &mut s.d_small);
        for (de, v) in s.d_e.iter_mut().zip(&s.d_small) {
            *de += v;
        }
        self.time_out.backward(p, g, &a.te_act, 2 * b, &s.d_e, Some(&mut s.d_small), false);
        silu_backward(&a.te_pre, &mut s.d_small);
        self.time_in.backward(p, g, &a.t_freq, 2 * b, &s.d_small, None, false);

        // Text projection (the encoder is frozen: no gradient into the token embeddings).
        resize(&mut s.d_wide, rows_text * d);
        self.text_out.backward(p, g, &a.ctx_act, rows_text, &s.dctx, Some(&mut s.d_wide), false);
        gelu_erf_backward(&a.ctx_pre, &mut s.d_wide);
        self.text_in.backward(p, g, &a.text, rows_text, &s.d_wide, None, false);

        // Embeddings and frame projection.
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
        resize(&mut s.d_wide, n * d);
        self.frame_out.backward(p, g, &a.fp_act, n, &s.dx, Some(&mut s.d_wide), false);
        gelu_erf_backward(&a.fp_pre, &mut s.d_wide);
        self.frame_in.backward(p, g, &a.frames, n, &s.d_wide, None, false);
    }
}
