//! Z-score normalization of the adapter's input (joint states) and output (63-D poses): the
//! model only ever sees `(x - mean) / std` per dimension, with statistics over training frames.
//!
//! The standard deviation is floored at [`MIN_STD`] = 0.01 rad (0.57 degrees), the same floor as
//! Stage I's pose normalizer: a joint the retargeting never moves (or a pose dimension that is
//! constant in the pairs) must not turn rounding noise into unit-scale signal.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use wbwam_motion::skeleton::POSE_DIM;

use crate::pairs::{FrameSet, PairSet};

/// Smallest standard deviation used to divide (radians, both sides).
pub const MIN_STD: f32 = 1e-2;

/// Per-dimension mean and (floored) standard deviation of one side.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ZScore {
    /// Mean per dimension.
    pub mean: Vec<f32>,
    /// Population standard deviation per dimension, floored at [`MIN_STD`].
    pub std: Vec<f32>,
}

impl ZScore {
    /// Width of a row.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `(x - mean) / std` over rows `(n, dim)` in place.
    pub fn normalize(&self, rows: &mut [f32]) {
        for r in rows.chunks_exact_mut(self.dim()) {
            for ((v, m), s) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }

    /// `x * std + mean` over rows `(n, dim)` in place, the inverse of [`Self::normalize`].
    pub fn denormalize(&self, rows: &mut [f32]) {
        for r in rows.chunks_exact_mut(self.dim()) {
            for ((v, m), s) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = *v * s + m;
            }
        }
    }
}

/// Running sums of one side in f64 (the mean and variance of millions of f32 frames).
#[derive(Clone, Debug)]
struct Moments {
    n: u64,
    sum: Vec<f64>,
    sumsq: Vec<f64>,
}

impl Moments {
    fn new(dim: usize) -> Moments {
        Moments { n: 0, sum: vec![0.0; dim], sumsq: vec![0.0; dim] }
    }

    fn push(&mut self, rows: &[f32]) {
        for r in rows.chunks_exact(self.sum.len()) {
            for ((s, q), &v) in self.sum.iter_mut().zip(self.sumsq.iter_mut()).zip(r) {
                let v = v as f64;
                *s += v;
                *q += v * v;
            }
            self.n += 1;
        }
    }

    fn merge(mut self, o: Moments) -> Moments {
        self.n += o.n;
        self.sum.iter_mut().zip(&o.sum).for_each(|(a, b)| *a += b);
        self.sumsq.iter_mut().zip(&o.sumsq).for_each(|(a, b)| *a += b);
        self
    }

    fn finish(&self) -> ZScore {
        let n = self.n.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self.sumsq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt() as f32).max(MIN_STD)).collect();
        ZScore { mean: mean.iter().map(|&m| m as f32).collect(), std }
    }
}

/// The normalization of both sides, the one owner of both directions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// The floor the standard deviations were clamped to ([`MIN_STD`]).
    pub min_std: f32,
    /// Frames the statistics were taken over.
    pub frames: u64,
    /// Joint states `(d_e)`.
    pub input: ZScore,
    /// 63-D poses.
    pub output: ZScore,
}

impl Normalizer {
    /// Statistics over every frame of `frames` (the training side of `pairs`).
    pub fn fit(pairs: &PairSet, frames: &FrameSet) -> Normalizer {
        let d = pairs.d_e();
        let (input, output) = frames
            .sequences()
            .par_iter()
            .fold(
                || (Moments::new(d), Moments::new(POSE_DIM)),
                |(mut a, mut b), &i| {
                    a.push(pairs.dof(i));
                    b.push(pairs.poses(i));
                    (a, b)
                },
            )
            .reduce(|| (Moments::new(d), Moments::new(POSE_DIM)), |x, y| (x.0.merge(y.0), x.1.merge(y.1)));
        Normalizer { min_std: MIN_STD, frames: input.n, input: input.finish(), output: output.finish() }
    }

    /// Statistics over in-memory pairs: `dof (n, d_in)` and `poses (n, 63)`.
    pub fn from_rows(dof: &[f32], d_in: usize, poses: &[f32]) -> Normalizer {
        let (mut input, mut output) = (Moments::new(d_in), Moments::new(POSE_DIM));
        input.push(dof);
        output.push(poses);
        Normalizer { min_std: MIN_STD, frames: input.n, input: input.finish(), output: output.finish() }
    }

    /// Joint states `(n, d_e)` to model inputs, in place.
    pub fn normalize_input(&self, rows: &mut [f32]) {
        self.input.normalize(rows);
    }

    /// Poses `(n, 63)` to model targets, in place.
    pub fn normalize_output(&self, rows: &mut [f32]) {
        self.output.normalize(rows);
    }

    /// Model outputs `(n, 63)` back to poses (radians, before re-wrapping), in place.
    pub fn denormalize_output(&self, rows: &mut [f32]) {
        self.output.denormalize(rows);
    }
}
