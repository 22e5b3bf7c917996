//! AdamW (decoupled weight decay, as `torch.optim.AdamW`) and global-norm gradient clipping.

use rayon::prelude::*;

const CHUNK: usize = 32 * 1024;

/// AdamW hyper-parameters and moment buffers for one flat parameter buffer.
#[derive(Clone, Debug)]
pub struct AdamW {
    /// Exponential decay of the first moment.
    pub beta1: f32,
    /// Exponential decay of the second moment.
    pub beta2: f32,
    /// Added to the denominator.
    pub eps: f32,
    /// Decoupled weight decay.
    pub weight_decay: f32,
    /// Steps taken (the bias corrections use it).
    pub step: u64,
    /// First moment, same layout as the parameters.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
}

impl AdamW {
    /// Zeroed moments for `n` parameters.
    pub fn new(n: usize, beta1: f32, beta2: f32, weight_decay: f32) -> AdamW {
        AdamW { beta1, beta2, eps: 1e-8, weight_decay, step: 0, m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One update at learning rate `lr` (torch's order: decay, moments, bias-corrected step).
    pub fn update(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        self.step += 1;
        let (b1, b2, eps, wd) = (self.beta1, self.beta2, self.eps, self.weight_decay);
        let bc1 = 1.0 - (b1 as f64).powi(self.step as i32);
        let bc2 = 1.0 - (b2 as f64).powi(self.step as i32);
        let step_size = (lr as f64 / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let decay = 1.0 - lr * wd;
        let h = Hyper { b1, b2, eps, step_size, bc2_sqrt, decay };
        params
            .par_chunks_mut(CHUNK)
            .zip(grads.par_chunks(CHUNK))
            .zip(self.m.par_chunks_mut(CHUNK))
            .zip(self.v.par_chunks_mut(CHUNK))
            .for_each(|(((p, g), m), v)| adamw_chunk(p, g, m, v, &h));
    }
}

/// The per-step constants of [`AdamW::update`].
struct Hyper {
    b1: f32,
    b2: f32,
    eps: f32,
    step_size: f32,
    bc2_sqrt: f32,
    decay: f32,
}

crate::simd::multiversion! {
    /// One chunk of [`AdamW::update`], fused in one pass over the four buffers.
    fn adamw_chunk(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: &Hyper) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *p *= h.decay;
            *m = h.b1 * *m + (1.0 - h.b1) * g;
            *v = h.b2 * *v + (1.0 - h.b2) * g * g;
            let denom = v.sqrt() / h.bc2_sqrt + h.eps;
            *p -= h.step_size * *m / denom;
        }
    }
}

crate::simd::multiversion! {
    /// Sum of squares of a chunk, in f64 over 8 lanes (vectorizes; f64 keeps the 7 M-term
    /// global norm exact to f32 precision).
    fn sum_squares(x: &[f32]) -> f64 {
        let mut acc = [0.0f64; 8];
        let chunks = x.chunks_exact(8);
        let tail: f64 = chunks.remainder().iter().map(|&g| (g as f64) * (g as f64)).sum();
        for c in chunks {
            for l in 0..8 {
                acc[l] += (c[l] as f64) * (c[l] as f64);
            }
        }
        acc.iter().sum::<f64>() + tail
    }
}

crate::simd::multiversion! {
    /// `x *= coef` over a chunk.
    fn scale_chunk(x: &mut [f32], coef: f32) {
        x.iter_mut().for_each(|g| *g *= coef);
    }
}

/// Scales `grads` so their global L2 norm is at most `max_norm` (torch's `clip_grad_norm_`,
/// coefficient `max_norm / (norm + 1e-6)` clamped to 1). Returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [f32], max_norm: f32) -> f32 {
    // Chunk sums in order, added sequentially: the norm is the same bits on every run.
    let sq: f64 = grads.par_chunks(CHUNK).map(sum_squares).collect::<Vec<f64>>().iter().sum();
    let norm = sq.sqrt() as f32;
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        grads.par_chunks_mut(CHUNK).for_each(|c| scale_chunk(c, coef));
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_adamw_step_is_sign_times_lr_plus_decay() {
        // After one step m_hat = g and v_hat = g^2, so the step is lr * g / (|g| + eps).
        let mut p = vec![1.0f32, -2.0, 0.5];
        let g = vec![0.3f32, -0.1, 0.0];
        let mut opt = AdamW::new(3, 0.9, 0.95, 0.02);
        opt.update(&mut p, &g, 0.1);
        let want = [1.0 * (1.0 - 0.002) - 0.1, -2.0 * (1.0 - 0.002) + 0.1, 0.5 * (1.0 - 0.002)];
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn clipping_rescales_to_max_norm() {
        let mut g = vec![3.0f32, 4.0];
        assert!((clip_grad_norm(&mut g, 1.0) - 5.0).abs() < 1e-6);
        assert!((g[0] - 0.6).abs() < 1e-6 && (g[1] - 0.8).abs() < 1e-6);
        let mut small = vec![0.1f32, 0.0];
        clip_grad_norm(&mut small, 1.0);
        assert_eq!(small, vec![0.1, 0.0]);
    }
}
