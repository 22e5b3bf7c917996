//! Matrix products on row-major slices, through the `gemm` crate (tensor-free, AVX-512).
//!
//! `gemm` was measured within 5 % of oneDNN on the training shapes (`../shared/notes`), so the
//! engine has no matmul kernel of its own.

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
/// `beta` is 0 (overwrite) or 1 (accumulate, for gradients and fused bias). `threads` > 1 lets
/// gemm split the product over the rayon pool; use 1 inside an outer parallel loop.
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
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    gemm::gemm(
        m,
        n,
        k,
        c,
        1,
        ldc as isize,
        beta != 0.0,
        a,
        a_strides.col,
        a_strides.row,
        b,
        b_strides.col,
        b_strides.row,
        beta,
        1.0,
        false,
        false,
        false,
        parallelism,
    );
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
}
