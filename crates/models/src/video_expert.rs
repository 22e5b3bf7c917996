//! The Video Expert: Wan2.2's DiT (the TI2V model), with Wan2.2's parameter names and layout,
//! so a `WanModel` `state_dict` loads as is. The exact semantics, with line references to the
//! wheel `wan22==2.2.11`, are in `scripts/reference/WAN_SEMANTICS.md`; in short:
//!
//! ```text
//! latents (B, C, F, H, W) -> patches (B * L, C pt ph pw), L = F/pt * H/ph * W/pw, w fastest
//! x   = patch_embedding(patches)                       a Conv3d with stride = kernel: a Linear
//! e   = time MLP(sinusoid_f64(1000 sigma))            one row per (sample, latent frame)
//! e0  = SiLU - Linear(D, 6D) (e)
//! ctx = Linear(Dt,D) - GELU(tanh) - Linear(D,D) (text zero-padded to text_len; nothing masked)
//! x   = blocks(x, modulation + e0, ctx)                3-D interleaved RoPE, cross norm `norm3`
//! out = head.head(LN(x) * (1 + scale) + shift)        (shift, scale) = head.modulation + e
//! out -> (B, C, F, H, W)                               the head's features channel fastest
//! ```
//!
//! TI2V conditions on its first latent frame by giving that frame's tokens sigma = 0; here the
//! flow time comes per latent frame, so that is `sigma[b, 0] = 0`.

use serde::{Deserialize, Serialize};
use wbwam_engine::linear::Linear;
use wbwam_engine::norm::Segments;
use wbwam_engine::params::{Grads, ParamStore, ParamValues};
use wbwam_engine::rope::Rope;

use crate::conditioning::{Gelu, HeadActs, HeadScratch, OutputHead, Projection, ProjectionActs, SinusoidPrecision, TimestepActs, TimestepEmbedding};
use crate::dit::{backward_blocks, forward_blocks, BlockActs, BlockContext, BlockDims, BlockNames, BlockScratch, DitBlock};
use crate::init::{InitRng, ParamScope};
use crate::ModelsError;

/// Sizes of a Video Expert (Wan2.2's constructor arguments).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoExpertConfig {
    /// Latent channels in (`in_dim`).
    pub in_channels: usize,
    /// Latent channels out (`out_dim`).
    pub out_channels: usize,
    /// Patch (frames, rows, columns) of latent cells per token.
    pub patch: [usize; 3],
    /// Model width D (Wan's q is `Linear(D, D)`: D = heads x head_dim).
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
    /// Text tokens per sample after zero-padding.
    pub text_len: usize,
    /// Size of the sinusoidal timestep embedding.
    pub freq_dim: usize,
    /// RoPE base.
    pub rope_theta: f64,
    /// LayerNorm/RMSNorm epsilon.
    pub eps: f32,
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 2] = ["cpu", "wan2.2-ti2v-5b"];

impl VideoExpertConfig {
    /// A preset: `cpu` trains beside the `small` Motion Expert on a 2-core machine (its head
    /// geometry, 4 x 32); `wan2.2-ti2v-5b` is the real model's size.
    pub fn preset(name: &str) -> Option<VideoExpertConfig> {
        let base = VideoExpertConfig {
            in_channels: 48,
            out_channels: 48,
            patch: [1, 2, 2],
            dim: 128,
            depth: 4,
            heads: 4,
            head_dim: 32,
            ffn_dim: 512,
            text_dim: 384,
            text_len: 32,
            freq_dim: 256,
            rope_theta: 10000.0,
            eps: 1e-6,
        };
        Some(match name {
            "cpu" => base,
            "wan2.2-ti2v-5b" => VideoExpertConfig { dim: 3072, depth: 30, heads: 24, head_dim: 128, ffn_dim: 14336, text_dim: 4096, text_len: 512, ..base },
            _ => return None,
        })
    }

    /// Checks what Wan's layout requires.
    pub fn validate(&self) -> Result<(), ModelsError> {
        let bad = |field: &str, message: String| Err(ModelsError::Config { field: format!("video.{field}"), message });
        if self.heads * self.head_dim != self.dim {
            return bad("dim", format!("Wan2.2's q is Linear(dim, dim): dim {} must be heads x head_dim = {} x {}", self.dim, self.heads, self.head_dim));
        }
        if !self.head_dim.is_multiple_of(2) || self.head_dim / 2 < 3 {
            return bad("head_dim", format!("the 3-D RoPE needs an even head_dim of at least 6, not {}", self.head_dim));
        }
        if self.patch.contains(&0) {
            return bad("patch", format!("{:?} has a zero size", self.patch));
        }
        Ok(())
    }

    /// Latent cells per token.
    pub fn patch_cells(&self) -> usize {
        self.patch.iter().product()
    }

    /// Number of trainable scalars, without allocating them.
    pub fn param_count(&self) -> usize {
        let (d, f) = (self.dim, self.ffn_dim);
        let lin = |i: usize, o: usize| i * o + o;
        let attn = 4 * lin(d, d) + 2 * d;
        let block = 2 * attn + 2 * d + lin(d, f) + lin(f, d) + 6 * d;
        lin(self.in_channels * self.patch_cells(), d) + lin(self.text_dim, d) + lin(d, d) + lin(self.freq_dim, d) + lin(d, d) + lin(d, 6 * d) + self.depth * block + 2 * d + lin(d, self.patch_cells() * self.out_channels)
    }

    fn block_dims(&self) -> BlockDims {
        BlockDims { dim: self.dim, heads: self.heads, head_dim: self.head_dim, ffn_dim: self.ffn_dim, eps: self.eps }
    }
}

/// A latent video's grid, in latent cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LatentGrid {
    /// Latent frames F.
    pub frames: usize,
    /// Rows H.
    pub height: usize,
    /// Columns W.
    pub width: usize,
}

/// What one forward pass reads.
pub struct VideoInputs<'a> {
    /// Batch size B.
    pub batch: usize,
    /// The latent grid of every sample.
    pub grid: LatentGrid,
    /// Noisy latents `(B, C_in, F, H, W)`.
    pub latents: &'a [f32],
    /// Flow time per latent frame `(B, F)`, sigma = 1 is noise ([`crate::flow`]); the
    /// conditioning frame has 0.
    pub sigma: &'a [f32],
    /// The latent frame index of `latents`' first frame, for the RoPE (a stream of future
    /// frames starts after the current one).
    pub first_frame: usize,
}

/// The Video Expert's parameters (handles into a [`ParamStore`]).
#[derive(Clone, Debug)]
pub struct VideoExpert {
    /// Sizes.
    pub config: VideoExpertConfig,
    patch_embedding: Linear,
    text_embedding: Projection,
    time: TimestepEmbedding,
    /// The DiT blocks.
    pub blocks: Vec<DitBlock>,
    head: OutputHead,
    /// The tensors this expert registered.
    pub scope: ParamScope,
}

/// Saved activations of a forward pass.
#[derive(Clone, Debug, Default)]
pub struct VideoActs {
    pub(crate) batch: usize,
    tokens_per_frame: usize,
    segments: Segments,
    rope: Option<Rope>,
    patches: Vec<f32>,
    pub(crate) tokens: Vec<f32>,
    pub(crate) time: TimestepActs,
    text: ProjectionActs,
    mask: Vec<bool>,
    pub(crate) blocks: Vec<BlockActs>,
    head: HeadActs,
    /// Output `(B, C_out, F, H, W)`: the flow velocity of every latent cell.
    pub out: Vec<f32>,
}

/// Gradient buffers of the backward pass.
#[derive(Clone, Debug, Default)]
pub struct VideoScratch {
    pub(crate) block: BlockScratch,
    head: HeadScratch,
    d_head_out: Vec<f32>,
    pub(crate) dx: Vec<f32>,
    pub(crate) dctx: Vec<f32>,
    d_e: Vec<f32>,
    pub(crate) d_e0: Vec<f32>,
    d_patches: Vec<f32>,
    small: Vec<f32>,
    /// d(latents) `(B, C_in, F, H, W)` of the last backward.
    pub d_latents: Vec<f32>,
    /// d(text context) `(B, text_len, text_dim)` of the last backward that asked for it.
    pub(crate) d_text: Vec<f32>,
}

impl VideoExpert {
    /// Registers every tensor under Wan2.2's `state_dict` names and shapes.
    pub fn new(config: VideoExpertConfig, store: &mut ParamStore) -> Result<VideoExpert, ModelsError> {
        config.validate()?;
        let scope = ParamScope::open(store);
        let c = &config;
        let d = c.dim;
        let [pt, ph, pw] = c.patch;
        // A Conv3d with stride = kernel is a Linear over the flattened (C, pt, ph, pw) patch.
        let patch_embedding = Linear {
            weight: store.add("patch_embedding.weight", &[d, c.in_channels, pt, ph, pw]),
            bias: store.add("patch_embedding.bias", &[d]),
            d_in: c.in_channels * c.patch_cells(),
            d_out: d,
        };
        let text_embedding = Projection::new(store, "text_embedding", c.text_dim, d, Gelu::Tanh);
        let time = TimestepEmbedding::new(store, d, c.freq_dim, 1000.0, SinusoidPrecision::F64);
        let blocks = (0..c.depth).map(|i| DitBlock::new(store, &format!("blocks.{i}"), c.block_dims(), BlockNames::WAN)).collect();
        let head = OutputHead::new(store, "head.modulation", &[1, 2, d], "head.head", d, c.patch_cells() * c.out_channels, c.eps);
        let scope = scope.close(store);
        Ok(VideoExpert { config, patch_embedding, text_embedding, time, blocks, head, scope })
    }

    /// Wan2.2's initialization (`init_weights`): Xavier-uniform weights and zero biases, the
    /// text and time embeddings N(0, 0.02^2), the output head zero, modulations N(0, 1/D),
    /// norms 1 and 0.
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        let mut rng = InitRng::new(seed);
        let d = self.config.dim as f32;
        for (name, e) in self.scope.entries(store) {
            let v = &mut store.data[e.offset..e.offset + e.len];
            if name.ends_with("modulation") {
                rng.normal(v, 1.0 / d.sqrt());
            } else if name.contains("norm") {
                v.fill(if name.ends_with(".weight") { 1.0 } else { 0.0 });
            } else if name == "head.head.weight" || name.ends_with(".bias") {
                v.fill(0.0);
            } else if name.starts_with("text_embedding") || name.starts_with("time_embedding") {
                rng.normal(v, 0.02);
            } else {
                let fan_out = e.shape[0];
                let fan_in: usize = e.shape[1..].iter().product();
                rng.uniform(v, (6.0 / (fan_in + fan_out) as f32).sqrt());
            }
        }
    }

    /// Tokens per sample of a grid.
    pub fn tokens(&self, grid: LatentGrid) -> usize {
        let [pt, ph, pw] = self.config.patch;
        grid.frames / pt * (grid.height / ph) * (grid.width / pw)
    }

    /// Copies between `latents (B, C, F, H, W)` and token rows `(B * L, C pt ph pw)` (one row per
    /// patch, `to_latents` choosing the direction). The patch embedding's rows hold a patch
    /// channel slowest, `((c pt + i) ph + j) pw + k`; the head's (`channel_fastest`) hold it
    /// `((i ph + j) pw + k) C + c`, as Wan's unpatchify reads them.
    #[allow(clippy::too_many_arguments)]
    fn patch_rows(&self, batch: usize, grid: LatentGrid, channels: usize, channel_fastest: bool, latents: &mut [f32], rows: &mut [f32], to_latents: bool) {
        let [pt, ph, pw] = self.config.patch;
        let (fp, hp, wp) = (grid.frames / pt, grid.height / ph, grid.width / pw);
        let (cells, hw, fhw) = (pt * ph * pw, grid.height * grid.width, grid.frames * grid.height * grid.width);
        let mut n = 0;
        for b in 0..batch {
            for f in 0..fp {
                for h in 0..hp {
                    for w in 0..wp {
                        for c in 0..channels {
                            for i in 0..pt {
                                for j in 0..ph {
                                    for k in 0..pw {
                                        let cell = (i * ph + j) * pw + k;
                                        let feature = n * channels * cells + if channel_fastest { cell * channels + c } else { c * cells + cell };
                                        let latent = (b * channels + c) * fhw + (f * pt + i) * hw + (h * ph + j) * grid.width + w * pw + k;
                                        if to_latents {
                                            latents[latent] = rows[feature];
                                        } else {
                                            rows[feature] = latents[latent];
                                        }
                                    }
                                }
                            }
                        }
                        n += 1;
                    }
                }
            }
        }
    }

    pub(crate) fn block_context<'a>(&self, a: &'a VideoActs) -> BlockContext<'a> {
        BlockContext {
            batch: a.batch,
            tokens: a.tokens.len() / (a.batch * self.config.dim),
            segments: &a.segments,
            ctx: &a.text.out,
            ctx_tokens: self.config.text_len,
            ctx_mask: &a.mask,
            rope: a.rope.as_ref().expect("forward sets the RoPE"),
        }
    }

    /// Projects the text `(B, text_len, text_dim)` (zero-padded: Wan attends the padding) and
    /// computes every block's cross-attention keys and values; Euler steps reuse them.
    pub fn encode_text(&self, p: ParamValues<'_>, context: &[f32], batch: usize, a: &mut VideoActs) {
        let rows = batch * self.config.text_len;
        a.batch = batch;
        a.mask = vec![true; rows];
        self.text_embedding.forward(p, context, rows, &mut a.text);
        a.blocks.resize(self.config.depth, BlockActs::default());
        for (blk, ba) in self.blocks.iter().zip(a.blocks.iter_mut()) {
            blk.cross_attn.key_values(p, &a.text.out, rows, None, &mut ba.cross_kv);
        }
    }

    /// Forward pass after [`Self::encode_text`]; the output lands in `a.out`.
    pub fn forward(&self, p: ParamValues<'_>, x: &VideoInputs<'_>, a: &mut VideoActs) {
        self.embed(p, x, a);
        let mut blocks = std::mem::take(&mut a.blocks);
        forward_blocks(&self.blocks, p, &self.block_context(a), &a.tokens, &a.time.e0, &mut blocks);
        a.blocks = blocks;
        self.head_forward(p, x.grid, a);
    }

    /// Tokens (patches through `patch_embedding`), segments (one per latent frame), RoPE and
    /// timestep rows of the inputs.
    pub(crate) fn embed(&self, p: ParamValues<'_>, x: &VideoInputs<'_>, a: &mut VideoActs) {
        let c = &self.config;
        let (b, d, g) = (x.batch, c.dim, x.grid);
        assert_eq!(a.batch, b, "encode_text was called for another batch size");
        assert_eq!(x.sigma.len(), b * g.frames, "one flow time per (sample, latent frame)");
        let tokens = self.tokens(g);
        let frames = g.frames / c.patch[0];
        let per_frame = tokens / frames;
        a.tokens_per_frame = per_frame;
        a.segments = Segments((0..b * frames).map(|s| s * per_frame..(s + 1) * per_frame).collect());
        let first = x.first_frame / c.patch[0];
        a.rope = Some(Rope::grid_3d(first..first + frames, g.height / c.patch[1], g.width / c.patch[2], c.head_dim, c.rope_theta));
        a.patches.resize(b * tokens * c.in_channels * c.patch_cells(), 0.0);
        a.tokens.resize(b * tokens * d, 0.0);
        let mut latents = x.latents.to_vec();
        self.patch_rows(b, g, c.in_channels, false, &mut latents, &mut a.patches, false);
        self.patch_embedding.forward(p, &a.patches, b * tokens, &mut a.tokens);
        // One timestep row per (sample, latent token frame), in segment order.
        let sigma: Vec<f32> = x.sigma.chunks(c.patch[0]).map(|s| s[0]).collect();
        self.time.forward(p, &sigma, &mut a.time);
    }

    /// The output head on the last block's tokens, into `a.out (B, C_out, F, H, W)`.
    pub(crate) fn head_forward(&self, p: ParamValues<'_>, grid: LatentGrid, a: &mut VideoActs) {
        let c = &self.config;
        let last = &a.blocks[c.depth - 1].x_out;
        self.head.forward(p, last, &a.segments, &a.time.e, &mut a.head);
        a.out.resize(a.batch * c.out_channels * grid.frames * grid.height * grid.width, 0.0);
        let mut rows = std::mem::take(&mut a.head.out);
        self.patch_rows(a.batch, grid, c.out_channels, true, &mut a.out, &mut rows, true);
        a.head.out = rows;
    }

    /// Backward from `d_out (B, C_out, F, H, W)`; accumulates the parameter gradients and
    /// writes `s.d_latents`.
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, x: &VideoInputs<'_>, a: &VideoActs, d_out: &[f32], s: &mut VideoScratch) {
        self.head_backward(p, g, x.grid, a, d_out, s);
        backward_blocks(&self.blocks, p, g, &self.block_context(a), &a.blocks, &mut s.dx, &mut s.dctx, &mut s.d_e0, &mut s.block);
        self.embed_backward(p, g, x.grid, a, false, s);
    }

    /// Zeroes the scratch for `a`'s sizes (a stream without a head starts here).
    pub(crate) fn zero_scratch(&self, a: &VideoActs, s: &mut VideoScratch) {
        let resize = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        resize(&mut s.d_head_out, a.head.out.len());
        resize(&mut s.dx, a.tokens.len());
        resize(&mut s.dctx, a.text.out.len());
        resize(&mut s.d_e, a.time.e.len());
        resize(&mut s.d_e0, a.time.e0.len());
        resize(&mut s.d_patches, a.patches.len());
    }

    /// The head's backward: zeroes the scratch, then `s.dx` = d(last block output).
    pub(crate) fn head_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, grid: LatentGrid, a: &VideoActs, d_out: &[f32], s: &mut VideoScratch) {
        self.zero_scratch(a, s);
        let mut d_out = d_out.to_vec();
        self.patch_rows(a.batch, grid, self.config.out_channels, true, &mut d_out, &mut s.d_head_out, false);
        self.head.backward(p, g, &a.segments, &a.head, &s.d_head_out, &mut s.dx, &mut s.d_e, &mut s.head);
    }

    /// From `s.dx` = d(tokens), `s.d_e`, `s.d_e0`, `s.dctx` to the parameters, and `s.d_latents`
    /// (and `s.d_text` with `text_grad`: the text carries a trained state token).
    pub(crate) fn embed_backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, grid: LatentGrid, a: &VideoActs, text_grad: bool, s: &mut VideoScratch) {
        let c = &self.config;
        self.time.backward(p, g, &a.time, &mut s.d_e, &s.d_e0, &mut s.small);
        if text_grad {
            s.d_text.resize(a.batch * c.text_len * c.text_dim, 0.0);
        }
        self.text_embedding.backward(p, g, &a.text, &s.dctx, text_grad.then_some(&mut s.d_text[..]), &mut s.small);
        self.patch_embedding.backward(p, g, &a.patches, a.tokens.len() / c.dim, &s.dx, Some(&mut s.d_patches), false);
        s.d_latents.clear();
        s.d_latents.resize(a.batch * c.in_channels * grid.frames * grid.height * grid.width, 0.0);
        let mut d_patches = std::mem::take(&mut s.d_patches);
        self.patch_rows(a.batch, grid, c.in_channels, false, &mut s.d_latents, &mut d_patches, true);
        s.d_patches = d_patches;
    }
}
