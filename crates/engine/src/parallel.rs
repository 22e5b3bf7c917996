//! Parallel helpers over rows of flat buffers (rayon).

use rayon::prelude::*;

/// Rows per rayon task: large enough that scheduling costs little against the row work.
pub fn rows_per_task(rows: usize, row_len: usize) -> usize {
    let per_task_floats = 16 * 1024;
    (per_task_floats / row_len.max(1)).clamp(1, rows.max(1))
}

/// Floats below which an elementwise pass stays on the calling thread: a rayon fork-join costs
/// a few microseconds, about the time to stream this many floats through a fused loop.
pub const PAR_MIN: usize = 32 * 1024;

/// Floats per rayon task of an elementwise pass.
const CHUNK: usize = 16 * 1024;

/// Runs `f` on matching chunks of `x` and `y` (up to the shorter length), in parallel when the
/// buffers are at least [`PAR_MIN`] long.
pub fn for_each_chunk(x: &[f32], y: &mut [f32], f: impl Fn(&[f32], &mut [f32]) + Sync) {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &mut y[..n]);
    if n < PAR_MIN {
        f(x, y);
    } else {
        y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| f(x, y));
    }
}

crate::simd::multiversion! {
    /// One chunk of [`add`].
    fn add_chunk(a: &[f32], b: &[f32], out: &mut [f32]) {
        for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
            *o = x + y;
        }
    }
}

/// `out = a + b` elementwise (over the shortest length), in parallel for long buffers.
pub fn add(a: &[f32], b: &[f32], out: &mut [f32]) {
    let n = a.len().min(b.len()).min(out.len());
    let (a, b, out) = (&a[..n], &b[..n], &mut out[..n]);
    if n < PAR_MIN {
        add_chunk(a, b, out);
    } else {
        out.par_chunks_mut(CHUNK).zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK))).for_each(|(o, (a, b))| add_chunk(a, b, o));
    }
}

/// Fills a buffer in parallel.
pub fn fill(v: &mut [f32], value: f32) {
    v.par_chunks_mut(64 * 1024).for_each(|c| c.fill(value));
}

/// A raw pointer that may cross threads; each task writes a disjoint part (stated at each use).
#[derive(Clone, Copy)]
pub struct SyncPtr(pub *mut f32);
// SAFETY: users only write disjoint regions from different threads.
unsafe impl Send for SyncPtr {}
// SAFETY: as above.
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer (a method, so closures capture the whole `SyncPtr`, not its raw field).
    pub fn ptr(&self) -> *mut f32 {
        self.0
    }

    /// The mutable slice `[offset, offset + len)`.
    ///
    /// # Safety
    /// The range must be in bounds and written by no other thread during the borrow.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn slice(&self, offset: usize, len: usize) -> &mut [f32] {
        std::slice::from_raw_parts_mut(self.0.add(offset), len)
    }
}

crate::simd::multiversion! {
    /// `acc (dim) += sum of the rows of x (rows, dim)`.
    fn sum_rows_chunk(x: &[f32], acc: &mut [f32]) {
        for r in x.chunks_exact(acc.len()) {
            for (a, v) in acc.iter_mut().zip(r) {
                *a += v;
            }
        }
    }
}

/// Sums rows `(rows, dim)` into `out (dim)` (accumulating), in parallel with per-task partials
/// when the buffer is at least [`PAR_MIN`] long.
pub fn sum_rows_into(x: &[f32], rows: usize, dim: usize, out: &mut [f32]) {
    let x = &x[..rows * dim];
    let out = &mut out[..dim];
    if x.len() < PAR_MIN {
        sum_rows_chunk(x, out);
        return;
    }
    let chunk = rows_per_task(rows, dim) * dim;
    // Partials in order, summed sequentially: deterministic whatever the task schedule.
    let partials: Vec<Vec<f32>> = x
        .par_chunks(chunk)
        .map(|c| {
            let mut acc = vec![0.0f32; dim];
            sum_rows_chunk(c, &mut acc);
            acc
        })
        .collect();
    for p in &partials {
        out.iter_mut().zip(p).for_each(|(o, v)| *o += v);
    }
}
