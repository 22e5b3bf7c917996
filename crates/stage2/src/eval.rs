//! Offline metrics on held-out samples: every stream sampled jointly from N(0, 1) in Euler steps
//! on its shifted grid (V0 clean, as at deployment; motion and action never see V1:H, so they
//! equal the deployment path), then compared with the demonstration:
//!
//! - actions: mean |error| per group of the 34-D table (in the table's units), grip and mode
//!   accuracy (the prediction snapped to the nearest value the demonstrations use);
//! - motion: geodesic MPJRE (degrees) at H16 and H32 against Static (the last history frame held),
//!   absent for a model without a motion stream (Static is the data's and stays);
//! - video: PSNR (dB) of the decoded predicted latents against the decoded true latents.
//!
//! Padded steps past an episode's end are left out of every figure.

use std::collections::BTreeMap;

use serde::Serialize;
use wbwam_engine::params::ParamStore;
use wbwam_models::action_expert::ActionInputs;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::MotionInputs;
use wbwam_models::wam::{WamActs, WamInputs, WorldActionModel};
use wbwam_motion::mpjre_degrees;
use wbwam_stage1::batch::Normalizer;
use wbwam_video::codec::{PcaCodec, VideoCodec};

use crate::batch::{Batch, FUTURE, STEPS};
use crate::data::{Demos, FUTURE_LATENTS};

/// The offline figures of a set of held-out samples.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OfflineMetrics {
    /// Samples scored.
    pub samples: usize,
    /// Mean |error| per action group (arms, grip, posture, locomotion, mode, head).
    pub action_error: BTreeMap<String, f64>,
    /// Grip commands matching the demonstration's (snapped to its values), fraction.
    pub grip_accuracy: f64,
    /// Mode commands matching, fraction.
    pub mode_accuracy: f64,
    /// Motion MPJRE (degrees) over the first 16 future frames; absent without a motion stream.
    pub mpjre_h16: Option<f64>,
    /// Over all 32.
    pub mpjre_h32: Option<f64>,
    /// Static's MPJRE at H16 (the last history frame held).
    pub static_h16: f64,
    /// Static's at H32.
    pub static_h32: f64,
    /// PSNR (dB) of the decoded predicted future latents against the decoded true ones.
    pub latent_psnr_db: f64,
}

impl OfflineMetrics {
    /// The figures in one line.
    pub fn summary(&self) -> String {
        let groups: Vec<String> = self.action_error.iter().map(|(g, e)| format!("{g} {e:.3}")).collect();
        let motion = match (self.mpjre_h16, self.mpjre_h32) {
            (Some(h16), Some(h32)) => format!("H16 {h16:.2} / H32 {h32:.2} deg"),
            _ => "absent (no motion stream)".to_string(),
        };
        format!(
            "action |err| {}; grip {:.1} %, mode {:.1} %; motion MPJRE {motion} (Static {:.2} / {:.2} deg); latent PSNR {:.2} dB; {} samples",
            groups.join(", "),
            100.0 * self.grip_accuracy,
            100.0 * self.mode_accuracy,
            self.static_h16,
            self.static_h32,
            self.latent_psnr_db,
            self.samples
        )
    }
}

/// The group of an action name of the G1 suite's table.
pub fn action_group(name: &str) -> &'static str {
    match name {
        "mode" => "mode",
        n if n.starts_with("grip") => "grip",
        n if n.starts_with("head") => "head",
        n if n.starts_with("root_") || n.starts_with("step_") => "locomotion",
        n if n.starts_with("pelvis") || n.starts_with("stance") || n.starts_with("waist") => "posture",
        _ => "arms",
    }
}

/// The value of `values` nearest `x`.
fn snap(x: f32, values: &[f32]) -> f32 {
    values.iter().copied().min_by(|a, b| (a - x).abs().total_cmp(&(b - x).abs())).unwrap_or(x)
}

/// Everything the sampler reads besides the samples.
pub struct EvalModel<'a> {
    /// The joint model.
    pub model: &'a WorldActionModel,
    /// Its parameters.
    pub store: &'a ParamStore,
    /// The motion normalizer.
    pub normalizer: &'a Normalizer,
    /// The video codec (its decoder).
    pub codec: &'a PcaCodec,
    /// Shifts `[video, motion, action]` of the Euler grids.
    pub shifts: [f32; 3],
    /// Euler steps.
    pub steps: usize,
}

/// Samples every stream of `chunk` jointly (V0 clean) from noise seeded by `seed`: the batch (its
/// clean values and masks) and the sampled video `(B, C, 8, h, w)`, motion (its starting noise
/// without a motion stream) and action.
fn sample_streams(m: &EvalModel<'_>, demos: &Demos, chunk: &[(usize, usize)], seed: u64, acts: &mut WamActs) -> (Batch, Vec<f32>, Vec<f32>, Vec<f32>) {
    let b = chunk.len();
    let mut rng = InitRng::new(0xE7A1_5000 + seed);
    let x = Batch::build(demos, m.normalizer, chunk, m.shifts, &mut rng);
    let (mut v, mut mo, mut a) = (vec![0.0f32; x.video.clean.len()], vec![0.0f32; x.motion.clean.len()], vec![0.0f32; x.action.clean.len()]);
    rng.normal(&mut v, 1.0);
    rng.normal(&mut mo, 1.0);
    rng.normal(&mut a, 1.0);
    let p = m.store.values();
    m.model.encode_text(p, &x.text_inputs(), Some(&x.state), b, acts);
    let grids: Vec<Vec<f32>> = m.shifts.iter().map(|&s| flow::shifted_euler_grid(m.steps, s)).collect();
    for i in 0..m.steps {
        let (sv, sm, sa) = (vec![grids[0][i]; b], vec![grids[1][i]; b], vec![grids[2][i]; b]);
        let inputs = WamInputs {
            batch: b,
            current: &x.current,
            future: &v,
            sigma_video: &sv,
            motion: Some(MotionInputs { batch: b, history: &x.history, noisy_future: &mo, sigma: &sm }),
            action: ActionInputs { batch: b, noisy_actions: &a, sigma: &sa },
        };
        m.model.forward(p, &inputs, acts);
        let d = |k: usize| grids[k][i + 1] - grids[k][i];
        v.iter_mut().zip(&acts.video_future.out).for_each(|(x, dv)| *x += d(0) * dv);
        mo.iter_mut().zip(acts.motion.velocity()).for_each(|(x, dv)| *x += d(1) * dv);
        a.iter_mut().zip(acts.action.velocity()).for_each(|(x, dv)| *x += d(2) * dv);
    }
    (x, v, mo, a)
}

/// Latent `g` of sample `s` of `(B, C, 8, h, w)` as `(C, h, w)`.
fn future_latent(src: &[f32], s: usize, g: usize, channels: usize, cell: usize) -> Vec<f32> {
    (0..channels).flat_map(|c| src[((s * channels + c) * FUTURE_LATENTS + g) * cell..][..cell].to_vec()).collect()
}

/// One sample's future, predicted and real, as frames: for each of the 8 future latents the first
/// frame of its decoded group, predicted (row 1) and the codec's reconstruction of the real frames
/// (row 2), `(frame, label)` at the codec's size.
pub fn future_frames(m: &EvalModel<'_>, demos: &Demos, sample: (usize, usize)) -> Vec<(Vec<u8>, String)> {
    let (channels, cell) = (48, demos.latent_len / 48);
    let (x, v, _, _) = sample_streams(m, demos, &[sample], 0, &mut WamActs::default());
    let mut rows = (vec![], vec![]);
    for g in 0..FUTURE_LATENTS {
        let frame = |z: &[f32]| m.codec.decode_group(&future_latent(z, 0, g, channels, cell)).map(|f| f[0].clone()).unwrap_or_default();
        let t = sample.1 + 1 + 4 * g;
        rows.0.push((frame(&v), format!("predicted t+{}", t - sample.1)));
        rows.1.push((frame(&x.video.clean), format!("real t+{}", t - sample.1)));
    }
    rows.0.into_iter().chain(rows.1).collect()
}

/// Samples every stream for `samples` (in batches of `batch`) and scores them.
pub fn offline_metrics(m: &EvalModel<'_>, demos: &Demos, samples: &[(usize, usize)], batch: usize) -> OfflineMetrics {
    let names = &demos.action_names;
    // The values the discrete commands take in the demonstrations (raw units).
    let discrete = |name: &str| -> Vec<f32> {
        let j = names.iter().position(|n| n == name).unwrap_or(0);
        let mut v: Vec<f32> = demos.episodes.iter().flat_map(|e| e.actions.chunks_exact(34).map(move |a| a[j] * demos.action_std[j] + demos.action_mean[j])).map(|x| (x * 1e3).round() / 1e3).collect();
        v.sort_by(f32::total_cmp);
        v.dedup();
        v
    };
    let (grip_values, mode_values) = (discrete("grip_left"), discrete("mode"));
    let mut err_sum: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    let (mut grip, mut mode) = ((0usize, 0usize), (0usize, 0usize));
    // The model's MPJRE sums at H16 and H32, if it has a motion stream; Static's.
    let (mut mp, mut st) = (m.model.motion.as_ref().map(|_| [0.0f64; 2]), [0.0f64; 2]);
    let mut motion_n = [0usize; 2];
    let (mut sse, mut cells) = (0.0f64, 0usize);
    let mut acts = WamActs::default();
    let latent = demos.latent_len;
    for (c, chunk) in samples.chunks(batch).enumerate() {
        let (x, v, mo, a) = sample_streams(m, demos, chunk, c as u64, &mut acts);
        for (s, &(e, t)) in chunk.iter().enumerate() {
            // Actions, in the table's units.
            for k in 0..STEPS {
                let row = (s * STEPS + k) * 34;
                if x.action.mask[row] == 0.0 {
                    continue;
                }
                for j in 0..34 {
                    let un = |z: f32| z * demos.action_std[j] + demos.action_mean[j];
                    let (pred, truth) = (un(a[row + j]), un(x.action.clean[row + j]));
                    let g = err_sum.entry(action_group(&names[j]).to_string()).or_default();
                    g.0 += (pred - truth).abs() as f64;
                    g.1 += 1.0;
                    let count = |acc: &mut (usize, usize), values: &[f32]| {
                        acc.0 += usize::from(snap(pred, values) == snap(truth, values));
                        acc.1 += 1;
                    };
                    match names[j].as_str() {
                        "grip_left" | "grip_right" => count(&mut grip, &grip_values),
                        "mode" => count(&mut mode, &mode_values),
                        _ => {}
                    }
                }
            }
            // Motion: de-normalize from the last history frame; score the real frames (Static
            // whatever the model).
            let ep = &demos.episodes[e];
            let last = ep.frames - 1;
            let last_hist = ep.motion[t.min(last) * 63..(t.min(last) + 1) * 63].to_vec();
            let pred = mp.map(|_| {
                let mut pred = mo[s * FUTURE * 63..(s + 1) * FUTURE * 63].to_vec();
                m.normalizer.denormalize_future(&last_hist, &mut pred);
                pred
            });
            for (h, horizon) in [16usize, 32].into_iter().enumerate() {
                let real = (1..=horizon).take_while(|k| t + k <= last).count();
                if real == 0 {
                    continue;
                }
                let truth = &ep.motion[(t + 1) * 63..(t + 1 + real) * 63];
                let held: Vec<f32> = last_hist.repeat(real);
                if let (Some(mp), Some(pred)) = (mp.as_mut(), &pred) {
                    mp[h] += mpjre_degrees(&pred[..real * 63], truth) * real as f64;
                }
                st[h] += mpjre_degrees(&held, truth) * real as f64;
                motion_n[h] += real;
            }
            // Video: decode predicted and true latents of the real groups.
            let channels = 48;
            let cell = latent / channels;
            for g in 0..FUTURE_LATENTS {
                if x.video.mask[(s * channels * FUTURE_LATENTS + g) * cell] == 0.0 {
                    continue;
                }
                let (pz, tz) = (future_latent(&v, s, g, channels, cell), future_latent(&x.video.clean, s, g, channels, cell));
                if let (Ok(pf), Ok(tf)) = (m.codec.decode_group(&pz), m.codec.decode_group(&tz)) {
                    for (a, b) in pf.iter().zip(&tf) {
                        sse += a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>();
                        cells += a.len();
                    }
                }
            }
        }
    }
    let mse = sse / cells.max(1) as f64;
    OfflineMetrics {
        samples: samples.len(),
        action_error: err_sum.into_iter().map(|(g, (s, n))| (g, s / n.max(1.0))).collect(),
        grip_accuracy: grip.0 as f64 / grip.1.max(1) as f64,
        mode_accuracy: mode.0 as f64 / mode.1.max(1) as f64,
        mpjre_h16: mp.map(|mp| mp[0] / motion_n[0].max(1) as f64),
        mpjre_h32: mp.map(|mp| mp[1] / motion_n[1].max(1) as f64),
        static_h16: st[0] / motion_n[0].max(1) as f64,
        static_h32: st[1] / motion_n[1].max(1) as f64,
        latent_psnr_db: 10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10(),
    }
}
