//! The Wan2.2-style DiT block, forward and backward, written once for every expert.
//!
//! ```text
//! h = LN(x) * (1 + scale_msa) + shift_msa            LN without affine
//! x = x + gate_msa * SelfAttn(h)                     RMSNorm on whole q and k, 1-D RoPE
//! x = x + CrossAttn(LN_affine(x), ctx, mask)         not modulated, not gated
//! h = LN(x) * (1 + scale_ffn) + shift_ffn
//! x = x + gate_ffn * FFN(h)                          Linear(D,F) - GELU(tanh) - Linear(F,D)
//! ```
//!
//! Tokens are rows of `(batch * tokens, D)`. Modulation comes per [`Segments`] row range (the
//! tokens of one sample that share a timestep), one [`Modulation`] row per segment.

use wbwam_engine::act::{gelu_tanh_backward, gelu_tanh_forward};
use wbwam_engine::attention::{attention_backward, attention_forward, AttentionShape, KeyMask};
use wbwam_engine::linear::Linear;
use wbwam_engine::norm::{
    gated_residual_backward, gated_residual_forward, layer_norm_affine_backward, layer_norm_affine_forward,
    layer_norm_modulated_backward, layer_norm_modulated_forward, rms_norm_backward, rms_norm_forward, Segments,
};
use wbwam_engine::parallel::add;
use wbwam_engine::params::{Grads, ParamId, ParamStore, ParamValues};
use wbwam_engine::rope::Rope;

/// Sizes of a DiT block.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlockDims {
    /// Model width D.
    pub dim: usize,
    /// Attention heads.
    pub heads: usize,
    /// Width of one head; the attention's inner width is `heads * head_dim`, independent of D.
    pub head_dim: usize,
    /// FFN hidden width F.
    pub ffn_dim: usize,
    /// LayerNorm and RMSNorm epsilon.
    pub eps: f32,
}

impl BlockDims {
    /// Attention inner width.
    pub fn inner(&self) -> usize {
        self.heads * self.head_dim
    }
}

/// Shift, scale and gate for one modulated sublayer; each `(segments, D)`.
#[derive(Clone, Debug, Default)]
pub struct Modulation {
    /// Added after normalization.
    pub shift: Vec<f32>,
    /// Multiplies the normalized input as `(1 + scale)`.
    pub scale: Vec<f32>,
    /// Multiplies the sublayer's output on the residual.
    pub gate: Vec<f32>,
}

impl Modulation {
    /// Zeroed, for `segments` rows of width `dim`.
    pub fn zeros(segments: usize, dim: usize) -> Modulation {
        Modulation { shift: vec![0.0; segments * dim], scale: vec![0.0; segments * dim], gate: vec![0.0; segments * dim] }
    }
}

/// The two modulations of a block, in the reference's row order of its (6, D) table:
/// shift_msa, scale_msa, gate_msa, shift_ffn, scale_ffn, gate_ffn.
#[derive(Clone, Debug, Default)]
pub struct BlockModulation {
    /// For the self-attention sublayer.
    pub msa: Modulation,
    /// For the FFN sublayer.
    pub ffn: Modulation,
}

impl BlockModulation {
    /// Zeroed.
    pub fn zeros(segments: usize, dim: usize) -> BlockModulation {
        BlockModulation { msa: Modulation::zeros(segments, dim), ffn: Modulation::zeros(segments, dim) }
    }

    /// `table (6, D) + e0 (segments, 6, D)`, split into named parts.
    pub fn from_table(&mut self, table: &[f32], e0: &[f32], dim: usize) {
        let parts: [&mut Vec<f32>; 6] =
            [&mut self.msa.shift, &mut self.msa.scale, &mut self.msa.gate, &mut self.ffn.shift, &mut self.ffn.scale, &mut self.ffn.gate];
        let segments = e0.len() / (6 * dim);
        for (r, part) in parts.into_iter().enumerate() {
            part.resize(segments * dim, 0.0);
            for s in 0..segments {
                let src = &e0[(s * 6 + r) * dim..(s * 6 + r + 1) * dim];
                let row = &table[r * dim..(r + 1) * dim];
                for ((o, a), b) in part[s * dim..(s + 1) * dim].iter_mut().zip(src).zip(row) {
                    *o = a + b;
                }
            }
        }
    }

    /// The backward of [`Self::from_table`]: `d_table += sum over segments`, `d_e0 += self`.
    pub fn to_table_grad(&self, d_table: &mut [f32], d_e0: &mut [f32], dim: usize) {
        let parts: [&Vec<f32>; 6] = [&self.msa.shift, &self.msa.scale, &self.msa.gate, &self.ffn.shift, &self.ffn.scale, &self.ffn.gate];
        for (r, part) in parts.into_iter().enumerate() {
            let segments = part.len() / dim;
            for s in 0..segments {
                let g = &part[s * dim..(s + 1) * dim];
                for j in 0..dim {
                    d_table[r * dim + j] += g[j];
                    d_e0[(s * 6 + r) * dim + j] += g[j];
                }
            }
        }
    }
}

/// Multi-head attention with RMSNorm on the whole q and k (across heads) and optional RoPE.
#[derive(Clone, Debug)]
pub struct Attention {
    /// D -> inner.
    pub q: Linear,
    /// D -> inner (from the context).
    pub k: Linear,
    /// D -> inner (from the context).
    pub v: Linear,
    /// inner -> D.
    pub o: Linear,
    /// RMSNorm weight on q (inner).
    pub norm_q: ParamId,
    /// RMSNorm weight on k (inner).
    pub norm_k: ParamId,
    dims: BlockDims,
}

/// Keys and values of an attention, from its context: kept across Euler steps for the text.
#[derive(Clone, Debug, Default)]
pub struct KeyValues {
    /// k before RMSNorm `(batch * tk, inner)`.
    pub k_lin: Vec<f32>,
    /// RMSNorm's 1/rms per key row.
    pub k_rinv: Vec<f32>,
    /// Normalized (and rotated, for self-attention) keys.
    pub k: Vec<f32>,
    /// Values.
    pub v: Vec<f32>,
}

impl KeyValues {
    fn new(rows: usize, inner: usize) -> KeyValues {
        KeyValues { k_lin: vec![0.0; rows * inner], k_rinv: vec![0.0; rows], k: vec![0.0; rows * inner], v: vec![0.0; rows * inner] }
    }
}

/// What one attention call reads: queries from `x (batch * tq, D)`, keys and values `kv` made
/// from `ctx (batch * tk, D)` by [`Attention::key_values`] (for self-attention `ctx` is `x`).
#[derive(Clone, Copy)]
pub struct AttentionInputs<'a> {
    /// Query rows.
    pub x: &'a [f32],
    /// Context rows the keys and values came from (read by the backward).
    pub ctx: &'a [f32],
    /// Samples.
    pub batch: usize,
    /// Query tokens per sample.
    pub tq: usize,
    /// Keys and values of `ctx`.
    pub kv: &'a KeyValues,
    /// Key tokens per sample.
    pub tk: usize,
    /// Key mask `(batch, tk)`, true for keys a query may see; `None`: all.
    pub mask: Option<&'a [bool]>,
    /// RoPE over the token positions (self-attention), applied to q and k.
    pub rope: Option<&'a Rope>,
}

/// Saved activations of one attention call.
#[derive(Clone, Debug, Default)]
pub struct AttentionActs {
    q_lin: Vec<f32>,
    q_rinv: Vec<f32>,
    /// Normalized (and rotated, for self-attention) queries `(batch * tq, inner)`.
    pub(crate) q: Vec<f32>,
    /// Probabilities `(batch, heads, tq, tk)`; empty when a joint attention keeps them.
    p: Vec<f32>,
    /// The attention's inner output `(batch * tq, inner)`, before the O projection.
    pub(crate) o: Vec<f32>,
    /// Output `(batch * tq, D)`.
    pub out: Vec<f32>,
}

impl AttentionActs {
    fn ensure(&mut self, n: usize, d: &BlockDims) {
        let inner = d.inner();
        for (buf, len) in [(&mut self.q_lin, n * inner), (&mut self.q_rinv, n), (&mut self.q, n * inner), (&mut self.o, n * inner), (&mut self.out, n * d.dim)] {
            if buf.len() != len {
                buf.resize(len, 0.0);
            }
        }
    }
}

impl Attention {
    /// Registers `{name}.q/k/v/o` and `{name}.norm_q/norm_k`.
    pub fn new(store: &mut ParamStore, name: &str, dims: BlockDims) -> Attention {
        let inner = dims.inner();
        Attention {
            q: Linear::new(store, &format!("{name}.q"), dims.dim, inner),
            k: Linear::new(store, &format!("{name}.k"), dims.dim, inner),
            v: Linear::new(store, &format!("{name}.v"), dims.dim, inner),
            o: Linear::new(store, &format!("{name}.o"), inner, dims.dim),
            norm_q: store.add(&format!("{name}.norm_q.weight"), &[inner]),
            norm_k: store.add(&format!("{name}.norm_k.weight"), &[inner]),
            dims,
        }
    }

    /// Keys and values from `ctx (rows, D)`; rotated by `rope` when given (self-attention).
    pub fn key_values(&self, p: ParamValues<'_>, ctx: &[f32], rows: usize, rope: Option<&Rope>, kv: &mut KeyValues) {
        let inner = self.dims.inner();
        if kv.v.len() != rows * inner {
            *kv = KeyValues::new(rows, inner);
        }
        self.k.forward(p, ctx, rows, &mut kv.k_lin);
        rms_norm_forward(&kv.k_lin, rows, inner, self.dims.eps, p.get(self.norm_k), &mut kv.k_rinv, &mut kv.k);
        if let Some(r) = rope {
            r.apply(&mut kv.k, self.dims.heads, false);
        }
        self.v.forward(p, ctx, rows, &mut kv.v);
    }

    /// Queries of `x (rows, D)` into `a.q`, rotated by `rope` when given.
    pub(crate) fn queries(&self, p: ParamValues<'_>, x: &[f32], rows: usize, rope: Option<&Rope>, a: &mut AttentionActs) {
        a.ensure(rows, &self.dims);
        self.q.forward(p, x, rows, &mut a.q_lin);
        rms_norm_forward(&a.q_lin, rows, self.dims.inner(), self.dims.eps, p.get(self.norm_q), &mut a.q_rinv, &mut a.q);
        if let Some(r) = rope {
            r.apply(&mut a.q, self.dims.heads, false);
        }
    }

    /// Attention of the queries of `inputs.x` over its precomputed keys and values.
    pub fn forward(&self, p: ParamValues<'_>, inputs: &AttentionInputs<'_>, a: &mut AttentionActs) {
        let AttentionInputs { x, batch, tq, kv, tk, mask, rope, .. } = *inputs;
        self.queries(p, x, batch * tq, rope, a);
        let shape = self.shape(batch, tq, tk);
        a.p.resize(batch * self.dims.heads * tq * tk, 0.0);
        attention_forward(shape, &a.q, &kv.k, &kv.v, mask.map_or(KeyMask::All, KeyMask::PerSample), &mut a.p, &mut a.o);
        self.o.forward(p, &a.o, batch * tq, &mut a.out);
    }

    fn shape(&self, batch: usize, tq: usize, tk: usize) -> AttentionShape {
        AttentionShape { batch, tq, tk, heads: self.dims.heads, head_dim: self.dims.head_dim }
    }

    /// Backward: writes `dx = d(x)` and adds `dctx += d(ctx)`; for self-attention (the context
    /// is `x`) the caller passes `None` and both parts land in `dx`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, inputs: &AttentionInputs<'_>, a: &AttentionActs, d_out: &[f32], dx: &mut [f32], dctx: Option<&mut [f32]>, scratch: &mut AttentionScratch) {
        let AttentionInputs { batch, tq, kv, tk, .. } = *inputs;
        self.backward_output(p, g, a, batch * tq, batch * tk, d_out, scratch);
        attention_backward(self.shape(batch, tq, tk), &a.q, &kv.k, &kv.v, &a.p, &scratch.d_o, &mut scratch.dq, &mut scratch.dk, &mut scratch.dv);
        self.backward_inputs(p, g, inputs, a, dx, dctx, scratch);
    }

    /// The O projection's backward: `scratch.d_o = d(inner output)` of `n` query rows (`m` key
    /// rows sizes the rest of the scratch).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_output(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &AttentionActs, n: usize, m: usize, d_out: &[f32], scratch: &mut AttentionScratch) {
        scratch.ensure(n, m, self.dims.inner());
        self.o.backward(p, g, &a.o, n, d_out, Some(&mut scratch.d_o), false);
    }

    /// From `scratch.dq, dk, dv` (gradients of the rotated, normalized q, k and of v) back to
    /// the inputs, as [`Self::backward`] writes them.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_inputs(&self, p: ParamValues<'_>, g: &mut Grads<'_>, inputs: &AttentionInputs<'_>, a: &AttentionActs, dx: &mut [f32], dctx: Option<&mut [f32]>, scratch: &mut AttentionScratch) {
        let AttentionInputs { x, ctx, batch, tq, kv, tk, rope, .. } = *inputs;
        let (n, m, inner) = (batch * tq, batch * tk, self.dims.inner());
        if let Some(r) = rope {
            r.apply(&mut scratch.dq, self.dims.heads, true);
            r.apply(&mut scratch.dk, self.dims.heads, true);
        }
        rms_norm_backward(&scratch.dq, &a.q_lin, &a.q_rinv, n, inner, p.get(self.norm_q), &mut scratch.dq_lin, g.get(self.norm_q));
        rms_norm_backward(&scratch.dk, &kv.k_lin, &kv.k_rinv, m, inner, p.get(self.norm_k), &mut scratch.dk_lin, g.get(self.norm_k));
        self.q.backward(p, g, x, n, &scratch.dq_lin, Some(dx), false);
        match dctx {
            Some(dc) => {
                self.k.backward(p, g, ctx, m, &scratch.dk_lin, Some(dc), true);
                self.v.backward(p, g, ctx, m, &scratch.dv, Some(dc), true);
            }
            None => {
                self.k.backward(p, g, ctx, m, &scratch.dk_lin, Some(dx), true);
                self.v.backward(p, g, ctx, m, &scratch.dv, Some(dx), true);
            }
        }
    }
}

/// Gradient buffers reused by every attention backward.
#[derive(Clone, Debug, Default)]
pub struct AttentionScratch {
    pub(crate) d_o: Vec<f32>,
    pub(crate) dq: Vec<f32>,
    pub(crate) dk: Vec<f32>,
    pub(crate) dv: Vec<f32>,
    dq_lin: Vec<f32>,
    dk_lin: Vec<f32>,
}

impl AttentionScratch {
    fn ensure(&mut self, n: usize, m: usize, inner: usize) {
        for (buf, len) in [(&mut self.d_o, n * inner), (&mut self.dq, n * inner), (&mut self.dq_lin, n * inner), (&mut self.dk, m * inner), (&mut self.dv, m * inner), (&mut self.dk_lin, m * inner)] {
            if buf.len() != len {
                buf.resize(len, 0.0);
            }
        }
    }
}

/// How a checkpoint format names two of a block's tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockNames {
    /// The affine LayerNorm before cross-attention: `norm2` (Motion Expert reference), `norm3` (Wan2.2).
    pub cross_norm: &'static str,
    /// The modulation table is `(1, 6, D)` (Wan2.2) rather than `(6, D)`.
    pub batched_modulation: bool,
}

impl BlockNames {
    /// The Motion Expert reference's names.
    pub const REFERENCE: BlockNames = BlockNames { cross_norm: "norm2", batched_modulation: false };
    /// Wan2.2's names.
    pub const WAN: BlockNames = BlockNames { cross_norm: "norm3", batched_modulation: true };
}

/// Runs `blocks` in order over `x0 (batch * tokens, D)`: block `i` reads block `i - 1`'s output,
/// its modulation is its table plus `e0 (segments, 6, D)`. `acts[i].cross_kv` must be set.
pub fn forward_blocks(blocks: &[DitBlock], p: ParamValues<'_>, c: &BlockContext<'_>, x0: &[f32], e0: &[f32], acts: &mut [BlockActs]) {
    for (i, blk) in blocks.iter().enumerate() {
        let (prev, rest) = acts.split_at_mut(i);
        let x_in = prev.last().map_or(x0, |b| &b.x_out);
        rest[0].modulation.from_table(p.get(blk.modulation), e0, blk.dims.dim);
        blk.forward(p, c, x_in, &mut rest[0]);
    }
}

/// The backward of [`forward_blocks`]: `dx` holds d(last output) on entry and d(x0) on return;
/// `dctx += d(ctx)`, `d_e0 += d(e0)`.
#[allow(clippy::too_many_arguments)]
pub fn backward_blocks(blocks: &[DitBlock], p: ParamValues<'_>, g: &mut Grads<'_>, c: &BlockContext<'_>, acts: &[BlockActs], dx: &mut [f32], dctx: &mut [f32], d_e0: &mut [f32], s: &mut BlockScratch) {
    for (blk, a) in blocks.iter().zip(acts).rev() {
        blk.backward(p, g, c, a, dx, dctx, s);
        s.d_modulation.to_table_grad(g.get(blk.modulation), d_e0, blk.dims.dim);
    }
}

/// One DiT block's parameters.
#[derive(Clone, Debug)]
pub struct DitBlock {
    /// Self-attention over the tokens (with RoPE).
    pub self_attn: Attention,
    /// LayerNorm with affine before cross-attention: weight, bias (D).
    pub norm2_weight: ParamId,
    /// Bias of that LayerNorm.
    pub norm2_bias: ParamId,
    /// Cross-attention to the context (text tokens).
    pub cross_attn: Attention,
    /// FFN up-projection D -> F.
    pub ffn_up: Linear,
    /// FFN down-projection F -> D.
    pub ffn_down: Linear,
    /// Learnable (6, D) modulation table added to the shared timestep projection.
    pub modulation: ParamId,
    /// Sizes.
    pub dims: BlockDims,
}

/// What one block call reads besides its input.
pub struct BlockContext<'a> {
    /// Batch size.
    pub batch: usize,
    /// Tokens per sample.
    pub tokens: usize,
    /// Modulation row ranges (one per sample and timestep).
    pub segments: &'a Segments,
    /// Context rows `(batch * ctx_tokens, D)` (projected text).
    pub ctx: &'a [f32],
    /// Context tokens per sample.
    pub ctx_tokens: usize,
    /// Context key mask `(batch, ctx_tokens)`, true for real tokens.
    pub ctx_mask: &'a [bool],
    /// RoPE over the token positions.
    pub rope: &'a Rope,
}

impl BlockContext<'_> {
    /// Self-attention of `h (batch * tokens, D)` over its own keys and values, with RoPE.
    fn self_inputs<'b>(&'b self, h: &'b [f32], kv: &'b KeyValues) -> AttentionInputs<'b> {
        AttentionInputs { x: h, ctx: h, batch: self.batch, tq: self.tokens, kv, tk: self.tokens, mask: None, rope: Some(self.rope) }
    }

    /// Cross-attention of `h (batch * tokens, D)` over the context's keys and values, masked.
    fn cross_inputs<'b>(&'b self, h: &'b [f32], kv: &'b KeyValues) -> AttentionInputs<'b> {
        AttentionInputs { x: h, ctx: self.ctx, batch: self.batch, tq: self.tokens, kv, tk: self.ctx_tokens, mask: Some(self.ctx_mask), rope: None }
    }
}

/// Saved activations of one block (all `(batch * tokens, D)` unless noted). The block's input
/// is the previous block's `x_out` (or the token embedding), passed in, not copied.
#[derive(Clone, Debug, Default)]
pub struct BlockActs {
    ln1_xhat: Vec<f32>,
    ln1_rstd: Vec<f32>,
    h1: Vec<f32>,
    pub(crate) self_kv: KeyValues,
    pub(crate) self_attn: AttentionActs,
    x1: Vec<f32>,
    ln2_xhat: Vec<f32>,
    ln2_rstd: Vec<f32>,
    h2: Vec<f32>,
    /// Cross-attention keys/values from the context (constant across Euler steps).
    pub cross_kv: KeyValues,
    cross_attn: AttentionActs,
    x2: Vec<f32>,
    ln3_xhat: Vec<f32>,
    ln3_rstd: Vec<f32>,
    h3: Vec<f32>,
    ffn_pre: Vec<f32>,
    ffn_act: Vec<f32>,
    ffn_out: Vec<f32>,
    /// Block output.
    pub x_out: Vec<f32>,
    /// This block's modulation (table + shared projection).
    pub modulation: BlockModulation,
}

impl BlockActs {
    fn ensure(&mut self, n: usize, d: &BlockDims) {
        let (dim, f) = (d.dim, d.ffn_dim);
        for (buf, len) in [
            (&mut self.ln1_xhat, n * dim),
            (&mut self.ln1_rstd, n),
            (&mut self.h1, n * dim),
            (&mut self.x1, n * dim),
            (&mut self.ln2_xhat, n * dim),
            (&mut self.ln2_rstd, n),
            (&mut self.h2, n * dim),
            (&mut self.x2, n * dim),
            (&mut self.ln3_xhat, n * dim),
            (&mut self.ln3_rstd, n),
            (&mut self.h3, n * dim),
            (&mut self.ffn_pre, n * f),
            (&mut self.ffn_act, n * f),
            (&mut self.ffn_out, n * dim),
            (&mut self.x_out, n * dim),
        ] {
            if buf.len() != len {
                buf.resize(len, 0.0);
            }
        }
    }
}

/// Gradient buffers reused by every block backward.
#[derive(Clone, Debug, Default)]
pub struct BlockScratch {
    pub(crate) attn: AttentionScratch,
    d_branch: Vec<f32>,
    d_h: Vec<f32>,
    d_ffn: Vec<f32>,
    /// Gradient of this block's modulation.
    pub d_modulation: BlockModulation,
}

impl DitBlock {
    /// Registers `{name}.self_attn`, `{name}.{cross_norm}`, `{name}.cross_attn`, `{name}.ffn.0/2`,
    /// `{name}.modulation`, under `names`' conventions.
    pub fn new(store: &mut ParamStore, name: &str, dims: BlockDims, names: BlockNames) -> DitBlock {
        let self_attn = Attention::new(store, &format!("{name}.self_attn"), dims);
        let norm2_weight = store.add(&format!("{name}.{}.weight", names.cross_norm), &[dims.dim]);
        let norm2_bias = store.add(&format!("{name}.{}.bias", names.cross_norm), &[dims.dim]);
        let cross_attn = Attention::new(store, &format!("{name}.cross_attn"), dims);
        let ffn_up = Linear::new(store, &format!("{name}.ffn.0"), dims.dim, dims.ffn_dim);
        let ffn_down = Linear::new(store, &format!("{name}.ffn.2"), dims.ffn_dim, dims.dim);
        let modulation = if names.batched_modulation { store.add(&format!("{name}.modulation"), &[1, 6, dims.dim]) } else { store.add(&format!("{name}.modulation"), &[6, dims.dim]) };
        DitBlock { self_attn, norm2_weight, norm2_bias, cross_attn, ffn_up, ffn_down, modulation, dims }
    }

    /// Cross-attention keys and values for a context; compute once per context.
    pub fn cross_key_values(&self, p: ParamValues<'_>, c: &BlockContext<'_>, a: &mut BlockActs) {
        self.cross_attn.key_values(p, c.ctx, c.batch * c.ctx_tokens, None, &mut a.cross_kv);
    }

    /// Forward of `x_in (batch * tokens, D)` into `a.x_out`; `a.modulation` and `a.cross_kv`
    /// must be set. The self-attention sees this block's own tokens, all of them.
    pub fn forward(&self, p: ParamValues<'_>, c: &BlockContext<'_>, x_in: &[f32], a: &mut BlockActs) {
        self.self_attention_inputs(p, c, x_in, a);
        let shape = self.self_attn.shape(c.batch, c.tokens, c.tokens);
        a.self_attn.p.resize(c.batch * self.dims.heads * c.tokens * c.tokens, 0.0);
        attention_forward(shape, &a.self_attn.q, &a.self_kv.k, &a.self_kv.v, KeyMask::All, &mut a.self_attn.p, &mut a.self_attn.o);
        self.finish(p, c, x_in, a);
    }

    /// The first part of [`Self::forward`]: `h1 = LN(x_in) * (1 + scale) + shift`, then the
    /// self-attention's queries (`a.self_attn.q`), keys and values (`a.self_kv`) of `h1`.
    pub(crate) fn self_attention_inputs(&self, p: ParamValues<'_>, c: &BlockContext<'_>, x_in: &[f32], a: &mut BlockActs) {
        let d = self.dims;
        let n = c.batch * c.tokens;
        a.ensure(n, &d);
        let m = &a.modulation;
        layer_norm_modulated_forward(x_in, d.dim, d.eps, c.segments, &m.msa.shift, &m.msa.scale, &mut a.ln1_xhat, &mut a.ln1_rstd, &mut a.h1);
        self.self_attn.key_values(p, &a.h1, n, Some(c.rope), &mut a.self_kv);
        self.self_attn.queries(p, &a.h1, n, Some(c.rope), &mut a.self_attn);
    }

    /// The rest of [`Self::forward`] once the self-attention's inner output `a.self_attn.o` is
    /// there: the O projection and gate, cross-attention, the FFN.
    pub(crate) fn finish(&self, p: ParamValues<'_>, c: &BlockContext<'_>, x_in: &[f32], a: &mut BlockActs) {
        let d = self.dims;
        let n = c.batch * c.tokens;
        self.self_attn.o.forward(p, &a.self_attn.o, n, &mut a.self_attn.out);
        gated_residual_forward(x_in, &a.self_attn.out, d.dim, c.segments, &a.modulation.msa.gate, &mut a.x1);

        layer_norm_affine_forward(&a.x1, n, d.dim, d.eps, p.get(self.norm2_weight), p.get(self.norm2_bias), &mut a.ln2_xhat, &mut a.ln2_rstd, &mut a.h2);
        self.cross_attn.forward(p, &c.cross_inputs(&a.h2, &a.cross_kv), &mut a.cross_attn);
        add(&a.x1, &a.cross_attn.out, &mut a.x2);

        let m = &a.modulation;
        layer_norm_modulated_forward(&a.x2, d.dim, d.eps, c.segments, &m.ffn.shift, &m.ffn.scale, &mut a.ln3_xhat, &mut a.ln3_rstd, &mut a.h3);
        self.ffn_up.forward(p, &a.h3, n, &mut a.ffn_pre);
        gelu_tanh_forward(&a.ffn_pre, &mut a.ffn_act);
        self.ffn_down.forward(p, &a.ffn_act, n, &mut a.ffn_out);
        gated_residual_forward(&a.x2, &a.ffn_out, d.dim, c.segments, &a.modulation.ffn.gate, &mut a.x_out);
    }

    /// Backward: `dx` holds d(x_out) on entry and d(x_in) on return; `dctx += d(ctx)`;
    /// `s.d_modulation` receives d(modulation) (the caller folds it into the table and e0).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, c: &BlockContext<'_>, a: &BlockActs, dx: &mut [f32], dctx: &mut [f32], s: &mut BlockScratch) {
        self.backward_finish(p, g, c, a, dx, dctx, s);
        let shape = self.self_attn.shape(c.batch, c.tokens, c.tokens);
        let t = &mut s.attn;
        attention_backward(shape, &a.self_attn.q, &a.self_kv.k, &a.self_kv.v, &a.self_attn.p, &t.d_o, &mut t.dq, &mut t.dk, &mut t.dv);
        self.backward_self_attention_inputs(p, g, c, a, dx, s);
    }

    /// The backward of [`Self::finish`]: `dx` holds d(x_out) on entry and the residual part of
    /// d(x_in) on return; `s.attn.d_o` receives d(self-attention inner output).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_finish(&self, p: ParamValues<'_>, g: &mut Grads<'_>, c: &BlockContext<'_>, a: &BlockActs, dx: &mut [f32], dctx: &mut [f32], s: &mut BlockScratch) {
        let d = self.dims;
        let n = c.batch * c.tokens;
        for buf in [&mut s.d_branch, &mut s.d_h] {
            buf.resize(n * d.dim, 0.0);
        }
        s.d_ffn.resize(n * d.ffn_dim, 0.0);
        if s.d_modulation.msa.shift.len() != c.segments.len() * d.dim {
            s.d_modulation = BlockModulation::zeros(c.segments.len(), d.dim);
        }
        let m = &a.modulation;
        let dm = &mut s.d_modulation;

        // x_out = x2 + gate_ffn * ffn_out
        gated_residual_backward(dx, &a.ffn_out, d.dim, c.segments, &m.ffn.gate, &mut s.d_branch, &mut dm.ffn.gate);
        self.ffn_down.backward(p, g, &a.ffn_act, n, &s.d_branch, Some(&mut s.d_ffn), false);
        gelu_tanh_backward(&a.ffn_pre, &mut s.d_ffn);
        self.ffn_up.backward(p, g, &a.h3, n, &s.d_ffn, Some(&mut s.d_h), false);
        layer_norm_modulated_backward(&s.d_h, &a.ln3_xhat, &a.ln3_rstd, d.dim, c.segments, &m.ffn.scale, dx, &mut dm.ffn.shift, &mut dm.ffn.scale);

        // x2 = x1 + cross(LN_affine(x1)); dx now holds d(x2)
        self.cross_attn.backward(p, g, &c.cross_inputs(&a.h2, &a.cross_kv), &a.cross_attn, dx, &mut s.d_h, Some(dctx), &mut s.attn);
        let (dw, db) = g.pair(self.norm2_weight, self.norm2_bias);
        layer_norm_affine_backward(&s.d_h, &a.ln2_xhat, &a.ln2_rstd, n, d.dim, p.get(self.norm2_weight), dx, dw, db);

        // x1 = x_in + gate_msa * O(attention); dx now holds d(x1)
        gated_residual_backward(dx, &a.self_attn.out, d.dim, c.segments, &m.msa.gate, &mut s.d_branch, &mut dm.msa.gate);
        self.self_attn.backward_output(p, g, &a.self_attn, n, n, &s.d_branch, &mut s.attn);
    }

    /// From `s.attn.dq, dk, dv` (the self-attention's gradients) back to `x_in`: `dx += ...`.
    pub(crate) fn backward_self_attention_inputs(&self, p: ParamValues<'_>, g: &mut Grads<'_>, c: &BlockContext<'_>, a: &BlockActs, dx: &mut [f32], s: &mut BlockScratch) {
        let d = self.dims;
        self.self_attn.backward_inputs(p, g, &c.self_inputs(&a.h1, &a.self_kv), &a.self_attn, &mut s.d_h, None, &mut s.attn);
        let dm = &mut s.d_modulation;
        layer_norm_modulated_backward(&s.d_h, &a.ln1_xhat, &a.ln1_rstd, d.dim, c.segments, &a.modulation.msa.scale, dx, &mut dm.msa.shift, &mut dm.msa.scale);
    }
}
