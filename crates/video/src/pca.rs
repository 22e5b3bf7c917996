//! The linear algebra of the PCA codec: products through `gemm`, a covariance accumulated in f64,
//! and the top eigenvectors of a symmetric matrix by subspace iteration.
//!
//! Everything here is deterministic: products are split over threads by blocks of output rows, each
//! block one single-threaded `gemm` call, so a value never depends on the thread count or schedule.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Blocks a product is split into at most (along its longer output side), for the thread pool.
const MAX_BLOCKS: usize = 8;
/// Fewest rows (or columns) of a block: `gemm` packs a whole operand per call, so thin blocks waste it.
const MIN_BLOCK: usize = 128;

/// `c (m, n) = a (m, k) @ b (k, n)`, every matrix given by its slice and `(row stride, column
/// stride)` in elements; `c` is row-major contiguous.
///
/// The longer side of `c` is cut into at most [`MAX_BLOCKS`] blocks of at least [`MIN_BLOCK`],
/// each one single-threaded `gemm` call on a rayon task; the cut depends on the shape alone, so
/// results do not depend on the thread count. Panics if a slice is too short for its shape and
/// strides (a caller's bug).
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul<T>(m: usize, k: usize, n: usize, a: &[T], a_strides: (usize, usize), b: &[T], b_strides: (usize, usize), c: &mut [T])
where
    T: Copy + Send + Sync + 'static + num_one::One,
{
    let extent = |rows: usize, cols: usize, (rs, cs): (usize, usize)| {
        if rows == 0 || cols == 0 {
            0
        } else {
            (rows - 1) * rs + (cols - 1) * cs + 1
        }
    };
    assert!(a.len() >= extent(m, k, a_strides), "matmul: lhs too short for {m}x{k}");
    assert!(b.len() >= extent(k, n, b_strides), "matmul: rhs too short for {k}x{n}");
    assert!(c.len() >= m * n, "matmul: dst too short for {m}x{n}");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].fill(T::zero());
        return;
    }
    let blocks = |len: usize| if m * n * k < 1 << 22 { 1 } else { len.div_ceil(MIN_BLOCK).clamp(1, MAX_BLOCKS) };
    if m >= n {
        let rows_per = m.div_ceil(blocks(m));
        c[..m * n].par_chunks_mut(rows_per * n).enumerate().for_each(|(blk, c_blk)| {
            let r0 = blk * rows_per;
            // SAFETY: rows r0..r0 + rows of a are in bounds by the assert on a; c_blk is rows x n.
            unsafe { gemm_block(c_blk.len() / n, k, n, &a[r0 * a_strides.0..], a_strides, b, b_strides, c_blk.as_mut_ptr(), n) }
        });
    } else {
        let cols_per = n.div_ceil(blocks(n));
        let parts: Vec<Vec<T>> = (0..n.div_ceil(cols_per))
            .into_par_iter()
            .map(|blk| {
                let (c0, cols) = (blk * cols_per, cols_per.min(n - blk * cols_per));
                let mut part = vec![T::zero(); m * cols];
                // SAFETY: columns c0..c0 + cols of b are in bounds by the assert on b; part is m x cols.
                unsafe { gemm_block(m, k, cols, a, a_strides, &b[c0 * b_strides.1..], b_strides, part.as_mut_ptr(), cols) }
                part
            })
            .collect();
        for (blk, part) in parts.iter().enumerate() {
            let (c0, cols) = (blk * cols_per, cols_per.min(n - blk * cols_per));
            for (row, src) in c[..m * n].chunks_exact_mut(n).zip(part.chunks_exact(cols)) {
                row[c0..c0 + cols].copy_from_slice(src);
            }
        }
    }
}

/// One single-threaded `gemm`: `c (m, n, row stride ldc) = a @ b`.
///
/// # Safety
/// `a` and `b` must hold every element their strides address for `m x k` and `k x n`; `c` must
/// be valid for writes of `m` rows of `ldc` (>= n) elements.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_block<T: Copy + 'static + num_one::One>(m: usize, k: usize, n: usize, a: &[T], sa: (usize, usize), b: &[T], sb: (usize, usize), c: *mut T, ldc: usize) {
    gemm::gemm(
        m,
        n,
        k,
        c,
        1,
        ldc as isize,
        false,
        a.as_ptr(),
        sa.1 as isize,
        sa.0 as isize,
        b.as_ptr(),
        sb.1 as isize,
        sb.0 as isize,
        T::zero(),
        T::one(),
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// The two constants `matmul` needs of its element type.
pub(crate) mod num_one {
    /// Zero and one of f32 / f64.
    pub trait One {
        /// 0.
        fn zero() -> Self;
        /// 1.
        fn one() -> Self;
    }
    impl One for f32 {
        fn zero() -> Self {
            0.0
        }
        fn one() -> Self {
            1.0
        }
    }
    impl One for f64 {
        fn zero() -> Self {
            0.0
        }
        fn one() -> Self {
            1.0
        }
    }
}

/// Mean and covariance of `n` samples of dimension `dim` given as `u8` pixels (`samples`, n x dim
/// row-major), each pixel scaled by `scale` (`u8 -> f32`, the codec's `p / 127.5 - 1`).
///
/// Returns `(mean (dim), covariance (dim x dim, row-major, divided by n), trace)` in f64. The
/// centred samples go through `gemm` in f32 blocks of [`COV_BLOCK`] rows (`X_b^T X_b`), each block's
/// product added into the f64 sum: values are in [-2, 2], so a block's f32 sum of 1024 products
/// keeps about 6 significant digits and the f64 total loses nothing more.
pub(crate) fn covariance(samples: &[u8], n: usize, dim: usize, scale: impl Fn(u8) -> f32 + Sync) -> (Vec<f64>, Vec<f64>, f64) {
    assert_eq!(samples.len(), n * dim, "covariance: {} bytes for {n} x {dim}", samples.len());
    assert!(n > 0, "covariance: no samples");
    let mut mean = vec![0f64; dim];
    for row in samples.chunks_exact(dim) {
        for (m, &p) in mean.iter_mut().zip(row) {
            *m += f64::from(scale(p));
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mean32: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let mut cov = vec![0f64; dim * dim];
    let mut block = vec![0f32; COV_BLOCK * dim];
    let mut prod = vec![0f32; dim * dim];
    for rows in samples.chunks(COV_BLOCK * dim) {
        let b = rows.len() / dim;
        let x = &mut block[..b * dim];
        x.par_chunks_mut(dim).zip(rows.par_chunks(dim)).for_each(|(x, r)| {
            for ((x, &p), &m) in x.iter_mut().zip(r).zip(&mean32) {
                *x = scale(p) - m;
            }
        });
        // X^T (dim x b): row stride 1, column stride dim.
        matmul(dim, b, dim, x, (1, dim), x, (dim, 1), &mut prod);
        cov.par_iter_mut().zip(prod.par_iter()).for_each(|(c, &p)| *c += f64::from(p));
    }
    // Exactly symmetric (the two triangles come from the same products, but in different orders).
    for i in 0..dim {
        for j in 0..i {
            let v = 0.5 * (cov[i * dim + j] + cov[j * dim + i]) / n as f64;
            cov[i * dim + j] = v;
            cov[j * dim + i] = v;
        }
        cov[i * dim + i] /= n as f64;
    }
    let trace = (0..dim).map(|i| cov[i * dim + i]).sum();
    (mean, cov, trace)
}

/// Rows of centred samples per `gemm` call in [`covariance`].
const COV_BLOCK: usize = 1024;

/// The `k` leading eigenpairs of a symmetric positive semi-definite matrix, as [`top_eigen`] finds them.
#[derive(Clone, Debug)]
pub(crate) struct Eigen {
    /// Eigenvalues, descending (k).
    pub values: Vec<f64>,
    /// Unit eigenvectors as rows (k x dim, row-major), each signed so that its largest-magnitude
    /// component is positive.
    pub vectors: Vec<f64>,
    /// Subspace iterations run.
    pub iterations: usize,
    /// Largest residual `|C v - lambda v|` of the k vectors, over the largest eigenvalue.
    pub residual: f64,
}

/// The `k` leading eigenpairs of the symmetric `dim x dim` matrix `c` (row-major).
///
/// Method: block subspace iteration with `p = k + 16` vectors (oversampling), each iteration one
/// product `Y = C Q` (a `p x dim x dim` gemm), Gram-Schmidt (twice) on `Y`, then Rayleigh-Ritz (the
/// p x p projected matrix `Q^T C Q` diagonalized by cyclic Jacobi, `Q` rotated onto its eigenvectors).
/// It stops when every one of the `k` Ritz pairs has a residual `|C v - lambda v|` below
/// `tolerance * lambda_1`, or after `max_iterations`.
///
/// Why this and not a full decomposition: only 48 of 768 or 3072 eigenvectors are wanted; a dense
/// symmetric eigensolver (tridiagonalization, O(dim^3) mostly in BLAS-2 steps) on 3072 x 3072 costs
/// tens of seconds here, while an iteration is one 64 x 3072 x 3072 product (about 0.05 s on
/// 2 cores) and the error of eigenvector `i` shrinks as `(lambda_{p+1} / lambda_i)^iterations`: image
/// patch spectra fall steeply, so tens of iterations suffice, and the residual test says when. No
/// crate is needed: the small Jacobi solver and Gram-Schmidt are a few lines, and `gemm` (already
/// the engine's) does the products.
///
/// Deterministic: the start block comes from `seed`, every step is a fixed sequence of operations.
pub(crate) fn top_eigen(c: &[f64], dim: usize, k: usize, seed: u64, max_iterations: usize, tolerance: f64) -> Eigen {
    assert_eq!(c.len(), dim * dim);
    assert!(k >= 1 && k <= dim, "top_eigen: k = {k} of dim {dim}");
    let p = (k + 16).min(dim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Q^T: p x dim, rows the current basis.
    let mut q: Vec<f64> = (0..p * dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
    orthonormalize_rows(&mut q, p, dim, &mut rng);
    let mut w = vec![0f64; p * dim];
    let mut values = vec![0f64; p];
    let mut iterations = 0;
    let residual = loop {
        // W = Q^T C (= (C Q)^T, C symmetric).
        matmul(p, dim, dim, &q, (dim, 1), c, (dim, 1), &mut w);
        // Rayleigh-Ritz: T = Q^T C Q = W Q (p x p), T = V diag(l) V^T.
        let mut t = vec![0f64; p * p];
        matmul(p, dim, p, &w, (dim, 1), &q, (1, dim), &mut t);
        let (l, v) = jacobi_eigen(&t, p);
        // Rotate: Q' = V^T Q^T rows, W' = V^T W (eigenvalues descending).
        let rotate = |m: &[f64]| {
            let mut out = vec![0f64; p * dim];
            matmul(p, p, dim, &v, (1, p), m, (dim, 1), &mut out);
            out
        };
        q = rotate(&q);
        w = rotate(&w);
        values.copy_from_slice(&l);
        iterations += 1;
        let scale = values[0].abs().max(f64::MIN_POSITIVE);
        let residual = (0..k)
            .into_par_iter()
            .map(|i| {
                let (wi, qi) = (&w[i * dim..(i + 1) * dim], &q[i * dim..(i + 1) * dim]);
                wi.iter().zip(qi).map(|(&a, &b)| (a - values[i] * b).powi(2)).sum::<f64>().sqrt()
            })
            .reduce(|| 0.0, f64::max)
            / scale;
        if residual <= tolerance || iterations >= max_iterations {
            break residual;
        }
        // Next block: C Q' = W'^T, orthonormalized.
        q.copy_from_slice(&w);
        orthonormalize_rows(&mut q, p, dim, &mut rng);
    };
    let mut vectors = q[..k * dim].to_vec();
    for row in vectors.chunks_exact_mut(dim) {
        let (mut best, mut at) = (0.0, 0);
        for (i, &x) in row.iter().enumerate() {
            if x.abs() > best {
                (best, at) = (x.abs(), i);
            }
        }
        if row[at] < 0.0 {
            row.iter_mut().for_each(|x| *x = -*x);
        }
    }
    Eigen { values: values[..k].to_vec(), vectors, iterations, residual }
}

/// Modified Gram-Schmidt on the `rows` rows of `m` (`rows x dim`), applied twice ("twice is
/// enough" for orthogonality to working precision). A row that vanishes (the block has lost rank:
/// the matrix has rank below `p`) is replaced by a random vector and orthonormalized again.
fn orthonormalize_rows(m: &mut [f64], rows: usize, dim: usize, rng: &mut ChaCha8Rng) {
    for i in 0..rows {
        let mut norm0 = dot(&m[i * dim..(i + 1) * dim], &m[i * dim..(i + 1) * dim]).sqrt();
        for attempt in 0..4 {
            for _pass in 0..2 {
                let (done, rest) = m.split_at_mut(i * dim);
                let row = &mut rest[..dim];
                for j in 0..i {
                    let prev = &done[j * dim..(j + 1) * dim];
                    let d = dot(row, prev);
                    row.iter_mut().zip(prev).for_each(|(r, &p)| *r -= d * p);
                }
            }
            let row = &mut m[i * dim..(i + 1) * dim];
            let norm = dot(row, row).sqrt();
            if norm > 1e-10 * norm0.max(f64::MIN_POSITIVE) && norm > 1e-300 {
                row.iter_mut().for_each(|r| *r /= norm);
                break;
            }
            assert!(attempt < 3, "orthonormalize_rows: cannot complete a basis of {rows} in dimension {dim}");
            row.iter_mut().for_each(|r| *r = rng.gen_range(-1.0..1.0));
            norm0 = dot(row, row).sqrt();
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x * y).sum()
}

/// Eigen-decomposition of the symmetric `n x n` matrix `a` (row-major) by cyclic Jacobi rotations:
/// `(values, vectors)` with the values descending and `vectors` column `i` (element `r * n + i`)
/// the unit eigenvector of value `i`. Converges quadratically; n is at most 64 here.
pub(crate) fn jacobi_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut a = a.to_vec();
    let mut v = vec![0f64; n * n];
    (0..n).for_each(|i| v[i * n + i] = 1.0);
    let total: f64 = a.iter().map(|x| x * x).sum();
    for _sweep in 0..100 {
        let off: f64 = (0..n).flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| a[i * n + j].powi(2)).sum();
        if off <= 1e-30 * total.max(f64::MIN_POSITIVE) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let (app, aqq) = (a[p * n + p], a[q * n + q]);
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let cs = 1.0 / (t * t + 1.0).sqrt();
                let sn = t * cs;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = cs * akp - sn * akq;
                    a[k * n + q] = sn * akp + cs * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = cs * apk - sn * aqk;
                    a[q * n + k] = sn * apk + cs * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = cs * vkp - sn * vkq;
                    v[k * n + q] = sn * vkp + cs * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| a[j * n + j].total_cmp(&a[i * n + i]).then(i.cmp(&j)));
    let values = order.iter().map(|&i| a[i * n + i]).collect();
    let mut vectors = vec![0f64; n * n];
    for (col, &i) in order.iter().enumerate() {
        for r in 0..n {
            vectors[r * n + col] = v[r * n + i];
        }
    }
    (values, vectors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matmul_matches_naive_with_strides() {
        // One block, row blocks and column blocks.
        for (m, k, n) in [(37, 19, 23), (300, 200, 100), (100, 200, 300)] {
            let a: Vec<f64> = (0..m * k).map(|i| ((i * 7) % 11) as f64 - 5.0).collect();
            let b: Vec<f64> = (0..k * n).map(|i| ((i * 5) % 13) as f64 - 6.0).collect();
            let mut c = vec![0f64; m * n];
            matmul(m, k, n, &a, (k, 1), &b, (n, 1), &mut c);
            // b^T as (n, k) with transposed strides: c2 = a @ (b^T)^T.
            let mut c2 = vec![0f64; m * n];
            let bt: Vec<f64> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            matmul(m, k, n, &a, (k, 1), &bt, (1, k), &mut c2);
            for i in 0..m {
                for j in 0..n {
                    let want: f64 = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
                    assert_eq!(c[i * n + j], want, "{m}x{k}x{n} at {i},{j}");
                    assert_eq!(c2[i * n + j], want, "{m}x{k}x{n} at {i},{j}");
                }
            }
        }
    }

    #[test]
    fn jacobi_diagonalizes() {
        let n = 6;
        let mut a = vec![0f64; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = 1.0 / (1 + i + j) as f64 + if i == j { i as f64 } else { 0.0 };
            }
        }
        let (l, v) = jacobi_eigen(&a, n);
        assert!(l.windows(2).all(|w| w[0] >= w[1]));
        for c in 0..n {
            for r in 0..n {
                let av: f64 = (0..n).map(|k| a[r * n + k] * v[k * n + c]).sum();
                assert!((av - l[c] * v[r * n + c]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn subspace_iteration_finds_the_leading_eigenvectors() {
        // C = U diag(l) U^T with a known orthonormal U (Householder reflection) and a spectrum
        // decaying like an image's.
        let dim = 200;
        let k = 10;
        let u0: Vec<f64> = (0..dim).map(|i| ((i * 37 % 101) as f64 - 50.0) / 50.0).collect();
        let nu = dot(&u0, &u0);
        let h = |i: usize, j: usize| f64::from(u8::from(i == j)) - 2.0 * u0[i] * u0[j] / nu;
        let lam: Vec<f64> = (0..dim).map(|i| 1.0 / (1.0 + i as f64).powf(1.5)).collect();
        let mut c = vec![0f64; dim * dim];
        for i in 0..dim {
            for j in 0..dim {
                c[i * dim + j] = (0..dim).map(|m| h(i, m) * lam[m] * h(j, m)).sum();
            }
        }
        let e = top_eigen(&c, dim, k, 3, 1000, 1e-10);
        assert!(e.residual <= 1e-10, "residual {}", e.residual);
        for (i, &l) in lam.iter().enumerate().take(k) {
            assert!((e.values[i] - l).abs() < 1e-9, "value {i}: {} vs {l}", e.values[i]);
            let along: f64 = (0..dim).map(|r| e.vectors[i * dim + r] * h(r, i)).sum();
            assert!((along.abs() - 1.0).abs() < 1e-8, "vector {i}: |cos| {along}");
        }
    }
}
