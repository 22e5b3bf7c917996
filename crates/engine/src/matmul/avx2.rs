//! The AVX2 + FMA copies of the two small-product kernels, for CPUs without AVX-512 (16 ymm
//! registers, 8 lanes, no mask registers: tails go through `vmaskmovps` with a lane vector).
//!
//! - [`gemm_nt`], the few-row `x W^T` kernel: tiles of 4 rows of `a` by 3 rows of `b`, 12 ymm
//!   accumulators over `k` in steps of 8 (the tail masked) and blocks of 1024; the 3 `b` vectors
//!   and one `a` vector fill the 16 registers exactly (4 x 4 would spill). Per tile row one
//!   `hadd` reduction yields its 3 outputs at once.
//! - [`gemm_nn`], the broadcast kernel: tiles of 6 rows by up to 16 columns (2 ymm), each `a`
//!   element broadcast against a row of `b`: 12 accumulators, 2 `b` vectors, one broadcast.

use std::arch::x86_64::*;

/// Rows of `a` per [`gemm_nt`] tile.
const NT_MR: usize = 4;
/// Rows of `b` (output columns) per [`gemm_nt`] tile.
pub(super) const NT_NR: usize = 3;
/// Floats of `k` per block of [`gemm_nt`]: a 3-row tile of `b` is then 12 KiB and stays in L1
/// (32 KiB) while the 48 x 1024 block of `a` (192 KiB) passes from L2 (512 KiB on Zen 3).
/// Measured on one Zen 3 core, 48 x 2048 x 512: 50, 57, 66, 68 GFLOP/s at 256, 512, 1024, 2048;
/// 1024 is within 1.5 GFLOP/s of the best on every shape of the presets.
const KC: usize = 1024;
/// Rows per [`gemm_nn`] tile.
const NN_MR: usize = 6;
/// Columns per [`gemm_nn`] tile: 2 ymm registers.
const NN_COLS: usize = 16;

/// The lane mask of the first `n` (0..=8) of 8 lanes, as `vmaskmovps` reads it.
#[inline(always)]
unsafe fn lanes(n: usize) -> __m256i {
    _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))
}

/// `c[i * ldc + j] = [c +] bias[j] + sum_p a[i * lda + p] * b[j * ldb + p]`, `bias` nullable.
///
/// # Safety
/// As [`super::matmul_nt_strided`], `bias[..n]` in bounds when non-null, and the CPU must
/// have AVX2 and FMA.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn gemm_nt(m: usize, n: usize, k: usize, a: *const f32, lda: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, bias: *const f32, acc: bool) {
    // The first k-block writes c (with the bias), the next ones add to it.
    let mut kb = 0;
    while kb < k {
        let kc = KC.min(k - kb);
        let first = kb == 0;
        let t = Tile { k: kc, lda, ldb, ldc, acc: acc || !first };
        block(m, n, &t, a.add(kb), b.add(kb), c, if first { bias } else { std::ptr::null() });
        kb += kc;
    }
}

/// One k-block of [`gemm_nt`]: every tile of `c` over `t.k` floats of `a`'s and `b`'s rows.
#[inline(always)]
unsafe fn block(m: usize, n: usize, t: &Tile, a: *const f32, b: *const f32, c: *mut f32, bias: *const f32) {
    // `b`'s column tile outermost, so the weight streams from memory once; row tile q
    // prefetches row q of the next column tile, as the AVX-512 kernel does.
    let mut j = 0;
    while j < n {
        let nr = NT_NR.min(n - j);
        let (bj, cj, biasj) = (b.add(j * t.ldb), c.add(j), if bias.is_null() { bias } else { bias.add(j) });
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
                        $(($r, 3) => t.run::<$r, 3>(ai, bj, ci, biasj, pf),
                          ($r, 2) => t.run::<$r, 2>(ai, bj, ci, biasj, pf),
                          ($r, _) => t.run::<$r, 1>(ai, bj, ci, biasj, pf),)*
                        _ => unreachable!("tile rows are 1..=4"),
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
        let mut sum = [[_mm256_setzero_ps(); C]; R];
        let full = lanes(8);
        let mut p = 0;
        // Two steps per 64-byte line of the prefetched row.
        while p + 16 <= self.k {
            _mm_prefetch::<_MM_HINT_T0>(pf.add(p) as *const i8);
            self.step::<R, C, false>(&mut sum, a, b, p, full);
            self.step::<R, C, false>(&mut sum, a, b, p + 8, full);
            p += 16;
        }
        if p + 8 <= self.k {
            self.step::<R, C, false>(&mut sum, a, b, p, full);
            p += 8;
        }
        if p < self.k {
            self.step::<R, C, true>(&mut sum, a, b, p, lanes(self.k - p));
        }
        // The C outputs of a row come out of one 4-lane reduction; they are stored one by one,
        // since a masked store (`vmaskmovps`) is microcoded on AMD and cost a third of the
        // kernel's time at k = 32.
        for (ii, row) in sum.iter().enumerate() {
            let out = c.add(ii * self.ldc);
            let zero = _mm256_setzero_ps();
            let mut v = [0.0f32; 4];
            _mm_storeu_ps(v.as_mut_ptr(), reduce4(row[0], if C > 1 { row[1] } else { zero }, if C > 2 { row[2] } else { zero }, zero));
            for (jj, &x) in v.iter().enumerate().take(C) {
                let x = if bias.is_null() { x } else { x + *bias.add(jj) };
                *out.add(jj) = if self.acc { x + *out.add(jj) } else { x };
            }
        }
    }

    /// One 8-float step of every accumulator at offset `p` along `k`, the loads masked when
    /// `MASKED` (the tail of `k`).
    #[inline(always)]
    unsafe fn step<const R: usize, const C: usize, const MASKED: bool>(&self, sum: &mut [[__m256; C]; R], a: *const f32, b: *const f32, p: usize, mask: __m256i) {
        let bv: [__m256; C] = std::array::from_fn(|jj| load::<MASKED>(b.add(jj * self.ldb + p), mask));
        for (ii, row) in sum.iter_mut().enumerate() {
            let av = load::<MASKED>(a.add(ii * self.lda + p), mask);
            for jj in 0..C {
                row[jj] = _mm256_fmadd_ps(av, bv[jj], row[jj]);
            }
        }
    }
}

/// Depths up to which `gemm` beats [`gemm_nt`] on one attention head's `q k^T` (`k` =
/// head_dim, 32..128): there the 8-lane reductions cost more than the FMAs (48 x 32 x 48:
/// 43 GFLOP/s against `gemm`'s 61, whose packing of two 6 KiB operands is cheap; packing `b`
/// for the broadcast kernel reached only 48).
pub(super) const NT_GEMM_MAX_K: usize = 128;

/// `c[i * ldc + j] = [c +] sum_p a[i * a.row + p * a.col] * b[p * ldb + j]`.
///
/// # Safety
/// As [`super::matmul_nn_strided`], and the CPU must have AVX2 and FMA.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn gemm_nn(m: usize, n: usize, k: usize, a: *const f32, sa: super::Strides, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, acc: bool) {
    let mut j = 0;
    while j < n {
        let cols = NN_COLS.min(n - j);
        let vecs = cols.div_ceil(8);
        // Lanes of the last vector that are inside the matrix.
        let t = NnTile { k, sa, ldb, ldc, acc, tail: lanes(cols - 8 * (vecs - 1)), tail_full: cols.is_multiple_of(8) };
        let mut i = 0;
        while i < m {
            let mr = NN_MR.min(m - i);
            let (ai, bj, cij) = (a.offset(i as isize * sa.row), b.add(j), c.add(i * ldc + j));
            macro_rules! go {
                ($($r:literal),*) => {
                    match (mr, vecs) {
                        $(($r, 2) => t.run::<$r, 2>(ai, bj, cij),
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
    /// Lane mask of the block's last vector, and whether it is all 8 lanes.
    tail: __m256i,
    tail_full: bool,
}

impl NnTile {
    /// Whether vector `v` of a `V`-vector tile is the block's partial last one.
    #[inline(always)]
    fn masked<const V: usize>(&self, v: usize) -> bool {
        v + 1 == V && !self.tail_full
    }

    /// Vector `v` of a `V`-vector tile at `ptr`, masked when it is the partial last one.
    #[inline(always)]
    unsafe fn load<const V: usize>(&self, ptr: *const f32, v: usize) -> __m256 {
        if self.masked::<V>(v) {
            _mm256_maskload_ps(ptr, self.tail)
        } else {
            _mm256_loadu_ps(ptr)
        }
    }

    /// One `R x 8V` output tile at `c`, from `R` rows of `a` and `8V` columns of `b`.
    #[inline(always)]
    unsafe fn run<const R: usize, const V: usize>(&self, a: *const f32, b: *const f32, c: *mut f32) {
        let mut sum = [[_mm256_setzero_ps(); V]; R];
        for p in 0..self.k {
            let bp = b.add(p * self.ldb);
            let bv: [__m256; V] = std::array::from_fn(|v| self.load::<V>(bp.add(8 * v), v));
            for (r, row) in sum.iter_mut().enumerate() {
                let av = _mm256_set1_ps(*a.offset(r as isize * self.sa.row + p as isize * self.sa.col));
                for v in 0..V {
                    row[v] = _mm256_fmadd_ps(av, bv[v], row[v]);
                }
            }
        }
        for (r, row) in sum.iter().enumerate() {
            let cr = c.add(r * self.ldc);
            for (v, s) in row.iter().enumerate() {
                let out = if self.acc { _mm256_add_ps(*s, self.load::<V>(cr.add(8 * v), v)) } else { *s };
                if self.masked::<V>(v) {
                    _mm256_maskstore_ps(cr.add(8 * v), self.tail, out);
                } else {
                    _mm256_storeu_ps(cr.add(8 * v), out);
                }
            }
        }
    }
}

/// 8 floats at `ptr`, only the lanes of `mask` read when `MASKED`.
#[inline(always)]
unsafe fn load<const MASKED: bool>(ptr: *const f32, mask: __m256i) -> __m256 {
    if MASKED {
        _mm256_maskload_ps(ptr, mask)
    } else {
        _mm256_loadu_ps(ptr)
    }
}

/// `[sum(a0), sum(a1), sum(a2), sum(a3)]`: two rounds of `hadd` within the 128-bit halves,
/// then the halves added.
#[inline(always)]
unsafe fn reduce4(a0: __m256, a1: __m256, a2: __m256, a3: __m256) -> __m128 {
    let h = _mm256_hadd_ps(_mm256_hadd_ps(a0, a1), _mm256_hadd_ps(a2, a3));
    _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h))
}
