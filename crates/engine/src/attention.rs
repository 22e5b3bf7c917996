//! Multi-head softmax attention with an optional key mask, forward and backward.
//!
//! Layout: q `(batch, tq, heads * hd)`, k and v `(batch, tk, heads * hd)`, head `h` in channels
//! `h*hd .. (h+1)*hd` (no transposes: the per-head products read strided views). The attention
//! probabilities `p (batch, heads, tq, tk)` are kept for the backward pass.
//!
//! The blocks are tiny (48 x 64 per head), where `gemm`'s dispatch and packing cost more than
//! the arithmetic, so the per-head products use the engine's small kernels
//! ([`matmul_nt_strided`], [`matmul_nn_strided`]) and the softmax is vectorized.

use std::cell::RefCell;

use rayon::prelude::*;

use crate::matmul::{matmul_nn_strided, matmul_nt_strided, Strides};
use crate::parallel::SyncPtr;
use crate::simd::{self, exp, multiversion};

/// Sizes of one attention call.
#[derive(Clone, Copy, Debug)]
pub struct AttentionShape {
    /// Batch size.
    pub batch: usize,
    /// Query tokens per sample.
    pub tq: usize,
    /// Key tokens per sample.
    pub tk: usize,
    /// Number of heads.
    pub heads: usize,
    /// Width of one head.
    pub head_dim: usize,
}

impl AttentionShape {
    fn inner(&self) -> usize {
        self.heads * self.head_dim
    }
}

thread_local! {
    /// Each pool thread's `dP`/`dS` block for [`attention_backward`], grown once and reused, so
    /// the backward allocates nothing per call.
    static DS_SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

multiversion! {
    /// `s (tq, tk) <- softmax(scale * s)` per row, masked keys (`mask[j]` false) at exactly 0.
    /// Each pass is a separate loop so that it vectorizes (the reductions through the lane
    /// helpers of [`crate::simd`]).
    fn softmax_rows(s: &mut [f32], tk: usize, scale: f32, mask: Option<&[bool]>) {
        for row in s.chunks_exact_mut(tk) {
            match mask {
                Some(m) => row.iter_mut().zip(m).for_each(|(x, &keep)| *x = if keep { *x * scale } else { f32::NEG_INFINITY }),
                None => row.iter_mut().for_each(|x| *x *= scale),
            }
            let max = simd::max(row);
            // exp(-inf) is 0: the masked keys drop out.
            row.iter_mut().for_each(|x| *x = exp(*x - max));
            let inv = 1.0 / simd::sum(row);
            row.iter_mut().for_each(|x| *x *= inv);
        }
    }
}

multiversion! {
    /// `ds <- scale * P * (dP - rowsum(dP * P))`: the softmax backward, `ds` holding dP on entry.
    fn softmax_backward_rows(ds: &mut [f32], p: &[f32], tk: usize, scale: f32) {
        for (dr, pr) in ds.chunks_exact_mut(tk).zip(p.chunks_exact(tk)) {
            let dot = simd::dot(dr, pr);
            for (d, &pv) in dr.iter_mut().zip(pr) {
                *d = pv * (*d - dot) * scale;
            }
        }
    }
}

/// `o = softmax(q k^T / sqrt(hd) + mask) v`; `key_mask (batch, tk)` is true for real keys.
/// Every sample must have at least one real key.
///
/// One rayon task per (sample, head); the scores come from the dot-product kernel (q and k are
/// both read along the head's channels), `P v` from the broadcast kernel.
pub fn attention_forward(s: AttentionShape, q: &[f32], k: &[f32], v: &[f32], key_mask: Option<&[bool]>, p: &mut [f32], o: &mut [f32]) {
    let inner = s.inner();
    let scale = 1.0 / (s.head_dim as f32).sqrt();
    assert!(q.len() >= s.batch * s.tq * inner && k.len() >= s.batch * s.tk * inner && v.len() >= s.batch * s.tk * inner);
    assert!(p.len() >= s.batch * s.heads * s.tq * s.tk && o.len() >= s.batch * s.tq * inner);
    assert!(key_mask.is_none_or(|m| m.len() >= s.batch * s.tk));
    let (pp, op) = (SyncPtr(p.as_mut_ptr()), SyncPtr(o.as_mut_ptr()));
    (0..s.batch * s.heads).into_par_iter().for_each(|bh| {
        let (b, h) = (bh / s.heads, bh % s.heads);
        let qb = b * s.tq * inner + h * s.head_dim;
        let kb = b * s.tk * inner + h * s.head_dim;
        // SAFETY: task (b, h) writes only its own p block and the head-h columns of sample b in
        // o; the asserts bound every read.
        let pbh = unsafe { pp.slice(bh * s.tq * s.tk, s.tq * s.tk) };
        unsafe {
            matmul_nt_strided(s.tq, s.head_dim, s.tk, q.as_ptr().add(qb), inner, k.as_ptr().add(kb), inner, pbh.as_mut_ptr(), s.tk, false);
        }
        softmax_rows(pbh, s.tk, scale, key_mask.map(|m| &m[b * s.tk..(b + 1) * s.tk]));
        unsafe {
            let pview = Strides { row: s.tk as isize, col: 1 };
            matmul_nn_strided(s.tq, s.tk, s.head_dim, pbh.as_ptr(), pview, v.as_ptr().add(kb), inner, op.ptr().add(qb), inner, false);
        }
    });
}

/// Backward of [`attention_forward`]: writes `dq`, `dk`, `dv` (same layouts as q, k, v).
#[allow(clippy::too_many_arguments)]
pub fn attention_backward(s: AttentionShape, q: &[f32], k: &[f32], v: &[f32], p: &[f32], d_o: &[f32], dq: &mut [f32], dk: &mut [f32], dv: &mut [f32]) {
    let inner = s.inner();
    let scale = 1.0 / (s.head_dim as f32).sqrt();
    assert!(q.len() >= s.batch * s.tq * inner && k.len() >= s.batch * s.tk * inner && v.len() >= s.batch * s.tk * inner);
    assert!(p.len() >= s.batch * s.heads * s.tq * s.tk && d_o.len() >= s.batch * s.tq * inner);
    assert!(dq.len() >= s.batch * s.tq * inner && dk.len() >= s.batch * s.tk * inner && dv.len() >= s.batch * s.tk * inner);
    let (dqp, dkp, dvp) = (SyncPtr(dq.as_mut_ptr()), SyncPtr(dk.as_mut_ptr()), SyncPtr(dv.as_mut_ptr()));
    (0..s.batch * s.heads).into_par_iter().for_each(|bh| {
        let (b, h) = (bh / s.heads, bh % s.heads);
        let qb = b * s.tq * inner + h * s.head_dim;
        let kb = b * s.tk * inner + h * s.head_dim;
        let pbh = &p[bh * s.tq * s.tk..(bh + 1) * s.tq * s.tk];
        // (row, col) strides of P (tq, tk) read as is and transposed.
        let (pview, pview_t) = (Strides { row: s.tk as isize, col: 1 }, Strides { row: 1, col: s.tk as isize });
        DS_SCRATCH.with_borrow_mut(|ds| {
            ds.resize(s.tq * s.tk, 0.0);
            // SAFETY: all pointers stay in the (b, h) blocks (asserted lengths); task (b, h)
            // writes only head-h columns of sample b in dq, dk, dv, and its thread's scratch.
            unsafe {
                // dP = dO V^T  (tq, tk)
                matmul_nt_strided(s.tq, s.head_dim, s.tk, d_o.as_ptr().add(qb), inner, v.as_ptr().add(kb), inner, ds.as_mut_ptr(), s.tk, false);
            }
            softmax_backward_rows(ds, pbh, s.tk, scale);
            unsafe {
                // dQ = dS K (tq, hd); dK = dS^T Q (tk, hd); dV = P^T dO (tk, hd)
                matmul_nn_strided(s.tq, s.tk, s.head_dim, ds.as_ptr(), pview, k.as_ptr().add(kb), inner, dqp.ptr().add(qb), inner, false);
                matmul_nn_strided(s.tk, s.tq, s.head_dim, ds.as_ptr(), pview_t, q.as_ptr().add(qb), inner, dkp.ptr().add(kb), inner, false);
                matmul_nn_strided(s.tk, s.tq, s.head_dim, pbh.as_ptr(), pview_t, d_o.as_ptr().add(qb), inner, dvp.ptr().add(kb), inner, false);
            }
        });
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    /// Loss = sum(o * w) for a fixed random w; its gradients checked by central differences.
    #[test]
    fn backward_matches_finite_differences_with_mask() {
        let s = AttentionShape { batch: 2, tq: 3, tk: 4, heads: 2, head_dim: 4 };
        let inner = 8;
        let (q, k, v) = (lcg(2 * 3 * inner, 1), lcg(2 * 4 * inner, 2), lcg(2 * 4 * inner, 3));
        let w = lcg(2 * 3 * inner, 4);
        let mask = vec![true, true, true, true, true, true, false, false];
        let loss = |q: &[f32], k: &[f32], v: &[f32]| -> f64 {
            let mut p = vec![0.0; 2 * 2 * 3 * 4];
            let mut o = vec![0.0; 2 * 3 * inner];
            attention_forward(s, q, k, v, Some(&mask), &mut p, &mut o);
            o.iter().zip(&w).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
        };
        let mut p = vec![0.0; 2 * 2 * 3 * 4];
        let mut o = vec![0.0; 2 * 3 * inner];
        attention_forward(s, &q, &k, &v, Some(&mask), &mut p, &mut o);
        let (mut dq, mut dk, mut dv) = (vec![0.0; q.len()], vec![0.0; k.len()], vec![0.0; v.len()]);
        attention_backward(s, &q, &k, &v, &p, &w, &mut dq, &mut dk, &mut dv);
        let h = 1e-2f32;
        for (which, grad) in [(0, &dq), (1, &dk), (2, &dv)] {
            for i in 0..grad.len() {
                let mut args = [q.clone(), k.clone(), v.clone()];
                args[which][i] += h;
                let up = loss(&args[0], &args[1], &args[2]);
                args[which][i] -= 2.0 * h;
                let dn = loss(&args[0], &args[1], &args[2]);
                let fd = (up - dn) / (2.0 * h as f64);
                assert!((fd - grad[i] as f64).abs() < 2e-3, "arg {which} [{i}]: {} vs {fd}", grad[i]);
            }
        }
        // Masked keys get exactly zero gradient and zero probability.
        for i in 6 * inner..8 * inner {
            assert_eq!(dk[i], 0.0);
            assert_eq!(dv[i], 0.0);
        }
    }
}
