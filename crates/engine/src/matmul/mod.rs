//! Matrix products on row-major slices: the `gemm` crate (tensor-free; AVX-512 with the
//! `avx512` feature, AVX2 + FMA without it or on a CPU without AVX-512) for the large products,
//! and two kernels of our own for the small ones, in one copy per instruction set
//! ([`avx512`], [`avx2`]), picked at run time by [`crate::simd::level`].
//!
//! `gemm` runs the training shapes at about 250 GFLOP/s per core with AVX-512. Its weak spot is
//! `x (m, k) @ W^T` with `W (n, k)` stored as PyTorch stores a Linear weight and m small (48
//! tokens at batch 1, 16 text tokens): it repacks all of `W` on every call, which costs more than
//! the product (48 x 2048 x 512: 49 GFLOP/s). [`matmul_nt`] reads both operands along `k` as
//! stored instead: rows of `x` and rows of `W` are dot products, and each `W` row tile is read
//! once from memory while it sits in L1 (175 GFLOP/s on one AVX-512 core with `W` streaming
//! from memory, as it does in sampling). [`matmul_nn_strided`] is the broadcast kernel of one
//! attention head's `P V`.
//!
//! With several threads, [`matmul`] splits the output into one block per thread itself rather
//! than let `gemm` fork and join once per cache block.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

use crate::bf16::{Bf16, Bf16Matrix};
use crate::simd::SimdLevel;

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

/// Rows up to which [`matmul_nt`] uses its own kernel rather than `gemm` (measured with
/// AVX-512: the kernel wins at 48 rows by 2-8x, and loses to `gemm`'s packed microkernel from a
/// few hundred rows up, where the packing is paid back).
pub const NT_MAX_ROWS: usize = 128;

/// A few-row `c = [c +] a @ b^T [+ bias]` kernel on strided rows:
/// `(m, n, k, a, lda, b, ldb, c, ldc, bias or null, accumulate)`.
type NtKernel = unsafe fn(usize, usize, usize, *const f32, usize, *const f32, usize, *mut f32, usize, *const f32, bool);

/// The dot-product kernel of `level` and its column tile, or None where `gemm` runs instead.
fn nt_kernel(level: SimdLevel) -> Option<(NtKernel, usize)> {
    match level {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => Some((avx512::gemm_nt as NtKernel, avx512::NT_NR)),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => Some((avx2::gemm_nt as NtKernel, avx2::NT_NR)),
        _ => None,
    }
}

/// `c (m, n) = [c +] a (m, k) @ b^T [+ bias]` with `b (n, k)` row-major (a Linear weight),
/// `accumulate` adding to `c` instead of overwriting it, `bias (n)` added to every row.
///
/// Few rows (up to [`NT_MAX_ROWS`]) run the dot-product kernel of [`crate::simd::level`], its
/// column tiles split over `threads` rayon tasks; everything else goes to `gemm`.
#[allow(clippy::too_many_arguments)]
pub fn matmul_nt(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], bias: Option<&[f32]>, c: &mut [f32], accumulate: bool, threads: usize) {
    matmul_nt_at(crate::simd::level(), m, k, n, a, b, bias, c, accumulate, threads)
}

/// [`matmul_nt`] with our kernels at `level` (tests compare the levels).
#[allow(clippy::too_many_arguments)]
fn matmul_nt_at(level: SimdLevel, m: usize, k: usize, n: usize, a: &[f32], b: &[f32], bias: Option<&[f32]>, c: &mut [f32], accumulate: bool, threads: usize) {
    assert!(a.len() >= m * k && b.len() >= n * k && c.len() >= m * n, "matmul_nt: buffers too short for {m}x{k}x{n}");
    assert!(bias.is_none_or(|b| b.len() >= n), "matmul_nt: bias shorter than {n}");
    if m == 0 || n == 0 {
        return;
    }
    if let Some((kernel, nr)) = nt_kernel(level).filter(|_| m <= NT_MAX_ROWS && k > 0) {
        let cp = crate::parallel::SyncPtr(c.as_mut_ptr());
        for_column_blocks(n, nr, m * n * k, threads, |j0, nb| {
            // SAFETY: the asserts bound every read; block j0 writes only columns j0..j0+nb of
            // c; the CPU runs `level` (simd::level never exceeds what it detected).
            unsafe {
                kernel(m, nb, k, a.as_ptr(), k, b.as_ptr().add(j0 * k), k, cp.ptr().add(j0), n, bias.map_or(std::ptr::null(), |b| b[j0..].as_ptr()), accumulate)
            }
        });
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

/// Runs `run(j0, nb)` over blocks of the `n` output columns, each a multiple of the kernel's
/// column tile `nr`, about 4 per thread for balance; products under 2^20 multiply-adds
/// (`work`) run on the calling thread, since a fork-join costs microseconds.
fn for_column_blocks(n: usize, nr: usize, work: usize, threads: usize, run: impl Fn(usize, usize) + Sync) {
    use rayon::prelude::*;
    let tasks = if threads > 1 && work >= 1 << 20 { threads * 4 } else { 1 };
    let block = n.div_ceil(tasks).next_multiple_of(nr);
    if tasks == 1 {
        run(0, n);
    } else {
        (0..n.div_ceil(block)).into_par_iter().for_each(|t| run(t * block, block.min(n - t * block)));
    }
}

/// [`matmul_nt`] with a bf16 weight: `c (m, n) = [c +] a (m, k) @ b^T [+ bias]`, the rows of
/// `a` rounded to bf16 on the way in, products summed in f32 (see [`crate::bf16`]); any `m`.
///
/// Panics where [`crate::bf16::available`] refuses (callers check it once, when they store
/// the bf16 weights).
#[allow(clippy::too_many_arguments)]
pub fn matmul_nt_bf16(m: usize, k: usize, n: usize, a: &[f32], b: &Bf16Matrix, bias: Option<&[f32]>, c: &mut [f32], accumulate: bool, threads: usize) {
    assert!((b.rows, b.cols) == (n, k), "matmul_nt_bf16: weight is {}x{}, the product needs {n}x{k}", b.rows, b.cols);
    assert!(a.len() >= m * k && c.len() >= m * n, "matmul_nt_bf16: buffers too short for {m}x{k}x{n}");
    assert!(bias.is_none_or(|b| b.len() >= n), "matmul_nt_bf16: bias shorter than {n}");
    if let Err(e) = crate::bf16::available() {
        panic!("matmul_nt_bf16: {e}");
    }
    if m == 0 || n == 0 {
        return;
    }
    // The rounded rows live in a per-thread buffer, kept between calls (taken, not borrowed:
    // a nested call on this thread, while it waits in the pool below, gets a fresh one).
    thread_local! {
        static ROWS: std::cell::Cell<Vec<Bf16>> = const { std::cell::Cell::new(Vec::new()) };
    }
    let mut a16 = ROWS.take();
    a16.resize(m * k, Bf16::default());
    crate::bf16::round_into(&a[..m * k], &mut a16);
    let cp = crate::parallel::SyncPtr(c.as_mut_ptr());
    #[cfg(target_arch = "x86_64")]
    for_column_blocks(n, avx512::NT_NR, m * n * k, threads, |j0, nb| {
        // SAFETY: the asserts bound every read; block j0 writes only columns j0..j0+nb of c;
        // `available` checked the CPU's AVX-512 BF16.
        unsafe {
            avx512::gemm_nt_bf16(m, nb, k, a16.as_ptr(), k, b.data.as_ptr().add(j0 * k), k, cp.ptr().add(j0), n, bias.map_or(std::ptr::null(), |b| b[j0..].as_ptr()), accumulate)
        }
    });
    // (Off x86-64 `available` refused above.)
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (cp, threads, accumulate);
    ROWS.set(a16);
}

/// `c = [c +] a @ b^T` on strided rows, on the calling thread: the same product as
/// [`matmul_nt`] for operands inside larger buffers (one attention head: `lda = heads * hd`).
///
/// # Safety
/// Rows `i < m` of `a` (`k` floats from `a + i * lda`), rows `j < n` of `b` and
/// `c[i * ldc + j]` must lie in live allocations; `c` must not overlap `a` or `b`, nor be
/// written by another thread during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_nt_strided(m: usize, k: usize, n: usize, a: *const f32, lda: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, accumulate: bool) {
    matmul_nt_strided_at(crate::simd::level(), m, k, n, a, lda, b, ldb, c, ldc, accumulate)
}

/// [`matmul_nt_strided`] with our kernels at `level`.
///
/// # Safety
/// As [`matmul_nt_strided`], and the CPU must run `level`.
#[allow(clippy::too_many_arguments)]
unsafe fn matmul_nt_strided_at(level: SimdLevel, m: usize, k: usize, n: usize, a: *const f32, lda: usize, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, accumulate: bool) {
    #[cfg(target_arch = "x86_64")]
    let level = if level == SimdLevel::Avx2 && k <= avx2::NT_GEMM_MAX_K { SimdLevel::Scalar } else { level };
    if let Some((kernel, _)) = nt_kernel(level).filter(|_| k > 0) {
        kernel(m, n, k, a, lda, b, ldb, c, ldc, std::ptr::null(), accumulate);
        return;
    }
    let (sa, sb) = (Strides { row: lda as isize, col: 1 }, Strides { row: 1, col: ldb as isize });
    matmul_strided(m, k, n, a, sa, b, sb, c, ldc, if accumulate { 1.0 } else { 0.0 }, 1);
}

/// A broadcast `c = [c +] a @ b` kernel: `(m, n, k, a, a strides, b, ldb, c, ldc, accumulate)`.
type NnKernel = unsafe fn(usize, usize, usize, *const f32, Strides, *const f32, usize, *mut f32, usize, bool);

/// The broadcast kernel of `level`, or None where `gemm` runs instead.
fn nn_kernel(level: SimdLevel) -> Option<NnKernel> {
    match level {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => Some(avx512::gemm_nn as NnKernel),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => Some(avx2::gemm_nn as NnKernel),
        _ => None,
    }
}

/// `c (m, n) = [c +] a (m, k) @ b (k, n)` for the small blocks of one attention head, on the
/// calling thread: `a` is read through any strides (so `a^T` costs nothing), `b` and `c` are
/// row-major with leading dimensions `ldb` and `ldc`.
///
/// # Safety
/// Every element the shapes and strides address must lie in live allocations; `c` must not
/// overlap `a` or `b`, nor be written by another thread during the call.
#[allow(clippy::too_many_arguments)]
pub unsafe fn matmul_nn_strided(m: usize, k: usize, n: usize, a: *const f32, a_strides: Strides, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, accumulate: bool) {
    matmul_nn_strided_at(crate::simd::level(), m, k, n, a, a_strides, b, ldb, c, ldc, accumulate)
}

/// [`matmul_nn_strided`] with our kernels at `level`.
///
/// # Safety
/// As [`matmul_nn_strided`], and the CPU must run `level`.
#[allow(clippy::too_many_arguments)]
unsafe fn matmul_nn_strided_at(level: SimdLevel, m: usize, k: usize, n: usize, a: *const f32, a_strides: Strides, b: *const f32, ldb: usize, c: *mut f32, ldc: usize, accumulate: bool) {
    if let Some(kernel) = nn_kernel(level).filter(|_| k > 0) {
        kernel(m, n, k, a, a_strides, b, ldb, c, ldc, accumulate);
        return;
    }
    matmul_strided(m, k, n, a, a_strides, b, Strides { row: ldb as isize, col: 1 }, c, ldc, if accumulate { 1.0 } else { 0.0 }, 1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::{build_level, cpu_level};

    /// Every level this CPU and build run, the plain `gemm` path (Scalar) first.
    fn levels() -> Vec<SimdLevel> {
        [SimdLevel::Scalar, SimdLevel::Avx2, SimdLevel::Avx512].into_iter().filter(|&l| l <= cpu_level().min(build_level())).collect()
    }

    /// Deterministic values in [-1, 1) from a seed.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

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
    fn nn_kernel_matches_naive_with_transposed_a_at_every_level() {
        for level in levels() {
        for (m, k, n) in [(13, 37, 70), (7, 16, 5), (1, 3, 1), (48, 48, 64), (48, 16, 64), (16, 48, 33)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
            for at in [false, true] {
                let want = naive(m, k, n, &a, at, &b, false);
                let sa = Strides::of(if at { Layout::Transposed } else { Layout::Plain }, if at { m } else { k });
                // c sits inside a wider buffer (ldc = n + 3) to check the leading dimension.
                let ldc = n + 3;
                let mut c = vec![9.0f32; m * ldc];
                unsafe { matmul_nn_strided_at(level, m, k, n, a.as_ptr(), sa, b.as_ptr(), n, c.as_mut_ptr(), ldc, false) };
                for i in 0..m {
                    for j in 0..n {
                        assert!((c[i * ldc + j] - want[i * n + j]).abs() < 1e-4, "{level} {m}x{k}x{n} {at}");
                    }
                    assert!(c[i * ldc + n..(i + 1) * ldc].iter().all(|&v| v == 9.0), "wrote past the row");
                }
                unsafe { matmul_nn_strided_at(level, m, k, n, a.as_ptr(), sa, b.as_ptr(), n, c.as_mut_ptr(), ldc, true) };
                assert!((c[ldc * (m - 1)] - 2.0 * want[n * (m - 1)]).abs() < 1e-4);
            }
        }
    }
    }

    #[test]
    fn nt_kernel_matches_naive_on_every_tile_shape_at_every_level() {
        // Rows 1..=13 and columns 1..=9 cover every (rows, cols) remainder of the 4 x 6 and 4 x 3
        // tiles; k = 37 has a masked tail, 16 none; threads 2 splits the columns.
        for level in levels() {
        for (m, k, n) in [(13, 37, 9), (7, 16, 5), (1, 3, 1), (48, 64, 130), (130, 20, 6)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
            let b: Vec<f32> = (0..n * k).map(|i| ((i * 17 % 7) as f32 - 3.0) * 0.2).collect();
            let bias: Vec<f32> = (0..n).map(|j| j as f32 * 0.5).collect();
            let want = naive(m, k, n, &a, false, &b, true);
            for threads in [1, 2] {
                let mut c = vec![7.0f32; m * n];
                matmul_nt_at(level, m, k, n, &a, &b, Some(&bias), &mut c, false, threads);
                for (idx, (x, y)) in c.iter().zip(&want).enumerate() {
                    assert!((x - y - bias[idx % n]).abs() < 1e-4, "{level} {m}x{k}x{n} [{idx}]: {x} vs {}", y + bias[idx % n]);
                }
                matmul_nt_at(level, m, k, n, &a, &b, None, &mut c, true, threads);
                for (idx, (x, y)) in c.iter().zip(&want).enumerate() {
                    assert!((x - 2.0 * y - bias[idx % n]).abs() < 1e-4);
                }
            }
        }
    }
    }

    /// `got` (leading dimension `ldc`) against the f64 product within 1e-6 per term of `k`.
    #[allow(clippy::too_many_arguments)]
    fn check_against_naive(label: &str, m: usize, k: usize, n: usize, a: &[f32], at: bool, b: &[f32], bt: bool, got: &[f32], ldc: usize) {
        let want = naive(m, k, n, a, at, b, bt);
        let bound = 1e-6 * k as f32;
        for i in 0..m {
            for j in 0..n {
                let (g, w) = (got[i * ldc + j], want[i * n + j]);
                assert!((g - w).abs() <= bound, "{label} {m}x{k}x{n} [{i},{j}]: {g} vs {w}");
            }
        }
    }

    #[test]
    fn levels_agree_on_the_models_shapes() {
        // x W^T of the presets (48 tokens at batch 1, 16 text tokens, batch rows up to 128):
        // D 128..512, FFN 2048, q/k/v 512 -> 3072, text 384 and 4096; k = 600 and 1100 cross
        // the AVX-512 and AVX2 k-blocks (512, 1024) with a tail, n = 7 leaves partial tiles.
        for (m, k, n) in [(48, 512, 1536), (48, 2048, 512), (16, 384, 512), (48, 512, 3072), (48, 3072, 512), (16, 4096, 512), (1, 256, 768), (128, 128, 384), (13, 600, 7), (13, 1100, 7)] {
            let (a, b, bias) = (values(m * k, 1), values(n * k, 2), values(n, 3));
            for level in levels() {
                for threads in [1, 2] {
                    let mut c = vec![f32::NAN; m * n];
                    matmul_nt_at(level, m, k, n, &a, &b, None, &mut c, false, threads);
                    check_against_naive(&format!("nt {level} t{threads}"), m, k, n, &a, false, &b, true, &c, n);
                    matmul_nt_at(level, m, k, n, &a, &b, Some(&bias), &mut c, true, threads);
                    let minus_bias: Vec<f32> = c.iter().enumerate().map(|(i, v)| (v - bias[i % n]) / 2.0).collect();
                    check_against_naive(&format!("nt+bias {level} t{threads}"), m, k, n, &a, false, &b, true, &minus_bias, n);
                }
            }
        }
        // One attention head: scores q k^T (tq x hd x tk) through the strided nt kernel, and
        // P V (tq x tk x hd) and the backward's P^T dO (a transposed) through the nn kernel,
        // inside buffers of 4 heads; head sizes 32, 64, 128, key counts 48 and 16 (text).
        for (tq, tk, hd) in [(48, 48, 32), (48, 48, 64), (48, 16, 128), (16, 48, 64), (48, 48, 128)] {
            let inner = 4 * hd;
            let (q, kv) = (values(tq * inner, 4), values(tk * inner, 5));
            let head = |x: &[f32], rows: usize| -> Vec<f32> { (0..rows).flat_map(|r| x[r * inner + hd..r * inner + 2 * hd].to_vec()).collect() };
            let (qh, kh) = (head(&q, tq), head(&kv, tk));
            let p = values(tq * tk, 6);
            for level in levels() {
                let mut s = vec![f32::NAN; tq * tk];
                unsafe { matmul_nt_strided_at(level, tq, hd, tk, q.as_ptr().add(hd), inner, kv.as_ptr().add(hd), inner, s.as_mut_ptr(), tk, false) };
                check_against_naive(&format!("qk {level}"), tq, hd, tk, &qh, false, &kh, true, &s, tk);
                let mut o = vec![f32::NAN; tq * inner];
                unsafe { matmul_nn_strided_at(level, tq, tk, hd, p.as_ptr(), Strides::of(Layout::Plain, tk), kv.as_ptr().add(hd), inner, o.as_mut_ptr().add(hd), inner, false) };
                check_against_naive(&format!("pv {level}"), tq, tk, hd, &p, false, &kh, false, &o[hd..], inner);
                let mut dv = vec![f32::NAN; tk * inner];
                unsafe { matmul_nn_strided_at(level, tk, tq, hd, p.as_ptr(), Strides::of(Layout::Transposed, tk), q.as_ptr().add(hd), inner, dv.as_mut_ptr().add(hd), inner, false) };
                check_against_naive(&format!("ptq {level}"), tk, tq, hd, &p, true, &qh, false, &dv[hd..], inner);
            }
        }
    }

    #[test]
    fn bf16_kernel_is_the_product_of_the_rounded_operands() {
        if let Err(e) = crate::bf16::available() {
            eprintln!("skipped: {e}");
            return;
        }
        // Products of bf16 values are exact in f32, so the kernel must equal the f64 product
        // of the rounded operands up to f32 summation error: the presets' shapes plus every
        // tile remainder, k tails (odd, under one register, across the 1024-element k-block),
        // more rows than the f32 kernel takes, and the column split.
        let round = |x: &[f32]| -> Vec<f32> { x.iter().map(|&v| Bf16::from_f32(v).to_f32()).collect() };
        for (m, k, n) in [(48, 512, 1536), (48, 2048, 512), (16, 384, 512), (16, 4096, 512), (1, 256, 768), (13, 37, 9), (7, 1, 5), (5, 31, 13), (300, 1100, 7), (48, 3072, 512)] {
            let (a, b, bias) = (values(m * k, 11), values(n * k, 12), values(n, 13));
            let w = Bf16Matrix::from_f32(&b, n, k);
            let (ar, br) = (round(&a), round(&b));
            for threads in [1, 2] {
                let mut c = vec![f32::NAN; m * n];
                matmul_nt_bf16(m, k, n, &a, &w, None, &mut c, false, threads);
                check_against_naive(&format!("bf16 t{threads}"), m, k, n, &ar, false, &br, true, &c, n);
                matmul_nt_bf16(m, k, n, &a, &w, Some(&bias), &mut c, true, threads);
                let minus_bias: Vec<f32> = c.iter().enumerate().map(|(i, v)| (v - bias[i % n]) / 2.0).collect();
                check_against_naive(&format!("bf16+bias t{threads}"), m, k, n, &ar, false, &br, true, &minus_bias, n);
            }
            // Against the f32 product: off by the rounding of both operands (up to 2^-8 each).
            let mut c = vec![0.0f32; m * n];
            matmul_nt_bf16(m, k, n, &a, &w, None, &mut c, false, 2);
            let want = naive(m, k, n, &a, false, &b, true);
            let (err, norm) = c.iter().zip(&want).fold((0.0f64, 0.0f64), |(e, s), (x, y)| (e + ((x - y) as f64).powi(2), s + (*y as f64).powi(2)));
            assert!((err / norm).sqrt() < 1e-2, "{m}x{k}x{n}: relative error {}", (err / norm).sqrt());
        }
    }
}
