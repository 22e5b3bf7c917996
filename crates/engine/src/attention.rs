//! Multi-head softmax attention with a key mask, forward and backward.
//!
//! The mask ([`KeyMask`]) is either per sample (a text context's padding) or per query row,
//! the same for every sample: a block mask over groups of tokens ([`block_mask`]), as the
//! joint attention of several token streams needs. Masked keys get exactly zero probability,
//! so the backward needs no mask: it reads the probabilities.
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

/// Which keys each query may see.
#[derive(Clone, Copy, Debug)]
pub enum KeyMask<'a> {
    /// Every key.
    All,
    /// `(batch, tk)`: true for a sample's real keys, the same for all its queries.
    PerSample(&'a [bool]),
    /// `(tq, tk)`: true where query row `i` may see key `j`, the same for every sample.
    PerQuery(&'a [bool]),
}

impl KeyMask<'_> {
    /// The mask rows of sample `b`: one row `(tk)` shared by every query, or `(tq, tk)`.
    fn sample(&self, b: usize, tk: usize) -> Option<&[bool]> {
        match *self {
            KeyMask::All => None,
            KeyMask::PerSample(m) => Some(&m[b * tk..(b + 1) * tk]),
            KeyMask::PerQuery(m) => Some(m),
        }
    }
}

/// The dense `(tq, tk)` mask of a block pattern: query rows come in groups of `query_sizes`,
/// key rows in groups of `key_sizes` (both in token order), and `allowed (query groups, key
/// groups)` says which query group sees which key group. Panics if a query row would see no
/// key (its softmax would be undefined); callers validate their patterns first.
pub fn block_mask(query_sizes: &[usize], key_sizes: &[usize], allowed: &[bool]) -> Vec<bool> {
    assert_eq!(allowed.len(), query_sizes.len() * key_sizes.len(), "one entry per (query group, key group)");
    let tk: usize = key_sizes.iter().sum();
    let mut dense = Vec::with_capacity(query_sizes.iter().sum::<usize>() * tk);
    for (qg, &rows) in query_sizes.iter().enumerate() {
        let row: Vec<bool> = key_sizes.iter().enumerate().flat_map(|(kg, &n)| std::iter::repeat_n(allowed[qg * key_sizes.len() + kg], n)).collect();
        assert!(rows == 0 || row.contains(&true), "query group {qg} sees no key");
        for _ in 0..rows {
            dense.extend_from_slice(&row);
        }
    }
    dense
}

multiversion! {
    /// `s (tq, tk) <- softmax(scale * s)` per row, masked keys at exactly 0. `mask` is one row
    /// `(tk)` for every query or one per query `(tq, tk)`. Each pass is a separate loop so that
    /// it vectorizes (the reductions through the lane helpers of [`crate::simd`]).
    fn softmax_rows(s: &mut [f32], tk: usize, scale: f32, mask: Option<&[bool]>) {
        let per_query = mask.is_some_and(|m| m.len() != tk);
        for (r, row) in s.chunks_exact_mut(tk).enumerate() {
            let mask = if per_query { mask.map(|m| &m[r * tk..(r + 1) * tk]) } else { mask };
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

/// `o = softmax(q k^T / sqrt(hd) + mask) v`. Every query must see at least one key.
///
/// One rayon task per (sample, head); the scores come from the dot-product kernel (q and k are
/// both read along the head's channels), `P v` from the broadcast kernel.
pub fn attention_forward(s: AttentionShape, q: &[f32], k: &[f32], v: &[f32], key_mask: KeyMask<'_>, p: &mut [f32], o: &mut [f32]) {
    let inner = s.inner();
    let scale = 1.0 / (s.head_dim as f32).sqrt();
    assert!(q.len() >= s.batch * s.tq * inner && k.len() >= s.batch * s.tk * inner && v.len() >= s.batch * s.tk * inner);
    assert!(p.len() >= s.batch * s.heads * s.tq * s.tk && o.len() >= s.batch * s.tq * inner);
    match key_mask {
        KeyMask::All => {}
        KeyMask::PerSample(m) => assert!(m.len() >= s.batch * s.tk),
        KeyMask::PerQuery(m) => assert_eq!(m.len(), s.tq * s.tk, "a per-query mask is (tq, tk)"),
    }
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
        softmax_rows(pbh, s.tk, scale, key_mask.sample(b, s.tk));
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

    /// A dense reference in f64: per (sample, head), scores over the allowed keys only.
    fn reference(s: AttentionShape, q: &[f32], k: &[f32], v: &[f32], allowed: impl Fn(usize, usize, usize) -> bool) -> Vec<f64> {
        let (inner, hd) = (s.inner(), s.head_dim);
        let mut o = vec![0.0f64; s.batch * s.tq * inner];
        for b in 0..s.batch {
            for h in 0..s.heads {
                for i in 0..s.tq {
                    let qi = &q[(b * s.tq + i) * inner + h * hd..][..hd];
                    let scores: Vec<Option<f64>> = (0..s.tk)
                        .map(|j| {
                            let kj = &k[(b * s.tk + j) * inner + h * hd..][..hd];
                            allowed(b, i, j).then(|| qi.iter().zip(kj).map(|(a, c)| *a as f64 * *c as f64).sum::<f64>() / (hd as f64).sqrt())
                        })
                        .collect();
                    let max = scores.iter().flatten().fold(f64::NEG_INFINITY, |m, &x| m.max(x));
                    let z: f64 = scores.iter().flatten().map(|x| (x - max).exp()).sum();
                    for (j, sc) in scores.iter().enumerate() {
                        if let Some(sc) = sc {
                            let w = (sc - max).exp() / z;
                            for c in 0..hd {
                                o[(b * s.tq + i) * inner + h * hd + c] += w * v[(b * s.tk + j) * inner + h * hd + c] as f64;
                            }
                        }
                    }
                }
            }
        }
        o
    }

    /// Three token groups of 2, 3 and 2 rows: group 0 sees itself, group 1 sees 0 and 1, group
    /// 2 sees 0 and 2 (the pattern of a joint attention with a first-frame-causal stream).
    fn group_mask() -> (Vec<bool>, impl Fn(usize, usize, usize) -> bool) {
        let group = |t: usize| match t {
            0..2 => 0,
            2..5 => 1,
            _ => 2,
        };
        let allowed = [true, false, false, true, true, false, true, false, true];
        (block_mask(&[2, 3, 2], &[2, 3, 2], &allowed), move |_b, i, j| allowed[group(i) * 3 + group(j)])
    }

    #[test]
    fn block_mask_lays_groups_out_row_by_row() {
        let m = block_mask(&[1, 2], &[2, 1], &[true, false, false, true]);
        assert_eq!(m, [true, true, false, false, false, true, false, false, true]);
    }

    #[test]
    #[should_panic(expected = "sees no key")]
    fn block_mask_refuses_a_blind_query_group() {
        block_mask(&[1, 1], &[1, 1], &[true, false, false, false]);
    }

    #[test]
    fn forward_matches_the_dense_reference_under_every_mask() {
        let s = AttentionShape { batch: 2, tq: 7, tk: 7, heads: 2, head_dim: 4 };
        let (q, k, v) = (lcg(2 * 7 * 8, 11), lcg(2 * 7 * 8, 12), lcg(2 * 7 * 8, 13));
        let per_sample: Vec<bool> = (0..14).map(|i| i != 3 && i < 12).collect();
        let (groups, group_allowed) = group_mask();
        type Allowed<'a> = Box<dyn Fn(usize, usize, usize) -> bool + 'a>;
        let cases: [(KeyMask<'_>, Allowed<'_>); 3] = [
            (KeyMask::All, Box::new(|_, _, _| true)),
            (KeyMask::PerSample(&per_sample), Box::new(|b, _, j| per_sample[b * 7 + j])),
            (KeyMask::PerQuery(&groups), Box::new(group_allowed)),
        ];
        for (mask, allowed) in cases {
            let (mut p, mut o) = (vec![0.0; 2 * 2 * 7 * 7], vec![0.0; 2 * 7 * 8]);
            attention_forward(s, &q, &k, &v, mask, &mut p, &mut o);
            let want = reference(s, &q, &k, &v, &allowed);
            for (i, (a, b)) in o.iter().zip(&want).enumerate() {
                assert!((*a as f64 - b).abs() < 1e-6, "{mask:?} [{i}]: {a} vs {b}");
            }
            // Masked keys carry exactly zero probability.
            for (idx, &pv) in p.iter().enumerate() {
                let (b, i, j) = (idx / (2 * 49), (idx / 7) % 7, idx % 7);
                if !allowed(b, i, j) {
                    assert_eq!(pv, 0.0);
                }
            }
        }
    }

    /// Loss = sum(o * w) for a fixed random w; its gradients checked by central differences.
    fn check_backward(s: AttentionShape, mask: KeyMask<'_>) -> (Vec<f32>, Vec<f32>) {
        let inner = s.inner();
        let (q, k, v) = (lcg(s.batch * s.tq * inner, 1), lcg(s.batch * s.tk * inner, 2), lcg(s.batch * s.tk * inner, 3));
        let w = lcg(s.batch * s.tq * inner, 4);
        let plen = s.batch * s.heads * s.tq * s.tk;
        let loss = |q: &[f32], k: &[f32], v: &[f32]| -> f64 {
            let (mut p, mut o) = (vec![0.0; plen], vec![0.0; s.batch * s.tq * inner]);
            attention_forward(s, q, k, v, mask, &mut p, &mut o);
            o.iter().zip(&w).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
        };
        let (mut p, mut o) = (vec![0.0; plen], vec![0.0; s.batch * s.tq * inner]);
        attention_forward(s, &q, &k, &v, mask, &mut p, &mut o);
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
        (dk, dv)
    }

    #[test]
    fn backward_matches_finite_differences_with_mask() {
        let s = AttentionShape { batch: 2, tq: 3, tk: 4, heads: 2, head_dim: 4 };
        let mask = vec![true, true, true, true, true, true, false, false];
        let (dk, dv) = check_backward(s, KeyMask::PerSample(&mask));
        // Masked keys get exactly zero gradient.
        for i in 6 * 8..8 * 8 {
            assert_eq!(dk[i], 0.0);
            assert_eq!(dv[i], 0.0);
        }
    }

    #[test]
    fn backward_matches_finite_differences_with_a_block_mask() {
        let s = AttentionShape { batch: 2, tq: 7, tk: 7, heads: 2, head_dim: 4 };
        let (groups, _) = group_mask();
        check_backward(s, KeyMask::PerQuery(&groups));
    }
}
