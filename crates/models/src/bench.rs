//! Engine benchmarks of the Motion Expert, on the PyTorch reference's protocol
//! (`../shared/reference/README.md`, `bench_torch.py`), so that the figures compare one to one.
//!
//! - [`bench_train`]: one step is the flow-matching loss (draw `s ~ U(0,1)` and `eps ~ N(0,1)`,
//!   build `x_sigma`, encode the text, forward, MSE), then backward, `clip_grad_norm(1.0)`, AdamW
//!   (lr 1e-4, betas 0.9/0.95, weight decay 0.02) and zeroing the gradients. Batch 64, 16 text
//!   tokens padded as the reference's `make_inputs` (sample `i` keeps `max(4, L - i % (L/2))`).
//!   Median over 20 steps after 3 warm-ups, split into fwd+loss, bwd and clip+adamw.
//! - [`bench_sample`]: one sample is 4 Euler steps at batch 1 from fresh noise. The text is
//!   encoded once per sample (its cross-attention keys and values do not change across steps).
//!   Median over 10 samples after 2 warm-ups; all 16 text tokens are real, as in the reference.
//!   With [`Precision::Bf16`] the weights are stored once in bf16 before the timing starts
//!   ([`wbwam_engine::bf16`]); everything else is computed the same way.
//!
//! Every bench runs in its own rayon pool of `threads` threads, so a caller's global pool (the
//! CLI sets one thread for its I/O benches) does not change the figure.

use serde::Serialize;
use wbwam_engine::optim::{clip_grad_norm, AdamW};
use wbwam_engine::params::ParamStore;

use crate::flow;
use crate::init::InitRng;
use crate::motion_expert::{MotionActs, MotionExpert, MotionExpertConfig, MotionInputs, MotionScratch, TextInputs};

/// Text tokens per sample in every bench (the reference's `TEXT_LEN`).
pub const TEXT_LEN: usize = 16;

/// Timings of the training bench, in ms.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBench {
    /// Preset name.
    pub config: String,
    /// Trainable scalars.
    pub params: usize,
    /// Rayon threads.
    pub threads: usize,
    /// Batch size.
    pub batch: usize,
    /// Text tokens per sample (padded).
    pub text_len: usize,
    /// Real text tokens over the batch.
    pub text_valid_tokens: usize,
    /// Untimed steps first.
    pub warmup: usize,
    /// Timed steps.
    pub steps: usize,
    /// Median ms per step.
    pub median_ms: f64,
    /// Fastest step.
    pub min_ms: f64,
    /// Median of the loss part (inputs, text, forward, MSE).
    pub fwd_loss_median_ms: f64,
    /// Median of the backward part.
    pub bwd_median_ms: f64,
    /// Median of clipping, AdamW and zeroing the gradients.
    pub clip_adamw_median_ms: f64,
    /// Loss of the first step.
    pub loss_first: f32,
    /// Loss of the last step.
    pub loss_last: f32,
    /// Every timed step, ms.
    pub samples_ms: Vec<f64>,
}

/// The number format of the weights in the sampling bench's products.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 weights and products.
    F32,
    /// bf16 weights, f32 sums and activations ([`wbwam_engine::bf16`]).
    Bf16,
}

/// Timings of the sampling bench, in ms.
#[derive(Clone, Debug, Serialize)]
pub struct SampleBench {
    /// Preset name.
    pub config: String,
    /// The weights' number format.
    pub precision: Precision,
    /// Trainable scalars.
    pub params: usize,
    /// Rayon threads.
    pub threads: usize,
    /// Batch size.
    pub batch: usize,
    /// Euler steps per sample.
    pub euler_steps: usize,
    /// Untimed samples first.
    pub warmup: usize,
    /// Timed samples.
    pub samples: usize,
    /// Median ms per sample.
    pub median_ms: f64,
    /// Fastest sample.
    pub min_ms: f64,
    /// Median divided by the Euler steps.
    pub ms_per_forward_median: f64,
    /// Every timed sample, ms.
    pub samples_ms: Vec<f64>,
}

impl TrainBench {
    /// One line for people, in the shape of `bench_torch.py`'s `# ` lines.
    pub fn summary(&self) -> String {
        format!(
            "train {:<16} threads={} median {:8.1} min {:8.1} ms/step  [fwd+loss {:.1}, bwd {:.1}, clip+adamw {:.1}]  params {}  loss {:.4} -> {:.4}",
            self.config,
            self.threads,
            self.median_ms,
            self.min_ms,
            self.fwd_loss_median_ms,
            self.bwd_median_ms,
            self.clip_adamw_median_ms,
            self.params,
            self.loss_first,
            self.loss_last
        )
    }
}

impl SampleBench {
    /// One line for people, in the shape of `bench_torch.py`'s `# ` lines.
    pub fn summary(&self) -> String {
        format!(
            "sample {:<15} threads={} median {:8.1} min {:8.1} ms/{}-step sample  ({:.1} ms/forward)  params {}  {}",
            self.config, self.threads, self.median_ms, self.min_ms, self.euler_steps, self.ms_per_forward_median,
            self.params,
            match self.precision {
                Precision::F32 => "f32",
                Precision::Bf16 => "bf16 weights",
            }
        )
    }
}

/// Median of a non-empty list.
fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn ms_since(t: std::time::Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Random inputs as the reference's `make_inputs`: history `(B, 16, 63)`, future `(B, 32, 63)`,
/// text `(B, L, text_dim)` from N(0,1), and the mask `(B, L)`. With `pad`, sample `i` keeps
/// `max(4, L - i % (L/2))` tokens.
fn make_inputs(c: &MotionExpertConfig, batch: usize, text_len: usize, pad: bool, rng: &mut InitRng) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>) {
    let mut hist = vec![0.0; batch * c.history * c.motion_dim];
    let mut fut = vec![0.0; batch * c.future * c.motion_dim];
    let mut text = vec![0.0; batch * text_len * c.text_dim];
    rng.normal(&mut hist, 1.0);
    rng.normal(&mut fut, 1.0);
    rng.normal(&mut text, 1.0);
    let mask = (0..batch)
        .flat_map(|i| {
            let keep = if pad { (text_len - i % (text_len / 2).max(1)).max(4) } else { text_len };
            (0..text_len).map(move |j| j < keep)
        })
        .collect();
    (hist, fut, text, mask)
}

/// A model of preset `name` with its parameters initialized (seed 0).
fn build(name: &str) -> Result<(MotionExpert, ParamStore), crate::ModelsError> {
    let config = MotionExpertConfig::named(name)?;
    let mut store = ParamStore::new();
    let model = MotionExpert::new(config, &mut store);
    model.init(&mut store, 0);
    Ok((model, store))
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool of a few threads")
}

/// The training-step bench of preset `name` (see the module docs); `warmup` and `steps` are
/// 3 and 20 in the protocol.
pub fn bench_train(name: &str, threads: usize, batch: usize, warmup: usize, steps: usize) -> Result<TrainBench, crate::ModelsError> {
    let (model, mut store) = build(name)?;
    pool(threads).install(|| {
        let c = model.config.clone();
        let mut rng = InitRng::new(0);
        let (hist, fut, text, mask) = make_inputs(&c, batch, TEXT_LEN, true, &mut rng);
        let mut opt = AdamW::new(store.len(), 0.9, 0.95, 0.02);
        let (mut acts, mut scratch) = (MotionActs::default(), MotionScratch::default());
        let per = c.future * c.motion_dim;
        let (mut sigma, mut eps) = (vec![0.0f32; batch], vec![0.0f32; batch * per]);
        let (mut x_sigma, mut target, mut d_vel) = (vec![0.0; batch * per], vec![0.0; batch * per], vec![0.0; batch * per]);
        store.zero_grad();
        let (mut tot, mut fwd, mut bwd, mut upd, mut losses) = (vec![], vec![], vec![], vec![], vec![]);
        for it in 0..warmup + steps {
            let t0 = std::time::Instant::now();
            // sigma ~ U(0, 1) per sample, eps ~ N(0, 1).
            rng.uniform(&mut sigma, 0.5);
            sigma.iter_mut().for_each(|v| *v += 0.5);
            rng.normal(&mut eps, 1.0);
            for (b, &sb) in sigma.iter().enumerate() {
                let r = b * per..(b + 1) * per;
                flow::interpolate(&fut[r.clone()], &eps[r.clone()], sb, &mut x_sigma[r.clone()]);
                flow::target(&fut[r.clone()], &eps[r.clone()], &mut target[r]);
            }
            model.encode_text(store.values(), &TextInputs { tokens: &text, mask: &mask, len: TEXT_LEN }, batch, &mut acts);
            model.forward(store.values(), &MotionInputs { batch, history: &hist, noisy_future: &x_sigma, sigma: &sigma }, &mut acts);
            let loss = flow::mse_with_grad(acts.velocity(), &target, &mut d_vel);
            let t1 = std::time::Instant::now();
            let (p, mut g) = store.split();
            model.backward(p, &mut g, &acts, &d_vel, &mut scratch);
            let t2 = std::time::Instant::now();
            clip_grad_norm(&mut store.grad, 1.0);
            opt.update(&mut store.data, &store.grad, 1e-4);
            store.zero_grad();
            losses.push(loss);
            if it >= warmup {
                tot.push(ms_since(t0));
                fwd.push((t1 - t0).as_secs_f64() * 1e3);
                bwd.push((t2 - t1).as_secs_f64() * 1e3);
                upd.push(ms_since(t2));
            }
        }
        Ok(TrainBench {
            config: name.to_string(),
            params: store.len(),
            threads,
            batch,
            text_len: TEXT_LEN,
            text_valid_tokens: mask.iter().filter(|&&m| m).count(),
            warmup,
            steps,
            median_ms: median(&tot),
            min_ms: tot.iter().copied().fold(f64::INFINITY, f64::min),
            fwd_loss_median_ms: median(&fwd),
            bwd_median_ms: median(&bwd),
            clip_adamw_median_ms: median(&upd),
            loss_first: losses[0],
            loss_last: *losses.last().expect("at least one step"),
            samples_ms: tot,
        })
    })
}

/// The sampling bench of preset `name` (see the module docs); the protocol is batch 1,
/// 4 Euler steps, 2 warm-ups and 10 samples.
pub fn bench_sample(name: &str, precision: Precision, threads: usize, batch: usize, euler_steps: usize, warmup: usize, samples: usize) -> Result<SampleBench, crate::ModelsError> {
    let (model, mut store) = build(name)?;
    if precision == Precision::Bf16 {
        store.store_bf16()?;
    }
    pool(threads).install(|| {
        let c = model.config.clone();
        let mut rng = InitRng::new(0);
        let (hist, _, text, mask) = make_inputs(&c, batch, TEXT_LEN, false, &mut rng);
        let mut acts = MotionActs::default();
        let mut x = vec![0.0f32; batch * c.future * c.motion_dim];
        let sigma = vec![0.0f32; batch];
        let mut times = vec![];
        for it in 0..warmup + samples {
            let t0 = std::time::Instant::now();
            rng.normal(&mut x, 1.0);
            model.encode_text(store.values(), &TextInputs { tokens: &text, mask: &mask, len: TEXT_LEN }, batch, &mut acts);
            let mut sigma = sigma.clone();
            flow::sample_euler(&mut x, euler_steps, |x_sigma, sigma_i, v| {
                sigma.fill(sigma_i);
                model.forward(store.values(), &MotionInputs { batch, history: &hist, noisy_future: x_sigma, sigma: &sigma }, &mut acts);
                v.copy_from_slice(acts.velocity());
            });
            if it >= warmup {
                times.push(ms_since(t0));
            }
        }
        assert!(x.iter().all(|v| v.is_finite()), "the sample is finite");
        let med = median(&times);
        Ok(SampleBench {
            config: name.to_string(),
            precision,
            params: store.len(),
            threads,
            batch,
            euler_steps,
            warmup,
            samples,
            median_ms: med,
            min_ms: times.iter().copied().fold(f64::INFINITY, f64::min),
            ms_per_forward_median: med / euler_steps as f64,
            samples_ms: times,
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padding_follows_make_inputs() {
        let c = MotionExpertConfig::preset("tiny").unwrap();
        let (_, _, _, mask) = make_inputs(&c, 10, 16, true, &mut InitRng::new(0));
        let lens: Vec<usize> = mask.chunks(16).map(|m| m.iter().filter(|&&v| v).count()).collect();
        assert_eq!(lens, vec![16, 15, 14, 13, 12, 11, 10, 9, 16, 15]);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn tiny_benches_run() {
        let t = bench_train("tiny", 2, 4, 1, 3).unwrap();
        assert_eq!(t.samples_ms.len(), 3);
        assert!(t.loss_first.is_finite() && t.loss_last.is_finite());
        let s = bench_sample("tiny", Precision::F32, 2, 1, 4, 1, 2).unwrap();
        assert_eq!(s.samples_ms.len(), 2);
        assert!(bench_train("nope", 1, 1, 0, 1).is_err());
    }

    #[test]
    fn bf16_sampling_follows_f32_or_is_refused() {
        match wbwam_engine::bf16::available() {
            Err(e) => {
                eprintln!("bf16 not checked: {e}");
                assert!(matches!(bench_sample("tiny", Precision::Bf16, 1, 1, 4, 0, 1), Err(crate::ModelsError::Bf16(_))));
            }
            Ok(()) => {
                // `small` (D 256, 6 blocks) within the 1e-2 the bench holds `reference-infer`
                // and `paper` to, on a model a test can afford; bf16 must change something.
                let a = bf16_agreement("small", 2, 4).unwrap();
                assert_eq!(a.velocity_rel_l2.len(), 4);
                assert!(a.max_velocity_rel_l2() < 1e-2 && a.max_velocity_rel_l2() > 0.0, "{}", a.summary());
            }
        }
    }
}

/// The reference protocol's four figures (`wbwam bench --only engine`): train ms/step of `small`
/// and of the reference TRAIN config (batch 64, 3 warm-ups, 20 steps), 4-step sampling of
/// `reference-infer` and `paper` (batch 1, 2 warm-ups, 10 samples), on `threads` threads; and
/// where the CPU runs bf16, the two samplings again with bf16 weights, with their agreement.
#[derive(Clone, Debug, Serialize)]
pub struct EngineBench {
    /// `small`, one training step.
    pub train_small: TrainBench,
    /// `reference-train`, one training step.
    pub train_reference: TrainBench,
    /// `reference-infer`, one 4-step sample.
    pub infer: SampleBench,
    /// `paper`, one 4-step sample.
    pub paper: SampleBench,
    /// The bf16 rows, or why they were not run.
    pub bf16: Result<Bf16Rows, String>,
}

/// The bf16 half of [`EngineBench`].
#[derive(Clone, Debug, Serialize)]
pub struct Bf16Rows {
    /// `reference-infer` with bf16 weights.
    pub infer: SampleBench,
    /// `paper` with bf16 weights.
    pub paper: SampleBench,
    /// `reference-infer`'s bf16 sample against f32's.
    pub infer_agreement: Bf16Agreement,
    /// `paper`'s.
    pub paper_agreement: Bf16Agreement,
}

impl EngineBench {
    /// Runs the benches (minutes on a 2-core machine), passing each figure's summary line to
    /// `report` as it is measured.
    pub fn run(threads: usize, report: &mut dyn FnMut(String)) -> Result<EngineBench, crate::ModelsError> {
        let mut train = |name| bench_train(name, threads, 64, 3, 20).inspect(|b| report(b.summary()));
        let (train_small, train_reference) = (train("small")?, train("reference-train")?);
        let mut sample = |name, precision| bench_sample(name, precision, threads, 1, 4, 2, 10).inspect(|b| report(b.summary()));
        let (infer, paper) = (sample("reference-infer", Precision::F32)?, sample("paper", Precision::F32)?);
        let bf16 = match wbwam_engine::bf16::available() {
            Err(e) => Err(e.to_string()),
            Ok(()) => {
                let (infer, paper) = (sample("reference-infer", Precision::Bf16)?, sample("paper", Precision::Bf16)?);
                let mut agree = |name| bf16_agreement(name, threads, 4).inspect(|a| report(a.summary()));
                Ok(Bf16Rows { infer, paper, infer_agreement: agree("reference-infer")?, paper_agreement: agree("paper")? })
            }
        };
        if let Err(why) = &bf16 {
            report(format!("bf16 rows not run: {why}"));
        }
        Ok(EngineBench { train_small, train_reference, infer, paper, bf16 })
    }
}

/// How far bf16 weights move one sample: the same weights, history, text and noise sampled in
/// f32 and in bf16 (each along its own trajectory), compared by `|bf16 - f32| / |f32|` (L2).
#[derive(Clone, Debug, Serialize)]
pub struct Bf16Agreement {
    /// Preset name.
    pub config: String,
    /// The velocity of each Euler step.
    pub velocity_rel_l2: Vec<f64>,
    /// The sampled future.
    pub sample_rel_l2: f64,
}

impl Bf16Agreement {
    /// The largest velocity error over the steps.
    pub fn max_velocity_rel_l2(&self) -> f64 {
        self.velocity_rel_l2.iter().copied().fold(0.0, f64::max)
    }

    /// One line for people.
    pub fn summary(&self) -> String {
        let steps: Vec<String> = self.velocity_rel_l2.iter().map(|e| format!("{e:.2e}")).collect();
        format!("bf16 vs f32 {:<15} velocity rel. L2 per step [{}], sample {:.2e}", self.config, steps.join(", "), self.sample_rel_l2)
    }
}

/// The L2 norm of `a - b` relative to `b`'s.
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let (e, n) = a.iter().zip(b).fold((0.0f64, 0.0f64), |(e, n), (&x, &y)| (e + (x as f64 - y as f64).powi(2), n + (y as f64).powi(2)));
    (e / n.max(f64::MIN_POSITIVE)).sqrt()
}

/// [`Bf16Agreement`] of preset `name` (seed-0 weights, batch 1, `euler_steps` Euler steps).
pub fn bf16_agreement(name: &str, threads: usize, euler_steps: usize) -> Result<Bf16Agreement, crate::ModelsError> {
    let (model, mut store) = build(name)?;
    pool(threads).install(|| {
        let c = model.config.clone();
        let mut rng = InitRng::new(0);
        let (hist, _, text, mask) = make_inputs(&c, 1, TEXT_LEN, false, &mut rng);
        let mut noise = vec![0.0f32; c.future * c.motion_dim];
        rng.normal(&mut noise, 1.0);
        let run = |store: &ParamStore| {
            let mut acts = MotionActs::default();
            let (mut x, mut velocities) = (noise.clone(), vec![]);
            model.encode_text(store.values(), &TextInputs { tokens: &text, mask: &mask, len: TEXT_LEN }, 1, &mut acts);
            flow::sample_euler(&mut x, euler_steps, |x_sigma, sigma, v| {
                model.forward(store.values(), &MotionInputs { batch: 1, history: &hist, noisy_future: x_sigma, sigma: &[sigma] }, &mut acts);
                v.copy_from_slice(acts.velocity());
                velocities.push(v.to_vec());
            });
            (x, velocities)
        };
        let (x32, v32) = run(&store);
        store.store_bf16()?;
        let (x16, v16) = run(&store);
        Ok(Bf16Agreement { config: name.to_string(), velocity_rel_l2: v16.iter().zip(&v32).map(|(a, b)| rel_l2(a, b)).collect(), sample_rel_l2: rel_l2(&x16, &x32) })
    })
}

