//! `wbwam sim ...`: the simulated G1 task suite (MuJoCo), [`wbwam_sim`].

use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use wbwam_sim::eval::{evaluate_agent, evaluate_policy, paired_difference, summary_table, write_expert_views, write_scene, write_summaries, EvalOptions, PolicyAgent, ScoredTask, CHUNK_ROWS};
use wbwam_sim::task::{TaskKind, TaskSet};

/// The `wbwam sim` subcommands.
#[derive(clap::Subcommand)]
pub enum SimCmd {
    /// Write a task's MuJoCo scene (robot, furniture, objects) as self-contained MJCF.
    Scene {
        /// Task: box-transfer, toy-pickup, kneeling-toy-storage, toy-transfer.
        task: TaskKind,
        /// Seed of the initial state (variation, object places).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output MJCF file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run the scripted expert on one seed and write pictures: the egocentric view (ego.png) and an
    /// overview filmstrip (filmstrip.png).
    View {
        /// Task name (see `sim scene`).
        task: TaskKind,
        /// Seed of the initial state.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output directory.
        #[arg(long, default_value = "runs/sim-view")]
        out: PathBuf,
    },
    /// Generate scripted expert demonstrations as a LeRobot v2.1 dataset (parquet, egocentric MP4,
    /// stats, openpi norm_stats.json); failed episodes are counted and not written.
    Demos(DemosArgs),
    /// Measure the simulator on one core: environment frames/s with and without the camera,
    /// H.264 encoding, closed-loop real-time factor.
    Bench {
        /// Control frames per environment figure.
        #[arg(long, default_value = "600")]
        frames: NonZeroUsize,
    },
    /// Evaluate a policy on the committed evaluation states (seeds 1,000,000 + k): milestone score
    /// per task with a 95 % interval, seen and unseen variations, milestone reach rates,
    /// pelvis-support effort, foot slip; writes eval-POLICY.json and one egocentric MP4 per rollout
    /// (`--videos N`: for the first N of each task only, which is much faster).
    Eval {
        /// Task name, or `all`.
        #[arg(long, default_value = "all")]
        task: TaskSet,
        /// Rollouts per task (at most 50, the committed states).
        #[arg(long, default_value = "20")]
        rollouts: NonZeroUsize,
        /// `expert` (privileged ceiling), `static` (floor), `replay:DATASET_DIR` (a demonstration
        /// dataset's actions open-loop; with `--task all`, `{task}` in the path is replaced by each
        /// task's name), `checkpoint:DIR` (a Stage II checkpoint, in process) or `ws://HOST:PORT`
        /// (an openpi-style policy server).
        #[arg(long, default_value = "expert")]
        policy: String,
        /// Chunk rows executed before querying again (the paper: one chunk of 32).
        #[arg(long, default_value_t = NonZeroUsize::new(CHUNK_ROWS).expect("a chunk has rows"))]
        replan_every: NonZeroUsize,
        /// Output directory.
        #[arg(long, default_value = "runs/sim-eval")]
        out: PathBuf,
        /// Rollouts of each task, the first ones, written as egocentric MP4s [default: all]. The
        /// others render only the frames the policy is queried on (one in `--replan-every`), about
        /// 4x faster for a Stage II policy. Compare policies under the same setting: a rendered
        /// frame can differ by one level in a few pixels with what was rendered before it.
        #[arg(long, conflicts_with = "no_video")]
        videos: Option<usize>,
        /// Skip rendering and rollout videos (state-only policies).
        #[arg(long)]
        no_video: bool,
    },
    /// Paired difference of two evaluations on the same states (`sim eval`'s eval-*.json): per
    /// task and averaged, B - A in score points with a 95 % interval (an ablation against the full
    /// model: A the full model, B the ablation).
    Compare {
        /// eval-*.json of policy A.
        a: PathBuf,
        /// eval-*.json of policy B.
        b: PathBuf,
    },
}

/// Arguments of `wbwam sim demos`.
#[derive(clap::Args)]
pub struct DemosArgs {
    /// Task name (see `sim scene`).
    pub task: TaskKind,
    /// Successful episodes to write.
    #[arg(long, default_value = "100")]
    pub episodes: NonZeroUsize,
    /// Output dataset directory (LeRobot v2.1).
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<NonZeroUsize>,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs a `wbwam sim` subcommand.
pub fn run(cmd: SimCmd) -> Result<()> {
    // Mesa's llvmpipe renders 224 x 224 as fast on one thread as on two (sim spike), and one
    // thread per renderer keeps parallel workers from oversubscribing the cores. The process has
    // no other threads yet.
    if std::env::var_os("LP_NUM_THREADS").is_none() {
        std::env::set_var("LP_NUM_THREADS", "1");
    }
    match cmd {
        SimCmd::Scene { task, seed, out } => {
            let instruction = write_scene(task, seed, &out)?;
            println!("wrote {} ({}, seed {seed}: {instruction})", out.display(), task.name());
            Ok(())
        }
        SimCmd::View { task, seed, out } => {
            println!("{}", write_expert_views(task, seed, &out)?);
            println!("wrote {} and {}", out.join("ego.png").display(), out.join("filmstrip.png").display());
            Ok(())
        }
        SimCmd::Demos(args) => demos(&args),
        SimCmd::Bench { frames } => {
            print!("{}", wbwam_sim::bench::table(&wbwam_sim::bench::run(frames.get())?));
            Ok(())
        }
        SimCmd::Eval { task, rollouts, policy, replan_every, out, videos, no_video } => {
            let videos = if no_video { 0 } else { videos.unwrap_or(rollouts.get()) };
            eval(task, rollouts.get(), &policy, EvalOptions { replan_every: replan_every.get(), videos, images: !no_video }, &out)
        }
        SimCmd::Compare { a, b } => compare(&a, &b),
    }
}

fn eval(tasks: TaskSet, rollouts: usize, policy: &str, options: EvalOptions, out: &Path) -> Result<()> {
    let mut summaries = Vec::new();
    for t in tasks.tasks() {
        let bar = crate::bar(rollouts as u64, "{prefix} [{bar:30}] {pos}/{len} rollouts {elapsed}");
        let progress = |name: &str, n: usize| {
            bar.set_prefix(format!("{} / {name}", t.name()));
            bar.set_position(n as u64);
        };
        let summary = match policy.strip_prefix("checkpoint:") {
            // A Stage II checkpoint, in process: it sees the image, the motion history and the prompt.
            Some(dir) => {
                let encoder = wbwam_text::bert::BertEncoder::load_or_fetch(None).context("loading the text encoder (`wbwam text fetch`)")?;
                let stage2 = wbwam_stage2::policy::Stage2Policy::load(Path::new(dir), Box::new(encoder), 4, 0).with_context(|| format!("loading {dir}"))?;
                evaluate_agent(t, rollouts, Box::new(PolicyAgent::new(stage2)), "stage2", EvalOptions { images: true, ..options }, out, &progress)
            }
            None => evaluate_policy(t, rollouts, policy, options, out, &progress),
        };
        summaries.push(summary.with_context(|| format!("{} with {policy}", t.name()))?);
        bar.finish_and_clear();
    }
    print!("{}", summary_table(&summaries));
    println!("wrote {}", write_summaries(out, &summaries)?.display());
    Ok(())
}

/// `wbwam sim compare A B`.
fn compare(a: &Path, b: &Path) -> Result<()> {
    let read = |p: &Path| -> Result<Vec<ScoredTask>> {
        let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_slice(&bytes).with_context(|| format!("{}: not an eval-*.json of `wbwam sim eval`", p.display()))
    };
    let (sa, sb) = (read(a)?, read(b)?);
    let name = |s: &[ScoredTask]| s.first().map_or(String::new(), |t| t.policy.clone());
    println!("{} - {} (paired over evaluation states, score points, 95 % interval):", b.display(), a.display());
    for d in paired_difference(&sa, &sb).with_context(|| format!("pairing {} with {}", name(&sb), name(&sa)))? {
        println!("  {:<22} {:>+7.1} ({:+.1} .. {:+.1}), {} states", d.task, d.mean, d.ci95[0], d.ci95[1], d.pairs);
    }
    Ok(())
}

/// `wbwam sim demos`: scripted expert demonstrations as a LeRobot v2.1 dataset.
fn demos(args: &DemosArgs) -> Result<()> {
    let jobs = args.jobs.or_else(|| std::thread::available_parallelism().ok()).map_or(1, NonZeroUsize::get);
    let episodes = args.episodes.get();
    let bar = crate::bar(episodes as u64, "{prefix} [{bar:30}] {pos}/{len} demos {elapsed} (eta {eta})");
    bar.set_prefix(args.task.name());
    let r = wbwam_sim::demos::generate(args.task, episodes, &args.out, jobs, args.overwrite, &|n| bar.set_position(n as u64))?;
    bar.finish_and_clear();
    println!("{}", r.summary(args.task));
    Ok(())
}
