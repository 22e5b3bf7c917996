//! The demonstrations as Stage II reads them: per episode the 30 Hz states, the actions
//! (z-scored with the datasets' stats), the motion through the frozen G_e (29 joints -> 63-D),
//! the instruction, and the video latents of the fitted codec; the joint positions' z-scoring
//! (the FastWAM-like model's state token) from the same stats.
//!
//! Latent cache. A sample at frame `t` needs the current latent of frame `t` and the 8 group
//! latents of frames `t+1..t+4, ..., t+29..t+32`. Samples start at every `stride`-th frame, so
//! per episode we keep the current latent of each start frame and the group latent beginning at
//! each frame `t + 1` of a start frame (a group beginning at `s + 1 + 4g` begins one past another
//! start frame whenever `stride` divides 4). That is `2 x 3072 / stride` floats per frame
//! (stride 2: 12 KB a frame, 1.9 GB for the four tasks' 158 k frames), computed once at load from
//! the codec's per-frame slot projections (a group's latent is the sum of its frames' slot
//! projections) and the episode then dropped frame by frame.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_lerobot::{read_lerobot_columns, read_lerobot_info};
use wbwam_text::{TextEmbedding, TextEncoder};
use wbwam_video::codec::{PcaCodec, VideoCodec};
use wbwam_video::{dataset_videos, heldout_count, read_frames_resized};

use crate::{Result, Stage2Error};

/// Robot joints in a state (the G1's 29); the root pose follows them.
pub const JOINTS: usize = 29;
/// Future latent frames of a sample (a 32-step chunk at 4 frames a latent).
pub const FUTURE_LATENTS: usize = 8;
/// Floats of an action (the G1 suite's 34-D table).
const ACTION: usize = 34;
/// The smallest standard deviation of a joint position's z-scoring, rad (a joint that barely
/// moves in the demonstrations is not blown up).
const MIN_JOINT_STD: f32 = 0.01;

/// The z-scoring of named columns: `(x - mean) / std` per column.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColumnStats {
    /// The columns' names.
    pub names: Vec<String>,
    /// Mean per column.
    pub mean: Vec<f32>,
    /// Standard deviation per column.
    pub std: Vec<f32>,
}

impl ColumnStats {
    /// `values` (one value per column) z-scored, appended to `out`.
    pub fn standardize_into(&self, values: &[f32], out: &mut Vec<f32>) {
        out.extend(values.iter().zip(&self.mean).zip(&self.std).map(|((x, m), s)| (x - m) / s));
    }
}

/// Which side of the split an episode is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// Trained on.
    Train,
    /// Held out for the offline metrics.
    Heldout,
}

/// One demonstration episode, loaded.
#[derive(Clone, Debug)]
pub struct Episode {
    /// The dataset (task) it comes from, an index into [`Demos::tasks`].
    pub task: usize,
    /// Its episode index in that dataset.
    pub index: usize,
    /// Frames (control steps).
    pub frames: usize,
    /// Index into [`Demos::instructions`].
    pub instruction: usize,
    /// Train or held out.
    pub split: Split,
    /// `(frames, 36)`: the 29 joints (rad), then the root pose.
    pub states: Vec<f32>,
    /// `(frames, 63)`: G_e of the joints (rad, axis-angle).
    pub motion: Vec<f32>,
    /// `(frames, 34)`, z-scored.
    pub actions: Vec<f32>,
    /// `(frames.div_ceil(stride), latent)`: the current latent of each start frame.
    current: Vec<f32>,
    /// `(frames.div_ceil(stride), latent)`: the group latent beginning one past each start frame.
    groups: Vec<f32>,
    /// Per group row: made of recorded frames only.
    groups_real: Vec<bool>,
}

/// What an episode is besides its video.
pub struct EpisodeParts {
    /// See [`Episode::task`].
    pub task: usize,
    /// See [`Episode::index`].
    pub index: usize,
    /// See [`Episode::instruction`].
    pub instruction: usize,
    /// See [`Episode::split`].
    pub split: Split,
    /// `(frames, 36)`.
    pub states: Vec<f32>,
    /// `(frames, 63)`.
    pub motion: Vec<f32>,
    /// `(frames, 34)`, z-scored.
    pub actions: Vec<f32>,
}

impl Episode {
    /// An episode from its parts and its frames (at the codec's size): the latent cache of the
    /// start frames every `stride`.
    pub fn new(parts: EpisodeParts, images: &[Vec<u8>], codec: &PcaCodec, stride: usize) -> Result<Episode> {
        let frames = images.len();
        let latent_len: usize = codec.latent_shape().iter().product();
        let proj = codec.project_episode(images)?;
        let starts = frames.div_ceil(stride);
        let (mut current, mut groups, mut groups_real) = (Vec::with_capacity(starts * latent_len), Vec::with_capacity(starts * latent_len), Vec::with_capacity(starts));
        for t in (0..frames).step_by(stride) {
            let s = codec.sample_latents(&proj, t, 1)?;
            current.extend_from_slice(&s.latents[..latent_len]);
            groups.extend_from_slice(&s.latents[latent_len..]);
            groups_real.push(s.real[1]);
        }
        let EpisodeParts { task, index, instruction, split, states, motion, actions } = parts;
        Ok(Episode { task, index, frames, instruction, split, states, motion, actions, current, groups, groups_real })
    }
}

/// Every demonstration of a run.
pub struct Demos {
    /// Dataset folders, one per task.
    pub tasks: Vec<PathBuf>,
    /// The episodes.
    pub episodes: Vec<Episode>,
    /// Distinct instructions.
    pub instructions: Vec<String>,
    /// Their token embeddings.
    pub embeddings: Vec<TextEmbedding>,
    /// The 34 action names (`info.json`).
    pub action_names: Vec<String>,
    /// Action mean and std (the datasets' `norm_stats.json`, pooled over tasks by frame count).
    pub action_mean: Vec<f32>,
    /// See `action_mean`.
    pub action_std: Vec<f32>,
    /// The 29 joint positions' z-scoring (`norm_stats.json`'s state, pooled as the actions', the
    /// std at least 0.01 rad): the FastWAM-like model's state token reads them so.
    pub joints: ColumnStats,
    /// Samples start at every `stride`-th frame.
    pub stride: usize,
    /// Floats of one latent `(48, h, w)`.
    pub latent_len: usize,
}

/// One sample's video: `(1 + 8, latent)` standardized latents and which future ones are real.
pub struct SampleVideo<'a> {
    /// The current latent.
    pub current: &'a [f32],
    /// The 8 future latents, each `latent` floats.
    pub future: Vec<&'a [f32]>,
    /// Per future latent: made of recorded frames only.
    pub real: Vec<bool>,
}

fn data_err(path: &Path, message: impl Into<String>) -> Stage2Error {
    Stage2Error::Data { path: path.to_path_buf(), message: message.into() }
}

/// `norm_stats.json` (openpi's layout): the mean and std of the first `dim` components of
/// `feature` (`actions`, `state`).
fn norm_stats(root: &Path, feature: &str, dim: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    let path = root.join("meta").join("norm_stats.json");
    let text = std::fs::read_to_string(&path).map_err(|source| Stage2Error::Io { path: path.clone(), source })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| data_err(&path, e.to_string()))?;
    let get = |k: &str| -> Result<Vec<f32>> {
        let values: Vec<f32> = v["norm_stats"][feature][k].as_array().ok_or_else(|| data_err(&path, format!("no norm_stats.{feature}.{k}")))?.iter().filter_map(|x| x.as_f64()).map(|x| x as f32).collect();
        if values.len() < dim {
            return Err(data_err(&path, format!("norm_stats.{feature}.{k} has {} numbers, not at least {dim}", values.len())));
        }
        Ok(values[..dim].to_vec())
    };
    Ok((get("mean")?, get("std")?))
}

/// Per-component mean and std pooled over datasets, each weighing by its episodes (the datasets
/// are of similar length).
struct Pooled {
    mean: Vec<f64>,
    square: Vec<f64>,
    weight: f64,
}

impl Pooled {
    fn new(dim: usize) -> Pooled {
        Pooled { mean: vec![0.0; dim], square: vec![0.0; dim], weight: 0.0 }
    }

    /// One dataset's `(mean, std)` of `episodes` episodes.
    fn add(&mut self, (m, s): &(Vec<f32>, Vec<f32>), episodes: usize) {
        let w = episodes as f64;
        for j in 0..self.mean.len() {
            self.mean[j] += w * m[j] as f64;
            self.square[j] += w * ((s[j] as f64).powi(2) + (m[j] as f64).powi(2));
        }
        self.weight += w;
    }

    /// The pooled mean and std, the std at least `min_std`.
    fn finish(&self, min_std: f32) -> (Vec<f32>, Vec<f32>) {
        let mean: Vec<f64> = self.mean.iter().map(|m| m / self.weight).collect();
        let std = self.square.iter().zip(&mean).map(|(q, m)| ((q / self.weight - m * m).max(0.0).sqrt() as f32).max(min_std)).collect();
        (mean.into_iter().map(|m| m as f32).collect(), std)
    }
}

/// The `meta/episodes.jsonl` lines: episode index -> instruction.
fn instructions_of(root: &Path) -> Result<Vec<(usize, String)>> {
    let path = root.join("meta").join("episodes.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|source| Stage2Error::Io { path: path.clone(), source })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v: serde_json::Value = serde_json::from_str(l).map_err(|e| data_err(&path, format!("line {}: {e}", i + 1)))?;
            let index = v["episode_index"].as_u64().ok_or_else(|| data_err(&path, format!("line {}: no episode_index", i + 1)))? as usize;
            let task = v["tasks"][0].as_str().ok_or_else(|| data_err(&path, format!("line {}: no tasks[0]", i + 1)))?;
            Ok((index, task.to_string()))
        })
        .collect()
}

impl Demos {
    /// Loads every dataset: the last `heldout` fraction of each task's episodes is held out (the
    /// codec's split), and of the rest the first `fraction` is kept. `progress(done, total)`
    /// after each episode.
    #[allow(clippy::too_many_arguments)]
    pub fn load(dirs: &[PathBuf], codec: &PcaCodec, adapter: &AdapterCheckpoint, encoder: &dyn TextEncoder, fraction: f64, heldout: f64, stride: usize, progress: &(dyn Fn(usize, usize) + Sync)) -> Result<Demos> {
        let side = codec.image_size();
        let latent_len: usize = codec.latent_shape().iter().product();
        let mut jobs = vec![];
        let (mut actions, mut joints) = (Pooled::new(ACTION), Pooled::new(JOINTS));
        let (mut action_names, mut joint_names) = (vec![], vec![]);
        let mut instructions: Vec<String> = vec![];
        for (task, dir) in dirs.iter().enumerate() {
            let info = read_lerobot_info(dir)?;
            let videos = dataset_videos(dir, None)?;
            let text = instructions_of(dir)?;
            let n = videos.episodes.len();
            actions.add(&norm_stats(dir, "actions", ACTION)?, n);
            joints.add(&norm_stats(dir, "state", JOINTS)?, n);
            let held = heldout_count(n, heldout);
            let kept = (((n - held) as f64 * fraction).round() as usize).max(1);
            for (k, (index, mp4)) in videos.episodes.iter().enumerate() {
                let split = if k >= n - held { Split::Heldout } else if k < kept { Split::Train } else { continue };
                let instruction = text.iter().find(|(i, _)| i == index).map(|(_, t)| t.clone()).ok_or_else(|| data_err(dir, format!("episode {index} has no line in meta/episodes.jsonl")))?;
                let id = instructions.iter().position(|t| *t == instruction).unwrap_or_else(|| {
                    instructions.push(instruction.clone());
                    instructions.len() - 1
                });
                jobs.push((task, *index, split, id, info.episode_path(*index)?, mp4.clone(), info.state_names.clone()));
            }
            if action_names.is_empty() {
                action_names = read_action_names(dir)?;
                joint_names = info.state_names.iter().take(JOINTS).cloned().collect();
            }
        }
        let (action_mean, action_std) = actions.finish(1e-3);
        let (mean, std) = joints.finish(MIN_JOINT_STD);
        let joints = ColumnStats { names: joint_names, mean, std };
        let done = std::sync::atomic::AtomicUsize::new(0);
        let total = jobs.len();
        let episodes: Vec<Episode> = jobs
            .into_par_iter()
            .map(|(task, index, split, instruction, parquet, mp4, names)| {
                let cols = read_lerobot_columns(&parquet)?;
                let column = |key: &str| cols.float32.get(key).cloned().ok_or_else(|| data_err(&parquet, format!("no float column {key}")));
                let (sd, states) = column("observation.state")?;
                let (ad, mut actions) = column("action")?;
                let frames = cols.rows;
                if sd != names.len() || sd < JOINTS || ad != ACTION || states.len() != frames * sd || actions.len() != frames * ad {
                    return Err(data_err(&parquet, format!("state {sd}-D, action {ad}-D over {frames} rows: not the G1 suite's 36 and 34")));
                }
                let joints: Vec<f32> = states.chunks_exact(sd).flat_map(|r| r[..JOINTS].to_vec()).collect();
                let motion = adapter.apply_named(&names[..JOINTS], &joints).map_err(|e| data_err(&parquet, e.to_string()))?;
                for row in actions.chunks_exact_mut(ACTION) {
                    for j in 0..ACTION {
                        row[j] = (row[j] - action_mean[j]) / action_std[j];
                    }
                }
                let images = read_frames_resized(&mp4, side)?;
                if images.len() != frames {
                    return Err(data_err(&mp4, format!("{} video frames for {frames} rows", images.len())));
                }
                let episode = Episode::new(EpisodeParts { task, index, instruction, split, states, motion, actions }, &images, codec, stride)?;
                drop(images);
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1, total);
                Ok(episode)
            })
            .collect::<Result<_>>()?;
        let refs: Vec<&str> = instructions.iter().map(String::as_str).collect();
        let embeddings = encoder.encode(&refs)?;
        Ok(Demos { tasks: dirs.to_vec(), episodes, instructions, embeddings, action_names, action_mean, action_std, joints, stride, latent_len })
    }

    /// The `(episode, start frame)` samples of a split, in order.
    pub fn samples(&self, split: Split) -> Vec<(usize, usize)> {
        self.episodes.iter().enumerate().filter(|(_, e)| e.split == split).flat_map(|(i, e)| (0..e.frames).step_by(self.stride).map(move |t| (i, t))).collect()
    }

    /// The video of the sample at frame `t` of episode `e` (`t` a start frame).
    pub fn video(&self, e: usize, t: usize) -> SampleVideo<'_> {
        let ep = &self.episodes[e];
        let (len, rows) = (self.latent_len, ep.groups_real.len());
        debug_assert!(t.is_multiple_of(self.stride));
        let row = t / self.stride;
        let current = &ep.current[row * len..(row + 1) * len];
        let (mut future, mut real) = (vec![], vec![]);
        for g in 0..FUTURE_LATENTS {
            // The group beginning at t + 1 + 4g begins one past start frame t + 4g.
            let r = row + 4 * g / self.stride;
            let valid = r < rows && (t + 4 * g) < ep.frames;
            let r = r.min(rows - 1);
            future.push(&ep.groups[r * len..(r + 1) * len]);
            real.push(valid && ep.groups_real[r]);
        }
        SampleVideo { current, future, real }
    }
}

/// The action names of a dataset's `info.json`.
fn read_action_names(root: &Path) -> Result<Vec<String>> {
    let path = root.join("meta").join("info.json");
    let text = std::fs::read_to_string(&path).map_err(|source| Stage2Error::Io { path: path.clone(), source })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| data_err(&path, e.to_string()))?;
    v["features"]["action"]["names"].as_array().map(|a| a.iter().filter_map(|n| n.as_str().map(str::to_string)).collect()).ok_or_else(|| data_err(&path, "no features.action.names"))
}
