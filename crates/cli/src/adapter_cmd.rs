//! `wbwam adapter ...`: the per-robot adapter G_e (robot joint state -> the 63-D motion space).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use wbwam_adapter::checkpoint::AdapterCheckpoint;
use wbwam_adapter::eval::{evaluate, EvalOptions, MAX_NEIGHBOURS};
use wbwam_adapter::pairs::PairSet;
use wbwam_adapter::robot_motion::external_check;
use wbwam_adapter::train::{train, Event, TrainConfig};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::pipeline::{read_joint_states, retarget_file};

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
    println!("adapter: robot {}, d_e {}, {} train / {} held-out frames; {} steps of {} frames, lr {:.1e}", s.robot, s.d_e, s.train.frames, s.heldout.frames, config.steps, config.batch, config.lr);
    let bar = crate::bar(config.steps, "train [{bar:30}] {pos}/{len} steps {msg} (eta {eta})");
    let summary = train(&pairs, robot, config, out, &mut |e| match e {
        Event::Step(r) => {
            bar.set_position(r.step);
            bar.set_message(format!("loss {:.4} lr {:.2e}", r.loss, r.lr));
        }
        Event::Heldout(h) => bar.suspend(|| println!("  {}", h.summary())),
        Event::Checkpoint(_) => {}
    })
    .with_context(|| format!("training on {}", pairs_dir.display()))?;
    bar.finish_and_clear();
    println!("{}", summary.summary());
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

fn apply_cmd(ck_dir: &Path, input: &Path, out: &Path, fps: f64, episode: usize) -> Result<()> {
    let ck = load_checkpoint(ck_dir)?;
    let motion = read_joint_states(input, ck.joint_names(), fps, episode).with_context(|| format!("reading robot motion {}", input.display()))?;
    let (canonical, root) = ck.canonical_motion(&motion).with_context(|| format!("applying G_e to {}", input.display()))?;
    wbwam_motion::npz::write_canonical_npz(out, &canonical, &format!("G_e adapter ({})", ck.config.robot)).with_context(|| format!("writing {}", out.display()))?;
    println!("{}: {} frames at {} fps -> {} ({})", input.display(), canonical.frames(), motion.fps, out.display(), root.describe());
    Ok(())
}

fn pairs_cmd(corpus_dir: &Path, robot: &str, exclude: &[String], out: &Path) -> Result<()> {
    let corpus = wbwam_corpus::store::Corpus::open(corpus_dir).with_context(|| format!("opening corpus {}", corpus_dir.display()))?;
    let spec = RobotSpec::builtin(robot)?;
    let n = corpus.sequences().iter().filter(|s| !exclude.contains(&s.source)).count();
    let bar = crate::bar(n as u64, "retargeting {bar:40} {pos}/{len} sequences {elapsed} (eta {eta})");
    let made = wbwam_adapter::make::make_pair_store(&corpus, &spec, Default::default(), exclude, out, &|| bar.inc(1))?;
    bar.finish_and_clear();
    for e in &made.skipped {
        eprintln!("skipped: {e}");
    }
    println!("{}", made.summary(&spec.name, out));
    Ok(())
}

fn check_cmd(ck_dir: &Path, robot_motion: &Path, fps: f64, human: &Path, rig: &crate::RigArgs) -> Result<()> {
    let ck = load_checkpoint(ck_dir)?;
    let motion = read_joint_states(robot_motion, ck.joint_names(), fps, 0).with_context(|| format!("reading robot motion {}", robot_motion.display()))?;
    let loaded = crate::load_any(human, rig, wbwam_motion::CANONICAL_FPS)?;
    // wbwam's own retarget of the human clip, when the robot is built in.
    let own = match RobotSpec::builtin(&ck.config.robot) {
        Ok(spec) => Some((retarget_file(human, &spec, Default::default(), rig.profile()?.as_ref(), false)?, spec)),
        Err(_) => None,
    };
    let c = external_check(&ck, &motion, &loaded, own.as_ref().map(|(done, spec)| (spec, done)))?;
    println!("{} (G_e) against {} ({} frames from source frame {}):", robot_motion.display(), human.display(), c.frames, c.first_source_frame);
    print!("{}", c.report());
    Ok(())
}
