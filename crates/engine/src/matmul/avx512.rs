//! The AVX-512 copies of the two small-product kernels (32 zmm registers, 16 lanes).
//!
//! - [`gemm_nt`], the few-row `x W^T` kernel: tiles of 4 rows of `a` by 6 rows of `b`, 24 zmm
//!   accumulators over `k` in steps of one register (16 f32, the tail masked) and blocks of
//!   2 KiB per row, then per tile row one horizontal reduction that yields 4 outputs at once
//!   and two single ones. [`gemm_nt_bf16`] is the same traversal on bf16 rows: 32 elements per
//!   register, multiplied in pairs and accumulated in f32 by `vdpbf16ps` (AVX-512 BF16).
//! - [`gemm_nn`], the broadcast kernel: tiles of 6 rows by up to 64 columns (4 zmm), each `a`
//!   element broadcast against a row of `b`; no reduction, any `a` strides.

use std::arch::x86_64::*;

use crate::bf16::Bf16;

/// Rows of `a` per [`gemm_nt`] tile.
const NT_MR: usize = 4;
/// Rows of `b` (output columns) per [`gemm_nt`] tile: 4 x 6 = 24 accumulators, 6 `b` rows
/// and one `a` vector fill 31 of the 32 zmm registers. (6 x 4 ran at 150 GFLOP/s with the
/// weight from memory, 4 x 6 at 175: each `a` row is reloaded once per 6 weight rows.)
pub(super) const NT_NR: usize = 6;
/// Rows per [`gemm_nn`] tile.
const NN_MR: usize = 6;

/// How one element type feeds the few-row kernel: its register, its multiply-add into 16 f32
/// accumulator lanes, and its loads.
trait NtOperand: Copy {
    /// A zmm register of these elements.
    type Vec: Copy;
    /// Elements per register.
    const LANES: usize;
    /// `acc + a * b`, lane-summed into 16 f32 lanes.
    unsafe fn madd(acc: __m512, a: Self::Vec, b: Self::Vec) -> __m512;
    /// `LANES` elements at `p`.
    unsafe fn load(p: *const Self) -> Self::Vec;
    /// The first `n < LANES` elements at `p`, the rest zero.
    unsafe fn load_first(p: *const Self, n: usize) -> Self::Vec;
}

impl NtOperand for f32 {
    type Vec = __m512;
    const LANES: usize = 16;
    #[inline(always)]
    unsafe fn madd(acc: __m512, a: __m512, b: __m512) -> __m512 {
        _mm512_fmadd_ps(a, b, acc)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        _mm512_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn load_first(p: *const f32, n: usize) -> __m512 {
        _mm512_maskz_loadu_ps(((1u32 << n) - 1) as u16, p)
    }
}

impl NtOperand for Bf16 {
    type Vec = __m512bh;
    const LANES: usize = 32;
    /// Lane `l` gains `a[2l] b[2l] + a[2l+1] b[2l+1]`: products exact, sums in f32.
    #[inline(always)]
    unsafe fn madd(acc: __m512, a: __m512bh, b: __m512bh) -> __m512 {
        _mm512_dpbf16_ps(acc, a, b)
    }
    #[inline(always)]
    unsafe fn load(p: *const Bf16) -> __m512bh {
        // Both register types are 64 bytes of plain data.
        std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(p as *const __m512i))
    }
    #[inline(always)]
    unsafe fn load_first(p: *const Bf16, n: usize) -> __m512bh {
        std::mem::transmute::<__m512i, __m512bh>(_mm512_maskz_loadu_epi16(((1u64 << n) - 1) as u32, p as *const i16))
    }
}

/// `c[i * ldc + j] = [c +] bias[j] + sum_p a[i * lda + p] * b[j * ldb + p]`, `bias` nullable.
///
/// # Safety
/// As [`super::matmul_nt_strided`], `bias[..n]` in bounds when non-null, and the CPU must
/// have AVX-512F.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub unsafe fn gemm_nt(m: usize, n: usize, k: usize, a: *const f32, lda: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, bias: *const f32, acc: bool) {
    nt(m, n, k, a, lda, b, ldb, c, ldc, bias, acc)
}

/// [`gemm_nt`] on bf16 rows of `a` and `b` (lengths and strides in elements).
///
/// # Safety
/// As [`gemm_nt`], and the CPU must have AVX-512 BF16 and BW.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512bf16,avx2,fma")]
pub unsafe fn gemm_nt_bf16(m: usize, n: usize, k: usize, a: *const Bf16, lda: usize, b: *const Bf16, ldb: usize, c: *mut f32, ldc: usize, bias: *const f32, acc: bool) {
    nt(m, n, k, a, lda, b, ldb, c, ldc, bias, acc)
}

/// The traversal of [`gemm_nt`] for either operand type, inlined into each entry point.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn nt<T: NtOperand>(m: usize, n: usize, k: usize, a: *const T, lda: usize, b: *const T, ldb: usize, c: *mut f32, ldc: usize, bias: *const f32, acc: bool) {
    // Blocks of KC_BYTES per row along k: a 6-row tile of `b` is then 12 KiB and stays in L1
    // while all of `a` passes (with k = 2048 f32 whole rows it was evicted: 157 against 192
    // GFLOP/s). The first block writes c (with the bias), the next ones add to it.
    let kc_max = KC_BYTES / std::mem::size_of::<T>();
    let mut kb = 0;
    while kb < k {
        let kc = kc_max.min(k - kb);
        let first = kb == 0;
        let t = Tile { k: kc, lda, ldb, ldc, acc: acc || !first };
        block(m, n, &t, a.add(kb), b.add(kb), c, if first { bias } else { std::ptr::null() });
        kb += kc;
    }
}

/// Bytes of each row along `k` per block of [`gemm_nt`] (512 f32, 1024 bf16).
const KC_BYTES: usize = 2048;

/// One k-block of [`gemm_nt`]: every tile of `c` over `t.k` elements of `a`'s and `b`'s rows.
#[inline(always)]
unsafe fn block<T: NtOperand>(m: usize, n: usize, t: &Tile, a: *const T, b: *const T, c: *mut f32, bias: *const f32) {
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
                        $(($r, 6) => t.run::<T, $r, 6>(ai, bj, ci, biasj, pf),
                          ($r, 5) => t.run::<T, $r, 5>(ai, bj, ci, biasj, pf),
                          ($r, 4) => t.run::<T, $r, 4>(ai, bj, ci, biasj, pf),
                          ($r, 3) => t.run::<T, $r, 3>(ai, bj, ci, biasj, pf),
                          ($r, 2) => t.run::<T, $r, 2>(ai, bj, ci, biasj, pf),
                          ($r, _) => t.run::<T, $r, 1>(ai, bj, ci, biasj, pf),)*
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
    /// the row at `pf` (`k` elements) on the way.
    #[inline(always)]
    unsafe fn run<T: NtOperand, const R: usize, const C: usize>(&self, a: *const T, b: *const T, c: *mut f32, bias: *const f32, pf: *const T) {
        let mut sum = [[_mm512_setzero_ps(); C]; R];
        let mut p = 0;
        while p + T::LANES <= self.k {
            // One 64-byte line of the next tile per step (16 f32 or 32 bf16).
            _mm_prefetch::<_MM_HINT_T0>(pf.add(p) as *const i8);
            let bv: [T::Vec; C] = std::array::from_fn(|jj| T::load(b.add(jj * self.ldb + p)));
            for (ii, row) in sum.iter_mut().enumerate() {
                let av = T::load(a.add(ii * self.lda + p));
                for jj in 0..C {
                    row[jj] = T::madd(row[jj], av, bv[jj]);
                }
            }
            p += T::LANES;
        }
        if p < self.k {
            let rest = self.k - p;
            let bv: [T::Vec; C] = std::array::from_fn(|jj| T::load_first(b.add(jj * self.ldb + p), rest));
            for (ii, row) in sum.iter_mut().enumerate() {
                let av = T::load_first(a.add(ii * self.lda + p), rest);
                for jj in 0..C {
                    row[jj] = T::madd(row[jj], av, bv[jj]);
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
