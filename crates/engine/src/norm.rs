//! Normalizations with their backward passes: LayerNorm (plain, modulated per row segment,
//! affine), RMSNorm with a weight, and the gated residual that goes with modulation.
//!
//! Modulation comes per *segment*: a contiguous range of rows that shares one row of
//! `shift`/`scale`/`gate` (in a DiT, the tokens of one sample that share a timestep). Segment
//! `i` reads modulation row `i`.

use std::ops::Range;

use rayon::prelude::*;

use crate::parallel::{rows_per_task, SyncPtr};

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
}

/// Normalizes one row: writes `xhat = (x - mean) * rstd` and returns rstd.
#[inline]
fn normalize_row(x: &[f32], xhat: &mut [f32], eps: f32) -> f32 {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let rstd = 1.0 / (var + eps).sqrt();
    for (h, v) in xhat.iter_mut().zip(x) {
        *h = (v - mean) * rstd;
    }
    rstd
}

/// `dx += rstd * (g - mean(g) - xhat * mean(g * xhat))`, the LayerNorm backward for `g = dL/dxhat`.
#[inline]
fn normalize_row_backward(g: &[f32], xhat: &[f32], rstd: f32, dx: &mut [f32]) {
    let n = g.len() as f32;
    let mean_g = g.iter().sum::<f32>() / n;
    let mean_gx = g.iter().zip(xhat).map(|(a, b)| a * b).sum::<f32>() / n;
    for ((d, &gi), &hi) in dx.iter_mut().zip(g).zip(xhat) {
        *d += rstd * (gi - mean_g - hi * mean_gx);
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
    let (xh, rs, yp) = (SyncPtr(xhat.as_mut_ptr()), SyncPtr(rstd.as_mut_ptr()), SyncPtr(y.as_mut_ptr()));
    segments.0.par_iter().enumerate().for_each(|(s, rows)| {
        let (sh, sc) = (&shift[s * dim..(s + 1) * dim], &scale[s * dim..(s + 1) * dim]);
        for r in rows.clone() {
            // SAFETY: segments are disjoint row ranges; each row is written by one task.
            let (xhat, y, rstd) = unsafe { (xh.slice(r * dim, dim), yp.slice(r * dim, dim), rs.slice(r, 1)) };
            rstd[0] = normalize_row(&x[r * dim..(r + 1) * dim], xhat, eps);
            for j in 0..dim {
                y[j] = xhat[j] * (1.0 + sc[j]) + sh[j];
            }
        }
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
    let (dxp, dsh, dsc) = (SyncPtr(dx.as_mut_ptr()), SyncPtr(dshift.as_mut_ptr()), SyncPtr(dscale.as_mut_ptr()));
    segments.0.par_iter().enumerate().for_each(|(s, rows)| {
        let sc = &scale[s * dim..(s + 1) * dim];
        // SAFETY: each segment owns its modulation rows and its input rows.
        let (dsh, dsc) = unsafe { (dsh.slice(s * dim, dim), dsc.slice(s * dim, dim)) };
        dsh.fill(0.0);
        dsc.fill(0.0);
        let mut g = vec![0.0f32; dim];
        for r in rows.clone() {
            let (dyr, xr) = (&dy[r * dim..(r + 1) * dim], &xhat[r * dim..(r + 1) * dim]);
            for j in 0..dim {
                dsh[j] += dyr[j];
                dsc[j] += dyr[j] * xr[j];
                g[j] = dyr[j] * (1.0 + sc[j]);
            }
            // SAFETY: as above.
            normalize_row_backward(&g, xr, rstd[r], unsafe { dxp.slice(r * dim, dim) });
        }
    });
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
    let chunk = rows_per_task(rows, dim);
    y[..rows * dim]
        .par_chunks_mut(chunk * dim)
        .zip(xhat[..rows * dim].par_chunks_mut(chunk * dim))
        .zip(rstd[..rows].par_chunks_mut(chunk))
        .zip(x[..rows * dim].par_chunks(chunk * dim))
        .for_each(|(((y, xh), rs), x)| {
            for (((y, xh), r), x) in y.chunks_exact_mut(dim).zip(xh.chunks_exact_mut(dim)).zip(rs).zip(x.chunks_exact(dim)) {
                *r = normalize_row(x, xh, eps);
                for j in 0..dim {
                    y[j] = xh[j] * w[j] + b[j];
                }
            }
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
    let chunk = rows_per_task(rows, dim);
    let (pw, pb) = dx[..rows * dim]
        .par_chunks_mut(chunk * dim)
        .zip(dy[..rows * dim].par_chunks(chunk * dim))
        .zip(xhat[..rows * dim].par_chunks(chunk * dim))
        .zip(rstd[..rows].par_chunks(chunk))
        .map(|(((dx, dy), xh), rs)| {
            let (mut pw, mut pb, mut g) = (vec![0.0f32; dim], vec![0.0f32; dim], vec![0.0f32; dim]);
            for (((dx, dy), xh), &r) in dx.chunks_exact_mut(dim).zip(dy.chunks_exact(dim)).zip(xh.chunks_exact(dim)).zip(rs) {
                for j in 0..dim {
                    pw[j] += dy[j] * xh[j];
                    pb[j] += dy[j];
                    g[j] = dy[j] * w[j];
                }
                normalize_row_backward(&g, xh, r, dx);
            }
            (pw, pb)
        })
        .reduce(
            || (vec![0.0f32; dim], vec![0.0f32; dim]),
            |(mut aw, mut ab), (bw, bb)| {
                for j in 0..dim {
                    aw[j] += bw[j];
                    ab[j] += bb[j];
                }
                (aw, ab)
            },
        );
    for j in 0..dim {
        dw[j] += pw[j];
        db[j] += pb[j];
    }
}

/// RMSNorm with weight: `y = x / sqrt(mean(x^2) + eps) * w`; writes `rinv` (rows) for backward.
pub fn rms_norm_forward(x: &[f32], rows: usize, dim: usize, eps: f32, w: &[f32], rinv: &mut [f32], y: &mut [f32]) {
    let chunk = rows_per_task(rows, dim);
    y[..rows * dim]
        .par_chunks_mut(chunk * dim)
        .zip(rinv[..rows].par_chunks_mut(chunk))
        .zip(x[..rows * dim].par_chunks(chunk * dim))
        .for_each(|((y, ri), x)| {
            for ((y, r), x) in y.chunks_exact_mut(dim).zip(ri).zip(x.chunks_exact(dim)) {
                let ms = x.iter().map(|v| v * v).sum::<f32>() / dim as f32;
                *r = 1.0 / (ms + eps).sqrt();
                for j in 0..dim {
                    y[j] = x[j] * *r * w[j];
                }
            }
        });
}

/// Backward of [`rms_norm_forward`]: writes `dx`, accumulates `dw`.
#[allow(clippy::too_many_arguments)]
pub fn rms_norm_backward(dy: &[f32], x: &[f32], rinv: &[f32], rows: usize, dim: usize, w: &[f32], dx: &mut [f32], dw: &mut [f32]) {
    let chunk = rows_per_task(rows, dim);
    let pw = dx[..rows * dim]
        .par_chunks_mut(chunk * dim)
        .zip(dy[..rows * dim].par_chunks(chunk * dim))
        .zip(x[..rows * dim].par_chunks(chunk * dim))
        .zip(rinv[..rows].par_chunks(chunk))
        .map(|(((dx, dy), x), ri)| {
            let mut pw = vec![0.0f32; dim];
            for (((dx, dy), x), &r) in dx.chunks_exact_mut(dim).zip(dy.chunks_exact(dim)).zip(x.chunks_exact(dim)).zip(ri) {
                let mut dot = 0.0f32;
                for j in 0..dim {
                    pw[j] += dy[j] * x[j] * r;
                    dot += w[j] * dy[j] * x[j];
                }
                let c = r * r * r * dot / dim as f32;
                for j in 0..dim {
                    dx[j] = r * w[j] * dy[j] - x[j] * c;
                }
            }
            pw
        })
        .reduce(|| vec![0.0f32; dim], |mut a, b| {
            for j in 0..dim {
                a[j] += b[j];
            }
            a
        });
    for j in 0..dim {
        dw[j] += pw[j];
    }
}

/// Gated residual: `out = x + gate[s] * y` per segment. x, y, out: (rows, dim); gate: (segments, dim).
pub fn gated_residual_forward(x: &[f32], y: &[f32], dim: usize, segments: &Segments, gate: &[f32], out: &mut [f32]) {
    let op = SyncPtr(out.as_mut_ptr());
    segments.0.par_iter().enumerate().for_each(|(s, rows)| {
        let g = &gate[s * dim..(s + 1) * dim];
        for r in rows.clone() {
            // SAFETY: segments are disjoint row ranges.
            let o = unsafe { op.slice(r * dim, dim) };
            let (xr, yr) = (&x[r * dim..(r + 1) * dim], &y[r * dim..(r + 1) * dim]);
            for j in 0..dim {
                o[j] = xr[j] + g[j] * yr[j];
            }
        }
    });
}

/// Backward of [`gated_residual_forward`] for the branch: writes `dy = gate * dout` and `dgate`.
/// (The residual path's gradient is `dout` itself.)
pub fn gated_residual_backward(dout: &[f32], y: &[f32], dim: usize, segments: &Segments, gate: &[f32], dy: &mut [f32], dgate: &mut [f32]) {
    let (dyp, dgp) = (SyncPtr(dy.as_mut_ptr()), SyncPtr(dgate.as_mut_ptr()));
    segments.0.par_iter().enumerate().for_each(|(s, rows)| {
        let g = &gate[s * dim..(s + 1) * dim];
        // SAFETY: each segment owns its gate row and its rows.
        let dg = unsafe { dgp.slice(s * dim, dim) };
        dg.fill(0.0);
        for r in rows.clone() {
            let d = unsafe { dyp.slice(r * dim, dim) };
            let (dor, yr) = (&dout[r * dim..(r + 1) * dim], &y[r * dim..(r + 1) * dim]);
            for j in 0..dim {
                dg[j] += dor[j] * yr[j];
                d[j] = g[j] * dor[j];
            }
        }
    });
}
