//! Activations and their derivatives: exact (erf) GELU, tanh GELU, SiLU, ReLU.
//!
//! Backward functions take the forward input `x` and multiply the upstream gradient in place.
//! The loops are branch-free over [`crate::simd`]'s math, compiled for AVX-512 where present,
//! and split over the rayon pool only when the buffer is large enough to pay for it.

use crate::parallel::for_each_chunk;
use crate::simd::{erf, exp, multiversion, sigmoid};

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const INV_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
const INV_SQRT_2PI: f32 = 0.398_942_3;

multiversion! {
    fn gelu_erf_forward_chunk(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = 0.5 * x * (1.0 + erf(x * INV_SQRT_2));
        }
    }
}

multiversion! {
    fn gelu_erf_backward_chunk(x: &[f32], d: &mut [f32]) {
        for (d, &x) in d.iter_mut().zip(x) {
            let cdf = 0.5 * (1.0 + erf(x * INV_SQRT_2));
            let pdf = INV_SQRT_2PI * exp(-0.5 * x * x);
            *d *= cdf + x * pdf;
        }
    }
}

// GELU-tanh through the identity 0.5 (1 + tanh(u)) = sigmoid(2u): one exp and one division per
// element, and no cancellation in 1 + tanh for very negative inputs.

/// `2u = 2 sqrt(2/pi) (x + 0.044715 x^3)`, the sigmoid's argument for GELU-tanh.
#[inline(always)]
fn gelu_tanh_arg(x: f32) -> f32 {
    (2.0 * SQRT_2_OVER_PI) * (0.044_715 * x * x).mul_add(x, x)
}

multiversion! {
    fn gelu_tanh_forward_chunk(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = x * sigmoid(gelu_tanh_arg(x));
        }
    }
}

multiversion! {
    fn gelu_tanh_backward_chunk(x: &[f32], d: &mut [f32]) {
        // d/dx [x s(2u)] = s + 2 x s (1 - s) u'(x), u' = sqrt(2/pi) (1 + 3 * 0.044715 x^2).
        for (d, &x) in d.iter_mut().zip(x) {
            let s = sigmoid(gelu_tanh_arg(x));
            let du2 = (2.0 * SQRT_2_OVER_PI) * (3.0 * 0.044_715 * x).mul_add(x, 1.0);
            *d *= (x * s * (1.0 - s)).mul_add(du2, s);
        }
    }
}

multiversion! {
    fn silu_forward_chunk(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = x * sigmoid(x);
        }
    }
}

multiversion! {
    fn silu_backward_chunk(x: &[f32], d: &mut [f32]) {
        for (d, &x) in d.iter_mut().zip(x) {
            let s = sigmoid(x);
            *d *= s * x.mul_add(1.0 - s, 1.0);
        }
    }
}

multiversion! {
    fn relu_forward_chunk(x: &[f32], y: &mut [f32]) {
        // Not `x.max(0.0)`, which maps NaN to 0: a NaN must reach the loss check.
        for (y, &x) in y.iter_mut().zip(x) {
            *y = if x < 0.0 { 0.0 } else { x };
        }
    }
}

multiversion! {
    fn relu_backward_chunk(x: &[f32], d: &mut [f32]) {
        // The derivative at 0 is taken as 0, as PyTorch does.
        for (d, &x) in d.iter_mut().zip(x) {
            *d = if x > 0.0 { *d } else { 0.0 };
        }
    }
}

/// Exact GELU `x * Phi(x)`, out of place.
pub fn gelu_erf_forward(x: &[f32], y: &mut [f32]) {
    for_each_chunk(x, y, gelu_erf_forward_chunk);
}

/// `dy *= GELU'(x)` for the exact GELU.
pub fn gelu_erf_backward(x: &[f32], dy: &mut [f32]) {
    for_each_chunk(x, dy, gelu_erf_backward_chunk);
}

/// GELU with the tanh approximation (PyTorch `approximate="tanh"`), out of place.
pub fn gelu_tanh_forward(x: &[f32], y: &mut [f32]) {
    for_each_chunk(x, y, gelu_tanh_forward_chunk);
}

/// `dy *= GELU_tanh'(x)`.
pub fn gelu_tanh_backward(x: &[f32], dy: &mut [f32]) {
    for_each_chunk(x, dy, gelu_tanh_backward_chunk);
}

/// SiLU `x * sigmoid(x)`, out of place.
pub fn silu_forward(x: &[f32], y: &mut [f32]) {
    for_each_chunk(x, y, silu_forward_chunk);
}

/// `dy *= SiLU'(x)`.
pub fn silu_backward(x: &[f32], dy: &mut [f32]) {
    for_each_chunk(x, dy, silu_backward_chunk);
}

/// ReLU `max(x, 0)`, out of place.
pub fn relu_forward(x: &[f32], y: &mut [f32]) {
    for_each_chunk(x, y, relu_forward_chunk);
}

/// `dy *= ReLU'(x)`: 1 where `x > 0`, else 0 (also at `x = 0`, as PyTorch).
pub fn relu_backward(x: &[f32], dy: &mut [f32]) {
    for_each_chunk(x, dy, relu_backward_chunk);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// erf by its Maclaurin series in f64 (accurate to ~1e-13 for |x| <= 3).
    fn erf_f64(x: f64) -> f64 {
        let (mut term, mut sum, x2) = (x, x, x * x);
        for n in 1..200 {
            term *= -x2 / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let xs: Vec<f32> = (-40..=40).map(|i| i as f32 * 0.1).collect();
        type Pair = (fn(&[f32], &mut [f32]), fn(&[f32], &mut [f32]));
        let pairs: [(&str, Pair); 3] = [
            ("gelu_erf", (gelu_erf_forward, gelu_erf_backward)),
            ("gelu_tanh", (gelu_tanh_forward, gelu_tanh_backward)),
            ("silu", (silu_forward, silu_backward)),
        ];
        for (name, (f, b)) in pairs {
            let mut d = vec![1.0f32; xs.len()];
            b(&xs, &mut d);
            for (i, &x) in xs.iter().enumerate() {
                let h = 1e-3f32;
                let (mut yp, mut ym) = ([0.0f32], [0.0f32]);
                f(&[x + h], &mut yp);
                f(&[x - h], &mut ym);
                let fd = (yp[0] - ym[0]) / (2.0 * h);
                assert!((fd - d[i]).abs() < 2e-3, "{name}'({x}): {} vs fd {fd}", d[i]);
            }
        }
        // tanh GELU against the closed form with std tanh.
        let mut y = vec![0.0f32; xs.len()];
        gelu_tanh_forward(&xs, &mut y);
        for (&x, &y) in xs.iter().zip(&y) {
            let want = 0.5 * x * (1.0 + (SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x)).tanh());
            assert!((y - want).abs() < 1e-6);
        }
        // Exact GELU against the closed form with an f64 erf.
        let mut y = vec![0.0f32; xs.len()];
        gelu_erf_forward(&xs, &mut y);
        for (&x, &y) in xs.iter().zip(&y) {
            let want = 0.5 * x as f64 * (1.0 + erf_f64(x as f64 * std::f64::consts::FRAC_1_SQRT_2));
            assert!((y as f64 - want).abs() < 1e-6, "gelu_erf({x}) = {y} vs {want}");
        }
    }

    #[test]
    fn relu_and_its_derivative() {
        let x = [-2.0f32, -0.0, 0.0, 1e-7, 3.5];
        let mut y = [9.0f32; 5];
        relu_forward(&x, &mut y);
        assert_eq!(y, [0.0, 0.0, 0.0, 1e-7, 3.5]);
        let mut d = [2.0f32; 5];
        relu_backward(&x, &mut d);
        assert_eq!(d, [0.0, 0.0, 0.0, 2.0, 2.0]);
        let mut nan = [0.0f32];
        relu_forward(&[f32::NAN], &mut nan);
        assert!(nan[0].is_nan(), "NaN propagates");
        // The parallel path (long buffers) gives the same values.
        let long: Vec<f32> = (0..100_000).map(|i| (i as f32 - 50_000.0) * 1e-3).collect();
        let mut out = vec![0.0f32; long.len()];
        relu_forward(&long, &mut out);
        assert!(long.iter().zip(&out).all(|(&x, &y)| y == x.max(0.0)));
    }
}
