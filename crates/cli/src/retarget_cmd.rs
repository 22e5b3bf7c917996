//! `wbwam retarget`: human motion onto a robot with GMR-style whole-body IK.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use wbwam_robot::agreement::agreement_table;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::gmr::IkConfig;
use wbwam_robot::pipeline::{bench_retarget, joint_states, reference_agreement, retarget_file, retarget_folder, write_joint_states};
use wbwam_robot::retarget::{LimitSet, RetargetOptions};
use wbwam_viz::preview::retarget_preview;

use crate::RigArgs;

/// Arguments of `wbwam retarget`.
#[derive(clap::Args)]
pub struct RetargetArgs {
    /// A motion file the motion library reads (BVH of any rig, SMPL-X .npz, canonical .npz), or a
    /// folder of them (retargeted in parallel).
    pub input: PathBuf,
    /// Robot (built in: g1 = Unitree G1 29-DoF on GMR's IK model, with smplx_to_g1.hip-yaw.json:
    /// GMR's smplx_to_g1.json with the hip tasks on hip_yaw_link).
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// Output: a `.csv` (Unitree layout; `.csv.gz` gzipped) or `.npz` file, or a folder for a folder input.
    #[arg(long)]
    pub out: PathBuf,
    /// Joint ranges the IK enforces: `hardware` (the URDF's limits, what counts as a violation) or
    /// `ik-model` (the IK model's own, GMR's tighter ranges).
    #[arg(long, default_value = "hardware")]
    pub limits: LimitSet,
    /// Also write a filmstrip PNG: the human skeleton beside the robot's bodies.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// A reference robot motion of the same clip (Unitree CSV at the same fps, frame for frame):
    /// print per-group joint-angle agreement with it.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// The optional native cross-check: GMR's LAFAN1 configuration (`bvh_lafan1_to_g1.json`) on
    /// the BVH's own skeleton (cm, Y up) instead of the canonical path with `smplx_to_g1.hip-yaw.json`.
    #[arg(long)]
    pub native: bool,
    /// A GMR IK configuration (JSON, GMR's format) instead of the built-in one: body names of the
    /// canonical skeleton (SMPL-X) for the canonical path, of the BVH for `--native`. GMR's own
    /// SMPL-X config: `assets/robots/gmr/smplx_to_g1.json`.
    #[arg(long, value_name = "JSON")]
    pub ik_config: Option<PathBuf>,
    /// Solve each frame from the previous one only, as GMR does (by default a fresh start from the
    /// zero pose is also tried and kept when its cost is 20 % lower).
    #[arg(long)]
    pub warm_start_only: bool,
    /// Output format for folders: csv or npz.
    #[arg(long, default_value = "csv")]
    pub format: String,
    #[command(flatten)]
    pub rig: RigArgs,
}

/// Runs `wbwam retarget`.
pub fn run(args: &RetargetArgs) -> Result<()> {
    let mut spec = RobotSpec::builtin(&args.robot)?;
    if let Some(path) = &args.ik_config {
        let config = IkConfig::load(path)?;
        if args.native {
            spec.lafan1_config = Some(config);
        } else {
            spec.smplx_config = config;
        }
    }
    let options = RetargetOptions { limits: args.limits, warm_start_only: args.warm_start_only, ..Default::default() };
    if args.input.is_dir() {
        return run_folder(args, &spec, options);
    }
    if args.preview.is_some() && args.native {
        bail!("--preview draws the canonical path; leave out --native");
    }
    let start = Instant::now();
    let done = retarget_file(&args.input, &spec, options, args.rig.profile()?.as_ref(), args.native)?;
    let secs = start.elapsed().as_secs_f64();
    write_joint_states(&args.out, &joint_states(&spec, &done.retargeted))?;
    let r = &done.retargeted.report;
    println!("{} -> {}: {}\n  {}", args.input.display(), args.out.display(), r.speed_line(secs), r.quality_line());
    if let Some(reference) = &args.reference {
        println!("  against {} (frames {}..{}):", reference.display(), done.dropped, done.dropped + done.retargeted.states.len());
        print!("{}", agreement_table(&reference_agreement(reference, &spec, &done)?));
    }
    if let Some(png) = &args.preview {
        let human = crate::load_any(&args.input, &args.rig, wbwam_motion::CANONICAL_FPS)?;
        let caption = format!("{}: human vs {} retarget", args.input.display(), spec.name);
        wbwam_viz::save_png(&retarget_preview(&human.motion, &spec, &done.retargeted, &caption)?, png)?;
        println!("  preview: {}", png.display());
    }
    Ok(())
}

fn run_folder(args: &RetargetArgs, spec: &RobotSpec, options: RetargetOptions) -> Result<()> {
    let ext = match args.format.as_str() {
        "csv" => "csv",
        "npz" => "npz",
        f => bail!("--format must be csv or npz, not `{f}`"),
    };
    let files = wbwam_robot::pipeline::motion_files(&args.input)?.len();
    let bar = crate::bar(files as u64, "{bar:40} {pos}/{len} files {elapsed} (eta {eta}) {msg}");
    let report = retarget_folder(&args.input, &args.out, ext, spec, options, args.rig.profile()?.as_ref(), args.native, &|| bar.inc(1))?;
    bar.finish_and_clear();
    for (f, e) in report.files.iter().filter_map(|(f, r)| Some((f, r.as_ref().err()?))) {
        eprintln!("{}: {e}", f.display());
    }
    println!("{}", report.summary(&args.out));
    Ok(())
}

/// `wbwam bench --only retarget`: retargeting speed on one core, end to end (read, canonicalize,
/// IK, ground) and IK alone, on the two LAFAN1 clips of `DATA/humanoid/lafan1_human_bvh` (default
/// data `../shared/data`), else on the built-in synthetic source.
pub fn bench(data: Option<PathBuf>, json: bool) -> Result<()> {
    let b = bench_retarget(&RobotSpec::builtin("g1")?, &data.unwrap_or_else(|| PathBuf::from("../shared/data")))?;
    let cpu = crate::cpu_model();
    if json {
        println!("{}", serde_json::json!({"retarget": b, "cpu": cpu}));
    } else {
        print!("{}  level: scalar (plain Rust for baseline x86-64; no engine kernels)\n", b.table(&cpu));
    }
    Ok(())
}
