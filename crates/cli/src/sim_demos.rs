//! `wbwam sim demos`: scripted expert demonstrations as a LeRobot v2.1 dataset
//! ([`wbwam_sim::demos`]).

use std::path::PathBuf;

use anyhow::{bail, Result};
use wbwam_sim::demos::generate;
use wbwam_sim::task::TaskKind;

/// Arguments of `wbwam sim demos`.
#[derive(clap::Args)]
pub struct DemosArgs {
    /// Task name (see `sim scene`).
    pub task: TaskKind,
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

/// Runs `wbwam sim demos`.
pub fn run(args: &DemosArgs) -> Result<()> {
    let task = args.task;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = crate::bar(args.episodes as u64, "{prefix} [{bar:30}] {pos}/{len} demos {elapsed} (eta {eta})");
    bar.set_prefix(task.name());
    let r = generate(task, args.episodes, &args.out, jobs, args.overwrite, &|n| bar.set_position(n as u64))?;
    bar.finish_and_clear();
    let minutes = r.frames as f64 / 30.0 / 60.0;
    println!(
        "{}: {} demonstrations ({} frames, {minutes:.1} min of motion) in {:.1} s with {} workers: {:.1} demonstrations/min ({} episodes simulated), {:.0} frames/s",
        task.name(),
        r.episodes,
        r.frames,
        r.seconds,
        r.jobs,
        r.episodes as f64 / r.seconds * 60.0,
        r.simulated,
        r.frames as f64 / r.seconds
    );
    println!(
        "expert success {}/{} seeds ({:.1} %), {} failed episodes not written; dataset {:.1} MB ({:.1} MB per 100 episodes) at {}",
        r.episodes,
        r.attempted,
        100.0 * r.episodes as f64 / r.attempted.max(1) as f64,
        r.failed,
        r.bytes as f64 / 1e6,
        r.bytes as f64 / 1e6 * 100.0 / r.episodes as f64,
        r.root.display()
    );
    Ok(())
}
