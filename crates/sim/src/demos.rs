//! Scripted expert demonstrations written as a LeRobot v2.1 dataset.
//!
//! Workers (one thread per core, each with its own MuJoCo model, renderer and encoder) claim seeds
//! 0, 1, 2, ... in order and run the expert on each, recording per frame the observation (state,
//! object poses, egocentric image) and the action taken from it. Failed episodes are counted and
//! dropped. The dataset takes the first N successful seeds in seed order, so its content does not
//! depend on scheduling; episodes are staged inside the writer's partial directory and moved in.
//!
//! Layout (LeRobot v2.1, like `../shared/data/humanoid/lerobot_g1_sample`): `observation.state`
//! (36: the 29 joints in model order, root x y z qx qy qz qw), `action` (the 34-D interface,
//! [`crate::action`]), `observation.environment_state` (7 per object: position, quaternion x y z
//! w), and the egocentric video `observation.images.ego` (224 x 224, 30 fps, H.264). Each episode's
//! `episodes.jsonl` line records its seed, variation, split and points.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use serde_json::{json, Map};
use thiserror::Error;
use wbwam_lerobot::{read_lerobot_columns, read_lerobot_info, DatasetSpec, DatasetWriter, EpisodeRecord, FeatureSpec, ImageStats, VideoFile};
use wbwam_video::{Mp4Writer, VideoConfig};

use crate::action::{ACTION_DIM, NAMES};
use crate::env::{Env, ObsMode, SimError, IMAGE_SIZE, STATE_DIM};
use crate::eval::{Agent, EvalError, ExpertAgent};
use crate::expert::Expert;
use crate::scene::{g1_joints, CONTROL_FPS};
use crate::task::{InitState, Layout, TaskKind, COLORS};

/// The video feature's key.
pub const EGO_KEY: &str = "observation.images.ego";
/// The `episodes.jsonl` field naming the wbwam task an episode demonstrates.
pub const TASK_FIELD: &str = "wbwam_task";

/// Generating or reading demonstrations failed.
#[derive(Debug, Error)]
pub enum DemoError {
    /// An episode failed to run (not: the expert failed the task; that is counted).
    #[error("{task} seed {seed}: {source}")]
    Episode {
        /// Task name.
        task: &'static str,
        /// Episode seed.
        seed: u64,
        /// What failed.
        source: EvalError,
    },
    /// A worker could not start its simulator.
    #[error("cannot start a {task} worker: {source}")]
    Setup {
        /// Task name.
        task: &'static str,
        /// What failed.
        source: EvalError,
    },
    /// A staging file or folder could not be made.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// Writing the dataset failed.
    #[error(transparent)]
    Dataset(#[from] wbwam_lerobot::LerobotWriteError),
    /// Reading the dataset failed.
    #[error(transparent)]
    Read(#[from] wbwam_lerobot::LerobotReadError),
    /// The dataset's episodes do not fit the task or the action interface.
    #[error("{path}: {reason}")]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The expert did not succeed often enough.
    #[error("the expert succeeded in only {kept} of {attempted} {task} episodes (at most 3 seeds per episode asked for are tried); {wanted} were asked for")]
    TooFewSuccesses {
        /// Task name.
        task: &'static str,
        /// Successful episodes.
        kept: usize,
        /// Seeds tried.
        attempted: usize,
        /// Episodes asked for.
        wanted: usize,
    },
    /// The scene's robot description is broken.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
}

/// What [`generate`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoReport {
    /// Dataset root.
    pub root: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Seeds up to the last one written (the expert's success rate is `episodes / attempted`).
    pub attempted: usize,
    /// Failed episodes among them (not written).
    pub failed: usize,
    /// Episodes run in all, including those past the last one written (the throughput).
    pub simulated: usize,
    /// Frames written.
    pub frames: usize,
    /// Wall seconds.
    pub seconds: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Bytes on disk.
    pub bytes: u64,
}

impl DemoReport {
    /// Throughput, the expert's success rate and the dataset's size, for reports.
    pub fn summary(&self, task: TaskKind) -> String {
        let minutes = self.frames as f64 / 30.0 / 60.0;
        format!(
            "{}: {} demonstrations ({} frames, {minutes:.1} min of motion) in {:.1} s with {} workers: {:.1} demonstrations/min ({} episodes simulated), {:.0} frames/s\n\
             expert success {}/{} seeds ({:.1} %), {} failed episodes not written; dataset {:.1} MB ({:.1} MB per 100 episodes) at {}",
            task.name(),
            self.episodes,
            self.frames,
            self.seconds,
            self.jobs,
            self.episodes as f64 / self.seconds * 60.0,
            self.simulated,
            self.frames as f64 / self.seconds,
            self.episodes,
            self.attempted,
            100.0 * self.episodes as f64 / self.attempted.max(1) as f64,
            self.failed,
            self.bytes as f64 / 1e6,
            self.bytes as f64 / 1e6 * 100.0 / self.episodes as f64,
            self.root.display()
        )
    }
}

struct Staged {
    record: EpisodeRecord,
}


/// Records one expert episode; `None` when the expert failed (no success before the time limit or a fall).
fn record(task: TaskKind, seed: u64, env: &mut Env, agent: &mut ExpertAgent, staging: &Path) -> Result<Option<Staged>, EvalError> {
    let init = InitState::from_seed(task, seed);
    let variation = init.variation.clone();
    let n_objects = Layout::new(&init).scene.objects.len();
    let mut obs = env.reset_to(init)?;
    agent.reset(env, 0)?;
    let video_path = staging.join(format!("seed_{seed:07}.mp4"));
    let mut video = Mp4Writer::create(&video_path, VideoConfig { width: IMAGE_SIZE as u32, height: IMAGE_SIZE as u32, fps: CONTROL_FPS })?;
    let mut stats = ImageStats::new();
    let (mut state, mut action, mut env_state) = (Vec::new(), Vec::new(), Vec::new());
    loop {
        let a = agent.chunk(&obs)?[0];
        let image = obs.image.as_deref().ok_or(EvalError::NoImage { rollout: 0 })?;
        video.push_rgb(image)?;
        stats.push_rgb(image, IMAGE_SIZE, IMAGE_SIZE).map_err(|e| EvalError::Io { path: video_path.clone(), source: std::io::Error::other(e.to_string()) })?;
        state.extend(obs.state.iter().map(|&v| v as f32));
        action.extend(a.iter().map(|&v| v as f32));
        for o in &obs.privileged.world.objects {
            // Object pose: position, then quaternion x, y, z, w.
            env_state.extend(o.pos.iter().chain(&o.quat).map(|&v| v as f32));
        }
        let step = env.step(&a)?;
        obs = step.observation;
        if step.done {
            break;
        }
    }
    let e = env.evaluate()?;
    if !e.success {
        drop(video);
        return Ok(None);
    }
    video.finish()?;
    let frames = state.len() / STATE_DIM;
    debug_assert_eq!(env_state.len(), frames * 7 * n_objects);
    let mut extra = Map::new();
    extra.insert("seed".into(), json!(seed));
    extra.insert(TASK_FIELD.into(), json!(task.name()));
    extra.insert("variation".into(), json!({"color": COLORS[variation.color].0, "shape": variation.shape, "container_shift": variation.container_shift}));
    extra.insert("split".into(), json!(variation.split()));
    extra.insert("points".into(), json!(e.points));
    let columns = BTreeMap::from([
        ("observation.state".to_string(), state),
        ("action".to_string(), action),
        ("observation.environment_state".to_string(), env_state),
    ]);
    let videos = BTreeMap::from([(EGO_KEY.to_string(), VideoFile { path: video_path, stats })]);
    let task_text = env.layout().map(|(_, l)| l.instruction.clone()).unwrap_or_default();
    Ok(Some(Staged { record: EpisodeRecord { task: task_text, frames, columns, videos, extra } }))
}

/// The dataset's features for a task.
pub fn dataset_spec(task: TaskKind) -> Result<DatasetSpec, DemoError> {
    let mut state_names: Vec<String> = g1_joints()?.into_iter().map(|j| j.name).collect();
    state_names.extend(["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw"].map(String::from));
    let objects = Layout::new(&InitState::from_seed(task, 0)).scene.objects;
    let env_names = objects.iter().flat_map(|o| ["x", "y", "z", "qx", "qy", "qz", "qw"].map(|c| format!("{}_{c}", o.name))).collect();
    Ok(DatasetSpec {
        fps: CONTROL_FPS,
        robot_type: "unitree_g1".into(),
        features: vec![
            FeatureSpec::float32("observation.state", state_names),
            FeatureSpec::float32("action", NAMES.iter().map(|s| s.to_string()).collect()),
            FeatureSpec::float32("observation.environment_state", env_names),
            FeatureSpec::video_h264(EGO_KEY, IMAGE_SIZE as u32, IMAGE_SIZE as u32),
        ],
    })
}

/// Generates `episodes` successful expert demonstrations of `task` into a LeRobot dataset at
/// `out`, with `jobs` worker threads; `progress(successes)` is called as they come in.
///
/// Workers claim seeds in order and each finishes the seed it holds, so the finished seeds are
/// always 0..n: once `episodes` of them succeeded, the first `episodes` successes in seed order
/// are fixed, whatever the scheduling. At most `3 * episodes` seeds are tried.
pub fn generate(task: TaskKind, episodes: usize, out: &Path, jobs: usize, overwrite: bool, progress: &(dyn Fn(usize) + Sync)) -> Result<DemoReport, DemoError> {
    let jobs = jobs.max(1);
    let mut writer = DatasetWriter::create(out, dataset_spec(task)?, overwrite)?;
    let staging = writer.partial_dir().join("staging");
    std::fs::create_dir_all(&staging).map_err(|source| DemoError::Io { path: staging.clone(), source })?;
    let max_attempts = (episodes * 3) as u64;
    let next = AtomicU64::new(0);
    let successes = AtomicUsize::new(0);
    let done: Mutex<BTreeMap<u64, Option<Staged>>> = Mutex::new(BTreeMap::new());
    let started = Instant::now();
    let first_error: Mutex<Option<DemoError>> = Mutex::new(None);
    let fail = |e: DemoError| {
        first_error.lock().expect("lock").get_or_insert(e);
    };
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                let setup = || -> Result<(Env, ExpertAgent), EvalError> {
                    let model = wbwam_robot::builtin::model_by_name("g1-hw").expect("built in").map_err(SimError::Robot)?;
                    Ok((Env::new(task, ObsMode::Rgb)?, ExpertAgent(Expert::new(model))))
                };
                let (mut env, mut agent) = match setup() {
                    Ok(v) => v,
                    Err(source) => return fail(DemoError::Setup { task: task.name(), source }),
                };
                loop {
                    if successes.load(Ordering::SeqCst) >= episodes || first_error.lock().expect("lock").is_some() {
                        return;
                    }
                    let seed = next.fetch_add(1, Ordering::SeqCst);
                    if seed >= max_attempts {
                        return;
                    }
                    match record(task, seed, &mut env, &mut agent, &staging) {
                        Ok(staged) => {
                            let mut map = done.lock().expect("lock");
                            let ok = staged.is_some();
                            map.insert(seed, staged);
                            let n = successes.fetch_add(usize::from(ok), Ordering::SeqCst) + usize::from(ok);
                            progress(n.min(episodes));
                        }
                        Err(source) => return fail(DemoError::Episode { task: task.name(), seed, source }),
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let map = done.into_inner().expect("lock");
    let simulated = map.len();
    let (mut kept, mut failed, mut frames) = (0, 0, 0);
    for (_, staged) in map {
        match staged {
            Some(st) if kept < episodes => {
                frames += st.record.frames;
                writer.add_episode(st.record)?;
                kept += 1;
            }
            Some(st) => {
                for v in st.record.videos.values() {
                    let _ = std::fs::remove_file(&v.path);
                }
            }
            None if kept < episodes => failed += 1,
            None => {}
        }
    }
    let _ = std::fs::remove_dir_all(&staging);
    if kept < episodes {
        return Err(DemoError::TooFewSuccesses { task: task.name(), kept, attempted: simulated, wanted: episodes });
    }
    let summary = writer.finish()?;
    Ok(DemoReport { bytes: dir_size(&summary.root), root: summary.root, episodes: kept, attempted: kept + failed, failed, simulated, frames, seconds: started.elapsed().as_secs_f64(), jobs })
}

fn dir_size(path: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(path) else { return 0 };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.len(),
            Err(_) => 0,
        })
        .sum()
}

/// The `action` column of every episode of a demonstration dataset of `task`, in episode order.
pub fn read_actions(root: &Path, task: TaskKind) -> Result<Vec<Vec<[f64; ACTION_DIM]>>, DemoError> {
    let info = read_lerobot_info(root)?;
    let episodes_path = root.join("meta").join("episodes.jsonl");
    let text = std::fs::read_to_string(&episodes_path).map_err(|source| DemoError::Io { path: episodes_path.clone(), source })?;
    for (n, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| DemoError::Mismatch { path: episodes_path.clone(), reason: format!("line {}: {e}", n + 1) })?;
        let got = v.get(TASK_FIELD).and_then(|t| t.as_str()).unwrap_or("(none)");
        if got != task.name() {
            return Err(DemoError::Mismatch { path: episodes_path, reason: format!("line {}: episode of task {got}, not {}", n + 1, task.name()) });
        }
    }
    let mut out = Vec::new();
    for ep in wbwam_lerobot::list_lerobot_episodes(root)? {
        let path = info.episode_path(ep)?;
        let cols = read_lerobot_columns(&path)?;
        let Some((dim, values)) = cols.float32.get("action") else {
            return Err(DemoError::Mismatch { path, reason: "no action column".into() });
        };
        if *dim != ACTION_DIM {
            return Err(DemoError::Mismatch { path, reason: format!("action has {dim} values per frame, the interface has {ACTION_DIM}") });
        }
        out.push(values.chunks_exact(ACTION_DIM).map(|r| std::array::from_fn(|i| r[i] as f64)).collect());
    }
    Ok(out)
}
