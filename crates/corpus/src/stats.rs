//! Streaming, mergeable normalization statistics per dimension of the 63-D pose.
//!
//! Mean and standard deviation use Welford's update per value and Chan's formula to merge two
//! partial states, both in f64, so a corpus of any size is summarised in one pass and partial
//! results (threads, shards) combine without revisiting frames.
//!
//! Quantiles come from a fixed histogram per dimension: [`QUANTILE_BINS`] equal bins over
//! [`QUANTILE_LO`, `QUANTILE_HI`] = [-pi, pi] (every axis-angle component of a rotation in the pi-ball
//! lies there), i.e. a resolution of [`QUANTILE_RESOLUTION`] = 2 pi / 65536 ~ 9.59e-5 rad
//! (0.0055 degrees). A quantile is located by rank in the histogram and interpolated linearly inside
//! its bin, then combined like numpy's default (`method="linear"`) quantile; the result lies within
//! one bin width of the exact numpy value for values inside the range. Values outside the range
//! (float rounding just beyond pi, or data not in the pi-ball) are counted in the edge bins; the
//! estimate is clamped to the exact min/max.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Number of histogram bins per dimension used for the quantiles.
pub const QUANTILE_BINS: usize = 65536;
/// Lower edge of the quantile histogram, radians.
pub const QUANTILE_LO: f64 = -PI;
/// Upper edge of the quantile histogram, radians.
pub const QUANTILE_HI: f64 = PI;
/// Width of one histogram bin, the resolution of q01/q99: 2 pi / 65536 ~ 9.59e-5 rad.
pub const QUANTILE_RESOLUTION: f64 = (QUANTILE_HI - QUANTILE_LO) / QUANTILE_BINS as f64;

/// Final per-dimension statistics, as stored in `stats.json`.
///
/// All vectors have one entry per dimension (63 for poses); units are those of the data
/// (radians for axis-angle components). `std` is the population standard deviation (numpy's
/// default `ddof=0`). A constant dimension has `std` exactly 0 and it stays 0 here: whoever
/// normalizes divides by `std + eps` (e.g. eps = 1e-5) or clamps `std` from below. With no
/// frames (`count` = 0) every vector is all zeros.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Number of frames summarised (each contributes one value per dimension).
    pub count: u64,
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Population standard deviation per dimension (0 for a constant dimension).
    pub std: Vec<f64>,
    /// 1st percentile per dimension, within [`QUANTILE_RESOLUTION`] of the exact value.
    pub q01: Vec<f64>,
    /// 99th percentile per dimension, within [`QUANTILE_RESOLUTION`] of the exact value.
    pub q99: Vec<f64>,
    /// Exact minimum per dimension.
    pub min: Vec<f64>,
    /// Exact maximum per dimension.
    pub max: Vec<f64>,
}

/// The mergeable running state behind [`NormStats`].
///
/// Memory: `dim * QUANTILE_BINS` u64 counters (33 MB for 63 dimensions).
#[derive(Clone, Debug)]
pub struct RunningStats {
    dim: usize,
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    /// Row-major (dim, QUANTILE_BINS) counts.
    hist: Vec<u64>,
}

/// Histogram bin of `x`; values outside the range go to the edge bins.
fn bin_of(x: f64) -> usize {
    let b = ((x - QUANTILE_LO) / QUANTILE_RESOLUTION).floor();
    if b <= 0.0 {
        0
    } else {
        (b as usize).min(QUANTILE_BINS - 1)
    }
}

impl RunningStats {
    /// An empty state for `dim`-dimensional frames.
    ///
    /// # Panics
    /// If `dim` is 0.
    pub fn new(dim: usize) -> Self {
        assert!(dim > 0, "RunningStats needs at least one dimension");
        RunningStats {
            dim,
            count: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            hist: vec![0; dim * QUANTILE_BINS],
        }
    }

    /// Dimensions per frame.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Frames pushed so far (over all merged states).
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Add whole frames: `frames` is row-major (n, dim), any n >= 0. Values must be finite
    /// (a NaN would poison mean and std; the corpus writer rejects non-finite frames before).
    ///
    /// # Panics
    /// If `frames.len()` is not a multiple of `dim`.
    pub fn push(&mut self, frames: &[f32]) {
        assert_eq!(
            frames.len() % self.dim,
            0,
            "RunningStats::push: {} floats is not a whole number of {}-D frames",
            frames.len(),
            self.dim
        );
        for frame in frames.chunks_exact(self.dim) {
            self.count += 1;
            let inv = 1.0 / self.count as f64;
            for (d, &x) in frame.iter().enumerate() {
                let x = x as f64;
                let delta = x - self.mean[d];
                self.mean[d] += delta * inv;
                self.m2[d] += delta * (x - self.mean[d]);
                self.min[d] = self.min[d].min(x);
                self.max[d] = self.max[d].max(x);
                self.hist[d * QUANTILE_BINS + bin_of(x)] += 1;
            }
        }
    }

    /// Fold `other` into `self` (Chan et al.'s parallel variance formula; histograms add).
    ///
    /// # Panics
    /// If the dimensions differ.
    pub fn merge(&mut self, other: &RunningStats) {
        assert_eq!(self.dim, other.dim, "RunningStats::merge: dimensions differ");
        if other.count == 0 {
            return;
        }
        if self.count == 0 {
            *self = other.clone();
            return;
        }
        let (na, nb) = (self.count as f64, other.count as f64);
        let n = na + nb;
        for d in 0..self.dim {
            let delta = other.mean[d] - self.mean[d];
            self.mean[d] += delta * nb / n;
            self.m2[d] += other.m2[d] + delta * delta * na * nb / n;
            self.min[d] = self.min[d].min(other.min[d]);
            self.max[d] = self.max[d].max(other.max[d]);
        }
        for (a, b) in self.hist.iter_mut().zip(&other.hist) {
            *a += b;
        }
        self.count += other.count;
    }

    /// The statistics so far (the state stays usable).
    pub fn finish(&self) -> NormStats {
        let zeros = || vec![0.0; self.dim];
        if self.count == 0 {
            return NormStats {
                count: 0,
                mean: zeros(),
                std: zeros(),
                q01: zeros(),
                q99: zeros(),
                min: zeros(),
                max: zeros(),
            };
        }
        let n = self.count as f64;
        let std = self.m2.iter().map(|m2| (m2.max(0.0) / n).sqrt()).collect();
        let q = |p: f64| (0..self.dim).map(|d| self.quantile(d, p)).collect();
        NormStats {
            count: self.count,
            mean: self.mean.clone(),
            std,
            q01: q(0.01),
            q99: q(0.99),
            min: self.min.clone(),
            max: self.max.clone(),
        }
    }

    /// numpy-style linear quantile `p` of dimension `d` from the histogram (count > 0).
    fn quantile(&self, d: usize, p: f64) -> f64 {
        let rank = p * (self.count - 1) as f64;
        let k0 = rank.floor() as u64;
        let k1 = (k0 + 1).min(self.count - 1);
        let frac = rank - k0 as f64;
        let v0 = self.value_at_rank(d, k0);
        let v1 = self.value_at_rank(d, k1);
        v0 + frac * (v1 - v0)
    }

    /// Estimate of the `k`-th smallest value (0-based) of dimension `d`: the values of a bin are
    /// taken as spread evenly over it, so the error is below one bin width.
    fn value_at_rank(&self, d: usize, k: u64) -> f64 {
        let row = &self.hist[d * QUANTILE_BINS..(d + 1) * QUANTILE_BINS];
        let mut before = 0u64;
        for (b, &c) in row.iter().enumerate() {
            if k < before + c {
                let lo = QUANTILE_LO + b as f64 * QUANTILE_RESOLUTION;
                let v = lo + QUANTILE_RESOLUTION * ((k - before) as f64 + 0.5) / c as f64;
                return v.clamp(self.min[d], self.max[d]);
            }
            before += c;
        }
        self.max[d]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// numpy.quantile(x, p) with the default linear method.
    fn numpy_quantile(sorted: &[f64], p: f64) -> f64 {
        let rank = p * (sorted.len() - 1) as f64;
        let k0 = rank.floor() as usize;
        let k1 = (k0 + 1).min(sorted.len() - 1);
        sorted[k0] + (rank - k0 as f64) * (sorted[k1] - sorted[k0])
    }

    fn data(n: usize, dim: usize) -> Vec<f32> {
        (0..n * dim)
            .map(|i| {
                let (t, d) = ((i / dim) as f32, (i % dim) as f32);
                (2.9 * (0.37 * t * (d + 1.0) + d).sin() * (0.011 * t).cos()).clamp(-3.1, 3.1)
            })
            .collect()
    }

    #[test]
    fn matches_direct_computation() {
        let dim = 4;
        let x = data(5000, dim);
        let mut rs = RunningStats::new(dim);
        rs.push(&x);
        let s = rs.finish();
        assert_eq!(s.count, 5000);
        for d in 0..dim {
            let mut col: Vec<f64> = x.iter().skip(d).step_by(dim).map(|&v| v as f64).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let var = col.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / col.len() as f64;
            assert!((s.mean[d] - mean).abs() < 1e-9);
            assert!((s.std[d] - var.sqrt()).abs() < 1e-9);
            col.sort_by(f64::total_cmp);
            assert_eq!(s.min[d], col[0]);
            assert_eq!(s.max[d], col[col.len() - 1]);
            for (p, q) in [(0.01, s.q01[d]), (0.99, s.q99[d])] {
                let exact = numpy_quantile(&col, p);
                assert!((q - exact).abs() <= QUANTILE_RESOLUTION, "d {d} p {p}: {q} vs {exact}");
            }
        }
    }

    #[test]
    fn merge_equals_one_pass() {
        let dim = 3;
        let x = data(3001, dim);
        let mut whole = RunningStats::new(dim);
        whole.push(&x);
        let (a, b) = x.split_at(1234 * dim);
        let mut left = RunningStats::new(dim);
        left.push(a);
        let mut right = RunningStats::new(dim);
        right.push(b);
        left.merge(&right);
        let (w, m) = (whole.finish(), left.finish());
        assert_eq!(w.count, m.count);
        assert_eq!((&w.q01, &w.q99, &w.min, &w.max), (&m.q01, &m.q99, &m.min, &m.max));
        for d in 0..dim {
            assert!((w.mean[d] - m.mean[d]).abs() < 1e-12);
            assert!((w.std[d] - m.std[d]).abs() < 1e-12);
        }
        // Merging into or from an empty state is the identity.
        let mut empty = RunningStats::new(dim);
        empty.merge(&whole);
        assert_eq!(empty.finish(), w);
        whole.merge(&RunningStats::new(dim));
        assert_eq!(whole.finish(), w);
    }

    #[test]
    fn constant_dimension_has_zero_std_and_empty_is_zeros() {
        let mut rs = RunningStats::new(2);
        for _ in 0..100 {
            rs.push(&[0.5, -1.25]);
        }
        let s = rs.finish();
        assert_eq!(s.std, vec![0.0, 0.0]);
        assert_eq!(s.mean, vec![0.5, -1.25]);
        assert_eq!((s.q01[0], s.q99[1]), (0.5, -1.25), "clamped to the exact min/max");
        let e = RunningStats::new(2).finish();
        assert_eq!((e.count, e.std.clone(), e.q99.clone()), (0, vec![0.0; 2], vec![0.0; 2]));
    }

    #[test]
    fn out_of_range_values_land_in_edge_bins() {
        assert_eq!(bin_of(-10.0), 0);
        assert_eq!(bin_of(std::f32::consts::PI as f64), QUANTILE_BINS - 1);
        assert_eq!(bin_of(0.0), QUANTILE_BINS / 2);
    }
}
