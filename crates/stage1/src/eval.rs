//! Evaluation on the held-out split: MPJRE (geodesic degrees) of the sampled future against the
//! truth at H16 (first 16 future frames) and H32 (all 32), for the model and two baselines:
//! Static (repeat the last history frame) and constant velocity (repeat the last frame-to-frame
//! rotation of each joint on SO(3)). The relative reduction versus Static is the paper's Table A4.

use serde::Serialize;
use wbwam_corpus::sampler::{windows_with_stride, FUTURE, HISTORY, WINDOW};
use wbwam_corpus::split::Split;
use wbwam_corpus::store::Corpus;
use wbwam_engine::params::ParamStore;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionActs, MotionExpert, MotionInputs, TextInputs};
use wbwam_motion::motion::aa_quat;
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::mpjre_degrees;

use crate::batch::{MotionBatch, Normalizer, TextTable};

/// Frames of the short horizon.
pub const H16: usize = 16;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Euler step counts to sample with (the first is the headline; deployment uses 4).
    pub steps: Vec<usize>,
    /// Window stride in frames (16 = the history length).
    pub stride: usize,
    /// Windows per forward batch.
    pub batch: usize,
    /// Score at most this many windows (evenly spread), or all.
    pub max_windows: Option<usize>,
    /// Seed of the sampling noise (window `i` always gets the same noise).
    pub seed: u64,
    /// Standard deviations of the starting noise at s = 1 to score, each a row per step count
    /// (1 = a true sample of the flow; 0 = the deterministic path from the noise's mean).
    pub noise_scales: Vec<f32>,
    /// Sample with bf16 weights ([`wbwam_engine::bf16`]); refused where the CPU lacks it.
    pub bf16: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { steps: vec![4, 10], stride: 16, batch: 64, max_windows: None, seed: 0, noise_scales: vec![1.0, 0.0], bf16: false }
    }
}

/// MPJRE of one method.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MethodRow {
    /// Method name.
    pub method: String,
    /// MPJRE over the first 16 future frames (degrees).
    pub h16: f64,
    /// MPJRE over all 32 future frames (degrees).
    pub h32: f64,
    /// Reduction versus Static at H16 (percent; positive is better).
    pub reduction_h16: f64,
    /// Reduction versus Static at H32 (percent).
    pub reduction_h32: f64,
}

/// The evaluation table.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Held-out sequences with at least one window.
    pub sequences: usize,
    /// Windows scored.
    pub windows: usize,
    /// Window stride.
    pub stride: usize,
    /// Rows: Static, constant velocity, then the model per step count.
    pub rows: Vec<MethodRow>,
    /// The same rows per corpus source, reductions against that source's Static.
    pub by_source: Vec<SourceRows>,
}

/// The evaluation rows of the windows of one corpus source.
#[derive(Clone, Debug, Serialize)]
pub struct SourceRows {
    /// Source name (as in `corpus stats`).
    pub source: String,
    /// Windows of this source scored.
    pub windows: usize,
    /// Rows in the order of [`EvalReport::rows`].
    pub rows: Vec<MethodRow>,
}

impl EvalReport {
    /// The row of a method.
    pub fn row(&self, method: &str) -> Option<&MethodRow> {
        self.rows.iter().find(|r| r.method == method)
    }

    /// The headline pair: the model's first row (its first step count) and Static.
    pub fn headline(&self) -> Option<(&MethodRow, &MethodRow)> {
        Some((self.rows.iter().find(|r| r.method.starts_with("Motion Expert"))?, self.row("Static")?))
    }

    /// A Markdown table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "held-out: {} windows (stride {}) from {} sequences\n\n| method | MPJRE H16 (deg) | MPJRE H32 (deg) | vs Static H16 | vs Static H32 |\n|---|---|---|---|---|\n",
            self.windows, self.stride, self.sequences
        );
        for r in &self.rows {
            s += &format!("| {} | {:.2} | {:.2} | {:+.1} % | {:+.1} % |\n", r.method, r.h16, r.h32, r.reduction_h16, r.reduction_h32);
        }
        if self.by_source.len() > 1 {
            s += "\nper source, MPJRE H16 / H32 (deg) and H32 vs that source's Static:\n\n| method |";
            for src in &self.by_source {
                s += &format!(" {} ({} windows) |", src.source, src.windows);
            }
            s += &format!("\n|---|{}\n", "---|".repeat(self.by_source.len()));
            for (k, r) in self.rows.iter().enumerate() {
                s += &format!("| {} |", r.method);
                for src in &self.by_source {
                    let x = &src.rows[k];
                    s += &format!(" {:.2} / {:.2} ({:+.1} %) |", x.h16, x.h32, x.reduction_h32);
                }
                s += "\n";
            }
        }
        s
    }
}

/// Static: every future frame repeats the last history frame. Output `(32, 63)`.
pub fn static_future(history: &[f32]) -> Vec<f32> {
    let last = &history[(HISTORY - 1) * POSE_DIM..HISTORY * POSE_DIM];
    last.repeat(FUTURE)
}

/// Constant velocity on SO(3): per joint, `delta = q_{-2}^-1 q_{-1}` (the last frame-to-frame
/// rotation in the joint's own frame) and `q_{k+1} = q_k delta`. Output `(32, 63)`.
pub fn constant_velocity_future(history: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; FUTURE * POSE_DIM];
    for j in 0..POSE_DIM / 3 {
        let prev = aa_quat(&history[(HISTORY - 2) * POSE_DIM + 3 * j..]);
        let last = aa_quat(&history[(HISTORY - 1) * POSE_DIM + 3 * j..]);
        let delta = prev.conj() * last;
        let mut q = last;
        for t in 0..FUTURE {
            q = q * delta;
            let aa = q.to_axis_angle();
            for c in 0..3 {
                out[t * POSE_DIM + 3 * j + c] = aa[c] as f32;
            }
        }
    }
    out
}

fn reduction(base: f64, x: f64) -> f64 {
    if base > 0.0 {
        100.0 * (base - x) / base
    } else {
        0.0
    }
}

/// Held-out windows `(sequence, start)` at `stride`, thinned evenly to `max` if given.
pub fn heldout_windows(corpus: &Corpus, stride: usize, max: Option<usize>) -> Vec<(usize, usize)> {
    let idx = corpus.split_indices(Split::Heldout);
    let all = windows_with_stride(corpus, &idx, stride);
    match max {
        Some(m) if m < all.len() => (0..m).map(|i| all[i * all.len() / m]).collect(),
        _ => all,
    }
}

/// Samples the future of windows with the model; returns de-normalized `(n, 32, 63)`.
#[allow(clippy::too_many_arguments)]
pub fn sample_windows(
    model: &MotionExpert,
    store: &ParamStore,
    corpus: &Corpus,
    text: &TextTable,
    norm: &Normalizer,
    windows: &[(usize, usize)],
    steps: usize,
    noise_scale: f32,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize),
) -> Vec<f32> {
    let (batch, seed) = (opts.batch, opts.seed);
    let per = FUTURE * POSE_DIM;
    let mut out = vec![0.0f32; windows.len() * per];
    let mut acts = MotionActs::default();
    for (c, chunk) in windows.chunks(batch).enumerate() {
        let b = chunk.len();
        let mut mb = MotionBatch::new(b);
        let mut tb = text.batch(b);
        for (i, &(seq, start)) in chunk.iter().enumerate() {
            mb.set(i, &corpus.poses(seq)[start * POSE_DIM..(start + WINDOW) * POSE_DIM], norm);
            text.fill(seq, None, false, i, &mut tb);
        }
        let mut x = vec![0.0f32; b * per];
        for (i, xi) in x.chunks_exact_mut(per).enumerate() {
            // Noise seeded by the window's position: independent of the batching.
            InitRng::new(seed ^ ((c * batch + i) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).normal(xi, noise_scale);
        }
        model.encode_text(store.values(), &TextInputs { tokens: &tb.tokens, mask: &tb.mask, len: tb.len }, b, &mut acts);
        flow::sample_euler(&mut x, steps, |x_sigma, sigma_i, v| {
            let sigma = vec![sigma_i; b];
            model.forward(store.values(), &MotionInputs { batch: b, history: &mb.history, noisy_future: x_sigma, sigma: &sigma }, &mut acts);
            v.copy_from_slice(acts.velocity());
        });
        for (i, &(seq, start)) in chunk.iter().enumerate() {
            let last = &corpus.poses(seq)[(start + HISTORY - 1) * POSE_DIM..(start + HISTORY) * POSE_DIM];
            norm.denormalize_future(last, &mut x[i * per..(i + 1) * per]);
        }
        out[c * batch * per..(c * batch + b) * per].copy_from_slice(&x);
        progress(b);
    }
    out
}

/// The full evaluation: baselines and the model at each step count.
pub fn evaluate(
    model: &MotionExpert,
    store: &ParamStore,
    corpus: &Corpus,
    text: &TextTable,
    norm: &Normalizer,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize),
) -> EvalReport {
    let windows = heldout_windows(corpus, opts.stride, opts.max_windows);
    let mut seqs: Vec<usize> = windows.iter().map(|w| w.0).collect();
    seqs.dedup();
    let truth: Vec<&[f32]> = windows.iter().map(|&(s, st)| &corpus.poses(s)[st * POSE_DIM..(st + WINDOW) * POSE_DIM]).collect();
    // Per window (H16, H32) of each method, Static first.
    let score = |pred_of: &dyn Fn(usize) -> Vec<f32>| -> Vec<(f64, f64)> {
        truth
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let pred = pred_of(i);
                let fut = &t[HISTORY * POSE_DIM..];
                (mpjre_degrees(&pred[..H16 * POSE_DIM], &fut[..H16 * POSE_DIM]), mpjre_degrees(&pred, fut))
            })
            .collect()
    };
    let mut methods: Vec<(String, Vec<(f64, f64)>)> = vec![
        ("Static".into(), score(&|i| static_future(&truth[i][..HISTORY * POSE_DIM]))),
        ("Constant velocity".into(), score(&|i| constant_velocity_future(&truth[i][..HISTORY * POSE_DIM]))),
    ];
    for &noise_scale in &opts.noise_scales {
        for &steps in &opts.steps {
            let pred = sample_windows(model, store, corpus, text, norm, &windows, steps, noise_scale, opts, progress);
            let per = FUTURE * POSE_DIM;
            let noise = if noise_scale == 1.0 { String::new() } else { format!(", noise x{noise_scale}") };
            methods.push((format!("Motion Expert ({steps} steps{noise})"), score(&|i| pred[i * per..(i + 1) * per].to_vec())));
        }
    }
    // Rows over the windows `keep` selects, reductions against Static over the same windows.
    let rows_of = |keep: &dyn Fn(usize) -> bool| -> Vec<MethodRow> {
        let mean = |v: &[(f64, f64)]| {
            let picked: Vec<(f64, f64)> = v.iter().enumerate().filter(|(i, _)| keep(*i)).map(|(_, x)| *x).collect();
            let n = picked.len().max(1) as f64;
            (picked.iter().map(|x| x.0).sum::<f64>() / n, picked.iter().map(|x| x.1).sum::<f64>() / n)
        };
        let (s16, s32) = mean(&methods[0].1);
        methods
            .iter()
            .map(|(method, v)| {
                let (h16, h32) = mean(v);
                MethodRow { method: method.clone(), h16, h32, reduction_h16: reduction(s16, h16), reduction_h32: reduction(s32, h32) }
            })
            .collect()
    };
    let rows = rows_of(&|_| true);
    let source_of = |i: usize| corpus.sequences()[windows[i].0].source.as_str();
    let mut sources: Vec<&str> = (0..windows.len()).map(source_of).collect();
    sources.sort_unstable();
    sources.dedup();
    let by_source = sources
        .iter()
        .map(|&src| SourceRows {
            source: src.to_string(),
            windows: (0..windows.len()).filter(|&i| source_of(i) == src).count(),
            rows: rows_of(&|i| source_of(i) == src),
        })
        .collect();
    EvalReport { sequences: seqs.len(), windows: windows.len(), stride: opts.stride, rows, by_source }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baselines_are_exact_on_their_own_kind_of_motion() {
        // Joint 4 turns at a constant 2 degrees per frame about a fixed axis: constant velocity
        // predicts it exactly, Static falls behind by 2 degrees per future frame.
        let axis = [0.6f32, 0.0, 0.8];
        let mut window = vec![0.0f32; WINDOW * POSE_DIM];
        for t in 0..WINDOW {
            let ang = (t as f32 * 2.0).to_radians();
            for c in 0..3 {
                window[t * POSE_DIM + 12 + c] = axis[c] * ang;
            }
        }
        let (hist, fut) = window.split_at(HISTORY * POSE_DIM);
        let cv = constant_velocity_future(hist);
        assert!(mpjre_degrees(&cv, fut) < 1e-3);
        let st = static_future(hist);
        // Mean over 32 frames of 2k degrees (k = 1..32) on 1 of 21 joints.
        let want = (1..=32).map(|k| 2.0 * k as f64).sum::<f64>() / 32.0 / 21.0;
        assert!((mpjre_degrees(&st, fut) - want).abs() < 1e-2);
    }
}

/// A checkpoint's evaluation: the table, the step it was taken at and the corpus it ran on.
pub struct CheckpointEval {
    /// The MPJRE table.
    pub report: EvalReport,
    /// Optimizer steps of the checkpoint.
    pub step: u64,
    /// The corpus evaluated on.
    pub corpus: std::path::PathBuf,
}

/// Evaluates the checkpoint in `dir` on `corpus` (default: the one it was trained on);
/// `progress(total, done)` follows the samples drawn.
pub fn evaluate_checkpoint(dir: &std::path::Path, corpus: Option<&std::path::Path>, opts: &EvalOptions, progress: &mut dyn FnMut(usize, usize)) -> crate::Result<CheckpointEval> {
    let mut ck = crate::checkpoint::load(dir)?;
    if opts.bf16 {
        ck.store.store_bf16()?;
    }
    let corpus_dir = corpus.map(std::path::Path::to_path_buf).unwrap_or_else(|| ck.state.corpus.clone());
    let c = Corpus::open(&corpus_dir)?;
    let text = TextTable::open(&c, &ck.state.encoder, false)?;
    let total = heldout_windows(&c, opts.stride, opts.max_windows).len() * opts.steps.len() * opts.noise_scales.len();
    let mut done = 0;
    let report = evaluate(&ck.model, &ck.store, &c, &text, &ck.normalizer, opts, &mut |n| {
        done += n;
        progress(total, done);
    });
    Ok(CheckpointEval { report, step: ck.state.step, corpus: corpus_dir })
}
