//! The evaluator: rollouts from the committed evaluation states, scored by milestones.
//!
//! The paper's cadence is the default: the policy is queried for an action chunk, the first
//! `replan_every` rows ([`CHUNK_ROWS`]) run at 30 Hz, then it is queried again. Built-in baselines:
//! the scripted expert (the ceiling; it is privileged and replans every frame), replay
//! (demonstration `k`'s actions run open-loop from evaluation state `k`), static (hold the starting
//! pose; the floor), and any [`wbwam_policy::Policy`] (in process, or an openpi-style server
//! through [`wbwam_policy::WebsocketPolicy`]), which sees only the image, proprioception (with its
//! motion history, the states of the last 16 control frames, which the environment records every
//! frame whatever `replan_every` is) and instruction.
//!
//! The camera is rendered only where an image is looked at: every frame of a rollout that is
//! recorded as MP4, otherwise only the frames the policy is queried on. Rendering and encoding
//! are 70 % of a Stage II rollout's time (224 x 224 llvmpipe, OpenH264). The physics is the same
//! either way, but llvmpipe's image of a frame can differ by one level in a few pixels with what
//! it rendered before (box-transfer state 0, frame 160: 4 of 150,528 values), and a closed loop
//! can amplify that; so a recorded rollout may diverge from an unrecorded one. Every command is
//! reproducible; compare policies under the same `videos` setting.

use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;
use wbwam_policy::{Observation as PolicyObservation, Policy, PolicyError, RgbImage};
use wbwam_video::{Mp4Writer, VideoConfig, VideoError};

use crate::action::{Command, ACTION_DIM};
use crate::env::{Env, Observation, SimError, IMAGE_SIZE};
use crate::expert::Expert;
use crate::scene::CONTROL_FPS;
use crate::task::{score, InitState, TaskKind};

/// Rows of an action chunk: one query plans 32 frames (about 1.07 s at 30 Hz), the paper's horizon.
pub const CHUNK_ROWS: usize = 32;

/// A rollout failed.
#[derive(Debug, Error)]
pub enum EvalError {
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The policy failed (or its server did).
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// Writing the rollout video failed.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// A policy answered with no actions.
    #[error("rollout {rollout}: the policy returned an empty action chunk at frame {frame}")]
    EmptyChunk {
        /// Rollout index.
        rollout: usize,
        /// Control frame of the query.
        frame: usize,
    },
    /// A policy answered with NaN or infinity.
    #[error("rollout {rollout}: action row {row}, dimension {dim} is {value} (not finite)")]
    NonFinite {
        /// Rollout index.
        rollout: usize,
        /// Row of the chunk.
        row: usize,
        /// Action dimension.
        dim: usize,
        /// The value.
        value: f32,
    },
    /// An observation lacked the image the caller records.
    #[error("rollout {rollout}: the environment renders no image (state mode) but a video was asked for")]
    NoImage {
        /// Rollout index.
        rollout: usize,
    },
    /// A `--policy` spec names no policy.
    #[error("unknown policy {spec:?}: use expert, static, replay:DATASET_DIR or ws://HOST:PORT")]
    UnknownPolicy {
        /// The spec as given.
        spec: String,
    },
    /// A replay dataset could not be read, or holds no demonstrations.
    #[error("replay {dir}: {reason}")]
    Replay {
        /// The dataset directory.
        dir: PathBuf,
        /// What is wrong.
        reason: Box<crate::demos::DemoError>,
    },
    /// More rollouts asked for than there are committed evaluation states.
    #[error("at most {max} rollouts per task (the committed evaluation states), not {asked}")]
    TooManyRollouts {
        /// Rollouts asked for.
        asked: usize,
        /// [`crate::task::EVAL_STATES`].
        max: usize,
    },
    /// A picture could not be composed or written.
    #[error(transparent)]
    Picture(#[from] wbwam_viz::VizError),
    /// A replay dataset holds no demonstrations.
    #[error("{dir} holds no demonstrations to replay")]
    NothingToReplay {
        /// The dataset directory.
        dir: PathBuf,
    },
    /// Writing a result file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
}

/// Something that produces actions for a rollout.
pub trait Agent {
    /// Prepares for rollout `rollout` (the environment is already reset to its initial state).
    fn reset(&mut self, env: &Env, rollout: usize) -> Result<(), EvalError>;
    /// The next action chunk (at least one row of 34-D actions) for an observation.
    fn chunk(&mut self, obs: &Observation) -> Result<Vec<[f64; ACTION_DIM]>, EvalError>;
    /// Rows of a chunk to execute before querying again (`None`: the caller's cadence).
    fn replan_every(&self) -> Option<usize> {
        None
    }
}

/// The scripted expert: privileged, closed-loop every frame.
pub struct ExpertAgent(pub Expert);

impl Agent for ExpertAgent {
    fn reset(&mut self, env: &Env, _rollout: usize) -> Result<(), EvalError> {
        let (init, layout) = env.layout().ok_or(SimError::NotReset)?;
        self.0.reset(layout, init.robot);
        Ok(())
    }
    fn chunk(&mut self, obs: &Observation) -> Result<Vec<[f64; ACTION_DIM]>, EvalError> {
        Ok(vec![self.0.act(obs)])
    }
    fn replan_every(&self) -> Option<usize> {
        Some(1)
    }
}

/// Holds the pose the robot starts in: default stance, arms at rest, hands open.
pub struct StaticAgent;

impl Agent for StaticAgent {
    fn reset(&mut self, _env: &Env, _rollout: usize) -> Result<(), EvalError> {
        Ok(())
    }
    fn chunk(&mut self, _obs: &Observation) -> Result<Vec<[f64; ACTION_DIM]>, EvalError> {
        Ok(vec![Command::default().to_vector(); CHUNK_ROWS])
    }
}

/// Replays recorded action sequences open-loop: rollout `k` gets sequence `k % n`.
pub struct ReplayAgent {
    episodes: Vec<Vec<[f64; ACTION_DIM]>>,
    current: Vec<[f64; ACTION_DIM]>,
    cursor: usize,
}

impl ReplayAgent {
    /// A replay of these episodes' actions.
    pub fn new(episodes: Vec<Vec<[f64; ACTION_DIM]>>) -> ReplayAgent {
        ReplayAgent { episodes, current: Vec::new(), cursor: 0 }
    }
}

impl Agent for ReplayAgent {
    fn reset(&mut self, _env: &Env, rollout: usize) -> Result<(), EvalError> {
        self.current = self.episodes.get(rollout % self.episodes.len().max(1)).cloned().unwrap_or_default();
        self.cursor = 0;
        Ok(())
    }
    fn chunk(&mut self, _obs: &Observation) -> Result<Vec<[f64; ACTION_DIM]>, EvalError> {
        let end = (self.cursor + CHUNK_ROWS).min(self.current.len());
        let mut rows = self.current[self.cursor..end].to_vec();
        self.cursor = end;
        if rows.is_empty() {
            rows.push(*self.current.last().unwrap_or(&Command::default().to_vector()));
        }
        Ok(rows)
    }
}

/// Any policy speaking the wbwam policy protocol (image, proprioception and its history, instruction in;
/// chunk out).
pub struct PolicyAgent<P: Policy>(pub P, usize);

impl<P: Policy> PolicyAgent<P> {
    /// Wraps a policy.
    pub fn new(policy: P) -> Self {
        PolicyAgent(policy, 0)
    }
}

impl<P: Policy> Agent for PolicyAgent<P> {
    fn reset(&mut self, _env: &Env, rollout: usize) -> Result<(), EvalError> {
        self.0.reset();
        self.1 = rollout;
        Ok(())
    }
    fn chunk(&mut self, obs: &Observation) -> Result<Vec<[f64; ACTION_DIM]>, EvalError> {
        let image = match &obs.image {
            Some(rgb) => Some(RgbImage::new(IMAGE_SIZE, IMAGE_SIZE, rgb.clone())?),
            None => None,
        };
        // The state is the history's newest row: `obs.state` in f32.
        let query = PolicyObservation::from_history(image, &obs.state_history, obs.instruction.clone());
        let chunk = self.0.infer(&query)?;
        if chunk.dim() != ACTION_DIM {
            return Err(PolicyError::ActionShape { key: "actions".into(), shape: vec![chunk.horizon(), chunk.dim()] }.into());
        }
        for (row, r) in chunk.rows().enumerate() {
            if let Some(dim) = r.iter().position(|v| !v.is_finite()) {
                return Err(EvalError::NonFinite { rollout: self.1, row, dim, value: r[dim] });
            }
        }
        Ok(chunk.rows().map(|r| std::array::from_fn(|i| r[i] as f64)).collect())
    }
}

/// One rollout's result.
#[derive(Clone, Debug, Serialize)]
pub struct RolloutResult {
    /// Rollout index (evaluation state index).
    pub rollout: usize,
    /// Seed of its initial state.
    pub seed: u64,
    /// Seen or unseen variation.
    pub split: crate::task::Split,
    /// Points earned.
    pub points: f64,
    /// Time each milestone was reached, s.
    pub milestones: Vec<Option<f64>>,
    /// All milestones reached.
    pub success: bool,
    /// The robot fell.
    pub fell: bool,
    /// Simulated seconds.
    pub sim_seconds: f64,
    /// Wall seconds.
    pub wall_seconds: f64,
    /// Mean and peak pelvis-support force, % of body weight.
    pub support_force_pct: [f64; 2],
    /// Mean and peak pelvis-support torque, N m.
    pub support_torque: [f64; 2],
    /// Planted-foot horizontal travel per second of stance, cm/s.
    pub slip_cm_per_s: f64,
}

/// Runs one rollout from `init` with `replan_every` rows per query. With `frames`, every frame
/// is rendered (rgb mode) and `frames` receives each egocentric image, the initial one included;
/// without, only the frames the agent is queried on are.
pub fn rollout(env: &mut Env, agent: &mut dyn Agent, init: InitState, index: usize, replan_every: usize, mut frames: Option<&mut dyn FnMut(&[u8])>) -> Result<RolloutResult, EvalError> {
    let wall = std::time::Instant::now();
    let seed = init.seed;
    let split = init.variation.split();
    let recording = frames.is_some();
    let mut record = |obs: &Observation| {
        if let (Some(f), Some(img)) = (frames.as_mut(), &obs.image) {
            f(img);
        }
    };
    env.set_images(true);
    let mut obs = env.reset_to(init)?;
    agent.reset(env, index)?;
    record(&obs);
    let every = agent.replan_every().unwrap_or(replan_every).max(1);
    'episode: loop {
        let chunk = agent.chunk(&obs)?;
        if chunk.is_empty() {
            return Err(EvalError::EmptyChunk { rollout: index, frame: obs.frame });
        }
        let rows = chunk.len().min(every);
        for (row, action) in chunk.iter().take(every).enumerate() {
            // The last row's observation is the next query's.
            env.set_images(recording || row + 1 == rows);
            let step = env.step(action)?;
            obs = step.observation;
            record(&obs);
            if step.done {
                break 'episode;
            }
        }
    }
    env.set_images(true);
    let e = env.evaluate()?;
    let weight = env.robot_weight();
    Ok(RolloutResult {
        rollout: index,
        seed,
        split,
        points: e.points,
        milestones: e.milestones.reached.clone(),
        success: e.success,
        fell: e.fell,
        sim_seconds: e.time,
        wall_seconds: wall.elapsed().as_secs_f64(),
        support_force_pct: [100.0 * e.support.force_mean() / weight, 100.0 * e.support.force_peak / weight],
        support_torque: [e.support.torque_mean(), e.support.torque_peak],
        slip_cm_per_s: 100.0 * e.slip / e.stance_time.max(1e-9),
    })
}

/// Which rollouts [`evaluate_task`] records, and where.
#[derive(Clone, Copy, Debug)]
pub struct Videos<'a> {
    /// Folder of the MP4s.
    pub dir: &'a Path,
    /// The policy's name in the file names.
    pub policy: &'a str,
    /// How many rollouts, the first ones, are recorded.
    pub rollouts: usize,
}

/// Runs `rollouts` rollouts of `task` from its committed evaluation states; with `videos`, writes
/// `rollout_KK_{policy}.mp4` (egocentric, 30 fps) for the first `videos.rollouts` of them.
/// `progress(done)` follows along.
pub fn evaluate_task(
    env: &mut Env,
    agent: &mut dyn Agent,
    rollouts: usize,
    replan_every: usize,
    videos: Option<Videos<'_>>,
    progress: &dyn Fn(usize),
) -> Result<Vec<RolloutResult>, EvalError> {
    let mut results = Vec::new();
    for (k, init) in InitState::evaluation(env.task()).into_iter().take(rollouts).enumerate() {
        let mut writer = match videos.filter(|v| k < v.rollouts) {
            Some(v) => {
                let cfg = VideoConfig { width: IMAGE_SIZE as u32, height: IMAGE_SIZE as u32, fps: CONTROL_FPS };
                Some(Mp4Writer::create(&v.dir.join(format!("rollout_{k:02}_{}.mp4", file_safe(v.policy))), cfg)?)
            }
            None => None,
        };
        let recording = writer.is_some();
        let mut video_error = None;
        let mut push = |rgb: &[u8]| {
            if let Some(w) = writer.as_mut() {
                if let Err(e) = w.push_rgb(rgb) {
                    video_error.get_or_insert(e);
                }
            }
        };
        let r = rollout(env, agent, init, k, replan_every, if recording { Some(&mut push) } else { None })?;
        if let Some(e) = video_error {
            return Err(e.into());
        }
        if let Some(w) = writer {
            w.finish()?;
        }
        results.push(r);
        progress(results.len());
    }
    if videos.is_some() && results.is_empty() {
        return Err(EvalError::NoImage { rollout: 0 });
    }
    Ok(results)
}

/// A policy name as a file-name part (`ws://host:8000` -> `ws___host_8000`).
pub fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect()
}

/// Frames of one expert episode, each with its time in seconds.
pub struct Pictures {
    /// Egocentric RGB frames, 224 x 224.
    pub ego: Vec<(f64, Vec<u8>)>,
    /// Frames of the task's overview camera ([`TaskKind::overview_camera`]).
    pub overview: Vec<(f64, Vec<u8>)>,
    /// How the episode scored.
    pub evaluation: crate::env::Evaluation,
}

/// Pictures of one expert episode: egocentric and overview frames every `every` control frames
/// (and the last), with the episode's scoring.
pub fn expert_pictures(task: TaskKind, seed: u64, every: usize, overview: (usize, usize)) -> Result<Pictures, EvalError> {
    let mut env = Env::new(task, crate::env::ObsMode::Rgb)?;
    let model = wbwam_robot::builtin::model_by_name("g1-hw").expect("built in").map_err(SimError::Robot)?;
    let mut agent = ExpertAgent(Expert::new(model));
    let mut obs = env.reset_to(InitState::from_seed(task, seed))?;
    agent.reset(&env, 0)?;
    let (mut ego, mut over) = (Vec::new(), Vec::new());
    let every = every.max(1);
    let mut done = false;
    loop {
        let last = done || agent.0.finished();
        if obs.frame % every == 0 || last {
            let t = obs.frame as f64 / crate::scene::CONTROL_HZ;
            ego.push((t, obs.image.clone().ok_or(EvalError::NoImage { rollout: 0 })?));
            over.push((t, env.render_camera(task.overview_camera(), overview.0, overview.1)?));
        }
        if last {
            break;
        }
        let action = agent.chunk(&obs)?[0];
        let step = env.step(&action)?;
        obs = step.observation;
        done = step.done;
    }
    Ok(Pictures { ego, overview: over, evaluation: env.evaluate()? })
}

/// The per-task summary of a set of rollouts.
#[derive(Clone, Debug, Serialize)]
pub struct TaskSummary {
    /// Task name.
    pub task: &'static str,
    /// Policy name.
    pub policy: String,
    /// Rollouts.
    pub rollouts: usize,
    /// The paper's score, %.
    pub score: f64,
    /// 95 % confidence interval of the score (normal approximation over rollouts), %.
    pub ci95: [f64; 2],
    /// Every rollout's score in evaluation-state order, % (what [`paired_difference`] pairs).
    pub rollout_scores: Vec<f64>,
    /// Score on the seen and on the unseen variations (`None` without such rollouts), %.
    pub score_by_split: [Option<f64>; 2],
    /// Fraction of rollouts that reached each milestone.
    pub milestone_rates: Vec<(String, f64)>,
    /// Mean support force over rollouts, % of body weight; and the largest peak.
    pub support_force_pct: [f64; 2],
    /// Mean slip, cm/s of stance.
    pub slip_cm_per_s: f64,
    /// Falls.
    pub falls: usize,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
}

/// Summarizes rollouts of one task.
pub fn summarize(task: TaskKind, policy: &str, results: &[RolloutResult]) -> TaskSummary {
    let max = task.max_points();
    let points: Vec<f64> = results.iter().map(|r| r.points).collect();
    let s = score(&points, max);
    let n = results.len().max(1) as f64;
    let fractions: Vec<f64> = points.iter().map(|p| 100.0 * p / max).collect();
    let var = fractions.iter().map(|f| (f - s).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let half = 1.96 * (var / n).sqrt();
    let milestone_rates = task
        .milestones()
        .iter()
        .enumerate()
        .map(|(m, (name, _))| (name.to_string(), results.iter().filter(|r| r.milestones[m].is_some()).count() as f64 / n))
        .collect();
    let split_score = |split: crate::task::Split| {
        let p: Vec<f64> = results.iter().filter(|r| r.split == split).map(|r| r.points).collect();
        (!p.is_empty()).then(|| score(&p, max))
    };
    let sim: f64 = results.iter().map(|r| r.sim_seconds).sum();
    let wall: f64 = results.iter().map(|r| r.wall_seconds).sum();
    TaskSummary {
        task: task.name(),
        policy: policy.to_string(),
        rollouts: results.len(),
        score: s,
        ci95: [(s - half).max(0.0), (s + half).min(100.0)],
        rollout_scores: fractions,
        score_by_split: [split_score(crate::task::Split::Seen), split_score(crate::task::Split::Unseen)],
        milestone_rates,
        support_force_pct: [results.iter().map(|r| r.support_force_pct[0]).sum::<f64>() / n, results.iter().map(|r| r.support_force_pct[1]).fold(0.0, f64::max)],
        slip_cm_per_s: results.iter().map(|r| r.slip_cm_per_s).sum::<f64>() / n,
        falls: results.iter().filter(|r| r.fell).count(),
        real_time_factor: sim / wall.max(1e-9),
    }
}

/// The paired difference of two policies' scores on the same evaluation states: the mean of
/// `b - a` over states, with its 95 % interval (normal approximation over the pairs), %.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PairedDifference {
    /// Task name, or `average` over tasks.
    pub task: String,
    /// States paired.
    pub pairs: usize,
    /// Mean of `b - a`, % points.
    pub mean: f64,
    /// Its 95 % interval.
    pub ci95: [f64; 2],
}

/// Errors of [`paired_difference`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PairError {
    /// One side has no per-rollout scores (an `eval-*.json` written before they were kept).
    #[error("{task}: {policy} has no per-rollout scores (rerun its `wbwam sim eval`)")]
    NoRolloutScores { task: String, policy: String },
    /// A task of `b` is not in `a`.
    #[error("{task}: evaluated for {b} but not for {a}")]
    MissingTask { task: String, a: String, b: String },
}

/// The part of a [`TaskSummary`] that [`paired_difference`] reads, as `eval-*.json` holds it.
#[derive(Clone, Debug, serde::Deserialize, PartialEq)]
pub struct ScoredTask {
    /// Task name.
    pub task: String,
    /// Policy name.
    pub policy: String,
    /// Every rollout's score in evaluation-state order, % (empty in files written before it was
    /// kept).
    #[serde(default)]
    pub rollout_scores: Vec<f64>,
}

impl From<&TaskSummary> for ScoredTask {
    fn from(s: &TaskSummary) -> ScoredTask {
        ScoredTask { task: s.task.into(), policy: s.policy.clone(), rollout_scores: s.rollout_scores.clone() }
    }
}

/// `b - a` per task on the states both evaluated (the first `min(n_a, n_b)`: both start at state
/// 0), then the `average` over tasks (the mean of the task means; its variance the mean of the
/// tasks' variances over the task count).
pub fn paired_difference(a: &[ScoredTask], b: &[ScoredTask]) -> Result<Vec<PairedDifference>, PairError> {
    let mut rows = Vec::new();
    let mut var_sum = 0.0;
    for tb in b {
        let ta = a.iter().find(|t| t.task == tb.task).ok_or_else(|| PairError::MissingTask { task: tb.task.clone(), a: a.first().map_or(String::new(), |t| t.policy.clone()), b: tb.policy.clone() })?;
        for t in [ta, tb] {
            if t.rollout_scores.is_empty() {
                return Err(PairError::NoRolloutScores { task: t.task.clone(), policy: t.policy.clone() });
            }
        }
        let d: Vec<f64> = ta.rollout_scores.iter().zip(&tb.rollout_scores).map(|(x, y)| y - x).collect();
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let var_mean = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0) / n;
        var_sum += var_mean;
        let half = 1.96 * var_mean.sqrt();
        rows.push(PairedDifference { task: tb.task.clone(), pairs: d.len(), mean, ci95: [mean - half, mean + half] });
    }
    if rows.len() > 1 {
        let k = rows.len() as f64;
        let mean = rows.iter().map(|r| r.mean).sum::<f64>() / k;
        let half = 1.96 * (var_sum / (k * k)).sqrt();
        rows.push(PairedDifference { task: "average".into(), pairs: rows.iter().map(|r| r.pairs).sum(), mean, ci95: [mean - half, mean + half] });
    }
    Ok(rows)
}

/// The agent a `--policy` spec names, with its name for reports: `expert` (the privileged scripted
/// expert), `static` (holds the pose), `replay:DATASET_DIR` (a demonstration dataset's actions
/// open-loop; `{task}` in the path becomes the task's name) or `ws://HOST:PORT` (an openpi-style
/// policy server).
pub fn agent_from_spec(task: TaskKind, spec: &str) -> Result<(Box<dyn Agent>, String), EvalError> {
    if spec == "expert" {
        let model = wbwam_robot::builtin::model_by_name("g1-hw").expect("g1-hw is built in").map_err(SimError::Robot)?;
        return Ok((Box::new(ExpertAgent(Expert::new(model))), "expert".into()));
    }
    if spec == "static" {
        return Ok((Box::new(StaticAgent), "static".into()));
    }
    if let Some(dir) = spec.strip_prefix("replay:") {
        let dir = PathBuf::from(dir.replace("{task}", task.name()));
        let episodes = crate::demos::read_actions(&dir, task).map_err(|e| EvalError::Replay { dir: dir.clone(), reason: Box::new(e) })?;
        if episodes.is_empty() {
            return Err(EvalError::NothingToReplay { dir });
        }
        return Ok((Box::new(ReplayAgent::new(episodes)), "replay".into()));
    }
    if spec.starts_with("ws://") {
        let client = wbwam_policy::WebsocketPolicy::connect(spec, wbwam_policy::ConnectOptions::default())?;
        return Ok((Box::new(PolicyAgent::new(client)), spec.to_string()));
    }
    Err(EvalError::UnknownPolicy { spec: spec.to_string() })
}

/// The evaluation table (Markdown) of task summaries.
pub fn summary_table(rows: &[TaskSummary]) -> String {
    use std::fmt::Write as _;
    let split = |score: Option<f64>| score.map_or("-".into(), |s| format!("{s:.1}"));
    let mut out = String::from(
        "| task | policy | rollouts | score % | 95 % CI | seen / unseen % | milestones reached | support force mean / peak (% weight) | slip (cm/s) | falls | real-time factor |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in rows {
        let m: Vec<String> = s.milestone_rates.iter().map(|(n, r)| format!("{n} {:.0}%", 100.0 * r)).collect();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.1} | {:.1}-{:.1} | {} / {} | {} | {:.1} / {:.1} | {:.2} | {} | {:.1} |",
            s.task,
            s.policy,
            s.rollouts,
            s.score,
            s.ci95[0],
            s.ci95[1],
            split(s.score_by_split[0]),
            split(s.score_by_split[1]),
            m.join(", "),
            s.support_force_pct[0],
            s.support_force_pct[1],
            s.slip_cm_per_s,
            s.falls,
            s.real_time_factor
        );
    }
    out
}

/// Evaluates the policy `spec` ([`agent_from_spec`]) on the first `rollouts` committed states of
/// `task`: an egocentric MP4 for each of the first `options.videos` rollouts in `out/TASK/`, and
/// `rollouts-POLICY.json` there; returns the task's summary. `progress` gets the policy's name and the rollouts done.
pub fn evaluate_policy(task: TaskKind, rollouts: usize, spec: &str, options: EvalOptions, out: &Path, progress: &dyn Fn(&str, usize)) -> Result<TaskSummary, EvalError> {
    let (agent, name) = agent_from_spec(task, spec)?;
    evaluate_agent(task, rollouts, agent, &name, options, out, progress)
}

/// How [`evaluate_agent`] runs.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Control steps executed from each chunk before the next query.
    pub replan_every: usize,
    /// How many rollouts of each task, the first ones, are written as egocentric MP4s.
    pub videos: usize,
    /// Render the egocentric camera for the agent (a vision policy needs it).
    pub images: bool,
}

/// [`evaluate_policy`] for an agent built by the caller (an in-process model), named `name`.
pub fn evaluate_agent(task: TaskKind, rollouts: usize, mut agent: Box<dyn Agent>, name: &str, options: EvalOptions, out: &Path, progress: &dyn Fn(&str, usize)) -> Result<TaskSummary, EvalError> {
    if rollouts > crate::task::EVAL_STATES {
        return Err(EvalError::TooManyRollouts { asked: rollouts, max: crate::task::EVAL_STATES });
    }
    let (replan_every, name) = (options.replan_every, name.to_string());
    let video = options.videos > 0;
    let mut env = Env::new(task, if video || options.images { crate::env::ObsMode::Rgb } else { crate::env::ObsMode::State })?;
    let dir = out.join(task.name());
    std::fs::create_dir_all(&dir).map_err(|source| EvalError::Io { path: dir.clone(), source })?;
    let videos = video.then_some(Videos { dir: &dir, policy: &name, rollouts: options.videos });
    let results = evaluate_task(&mut env, agent.as_mut(), rollouts, replan_every, videos, &|n| progress(&name, n))?;
    write_json(&dir.join(format!("rollouts-{}.json", file_safe(&name))), &results)?;
    Ok(summarize(task, &name, &results))
}

/// Writes `eval-POLICY.json` (the summaries of one policy's tasks) into `out`; returns its path.
pub fn write_summaries(out: &Path, summaries: &[TaskSummary]) -> Result<PathBuf, EvalError> {
    let policy = summaries.first().map_or("none", |s| s.policy.as_str());
    let path = out.join(format!("eval-{}.json", file_safe(policy)));
    write_json(&path, summaries)?;
    Ok(path)
}

/// Pretty JSON written atomically.
fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), EvalError> {
    let io = |source| EvalError::Io { path: path.to_path_buf(), source };
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| io(std::io::Error::other(e)))?;
    wbwam_atomic::write(path, &bytes).map_err(|e| io(e.source))
}

/// The expert's pictures of one seed written into `out`: `ego.png` (the egocentric view) and
/// `filmstrip.png` (the task's overview camera); returns the episode's scoring line.
pub fn write_expert_views(task: TaskKind, seed: u64, out: &Path) -> Result<String, EvalError> {
    use wbwam_viz::grid::{image_grid, Tile};
    let pictures = expert_pictures(task, seed, 45, (320, 240))?;
    std::fs::create_dir_all(out).map_err(|source| EvalError::Io { path: out.to_path_buf(), source })?;
    let ego_size = (IMAGE_SIZE as u32, IMAGE_SIZE as u32);
    for (name, frames, (width, height), columns) in [("ego.png", &pictures.ego, ego_size, 6), ("filmstrip.png", &pictures.overview, (320, 240), 5)] {
        let tiles: Vec<Tile> = frames.iter().map(|(t, rgb)| Tile { rgb, width, height, label: format!("{t:.1} s") }).collect();
        wbwam_viz::save_png(&image_grid(&tiles, columns)?, &out.join(name))?;
    }
    let e = &pictures.evaluation;
    let reached: Vec<String> = task
        .milestones()
        .iter()
        .zip(&e.milestones.reached)
        .map(|((n, _), r)| r.map_or(format!("{n} not reached"), |t| format!("{n} at {t:.1} s")))
        .collect();
    Ok(format!("{} seed {seed}: {} / {} points ({}){}", task.name(), e.points, task.max_points(), reached.join(", "), if e.fell { ", fell" } else { "" }))
}

/// Writes the self-contained MJCF of `task`'s scene at `seed` to `out` (creating its folder);
/// returns the seed's instruction.
pub fn write_scene(task: TaskKind, seed: u64, out: &Path) -> Result<String, EvalError> {
    let layout = crate::task::Layout::new(&InitState::from_seed(task, seed));
    let xml = crate::scene::build_scene(&layout.scene).map_err(SimError::from)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| EvalError::Io { path: dir.to_path_buf(), source })?;
    }
    wbwam_atomic::write(out, xml.as_bytes()).map_err(|e| EvalError::Io { path: e.path, source: e.source })?;
    Ok(layout.instruction)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(points: f64, reached: Vec<Option<f64>>) -> RolloutResult {
        RolloutResult {
            rollout: 0,
            seed: 0,
            split: crate::task::Split::Seen,
            points,
            milestones: reached,
            success: false,
            fell: false,
            sim_seconds: 10.0,
            wall_seconds: 2.0,
            support_force_pct: [10.0, 30.0],
            support_torque: [1.0, 2.0],
            slip_cm_per_s: 1.0,
        }
    }

    #[test]
    fn summary_score_rates_and_interval() {
        let mut rs = vec![result(15.0, vec![Some(1.0), Some(2.0), Some(3.0)]), result(5.0, vec![Some(1.0), None, None]), result(0.0, vec![None, None, None])];
        rs[2].split = crate::task::Split::Unseen;
        let s = summarize(TaskKind::BoxTransfer, "t", &rs);
        assert!((s.score - 100.0 * 20.0 / 45.0).abs() < 1e-9);
        assert_eq!(s.milestone_rates[0].1, 2.0 / 3.0);
        assert_eq!(s.milestone_rates[2].1, 1.0 / 3.0);
        // Per-rollout scores 100, 33.3, 0: sample sd 50.9, half-width 1.96 * 50.9 / sqrt(3) = 57.6,
        // clipped to [0, 100].
        assert!((s.ci95[1] - 100.0).abs() < 1e-9);
        assert!(s.ci95[0] == 0.0);
        assert!((s.real_time_factor - 5.0).abs() < 1e-12);
        assert!((s.score_by_split[0].unwrap() - 100.0 * 20.0 / 30.0).abs() < 1e-9);
        assert_eq!(s.score_by_split[1], Some(0.0));
        // Scores 60, 40, 60, 40 of 15 points: mean 50, sample sd 11.547, half-width 11.316.
        let rs: Vec<RolloutResult> = [9.0, 6.0, 9.0, 6.0].iter().map(|&p| result(p, vec![Some(1.0), None, None])).collect();
        let s = summarize(TaskKind::BoxTransfer, "t", &rs);
        assert!((s.score - 50.0).abs() < 1e-9);
        assert!((s.ci95[0] - (50.0 - 11.316_065)).abs() < 1e-4, "{:?}", s.ci95);
        assert!((s.ci95[1] - (50.0 + 11.316_065)).abs() < 1e-4);
        assert_eq!(s.rollout_scores, vec![60.0, 40.0, 60.0, 40.0]);
    }

    #[test]
    fn paired_difference_pairs_states_and_averages_tasks() {
        let summary = |task: TaskKind, policy: &str, points: &[f64]| {
            let rs: Vec<RolloutResult> = points.iter().map(|&p| result(p, vec![Some(1.0), None, None])).collect();
            let mut s = ScoredTask::from(&summarize(TaskKind::BoxTransfer, policy, &rs));
            s.task = task.name().into();
            s
        };
        // Box transfer (15 points): b gains 20, 40, 0 % points on three states: mean 20, sample
        // sd 20, half-width 1.96 * 20 / sqrt(3) = 22.632.
        let a = vec![summary(TaskKind::BoxTransfer, "a", &[3.0, 6.0, 9.0]), summary(TaskKind::ToyPickup, "a", &[0.0, 0.0])];
        let b = vec![summary(TaskKind::BoxTransfer, "b", &[6.0, 12.0, 9.0]), summary(TaskKind::ToyPickup, "b", &[3.0, 3.0])];
        let d = paired_difference(&a, &b).unwrap();
        assert_eq!(d.len(), 3);
        assert!((d[0].mean - 20.0).abs() < 1e-9 && (d[0].ci95[1] - 42.632).abs() < 1e-3, "{:?}", d[0]);
        // Toy pickup: +20 on both states, no spread.
        assert!((d[1].mean - 20.0).abs() < 1e-9 && d[1].ci95 == [20.0, 20.0]);
        // The average: mean 20, variance (20^2 / 3 + 0) / 4, half-width 1.96 * 5.7735 = 11.316.
        assert_eq!((d[2].task.as_str(), d[2].pairs), ("average", 5));
        assert!((d[2].ci95[1] - 31.316).abs() < 1e-3, "{:?}", d[2]);
        // Swapping the sides flips the sign.
        assert!((paired_difference(&b, &a).unwrap()[0].mean + 20.0).abs() < 1e-9);
        let mut old = a.clone();
        old[0].rollout_scores.clear();
        assert!(matches!(paired_difference(&old, &b), Err(PairError::NoRolloutScores { .. })));
        assert!(matches!(paired_difference(&a[..1], &b), Err(PairError::MissingTask { .. })));
    }
}
