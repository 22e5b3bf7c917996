//! `Linear`: y = x W^T + b with W stored `(out, in)` as PyTorch stores it.

use crate::matmul::{matmul, matmul_nt, matmul_nt_bf16, pool_threads, Layout};
use crate::params::{Grads, ParamId, ParamStore, ParamValues};
use crate::parallel::sum_rows_into;

/// A fully connected layer with bias; registers `{name}.weight (out, in)` and `{name}.bias (out)`.
#[derive(Clone, Copy, Debug)]
pub struct Linear {
    /// Weight `(out, in)`.
    pub weight: ParamId,
    /// Bias `(out)`.
    pub bias: ParamId,
    /// Input width.
    pub d_in: usize,
    /// Output width.
    pub d_out: usize,
}

impl Linear {
    /// Registers the layer's tensors.
    pub fn new(store: &mut ParamStore, name: &str, d_in: usize, d_out: usize) -> Linear {
        let weight = store.add(&format!("{name}.weight"), &[d_out, d_in]);
        let bias = store.add(&format!("{name}.bias"), &[d_out]);
        Linear { weight, bias, d_in, d_out }
    }

    /// `y (n, out) = x (n, in) W^T + b` (the bias is fused into the product for few rows);
    /// through the bf16 copy of W where the store holds one (inference, [`crate::bf16`]).
    pub fn forward(&self, p: ParamValues<'_>, x: &[f32], n: usize, y: &mut [f32]) {
        let b = p.get(self.bias);
        match p.bf16(self.weight) {
            Some(w) => matmul_nt_bf16(n, self.d_in, self.d_out, x, w, Some(b), y, false, pool_threads()),
            None => matmul_nt(n, self.d_in, self.d_out, x, p.get(self.weight), Some(b), y, false, pool_threads()),
        }
    }

    /// Accumulates dW += dy^T x and db += sum dy; writes (or adds, with `dx_accumulate`) dx = dy W.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: ParamValues<'_>,
        g: &mut Grads<'_>,
        x: &[f32],
        n: usize,
        dy: &[f32],
        dx: Option<&mut [f32]>,
        dx_accumulate: bool,
    ) {
        let threads = pool_threads();
        let (dw, db) = g.pair(self.weight, self.bias);
        matmul(self.d_out, n, self.d_in, dy, Layout::Transposed, x, Layout::Plain, dw, 1.0, threads);
        sum_rows_into(dy, n, self.d_out, db);
        if let Some(dx) = dx {
            let beta = if dx_accumulate { 1.0 } else { 0.0 };
            matmul(n, self.d_out, self.d_in, dy, Layout::Plain, p.get(self.weight), Layout::Plain, dx, beta, threads);
        }
    }
}
