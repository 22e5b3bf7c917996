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
use wbwam_robot::lerobot::{read_lerobot_columns, read_lerobot_info, DatasetSpec, DatasetWriter, EpisodeRecord, FeatureSpec, ImageStats, VideoFile};
use wbwam_video::{Mp4Writer, VideoConfig};

use crate::action::{ACTION_DIM, NAMES};
use crate::env::{Env, ObsMode, IMAGE_SIZE, STATE_DIM};
use crate::eval::{Agent, ExpertAgent};
use crate::expert::Expert;
use crate::scene::g1_joints;
use crate::task::{InitState, Layout, TaskKind};

/// The video feature's key.
pub const EGO_KEY: &str = "observation.images.ego";

/// Generating or reading demonstrations failed.
#[derive(Debug, Error)]
pub enum DemoError {
    /// The simulator failed.
    #[error("{task} seed {seed}: {source}")]
    Sim {
        /// Task name.
        task: &'static str,
        /// Episode seed.
        seed: u64,
        /// What failed.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Writing or reading the dataset failed.
    #[error(transparent)]
    Dataset(#[from] wbwam_robot::lerobot::LerobotWriteError),
    /// Reading the dataset failed.
    #[error(transparent)]
    Read(#[from] wbwam_robot::humanoid::HumanoidError),
    /// The dataset has no usable action column.
    #[error("{path}: {reason}")]
    Actions {
        /// Episode file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The expert did not succeed often enough.
    #[error("the expert succeeded in only {kept} of {attempted} {task} episodes; {wanted} were asked for")]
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
    /// Seeds run (successful or not).
    pub attempted: usize,
    /// Failed episodes (not written).
    pub failed: usize,
    /// Frames written.
    pub frames: usize,
    /// Wall seconds.
    pub seconds: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Bytes on disk.
    pub bytes: u64,
}

struct Staged {
    record: EpisodeRecord,
}

type Boxed = Box<dyn std::error::Error + Send + Sync>;

/// Records one expert episode; `None` when the expert failed (no success before the time limit or a fall).
fn record(task: TaskKind, seed: u64, env: &mut Env, agent: &mut ExpertAgent, staging: &Path) -> Result<Option<Staged>, Boxed> {
    let init = InitState::from_seed(task, seed);
    let variation = init.variation.clone();
    let n_objects = Layout::new(&init).scene.objects.len();
    let mut obs = env.reset_to(init)?;
    agent.reset(env, 0)?;
    let video_path = staging.join(format!("seed_{seed:07}.mp4"));
    let mut video = Mp4Writer::create(&video_path, VideoConfig { width: IMAGE_SIZE as u32, height: IMAGE_SIZE as u32, fps: 30 })?;
    let mut stats = ImageStats::new();
    let (mut state, mut action, mut env_state) = (Vec::new(), Vec::new(), Vec::new());
    loop {
        let a = agent.chunk(&obs)?[0];
        let image = obs.image.as_deref().ok_or("rgb observation expected")?;
        video.push_rgb(image)?;
        stats.push_rgb(image, IMAGE_SIZE, IMAGE_SIZE)?;
        state.extend(obs.state.iter().map(|&v| v as f32));
        action.extend(a.iter().map(|&v| v as f32));
        for o in &obs.privileged.world.objects {
            // Object pose: position, then quaternion x, y, z, w (the proprioception's order).
            env_state.extend([o.pos[0], o.pos[1], o.pos[2], o.quat[1], o.quat[2], o.quat[3], o.quat[0]].map(|v| v as f32));
        }
        let step = env.step(&a)?;
        obs = step.observation;
        if step.done {
            break;
        }
    }
    let e = env.evaluate();
    if !e.success {
        drop(video);
        return Ok(None);
    }
    video.finish()?;
    let frames = state.len() / STATE_DIM;
    debug_assert_eq!(env_state.len(), frames * 7 * n_objects);
    let mut extra = Map::new();
    extra.insert("seed".into(), json!(seed));
    extra.insert("variation".into(), serde_json::to_value(&variation)?);
    extra.insert("split".into(), serde_json::to_value(variation.split())?);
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
        fps: 30,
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
pub fn generate(task: TaskKind, episodes: usize, out: &Path, jobs: usize, overwrite: bool, progress: &(dyn Fn(usize) + Sync)) -> Result<DemoReport, DemoError> {
    let jobs = jobs.max(1);
    let mut writer = DatasetWriter::create(out, dataset_spec(task)?, overwrite)?;
    let staging = writer.partial_dir().join("staging");
    std::fs::create_dir_all(&staging).map_err(|e| DemoError::Sim { task: task.name(), seed: 0, source: Box::new(e) })?;
    // Seeds are claimed in order; claiming stops once the first `episodes` successes are known.
    let max_attempts = (episodes * 3) as u64;
    let next = AtomicU64::new(0);
    let successes = AtomicUsize::new(0);
    let done: Mutex<BTreeMap<u64, Option<Staged>>> = Mutex::new(BTreeMap::new());
    let started = Instant::now();
    let first_error: Mutex<Option<DemoError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                let mut seed = 0;
                let run = |seed: &mut u64| -> Result<(), Boxed> {
                    let mut env = Env::new(task, ObsMode::Rgb)?;
                    let mut agent = ExpertAgent(Expert::new(wbwam_robot::builtin::model_by_name("g1-hw").expect("built in")?));
                    loop {
                        if successes.load(Ordering::SeqCst) >= episodes || first_error.lock().expect("lock").is_some() {
                            return Ok(());
                        }
                        *seed = next.fetch_add(1, Ordering::SeqCst);
                        if *seed >= max_attempts {
                            return Ok(());
                        }
                        let staged = record(task, *seed, &mut env, &mut agent, &staging)?;
                        let mut map = done.lock().expect("lock");
                        map.insert(*seed, staged);
                        // Successes among the contiguous prefix of finished seeds decide when to stop.
                        let mut n = 0;
                        for (k, (&sd, st)) in map.iter().enumerate() {
                            if sd != k as u64 {
                                break;
                            }
                            n += usize::from(st.is_some());
                        }
                        successes.store(n, Ordering::SeqCst);
                        progress(n.min(episodes));
                    }
                };
                if let Err(source) = run(&mut seed) {
                    first_error.lock().expect("lock").get_or_insert(DemoError::Sim { task: task.name(), seed, source });
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let map = done.into_inner().expect("lock");
    let attempted = map.len();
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
            None => failed += 1,
        }
    }
    let _ = std::fs::remove_dir_all(&staging);
    if kept < episodes {
        return Err(DemoError::TooFewSuccesses { task: task.name(), kept, attempted, wanted: episodes });
    }
    let summary = writer.finish()?;
    Ok(DemoReport { bytes: dir_size(&summary.root), root: summary.root, episodes: kept, attempted, failed, frames, seconds: started.elapsed().as_secs_f64(), jobs })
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

/// The `action` column of every episode of a demonstration dataset, in episode order.
pub fn read_actions(root: &Path) -> Result<Vec<Vec<[f64; ACTION_DIM]>>, DemoError> {
    let info = read_lerobot_info(root)?;
    let mut out = Vec::new();
    for ep in wbwam_robot::lerobot::list_lerobot_episodes(root)? {
        let path = info.episode_path(ep)?;
        let cols = read_lerobot_columns(&path)?;
        let Some((dim, values)) = cols.float32.get("action") else {
            return Err(DemoError::Actions { path, reason: "no action column".into() });
        };
        if *dim != ACTION_DIM {
            return Err(DemoError::Actions { path, reason: format!("action has {dim} values per frame, the interface has {ACTION_DIM}") });
        }
        out.push(values.chunks_exact(ACTION_DIM).map(|r| std::array::from_fn(|i| r[i] as f64)).collect());
    }
    Ok(out)
}
