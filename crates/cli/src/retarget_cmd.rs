//! `wbwam retarget`: human motion onto a robot with GMR-style whole-body IK.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use wbwam_robot::agreement::agreement;
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::humanoid::{read_unitree_csv, write_joint_npz, write_unitree_csv, JointStateMotion};
use wbwam_robot::retarget::{human_from_canonical, LimitSet, RetargetOptions, Retargeted, Retargeter};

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
    let spec = RobotSpec::builtin(&args.robot)?;
    let options = RetargetOptions {
        limits: match args.limits {
            Limits::Hardware => LimitSet::Hardware,
            Limits::IkModel => LimitSet::IkModel,
        },
        ..Default::default()
    };
    if args.input.is_dir() {
        return run_folder(args, &spec, options);
    }
    let start = Instant::now();
    let (done, dropped) = retarget_file(&args.input, &spec, options, &args.rig)?;
    let secs = start.elapsed().as_secs_f64();
    write_output(&args.out, &spec, &done)?;
    let r = &done.report;
    println!(
        "{} -> {}: {} frames in {:.2} s ({:.0} frames/s, one core), {:.1} IK steps per frame",
        args.input.display(),
        args.out.display(),
        r.frames,
        secs,
        r.frames as f64 / secs,
        r.mean_ik_steps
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
        crate::robot_preview::write(png, &args.input, &args.rig, &spec, &done)?;
        println!("  preview: {}", png.display());
    }
    Ok(())
}

/// Loads a motion file, canonicalizes it and retargets it; returns the result and the source
/// frames dropped at the start (leading non-motion frames).
pub fn retarget_file(input: &Path, spec: &RobotSpec, options: RetargetOptions, rig: &RigArgs) -> Result<(Retargeted, usize)> {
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
            let r = retarget_file(f, spec, options, &args.rig).and_then(|(done, _)| {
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
