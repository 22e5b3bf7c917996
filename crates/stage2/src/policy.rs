//! The Stage II policy: what the paper's model sees at deployment, and nothing else.
//!
//! ```text
//! prompt         -> the Stage I text encoder (cached per instruction)
//! image (224^2)  -> resized to the codec's size -> the current latent V0
//! 16 states      -> their 29 joints -> G_e (frozen) -> the motion history, normalized
//! V0             -> every layer once (its keys and values cached), V1:H never computed
//! motion, action -> 4 Euler steps from N(0, 1) on each stream's shifted grid, joined to V0's cache
//! actions        -> un-z-scored: a 32 x 34 chunk
//! ```
//!
//! The FastWAM-like model has no motion stream: instead of the motion history, the current
//! state's 29 joint positions, z-scored with the checkpoint's `joints.json`, become its state
//! token, and the Euler steps run the action alone.
//!
//! The starting noise of query `q` of episode `e` comes from a generator seeded by
//! `(seed, e, q)`, so a rollout replays exactly. No raw robot state beyond the joints (their
//! motion history, or the FastWAM-like model's current positions) reaches the model; the root
//! pose never does.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use wbwam_engine::params::ParamStore;
use wbwam_models::action_expert::ActionInputs;
use wbwam_models::flow;
use wbwam_models::init::InitRng;
use wbwam_models::motion_expert::{MotionInputs, TextInputs};
use wbwam_models::wam::{WamActs, WorldActionModel};
use wbwam_policy::{ActionChunk, Observation, Policy, PolicyError, PolicyMetadata};
use wbwam_text::{TextEmbedding, TextEncoder};
use wbwam_video::codec::{PcaCodec, VideoCodec};

use crate::batch::{FUTURE, HISTORY, STEPS};
use crate::checkpoint;
use crate::data::{ColumnStats, JOINTS};
use crate::Result;

/// Where one query's time went, milliseconds.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct QueryTiming {
    /// Encoding the instruction (0 when cached).
    pub prompt_ms: f64,
    /// Resizing and encoding the image into V0.
    pub image_ms: f64,
    /// G_e over the 16 history states (0 without a motion stream), or the joints' z-scoring.
    pub adapter_ms: f64,
    /// The text projections and V0 through every layer.
    pub prefill_ms: f64,
    /// Each Euler step (motion and action over V0's cache).
    pub steps_ms: Vec<f64>,
    /// The whole query.
    pub total_ms: f64,
}

/// A Stage II checkpoint served as a closed-loop policy.
pub struct Stage2Policy {
    model: WorldActionModel,
    store: ParamStore,
    normalizer: wbwam_stage1::batch::Normalizer,
    actions: ColumnStats,
    joints: Option<ColumnStats>,
    codec: PcaCodec,
    adapter: wbwam_adapter::checkpoint::AdapterCheckpoint,
    encoder: Box<dyn TextEncoder>,
    prompts: HashMap<String, TextEmbedding>,
    joint_names: Vec<String>,
    shifts: [f32; 3],
    steps: usize,
    seed: u64,
    episode: u64,
    query: u64,
    acts: WamActs,
    metadata: PolicyMetadata,
    /// The last query's timing.
    pub timing: QueryTiming,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Stage2Policy {
    /// The policy of the checkpoint `dir`, with `encoder` for the prompts, `steps` Euler steps
    /// (the paper's 4) and the noise seed.
    pub fn load(dir: &Path, encoder: Box<dyn TextEncoder>, steps: usize, seed: u64) -> Result<Stage2Policy> {
        let ck = checkpoint::load(dir)?;
        let names = wbwam_lerobot::read_lerobot_info(&ck.config.data.demos[0]).map(|i| i.state_names).unwrap_or_default();
        let joint_names = if names.len() >= JOINTS { names[..JOINTS].to_vec() } else { ck.adapter.joint_names().to_vec() };
        let mut fields = serde_json::Map::new();
        fields.insert("policy".into(), "wbwam-stage2".into());
        fields.insert("checkpoint".into(), dir.display().to_string().into());
        fields.insert("step".into(), ck.state.step.into());
        fields.insert("action_horizon".into(), STEPS.into());
        fields.insert("euler_steps".into(), steps.into());
        Ok(Stage2Policy {
            model: ck.model,
            store: ck.store,
            normalizer: ck.normalizer,
            actions: ck.actions,
            joints: ck.joints,
            codec: ck.codec,
            adapter: ck.adapter,
            encoder,
            prompts: HashMap::new(),
            joint_names,
            shifts: ck.config.train.shifts,
            steps,
            seed,
            episode: 0,
            query: 0,
            acts: WamActs::default(),
            metadata: PolicyMetadata { fields },
            timing: QueryTiming::default(),
        })
    }

    fn prompt(&mut self, text: &str) -> std::result::Result<TextEmbedding, PolicyError> {
        if let Some(e) = self.prompts.get(text) {
            return Ok(e.clone());
        }
        let e = self.encoder.encode(&[text]).map_err(|e| server_err(format!("text encoder: {e}")))?.remove(0);
        self.prompts.insert(text.to_string(), e.clone());
        Ok(e)
    }
}

fn server_err(e: impl std::fmt::Display) -> PolicyError {
    PolicyError::Local { policy: "wbwam-stage2".into(), message: e.to_string() }
}

impl Policy for Stage2Policy {
    fn metadata(&self) -> &PolicyMetadata {
        &self.metadata
    }

    fn reset(&mut self) {
        self.episode += 1;
        self.query = 0;
    }

    fn infer(&mut self, obs: &Observation) -> std::result::Result<ActionChunk, PolicyError> {
        let start = Instant::now();
        let mut timing = QueryTiming::default();
        let t = Instant::now();
        let text = self.prompt(&obs.prompt)?;
        timing.prompt_ms = ms(t);

        let t = Instant::now();
        let image = obs.image.as_ref().ok_or_else(|| server_err("the Stage II policy needs the egocentric image"))?;
        let side = self.codec.image_size();
        let frame = wbwam_video::resize_rgb_area(&image.data, image.width, image.height, side, side);
        let current = self.codec.encode_current(&frame).map_err(server_err)?;
        timing.image_ms = ms(t);

        let t = Instant::now();
        obs.check_history()?;
        if obs.state.len() < JOINTS {
            return Err(server_err(format!("a state of {} values has no {JOINTS} joints", obs.state.len())));
        }
        let history = match self.model.motion {
            Some(_) => {
                let joints: Vec<f32> = obs.state_history.iter().flat_map(|s| s[..JOINTS].to_vec()).collect();
                let mut history = self.adapter.apply_named(&self.joint_names, &joints).map_err(server_err)?;
                debug_assert_eq!(history.len(), HISTORY * 63);
                self.normalizer.normalize_history(&mut history);
                Some(history)
            }
            None => None,
        };
        // `(1, 29)`: the state token's input, in a model with one.
        let state = self.joints.as_ref().map(|j| {
            let mut state = Vec::with_capacity(JOINTS);
            j.standardize_into(&obs.state[..JOINTS], &mut state);
            state
        });
        timing.adapter_ms = ms(t);

        let t = Instant::now();
        let p = self.store.values();
        let mask = vec![true; text.len];
        self.model.encode_text(p, &TextInputs { tokens: &text.tokens, mask: &mask, len: text.len }, state.as_deref(), 1, &mut self.acts);
        self.model.prefill(p, 1, &current, &mut self.acts);
        timing.prefill_ms = ms(t);

        let mut rng = InitRng::new(self.seed ^ (self.episode << 32) ^ self.query.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        self.query += 1;
        // The motion's noise is drawn without a motion stream too, so every variant's action
        // starts from the same noise (without one it stays unused: the model returns no motion).
        let (mut motion, mut action) = (vec![0.0f32; FUTURE * 63], vec![0.0f32; STEPS * 34]);
        rng.normal(&mut motion, 1.0);
        rng.normal(&mut action, 1.0);
        let (grid_m, grid_a) = (flow::shifted_euler_grid(self.steps, self.shifts[1]), flow::shifted_euler_grid(self.steps, self.shifts[2]));
        for i in 0..self.steps {
            let t = Instant::now();
            let (sm, sa) = ([grid_m[i]], [grid_a[i]]);
            let mi = history.as_ref().map(|history| MotionInputs { batch: 1, history, noisy_future: &motion, sigma: &sm });
            self.model.denoise(p, mi.as_ref(), &ActionInputs { batch: 1, noisy_actions: &action, sigma: &sa }, &mut self.acts);
            let (dm, da) = (grid_m[i + 1] - grid_m[i], grid_a[i + 1] - grid_a[i]);
            motion.iter_mut().zip(self.acts.motion.velocity()).for_each(|(x, v)| *x += dm * v);
            action.iter_mut().zip(self.acts.action.velocity()).for_each(|(x, v)| *x += da * v);
            timing.steps_ms.push(ms(t));
        }
        for row in action.chunks_exact_mut(34) {
            for ((v, s), m) in row.iter_mut().zip(&self.actions.std).zip(&self.actions.mean) {
                *v = *v * s + m;
            }
        }
        timing.total_ms = ms(start);
        self.timing = timing;
        ActionChunk::new(STEPS, 34, action)
    }
}

/// Mean timing of one query over several, and the FLOP counts of a query.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LatencyReport {
    /// Queries timed (after one warm-up query, which also encodes the prompt).
    pub queries: usize,
    /// Mean per part, milliseconds (`steps_ms` per Euler step).
    pub mean: QueryTiming,
    /// FLOPs of one query of this model (`WamConfig::query_flops`).
    pub flops: f64,
    /// Tokens of V0 at this size.
    pub current_tokens: usize,
}

impl Stage2Policy {
    /// The joint model's config.
    pub fn model_config(&self) -> &wbwam_models::wam::WamConfig {
        &self.model.config
    }

    /// Times `queries` queries of `obs` (after one warm-up).
    pub fn latency(&mut self, obs: &Observation, queries: usize) -> std::result::Result<LatencyReport, PolicyError> {
        self.infer(obs)?;
        let mut mean = QueryTiming { steps_ms: vec![0.0; self.steps], ..QueryTiming::default() };
        for _ in 0..queries {
            self.infer(obs)?;
            let t = &self.timing;
            mean.prompt_ms += t.prompt_ms;
            mean.image_ms += t.image_ms;
            mean.adapter_ms += t.adapter_ms;
            mean.prefill_ms += t.prefill_ms;
            mean.total_ms += t.total_ms;
            mean.steps_ms.iter_mut().zip(&t.steps_ms).for_each(|(a, b)| *a += b);
        }
        let n = queries.max(1) as f64;
        for v in [&mut mean.prompt_ms, &mut mean.image_ms, &mut mean.adapter_ms, &mut mean.prefill_ms, &mut mean.total_ms] {
            *v /= n;
        }
        mean.steps_ms.iter_mut().for_each(|v| *v /= n);
        let side = self.codec.latent_side();
        let p = self.model.config.video.patch;
        let current_tokens = (side / p[1]) * (side / p[2]);
        let text = self.prompts.get(&obs.prompt).map_or(1, |e| e.len);
        Ok(LatencyReport { queries, flops: self.model.config.query_flops(current_tokens, text, self.steps), mean, current_tokens })
    }
}

/// An observation from a demonstration: frame `t` of `episode` of the LeRobot dataset `root`
/// (its image, its 16 states up to `t`, its instruction), for timing a policy on real inputs.
pub fn demo_observation(root: &Path, episode: usize, t: usize) -> Result<Observation> {
    let info = wbwam_lerobot::read_lerobot_info(root)?;
    let cols = wbwam_lerobot::read_lerobot_columns(info.episode_path(episode)?)?;
    let err = |m: String| crate::Stage2Error::Data { path: root.to_path_buf(), message: m };
    let (dim, states) = cols.float32.get("observation.state").cloned().ok_or_else(|| err("no observation.state".into()))?;
    let videos = wbwam_video::dataset_videos(root, None)?;
    let mp4 = &videos.episodes.iter().find(|(i, _)| *i == episode).ok_or_else(|| err(format!("no video of episode {episode}")))?.1;
    let video = wbwam_video::read_mp4_rgb(mp4).map_err(|e| err(e.to_string()))?;
    let t = t.min(cols.rows.saturating_sub(1));
    let image = wbwam_policy::RgbImage::new(video.width as usize, video.height as usize, video.frames.get(t).cloned().ok_or_else(|| err(format!("no frame {t}")))?).map_err(|e| err(e.to_string()))?;
    let mut history = wbwam_policy::StateHistory::new(&states[..dim]);
    for k in 1..=t {
        history.push(&states[k * dim..(k + 1) * dim]);
    }
    let text = std::fs::read_to_string(root.join("meta").join("episodes.jsonl")).map_err(|source| crate::Stage2Error::Io { path: root.join("meta/episodes.jsonl"), source })?;
    let prompt = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["episode_index"].as_u64() == Some(episode as u64))
        .and_then(|v| v["tasks"][0].as_str().map(str::to_string))
        .ok_or_else(|| err(format!("no instruction for episode {episode}")))?;
    Ok(Observation::from_history(Some(image), &history, prompt))
}
