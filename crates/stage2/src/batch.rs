//! A Stage II batch: for each sample at frame `t` of an episode, the three streams' clean
//! targets, their noised inputs and velocity targets, and the masks of what lies past the
//! episode's end.
//!
//! ```text
//! video    current latent of frame t (clean, sigma 0); 8 future latents (frames t+1..t+32), noised
//! motion   history t-15..t (before the start: the first frame repeated), future t+1..t+32 via G_e,
//!          normalized by the Stage I checkpoint's normalizer (the future as its target: delta)
//! action   steps t..t+31, z-scored
//! state    the 29 joint positions at t, z-scored (the FastWAM-like model's state token)
//! ```
//!
//! Every stream draws its own flow time, `sigma = phi_s(u)`, `u ~ U(0, 1)`, with its shift `s`
//! ([`wbwam_models::flow`]: sigma = 1 is noise). Past the episode's end a stream repeats its last
//! real value and its mask is 0, so the masked loss ignores it.

use wbwam_models::action_expert::ActionInputs;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionInputs, TextInputs};
use wbwam_models::wam::WamInputs;
use wbwam_stage1::batch::Normalizer;

use crate::data::{Demos, FUTURE_LATENTS, JOINTS};

/// Motion frames of the history and of the future.
pub const HISTORY: usize = 16;
/// See [`HISTORY`].
pub const FUTURE: usize = 32;
/// Action steps of a chunk.
pub const STEPS: usize = 32;
const POSE: usize = 63;
const ACTION: usize = 34;

/// One stream's training tensors: `noisy` is the model's input, `target` its velocity target.
#[derive(Clone, Debug, Default)]
pub struct NoisedStream {
    /// Clean values (normalized).
    pub clean: Vec<f32>,
    /// `(1 - sigma) clean + sigma eps`.
    pub noisy: Vec<f32>,
    /// `eps - clean`.
    pub target: Vec<f32>,
    /// Per sample.
    pub sigma: Vec<f32>,
    /// Per element of `target`: 1 real, 0 padded past the episode's end.
    pub mask: Vec<f32>,
}

impl NoisedStream {
    /// Noises `clean` (`batch` samples of `per` floats) with flow times `phi_shift(u)`.
    fn noise(&mut self, batch: usize, per: usize, shift: f32, rng: &mut InitRng) {
        self.sigma = (0..batch).map(|_| flow::shift_time(rng.unit(), shift)).collect();
        let mut eps = vec![0.0; batch * per];
        rng.normal(&mut eps, 1.0);
        self.noisy.resize(batch * per, 0.0);
        self.target.resize(batch * per, 0.0);
        for b in 0..batch {
            let r = b * per..(b + 1) * per;
            flow::interpolate(&self.clean[r.clone()], &eps[r.clone()], self.sigma[b], &mut self.noisy[r.clone()]);
            flow::target(&self.clean[r.clone()], &eps[r.clone()], &mut self.target[r]);
        }
    }

    /// Masked mean squared error of `pred` and its gradient (0 where the mask is 0).
    pub fn loss(&self, pred: &[f32], grad: &mut Vec<f32>) -> f32 {
        grad.resize(pred.len(), 0.0);
        let n: f64 = self.mask.iter().map(|&m| m as f64).sum::<f64>().max(1.0);
        let mut sum = 0.0f64;
        for (((g, p), t), m) in grad.iter_mut().zip(pred).zip(&self.target).zip(&self.mask) {
            let d = (p - t) * m;
            sum += (d as f64) * (d as f64);
            *g = (2.0 * d as f64 / n) as f32;
        }
        (sum / n) as f32
    }
}

/// A batch of samples of every stream, plus the instructions' tokens.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Samples B.
    pub batch: usize,
    /// `(B, C, 1, h, w)`: the current latents, clean.
    pub current: Vec<f32>,
    /// `(B, C, 8, h, w)`.
    pub video: NoisedStream,
    /// `(B, 16, 63)`, normalized.
    pub history: Vec<f32>,
    /// `(B, 32, 63)`.
    pub motion: NoisedStream,
    /// `(B, 32, 34)`.
    pub action: NoisedStream,
    /// `(B, 29)`: the joint positions at the start frame, z-scored.
    pub state: Vec<f32>,
    /// `(B, L, text_dim)`, zero-padded.
    pub text: Vec<f32>,
    /// `(B, L)`.
    pub text_mask: Vec<bool>,
    /// Tokens per sample L.
    pub text_len: usize,
}

/// `latents[f] (C, h, w)` for f = 0..F into `(C, F, h, w)` appended to `out`.
fn interleave_frames(latents: &[&[f32]], channels: usize, out: &mut Vec<f32>) {
    let cell = latents[0].len() / channels;
    for c in 0..channels {
        for l in latents {
            out.extend_from_slice(&l[c * cell..(c + 1) * cell]);
        }
    }
}

impl Batch {
    /// The batch of `samples` (episode, start frame), its noise and flow times from `rng`, the
    /// shifts `[video, motion, action]`.
    pub fn build(demos: &Demos, normalizer: &Normalizer, samples: &[(usize, usize)], shifts: [f32; 3], rng: &mut InitRng) -> Batch {
        let b = samples.len();
        let channels = 48;
        let mut x = Batch { batch: b, ..Batch::default() };
        let latent = demos.latent_len;
        for &(e, t) in samples {
            let ep = &demos.episodes[e];
            let v = demos.video(e, t);
            interleave_frames(&[v.current], channels, &mut x.current);
            interleave_frames(&v.future, channels, &mut x.video.clean);
            // The mask over (C, 8, h, w): latent f's cells are real or not.
            let cell = latent / channels;
            for _ in 0..channels {
                for real in &v.real {
                    x.video.mask.extend(std::iter::repeat_n(if *real { 1.0 } else { 0.0 }, cell));
                }
            }
            // Motion: frames t-15..t (clamped at 0), t+1..t+32 (clamped at the end, masked).
            let last = ep.frames - 1;
            let frame = |f: usize| &ep.motion[f.min(last) * POSE..(f.min(last) + 1) * POSE];
            let mut hist: Vec<f32> = (0..HISTORY).flat_map(|k| frame((t + k).saturating_sub(HISTORY - 1)).to_vec()).collect();
            let last_hist = hist[(HISTORY - 1) * POSE..].to_vec();
            normalizer.normalize_history(&mut hist);
            x.history.extend(hist);
            let mut fut: Vec<f32> = (1..=FUTURE).flat_map(|k| frame(t + k).to_vec()).collect();
            normalizer.normalize_future(&last_hist, &mut fut);
            x.motion.clean.extend(fut);
            x.motion.mask.extend((1..=FUTURE).flat_map(|k| std::iter::repeat_n(if t + k <= last { 1.0 } else { 0.0 }, POSE)));
            let state = ep.states.len() / ep.frames;
            demos.joints.standardize_into(&ep.states[t * state..t * state + JOINTS], &mut x.state);
            // Actions t..t+31.
            for k in 0..STEPS {
                let f = (t + k).min(last);
                x.action.clean.extend_from_slice(&ep.actions[f * ACTION..(f + 1) * ACTION]);
                x.action.mask.extend(std::iter::repeat_n(if t + k <= last { 1.0 } else { 0.0 }, ACTION));
            }
        }
        x.video.noise(b, channels * FUTURE_LATENTS * (latent / channels), shifts[0], rng);
        x.motion.noise(b, FUTURE * POSE, shifts[1], rng);
        x.action.noise(b, STEPS * ACTION, shifts[2], rng);
        x.set_text(demos, samples);
        x
    }

    /// The instructions' tokens as the model reads them.
    pub fn text_inputs(&self) -> TextInputs<'_> {
        TextInputs { tokens: &self.text, mask: &self.text_mask, len: self.text_len }
    }

    /// The model's training inputs: V0 clean, every other stream noised at its flow time.
    pub fn inputs(&self) -> WamInputs<'_> {
        let b = self.batch;
        WamInputs {
            batch: b,
            current: &self.current,
            future: &self.video.noisy,
            sigma_video: &self.video.sigma,
            motion: Some(MotionInputs { batch: b, history: &self.history, noisy_future: &self.motion.noisy, sigma: &self.motion.sigma }),
            action: ActionInputs { batch: b, noisy_actions: &self.action.noisy, sigma: &self.action.sigma },
        }
    }

    /// The instructions' tokens, zero-padded to the longest.
    fn set_text(&mut self, demos: &Demos, samples: &[(usize, usize)]) {
        let embeddings: Vec<_> = samples.iter().map(|&(e, _)| &demos.embeddings[demos.episodes[e].instruction]).collect();
        let dim = embeddings[0].dim();
        let len = embeddings.iter().map(|t| t.len).max().unwrap_or(1);
        self.text_len = len;
        self.text = vec![0.0; samples.len() * len * dim];
        self.text_mask = vec![false; samples.len() * len];
        for (b, t) in embeddings.iter().enumerate() {
            self.text[b * len * dim..(b * len + t.len) * dim].copy_from_slice(&t.tokens[..t.len * dim]);
            self.text_mask[b * len..b * len + t.len].iter_mut().for_each(|m| *m = true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_loss_ignores_padding_and_its_gradient_is_the_derivative() {
        let s = NoisedStream { target: vec![1.0, 2.0, 3.0, 4.0], mask: vec![1.0, 1.0, 1.0, 0.0], ..NoisedStream::default() };
        let pred = [1.5f32, 2.0, 2.0, -100.0];
        let mut g = vec![];
        let loss = s.loss(&pred, &mut g);
        assert!((loss - (0.25 + 0.0 + 1.0) / 3.0).abs() < 1e-6);
        assert_eq!(g[3], 0.0);
        let h = 1e-3;
        let mut p = pred;
        p[0] += h;
        let up = s.loss(&p, &mut vec![]);
        assert!(((up - loss) / h - g[0]).abs() < 1e-2);
    }

    #[test]
    fn frames_interleave_channel_major() {
        let (a, b) = ([1.0f32, 2.0, 3.0, 4.0], [5.0f32, 6.0, 7.0, 8.0]);
        let mut out = vec![];
        interleave_frames(&[&a, &b], 2, &mut out);
        // (C 2, F 2, cells 2): channel 0 of frame 0, of frame 1, then channel 1.
        assert_eq!(out, [1.0, 2.0, 5.0, 6.0, 3.0, 4.0, 7.0, 8.0]);
    }
}
