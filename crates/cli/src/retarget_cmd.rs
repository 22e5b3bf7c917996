//! `wbwam retarget`: human motion onto a robot with GMR-style whole-body IK.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use wbwam_robot::agreement::agreement;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::gmr::IkConfig;
use wbwam_robot::humanoid::{read_unitree_csv, write_joint_npz, write_unitree_csv, JointStateMotion};
use wbwam_robot::retarget::{human_from_bvh, human_from_canonical, LimitSet, RetargetOptions, Retargeted, Retargeter};

use crate::RigArgs;

/// Arguments of `wbwam retarget`.
#[derive(clap::Args)]
pub struct RetargetArgs {
    /// A motion file the motion library reads (BVH of any rig, SMPL-X .npz, canonical .npz), or a
    /// folder of them (retargeted in parallel).
    pub input: PathBuf,
    /// Robot (built in: g1 = Unitree G1 29-DoF on GMR's IK model, with GMR's smplx_to_g1.json).
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// Output: a `.csv` (Unitree layout; `.csv.gz` gzipped) or `.npz` file, or a folder for a folder input.
    #[arg(long)]
    pub out: PathBuf,
    /// Joint ranges the IK enforces: the URDF's hardware limits, or the IK model's tighter ranges.
    #[arg(long, value_enum, default_value_t = Limits::Hardware)]
    pub limits: Limits,
    /// Also write a filmstrip PNG: the human skeleton beside the robot's bodies.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// A reference robot motion of the same clip (Unitree CSV at the same fps, frame for frame):
    /// print per-group joint-angle agreement with it.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// The optional native cross-check: GMR's LAFAN1 configuration (`bvh_lafan1_to_g1.json`) on
    /// the BVH's own skeleton (cm, Y up) instead of the canonical path with `smplx_to_g1.json`.
    #[arg(long)]
    pub native: bool,
    /// A GMR IK configuration (JSON, GMR's format) instead of the built-in one: body names of the
    /// canonical skeleton (SMPL-X) for the canonical path, of the BVH for `--native`.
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

/// Which ranges the IK enforces.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Limits {
    /// Unitree's URDF limits (what counts as a violation).
    Hardware,
    /// The IK model's own (GMR's tighter) ranges.
    IkModel,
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
    let options = RetargetOptions {
        limits: match args.limits {
            Limits::Hardware => LimitSet::Hardware,
            Limits::IkModel => LimitSet::IkModel,
        },
        warm_start_only: args.warm_start_only,
        ..Default::default()
    };
    if args.input.is_dir() {
        return run_folder(args, &spec, options);
    }
    let start = Instant::now();
    let (done, dropped) = retarget_file(&args.input, &spec, options, &args.rig, args.native)?;
    let secs = start.elapsed().as_secs_f64();
    write_output(&args.out, &spec, &done)?;
    let r = &done.report;
    println!(
        "{} -> {}: {} frames in {:.2} s ({:.0} frames/s, one core), {:.1} IK steps per frame, {} fresh starts taken",
        args.input.display(),
        args.out.display(),
        r.frames,
        secs,
        r.frames as f64 / secs,
        r.mean_ik_steps,
        r.restarts
    );
    println!(
        "  body position error {:.1} cm; limit violations {}; lowest sole {:.3} m ({} frames lifted, max {:.3} m); human shifted {:+.3} m; max joint step {:.1} deg, {} jumps > 20 deg",
        r.mean_position_error_cm,
        r.limit_violations,
        r.min_sole_height_m,
        r.lifted_frames,
        r.max_lift_m,
        -r.human_ground_shift_m,
        r.max_joint_step_rad.to_degrees(),
        r.joint_jumps
    );
    if let Some(reference) = &args.reference {
        compare(reference, &spec, &done, dropped)?;
    }
    if let Some(png) = &args.preview {
        if args.native {
            bail!("--preview draws the canonical path; leave out --native");
        }
        crate::robot_preview::write(png, &args.input, &args.rig, &spec, &done)?;
        println!("  preview: {}", png.display());
    }
    Ok(())
}

/// Loads a motion file, canonicalizes it and retargets it; returns the result and the source
/// frames dropped at the start (leading non-motion frames).
pub fn retarget_file(input: &Path, spec: &RobotSpec, options: RetargetOptions, rig: &RigArgs, native: bool) -> Result<(Retargeted, usize)> {
    if native {
        let config = spec.lafan1_config.as_ref().with_context(|| format!("{} has no LAFAN1 IK configuration", spec.name))?;
        let bvh = wbwam_motion::bvh::Bvh::read(input)?;
        // LAFAN1 stores centimetres.
        let human = human_from_bvh(&bvh, 0.01);
        let done = Retargeter::new(spec, config, options).run(&human).with_context(|| format!("retargeting {}", input.display()))?;
        return Ok((done, 0));
    }
    let loaded = crate::load_any(input, rig, 30.0).with_context(|| format!("reading {}", input.display()))?;
    let human = human_from_canonical(&loaded.motion);
    let done = Retargeter::new(spec, &spec.smplx_config, options).run(&human).with_context(|| format!("retargeting {}", input.display()))?;
    Ok((done, loaded.dropped_leading))
}

/// The retargeted motion as joint states in the model's joint order.
pub fn joint_states(spec: &RobotSpec, done: &Retargeted) -> JointStateMotion {
    JointStateMotion {
        fps: done.fps,
        joint_names: spec.model.joint_names().iter().map(|s| s.to_string()).collect(),
        root_pos: Some(done.states.iter().map(|s| s.root_pos).collect()),
        root_quat: Some(done.states.iter().map(|s| s.root_quat).collect()),
        dof_pos: done.states.iter().flat_map(|s| s.q.iter().copied()).collect(),
        source: PathBuf::new(),
    }
}

fn write_output(out: &Path, spec: &RobotSpec, done: &Retargeted) -> Result<()> {
    let motion = joint_states(spec, done);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let name = out.to_string_lossy().to_ascii_lowercase();
    if name.ends_with(".npz") {
        write_joint_npz(out, &motion)?;
    } else if name.ends_with(".csv") || name.ends_with(".csv.gz") {
        write_unitree_csv(out, &motion)?;
    } else {
        bail!("{}: the output must end in .csv, .csv.gz or .npz", out.display());
    }
    Ok(())
}

/// Prints the per-group agreement with a reference retarget of the same clip.
fn compare(reference: &Path, spec: &RobotSpec, done: &Retargeted, dropped: usize) -> Result<()> {
    let names: Vec<String> = spec.model.joint_names().iter().map(|s| s.to_string()).collect();
    let theirs = read_unitree_csv(reference, &names, done.fps)?;
    if theirs.frames() < dropped + done.states.len() {
        bail!(
            "{}: {} frames, but the retarget covers source frames {}..{}",
            reference.display(),
            theirs.frames(),
            dropped,
            dropped + done.states.len()
        );
    }
    let ours: Vec<Vec<f64>> = done.states.iter().map(|s| s.q.clone()).collect();
    let theirs: Vec<Vec<f64>> = (0..ours.len()).map(|t| theirs.row(dropped + t).to_vec()).collect();
    println!("  against {} (frames {}..{}):", reference.display(), dropped, dropped + ours.len());
    println!("  {:<6} {:>6} {:>10} {:>12}", "group", "joints", "|diff| deg", "correlation");
    for g in agreement(&names, &ours, &theirs) {
        println!("  {:<6} {:>6} {:>10.2} {:>12.3}", g.group, g.joints, g.mean_abs_deg, g.correlation);
    }
    Ok(())
}

fn run_folder(args: &RetargetArgs, spec: &RobotSpec, options: RetargetOptions) -> Result<()> {
    let ext = match args.format.as_str() {
        "csv" => "csv",
        "npz" => "npz",
        f => bail!("--format must be csv or npz, not `{f}`"),
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&args.input)
        .with_context(|| format!("listing {}", args.input.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.to_string_lossy().to_ascii_lowercase();
            n.ends_with(".bvh") || n.ends_with(".bvh.gz") || n.ends_with(".npz")
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no .bvh, .bvh.gz or .npz files", args.input.display());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(files.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} files {elapsed} (eta {eta}) {msg}").expect("valid template"));
    let start = Instant::now();
    let results: Vec<(PathBuf, Result<usize>)> = files
        .par_iter()
        .map(|f| {
            let stem = f.file_name().and_then(|n| n.to_str()).unwrap_or("motion");
            let stem = stem.trim_end_matches(".gz").trim_end_matches(".bvh").trim_end_matches(".npz");
            let out = args.out.join(format!("{stem}.{ext}"));
            let r = retarget_file(f, spec, options, &args.rig, args.native).and_then(|(done, _)| {
                write_output(&out, spec, &done)?;
                Ok(done.report.frames)
            });
            bar.inc(1);
            (f.clone(), r)
        })
        .collect();
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let mut frames = 0;
    let mut failed = 0;
    for (f, r) in &results {
        match r {
            Ok(n) => frames += n,
            Err(e) => {
                failed += 1;
                eprintln!("{}: {e:#}", f.display());
            }
        }
    }
    println!(
        "{} files ({} failed) -> {}: {} frames in {:.1} s ({:.0} frames/s on {} threads)",
        results.len(),
        failed,
        args.out.display(),
        frames,
        secs,
        frames as f64 / secs,
        rayon::current_num_threads()
    );
    Ok(())
}

/// `wbwam bench --only retarget`: retargeting speed on one core, end to end (read, canonicalize,
/// IK, ground) and IK alone, on the two LAFAN1 clips of `DATA/humanoid/lafan1_human_bvh` (default
/// data `../shared/data`), else on the built-in synthetic source.
pub fn bench(data: Option<PathBuf>, json: bool) -> Result<()> {
    let spec = RobotSpec::builtin("g1")?;
    let dir = data.unwrap_or_else(|| PathBuf::from("../shared/data")).join("humanoid/lafan1_human_bvh");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.to_string_lossy().ends_with(".bvh.gz")).collect())
        .unwrap_or_default();
    files.sort();
    let mut tmp = None;
    let (what, rig) = if files.is_empty() {
        let dir = std::env::temp_dir().join(format!("wbwam-bench-retarget-{}", std::process::id()));
        files = wbwam_motion::synthetic::write_dataset(&dir, 0, 2, 20.0, 30.0)?;
        tmp = Some(dir);
        ("synthetic (../shared/data absent)", RigArgs { rig: None, mapping: None })
    } else {
        ("LAFAN1 dance1 + walk4", RigArgs { rig: Some("lafan1".into()), mapping: None })
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let (frames, total, ik) = pool.install(|| -> Result<(usize, f64, f64)> {
        let (mut frames, mut total, mut ik) = (0, 0.0, 0.0);
        for f in &files {
            let t0 = Instant::now();
            let loaded = crate::load_any(f, &rig, 30.0)?;
            let human = human_from_canonical(&loaded.motion);
            let t1 = Instant::now();
            let done = Retargeter::new(&spec, &spec.smplx_config, RetargetOptions::default()).run(&human)?;
            ik += t1.elapsed().as_secs_f64();
            total += t0.elapsed().as_secs_f64();
            frames += done.report.frames;
        }
        Ok((frames, total, ik))
    })?;
    if let Some(dir) = tmp {
        // Best effort: a leftover temp folder is harmless.
        let _ = std::fs::remove_dir_all(dir);
    }
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    if json {
        println!(
            "{}",
            serde_json::json!({"retarget": {"data": what, "frames": frames, "end_to_end_fps_per_core": frames as f64 / total, "ik_fps_per_core": frames as f64 / ik, "cpu": cpu}})
        );
    } else {
        println!("retargeting onto the G1, one core of {cpu}, data: {what}");
        println!("  end to end (read BVH, canonicalize, FK, two-stage IK, ground): {:>7.0} frames/s ({frames} frames in {total:.2} s)", frames as f64 / total);
        println!("  IK alone (targets, both stages, both starts, report):          {:>7.0} frames/s", frames as f64 / ik);
        println!("  GMR for comparison: 35-45 fps (i9-13900K) and 60-70 (Threadripper 7960X) per its README; its IK loop alone 156-230 frames/s on one core of this machine type");
    }
    Ok(())
}
