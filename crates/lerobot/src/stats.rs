//! The statistics LeRobot and openpi keep of a dataset.
//!
//! `episodes_stats.jsonl` follows LeRobot's `compute_episode_stats`: per feature `min`, `max`,
//! `mean`, `std` (population) per component and `count` (frames); for a video, per RGB channel in
//! [0, 1] with shape [3, 1, 1] and `count` the frames the [`ImageStats`] saw. `norm_stats.json` is
//! openpi's layout (`{"norm_stats": {"state": .., "actions": ..}}`) over every frame of every episode.

use serde_json::{json, Value};

use crate::error::LerobotWriteError;
use crate::meta::{FeatureStats, NormStats};

/// Per-channel statistics of RGB u8 frames as LeRobot v2.1 stores them for an image feature.
///
/// Exact: a 256-bin histogram per channel, so sums are integers and nothing is lost to rounding.
/// LeRobot computes these on a sample of the episode's frames ([`image_stats_sample_indices`]);
/// feeding that sample gives its numbers, feeding every frame gives the full-episode ones.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageStats {
    /// Frames pushed.
    frames: u64,
    /// `(width, height)` of the frames, fixed by the first one.
    size: Option<(usize, usize)>,
    /// Pixel counts per channel (R, G, B) and value 0..=255.
    histogram: [[u64; 256]; 3],
}

impl Default for ImageStats {
    fn default() -> Self {
        Self { frames: 0, size: None, histogram: [[0; 256]; 3] }
    }
}

/// [`ImageStats`] reduced: per channel (R, G, B) values in [0, 1] (u8 / 255).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageStatsSummary {
    /// Smallest value per channel.
    pub min: [f64; 3],
    /// Largest value per channel.
    pub max: [f64; 3],
    /// Mean per channel.
    pub mean: [f64; 3],
    /// Population standard deviation per channel.
    pub std: [f64; 3],
    /// Frames the stats were computed on.
    pub count: u64,
}

impl ImageStats {
    /// No frames yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one RGB frame: `width * height * 3` bytes, row-major HWC. Every frame must have the
    /// first frame's size.
    pub fn push_rgb(&mut self, rgb: &[u8], width: usize, height: usize) -> Result<(), LerobotWriteError> {
        let frame_err = |reason: String| LerobotWriteError::Frame { reason };
        let expected = width.checked_mul(height).and_then(|p| p.checked_mul(3));
        if width == 0 || height == 0 || expected != Some(rgb.len()) {
            return Err(frame_err(format!("{} bytes do not make a {width}x{height} RGB frame", rgb.len())));
        }
        if let Some((w, h)) = self.size.filter(|&size| size != (width, height)) {
            return Err(frame_err(format!("frame is {width}x{height}, earlier frames are {w}x{h}")));
        }
        for pixel in rgb.chunks_exact(3) {
            for (channel, &value) in pixel.iter().enumerate() {
                self.histogram[channel][usize::from(value)] += 1;
            }
        }
        self.frames += 1;
        self.size = Some((width, height));
        Ok(())
    }

    /// Frames pushed so far.
    pub fn count(&self) -> u64 {
        self.frames
    }

    /// The per-channel stats, or `None` before the first frame.
    pub fn summary(&self) -> Option<ImageStatsSummary> {
        if self.frames == 0 {
            return None;
        }
        let mut out =
            ImageStatsSummary { min: [0.0; 3], max: [0.0; 3], mean: [0.0; 3], std: [0.0; 3], count: self.frames };
        for (c, bins) in self.histogram.iter().enumerate() {
            let occupied = || bins.iter().enumerate().filter(|(_, &n)| n > 0).map(|(v, _)| v as f64);
            out.min[c] = occupied().next().unwrap_or(0.0) / 255.0;
            out.max[c] = occupied().next_back().unwrap_or(0.0) / 255.0;
            // n, sum and sum of squares as exact integers; n^2 var = n * sum_sq - sum^2.
            let (mut n, mut sum, mut sum_sq) = (0u128, 0u128, 0u128);
            for (v, &count) in bins.iter().enumerate() {
                let (v, count) = (v as u128, u128::from(count));
                n += count;
                sum += v * count;
                sum_sq += v * v * count;
            }
            let n_f = n as f64;
            out.mean[c] = sum as f64 / n_f / 255.0;
            out.std[c] = ((n * sum_sq - sum * sum) as f64).sqrt() / n_f / 255.0;
        }
        Some(out)
    }
}

/// The frame indices LeRobot v2.1 samples from an episode of `frames` frames for its image stats
/// (`sample_indices` in `compute_stats.py`): every frame up to 100, then `frames^0.75` (at most
/// 10 000) evenly spaced frames, rounded half to even as numpy does.
pub fn image_stats_sample_indices(frames: usize) -> Vec<usize> {
    if frames == 0 {
        return Vec::new();
    }
    let fewest = frames.min(100);
    let samples = fewest.max(((frames as f64).powf(0.75) as usize).min(10_000));
    if samples == 1 {
        return vec![0];
    }
    // numpy.linspace(0, frames - 1, samples): i * step, the last one exactly frames - 1.
    let step = (frames - 1) as f64 / (samples - 1) as f64;
    let mut out: Vec<usize> = (0..samples).map(|i| (i as f64 * step).round_ties_even() as usize).collect();
    out[samples - 1] = frames - 1;
    out
}

/// LeRobot's stats of a (frames x dim) feature: per component min, max, mean, population std and the
/// frame count. Integer columns (`ints`) keep integer min/max, as numpy gives for int64 arrays.
pub(crate) fn vector_stats(values: &[f64], dim: usize, ints: bool) -> FeatureStats {
    let frames = values.len() / dim;
    let mut min = vec![f64::INFINITY; dim];
    let mut max = vec![f64::NEG_INFINITY; dim];
    let mut mean = vec![0.0; dim];
    for row in values.chunks_exact(dim) {
        for (k, &v) in row.iter().enumerate() {
            min[k] = min[k].min(v);
            max[k] = max[k].max(v);
            mean[k] += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= frames as f64);
    // Two passes: the spread about the mean, not the cancelling sum of squares.
    let mut var = vec![0.0; dim];
    for row in values.chunks_exact(dim) {
        for (k, &v) in row.iter().enumerate() {
            var[k] += (v - mean[k]) * (v - mean[k]);
        }
    }
    let std: Vec<f64> = var.iter().map(|v| (v / frames as f64).sqrt()).collect();
    let extreme = |v: Vec<f64>| {
        if ints {
            Value::from(v.into_iter().map(|x| x as i64).collect::<Vec<_>>())
        } else {
            Value::from(v)
        }
    };
    FeatureStats {
        min: extreme(min),
        max: extreme(max),
        mean: Value::from(mean),
        std: Value::from(std),
        count: [frames as u64],
    }
}

/// LeRobot's stats of an image feature: per channel values of shape [3, 1, 1], count = frames seen.
pub(crate) fn image_stats_entry(s: &ImageStatsSummary) -> FeatureStats {
    let shaped = |v: [f64; 3]| Value::from(v.iter().map(|&c| json!([[c]])).collect::<Vec<_>>());
    FeatureStats { min: shaped(s.min), max: shaped(s.max), mean: shaped(s.mean), std: shaped(s.std), count: [s.count] }
}

/// openpi's `NormStats` of one feature over every frame (`values`, frames x `dim`, row-major): mean,
/// population std, and the 1 % and 99 % quantiles per component, exact (numpy's default linear
/// interpolation), where openpi approximates them with histograms.
pub(crate) fn norm_stats(values: &[f32], dim: usize) -> NormStats {
    let frames = values.len() / dim;
    let mut out = NormStats { mean: vec![0.0; dim], std: vec![0.0; dim], q01: vec![0.0; dim], q99: vec![0.0; dim] };
    let mut component = Vec::with_capacity(frames);
    for k in 0..dim {
        component.clear();
        component.extend(values.iter().skip(k).step_by(dim).map(|&v| f64::from(v)));
        component.sort_by(f64::total_cmp);
        let n = component.len() as f64;
        let mean = component.iter().sum::<f64>() / n;
        out.mean[k] = mean;
        out.std[k] = (component.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt();
        out.q01[k] = quantile(&component, 0.01);
        out.q99[k] = quantile(&component, 0.99);
    }
    out
}

/// The `q` quantile of the ascending, non-empty `sorted`: position `q * (n - 1)`, linearly
/// interpolated between its neighbours (numpy's default method).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = q * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}
