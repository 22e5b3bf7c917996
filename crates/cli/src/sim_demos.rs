//! `wbwam sim demos`: scripted expert demonstrations written as a LeRobot v2.1 dataset.
//!
//! Workers (one thread per core, each with its own MuJoCo model, renderer and encoder) claim seeds
//! 0, 1, 2, ... in order and run the expert on each, recording per frame the observation (state,
//! object poses, egocentric image) and the action taken from it. Failed episodes are counted and
//! dropped. The dataset takes the first N successful seeds in seed order, so the result does not
//! depend on scheduling; episodes are staged beside the output and moved in by the writer.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Map};
use wbwam_robot::lerobot::{read_lerobot_columns, read_lerobot_info, DatasetSpec, DatasetWriter, EpisodeRecord, FeatureSpec, ImageStats, VideoFile};
use wbwam_sim::action::{ACTION_DIM, NAMES};
use wbwam_sim::env::{Env, ObsMode, IMAGE_SIZE, STATE_DIM};
use wbwam_sim::eval::{Agent, ExpertAgent};
use wbwam_sim::expert::Expert;
use wbwam_sim::scene::g1_joints;
use wbwam_sim::task::{InitState, Layout, TaskKind};
use wbwam_video::{Mp4Writer, VideoConfig};

/// The video feature's key.
pub const EGO_KEY: &str = "observation.images.ego";

/// Arguments of `wbwam sim demos`.
#[derive(clap::Args)]
pub struct DemosArgs {
    /// Task name (see `sim scene`).
    pub task: String,
    /// Successful episodes to write.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Output dataset directory (LeRobot v2.1).
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
}

struct Staged {
    record: EpisodeRecord,
}

/// Records one expert episode; `None` when the expert failed (no success before the time limit or a fall).
fn record(task: TaskKind, seed: u64, env: &mut Env, agent: &mut ExpertAgent, staging: &Path) -> Result<Option<Staged>> {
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
        let image = obs.image.as_deref().context("rgb observation expected")?;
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

fn spec(task: TaskKind) -> Result<DatasetSpec> {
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

/// Runs `wbwam sim demos`.
pub fn run(args: &DemosArgs) -> Result<()> {
    let task = TaskKind::parse(&args.task).with_context(|| format!("unknown task {:?}", args.task))?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let spec = spec(task)?;
    let mut writer = DatasetWriter::create(&args.out, spec, args.overwrite)?;
    let staging = writer.partial_dir().join("staging");
    std::fs::create_dir_all(&staging).with_context(|| format!("cannot create {}", staging.display()))?;
    // Seeds are claimed in order; claiming stops once the first `episodes` successes are known.
    let max_attempts = (args.episodes * 3) as u64;
    let next = AtomicU64::new(0);
    let successes = AtomicUsize::new(0);
    let done: Mutex<BTreeMap<u64, Option<Staged>>> = Mutex::new(BTreeMap::new());
    let bar = ProgressBar::new(args.episodes as u64);
    bar.set_style(ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} demos {elapsed} (eta {eta})").expect("static template").progress_chars("=> "));
    bar.set_prefix(task.name());
    let started = Instant::now();
    let first_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                let run = || -> Result<()> {
                    let mut env = Env::new(task, ObsMode::Rgb)?;
                    let mut agent = ExpertAgent(Expert::new(wbwam_robot::builtin::model_by_name("g1-hw").expect("built in")?));
                    loop {
                        if successes.load(Ordering::SeqCst) >= args.episodes || first_error.lock().expect("lock").is_some() {
                            return Ok(());
                        }
                        let seed = next.fetch_add(1, Ordering::SeqCst);
                        if seed >= max_attempts {
                            return Ok(());
                        }
                        let staged = record(task, seed, &mut env, &mut agent, &staging).with_context(|| format!("{} seed {seed}", task.name()))?;
                        let mut map = done.lock().expect("lock");
                        map.insert(seed, staged);
                        // Successes among the contiguous prefix of finished seeds decide when to stop.
                        let mut n = 0;
                        for (k, (&sd, st)) in map.iter().enumerate() {
                            if sd != k as u64 {
                                break;
                            }
                            n += usize::from(st.is_some());
                        }
                        successes.store(n, Ordering::SeqCst);
                        bar.set_position(n.min(args.episodes) as u64);
                    }
                };
                if let Err(e) = run() {
                    first_error.lock().expect("lock").get_or_insert(e);
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let map = done.into_inner().expect("lock");
    let attempted = map.len();
    let mut kept = 0;
    let mut failed = 0;
    let mut frames = 0;
    for (_, staged) in map {
        match staged {
            Some(st) if kept < args.episodes => {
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
    if kept < args.episodes {
        bail!("the expert succeeded in only {kept} of {attempted} {} episodes; {} were asked for", task.name(), args.episodes);
    }
    let summary = writer.finish()?;
    let secs = started.elapsed().as_secs_f64();
    let bytes = dir_size(&summary.root);
    let scored = kept + failed;
    println!(
        "{}: {kept} demonstrations ({frames} frames, {:.1} min of motion) in {:.1} s with {jobs} workers: {:.1} episodes/min, {:.0} frames/s",
        task.name(),
        frames as f64 / 30.0 / 60.0,
        secs,
        attempted as f64 / secs * 60.0,
        frames as f64 / secs
    );
    println!(
        "expert success {kept}/{scored} seeds tried ({:.1} %), {failed} failed episodes not written; dataset {:.1} MB ({:.1} MB per 100 episodes) at {}",
        100.0 * kept as f64 / scored.max(1) as f64,
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 * 100.0 / kept as f64,
        summary.root.display()
    );
    Ok(())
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
pub fn read_actions(root: &Path, task: TaskKind) -> Result<Vec<Vec<[f64; ACTION_DIM]>>> {
    let info = read_lerobot_info(root)?;
    let mut out = Vec::new();
    for ep in wbwam_robot::lerobot::list_lerobot_episodes(root)? {
        let path = info.episode_path(ep)?;
        let cols = read_lerobot_columns(&path)?;
        let (dim, values) = cols.float32.get("action").with_context(|| format!("{} has no action column", path.display()))?;
        if *dim != ACTION_DIM {
            bail!("{}: action has {dim} values per frame, the {} interface has {ACTION_DIM}", path.display(), task.name());
        }
        out.push(values.chunks_exact(ACTION_DIM).map(|r| std::array::from_fn(|i| r[i] as f64)).collect());
    }
    Ok(out)
}
