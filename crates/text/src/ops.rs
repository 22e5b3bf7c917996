//! Inference-only elementwise pieces of the BERT forward: LayerNorm with affine, erf GELU, softmax.
//! Row-major slices; every function works on one row so callers can parallelize over rows.

/// `erf(x)` in f32 by the rational approximation Eigen and TensorFlow use for float
/// (`generic_fast_erf_float`): odd degree-13 numerator over even degree-8 denominator, inputs
/// clamped to [-4, 4] (outside it erf rounds to +-1 in f32). Branch-free, so the GELU loop
/// vectorizes. Measured against `math.erf` on [-8, 8]: max abs error 4e-7 evaluated in f32
/// (6e-8 in f64), i.e. a few f32 ulps: the exact (erf) GELU to f32 precision, not the tanh one.
#[inline(always)]
#[allow(clippy::excessive_precision)] // the published coefficients, as given
pub(crate) fn erf(a: f32) -> f32 {
    let x = a.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.72614225801306e-10f32;
    p = p * x2 + 2.77068142495902e-08;
    p = p * x2 - 2.10102402082508e-06;
    p = p * x2 - 5.69250639462346e-05;
    p = p * x2 - 7.34990630326855e-04;
    p = p * x2 - 2.95459980854025e-03;
    p = p * x2 - 1.60960333262415e-02;
    p *= x;
    let mut q = -1.45660718464996e-05f32;
    q = q * x2 - 2.13374055278905e-04;
    q = q * x2 - 1.68282697438203e-03;
    q = q * x2 - 7.37332916720468e-03;
    q = q * x2 - 1.42647390514189e-02;
    p / q
}

/// In place `x = x * 0.5 * (1 + erf(x / sqrt 2))` (BERT's `hidden_act = "gelu"`).
pub(crate) fn gelu_inplace(row: &mut [f32]) {
    const INV_SQRT2: f32 = std::f32::consts::FRAC_1_SQRT_2;
    for v in row.iter_mut() {
        let x = *v;
        *v = 0.5 * x * (1.0 + erf(x * INV_SQRT2));
    }
}

/// In place LayerNorm of one row: `(x - mean) / sqrt(var + eps) * gamma + beta`, with the biased
/// variance (as torch). Mean and variance accumulate in f64: post-norm BERT sums residuals whose
/// magnitude grows with depth, and the cancellation in `x - mean` should not depend on it.
pub(crate) fn layer_norm_inplace(row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32) {
    let n = row.len() as f64;
    let mean = row.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let inv = 1.0 / (var + eps as f64).sqrt();
    let (mean, inv) = (mean as f32, inv as f32);
    for ((v, &g), &b) in row.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * inv * g + b;
    }
}

/// In place numerically stable softmax of one row (subtract the max first).
pub(crate) fn softmax_inplace(row: &mut [f32]) {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in row.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in row.iter_mut() {
        *v *= inv;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_reference_values() {
        // erf from tables (Abramowitz & Stegun 7.1), to 16 digits.
        let table = [
            (0.0, 0.0),
            (0.1, 0.112_462_916_018_284_9),
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (2.0, 0.995_322_265_018_952_7),
            (3.0, 0.999_977_909_503_001_4),
            (5.0, 0.999_999_999_998_462_5),
        ];
        for (x, e) in table {
            assert!((erf(x as f32) as f64 - e).abs() < 5e-7, "erf({x})");
            assert!((erf(-x as f32) as f64 + e).abs() < 5e-7, "erf(-{x})");
        }
    }

    #[test]
    fn gelu_layer_norm_softmax() {
        let mut g = [0.0f32, 1.0, -1.0, 10.0];
        gelu_inplace(&mut g);
        let want = [0.0, 0.841_344_7, -0.158_655_25, 10.0];
        for (a, b) in g.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        let mut r = [1.0f32, 2.0, 3.0, 4.0];
        layer_norm_inplace(&mut r, &[1.0, 1.0, 2.0, 1.0], &[0.0, 0.0, 0.0, 1.0], 0.0);
        let s = (1.25f32).sqrt();
        let want = [-1.5 / s, -0.5 / s, 2.0 * 0.5 / s, 1.5 / s + 1.0];
        for (a, b) in r.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        let mut p = [1.0f32, 2.0, 1000.0];
        softmax_inplace(&mut p);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6 && p[2] > 0.999);
    }
}
