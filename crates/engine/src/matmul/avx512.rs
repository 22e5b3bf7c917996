//! The AVX-512 copies of the two small-product kernels (32 zmm registers, 16 lanes).
//!
//! - [`gemm_nt`], the few-row `x W^T` kernel: tiles of 4 rows of `a` by 6 rows of `b`, 24 zmm
//!   accumulators over `k` in steps of 16 (the tail masked) and blocks of 512, then per tile row
//!   one horizontal reduction that yields 4 outputs at once and two single ones.
//! - [`gemm_nn`], the broadcast kernel: tiles of 6 rows by up to 64 columns (4 zmm), each `a`
//!   element broadcast against a row of `b`; no reduction, any `a` strides.

use std::arch::x86_64::*;

/// Rows of `a` per [`gemm_nt`] tile.
const NT_MR: usize = 4;
/// Rows of `b` (output columns) per [`gemm_nt`] tile: 4 x 6 = 24 accumulators, 6 `b` rows
/// and one `a` vector fill 31 of the 32 zmm registers. (6 x 4 ran at 150 GFLOP/s with the
/// weight from memory, 4 x 6 at 175: each `a` row is reloaded once per 6 weight rows.)
pub(super) const NT_NR: usize = 6;
/// Rows per [`gemm_nn`] tile.
const NN_MR: usize = 6;

/// `c[i * ldc + j] = [c +] bias[j] + sum_p a[i * lda + p] * b[j * ldb + p]`, `bias` nullable.
///
/// # Safety
/// As [`super::matmul_nt_strided`], `bias[..n]` in bounds when non-null, and the CPU must
/// have AVX-512F.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub unsafe fn gemm_nt(m: usize, n: usize, k: usize, a: *const f32, lda: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, bias: *const f32, acc: bool) {
    // Blocks of KC along k: a 6-row tile of `b` is then 12 KiB and stays in L1 while all of
    // `a` passes (with k = 2048 whole rows it was evicted: 157 against 192 GFLOP/s). The
    // first block writes c (with the bias), the next ones add to it.
    let mut kb = 0;
    while kb < k {
        let kc = KC.min(k - kb);
        let first = kb == 0;
        let t = Tile { k: kc, lda, ldb, ldc, acc: acc || !first };
        block(m, n, &t, a.add(kb), b.add(kb), c, if first { bias } else { std::ptr::null() });
        kb += kc;
    }
}

/// Floats of `k` per block of [`gemm_nt`].
const KC: usize = 512;

/// One k-block of [`gemm_nt`]: every tile of `c` over `t.k` floats of `a`'s and `b`'s rows.
#[inline(always)]
unsafe fn block(m: usize, n: usize, t: &Tile, a: *const f32, b: *const f32, c: *mut f32, bias: *const f32) {
    // `b`'s column tile outermost: its 6 rows stay in L1 while every row of `a` passes, so
    // the weight streams from memory once.
    let mut j = 0;
    while j < n {
        let nr = NT_NR.min(n - j);
        let (bj, cj, biasj) = (b.add(j * t.ldb), c.add(j), if bias.is_null() { bias } else { bias.add(j) });
        // Row tile q prefetches row q of the next column tile (one line per step; tiles
        // past the next tile's rows re-touch this tile's first row, in L1 already), so the
        // weight, which streams from memory, arrives spread over the tile instead of in one
        // burst at its start (48 x 512 x 512 from memory: 135 -> 155 GFLOP/s).
        let next_rows = NT_NR.min(n - j - nr);
        let mut i = 0;
        while i < m {
            let mr = NT_MR.min(m - i);
            let (ai, ci) = (a.add(i * t.lda), cj.add(i * t.ldc));
            let ti = i / NT_MR;
            let pf = if ti < next_rows { b.add((j + nr + ti) * t.ldb) } else { bj };
            macro_rules! go {
                ($($r:literal),*) => {
                    match (mr, nr) {
                        $(($r, 6) => t.run::<$r, 6>(ai, bj, ci, biasj, pf),
                          ($r, 5) => t.run::<$r, 5>(ai, bj, ci, biasj, pf),
                          ($r, 4) => t.run::<$r, 4>(ai, bj, ci, biasj, pf),
                          ($r, 3) => t.run::<$r, 3>(ai, bj, ci, biasj, pf),
                          ($r, 2) => t.run::<$r, 2>(ai, bj, ci, biasj, pf),
                          ($r, _) => t.run::<$r, 1>(ai, bj, ci, biasj, pf),)*
                        _ => unreachable!("tile rows are 1..=6"),
                    }
                };
            }
            go!(4, 3, 2, 1);
            i += mr;
        }
        j += nr;
    }
}

/// The sizes shared by every tile of one call.
struct Tile {
    k: usize,
    lda: usize,
    ldb: usize,
    ldc: usize,
    acc: bool,
}

impl Tile {
    /// One `R x C` output tile at `c`, from `R` rows at `a` and `C` rows at `b`, prefetching
    /// the row at `pf` (`k` floats) on the way.
    #[inline(always)]
    unsafe fn run<const R: usize, const C: usize>(&self, a: *const f32, b: *const f32, c: *mut f32, bias: *const f32, pf: *const f32) {
        let mut sum = [[_mm512_setzero_ps(); C]; R];
        let mut p = 0;
        while p + 16 <= self.k {
            _mm_prefetch::<_MM_HINT_T0>(pf.add(p) as *const i8);
            let bv: [__m512; C] = std::array::from_fn(|jj| _mm512_loadu_ps(b.add(jj * self.ldb + p)));
            for (ii, row) in sum.iter_mut().enumerate() {
                let av = _mm512_loadu_ps(a.add(ii * self.lda + p));
                for jj in 0..C {
                    row[jj] = _mm512_fmadd_ps(av, bv[jj], row[jj]);
                }
            }
            p += 16;
        }
        if p < self.k {
            let mask: __mmask16 = ((1u32 << (self.k - p)) - 1) as u16;
            let bv: [__m512; C] = std::array::from_fn(|jj| _mm512_maskz_loadu_ps(mask, b.add(jj * self.ldb + p)));
            for (ii, row) in sum.iter_mut().enumerate() {
                let av = _mm512_maskz_loadu_ps(mask, a.add(ii * self.lda + p));
                for jj in 0..C {
                    row[jj] = _mm512_fmadd_ps(av, bv[jj], row[jj]);
                }
            }
        }
        for (ii, row) in sum.iter().enumerate() {
            let out = c.add(ii * self.ldc);
            // The first 4 columns through one 4-way reduction, the rest one by one.
            let mut done = 0;
            if C >= 4 {
                let mut v = reduce4(row[0], row[1], row[2], row[3]);
                if !bias.is_null() {
                    v = _mm_add_ps(v, _mm_loadu_ps(bias));
                }
                if self.acc {
                    v = _mm_add_ps(v, _mm_loadu_ps(out));
                }
                _mm_storeu_ps(out, v);
                done = 4;
            }
            for (jj, s) in row.iter().enumerate().skip(done) {
                let mut v = _mm512_reduce_add_ps(*s);
                if !bias.is_null() {
                    v += *bias.add(jj);
                }
                if self.acc {
                    v += *out.add(jj);
                }
                *out.add(jj) = v;
            }
        }
    }
}

/// Columns per [`gemm_nn`] tile: 4 zmm registers.
const NN_COLS: usize = 64;

/// `c[i * ldc + j] = [c +] sum_p a[i * a.row + p * a.col] * b[p * ldb + j]`.
///
/// # Safety
/// As [`super::matmul_nn_strided`], and the CPU must have AVX-512F.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub unsafe fn gemm_nn(m: usize, n: usize, k: usize, a: *const f32, sa: super::Strides, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, acc: bool) {
    let mut j = 0;
    while j < n {
        let cols = NN_COLS.min(n - j);
        let vecs = cols.div_ceil(16);
        // Lanes of the last vector that are inside the matrix.
        let tail: __mmask16 = if cols.is_multiple_of(16) { 0xFFFF } else { ((1u32 << (cols % 16)) - 1) as u16 };
        let t = NnTile { k, sa, ldb, ldc, acc, tail };
        let mut i = 0;
        while i < m {
            let mr = NN_MR.min(m - i);
            let (ai, bj, cij) = (a.offset(i as isize * sa.row), b.add(j), c.add(i * ldc + j));
            macro_rules! go {
                ($($r:literal),*) => {
                    match (mr, vecs) {
                        $(($r, 4) => t.run::<$r, 4>(ai, bj, cij),
                          ($r, 3) => t.run::<$r, 3>(ai, bj, cij),
                          ($r, 2) => t.run::<$r, 2>(ai, bj, cij),
                          ($r, _) => t.run::<$r, 1>(ai, bj, cij),)*
                        _ => unreachable!("tile rows are 1..=6"),
                    }
                };
            }
            go!(6, 5, 4, 3, 2, 1);
            i += mr;
        }
        j += cols;
    }
}

/// The sizes shared by every tile of one [`gemm_nn`] column block.
struct NnTile {
    k: usize,
    sa: super::Strides,
    ldb: usize,
    ldc: usize,
    acc: bool,
    /// Lane mask of the block's last vector.
    tail: __mmask16,
}

impl NnTile {
    /// One `R x 16V` output tile at `c`, from `R` rows of `a` and `16V` columns of `b`.
    #[inline(always)]
    unsafe fn run<const R: usize, const V: usize>(&self, a: *const f32, b: *const f32, c: *mut f32) {
        let mask = |v: usize| if v + 1 == V { self.tail } else { 0xFFFF };
        let mut sum = [[_mm512_setzero_ps(); V]; R];
        for p in 0..self.k {
            let bp = b.add(p * self.ldb);
            let bv: [__m512; V] = std::array::from_fn(|v| _mm512_maskz_loadu_ps(mask(v), bp.add(16 * v)));
            for (r, row) in sum.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.offset(r as isize * self.sa.row + p as isize * self.sa.col));
                for v in 0..V {
                    row[v] = _mm512_fmadd_ps(av, bv[v], row[v]);
                }
            }
        }
        for (r, row) in sum.iter().enumerate() {
            let cr = c.add(r * self.ldc);
            for (v, s) in row.iter().enumerate() {
                let out = if self.acc { _mm512_add_ps(*s, _mm512_maskz_loadu_ps(mask(v), cr.add(16 * v))) } else { *s };
                _mm512_mask_storeu_ps(cr.add(16 * v), mask(v), out);
            }
        }
    }
}

/// `[sum(a0), sum(a1), sum(a2), sum(a3)]`: halve each to 256 bits, then three `hadd`s.
#[inline(always)]
unsafe fn reduce4(a0: __m512, a1: __m512, a2: __m512, a3: __m512) -> __m128 {
    let half = |v: __m512| _mm256_add_ps(_mm512_castps512_ps256(v), _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v))));
    let h01 = _mm256_hadd_ps(half(a0), half(a1));
    let h23 = _mm256_hadd_ps(half(a2), half(a3));
    let h = _mm256_hadd_ps(h01, h23);
    _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h))
}
