//! Mixture-of-Transformers: experts joined layer by layer at self-attention (WholeBodyWAM III.D).
//!
//! A *stream* is a run of tokens one expert processes (the video expert's current frame, its
//! future frames, the motion frames, the action steps). At a joint layer every stream goes
//! through its own expert's block ([`DitBlock`]) except at self-attention:
//!
//! ```text
//! per stream s:  h1_s = LN(x_s) * (1 + scale_s) + shift_s;  q_s, k_s, v_s = its expert's (RMSNorm, RoPE)
//! per sample:    Q = [q_s ...]   K = [k_c ... ; k_s ...]   V = [v_c ... ; v_s ...]
//!                O = softmax(Q K^T / sqrt(hd) + mask) V      mask (queries, keys) from the caller
//! per stream s:  x_s += gate_s * O_s W_o,s;  then its own cross-attention and FFN
//! ```
//!
//! Keys come first from *cached* streams (keys and values computed earlier and not recomputed:
//! the deployment's current-frame cache), then from the active streams in order; queries are the
//! active streams in order. Every expert must share the head geometry (heads x head_dim); the
//! widths D may differ. The mask is data: the caller builds it from its stream pattern with
//! [`wbwam_engine::attention::block_mask`].

use wbwam_engine::attention::{attention_backward, attention_forward, AttentionShape, KeyMask};
use wbwam_engine::params::{Grads, ParamValues};

use crate::dit::{BlockActs, BlockContext, BlockScratch, DitBlock, KeyValues};

/// One active stream at one joint layer, forward.
pub struct StreamForward<'a> {
    /// Its expert's block at this layer.
    pub block: &'a DitBlock,
    /// Batch, tokens, modulation segments, text context and RoPE of the stream.
    pub context: &'a BlockContext<'a>,
    /// The stream's input `(batch * tokens, D_s)`.
    pub x_in: &'a [f32],
    /// Its activations; `modulation` and `cross_kv` set, `x_out` written.
    pub acts: &'a mut BlockActs,
}

/// One active stream at one joint layer, backward.
pub struct StreamBackward<'a> {
    /// Its expert's block at this layer.
    pub block: &'a DitBlock,
    /// As in the forward.
    pub context: &'a BlockContext<'a>,
    /// The forward's activations.
    pub acts: &'a BlockActs,
    /// d(x_out) on entry, d(x_in) on return `(batch * tokens, D_s)`.
    pub dx: &'a mut [f32],
    /// `+= d(text context)` of the stream.
    pub dctx: &'a mut [f32],
    /// The stream's block scratch (its `d_modulation` receives the modulation gradient).
    pub scratch: &'a mut BlockScratch,
}

/// The keys and values of a stream that is not recomputed at this layer.
#[derive(Clone, Copy)]
pub struct CachedStream<'a> {
    /// Normalized, rotated keys and values `(batch * tokens, inner)`.
    pub kv: &'a KeyValues,
    /// Tokens per sample.
    pub tokens: usize,
}

/// The joint attention's buffers of one layer (per sample, tokens in stream order).
#[derive(Clone, Debug, Default)]
pub struct JointActs {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    /// Probabilities `(batch, heads, tq, tk)`.
    p: Vec<f32>,
    o: Vec<f32>,
    shape: Option<AttentionShape>,
}

/// Gradient buffers of the joint attention.
#[derive(Clone, Debug, Default)]
pub struct JointScratch {
    d_o: Vec<f32>,
    dq: Vec<f32>,
    dk: Vec<f32>,
    dv: Vec<f32>,
}

/// Copies `parts[i] (batch * tokens_i, inner)` into `joint (batch, sum tokens, inner)` at
/// offset `first` tokens, in order.
fn gather<'a>(joint: &mut [f32], total: usize, first: usize, inner: usize, batch: usize, parts: impl Iterator<Item = (&'a [f32], usize)>) {
    let mut at = first;
    for (src, t) in parts {
        for b in 0..batch {
            joint[(b * total + at) * inner..(b * total + at + t) * inner].copy_from_slice(&src[b * t * inner..(b + 1) * t * inner]);
        }
        at += t;
    }
}

/// The inverse of [`gather`]: `joint (batch, total, inner)` from offset `first` into the parts.
fn scatter<'a>(joint: &[f32], total: usize, first: usize, inner: usize, batch: usize, parts: impl Iterator<Item = (&'a mut Vec<f32>, usize)>) {
    let mut at = first;
    for (dst, t) in parts {
        dst.resize(batch * t * inner, 0.0);
        for b in 0..batch {
            dst[b * t * inner..(b + 1) * t * inner].copy_from_slice(&joint[(b * total + at) * inner..(b * total + at + t) * inner]);
        }
        at += t;
    }
}

/// The head geometry every stream shares, and the batch.
fn geometry<'a>(mut blocks: impl Iterator<Item = (&'a DitBlock, usize)>) -> (usize, usize, usize) {
    let (first, batch) = blocks.next().expect("a joint layer needs one active stream");
    let (heads, hd) = (first.dims.heads, first.dims.head_dim);
    for (b, bt) in blocks {
        assert!(b.dims.heads == heads && b.dims.head_dim == hd, "joint attention needs one head geometry: {heads} x {hd} against {} x {}", b.dims.heads, b.dims.head_dim);
        assert_eq!(bt, batch, "every stream has the batch's samples");
    }
    (batch, heads, hd)
}

/// One joint layer forward. `mask (tq, tk)` over the active streams' tokens (rows) and the
/// cached then active streams' tokens (columns); every query must see a key.
pub fn joint_forward(p: ParamValues<'_>, streams: &mut [StreamForward<'_>], cached: &[CachedStream<'_>], mask: &[bool], a: &mut JointActs) {
    let (batch, heads, head_dim) = geometry(streams.iter().map(|s| (s.block, s.context.batch)));
    let inner = heads * head_dim;
    for s in streams.iter_mut() {
        s.block.self_attention_inputs(p, s.context, s.x_in, s.acts);
    }
    let tq: usize = streams.iter().map(|s| s.context.tokens).sum();
    let tc: usize = cached.iter().map(|c| c.tokens).sum();
    let tk = tc + tq;
    let shape = AttentionShape { batch, tq, tk, heads, head_dim };
    for (buf, len) in [(&mut a.q, batch * tq * inner), (&mut a.o, batch * tq * inner), (&mut a.k, batch * tk * inner), (&mut a.v, batch * tk * inner), (&mut a.p, batch * heads * tq * tk)] {
        buf.resize(len, 0.0);
    }
    gather(&mut a.q, tq, 0, inner, batch, streams.iter().map(|s| (&s.acts.self_attn.q[..], s.context.tokens)));
    gather(&mut a.k, tk, 0, inner, batch, cached.iter().map(|c| (&c.kv.k[..], c.tokens)));
    gather(&mut a.v, tk, 0, inner, batch, cached.iter().map(|c| (&c.kv.v[..], c.tokens)));
    gather(&mut a.k, tk, tc, inner, batch, streams.iter().map(|s| (&s.acts.self_kv.k[..], s.context.tokens)));
    gather(&mut a.v, tk, tc, inner, batch, streams.iter().map(|s| (&s.acts.self_kv.v[..], s.context.tokens)));
    attention_forward(shape, &a.q, &a.k, &a.v, KeyMask::PerQuery(mask), &mut a.p, &mut a.o);
    a.shape = Some(shape);
    let tokens: Vec<usize> = streams.iter().map(|s| s.context.tokens).collect();
    scatter(&a.o, tq, 0, inner, batch, streams.iter_mut().map(|s| &mut s.acts.self_attn.o).zip(tokens));
    for s in streams.iter_mut() {
        s.block.finish(p, s.context, s.x_in, s.acts);
    }
}

/// The backward of [`joint_forward`] (without cached streams: training recomputes every stream).
pub fn joint_backward(p: ParamValues<'_>, g: &mut Grads<'_>, streams: &mut [StreamBackward<'_>], a: &JointActs, s: &mut JointScratch) {
    let shape = a.shape.expect("joint_forward ran first");
    let inner = shape.heads * shape.head_dim;
    assert_eq!(shape.tq, shape.tk, "a layer with cached streams has no backward");
    for st in streams.iter_mut() {
        st.block.backward_finish(p, g, st.context, st.acts, st.dx, st.dctx, st.scratch);
    }
    let (n, m) = (shape.batch * shape.tq * inner, shape.batch * shape.tk * inner);
    for (buf, len) in [(&mut s.d_o, n), (&mut s.dq, n), (&mut s.dk, m), (&mut s.dv, m)] {
        buf.resize(len, 0.0);
    }
    gather(&mut s.d_o, shape.tq, 0, inner, shape.batch, streams.iter().map(|st| (&st.scratch.attn.d_o[..], st.context.tokens)));
    attention_backward(shape, &a.q, &a.k, &a.v, &a.p, &s.d_o, &mut s.dq, &mut s.dk, &mut s.dv);
    let tokens: Vec<usize> = streams.iter().map(|st| st.context.tokens).collect();
    scatter(&s.dq, shape.tq, 0, inner, shape.batch, streams.iter_mut().map(|st| &mut st.scratch.attn.dq).zip(tokens.iter().copied()));
    scatter(&s.dk, shape.tk, 0, inner, shape.batch, streams.iter_mut().map(|st| &mut st.scratch.attn.dk).zip(tokens.iter().copied()));
    scatter(&s.dv, shape.tk, 0, inner, shape.batch, streams.iter_mut().map(|st| &mut st.scratch.attn.dv).zip(tokens.iter().copied()));
    for st in streams.iter_mut() {
        st.block.backward_self_attention_inputs(p, g, st.context, st.acts, st.dx, st.scratch);
    }
}

/// One stream through every joint layer: its expert's blocks and what they read besides the
/// tokens.
pub struct StreamLayers<'a> {
    /// The expert's blocks, one per joint layer.
    pub blocks: &'a [DitBlock],
    /// Batch, tokens, segments, text context and RoPE of the stream.
    pub context: BlockContext<'a>,
    /// The token embedding `(batch * tokens, D)`, the first layer's input.
    pub x0: &'a [f32],
    /// The timestep projection `(segments, 6, D)`, added to each block's modulation table.
    pub e0: &'a [f32],
}

/// What a stream's backward through the joint layers writes.
#[derive(Clone, Debug, Default)]
pub struct StreamGrads {
    /// d(last layer's output) on entry, d(x0) on return.
    pub dx: Vec<f32>,
    /// `+= d(text context)`.
    pub dctx: Vec<f32>,
    /// `+= d(e0)`.
    pub d_e0: Vec<f32>,
    /// The stream's block scratch.
    pub scratch: BlockScratch,
}

/// Runs every joint layer: layer `l` joins block `l` of every stream. `acts[s][l]` are stream
/// `s`'s activations at layer `l` (their `cross_kv` set); `cached[c] = (per-layer activations,
/// tokens)` of a stream computed earlier, whose keys and values are read at each layer.
pub fn joint_layers_forward(p: ParamValues<'_>, streams: &[StreamLayers<'_>], acts: &mut [Vec<BlockActs>], cached: &[(&[BlockActs], usize)], mask: &[bool], joint: &mut Vec<JointActs>) {
    let depth = streams[0].blocks.len();
    assert!(streams.iter().all(|s| s.blocks.len() == depth), "every expert has one block per joint layer");
    joint.resize(depth, JointActs::default());
    for l in 0..depth {
        let mut steps = Vec::with_capacity(streams.len());
        for (s, a) in streams.iter().zip(acts.iter_mut()) {
            let (prev, rest) = a.split_at_mut(l);
            let x_in = prev.last().map_or(s.x0, |b| &b.x_out);
            let block = &s.blocks[l];
            rest[0].modulation.from_table(p.get(block.modulation), s.e0, block.dims.dim);
            steps.push(StreamForward { block, context: &s.context, x_in, acts: &mut rest[0] });
        }
        let cached_l: Vec<CachedStream<'_>> = cached.iter().map(|(c, tokens)| CachedStream { kv: &c[l].self_kv, tokens: *tokens }).collect();
        joint_forward(p, &mut steps, &cached_l, mask, &mut joint[l]);
    }
}

/// The backward of [`joint_layers_forward`] (no cached streams), last layer first.
pub fn joint_layers_backward(p: ParamValues<'_>, g: &mut Grads<'_>, streams: &[StreamLayers<'_>], acts: &[&[BlockActs]], joint: &[JointActs], grads: &mut [StreamGrads], scratch: &mut JointScratch) {
    for l in (0..joint.len()).rev() {
        let mut steps: Vec<StreamBackward<'_>> = streams
            .iter()
            .zip(acts)
            .zip(grads.iter_mut())
            .map(|((s, a), gr)| StreamBackward { block: &s.blocks[l], context: &s.context, acts: &a[l], dx: &mut gr.dx, dctx: &mut gr.dctx, scratch: &mut gr.scratch })
            .collect();
        joint_backward(p, g, &mut steps, &joint[l], scratch);
        drop(steps);
        for (s, gr) in streams.iter().zip(grads.iter_mut()) {
            let block = &s.blocks[l];
            gr.scratch.d_modulation.to_table_grad(g.get(block.modulation), &mut gr.d_e0, block.dims.dim);
        }
    }
}

#[cfg(test)]
mod tests {
    use wbwam_engine::attention::block_mask;
    use wbwam_engine::norm::Segments;
    use wbwam_engine::params::ParamStore;
    use wbwam_engine::rope::Rope;

    use super::*;
    use crate::dit::{BlockDims, BlockModulation, BlockNames};
    use crate::init::InitRng;

    const BATCH: usize = 2;
    const CTX: usize = 5;

    fn dims(dim: usize) -> BlockDims {
        BlockDims { dim, heads: 2, head_dim: 8, ffn_dim: 24, eps: 1e-6 }
    }

    /// Every tensor random: norm weights near 1, the rest U(-0.4, 0.4).
    fn randomize(store: &mut ParamStore, seed: u64) {
        let mut rng = InitRng::new(seed);
        for i in 0..store.entries().len() {
            let e = store.entries()[i].clone();
            let v = store.get_mut(store.id(&e.name).unwrap());
            rng.uniform(v, 0.4);
            if e.name.contains("norm") && e.name.ends_with(".weight") {
                v.iter_mut().for_each(|x| *x = 1.0 + 0.25 * *x);
            }
        }
    }

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut v = vec![0.0; n];
        InitRng::new(seed).normal(&mut v, 1.0);
        v
    }

    /// One stream's fixed inputs: tokens per sample, RoPE, segments (one per sample), the
    /// modulation, the text context and its input.
    struct Stream {
        tokens: usize,
        rope: Rope,
        segments: Segments,
        modulation: BlockModulation,
        ctx: Vec<f32>,
        ctx_mask: Vec<bool>,
        x: Vec<f32>,
    }

    impl Stream {
        fn new(dim: usize, tokens: usize, first_position: usize, seed: u64) -> Stream {
            let mut modulation = BlockModulation::zeros(BATCH, dim);
            for (k, part) in [&mut modulation.msa.shift, &mut modulation.msa.scale, &mut modulation.msa.gate, &mut modulation.ffn.shift, &mut modulation.ffn.scale, &mut modulation.ffn.gate].into_iter().enumerate() {
                *part = random(BATCH * dim, seed * 10 + k as u64).iter().map(|x| 0.5 * x).collect();
            }
            Stream {
                tokens,
                rope: Rope::at_positions(first_position..first_position + tokens, 8, 10000.0),
                segments: Segments((0..BATCH).map(|b| b * tokens..(b + 1) * tokens).collect()),
                modulation,
                ctx: random(BATCH * CTX * dim, seed + 100),
                ctx_mask: (0..BATCH * CTX).map(|i| i % CTX < 3 + i / CTX).collect(),
                x: random(BATCH * tokens * dim, seed + 200),
            }
        }

        fn context(&self) -> BlockContext<'_> {
            BlockContext { batch: BATCH, tokens: self.tokens, segments: &self.segments, ctx: &self.ctx, ctx_tokens: CTX, ctx_mask: &self.ctx_mask, rope: &self.rope }
        }
    }

    /// Forward of streams (each with its block) under `mask`; returns each stream's activations.
    fn forward(store: &ParamStore, blocks: &[&DitBlock], streams: &[Stream], mask: &[bool]) -> (Vec<BlockActs>, JointActs) {
        let p = store.values();
        let contexts: Vec<BlockContext<'_>> = streams.iter().map(Stream::context).collect();
        let mut acts: Vec<BlockActs> = vec![BlockActs::default(); streams.len()];
        for ((a, s), (blk, c)) in acts.iter_mut().zip(streams).zip(blocks.iter().zip(&contexts)) {
            a.modulation = s.modulation.clone();
            blk.cross_key_values(p, c, a);
        }
        let mut joint = JointActs::default();
        let mut steps: Vec<StreamForward<'_>> = acts.iter_mut().zip(streams).zip(blocks.iter().zip(&contexts)).map(|((acts, s), (block, context))| StreamForward { block, context, x_in: &s.x, acts }).collect();
        joint_forward(p, &mut steps, &[], mask, &mut joint);
        (acts, joint)
    }

    /// `loss = sum_s <w_s, x_out_s>`: d(x_in) per stream, the gradients in the store.
    fn backward(store: &mut ParamStore, blocks: &[&DitBlock], streams: &[Stream], acts: &[BlockActs], joint: &JointActs, w: &[Vec<f32>]) -> Vec<Vec<f32>> {
        store.zero_grad();
        let (p, mut g) = store.split();
        let contexts: Vec<BlockContext<'_>> = streams.iter().map(Stream::context).collect();
        let mut dx: Vec<Vec<f32>> = w.to_vec();
        let mut dctx: Vec<Vec<f32>> = streams.iter().zip(blocks).map(|(_, b)| vec![0.0; BATCH * CTX * b.dims.dim]).collect();
        let mut scratch: Vec<BlockScratch> = vec![BlockScratch::default(); streams.len()];
        let mut steps: Vec<StreamBackward<'_>> = blocks
            .iter()
            .zip(&contexts)
            .zip(acts)
            .zip(dx.iter_mut().zip(dctx.iter_mut()).zip(scratch.iter_mut()))
            .map(|(((block, context), acts), ((dx, dctx), scratch))| StreamBackward { block, context, acts, dx, dctx, scratch })
            .collect();
        joint_backward(p, &mut g, &mut steps, joint, &mut JointScratch::default());
        for (blk, s) in blocks.iter().zip(&scratch) {
            // Fold the modulation gradient into the table, as the models do.
            let mut d_e0 = vec![0.0; BATCH * 6 * blk.dims.dim];
            s.d_modulation.to_table_grad(g.get(blk.modulation), &mut d_e0, blk.dims.dim);
        }
        dx
    }

    /// Two streams through one expert with nothing masked are that expert's block over the
    /// concatenated tokens (positions continuing, one modulation row per (sample, stream)).
    #[test]
    fn one_shared_expert_unmasked_is_the_block_over_the_concatenation() {
        let mut store = ParamStore::new();
        let blk = DitBlock::new(&mut store, "blk", dims(16), BlockNames::REFERENCE);
        randomize(&mut store, 1);
        let (t1, t2) = (3, 4);
        let mut streams = [Stream::new(16, t1, 0, 2), Stream::new(16, t2, t1, 3)];
        streams[1].ctx = streams[0].ctx.clone();
        streams[1].ctx_mask = streams[0].ctx_mask.clone();
        let t = t1 + t2;
        let (acts, joint) = forward(&store, &[&blk, &blk], &streams, &vec![true; t * t]);

        // The same block over the concatenation.
        let cat = |f: &dyn Fn(&Stream) -> &[f32], width: usize| -> Vec<f32> {
            (0..BATCH).flat_map(|b| streams.iter().flat_map(move |s| f(s)[b * s.tokens * width..(b + 1) * s.tokens * width].to_vec())).collect()
        };
        let mut whole_mod = BlockModulation::zeros(2 * BATCH, 16);
        let pick = |m: &BlockModulation| [m.msa.shift.clone(), m.msa.scale.clone(), m.msa.gate.clone(), m.ffn.shift.clone(), m.ffn.scale.clone(), m.ffn.gate.clone()];
        let parts = [pick(&streams[0].modulation), pick(&streams[1].modulation)];
        for (k, dst) in [&mut whole_mod.msa.shift, &mut whole_mod.msa.scale, &mut whole_mod.msa.gate, &mut whole_mod.ffn.shift, &mut whole_mod.ffn.scale, &mut whole_mod.ffn.gate].into_iter().enumerate() {
            *dst = (0..BATCH).flat_map(|b| parts.iter().flat_map(move |p| p[k][b * 16..(b + 1) * 16].to_vec())).collect();
        }
        let x = cat(&|s| &s.x, 16);
        let segments = Segments((0..BATCH).flat_map(|b| [b * t..b * t + t1, b * t + t1..(b + 1) * t]).collect());
        let rope = Rope::new(t, 8, 10000.0);
        let c = BlockContext { batch: BATCH, tokens: t, segments: &segments, ctx: &streams[0].ctx, ctx_tokens: CTX, ctx_mask: &streams[0].ctx_mask, rope: &rope };
        let mut whole = BlockActs::default();
        whole.modulation = whole_mod;
        blk.cross_key_values(store.values(), &c, &mut whole);
        blk.forward(store.values(), &c, &x, &mut whole);
        let joint_out: Vec<f32> = (0..BATCH).flat_map(|b| acts.iter().zip(&streams).flat_map(move |(a, s)| a.x_out[b * s.tokens * 16..(b + 1) * s.tokens * 16].to_vec())).collect();
        let max = joint_out.iter().zip(&whole.x_out).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(max < 1e-5, "joint vs whole: {max}");

        // Backward: d(x_in) and every parameter gradient agree too.
        let w: Vec<Vec<f32>> = streams.iter().enumerate().map(|(i, s)| random(BATCH * s.tokens * 16, 50 + i as u64)).collect();
        let dx = backward(&mut store, &[&blk, &blk], &streams, &acts, &joint, &w);
        let joint_grad = store.grad.clone();
        store.zero_grad();
        let mut dwhole = {
            let mut v = Vec::new();
            for b in 0..BATCH {
                for (s, wi) in streams.iter().zip(&w) {
                    v.extend_from_slice(&wi[b * s.tokens * 16..(b + 1) * s.tokens * 16]);
                }
            }
            v
        };
        let (p, mut g) = store.split();
        let mut dctx = vec![0.0; BATCH * CTX * 16];
        let mut scratch = BlockScratch::default();
        blk.backward(p, &mut g, &c, &whole, &mut dwhole, &mut dctx, &mut scratch);
        let mut d_e0 = vec![0.0; 2 * BATCH * 6 * 16];
        scratch.d_modulation.to_table_grad(g.get(blk.modulation), &mut d_e0, 16);
        let joint_dx: Vec<f32> = (0..BATCH).flat_map(|b| dx.iter().zip(&streams).flat_map(move |(d, s)| d[b * s.tokens * 16..(b + 1) * s.tokens * 16].to_vec())).collect();
        let max_dx = joint_dx.iter().zip(&dwhole).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(max_dx < 1e-4, "d(x_in): {max_dx}");
        // The cross-attention's context gradient is split between the streams in the joint
        // case; the parameter gradients are comparable one to one.
        for e in store.entries() {
            let id = store.id(&e.name).unwrap();
            let (a, b) = (&joint_grad[e.offset..e.offset + e.len], store.grad(id));
            let m = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(m < 1e-3, "{}: {m}", e.name);
        }
    }

    /// Three streams of two experts (D 16 and 12), the first-frame-causal pattern: stream 0 sees
    /// itself, stream 1 sees 0 and 1, stream 2 sees 0 and 2.
    fn three_streams() -> (ParamStore, DitBlock, DitBlock, [Stream; 3], Vec<bool>) {
        let mut store = ParamStore::new();
        let a = DitBlock::new(&mut store, "video", dims(16), BlockNames::REFERENCE);
        let b = DitBlock::new(&mut store, "motion", dims(12), BlockNames::REFERENCE);
        randomize(&mut store, 7);
        let mut streams = [Stream::new(16, 2, 0, 8), Stream::new(16, 3, 1, 9), Stream::new(12, 3, 0, 10)];
        streams[1].ctx = streams[0].ctx.clone();
        let mask = block_mask(&[2, 3, 3], &[2, 3, 3], &[true, false, false, true, true, false, true, false, true]);
        (store, a, b, streams, mask)
    }

    #[test]
    fn gradients_match_finite_differences_under_a_block_mask() {
        let (mut store, a, b, mut streams, mask) = three_streams();
        let blocks = [&a, &a, &b];
        let w: Vec<Vec<f32>> = streams.iter().zip(blocks).enumerate().map(|(i, (s, blk))| random(BATCH * s.tokens * blk.dims.dim, 60 + i as u64)).collect();
        let loss = |store: &ParamStore, streams: &[Stream]| -> f64 {
            let (acts, _) = forward(store, &blocks, streams, &mask);
            acts.iter().zip(&w).map(|(a, w)| a.x_out.iter().zip(w).map(|(x, y)| *x as f64 * *y as f64).sum::<f64>()).sum()
        };
        let (acts, joint) = forward(&store, &blocks, &streams, &mask);
        let dx = backward(&mut store, &blocks, &streams, &acts, &joint, &w);
        let grad = store.grad.clone();
        let h = 1e-2f32;
        let close = |fd: f64, an: f32| (fd - an as f64).abs() < 2e-2 * (1.0 + fd.abs());
        for s in 0..3 {
            for i in (0..streams[s].x.len()).step_by(5) {
                streams[s].x[i] += h;
                let up = loss(&store, &streams);
                streams[s].x[i] -= 2.0 * h;
                let dn = loss(&store, &streams);
                streams[s].x[i] += h;
                let fd = (up - dn) / (2.0 * h as f64);
                assert!(close(fd, dx[s][i]), "stream {s} x[{i}]: {} vs {fd}", dx[s][i]);
            }
        }
        // The modulation is given, not made from the tables: their gradient is checked above.
        let tables: Vec<std::ops::Range<usize>> = store.entries().iter().filter(|e| e.name.ends_with("modulation")).map(|e| e.offset..e.offset + e.len).collect();
        for i in (0..store.data.len()).step_by(37).filter(|i| !tables.iter().any(|r| r.contains(i))) {
            store.data[i] += h;
            let up = loss(&store, &streams);
            store.data[i] -= 2.0 * h;
            let dn = loss(&store, &streams);
            store.data[i] += h;
            let fd = (up - dn) / (2.0 * h as f64);
            assert!(close(fd, grad[i]), "param {i}: {} vs {fd}", grad[i]);
        }
    }

    /// Stream 0 sees only itself: its output does not move when the others' inputs do, and the
    /// gradient of its output with respect to them is exactly zero.
    #[test]
    fn a_stream_that_sees_only_itself_is_independent_of_the_others() {
        let (mut store, a, b, mut streams, mask) = three_streams();
        let blocks = [&a, &a, &b];
        let (before, _) = forward(&store, &blocks, &streams, &mask);
        streams[1].x = random(streams[1].x.len(), 99);
        streams[2].x = random(streams[2].x.len(), 98);
        let (after, joint) = forward(&store, &blocks, &streams, &mask);
        assert_eq!(before[0].x_out, after[0].x_out);
        let w = vec![random(before[0].x_out.len(), 5), vec![0.0; after[1].x_out.len()], vec![0.0; after[2].x_out.len()]];
        let dx = backward(&mut store, &blocks, &streams, &after, &joint, &w);
        assert!(dx[1].iter().chain(&dx[2]).all(|&v| v == 0.0));
        assert!(dx[0].iter().any(|&v| v != 0.0));
    }

    #[test]
    #[should_panic(expected = "one head geometry")]
    fn unequal_head_geometry_is_refused() {
        let mut store = ParamStore::new();
        let a = DitBlock::new(&mut store, "a", dims(16), BlockNames::REFERENCE);
        let b = DitBlock::new(&mut store, "b", BlockDims { heads: 4, head_dim: 4, ..dims(16) }, BlockNames::REFERENCE);
        randomize(&mut store, 1);
        let streams = [Stream::new(16, 2, 0, 1), Stream::new(16, 2, 0, 2)];
        forward(&store, &[&a, &b], &streams, &[true; 16]);
    }
}
