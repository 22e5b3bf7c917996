//! Flow matching, the one place that fixes the time convention. The flow time is called `sigma`
//! everywhere (the models' inputs, Stage I's draws, the samplers).
//!
//! **sigma = 0 is data, sigma = 1 is noise.** `x_sigma = (1 - sigma) x + sigma eps`, and the model
//! predicts the velocity `v = dx_sigma/dsigma = eps - x`. Training draws `u ~ U(0, 1)` and uses the
//! shifted time `sigma = k u / (1 + (k - 1) u)` (shift `k = 1` in Stage I leaves `sigma = u`).
//! Sampling integrates `dx/dsigma = v` with Euler steps on the uniform grid from sigma = 1 down to
//! sigma = 0.

/// The noisy point `x_sigma = (1 - sigma) x + sigma eps` (one sample's future, any length).
pub fn interpolate(x: &[f32], eps: &[f32], sigma: f32, out: &mut [f32]) {
    for ((o, a), e) in out.iter_mut().zip(x).zip(eps) {
        *o = (1.0 - sigma) * a + sigma * e;
    }
}

/// The regression target `eps - x`.
pub fn target(x: &[f32], eps: &[f32], out: &mut [f32]) {
    for ((o, a), e) in out.iter_mut().zip(x).zip(eps) {
        *o = e - a;
    }
}

/// The timestep shift `sigma = k u / (1 + (k - 1) u)`; `k > 1` moves mass toward noise.
pub fn shift_time(u: f32, k: f32) -> f32 {
    k * u / (1.0 + (k - 1.0) * u)
}

/// The Euler grid `linspace(1, 0, steps + 1)`.
pub fn euler_grid(steps: usize) -> Vec<f32> {
    (0..=steps).map(|i| 1.0 - i as f32 / steps as f32).collect()
}

/// The Euler grid on shifted time: `shift_time(1 - i / steps, k)`, from 1 down to 0 (`k = 1`
/// is [`euler_grid`]).
pub fn shifted_euler_grid(steps: usize, k: f32) -> Vec<f32> {
    euler_grid(steps).into_iter().map(|u| shift_time(u, k)).collect()
}

/// Integrates `dx/dsigma = velocity(x, sigma)` from sigma = 1 to sigma = 0 in `steps` Euler steps,
/// in place: `x <- x + (sigma_{i+1} - sigma_i) v(x, sigma_i)`. `x` holds the starting noise on entry.
pub fn sample_euler(x: &mut [f32], steps: usize, mut velocity: impl FnMut(&[f32], f32, &mut [f32])) {
    let grid = euler_grid(steps);
    let mut v = vec![0.0f32; x.len()];
    for i in 0..steps {
        velocity(x, grid[i], &mut v);
        let dsigma = grid[i + 1] - grid[i];
        for (xi, vi) in x.iter_mut().zip(&v) {
            *xi += dsigma * vi;
        }
    }
}

/// Mean squared error and its gradient `2 (pred - target) / n`.
pub fn mse_with_grad(pred: &[f32], target: &[f32], grad: &mut [f32]) -> f32 {
    let n = pred.len() as f64;
    let mut sum = 0.0f64;
    for ((g, p), t) in grad.iter_mut().zip(pred).zip(target) {
        let d = p - t;
        sum += (d as f64) * (d as f64);
        *g = (2.0 * d as f64 / n) as f32;
    }
    (sum / n) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convention_endpoints_and_target() {
        let (x, eps) = ([1.0f32, -2.0], [0.5f32, 3.0]);
        let mut out = [0.0f32; 2];
        interpolate(&x, &eps, 0.0, &mut out);
        assert_eq!(out, x, "sigma = 0 is data");
        interpolate(&x, &eps, 1.0, &mut out);
        assert_eq!(out, eps, "sigma = 1 is noise");
        // The target is d x_sigma / dsigma, by finite difference.
        let (mut a, mut b, mut t) = ([0.0f32; 2], [0.0f32; 2], [0.0f32; 2]);
        interpolate(&x, &eps, 0.3, &mut a);
        interpolate(&x, &eps, 0.4, &mut b);
        target(&x, &eps, &mut t);
        for i in 0..2 {
            assert!(((b[i] - a[i]) / 0.1 - t[i]).abs() < 1e-4);
        }
        assert_eq!(shift_time(0.25, 1.0), 0.25);
        assert!((shift_time(0.25, 3.0) - 0.5).abs() < 1e-6);
        assert_eq!(euler_grid(4), vec![1.0, 0.75, 0.5, 0.25, 0.0]);
    }

    #[test]
    fn euler_on_the_exact_field_recovers_the_data() {
        // For the straight path from data x to noise eps the field v = eps - x is constant, so
        // Euler is exact for any step count: starting at eps it lands on x.
        let (x, eps) = ([0.7f32, -1.2, 3.0], [1.5f32, 0.25, -0.5]);
        for steps in [1, 4, 10] {
            let mut z = eps;
            sample_euler(&mut z, steps, |_, _, v| target(&x, &eps, v));
            for i in 0..3 {
                assert!((z[i] - x[i]).abs() < 1e-5, "{steps} steps: {z:?}");
            }
        }
        // A linear field v = a x + b integrated with N Euler steps has the closed form
        // x_{i+1} = x_i (1 - a h) - b h with h = 1/N (ds = -h).
        let (a, b, x0) = (0.5f32, 0.2f32, 2.0f32);
        let mut z = [x0];
        sample_euler(&mut z, 4, |x, _, v| v[0] = a * x[0] + b);
        let mut want = x0;
        for _ in 0..4 {
            want = want * (1.0 - a * 0.25) - b * 0.25;
        }
        assert!((z[0] - want).abs() < 1e-6);
    }

    #[test]
    fn mse_gradient() {
        let mut g = [0.0f32; 2];
        let l = mse_with_grad(&[1.0, 3.0], &[0.0, 1.0], &mut g);
        assert!((l - 2.5).abs() < 1e-6);
        assert_eq!(g, [1.0, 2.0]);
    }
}
