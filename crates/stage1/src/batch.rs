//! Batches for the Motion Expert: normalized windows split into history and future, with the
//! text token embeddings of each window's sequence.

use serde::{Deserialize, Serialize};
use wbwam_corpus::sampler::{WindowSampler, FUTURE, HISTORY, WINDOW};
use wbwam_corpus::store::Corpus;
use wbwam_motion::mirror::{mirror_text, mirrored_dim};
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_text::cache::TextCache;

use crate::{Result, Stage1Error};

/// Smallest standard deviation used to normalize a dimension (radians): a joint that barely
/// moves in the corpus must not blow its noise up.
pub const MIN_STD: f32 = 1e-2;

/// What the model predicts for the future frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FutureTarget {
    /// The future poses themselves, normalized like the history.
    Absolute,
    /// The future poses minus the last history frame, per dimension, scaled to unit RMS: the
    /// zero prediction is Static, so the model learns only the motion that follows.
    Delta,
}

/// Windows drawn to measure the scale of future deltas.
const DELTA_SCALE_WINDOWS: usize = 4096;

/// Normalization of the 63-D poses, the one owner of both directions; the model only sees
/// normalized values. History: `(x - mean) / std`. Future: per [`FutureTarget`], either the
/// same, or `(x - x_last_history) / future_scale`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Mean per dimension (radians).
    pub mean: Vec<f32>,
    /// Standard deviation per dimension, floored at [`MIN_STD`].
    pub std: Vec<f32>,
    /// What the future frames hold.
    pub target: FutureTarget,
    /// Divisor of the future per dimension: `std` (absolute) or the RMS of future deltas.
    pub future_scale: Vec<f32>,
}

impl Normalizer {
    /// From the corpus's train-split statistics; for [`FutureTarget::Delta`] the delta scale
    /// comes from [`DELTA_SCALE_WINDOWS`] windows of `indices` drawn with `seed`.
    pub fn fit(corpus: &Corpus, indices: &[usize], target: FutureTarget, seed: u64) -> Result<Normalizer> {
        let s = corpus.stats();
        let mean: Vec<f32> = s.mean.iter().map(|&v| v as f32).collect();
        let std: Vec<f32> = s.std.iter().map(|&v| (v as f32).max(MIN_STD)).collect();
        let future_scale = match target {
            FutureTarget::Absolute => std.clone(),
            FutureTarget::Delta => {
                let mut sampler = WindowSampler::new(corpus, indices, seed ^ 0xDE17A)?;
                let mut sq = vec![0.0f64; POSE_DIM];
                for _ in 0..DELTA_SCALE_WINDOWS {
                    let w = sampler.sample().poses;
                    let last = &w[(HISTORY - 1) * POSE_DIM..HISTORY * POSE_DIM];
                    for f in w[HISTORY * POSE_DIM..].chunks_exact(POSE_DIM) {
                        for j in 0..POSE_DIM {
                            let d = (f[j] - last[j]) as f64;
                            sq[j] += d * d;
                        }
                    }
                }
                let n = (DELTA_SCALE_WINDOWS * FUTURE) as f64;
                sq.iter().map(|v| ((v / n).sqrt() as f32).max(MIN_STD)).collect()
            }
        };
        Ok(Normalizer { mean, std, target, future_scale })
    }

    /// The normalization of the corpus and its mirror image in equal parts (for training with
    /// [`crate::config::DataSection::mirror`]): per dimension the mean of the two means, the
    /// variance of the equal mixture (`(var + var') / 2 + ((mean - mean') / 2)^2`), and the RMS of
    /// the two future scales, where `'` is the dimension's mirror partner (sign flipped for y, z).
    pub fn mirror_symmetric(&self) -> Normalizer {
        let partner = |v: &[f32], signed: bool| -> Vec<f32> {
            let mut out = vec![0.0; POSE_DIM];
            for (k, &x) in v.iter().enumerate() {
                let (to, sign) = mirrored_dim(k);
                out[to] = if signed { sign * x } else { x };
            }
            out
        };
        let (mean_m, std_m, scale_m) = (partner(&self.mean, true), partner(&self.std, false), partner(&self.future_scale, false));
        let mean: Vec<f32> = (0..POSE_DIM).map(|k| 0.5 * (self.mean[k] + mean_m[k])).collect();
        let std: Vec<f32> = (0..POSE_DIM)
            .map(|k| {
                let half_gap = 0.5 * (self.mean[k] - mean_m[k]);
                (0.5 * (self.std[k].powi(2) + std_m[k].powi(2)) + half_gap * half_gap).sqrt().max(MIN_STD)
            })
            .collect();
        let future_scale = match self.target {
            FutureTarget::Absolute => std.clone(),
            FutureTarget::Delta => (0..POSE_DIM).map(|k| (0.5 * (self.future_scale[k].powi(2) + scale_m[k].powi(2))).sqrt().max(MIN_STD)).collect(),
        };
        Normalizer { mean, std, target: self.target, future_scale }
    }

    /// Normalizes history frames `(T, 63)` in place.
    pub fn normalize_history(&self, frames: &mut [f32]) {
        for f in frames.chunks_exact_mut(POSE_DIM) {
            for j in 0..POSE_DIM {
                f[j] = (f[j] - self.mean[j]) / self.std[j];
            }
        }
    }

    /// The reference each future dimension is measured from: the mean, or the last history frame.
    fn future_origin<'a>(&'a self, last_history: &'a [f32]) -> &'a [f32] {
        match self.target {
            FutureTarget::Absolute => &self.mean,
            FutureTarget::Delta => last_history,
        }
    }

    /// Normalizes future frames `(T, 63)` in place; `last_history` is the raw last history frame.
    pub fn normalize_future(&self, last_history: &[f32], frames: &mut [f32]) {
        let origin = self.future_origin(last_history);
        for f in frames.chunks_exact_mut(POSE_DIM) {
            for j in 0..POSE_DIM {
                f[j] = (f[j] - origin[j]) / self.future_scale[j];
            }
        }
    }

    /// De-normalizes future frames `(T, 63)` in place (the inverse of [`Self::normalize_future`]).
    pub fn denormalize_future(&self, last_history: &[f32], frames: &mut [f32]) {
        let origin = self.future_origin(last_history);
        for f in frames.chunks_exact_mut(POSE_DIM) {
            for j in 0..POSE_DIM {
                f[j] = f[j] * self.future_scale[j] + origin[j];
            }
        }
    }
}

/// The text side of a batch: padded token embeddings and the mask.
#[derive(Clone, Debug, Default)]
pub struct TextBatch {
    /// `(B, L, dim)` zero-padded.
    pub tokens: Vec<f32>,
    /// `(B, L)`, true for real tokens.
    pub mask: Vec<bool>,
    /// Tokens per sample L (the cache's maximum, 32).
    pub len: usize,
}

/// Texts of the corpus's sequences as rows of the embedding cache.
pub struct TextTable {
    cache: TextCache,
    /// Cache rows of each sequence's texts (empty: use the empty string's row).
    rows: Vec<Vec<usize>>,
    /// The same for the texts' mirror images; empty unless opened with `mirror`.
    mirrored_rows: Vec<Vec<usize>>,
    empty: usize,
}

impl TextTable {
    /// Opens the cache of `encoder` beside the corpus and resolves every sequence's texts, and
    /// with `mirror` their mirror images ([`mirror_text`]) too.
    pub fn open(corpus: &Corpus, encoder: &str, mirror: bool) -> Result<TextTable> {
        let cache = TextCache::open(corpus.dir(), encoder)?;
        let missing = |what: String| Stage1Error::TextMissing { cache: cache.dir().to_path_buf(), what };
        let empty = cache.row("").ok_or_else(|| missing("no row for the empty string".into()))?;
        let resolve = |text_of: &dyn Fn(&str) -> String| -> Result<Vec<Vec<usize>>> {
            let mut rows = Vec::with_capacity(corpus.sequences().len());
            for e in corpus.sequences() {
                let mut r = Vec::with_capacity(e.texts.len());
                for t in &e.texts {
                    let t = text_of(t);
                    r.push(cache.row(&t).ok_or_else(|| missing(format!("text {t:?} of sequence {} is not cached (the cache is older than the corpus or than mirroring: run `wbwam text embed` again)", e.id)))?);
                }
                rows.push(r);
            }
            Ok(rows)
        };
        let rows = resolve(&|t| t.to_string())?;
        let mirrored_rows = if mirror { resolve(&mirror_text)? } else { Vec::new() };
        Ok(TextTable { cache, rows, mirrored_rows, empty })
    }

    /// Token width of the encoder.
    pub fn dim(&self) -> usize {
        self.cache.dim()
    }

    /// Tokens per padded row.
    pub fn max_tokens(&self) -> usize {
        self.cache.max_tokens()
    }

    /// Encoder name.
    pub fn encoder(&self) -> &str {
        self.cache.encoder()
    }

    /// The cache row for sequence `seq`: `choice` picks among its texts (training draws it);
    /// `mirrored` takes the text's mirror image (the table must be opened with `mirror`).
    fn row_of(&self, seq: usize, choice: Option<u32>, mirrored: bool) -> usize {
        let rows = if mirrored { &self.mirrored_rows[seq] } else { &self.rows[seq] };
        match (rows.len(), choice) {
            (0, _) => self.empty,
            (n, Some(c)) => rows[c as usize % n],
            (_, None) => rows[0],
        }
    }

    /// Fills sample `b` of `out` with sequence `seq`'s text, or its mirror image.
    pub fn fill(&self, seq: usize, choice: Option<u32>, mirrored: bool, b: usize, out: &mut TextBatch) {
        let (l, d) = (self.max_tokens(), self.dim());
        let (tokens, len) = self.cache.padded(self.row_of(seq, choice, mirrored));
        out.tokens[b * l * d..(b + 1) * l * d].copy_from_slice(tokens);
        for (j, m) in out.mask[b * l..(b + 1) * l].iter_mut().enumerate() {
            *m = j < len;
        }
    }

    /// A zeroed text batch of `batch` samples.
    pub fn batch(&self, batch: usize) -> TextBatch {
        let l = self.max_tokens();
        TextBatch { tokens: vec![0.0; batch * l * self.dim()], mask: vec![false; batch * l], len: l }
    }
}

/// A batch of normalized windows.
#[derive(Clone, Debug, Default)]
pub struct MotionBatch {
    /// `(B, 16, 63)`.
    pub history: Vec<f32>,
    /// `(B, 32, 63)`.
    pub future: Vec<f32>,
}

impl MotionBatch {
    /// Zeroed, for `batch` windows.
    pub fn new(batch: usize) -> MotionBatch {
        MotionBatch { history: vec![0.0; batch * HISTORY * POSE_DIM], future: vec![0.0; batch * FUTURE * POSE_DIM] }
    }

    /// Copies window `poses (48, 63)` (raw radians) into sample `b`, normalized.
    pub fn set(&mut self, b: usize, poses: &[f32], norm: &Normalizer) {
        debug_assert_eq!(poses.len(), WINDOW * POSE_DIM);
        let (h, f) = (HISTORY * POSE_DIM, FUTURE * POSE_DIM);
        let hist = &mut self.history[b * h..(b + 1) * h];
        hist.copy_from_slice(&poses[..h]);
        norm.normalize_history(hist);
        let fut = &mut self.future[b * f..(b + 1) * f];
        fut.copy_from_slice(&poses[h..]);
        norm.normalize_future(&poses[h - POSE_DIM..h], fut);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wbwam_motion::mirror::mirror_pose;

    /// Per-dimension mean and population standard deviation.
    fn stats(frames: &[Vec<f32>]) -> (Vec<f32>, Vec<f32>) {
        let n = frames.len() as f64;
        let mean: Vec<f64> = (0..POSE_DIM).map(|k| frames.iter().map(|f| f[k] as f64).sum::<f64>() / n).collect();
        let std = (0..POSE_DIM).map(|k| (frames.iter().map(|f| (f[k] as f64 - mean[k]).powi(2)).sum::<f64>() / n).sqrt() as f32).collect();
        (mean.iter().map(|&m| m as f32).collect(), std)
    }

    fn mirrored(f: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; POSE_DIM];
        mirror_pose(f, &mut out);
        out
    }

    #[test]
    fn the_mirror_symmetric_normalizer_holds_the_statistics_of_the_data_and_its_mirror_image() {
        // A lopsided distribution: every dimension has its own offset and spread.
        let frames: Vec<Vec<f32>> =
            (0..300).map(|t| (0..POSE_DIM).map(|k| ((t * 31 + k * 17) as f32 * 0.013).sin() * (1.0 + k as f32 * 0.02) + 0.3 * (k % 5) as f32).collect()).collect();
        let (mean, std) = stats(&frames);
        let both: Vec<Vec<f32>> = frames.iter().cloned().chain(frames.iter().map(|f| mirrored(f))).collect();
        let (mean_both, std_both) = stats(&both);
        let sym = Normalizer { mean, std: std.clone(), target: FutureTarget::Absolute, future_scale: std }.mirror_symmetric();
        for k in 0..POSE_DIM {
            assert!((sym.mean[k] - mean_both[k]).abs() < 1e-5, "mean {k}: {} vs {}", sym.mean[k], mean_both[k]);
            assert!((sym.std[k] - std_both[k]).abs() < 1e-5, "std {k}: {} vs {}", sym.std[k], std_both[k]);
        }
        assert_eq!(sym.future_scale, sym.std);
        // With it, normalizing commutes with mirroring (up to the mirror's sign flips).
        let x = &frames[7];
        let mut a = mirrored(x);
        sym.normalize_history(&mut a);
        let mut b = x.clone();
        sym.normalize_history(&mut b);
        for (u, v) in a.iter().zip(mirrored(&b)) {
            assert!((u - v).abs() < 1e-4, "{u} vs {v}");
        }
        let delta = Normalizer { target: FutureTarget::Delta, future_scale: (0..POSE_DIM).map(|k| 0.1 + k as f32 * 0.01).collect(), ..sym }.mirror_symmetric();
        for k in 0..POSE_DIM {
            assert_eq!(delta.future_scale[k], delta.future_scale[mirrored_dim(k).0], "a symmetric future scale, dim {k}");
        }
    }

    #[test]
    fn future_round_trips_and_delta_zero_is_static() {
        let std: Vec<f32> = (0..63).map(|i| if i == 5 { MIN_STD } else { 0.5 }).collect();
        let last: Vec<f32> = (0..63).map(|i| (i as f32 * 0.1).cos()).collect();
        let orig: Vec<f32> = (0..126).map(|i| (i as f32 * 0.37).sin()).collect();
        for target in [FutureTarget::Absolute, FutureTarget::Delta] {
            let n = Normalizer { mean: (0..63).map(|i| i as f32 * 0.01).collect(), std: std.clone(), target, future_scale: vec![0.25; 63] };
            let mut x = orig.clone();
            n.normalize_future(&last, &mut x);
            let origin = if target == FutureTarget::Delta { last[0] } else { 0.0 };
            assert!((x[0] - (orig[0] - origin) / 0.25).abs() < 1e-5);
            n.denormalize_future(&last, &mut x);
            for (a, b) in x.iter().zip(&orig) {
                assert!((a - b).abs() < 1e-5);
            }
        }
        let n = Normalizer { mean: vec![0.0; 63], std, target: FutureTarget::Delta, future_scale: vec![0.25; 63] };
        let mut zero = vec![0.0f32; 63];
        n.denormalize_future(&last, &mut zero);
        assert_eq!(zero, last, "a zero delta is the Static prediction");
    }
}
