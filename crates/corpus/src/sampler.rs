//! The window sampler: 48-frame windows (16 history + 32 future) of the 63-D poses, as zero-copy
//! views into the memory-mapped shards, or copied into a contiguous batch.
//!
//! Sampling rule: first a source is drawn with probability proportional to its weight (the `weight`
//! of its sequences in the index, one value per source), then a window uniformly among all valid
//! windows of that source's sequences (every start `0..=T-48`, stride 1). So the weights are mixture
//! proportions: two sources with weights 3 and 1 give 75% / 25% of the windows whatever their sizes,
//! and within a source a sequence is chosen in proportion to its number of windows (T - 47).
//! Sequences shorter than [`WINDOW`] frames have no window and are skipped (the corpus keeps
//! sequences from 15 frames). Randomness: `ChaCha8Rng` seeded from a u64, so a seed gives the same
//! stream on every platform.

use crate::store::Corpus;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;
use wbwam_motion::skeleton::POSE_DIM;

/// Frames of history (the conditioning context) at the start of a window.
pub const HISTORY: usize = 16;
/// Frames of future (to predict) after the history.
pub const FUTURE: usize = 32;
/// Frames per window.
pub const WINDOW: usize = HISTORY + FUTURE;
/// Floats per window: WINDOW x 63.
pub const WINDOW_FLOATS: usize = WINDOW * POSE_DIM;

/// Why a sampler cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum SamplerError {
    /// A sequence index is not in the corpus.
    #[error("sequence index {index} out of range: the corpus has {len} sequences")]
    IndexOutOfRange {
        /// The index.
        index: usize,
        /// Number of sequences.
        len: usize,
    },
    /// Sequences of one source carry different weights, so the source's share is undefined.
    #[error("source {source_name:?}: sequence {id:?} has weight {weight}, others {expected}")]
    MixedWeights {
        /// The source.
        source_name: String,
        /// The sequence that differs.
        id: String,
        /// Its weight.
        weight: f64,
        /// The weight of the source's first sequence.
        expected: f64,
    },
    /// No source with positive weight has a sequence of at least [`WINDOW`] frames.
    #[error("no windows: none of the {sequences} sequences has {WINDOW} frames in a source of positive weight")]
    NoWindows {
        /// Number of (distinct) sequences given.
        sequences: usize,
    },
}

/// One sampled window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window<'a> {
    /// Sequence index in the corpus.
    pub seq: usize,
    /// First frame of the window in the sequence.
    pub start: usize,
    /// (48, 63) poses, zero-copy view into the shard map: rows 0..16 history, 16..48 future.
    pub poses: &'a [f32],
}

/// A source's part in the sampler.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceShare {
    /// Source name.
    pub name: String,
    /// Its weight.
    pub weight: f64,
    /// Probability of drawing it: weight over the sum of weights.
    pub share: f64,
    /// Its sequences with at least one window.
    pub sequences: usize,
    /// Its windows (stride 1).
    pub windows: u64,
}

/// Sequences of one source and their cumulative window counts.
#[derive(Debug)]
struct Pool {
    name: String,
    weight: f64,
    seqs: Vec<usize>,
    /// `cum[j]` = windows of `seqs[0..=j]`.
    cum: Vec<u64>,
}

impl Pool {
    fn windows(&self) -> u64 {
        self.cum.last().copied().unwrap_or(0)
    }
}

/// Draws windows from a set of sequences of a corpus (see the module doc for the rule).
#[derive(Debug)]
pub struct WindowSampler<'a> {
    corpus: &'a Corpus,
    pools: Vec<Pool>,
    /// `cum_weight[k]` = weights of `pools[0..=k]`.
    cum_weight: Vec<f64>,
    rng: ChaCha8Rng,
}

/// Number of windows of a sequence of `frames` frames at `stride`.
fn window_count(frames: usize, stride: usize) -> usize {
    if frames < WINDOW {
        0
    } else {
        (frames - WINDOW) / stride + 1
    }
}

impl<'a> WindowSampler<'a> {
    /// A sampler over the sequences `indices` of `corpus` (e.g. a train subset; order and duplicates
    /// do not matter), seeded with `seed`. Sources are ordered by name, so the stream depends only
    /// on the set of sequences and the seed.
    pub fn new(corpus: &'a Corpus, indices: &[usize], seed: u64) -> Result<Self, SamplerError> {
        let entries = corpus.sequences();
        let mut idx = indices.to_vec();
        idx.sort_unstable();
        idx.dedup();
        let mut by_source: BTreeMap<&str, Pool> = BTreeMap::new();
        for &i in &idx {
            let e = entries.get(i).ok_or(SamplerError::IndexOutOfRange { index: i, len: entries.len() })?;
            let pool = by_source.entry(e.source.as_str()).or_insert_with(|| Pool {
                name: e.source.clone(),
                weight: e.weight,
                seqs: vec![],
                cum: vec![],
            });
            if e.weight != pool.weight {
                return Err(SamplerError::MixedWeights {
                    source_name: e.source.clone(),
                    id: e.id.clone(),
                    weight: e.weight,
                    expected: pool.weight,
                });
            }
            let n = window_count(e.frames, 1) as u64;
            if n > 0 {
                let total = pool.windows() + n;
                pool.seqs.push(i);
                pool.cum.push(total);
            }
        }
        let pools: Vec<Pool> = by_source.into_values().filter(|p| p.weight > 0.0 && p.windows() > 0).collect();
        if pools.is_empty() {
            return Err(SamplerError::NoWindows { sequences: idx.len() });
        }
        let cum_weight = pools
            .iter()
            .scan(0.0, |acc, p| {
                *acc += p.weight;
                Some(*acc)
            })
            .collect();
        Ok(WindowSampler { corpus, pools, cum_weight, rng: ChaCha8Rng::seed_from_u64(seed) })
    }

    /// The sources sampled from (positive weight, at least one window), by name.
    pub fn sources(&self) -> Vec<SourceShare> {
        let total = self.total_weight();
        self.pools
            .iter()
            .map(|p| SourceShare {
                name: p.name.clone(),
                weight: p.weight,
                share: p.weight / total,
                sequences: p.seqs.len(),
                windows: p.windows(),
            })
            .collect()
    }

    fn total_weight(&self) -> f64 {
        self.cum_weight.last().copied().unwrap_or(0.0)
    }

    /// Draw one window: a source by weight, then a window uniformly within it.
    pub fn sample(&mut self) -> Window<'a> {
        let u = self.rng.gen::<f64>() * self.total_weight();
        let k = self.cum_weight.partition_point(|&c| c <= u).min(self.pools.len() - 1);
        let pool = &self.pools[k];
        let w = self.rng.gen_range(0..pool.windows());
        let j = pool.cum.partition_point(|&c| c <= w);
        let before = if j == 0 { 0 } else { pool.cum[j - 1] };
        let seq = pool.seqs[j];
        let start = (w - before) as usize;
        let poses = &self.corpus.poses(seq)[start * POSE_DIM..(start + WINDOW) * POSE_DIM];
        Window { seq, start, poses }
    }

    /// Fill `batch`, (B, 48, 63) row-major, with B sampled windows copied contiguously: the same
    /// windows, in order, as B calls of [`sample`](Self::sample) would view.
    ///
    /// # Panics
    /// If `batch.len()` is not a multiple of [`WINDOW_FLOATS`].
    pub fn fill_batch(&mut self, batch: &mut [f32]) {
        assert_eq!(
            batch.len() % WINDOW_FLOATS,
            0,
            "fill_batch: {} floats is not a whole number of {WINDOW}x{POSE_DIM} windows",
            batch.len()
        );
        for chunk in batch.chunks_exact_mut(WINDOW_FLOATS) {
            chunk.copy_from_slice(self.sample().poses);
        }
    }
}

/// Every window of the sequences `indices` (in that order) at `stride` frames, as
/// (sequence, start): starts 0, stride, 2 stride, ... while the window fits (a tail shorter than
/// a stride after the last window is not covered). Sequences shorter than [`WINDOW`] give none.
/// For evaluation, typically stride 16 (= [`HISTORY`]).
///
/// # Panics
/// If `stride` is 0 or an index is out of range.
pub fn windows_with_stride(corpus: &Corpus, indices: &[usize], stride: usize) -> Vec<(usize, usize)> {
    assert!(stride > 0, "windows_with_stride: stride must be positive");
    let entries = corpus.sequences();
    indices.iter().flat_map(|&i| (0..window_count(entries[i].frames, stride)).map(move |k| (i, k * stride))).collect()
}

/// Views produced per second by [`WindowSampler::sample`] over `n` draws: the cost of choosing a
/// window and building its slice, without reading the frames.
pub fn bench_views(sampler: &mut WindowSampler<'_>, n: usize) -> f64 {
    let t = Instant::now();
    for _ in 0..n {
        black_box(sampler.sample());
    }
    n as f64 / t.elapsed().as_secs_f64().max(1e-12)
}

/// Throughput of [`WindowSampler::fill_batch`] over `iters` fills of `batch`, and of a plain
/// `copy_from_slice` of the same number of bytes from one contiguous source, both in GB/s
/// (1e9 bytes). Returns (fill_gb_per_s, memcpy_gb_per_s); their ratio is the cost of gathering
/// windows scattered over the maps (random access, page faults on first touch) over a memcpy.
pub fn bench_fill(sampler: &mut WindowSampler<'_>, batch: &mut [f32], iters: usize) -> (f64, f64) {
    let bytes = (std::mem::size_of_val(batch) * iters) as f64;
    let t = Instant::now();
    for _ in 0..iters {
        sampler.fill_batch(batch);
        black_box(&mut *batch);
    }
    let fill = bytes / t.elapsed().as_secs_f64().max(1e-12) / 1e9;
    let src = batch.to_vec();
    let t = Instant::now();
    for _ in 0..iters {
        batch.copy_from_slice(black_box(&src));
        black_box(&mut *batch);
    }
    let memcpy = bytes / t.elapsed().as_secs_f64().max(1e-12) / 1e9;
    (fill, memcpy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::test_support::record;
    use crate::store::{write_corpus_with, CorpusMeta, WriteOptions};

    /// Source "a" (weight 3) with 20 long sequences, "b" (weight 1) with 5, plus short ones.
    fn corpus(dir: &std::path::Path) -> Corpus {
        let mut recs = vec![];
        for i in 0..20 {
            recs.push(record(&format!("a{i:02}"), "a", &format!("ca{i}"), 60 + 7 * i, 3.0, i));
        }
        for i in 0..5 {
            recs.push(record(&format!("b{i:02}"), "b", &format!("cb{i}"), 48 + 40 * i, 1.0, 50 + i));
        }
        recs.push(record("c-short", "c", "cc", 47, 5.0, 90));
        recs.push(record("a-short", "a", "cas", 15, 3.0, 91));
        let opts = WriteOptions { heldout_fraction: 0.0, shard_target_bytes: 500 * 63 * 4, ..WriteOptions::default() };
        write_corpus_with(dir, recs, CorpusMeta::default(), &opts).unwrap();
        Corpus::open(dir).unwrap()
    }

    fn all(c: &Corpus) -> Vec<usize> {
        (0..c.sequences().len()).collect()
    }

    #[test]
    fn windows_lie_within_one_sequence() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let mut s = WindowSampler::new(&c, &all(&c), 7).unwrap();
        let shares = s.sources();
        assert_eq!(
            shares.iter().map(|x| x.name.as_str()).collect::<Vec<_>>(),
            ["a", "b"],
            "short-only source c dropped"
        );
        assert_eq!(shares[0].sequences, 20);
        for _ in 0..2000 {
            let w = s.sample();
            let e = &c.sequences()[w.seq];
            assert!(e.frames >= WINDOW && w.start + WINDOW <= e.frames);
            assert_eq!(w.poses.len(), WINDOW_FLOATS);
            assert_eq!(w.poses, &c.poses(w.seq)[w.start * POSE_DIM..(w.start + WINDOW) * POSE_DIM]);
        }
    }

    #[test]
    fn deterministic_for_a_seed() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let mut rev = all(&c);
        rev.reverse();
        let draw = |idx: &[usize], seed| {
            let mut s = WindowSampler::new(&c, idx, seed).unwrap();
            (0..200)
                .map(|_| {
                    let w = s.sample();
                    (w.seq, w.start)
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(&all(&c), 1), draw(&rev, 1), "index order does not matter");
        assert_ne!(draw(&all(&c), 1), draw(&all(&c), 2));
    }

    #[test]
    fn weights_give_source_shares() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let mut s = WindowSampler::new(&c, &all(&c), 42).unwrap();
        let n = 20_000;
        let a = (0..n).filter(|_| c.sequences()[s.sample().seq].source == "a").count();
        let share = a as f64 / n as f64;
        assert!((share - 0.75).abs() < 0.03, "share of a {share}");
        assert!((s.sources()[0].share - 0.75).abs() < 1e-12);
    }

    #[test]
    fn fill_batch_equals_sampled_views() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let mut s1 = WindowSampler::new(&c, &all(&c), 9).unwrap();
        let mut s2 = WindowSampler::new(&c, &all(&c), 9).unwrap();
        let mut batch = vec![0.0f32; 8 * WINDOW_FLOATS];
        s1.fill_batch(&mut batch);
        let views: Vec<f32> = (0..8).flat_map(|_| s2.sample().poses.iter().copied()).collect();
        assert_eq!(batch, views);
    }

    #[test]
    fn mixed_weights_within_a_source_are_an_error() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("c");
        let recs = vec![record("x1", "s", "c1", 60, 1.0, 1), record("x2", "s", "c2", 60, 2.0, 2)];
        let opts = WriteOptions { heldout_fraction: 0.0, ..WriteOptions::default() };
        write_corpus_with(&dir, recs, CorpusMeta::default(), &opts).unwrap();
        let c = Corpus::open(&dir).unwrap();
        let err = WindowSampler::new(&c, &[0, 1], 0).unwrap_err();
        assert!(
            matches!(err, SamplerError::MixedWeights { ref id, weight, .. } if id == "x2" && weight == 2.0),
            "{err}"
        );
    }

    #[test]
    fn stride_enumeration_and_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let idx = all(&c);
        let w = windows_with_stride(&c, &idx, 16);
        for e in c.sequences().iter().enumerate() {
            let starts: Vec<usize> = w.iter().filter(|x| x.0 == e.0).map(|x| x.1).collect();
            let expected: Vec<usize> = (0..).map(|k| 16 * k).take_while(|s| s + WINDOW <= e.1.frames).collect();
            assert_eq!(starts, expected, "{}", e.1.id);
        }
        let b2 = c.sequences().iter().position(|e| e.id == "b02").unwrap(); // 128 frames
        assert_eq!(windows_with_stride(&c, &[b2], 16), vec![(b2, 0), (b2, 16), (b2, 32), (b2, 48), (b2, 64), (b2, 80)]);
        let short = c.sequences().iter().position(|e| e.id == "c-short").unwrap();
        assert!(matches!(WindowSampler::new(&c, &[short], 0), Err(SamplerError::NoWindows { sequences: 1 })));
        assert!(matches!(WindowSampler::new(&c, &[999], 0), Err(SamplerError::IndexOutOfRange { index: 999, .. })));
    }

    #[test]
    fn bench_helpers_report_positive_rates() {
        let tmp = tempfile::tempdir().unwrap();
        let c = corpus(&tmp.path().join("c"));
        let mut s = WindowSampler::new(&c, &all(&c), 3).unwrap();
        assert!(bench_views(&mut s, 1000) > 0.0);
        let mut batch = vec![0.0f32; 4 * WINDOW_FLOATS];
        let (fill, memcpy) = bench_fill(&mut s, &mut batch, 10);
        assert!(fill > 0.0 && memcpy > 0.0);
    }
}
