//! Seeded parameter initialization with PyTorch's default distributions.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded generator for initialization, flow times and noise.
pub struct InitRng(ChaCha8Rng);

impl InitRng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> InitRng {
        InitRng(ChaCha8Rng::seed_from_u64(seed))
    }

    /// Fills with U(-bound, bound) (PyTorch's Linear default has bound 1/sqrt(fan_in)).
    pub fn uniform(&mut self, out: &mut [f32], bound: f32) {
        out.iter_mut().for_each(|v| *v = self.0.gen_range(-bound..bound));
    }

    /// One draw from U(0, 1).
    pub fn unit(&mut self) -> f32 {
        self.0.gen::<f32>()
    }

    /// One draw from `0..n`.
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.gen_range(0..n.max(1))
    }

    /// Fills with N(0, std^2), by Box-Muller.
    pub fn normal(&mut self, out: &mut [f32], std: f32) {
        for pair in out.chunks_mut(2) {
            let u1: f64 = 1.0 - self.0.gen::<f64>();
            let u2: f64 = self.0.gen::<f64>();
            let r = (-2.0 * u1.ln()).sqrt();
            let t = std::f64::consts::TAU * u2;
            pair[0] = (r * t.cos()) as f32 * std;
            if pair.len() > 1 {
                pair[1] = (r * t.sin()) as f32 * std;
            }
        }
    }
}
