//! `wbwam sim ...`: the simulated G1 task suite (MuJoCo).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use wbwam_sim::env::{Env, ObsMode, IMAGE_SIZE};
use wbwam_sim::eval::{rollout, summarize, Agent, ExpertAgent, PolicyAgent, ReplayAgent, StaticAgent, TaskSummary};
use wbwam_sim::expert::Expert;
use wbwam_sim::task::{InitState, Layout, TaskKind, EVAL_STATES};
use wbwam_video::{Mp4Writer, VideoConfig};
use wbwam_viz::grid::{image_grid, Tile};

/// The `wbwam sim` subcommands.
#[derive(clap::Subcommand)]
pub enum SimCmd {
    /// Write a task's MuJoCo scene (robot, furniture, objects) as self-contained MJCF.
    Scene {
        /// Task: box-transfer, toy-pickup, kneeling-toy-storage, toy-transfer.
        task: String,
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
        task: String,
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
    /// Evaluate a policy on the committed evaluation states (seeds 1,000,000 + k): milestone score
    /// per task with a 95 % interval, milestone reach rates, pelvis-support effort, foot slip;
    /// writes eval.json and one egocentric MP4 per rollout.
    Eval {
        /// Task name, or `all`.
        #[arg(long, default_value = "all")]
        task: String,
        /// Rollouts per task (at most 50, the committed states).
        #[arg(long, default_value_t = 20)]
        rollouts: usize,
        /// `expert` (privileged ceiling), `static` (floor), `replay:DATASET_DIR` (a demonstration
        /// dataset's actions open-loop), or `ws://HOST:PORT` (an openpi-style policy server).
        #[arg(long, default_value = "expert")]
        policy: String,
        /// Chunk rows executed before querying again (the paper: 32, one chunk).
        #[arg(long, default_value_t = 32)]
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
    match cmd {
        SimCmd::Scene { task, seed, out } => {
            let task = parse_task(&task)?;
            let layout = Layout::new(&InitState::from_seed(task, seed));
            let xml = wbwam_sim::scene::build_scene(&layout.scene)?;
            write_atomically(&out, xml.as_bytes())?;
            println!("wrote {} ({}, seed {seed}: {})", out.display(), task.name(), layout.instruction);
            Ok(())
        }
        SimCmd::View { task, seed, out } => view(parse_task(&task)?, seed, &out),
        SimCmd::Demos(args) => crate::sim_demos::run(&args),
        SimCmd::Eval { task, rollouts, policy, replan_every, out, no_video } => {
            let tasks = if task == "all" { TaskKind::ALL.to_vec() } else { vec![parse_task(&task)?] };
            if rollouts == 0 || rollouts > EVAL_STATES {
                bail!("--rollouts must be 1..={EVAL_STATES} (the committed evaluation states per task)");
            }
            std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
            let mut summaries = Vec::new();
            for t in tasks {
                summaries.push(eval_task(t, rollouts, &policy, replan_every, &out, !no_video)?);
            }
            print_table(&summaries);
            let json = serde_json::to_vec_pretty(&summaries)?;
            write_atomically(&out.join("eval.json"), &json)?;
            println!("wrote {}", out.join("eval.json").display());
            Ok(())
        }
    }
}

fn parse_task(name: &str) -> Result<TaskKind> {
    TaskKind::parse(name).with_context(|| {
        format!("unknown task {name:?}; tasks: {}", TaskKind::ALL.map(TaskKind::name).join(", "))
    })
}

fn g1() -> Result<wbwam_robot::model::RobotModel> {
    Ok(wbwam_robot::builtin::model_by_name("g1-hw").expect("g1-hw is built in")?)
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

fn view(task: TaskKind, seed: u64, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut env = Env::new(task, ObsMode::Rgb)?;
    let mut agent = ExpertAgent(Expert::new(g1()?));
    let init = InitState::from_seed(task, seed);
    let mut ego = Vec::new();
    let mut overview = Vec::new();
    let mut obs = env.reset_to(init)?;
    agent.reset(&env, 0)?;
    let mut frame = 0usize;
    loop {
        if frame % 45 == 0 {
            ego.push((obs.image.clone().unwrap_or_default(), format!("{:.1} s", frame as f64 / 30.0)));
            overview.push((env.render_camera("overview", 320, 240)?, format!("{:.1} s", frame as f64 / 30.0)));
        }
        let action = agent.chunk(&obs)?[0];
        let step = env.step(&action)?;
        obs = step.observation;
        frame += 1;
        if step.done || agent.0.finished() {
            break;
        }
    }
    ego.push((obs.image.clone().unwrap_or_default(), format!("{:.1} s", frame as f64 / 30.0)));
    overview.push((env.render_camera("overview", 320, 240)?, format!("{:.1} s", frame as f64 / 30.0)));
    let e = env.evaluate();
    wbwam_viz::save_png(&image_grid(&tiles(&ego, IMAGE_SIZE as u32, IMAGE_SIZE as u32), 6)?, &out.join("ego.png"))?;
    wbwam_viz::save_png(&image_grid(&tiles(&overview, 320, 240), 5)?, &out.join("filmstrip.png"))?;
    let names: Vec<String> = task
        .milestones()
        .iter()
        .zip(&e.milestones.reached)
        .map(|((n, _), r)| match r {
            Some(t) => format!("{n} at {t:.1} s"),
            None => format!("{n} not reached"),
        })
        .collect();
    println!("{} seed {seed}: {} / {} points ({}){}", task.name(), e.points, task.max_points(), names.join(", "), if e.fell { ", fell" } else { "" });
    println!("wrote {} and {}", out.join("ego.png").display(), out.join("filmstrip.png").display());
    Ok(())
}

fn tiles(v: &[(Vec<u8>, String)], width: u32, height: u32) -> Vec<Tile<'_>> {
    v.iter().map(|(rgb, l)| Tile { rgb, width, height, label: l.clone() }).collect()
}

fn make_agent(task: TaskKind, policy: &str) -> Result<(Box<dyn Agent>, String)> {
    if policy == "expert" {
        return Ok((Box::new(ExpertAgent(Expert::new(g1()?))), "expert".into()));
    }
    if policy == "static" {
        return Ok((Box::new(StaticAgent), "static".into()));
    }
    if let Some(dir) = policy.strip_prefix("replay:") {
        let episodes = wbwam_sim::demos::read_actions(Path::new(dir))?;
        if episodes.is_empty() {
            bail!("{dir} holds no {} demonstrations to replay", task.name());
        }
        return Ok((Box::new(ReplayAgent::new(episodes)), "replay".into()));
    }
    if policy.starts_with("ws://") {
        let client = wbwam_policy::WebsocketPolicy::connect(policy, wbwam_policy::ConnectOptions::default())?;
        return Ok((Box::new(PolicyAgent(client)), policy.to_string()));
    }
    bail!("unknown --policy {policy:?}: use expert, static, replay:DATASET_DIR or ws://HOST:PORT")
}

fn eval_task(task: TaskKind, rollouts: usize, policy: &str, replan_every: usize, out: &Path, video: bool) -> Result<TaskSummary> {
    let (mut agent, name) = make_agent(task, policy)?;
    let mut env = Env::new(task, if video { ObsMode::Rgb } else { ObsMode::State })?;
    let states = InitState::evaluation(task);
    let bar = ProgressBar::new(rollouts as u64);
    bar.set_style(ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} rollouts {elapsed}").expect("static template").progress_chars("=> "));
    bar.set_prefix(format!("{} / {name}", task.name()));
    let dir = out.join(task.name());
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut results = Vec::new();
    for (k, init) in states.into_iter().take(rollouts).enumerate() {
        let mut writer = if video {
            let cfg = VideoConfig { width: IMAGE_SIZE as u32, height: IMAGE_SIZE as u32, fps: 30 };
            Some(Mp4Writer::create(&dir.join(format!("rollout_{k:02}.mp4")), cfg)?)
        } else {
            None
        };
        let mut video_error = None;
        let r = rollout(&mut env, agent.as_mut(), init, k, replan_every, |rgb| {
            if let Some(w) = writer.as_mut() {
                if let Err(e) = w.push_rgb(rgb) {
                    video_error.get_or_insert(e);
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("{} rollout {k}: {e}", task.name()))?;
        if let Some(e) = video_error {
            return Err(e.into());
        }
        if let Some(w) = writer {
            w.finish()?;
        }
        results.push(r);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let json = serde_json::to_vec_pretty(&results)?;
    write_atomically(&dir.join(format!("rollouts-{}.json", name.replace(['/', ':'], "_"))), &json)?;
    Ok(summarize(task, &name, &results))
}

fn print_table(rows: &[TaskSummary]) {
    println!("| task | policy | rollouts | score % | 95 % CI | milestones reached | support force mean / peak (% weight) | slip (cm/s) | falls | real-time factor |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for s in rows {
        let m: Vec<String> = s.milestone_rates.iter().map(|(n, r)| format!("{n} {:.0}%", 100.0 * r)).collect();
        println!(
            "| {} | {} | {} | {:.1} | {:.1}-{:.1} | {} | {:.1} / {:.1} | {:.2} | {} | {:.1} |",
            s.task,
            s.policy,
            s.rollouts,
            s.score,
            s.ci95[0],
            s.ci95[1],
            m.join(", "),
            s.support_force_pct[0],
            s.support_force_pct[1],
            s.slip_cm_per_s,
            s.falls,
            s.real_time_factor
        );
    }
}
