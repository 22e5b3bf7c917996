//! `wbwam adapter ...`: the per-robot adapter G_e (robot joint state -> the 63-D motion space).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_adapter::eval::{evaluate, EvalOptions, MAX_NEIGHBOURS};
use wbwam_adapter::pairs::PairSet;
use wbwam_adapter::train::{train, Event, TrainConfig};
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::CanonicalMotion;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::humanoid::{canonical_joint_name, read_joint_npz, read_unitree_csv, JointStateMotion};
use wbwam_robot::lerobot_motion::read_lerobot_episode;
use wbwam_robot::retarget::canonical_root_from_robot;

/// The `wbwam adapter` subcommands.
#[derive(clap::Subcommand)]
pub enum AdapterCmd {
    /// The external check: G_e on a robot clip against the motion library's canonicalization of
    /// the human capture of the same clip (frame for frame), MPJRE in degrees.
    Check {
        /// Checkpoint directory (RUN/checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The robot clip (Unitree CSV, joint npz).
        #[arg(long)]
        robot_motion: PathBuf,
        /// Frame rate of a CSV robot clip.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// The human capture of the same clip (any file the motion library reads).
        #[arg(long)]
        human: PathBuf,
        #[command(flatten)]
        rig: crate::RigArgs,
    },
    /// Make training pairs: retarget every human sequence of a corpus onto the robot (GMR-style
    /// IK, canonical path) and store (joint state, 63-D) per frame, split as the corpus is.
    Pairs {
        /// Corpus built by `wbwam corpus build`.
        #[arg(long)]
        corpus: PathBuf,
        /// Robot (built in: g1).
        #[arg(long, default_value = "g1")]
        robot: String,
        /// Corpus sources to leave out (default: lafan1, kept for the external check).
        #[arg(long, value_delimiter = ',', default_value = "lafan1")]
        exclude: Vec<String>,
        /// Output pair store.
        #[arg(long)]
        out: PathBuf,
    },
    /// Train G_e on a pair store; writes OUT/metrics.jsonl and OUT/checkpoint.
    Train {
        /// Robot the pairs are for (must match the store's pairs.json).
        #[arg(long)]
        robot: String,
        /// Pair store (written by wbwam_adapter::pairs::write_pairs).
        #[arg(long)]
        pairs: PathBuf,
        /// Run directory.
        #[arg(long)]
        out: PathBuf,
        /// Optimizer steps.
        #[arg(long, default_value_t = TrainConfig::default().steps)]
        steps: u64,
        /// Frames per step.
        #[arg(long, default_value_t = TrainConfig::default().batch)]
        batch: usize,
        /// Peak learning rate (cosine decay to 0).
        #[arg(long, default_value_t = TrainConfig::default().lr)]
        lr: f32,
        /// Seed of the initialization and the batch draws.
        #[arg(long, default_value_t = TrainConfig::default().seed)]
        seed: u64,
        /// Steps between held-out checks.
        #[arg(long, default_value_t = TrainConfig::default().eval_every)]
        eval_every: u64,
    },
    /// MPJRE of a checkpoint on the held-out pairs, beside the mean pose and nearest neighbour.
    Eval {
        /// Checkpoint directory (RUN/checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Pair store.
        #[arg(long)]
        pairs: PathBuf,
        /// Print the full report as JSON instead of the tables.
        #[arg(long)]
        json: bool,
        /// Most training frames the nearest-neighbour baseline searches (spread evenly).
        #[arg(long, default_value_t = MAX_NEIGHBOURS)]
        max_neighbours: usize,
        /// Score at most this many held-out frames (spread evenly); default all.
        #[arg(long)]
        max_frames: Option<usize>,
    },
    /// Map a robot motion to the 63-D space: Unitree CSV (.csv, .csv.gz), joint npz (.npz) or a
    /// LeRobot v2.1 dataset directory; writes a canonical .npz.
    Apply {
        /// Checkpoint directory (RUN/checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The robot motion.
        input: PathBuf,
        /// Output canonical .npz (poses, root_orient, trans, fps, ...).
        #[arg(long)]
        out: PathBuf,
        /// Frame rate of a CSV input (the CSV does not store it).
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Episode of a LeRobot dataset input.
        #[arg(long, default_value_t = 0)]
        episode: usize,
    },
}

/// Runs a `wbwam adapter` subcommand.
pub fn run(cmd: AdapterCmd) -> Result<()> {
    match cmd {
        AdapterCmd::Check { checkpoint, robot_motion, fps, human, rig } => check_cmd(&checkpoint, &robot_motion, fps, &human, &rig),
        AdapterCmd::Pairs { corpus, robot, exclude, out } => pairs_cmd(&corpus, &robot, &exclude, &out),
        AdapterCmd::Train { robot, pairs, out, steps, batch, lr, seed, eval_every } => {
            let config = TrainConfig { steps, batch, lr, seed, eval_every, ..TrainConfig::default() };
            train_cmd(&robot, &pairs, &out, &config)
        }
        AdapterCmd::Eval { checkpoint, pairs, json, max_neighbours, max_frames } => {
            eval_cmd(&checkpoint, &pairs, json, &EvalOptions { max_neighbours, max_heldout_frames: max_frames })
        }
        AdapterCmd::Apply { checkpoint, input, out, fps, episode } => apply_cmd(&checkpoint, &input, &out, fps, episode),
    }
}

fn open_pairs(dir: &Path) -> Result<PairSet> {
    PairSet::open(dir).with_context(|| format!("opening pair store {}", dir.display()))
}

fn load_checkpoint(dir: &Path) -> Result<AdapterCheckpoint> {
    AdapterCheckpoint::load(dir).with_context(|| format!("loading adapter checkpoint {}", dir.display()))
}

fn train_cmd(robot: &str, pairs_dir: &Path, out: &Path, config: &TrainConfig) -> Result<()> {
    let pairs = open_pairs(pairs_dir)?;
    let s = &pairs.info().summary;
    println!(
        "adapter: robot {}, d_e {}, {} train / {} held-out frames; {} steps of {} frames, lr {:.1e}",
        s.robot, s.d_e, s.train.frames, s.heldout.frames, config.steps, config.batch, config.lr
    );
    let bar = ProgressBar::new(config.steps);
    bar.set_style(
        ProgressStyle::with_template("train [{bar:30}] {pos}/{len} steps {msg} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let summary = train(&pairs, robot, config, out, &mut |e| match e {
        Event::Step(r) => {
            bar.set_position(r.step);
            bar.set_message(format!("loss {:.4} lr {:.2e}", r.loss, r.lr));
        }
        Event::Heldout(h) => {
            let line = format!("  step {:>6}: held-out loss {:.4}, MPJRE {:.2} deg on {} frames", h.step, h.heldout_loss, h.heldout_mpjre_deg, h.frames);
            bar.suspend(|| println!("{line}"));
        }
        Event::Checkpoint(_) => {}
    })
    .with_context(|| format!("training on {}", pairs_dir.display()))?;
    bar.finish_and_clear();
    println!(
        "adapter: {} steps in {:.1} s ({} parameters), final loss {:.4}, held-out MPJRE {:.2} deg; checkpoint {}, metrics {}",
        summary.steps,
        summary.seconds,
        summary.parameters,
        summary.final_loss,
        summary.heldout.heldout_mpjre_deg,
        summary.checkpoint.display(),
        summary.metrics.display()
    );
    Ok(())
}

fn eval_cmd(ck_dir: &Path, pairs_dir: &Path, json: bool, opts: &EvalOptions) -> Result<()> {
    let ck = load_checkpoint(ck_dir)?;
    let pairs = open_pairs(pairs_dir)?;
    let report = evaluate(&ck, &pairs, opts).with_context(|| format!("evaluating {} on {}", ck_dir.display(), pairs_dir.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("checkpoint {} (step {}), pairs {}", ck_dir.display(), report.checkpoint_step, pairs_dir.display());
        print!("{}", report.table());
        println!();
        print!("{}", report.joint_table());
    }
    Ok(())
}

/// Reads a robot motion by its form: a directory is a LeRobot dataset, `.npz` a joint npz, anything
/// else a Unitree CSV whose joint columns are the adapter's joints in order.
fn read_motion(input: &Path, joint_names: &[String], fps: f64, episode: usize) -> Result<JointStateMotion> {
    let name = input.to_string_lossy().to_ascii_lowercase();
    let motion = if input.is_dir() {
        read_lerobot_episode(input, episode)?
    } else if name.ends_with(".npz") {
        read_joint_npz(input)?
    } else {
        read_unitree_csv(input, joint_names, fps)?
    };
    Ok(motion)
}

fn apply_cmd(ck_dir: &Path, input: &Path, out: &Path, fps: f64, episode: usize) -> Result<()> {
    let ck = load_checkpoint(ck_dir)?;
    let motion = read_motion(input, ck.joint_names(), fps, episode).with_context(|| format!("reading robot motion {}", input.display()))?;
    // Names are matched by their model form (`kLeftHipPitch` = `left_hip_pitch_joint`), each input
    // column renamed to the checkpoint's spelling of the same joint.
    let names: Vec<String> = motion
        .joint_names
        .iter()
        .map(|n| {
            let c = canonical_joint_name(n);
            ck.joint_names().iter().find(|j| canonical_joint_name(j) == c).cloned().unwrap_or_else(|| n.clone())
        })
        .collect();
    let dof: Vec<f32> = motion.dof_pos.iter().map(|&v| v as f32).collect();
    let poses = ck.apply_named(&names, &dof).with_context(|| format!("applying G_e to {}", input.display()))?;
    let frames = poses.len() / POSE_DIM;
    // The root rides beside the 63-D: from the robot's floating base when the file has one and the
    // robot is built in, else zero (the note below says so).
    let spec = RobotSpec::builtin(&ck.config.robot).ok();
    let (root_orient, trans, root_note) = match (&motion.root_pos, &motion.root_quat, &spec) {
        (Some(pos), Some(quat), Some(spec)) => {
            let mut ro = Vec::with_capacity(frames * 3);
            let mut tr = Vec::with_capacity(frames * 3);
            for (p, q) in pos.iter().zip(quat) {
                let (t, r) = canonical_root_from_robot(&spec.smplx_config, *p, *q);
                ro.extend(r.to_axis_angle().map(|v| v as f32));
                tr.extend(t.map(|v| v as f32));
            }
            (ro, tr, "root from the robot's floating base")
        }
        (Some(_), Some(_), None) => (vec![0.0; frames * 3], vec![0.0; frames * 3], "root zero (robot not built in: no IK config for the pelvis offset)"),
        _ => (vec![0.0; frames * 3], vec![0.0; frames * 3], "root zero (the input has no floating base)"),
    };
    let canonical = CanonicalMotion { fps: motion.fps, poses, root_orient, trans };
    wbwam_motion::npz::write_canonical_npz(out, &canonical, &format!("G_e adapter ({})", ck.config.robot)).with_context(|| format!("writing {}", out.display()))?;
    println!("{}: {frames} frames at {} fps -> {} ({root_note})", input.display(), motion.fps, out.display());
    Ok(())
}

fn pairs_cmd(corpus_dir: &Path, robot: &str, exclude: &[String], out: &Path) -> Result<()> {
    let corpus = wbwam_corpus::store::Corpus::open(corpus_dir).with_context(|| format!("opening corpus {}", corpus_dir.display()))?;
    let spec = RobotSpec::builtin(robot)?;
    let n = corpus.sequences().iter().filter(|s| !exclude.contains(&s.source)).count();
    let bar = ProgressBar::new(n as u64);
    bar.set_style(ProgressStyle::with_template("retargeting {bar:40} {pos}/{len} sequences {elapsed} (eta {eta})").expect("valid template"));
    let start = std::time::Instant::now();
    let made = wbwam_adapter::make::pairs_from_corpus(&corpus, &spec, Default::default(), exclude, &|| bar.inc(1));
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let mut sequences = Vec::new();
    let (mut frames, mut err_cm, mut violations, mut lifted, mut low) = (0usize, 0.0, 0usize, 0usize, f64::INFINITY);
    for m in made {
        match m.pairs {
            Ok(p) => {
                if let Some(r) = &m.report {
                    frames += r.frames;
                    err_cm += r.mean_position_error_cm * r.frames as f64;
                    violations += r.limit_violations;
                    lifted += r.lifted_frames;
                    low = low.min(r.min_sole_height_m);
                }
                sequences.push(p);
            }
            Err(e) => eprintln!("skipped: {e}"),
        }
    }
    let names = spec.model.joint_names();
    let summary = wbwam_adapter::pairs::write_pairs(out, &spec.name, &names, sequences)?;
    println!(
        "{} sequences, {frames} frames retargeted onto {} in {secs:.1} s ({:.0} frames/s on {} threads) -> {}",
        n,
        spec.name,
        frames as f64 / secs,
        rayon::current_num_threads(),
        out.display()
    );
    println!(
        "  body position error {:.1} cm (frame-weighted); limit violations {violations}; lowest sole {low:.3} m; {lifted} frames lifted off the ground",
        err_cm / frames.max(1) as f64
    );
    println!("  {summary:?}");
    Ok(())
}

fn check_cmd(ck_dir: &Path, robot_motion: &Path, fps: f64, human: &Path, rig: &crate::RigArgs) -> Result<()> {
    let ck = load_checkpoint(ck_dir)?;
    let motion = read_motion(robot_motion, ck.joint_names(), fps, 0).with_context(|| format!("reading robot motion {}", robot_motion.display()))?;
    if (motion.fps - wbwam_motion::CANONICAL_FPS).abs() > 1e-9 {
        anyhow::bail!("{}: the check compares frame for frame at 30 fps, this clip is {} fps", robot_motion.display(), motion.fps);
    }
    let dof: Vec<f32> = motion.dof_pos.iter().map(|&v| v as f32).collect();
    let pred = ck.apply_named(&motion.joint_names, &dof)?;
    let loaded = crate::load_any(human, rig, wbwam_motion::CANONICAL_FPS).with_context(|| format!("reading {}", human.display()))?;
    // The canonical human starts after its dropped leading frames; robot row i is source frame i.
    let skip = loaded.dropped_leading;
    let n = loaded.motion.frames().min((pred.len() / POSE_DIM).saturating_sub(skip));
    let truth = &loaded.motion.poses[..n * POSE_DIM];
    let pred = &pred[skip * POSE_DIM..(skip + n) * POSE_DIM];
    let lacking = wbwam_adapter::joints::lacking_joints(&ck.config.robot);
    let names = wbwam_adapter::joints::pose_joint_names();
    let per_joint: Vec<f64> = (0..names.len())
        .map(|j| {
            let (a, b): (Vec<f32>, Vec<f32>) =
                (0..n).map(|t| (&pred[t * POSE_DIM + 3 * j..t * POSE_DIM + 3 * j + 3], &truth[t * POSE_DIM + 3 * j..t * POSE_DIM + 3 * j + 3])).fold((Vec::new(), Vec::new()), |(mut a, mut b), (x, y)| {
                    a.extend_from_slice(x);
                    b.extend_from_slice(y);
                    (a, b)
                });
            wbwam_motion::mpjre_degrees(&a, &b)
        })
        .collect();
    let expressed: Vec<f64> = names.iter().zip(&per_joint).filter(|(nm, _)| !lacking.iter().any(|l| l == *nm)).map(|(_, v)| *v).collect();
    println!("{} (G_e) against {} ({} frames from source frame {skip}):", robot_motion.display(), human.display(), n);
    println!("  MPJRE all 21 joints {:.2} deg; the {} the robot expresses {:.2} deg", wbwam_motion::mpjre_degrees(pred, truth), expressed.len(), expressed.iter().sum::<f64>() / expressed.len().max(1) as f64);
    // The same human clip retargeted by wbwam itself, then G_e: separates the adapter's error from
    // the difference between Unitree's retarget and ours.
    if let Ok(spec) = RobotSpec::builtin(&ck.config.robot) {
        let (ours, dropped) = crate::retarget_cmd::retarget_file(human, &spec, Default::default(), rig, false)?;
        let dof: Vec<f32> = ours.states.iter().flat_map(|s| s.q.iter().map(|&q| q as f32)).collect();
        let names: Vec<&str> = spec.model.joint_names();
        let own = ck.apply_named(&names, &dof)?;
        let m = (own.len() / POSE_DIM).min(loaded.motion.frames());
        debug_assert_eq!(dropped, skip);
        println!(
            "  for comparison, G_e on wbwam's own retarget of the human clip: {:.2} deg (all 21 joints)",
            wbwam_motion::mpjre_degrees(&own[..m * POSE_DIM], &loaded.motion.poses[..m * POSE_DIM])
        );
    }
    for (nm, v) in names.iter().zip(&per_joint) {
        println!("  {:<15} {:>6.2}{}", nm, v, if lacking.iter().any(|l| l == nm) { "  (robot lacks it)" } else { "" });
    }
    Ok(())
}
