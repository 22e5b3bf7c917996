//! Normalizations with their backward passes: LayerNorm (plain, modulated per row segment,
//! affine), RMSNorm with a weight, and the gated residual that goes with modulation.
//!
//! Modulation comes per *segment*: a contiguous range of rows that shares one row of
//! `shift`/`scale`/`gate` (in a DiT, the tokens of one sample that share a timestep). Segment
//! `i` reads modulation row `i`.

use std::ops::Range;

use rayon::prelude::*;

use crate::parallel::{rows_per_task, SyncPtr, PAR_MIN};
use crate::simd::{dot, multiversion, sum};

/// Contiguous row ranges; segment `i` uses modulation row `i`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Segments(pub Vec<Range<usize>>);

impl Segments {
    /// Number of segments (modulation rows).
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// True when there is no segment.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Runs `f(segment, rows)` for every segment; over the rayon pool only when the rows hold
    /// at least [`PAR_MIN`] floats (a batch-1 sample's 48 tokens stay on the calling thread).
    fn for_each(&self, dim: usize, f: impl Fn(usize, Range<usize>) + Sync) {
        let rows: usize = self.0.iter().map(|r| r.len()).sum();
        if rows * dim < PAR_MIN {
            self.0.iter().enumerate().for_each(|(s, r)| f(s, r.clone()));
        } else {
            self.0.par_iter().enumerate().for_each(|(s, r)| f(s, r.clone()));
        }
    }
}

/// Runs `f(rows)` over `0..rows` in chunks of [`rows_per_task`], over the rayon pool only when
/// the rows hold at least [`PAR_MIN`] floats.
fn for_each_rows(rows: usize, dim: usize, f: impl Fn(Range<usize>) + Sync) {
    if rows * dim < PAR_MIN {
        f(0..rows);
    } else {
        let chunk = rows_per_task(rows, dim);
        (0..rows.div_ceil(chunk)).into_par_iter().for_each(|c| f(c * chunk..((c + 1) * chunk).min(rows)));
    }
}

/// As [`for_each_rows`], each chunk returning per-column partial sums `(2, dim)` (for a weight
/// and a bias gradient) that are added up.
fn sum_over_rows(rows: usize, dim: usize, f: impl Fn(Range<usize>, &mut [f32]) + Sync) -> Vec<f32> {
    let add = |mut a: Vec<f32>, b: Vec<f32>| {
        a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
        a
    };
    let part = |r: Range<usize>| {
        let mut acc = vec![0.0f32; 2 * dim];
        f(r, &mut acc);
        acc
    };
    if rows * dim < PAR_MIN {
        part(0..rows)
    } else {
        let chunk = rows_per_task(rows, dim);
        // Partials collected in order and summed sequentially: the result does not depend on how
        // rayon scheduled the tasks, so training (and --resume) is bit-reproducible.
        let parts: Vec<Vec<f32>> = (0..rows.div_ceil(chunk)).into_par_iter().map(|c| part(c * chunk..((c + 1) * chunk).min(rows))).collect();
        parts.into_iter().fold(vec![0.0; 2 * dim], add)
    }
}

/// Normalizes one row: writes `xhat = (x - mean) * rstd` and returns rstd.
#[inline(always)]
fn normalize_row(x: &[f32], xhat: &mut [f32], eps: f32) -> f32 {
    let n = x.len() as f32;
    let mean = sum(x) / n;
    for (h, v) in xhat.iter_mut().zip(x) {
        *h = v - mean;
    }
    let rstd = 1.0 / (dot(xhat, xhat) / n + eps).sqrt();
    xhat.iter_mut().for_each(|h| *h *= rstd);
    rstd
}

/// `dx += rstd * (g - mean(g) - xhat * mean(g * xhat))`, the LayerNorm backward for
/// `g = dL/dxhat = dy * w` (`w` the per-column factor after the normalization); `g` is formed
/// on the fly, so no scratch row is needed.
#[inline(always)]
fn normalize_row_backward(dy: &[f32], w: impl Fn(usize) -> f32, xhat: &[f32], rstd: f32, dx: &mut [f32]) {
    let n = dy.len() as f32;
    // Sums of g and g * xhat in 16 lanes (so the loop vectorizes), the tail serially.
    let (mut acc_g, mut acc_gx) = ([0.0f32; 16], [0.0f32; 16]);
    let body = dy.len() / 16 * 16;
    for (c, (d, h)) in dy[..body].chunks_exact(16).zip(xhat.chunks_exact(16)).enumerate() {
        for l in 0..16 {
            let g = d[l] * w(16 * c + l);
            acc_g[l] += g;
            acc_gx[l] += g * h[l];
        }
    }
    for j in body..dy.len() {
        let g = dy[j] * w(j);
        acc_g[0] += g;
        acc_gx[0] += g * xhat[j];
    }
    let mean_g = acc_g.iter().sum::<f32>() / n;
    let mean_gx = acc_gx.iter().sum::<f32>() / n;
    for (j, ((o, &d), &h)) in dx.iter_mut().zip(dy).zip(xhat).enumerate() {
        *o += rstd * (d * w(j) - mean_g - h * mean_gx);
    }
}

multiversion! {
    /// Rows of one segment: `xhat`, `rstd`, and `y = xhat * (1 + scale) + shift`.
    fn modulated_rows(x: &[f32], xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32], shift: &[f32], scale: &[f32], eps: f32) {
        let dim = shift.len();
        for (((x, xh), r), y) in x.chunks_exact(dim).zip(xhat.chunks_exact_mut(dim)).zip(rstd.iter_mut()).zip(y.chunks_exact_mut(dim)) {
            *r = normalize_row(x, xh, eps);
            for j in 0..dim {
                y[j] = xh[j] * (1.0 + scale[j]) + shift[j];
            }
        }
    }
}

multiversion! {
    /// Backward rows of one segment: `dx += ...`, `dshift = sum dy`, `dscale = sum dy * xhat`.
    fn modulated_rows_backward(dy: &[f32], xhat: &[f32], rstd: &[f32], scale: &[f32], dx: &mut [f32], dshift: &mut [f32], dscale: &mut [f32]) {
        let dim = scale.len();
        dshift.fill(0.0);
        dscale.fill(0.0);
        for (((dy, xh), &r), dx) in dy.chunks_exact(dim).zip(xhat.chunks_exact(dim)).zip(rstd).zip(dx.chunks_exact_mut(dim)) {
            for j in 0..dim {
                dshift[j] += dy[j];
                dscale[j] += dy[j] * xh[j];
            }
            normalize_row_backward(dy, |j| 1.0 + scale[j], xh, r, dx);
        }
    }
}

/// LayerNorm without affine, then `y = xhat * (1 + scale[s]) + shift[s]` per segment `s`.
///
/// x, xhat, y: (rows, dim); rstd: (rows); shift, scale: (segments, dim).
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_modulated_forward(
    x: &[f32],
    dim: usize,
    eps: f32,
    segments: &Segments,
    shift: &[f32],
    scale: &[f32],
    xhat: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
) {
    let rows = segments.0.iter().map(|r| r.end).max().unwrap_or(0);
    assert!(x.len() >= rows * dim && xhat.len() >= rows * dim && y.len() >= rows * dim && rstd.len() >= rows);
    assert!(shift.len() >= segments.len() * dim && scale.len() >= segments.len() * dim);
    let (xh, rs, yp) = (SyncPtr(xhat.as_mut_ptr()), SyncPtr(rstd.as_mut_ptr()), SyncPtr(y.as_mut_ptr()));
    segments.for_each(dim, |s, r| {
        let (a, n) = (r.start, r.len());
        // SAFETY: segments are disjoint row ranges inside the buffers (asserted above), so each
        // row is written by one task.
        let (xhat, rstd, y) = unsafe { (xh.slice(a * dim, n * dim), rs.slice(a, n), yp.slice(a * dim, n * dim)) };
        modulated_rows(&x[a * dim..(a + n) * dim], xhat, rstd, y, &shift[s * dim..(s + 1) * dim], &scale[s * dim..(s + 1) * dim], eps);
    });
}

/// Backward of [`layer_norm_modulated_forward`]: `dx += ...`; writes `dshift`, `dscale` (segments, dim).
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_modulated_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    dim: usize,
    segments: &Segments,
    scale: &[f32],
    dx: &mut [f32],
    dshift: &mut [f32],
    dscale: &mut [f32],
) {
    let rows = segments.0.iter().map(|r| r.end).max().unwrap_or(0);
    assert!(dy.len() >= rows * dim && xhat.len() >= rows * dim && dx.len() >= rows * dim && rstd.len() >= rows);
    assert!(scale.len() >= segments.len() * dim && dshift.len() >= segments.len() * dim && dscale.len() >= segments.len() * dim);
    let (dxp, dsh, dsc) = (SyncPtr(dx.as_mut_ptr()), SyncPtr(dshift.as_mut_ptr()), SyncPtr(dscale.as_mut_ptr()));
    segments.for_each(dim, |s, r| {
        let (a, n) = (r.start, r.len());
        // SAFETY: each segment owns its modulation rows and its input rows (asserted in bounds).
        let (dx, dsh, dsc) = unsafe { (dxp.slice(a * dim, n * dim), dsh.slice(s * dim, dim), dsc.slice(s * dim, dim)) };
        let rows = a * dim..(a + n) * dim;
        modulated_rows_backward(&dy[rows.clone()], &xhat[rows], &rstd[a..a + n], &scale[s * dim..(s + 1) * dim], dx, dsh, dsc);
    });
}

multiversion! {
    /// Rows of [`layer_norm_affine_forward`].
    fn affine_rows(x: &[f32], xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
        let dim = w.len();
        for (((x, xh), r), y) in x.chunks_exact(dim).zip(xhat.chunks_exact_mut(dim)).zip(rstd.iter_mut()).zip(y.chunks_exact_mut(dim)) {
            *r = normalize_row(x, xh, eps);
            for j in 0..dim {
                y[j] = xh[j] * w[j] + b[j];
            }
        }
    }
}

multiversion! {
    /// Rows of [`layer_norm_affine_backward`]; `acc (2, dim)` receives the rows' `dw` then `db`.
    fn affine_rows_backward(dy: &[f32], xhat: &[f32], rstd: &[f32], w: &[f32], dx: &mut [f32], acc: &mut [f32]) {
        let dim = w.len();
        let (pw, pb) = acc.split_at_mut(dim);
        for (((dx, dy), xh), &r) in dx.chunks_exact_mut(dim).zip(dy.chunks_exact(dim)).zip(xhat.chunks_exact(dim)).zip(rstd) {
            for j in 0..dim {
                pw[j] += dy[j] * xh[j];
                pb[j] += dy[j];
            }
            normalize_row_backward(dy, |j| w[j], xh, r, dx);
        }
    }
}

/// LayerNorm with affine weight and bias: `y = xhat * w + b`. x, xhat, y: (rows, dim).
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_affine_forward(
    x: &[f32],
    rows: usize,
    dim: usize,
    eps: f32,
    w: &[f32],
    b: &[f32],
    xhat: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
) {
    assert!(x.len() >= rows * dim && xhat.len() >= rows * dim && y.len() >= rows * dim && rstd.len() >= rows);
    let (xh, rs, yp) = (SyncPtr(xhat.as_mut_ptr()), SyncPtr(rstd.as_mut_ptr()), SyncPtr(y.as_mut_ptr()));
    for_each_rows(rows, dim, |r| {
        let (a, n) = (r.start, r.len());
        // SAFETY: the row chunks are disjoint and in bounds (asserted).
        let (xhat, rstd, y) = unsafe { (xh.slice(a * dim, n * dim), rs.slice(a, n), yp.slice(a * dim, n * dim)) };
        affine_rows(&x[a * dim..(a + n) * dim], xhat, rstd, y, &w[..dim], &b[..dim], eps);
    });
}

/// Backward of [`layer_norm_affine_forward`]: `dx += ...`, `dw += ...`, `db += ...`.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_affine_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    rows: usize,
    dim: usize,
    w: &[f32],
    dx: &mut [f32],
    dw: &mut [f32],
    db: &mut [f32],
) {
    assert!(dy.len() >= rows * dim && xhat.len() >= rows * dim && dx.len() >= rows * dim && rstd.len() >= rows);
    let dxp = SyncPtr(dx.as_mut_ptr());
    let acc = sum_over_rows(rows, dim, |r, acc| {
        let (a, n) = (r.start, r.len());
        // SAFETY: the row chunks are disjoint and in bounds (asserted).
        let dx = unsafe { dxp.slice(a * dim, n * dim) };
        affine_rows_backward(&dy[a * dim..(a + n) * dim], &xhat[a * dim..(a + n) * dim], &rstd[a..a + n], &w[..dim], dx, acc);
    });
    dw[..dim].iter_mut().zip(&acc[..dim]).for_each(|(o, v)| *o += v);
    db[..dim].iter_mut().zip(&acc[dim..]).for_each(|(o, v)| *o += v);
}

multiversion! {
    /// Rows of [`rms_norm_forward`].
    fn rms_rows(x: &[f32], rinv: &mut [f32], y: &mut [f32], w: &[f32], eps: f32) {
        let dim = w.len();
        for ((y, r), x) in y.chunks_exact_mut(dim).zip(rinv.iter_mut()).zip(x.chunks_exact(dim)) {
            *r = 1.0 / (dot(x, x) / dim as f32 + eps).sqrt();
            for j in 0..dim {
                y[j] = x[j] * *r * w[j];
            }
        }
    }
}

multiversion! {
    /// Rows of [`rms_norm_backward`]; `acc[..dim]` receives the rows' `dw`.
    fn rms_rows_backward(dy: &[f32], x: &[f32], rinv: &[f32], w: &[f32], dx: &mut [f32], acc: &mut [f32]) {
        let dim = w.len();
        for (((dx, dy), x), &r) in dx.chunks_exact_mut(dim).zip(dy.chunks_exact(dim)).zip(x.chunks_exact(dim)).zip(rinv) {
            for j in 0..dim {
                acc[j] += dy[j] * x[j] * r;
                dx[j] = w[j] * dy[j];
            }
            // dx = r w dy - x r^3 mean(w dy x); dx holds w dy here.
            let c = r * r * r * dot(dx, x) / dim as f32;
            for j in 0..dim {
                dx[j] = r * dx[j] - x[j] * c;
            }
        }
    }
}

/// RMSNorm with weight: `y = x / sqrt(mean(x^2) + eps) * w`; writes `rinv` (rows) for backward.
pub fn rms_norm_forward(x: &[f32], rows: usize, dim: usize, eps: f32, w: &[f32], rinv: &mut [f32], y: &mut [f32]) {
    assert!(x.len() >= rows * dim && y.len() >= rows * dim && rinv.len() >= rows);
    let (rp, yp) = (SyncPtr(rinv.as_mut_ptr()), SyncPtr(y.as_mut_ptr()));
    for_each_rows(rows, dim, |r| {
        let (a, n) = (r.start, r.len());
        // SAFETY: the row chunks are disjoint and in bounds (asserted).
        let (rinv, y) = unsafe { (rp.slice(a, n), yp.slice(a * dim, n * dim)) };
        rms_rows(&x[a * dim..(a + n) * dim], rinv, y, &w[..dim], eps);
    });
}

/// Backward of [`rms_norm_forward`]: writes `dx`, accumulates `dw`.
#[allow(clippy::too_many_arguments)]
pub fn rms_norm_backward(dy: &[f32], x: &[f32], rinv: &[f32], rows: usize, dim: usize, w: &[f32], dx: &mut [f32], dw: &mut [f32]) {
    assert!(dy.len() >= rows * dim && x.len() >= rows * dim && dx.len() >= rows * dim && rinv.len() >= rows);
    let dxp = SyncPtr(dx.as_mut_ptr());
    let acc = sum_over_rows(rows, dim, |r, acc| {
        let (a, n) = (r.start, r.len());
        // SAFETY: the row chunks are disjoint and in bounds (asserted).
        let dx = unsafe { dxp.slice(a * dim, n * dim) };
        rms_rows_backward(&dy[a * dim..(a + n) * dim], &x[a * dim..(a + n) * dim], &rinv[a..a + n], &w[..dim], dx, acc);
    });
    dw[..dim].iter_mut().zip(&acc[..dim]).for_each(|(o, v)| *o += v);
}

multiversion! {
    /// Rows of one segment of [`gated_residual_forward`].
    fn gated_rows(x: &[f32], y: &[f32], gate: &[f32], out: &mut [f32]) {
        let dim = gate.len();
        for ((o, x), y) in out.chunks_exact_mut(dim).zip(x.chunks_exact(dim)).zip(y.chunks_exact(dim)) {
            for j in 0..dim {
                o[j] = x[j] + gate[j] * y[j];
            }
        }
    }
}

multiversion! {
    /// Rows of one segment of [`gated_residual_backward`].
    fn gated_rows_backward(dout: &[f32], y: &[f32], gate: &[f32], dy: &mut [f32], dgate: &mut [f32]) {
        let dim = gate.len();
        dgate.fill(0.0);
        for ((d, dor), yr) in dy.chunks_exact_mut(dim).zip(dout.chunks_exact(dim)).zip(y.chunks_exact(dim)) {
            for j in 0..dim {
                dgate[j] += dor[j] * yr[j];
                d[j] = gate[j] * dor[j];
            }
        }
    }
}

/// Gated residual: `out = x + gate[s] * y` per segment. x, y, out: (rows, dim); gate: (segments, dim).
pub fn gated_residual_forward(x: &[f32], y: &[f32], dim: usize, segments: &Segments, gate: &[f32], out: &mut [f32]) {
    let rows = segments.0.iter().map(|r| r.end).max().unwrap_or(0);
    assert!(x.len() >= rows * dim && y.len() >= rows * dim && out.len() >= rows * dim && gate.len() >= segments.len() * dim);
    let op = SyncPtr(out.as_mut_ptr());
    segments.for_each(dim, |s, r| {
        let rows = r.start * dim..r.end * dim;
        // SAFETY: segments are disjoint row ranges (asserted in bounds).
        let out = unsafe { op.slice(rows.start, rows.len()) };
        gated_rows(&x[rows.clone()], &y[rows], &gate[s * dim..(s + 1) * dim], out);
    });
}

/// Backward of [`gated_residual_forward`] for the branch: writes `dy = gate * dout` and `dgate`.
/// (The residual path's gradient is `dout` itself.)
pub fn gated_residual_backward(dout: &[f32], y: &[f32], dim: usize, segments: &Segments, gate: &[f32], dy: &mut [f32], dgate: &mut [f32]) {
    let rows = segments.0.iter().map(|r| r.end).max().unwrap_or(0);
    assert!(dout.len() >= rows * dim && y.len() >= rows * dim && dy.len() >= rows * dim);
    assert!(gate.len() >= segments.len() * dim && dgate.len() >= segments.len() * dim);
    let (dyp, dgp) = (SyncPtr(dy.as_mut_ptr()), SyncPtr(dgate.as_mut_ptr()));
    segments.for_each(dim, |s, r| {
        let rows = r.start * dim..r.end * dim;
        // SAFETY: each segment owns its gate row and its rows (asserted in bounds).
        let (dy, dg) = unsafe { (dyp.slice(rows.start, rows.len()), dgp.slice(s * dim, dim)) };
        gated_rows_backward(&dout[rows.clone()], &y[rows], &gate[s * dim..(s + 1) * dim], dy, dg);
    });
}
