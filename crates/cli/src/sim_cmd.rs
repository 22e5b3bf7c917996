//! `wbwam sim ...`: the simulated G1 task suite (MuJoCo), [`wbwam_sim`].

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use wbwam_sim::env::{Env, ObsMode, IMAGE_SIZE};
use wbwam_sim::eval::{agent_from_spec, evaluate_task, expert_pictures, file_safe, summarize, summary_table, TaskSummary, CHUNK_ROWS};
use wbwam_sim::task::{InitState, Layout, TaskKind, EVAL_STATES};
use wbwam_viz::grid::{image_grid, Tile};

/// A task, or every task.
#[derive(Clone, Debug)]
pub enum TaskChoice {
    /// One task.
    One(TaskKind),
    /// All four.
    All,
}

fn parse_choice(s: &str) -> Result<TaskChoice, String> {
    if s == "all" {
        return Ok(TaskChoice::All);
    }
    s.parse::<TaskKind>().map(TaskChoice::One).map_err(|e| e.to_string())
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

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
    Demos(crate::sim_demos::DemosArgs),
    /// Measure the simulator on one core: environment frames/s with and without the camera,
    /// H.264 encoding, closed-loop real-time factor.
    Bench {
        /// Control frames per environment figure.
        #[arg(long, default_value_t = 600, value_parser = positive)]
        frames: usize,
    },
    /// Evaluate a policy on the committed evaluation states (seeds 1,000,000 + k): milestone score
    /// per task with a 95 % interval, seen and unseen variations, milestone reach rates,
    /// pelvis-support effort, foot slip; writes eval-POLICY.json and one egocentric MP4 per rollout.
    Eval {
        /// Task name, or `all`.
        #[arg(long, default_value = "all", value_parser = parse_choice)]
        task: TaskChoice,
        /// Rollouts per task (at most 50, the committed states).
        #[arg(long, default_value_t = 20, value_parser = positive)]
        rollouts: usize,
        /// `expert` (privileged ceiling), `static` (floor), `replay:DATASET_DIR` (a demonstration
        /// dataset's actions open-loop; with `--task all`, `{task}` in the path is replaced by each
        /// task's name), or `ws://HOST:PORT` (an openpi-style policy server).
        #[arg(long, default_value = "expert")]
        policy: String,
        /// Chunk rows executed before querying again (the paper: one chunk of 32).
        #[arg(long, default_value_t = CHUNK_ROWS, value_parser = positive)]
        replan_every: usize,
        /// Output directory.
        #[arg(long, default_value = "runs/sim-eval")]
        out: PathBuf,
        /// Skip rendering and rollout videos (state-only policies).
        #[arg(long)]
        no_video: bool,
    },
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
            let layout = Layout::new(&InitState::from_seed(task, seed));
            let xml = wbwam_sim::scene::build_scene(&layout.scene)?;
            write_file(&out, xml.as_bytes())?;
            println!("wrote {} ({}, seed {seed}: {})", out.display(), task.name(), layout.instruction);
            Ok(())
        }
        SimCmd::View { task, seed, out } => view(task, seed, &out),
        SimCmd::Demos(args) => crate::sim_demos::run(&args),
        SimCmd::Bench { frames } => {
            let figures = wbwam_sim::bench::run(frames)?;
            println!("wbwam sim bench (one thread, LP_NUM_THREADS=1; {} cores on this machine)", std::thread::available_parallelism().map_or(1, |n| n.get()));
            for f in figures {
                println!("{:<48} {:>10.1} {}", f.name, f.value, f.unit);
            }
            Ok(())
        }
        SimCmd::Eval { task, rollouts, policy, replan_every, out, no_video } => {
            let tasks = match task {
                TaskChoice::All => TaskKind::ALL.to_vec(),
                TaskChoice::One(t) => vec![t],
            };
            if rollouts > EVAL_STATES {
                bail!("--rollouts must be at most {EVAL_STATES} (the committed evaluation states per task)");
            }
            let mut summaries = Vec::new();
            for t in tasks {
                summaries.push(eval_task(t, rollouts, &policy, replan_every, &out, !no_video)?);
            }
            print!("{}", summary_table(&summaries));
            let path = out.join(format!("eval-{}.json", file_safe(&summaries[0].policy)));
            write_file(&path, &serde_json::to_vec_pretty(&summaries)?)?;
            println!("wrote {}", path.display());
            Ok(())
        }
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(wbwam_atomic::write(path, bytes)?)
}

fn view(task: TaskKind, seed: u64, out: &Path) -> Result<()> {
    let pictures = expert_pictures(task, seed, 45, (320, 240))?;
    let (ego, overview, e) = (&pictures.ego, &pictures.overview, &pictures.evaluation);
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let ego_size = (IMAGE_SIZE as u32, IMAGE_SIZE as u32);
    for (name, frames, (width, height), columns) in [("ego.png", ego, ego_size, 6), ("filmstrip.png", overview, (320, 240), 5)] {
        let tiles: Vec<Tile> = frames.iter().map(|(t, rgb)| Tile { rgb, width, height, label: format!("{t:.1} s") }).collect();
        wbwam_viz::save_png(&image_grid(&tiles, columns)?, &out.join(name))?;
    }
    let reached: Vec<String> = task
        .milestones()
        .iter()
        .zip(&e.milestones.reached)
        .map(|((n, _), r)| r.map_or(format!("{n} not reached"), |t| format!("{n} at {t:.1} s")))
        .collect();
    println!("{} seed {seed}: {} / {} points ({}){}", task.name(), e.points, task.max_points(), reached.join(", "), if e.fell { ", fell" } else { "" });
    println!("wrote {} and {}", out.join("ego.png").display(), out.join("filmstrip.png").display());
    Ok(())
}

fn eval_task(task: TaskKind, rollouts: usize, policy: &str, replan_every: usize, out: &Path, video: bool) -> Result<TaskSummary> {
    let (mut agent, name) = agent_from_spec(task, policy)?;
    let mut env = Env::new(task, if video { ObsMode::Rgb } else { ObsMode::State })?;
    let bar = crate::bar(rollouts as u64, "{prefix} [{bar:30}] {pos}/{len} rollouts {elapsed}");
    bar.set_prefix(format!("{} / {name}", task.name()));
    let dir = out.join(task.name());
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let videos = video.then_some((dir.as_path(), name.as_str()));
    let results = evaluate_task(&mut env, agent.as_mut(), rollouts, replan_every, videos, &|n| bar.set_position(n as u64)).with_context(|| format!("{} with {name}", task.name()))?;
    bar.finish_and_clear();
    write_file(&dir.join(format!("rollouts-{}.json", file_safe(&name))), &serde_json::to_vec_pretty(&results)?)?;
    Ok(summarize(task, &name, &results))
}
