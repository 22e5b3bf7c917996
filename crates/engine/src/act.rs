//! Activations and their derivatives: exact (erf) GELU, tanh GELU, SiLU.
//!
//! Backward functions take the forward input `x` and multiply the upstream gradient in place.

use rayon::prelude::*;

const CHUNK: usize = 16 * 1024;

/// erf(x), through Numerical Recipes' erfc approximation (fractional error < 1.2e-7) in f64;
/// std has no erf, and the exact GELU of the reference needs one well below f32 tolerance.
#[inline]
pub fn erf(x: f32) -> f32 {
    let z = (x as f64).abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let ans = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    let r = 1.0 - ans;
    (if x >= 0.0 { r } else { -r }) as f32
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const INV_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
const INV_SQRT_2PI: f32 = 0.398_942_3;

/// Exact GELU `x * Phi(x)`, out of place.
pub fn gelu_erf_forward(x: &[f32], y: &mut [f32]) {
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = 0.5 * x * (1.0 + erf(x * INV_SQRT_2));
        }
    });
}

/// `dy *= GELU'(x)` for the exact GELU.
pub fn gelu_erf_backward(x: &[f32], dy: &mut [f32]) {
    dy.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(d, x)| {
        for (d, &x) in d.iter_mut().zip(x) {
            let cdf = 0.5 * (1.0 + erf(x * INV_SQRT_2));
            let pdf = INV_SQRT_2PI * (-0.5 * x * x).exp();
            *d *= cdf + x * pdf;
        }
    });
}

/// tanh(x) by the exponential form with clamping; matches `f32::tanh` to a few ulp and vectorizes.
#[inline]
fn fast_tanh(x: f32) -> f32 {
    let x = x.clamp(-9.0, 9.0);
    let e = (2.0 * x).exp();
    (e - 1.0) / (e + 1.0)
}

/// GELU with the tanh approximation (PyTorch `approximate="tanh"`), out of place.
pub fn gelu_tanh_forward(x: &[f32], y: &mut [f32]) {
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        for (y, &x) in y.iter_mut().zip(x) {
            let u = SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x);
            *y = 0.5 * x * (1.0 + fast_tanh(u));
        }
    });
}

/// `dy *= GELU_tanh'(x)`.
pub fn gelu_tanh_backward(x: &[f32], dy: &mut [f32]) {
    dy.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(d, x)| {
        for (d, &x) in d.iter_mut().zip(x) {
            let u = SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x);
            let t = fast_tanh(u);
            let du = SQRT_2_OVER_PI * (1.0 + 3.0 * 0.044_715 * x * x);
            *d *= 0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * du;
        }
    });
}

/// SiLU `x * sigmoid(x)`, out of place.
pub fn silu_forward(x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = x / (1.0 + (-x).exp());
    }
}

/// `dy *= SiLU'(x)`.
pub fn silu_backward(x: &[f32], dy: &mut [f32]) {
    for (d, &x) in dy.iter_mut().zip(x) {
        let s = 1.0 / (1.0 + (-x).exp());
        *d *= s * (1.0 + x * (1.0 - s));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_golden_values() {
        // erf values from tables (Abramowitz & Stegun, table 7.1).
        for (x, want) in [(0.0f32, 0.0f32), (0.5, 0.520_499_9), (1.0, 0.842_700_8), (2.0, 0.995_322_3), (-1.5, -0.966_105_1)] {
            assert!((erf(x) - want).abs() < 2e-7, "erf({x}) = {} vs {want}", erf(x));
        }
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
    }
}
