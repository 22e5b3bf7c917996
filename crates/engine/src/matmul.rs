//! Matrix products on row-major slices: the `gemm` crate (tensor-free, AVX-512) for the large
//! products, and one kernel of our own, [`matmul_nt`], for `x W^T` with few rows.
//!
//! `gemm` (with its AVX-512 kernels, the `x86-v4` feature) runs the training shapes at about
//! 250 GFLOP/s per core here. Its weak spot is `x (m, k) @ W^T` with `W (n, k)` stored as PyTorch
//! stores a Linear weight and m small (48 tokens at batch 1, 16 text tokens): it repacks all of
//! `W` on every call, which costs more than the product (48 x 2048 x 512: 49 GFLOP/s).
//! [`matmul_nt`] reads both operands along `k` as stored instead: rows of `x` and rows of `W` are
//! dot products, and each `W` row tile is read once from memory while it sits in L1 (175 GFLOP/s
//! on one core with `W` streaming from memory, as it does in sampling).
//!
//! With several threads, [`matmul`] splits the output into one block per thread itself rather
//! than let `gemm` fork and join once per cache block.

/// Whether an operand is read as stored or transposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Row-major as stored: `(rows, cols)`.
    Plain,
    /// The stored row-major matrix is `(cols, rows)`; it is read transposed.
    Transposed,
}

/// A strided view of a matrix: element (i, j) is at `i * row_stride + j * col_stride`.
#[derive(Clone, Copy, Debug)]
pub struct Strides {
    /// Elements between consecutive rows.
    pub row: isize,
    /// Elements between consecutive columns.
    pub col: isize,
}

impl Strides {
    /// Row-major `(rows, cols)` with leading dimension `ld`, read per `layout`.
    pub fn of(layout: Layout, ld: usize) -> Strides {
        match layout {
            Layout::Plain => Strides { row: ld as isize, col: 1 },
            Layout::Transposed => Strides { row: 1, col: ld as isize },
        }
    }
}

/// Threads for one large product: the whole rayon pool.
pub fn pool_threads() -> usize {
    rayon::current_num_threads()
}

/// `c (m, n) = beta * c + a (m, k) @ b (k, n)`, with `a` and `b` read per their [`Layout`].
///
/// `beta` is 0 (overwrite) or 1 (accumulate, for gradients and fused bias). `threads` > 1 splits
/// the product over the rayon pool (see [`matmul_strided`]); use 1 inside an outer parallel loop.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    a_layout: Layout,
    b: &[f32],
    b_layout: Layout,
    c: &mut [f32],
    beta: f32,
    threads: usize,
) {
    assert!(a.len() >= m * k, "matmul: a has {} floats, needs {}", a.len(), m * k);
    assert!(b.len() >= k * n, "matmul: b has {} floats, needs {}", b.len(), k * n);
    assert!(c.len() >= m * n, "matmul: c has {} floats, needs {}", c.len(), m * n);
    let a_ld = if a_layout == Layout::Plain { k } else { m };
    let b_ld = if b_layout == Layout::Plain { n } else { k };
    // SAFETY: the asserts bound every element the strides reach for these shapes.
    unsafe {
        matmul_strided(
            m,
            k,
            n,
            a.as_ptr(),
            Strides::of(a_layout, a_ld),
            b.as_ptr(),
            Strides::of(b_layout, b_ld),
            c.as_mut_ptr(),
            n,
            beta,
            threads,
        )
    }
}

/// `c = beta * c + a @ b` on raw strided views; `c` is row-major with leading dimension `ldc`.
///
/// # Safety
/// Every element addressed by the shapes and strides must lie inside live allocations, and `c`
/// must not alias `a` or `b` or be written by another thread during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_strided(
    m: usize,
    k: usize,
    n: usize,
    a: *const f32,
    a_strides: Strides,
    b: *const f32,
    b_strides: Strides,
    c: *mut f32,
    ldc: usize,
    beta: f32,
    threads: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if beta == 0.0 {
            for i in 0..m {
                std::slice::from_raw_parts_mut(c.add(i * ldc), n).fill(0.0);
            }
        }
        return;
    }
    // Split the output's longer side into one block per thread, each a single-threaded gemm:
    // one fork-join per product instead of gemm's one per (k, n) cache block, which with two
    // cores left the dW shapes (256 x 3072 x 256) no faster than one thread.
    let tasks = if threads > 1 && (m * n).saturating_mul(k) >= SPLIT_MIN_WORK { threads } else { 1 };
    if tasks == 1 {
        gemm_single(m, k, n, a, a_strides, b, b_strides, c, ldc, beta);
        return;
    }
    use rayon::prelude::*;
    let split_rows = m >= n;
    let len = if split_rows { m } else { n };
    let block = len.div_ceil(tasks).next_multiple_of(16).min(len);
    // Raw pointers are not Send; the addresses cross to the pool threads as integers.
    let (a, b, c) = (a as usize, b as usize, crate::parallel::SyncPtr(c));
    (0..len.div_ceil(block)).into_par_iter().for_each(|t| {
        let (start, size) = (t * block, block.min(len - t * block));
        let (a, b) = (a as *const f32, b as *const f32);
        // SAFETY: each block is a sub-matrix of the caller's product (in bounds by the caller's
        // contract) and writes only its own rows (or columns) of c.
        unsafe {
            if split_rows {
                let a = a.offset(start as isize * a_strides.row);
                gemm_single(size, k, n, a, a_strides, b, b_strides, c.ptr().add(start * ldc), ldc, beta);
            } else {
                let b = b.offset(start as isize * b_strides.col);
                gemm_single(m, k, size, a, a_strides, b, b_strides, c.ptr().add(start), ldc, beta);
            }
        }
    });
}

/// Products below this many multiply-adds stay on one thread in [`matmul_strided`].
const SPLIT_MIN_WORK: usize = 1 << 21;

/// One single-threaded `gemm` call; `c` row-major with leading dimension `ldc`.
///
/// # Safety
/// As [`matmul_strided`].
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_single(m: usize, k: usize, n: usize, a: *const f32, sa: Strides, b: *const f32, sb: Strides, c: *mut f32, ldc: usize, beta: f32) {
    gemm::gemm(
        m,
        n,
        k,
        c,
        1,
        ldc as isize,
        beta != 0.0,
        a,
        sa.col,
        sa.row,
        b,
        sb.col,
        sb.row,
        beta,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
}

/// Rows up to which [`matmul_nt`] uses its own kernel rather than `gemm` (measured: the
/// kernel wins at 48 rows by 2-8x, and loses to `gemm`'s packed microkernel from a few
/// hundred rows up, where the packing is paid back).
pub const NT_MAX_ROWS: usize = 128;

/// `c (m, n) = [c +] a (m, k) @ b^T [+ bias]` with `b (n, k)` row-major (a Linear weight),
/// `accumulate` adding to `c` instead of overwriting it, `bias (n)` added to every row.
///
/// Few rows (up to [`NT_MAX_ROWS`]) on AVX-512 run the dot-product kernel, its column tiles split
/// over `threads` rayon tasks; everything else goes to `gemm`.
#[allow(clippy::too_many_arguments)]
pub fn matmul_nt(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], bias: Option<&[f32]>, c: &mut [f32], accumulate: bool, threads: usize) {
    assert!(a.len() >= m * k && b.len() >= n * k && c.len() >= m * n, "matmul_nt: buffers too short for {m}x{k}x{n}");
    assert!(bias.is_none_or(|b| b.len() >= n), "matmul_nt: bias shorter than {n}");
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if m <= NT_MAX_ROWS && k > 0 && crate::simd::has_avx512() {
        use rayon::prelude::*;
        let cp = crate::parallel::SyncPtr(c.as_mut_ptr());
        // Column blocks of a multiple of 6 (the kernel's tile), about 4 per thread for balance;
        // small products run on the calling thread, since a fork-join costs microseconds.
        let flops = m * n * k;
        let tasks = if threads > 1 && flops >= 1 << 20 { threads * 4 } else { 1 };
        let block = n.div_ceil(tasks).next_multiple_of(avx512::NT_NR);
        let run = |j0: usize| {
            let nb = block.min(n - j0);
            // SAFETY: the asserts bound every read; task j0 writes only columns j0..j0+nb of c;
            // the CPU has AVX-512 (checked above).
            unsafe {
                avx512::gemm_nt(
                    m,
                    nb,
                    k,
                    a.as_ptr(),
                    k,
                    b.as_ptr().add(j0 * k),
                    k,
                    cp.ptr().add(j0),
                    n,
                    bias.map_or(std::ptr::null(), |b| b[j0..].as_ptr()),
                    accumulate,
                )
            }
        };
        if tasks == 1 {
            run(0);
        } else {
            (0..n.div_ceil(block)).into_par_iter().for_each(|t| run(t * block));
        }
        return;
    }
    let c = &mut c[..m * n];
    match bias {
        Some(bias) if !accumulate => c.chunks_exact_mut(n).for_each(|row| row.copy_from_slice(&bias[..n])),
        Some(bias) => c.chunks_exact_mut(n).for_each(|row| row.iter_mut().zip(bias).for_each(|(o, b)| *o += b)),
        None => {}
    }
    let beta = if accumulate || bias.is_some() { 1.0 } else { 0.0 };
    matmul(m, k, n, a, Layout::Plain, b, Layout::Transposed, c, beta, threads);
}

/// `c = [c +] a @ b^T` on strided rows, on the calling thread: the same product as
/// [`matmul_nt`] for operands inside larger buffers (one attention head: `lda = heads * hd`).
///
/// # Safety
/// Rows `i < m` of `a` (`k` floats from `a + i * lda`), rows `j < n` of `b` and
/// `c[i * ldc + j]` must lie in live allocations; `c` must not overlap `a` or `b`, nor be
/// written by another thread during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_nt_strided(
    m: usize,
    k: usize,
    n: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if k > 0 && crate::simd::has_avx512() {
        avx512::gemm_nt(m, n, k, a, lda, b, ldb, c, ldc, std::ptr::null(), accumulate);
        return;
    }
    matmul_strided(
        m,
        k,
        n,
        a,
        Strides { row: lda as isize, col: 1 },
        b,
        Strides { row: 1, col: ldb as isize },
        c,
        ldc,
        if accumulate { 1.0 } else { 0.0 },
        1,
    );
}

/// `c (m, n) = [c +] a (m, k) @ b (k, n)` for the small blocks of one attention head, on the
/// calling thread: `a` is read through any strides (so `a^T` costs nothing), `b` and `c` are
/// row-major with leading dimensions `ldb` and `ldc`.
///
/// # Safety
/// Every element the shapes and strides address must lie in live allocations; `c` must not
/// overlap `a` or `b`, nor be written by another thread during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_nn_strided(
    m: usize,
    k: usize,
    n: usize,
    a: *const f32,
    a_strides: Strides,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if k > 0 && crate::simd::has_avx512() {
        avx512::gemm_nn(m, n, k, a, a_strides, b, ldb, c, ldc, accumulate);
        return;
    }
    matmul_strided(m, k, n, a, a_strides, b, Strides { row: ldb as isize, col: 1 }, c, ldc, if accumulate { 1.0 } else { 0.0 }, 1);
}

/// The two small-product kernels.
///
/// - [`matmul_nt`]'s dot-product kernel: tiles of 4 rows of `a` by 6 rows of `b`, 24 zmm
///   accumulators over `k` in steps of 16 (the tail masked) and blocks of 512, then per tile row
///   one horizontal reduction that yields 4 outputs at once and two single ones.
/// - [`matmul_nn_strided`]'s broadcast kernel: tiles of 6 rows by up to 64 columns (4 zmm), each
///   `a` element broadcast against a row of `b`; no reduction, any `a` strides.
#[cfg(target_arch = "x86_64")]
mod avx512 {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], at: bool, b: &[f32], bt: bool) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0f64;
                for p in 0..k {
                    let av = if at { a[p * m + i] } else { a[i * k + p] };
                    let bv = if bt { b[j * k + p] } else { b[p * n + j] };
                    s += av as f64 * bv as f64;
                }
                c[i * n + j] = s as f32;
            }
        }
        c
    }

    #[test]
    fn all_layouts_match_naive_and_accumulate() {
        let (m, k, n) = (7, 13, 5);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
        for at in [false, true] {
            for bt in [false, true] {
                let want = naive(m, k, n, &a, at, &b, bt);
                let la = if at { Layout::Transposed } else { Layout::Plain };
                let lb = if bt { Layout::Transposed } else { Layout::Plain };
                let mut c = vec![1.0f32; m * n];
                matmul(m, k, n, &a, la, &b, lb, &mut c, 0.0, 1);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - y).abs() < 1e-5, "{at} {bt}: {x} vs {y}");
                }
                matmul(m, k, n, &a, la, &b, lb, &mut c, 1.0, 2);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - 2.0 * y).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn threaded_split_matches_naive() {
        // Above the split threshold: rows split (m >= n) and columns split (m < n).
        for (m, k, n) in [(150, 130, 120), (40, 300, 200)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
            let want = naive(m, k, n, &a, true, &b, false);
            let mut c = vec![1.0f32; m * n];
            matmul(m, k, n, &a, Layout::Transposed, &b, Layout::Plain, &mut c, 0.0, 3);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - y).abs() < 1e-3, "{m}x{k}x{n}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn nn_kernel_matches_naive_with_transposed_a() {
        for (m, k, n) in [(13, 37, 70), (7, 16, 5), (1, 3, 1), (48, 48, 64), (48, 16, 64), (16, 48, 33)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
            for at in [false, true] {
                let want = naive(m, k, n, &a, at, &b, false);
                let sa = Strides::of(if at { Layout::Transposed } else { Layout::Plain }, if at { m } else { k });
                // c sits inside a wider buffer (ldc = n + 3) to check the leading dimension.
                let ldc = n + 3;
                let mut c = vec![9.0f32; m * ldc];
                unsafe { matmul_nn_strided(m, k, n, a.as_ptr(), sa, b.as_ptr(), n, c.as_mut_ptr(), ldc, false) };
                for i in 0..m {
                    for j in 0..n {
                        assert!((c[i * ldc + j] - want[i * n + j]).abs() < 1e-4, "{m}x{k}x{n} {at}");
                    }
                    assert!(c[i * ldc + n..(i + 1) * ldc].iter().all(|&v| v == 9.0), "wrote past the row");
                }
                unsafe { matmul_nn_strided(m, k, n, a.as_ptr(), sa, b.as_ptr(), n, c.as_mut_ptr(), ldc, true) };
                assert!((c[ldc * (m - 1)] - 2.0 * want[n * (m - 1)]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn nt_kernel_matches_naive_on_every_tile_shape() {
        // Rows 1..=13 and columns 1..=9 cover every (rows, cols) remainder of the 4 x 6 tile;
        // k = 37 has a masked tail, 16 none; threads 2 splits the columns.
        for (m, k, n) in [(13, 37, 9), (7, 16, 5), (1, 3, 1), (48, 64, 130), (130, 20, 6)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
            let b: Vec<f32> = (0..n * k).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
            let bias: Vec<f32> = (0..n).map(|j| j as f32 * 0.5).collect();
            let want = naive(m, k, n, &a, false, &b, true);
            for threads in [1, 2] {
                let mut c = vec![7.0f32; m * n];
                matmul_nt(m, k, n, &a, &b, Some(&bias), &mut c, false, threads);
                for (idx, (x, y)) in c.iter().zip(&want).enumerate() {
                    assert!((x - y - bias[idx % n]).abs() < 1e-4, "{m}x{k}x{n} [{idx}]: {x} vs {}", y + bias[idx % n]);
                }
                matmul_nt(m, k, n, &a, &b, None, &mut c, true, threads);
                for (idx, (x, y)) in c.iter().zip(&want).enumerate() {
                    assert!((x - 2.0 * y - bias[idx % n]).abs() < 1e-4);
                }
            }
        }
    }
}
