//! The pieces every expert shares around its blocks: the timestep embedding, the text
//! projection and the modulated output head, each with its forward and backward.
//!
//! ```text
//! e   = Linear(F,D) - SiLU - Linear(D,D) (sinusoid(time_scale * t))    one row per segment
//! e0  = SiLU - Linear(D,6D) (e)                                        every block's modulation input
//! ctx = Linear(Dt,D) - GELU - Linear(D,D) (text)
//! out = Linear(D,O)(LN(x) * (1 + scale) + shift)                       (shift, scale) = head_modulation + e
//! tok = Linear(S,Dt)(state)                                            the FastWAM-like model's state token
//! ```

use wbwam_engine::act::{gelu_erf_backward, gelu_erf_forward, gelu_tanh_backward, gelu_tanh_forward, silu_backward, silu_forward};
use wbwam_engine::linear::Linear;
use wbwam_engine::norm::{layer_norm_modulated_backward, layer_norm_modulated_forward, Segments};
use wbwam_engine::params::{Grads, ParamId, ParamStore, ParamValues};

use crate::init::{torch_defaults, ParamScope};
use crate::motion_expert::TextInputs;

/// The sinusoid's arithmetic: the Motion Expert reference computes it in f32, Wan2.2 in f64.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SinusoidPrecision {
    /// `t * w_j` and cos/sin in f32.
    F32,
    /// In f64, rounded to f32 at the end.
    F64,
}

/// `[cos(t w_j), sin(t w_j)]`, `w_j = 10000^(-j/half)`, cos first: `out (rows, freq_dim)`.
pub fn sinusoid(times: &[f32], freq_dim: usize, precision: SinusoidPrecision, out: &mut [f32]) {
    let half = freq_dim / 2;
    for (row, &t) in out.chunks_exact_mut(freq_dim).zip(times) {
        for j in 0..half {
            let (c, s) = match precision {
                SinusoidPrecision::F32 => {
                    let w = (-(10000.0f64.ln() as f32) * j as f32 / half as f32).exp();
                    let a = t * w;
                    (a.cos(), a.sin())
                }
                SinusoidPrecision::F64 => {
                    let a = t as f64 * 10000f64.powf(-(j as f64) / half as f64);
                    (a.cos() as f32, a.sin() as f32)
                }
            };
            row[j] = c;
            row[half + j] = s;
        }
    }
}

/// The timestep MLP and the shared modulation projection.
#[derive(Clone, Debug)]
pub struct TimestepEmbedding {
    time_in: Linear,
    time_out: Linear,
    projection: Linear,
    freq_dim: usize,
    time_scale: f32,
    precision: SinusoidPrecision,
}

/// Activations of [`TimestepEmbedding::forward`], `rows` = segments.
#[derive(Clone, Debug, Default)]
pub struct TimestepActs {
    freq: Vec<f32>,
    pre: Vec<f32>,
    act: Vec<f32>,
    /// `e (rows, D)`: the head's modulation input.
    pub e: Vec<f32>,
    e_act: Vec<f32>,
    /// `e0 (rows, 6, D)`: every block's modulation input.
    pub e0: Vec<f32>,
}

impl TimestepEmbedding {
    /// Registers `{time}.0`, `{time}.2` and `{projection}.1` (the names of both references).
    pub fn new(store: &mut ParamStore, dim: usize, freq_dim: usize, time_scale: f32, precision: SinusoidPrecision) -> TimestepEmbedding {
        TimestepEmbedding {
            time_in: Linear::new(store, "time_embedding.0", freq_dim, dim),
            time_out: Linear::new(store, "time_embedding.2", dim, dim),
            projection: Linear::new(store, "time_projection.1", dim, 6 * dim),
            freq_dim,
            time_scale,
            precision,
        }
    }

    /// `e` and `e0` for one flow time per row (sigma in [0, 1]; scaled by `time_scale` here).
    pub fn forward(&self, p: ParamValues<'_>, sigma: &[f32], a: &mut TimestepActs) {
        let (rows, d) = (sigma.len(), self.time_out.d_out);
        for (buf, len) in [(&mut a.freq, rows * self.freq_dim), (&mut a.pre, rows * d), (&mut a.act, rows * d), (&mut a.e, rows * d), (&mut a.e_act, rows * d), (&mut a.e0, rows * 6 * d)] {
            buf.resize(len, 0.0);
        }
        let times: Vec<f32> = sigma.iter().map(|s| s * self.time_scale).collect();
        sinusoid(&times, self.freq_dim, self.precision, &mut a.freq);
        self.time_in.forward(p, &a.freq, rows, &mut a.pre);
        silu_forward(&a.pre, &mut a.act);
        self.time_out.forward(p, &a.act, rows, &mut a.e);
        silu_forward(&a.e, &mut a.e_act);
        self.projection.forward(p, &a.e_act, rows, &mut a.e0);
    }

    /// Backward from `d_e (rows, D)` (consumed as scratch) and `d_e0 (rows, 6D)`.
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &TimestepActs, d_e: &mut [f32], d_e0: &[f32], scratch: &mut Vec<f32>) {
        let rows = a.e.len() / self.time_out.d_out;
        scratch.resize(a.e.len(), 0.0);
        self.projection.backward(p, g, &a.e_act, rows, d_e0, Some(scratch), false);
        silu_backward(&a.e, scratch);
        d_e.iter_mut().zip(scratch.iter()).for_each(|(d, s)| *d += s);
        self.time_out.backward(p, g, &a.act, rows, d_e, Some(scratch), false);
        silu_backward(&a.pre, scratch);
        self.time_in.backward(p, g, &a.freq, rows, scratch, None, false);
    }
}

/// The GELU of a two-layer projection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gelu {
    /// The exact GELU (the Motion Expert reference).
    Erf,
    /// The tanh approximation (Wan2.2).
    Tanh,
}

/// `Linear(in, D) - GELU - Linear(D, D)`: the text projection and the Motion Expert's frame
/// projection.
#[derive(Clone, Debug)]
pub struct Projection {
    first: Linear,
    second: Linear,
    gelu: Gelu,
}

/// Activations of [`Projection::forward`].
#[derive(Clone, Debug, Default)]
pub struct ProjectionActs {
    x: Vec<f32>,
    pre: Vec<f32>,
    act: Vec<f32>,
    /// Output `(rows, D)`.
    pub out: Vec<f32>,
}

impl Projection {
    /// Registers `{name}.0` and `{name}.2`.
    pub fn new(store: &mut ParamStore, name: &str, d_in: usize, dim: usize, gelu: Gelu) -> Projection {
        Projection { first: Linear::new(store, &format!("{name}.0"), d_in, dim), second: Linear::new(store, &format!("{name}.2"), dim, dim), gelu }
    }

    /// `x (rows, in)` into `a.out (rows, D)`; keeps a copy of `x` for the backward.
    pub fn forward(&self, p: ParamValues<'_>, x: &[f32], rows: usize, a: &mut ProjectionActs) {
        let d = self.second.d_out;
        a.x.clear();
        a.x.extend_from_slice(&x[..rows * self.first.d_in]);
        for (buf, len) in [(&mut a.pre, rows * d), (&mut a.act, rows * d), (&mut a.out, rows * d)] {
            buf.resize(len, 0.0);
        }
        self.first.forward(p, &a.x, rows, &mut a.pre);
        match self.gelu {
            Gelu::Erf => gelu_erf_forward(&a.pre, &mut a.act),
            Gelu::Tanh => gelu_tanh_forward(&a.pre, &mut a.act),
        }
        self.second.forward(p, &a.act, rows, &mut a.out);
    }

    /// Backward from `d_out (rows, D)`; writes `dx (rows, in)` when asked (a frozen input's
    /// gradient is not needed).
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &ProjectionActs, d_out: &[f32], dx: Option<&mut [f32]>, scratch: &mut Vec<f32>) {
        let rows = a.out.len() / self.second.d_out;
        scratch.resize(a.pre.len(), 0.0);
        self.second.backward(p, g, &a.act, rows, d_out, Some(scratch), false);
        match self.gelu {
            Gelu::Erf => gelu_erf_backward(&a.pre, scratch),
            Gelu::Tanh => gelu_tanh_backward(&a.pre, scratch),
        }
        self.first.backward(p, g, &a.x, rows, scratch, dx, false);
    }
}

/// The output head: a LayerNorm modulated by `head_modulation (2, D) + e`, then a Linear.
#[derive(Clone, Debug)]
pub struct OutputHead {
    /// `(2, D)` (or Wan's `(1, 2, D)`): shift row, then scale row.
    pub modulation: ParamId,
    linear: Linear,
    eps: f32,
}

/// Activations of [`OutputHead::forward`].
#[derive(Clone, Debug, Default)]
pub struct HeadActs {
    xhat: Vec<f32>,
    rstd: Vec<f32>,
    h: Vec<f32>,
    shift: Vec<f32>,
    scale: Vec<f32>,
    /// Output `(rows, O)`.
    pub out: Vec<f32>,
}

impl OutputHead {
    /// Registers `modulation` (with `modulation_shape`) and the Linear `linear` D -> `d_out`.
    pub fn new(store: &mut ParamStore, modulation: &str, modulation_shape: &[usize], linear: &str, dim: usize, d_out: usize, eps: f32) -> OutputHead {
        assert_eq!(modulation_shape.iter().product::<usize>(), 2 * dim);
        OutputHead { modulation: store.add(modulation, modulation_shape), linear: Linear::new(store, linear, dim, d_out), eps }
    }

    /// `x (rows, D)` into `a.out`; segment `s` of `segments` is modulated by row `s` of `e (segments, D)`.
    pub fn forward(&self, p: ParamValues<'_>, x: &[f32], segments: &Segments, e: &[f32], a: &mut HeadActs) {
        let (d, o) = (self.linear.d_in, self.linear.d_out);
        let rows = x.len() / d;
        for (buf, len) in [(&mut a.xhat, rows * d), (&mut a.rstd, rows), (&mut a.h, rows * d), (&mut a.shift, segments.len() * d), (&mut a.scale, segments.len() * d), (&mut a.out, rows * o)] {
            buf.resize(len, 0.0);
        }
        let hm = p.get(self.modulation);
        for s in 0..segments.len() {
            for j in 0..d {
                a.shift[s * d + j] = hm[j] + e[s * d + j];
                a.scale[s * d + j] = hm[d + j] + e[s * d + j];
            }
        }
        layer_norm_modulated_forward(x, d, self.eps, segments, &a.shift, &a.scale, &mut a.xhat, &mut a.rstd, &mut a.h);
        self.linear.forward(p, &a.h, rows, &mut a.out);
    }

    /// Backward: writes `dx (rows, D)` and adds the modulation's gradient to `d_e (segments, D)`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, segments: &Segments, a: &HeadActs, d_out: &[f32], dx: &mut [f32], d_e: &mut [f32], scratch: &mut HeadScratch) {
        let d = self.linear.d_in;
        let rows = a.h.len() / d;
        for (buf, len) in [(&mut scratch.d_h, rows * d), (&mut scratch.d_shift, segments.len() * d), (&mut scratch.d_scale, segments.len() * d)] {
            buf.resize(len, 0.0);
        }
        self.linear.backward(p, g, &a.h, rows, d_out, Some(&mut scratch.d_h), false);
        dx[..rows * d].fill(0.0);
        layer_norm_modulated_backward(&scratch.d_h, &a.xhat, &a.rstd, d, segments, &a.scale, dx, &mut scratch.d_shift, &mut scratch.d_scale);
        let dhm = g.get(self.modulation);
        for s in 0..segments.len() {
            for j in 0..d {
                let (dsh, dsc) = (scratch.d_shift[s * d + j], scratch.d_scale[s * d + j]);
                dhm[j] += dsh;
                dhm[d + j] += dsc;
                d_e[s * d + j] += dsh + dsc;
            }
        }
    }
}

/// Gradient buffers of [`OutputHead::backward`].
#[derive(Clone, Debug, Default)]
pub struct HeadScratch {
    d_h: Vec<f32>,
    d_shift: Vec<f32>,
    d_scale: Vec<f32>,
}

/// The FastWAM-like model's robot state as one more text token: `Linear(state_dim, text_dim)` of
/// the standardized state, appended after each sample's text tokens and unmasked, so every
/// expert's text cross-attention reads it.
#[derive(Clone, Debug)]
pub struct StateToken {
    linear: Linear,
    /// The tensors it registered.
    pub scope: ParamScope,
}

/// Activations of [`StateToken::forward`]: the text with the state token appended.
#[derive(Clone, Debug, Default)]
pub struct StateTokenActs {
    state: Vec<f32>,
    /// `(B, L + 1, text_dim)`: each sample's L text tokens, then its state token.
    pub tokens: Vec<f32>,
    /// `(B, L + 1)`: the text's mask, then true.
    pub mask: Vec<bool>,
    /// Tokens per sample, L + 1.
    pub len: usize,
}

impl StateTokenActs {
    /// The text with the state token, as an expert reads it.
    pub fn text(&self) -> TextInputs<'_> {
        TextInputs { tokens: &self.tokens, mask: &self.mask, len: self.len }
    }
}

impl StateToken {
    /// Registers `{name}.weight (text_dim, state_dim)` and `{name}.bias`.
    pub fn new(store: &mut ParamStore, name: &str, state_dim: usize, text_dim: usize) -> StateToken {
        let scope = ParamScope::open(store);
        let linear = Linear::new(store, name, state_dim, text_dim);
        StateToken { linear, scope: scope.close(store) }
    }

    /// PyTorch's Linear default ([`torch_defaults`]).
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        torch_defaults(store, &self.scope, self.linear.d_out, seed);
    }

    /// `text` and `state (B, state_dim)` into `a`: the text with each sample's state token appended.
    pub fn forward(&self, p: ParamValues<'_>, text: &TextInputs<'_>, state: &[f32], batch: usize, a: &mut StateTokenActs) {
        let (s, dt, l) = (self.linear.d_in, self.linear.d_out, text.len);
        assert_eq!(state.len(), batch * s, "one state of {s} floats per sample");
        a.state.clear();
        a.state.extend_from_slice(state);
        let mut token = vec![0.0; batch * dt];
        self.linear.forward(p, &a.state, batch, &mut token);
        a.len = l + 1;
        a.tokens.clear();
        a.mask.clear();
        for b in 0..batch {
            a.tokens.extend_from_slice(&text.tokens[b * l * dt..(b + 1) * l * dt]);
            a.tokens.extend_from_slice(&token[b * dt..(b + 1) * dt]);
            a.mask.extend_from_slice(&text.mask[b * l..(b + 1) * l]);
            a.mask.push(true);
        }
    }

    /// Backward from the gradients of the contexts that carry the token, each `(d (B, rows,
    /// text_dim), rows)` with the state token at row `a.len - 1` of every sample (an expert may
    /// pad the text after it).
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &StateTokenActs, d_contexts: &[(&[f32], usize)]) {
        let (dt, batch) = (self.linear.d_out, a.state.len() / self.linear.d_in);
        let mut d_token = vec![0.0; batch * dt];
        for &(d, rows) in d_contexts {
            for b in 0..batch {
                let row = b * rows + a.len - 1;
                d_token[b * dt..(b + 1) * dt].iter_mut().zip(&d[row * dt..(row + 1) * dt]).for_each(|(t, x)| *t += x);
            }
        }
        self.linear.backward(p, g, &a.state, batch, &d_token, None, false);
    }
}
