//! Files in, files out: retargeting a human motion file (or a folder of them) onto a robot, and the
//! one dispatch of the joint-state file formats by their form. What `wbwam retarget`, `wbwam adapter`
//! and other programs (a notebook binding, the policy server) call.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use wbwam_motion::bvh::{Bvh, BvhError};
use wbwam_motion::rig::RigProfile;
use wbwam_motion::source::{load_motion, SourceError};
use wbwam_motion::CANONICAL_FPS;

use crate::agreement::{agreement, GroupAgreement};
use crate::builtin::RobotSpec;
use crate::humanoid::{read_joint_npz, read_unitree_csv, write_joint_npz, write_unitree_csv, HumanoidError, JointStateMotion};
use crate::lerobot_motion::read_lerobot_episode;
use crate::retarget::{human_from_bvh, human_from_canonical, RetargetError, RetargetOptions, Retargeted, Retargeter};

/// LAFAN1 BVH files store centimetres; the native path scales them to metres.
const LAFAN1_METERS_PER_UNIT: f64 = 0.01;

/// Why a file could not be retargeted, read or written.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The human motion file could not be read or canonicalized.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The BVH of the native path could not be read.
    #[error(transparent)]
    Bvh(#[from] BvhError),
    /// The IK could not run on the file.
    #[error("retargeting {path}: {source}")]
    Retarget {
        /// The input file.
        path: PathBuf,
        /// What the retargeter said.
        source: RetargetError,
    },
    /// A joint-state file could not be read or written.
    #[error(transparent)]
    Humanoid(#[from] HumanoidError),
    /// The native path needs the robot's LAFAN1 IK configuration.
    #[error("{robot} has no LAFAN1 IK configuration (the native path)")]
    NoNativeConfig {
        /// The robot.
        robot: String,
    },
    /// The output's name says no joint-state format.
    #[error("{path}: the output must end in .csv, .csv.gz or .npz")]
    OutputFormat {
        /// The output path.
        path: PathBuf,
    },
    /// The reference clip is shorter than the retarget.
    #[error("{path}: {frames} frames, but the retarget covers source frames {from}..{to}")]
    ReferenceTooShort {
        /// The reference file.
        path: PathBuf,
        /// Its frames.
        frames: usize,
        /// First source frame of the retarget.
        from: usize,
        /// One past its last.
        to: usize,
    },
    /// A folder could not be listed or created.
    #[error("{path}: {source}")]
    Folder {
        /// The folder.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The synthetic clips of the benchmark could not be written.
    #[error(transparent)]
    Write(#[from] wbwam_atomic::AtomicError),
    /// A folder input holds no motion file.
    #[error("{path}: no .bvh, .bvh.gz or .npz files")]
    NoFiles {
        /// The folder.
        path: PathBuf,
    },
}

/// A file read and retargeted: the robot motion and the source frames dropped at its start
/// (leading non-motion frames; robot row `i` is source frame `dropped + i`).
#[derive(Clone, Debug)]
pub struct RetargetedFile {
    /// The robot motion.
    pub retargeted: Retargeted,
    /// Leading source frames the canonicalization dropped.
    pub dropped: usize,
}

/// Reads a human motion file and retargets it. The canonical path canonicalizes any file the motion
/// library reads (with `profile`, or the detected one) at 30 fps and solves with the robot's SMPL-X
/// configuration; the native path (`native`) solves GMR's LAFAN1 configuration on the BVH's own
/// skeleton.
pub fn retarget_file(input: &Path, spec: &RobotSpec, options: RetargetOptions, profile: Option<&RigProfile>, native: bool) -> Result<RetargetedFile, PipelineError> {
    let failed = |source| PipelineError::Retarget { path: input.to_path_buf(), source };
    if native {
        let config = spec.lafan1_config.as_ref().ok_or_else(|| PipelineError::NoNativeConfig { robot: spec.name.clone() })?;
        let human = human_from_bvh(&Bvh::read(input)?, LAFAN1_METERS_PER_UNIT);
        let retargeted = Retargeter::new(spec, config, options).run(&human).map_err(failed)?;
        return Ok(RetargetedFile { retargeted, dropped: 0 });
    }
    let loaded = load_motion(input, profile.cloned(), CANONICAL_FPS)?;
    let human = human_from_canonical(&loaded.motion);
    let retargeted = Retargeter::new(spec, &spec.smplx_config, options).run(&human).map_err(failed)?;
    Ok(RetargetedFile { retargeted, dropped: loaded.dropped_leading })
}

/// The retargeted motion as joint states in the model's joint order, with its floating base.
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

/// Writes joint states by the output's name: `.npz` a joint npz, `.csv` / `.csv.gz` a Unitree CSV
/// (creating the output's folder).
pub fn write_joint_states(out: &Path, motion: &JointStateMotion) -> Result<(), PipelineError> {
    let name = out.to_string_lossy().to_ascii_lowercase();
    let is_npz = name.ends_with(".npz");
    if !is_npz && !name.ends_with(".csv") && !name.ends_with(".csv.gz") {
        return Err(PipelineError::OutputFormat { path: out.to_path_buf() });
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PipelineError::Folder { path: dir.to_path_buf(), source })?;
    }
    if is_npz {
        write_joint_npz(out, motion)?;
    } else {
        write_unitree_csv(out, motion)?;
    }
    Ok(())
}

/// Reads a robot motion by its form: a folder is a LeRobot v2.1 dataset (episode `episode`), `.npz`
/// a joint npz, anything else a Unitree CSV whose joint columns are `csv_joints` in order, at `fps`.
pub fn read_joint_states(input: &Path, csv_joints: &[String], fps: f64, episode: usize) -> Result<JointStateMotion, PipelineError> {
    let motion = if input.is_dir() {
        read_lerobot_episode(input, episode)?
    } else if input.to_string_lossy().to_ascii_lowercase().ends_with(".npz") {
        read_joint_npz(input)?
    } else {
        read_unitree_csv(input, csv_joints, fps)?
    };
    Ok(motion)
}

/// Per-group joint-angle agreement of a retarget with a reference retarget of the same clip (a
/// Unitree CSV at the same rate, frame for frame from source frame 0).
pub fn reference_agreement(reference: &Path, spec: &RobotSpec, done: &RetargetedFile) -> Result<Vec<GroupAgreement>, PipelineError> {
    let names: Vec<String> = spec.model.joint_names().iter().map(|s| s.to_string()).collect();
    let states = &done.retargeted.states;
    let theirs = read_unitree_csv(reference, &names, done.retargeted.fps)?;
    let (from, to) = (done.dropped, done.dropped + states.len());
    if theirs.frames() < to {
        return Err(PipelineError::ReferenceTooShort { path: reference.to_path_buf(), frames: theirs.frames(), from, to });
    }
    let ours: Vec<Vec<f64>> = states.iter().map(|s| s.q.clone()).collect();
    let theirs: Vec<Vec<f64>> = (from..to).map(|t| theirs.row(t).to_vec()).collect();
    Ok(agreement(&names, &ours, &theirs))
}

/// The motion files of a folder (`.bvh`, `.bvh.gz`, `.npz`), sorted.
pub fn motion_files(dir: &Path) -> Result<Vec<PathBuf>, PipelineError> {
    let listing = std::fs::read_dir(dir).map_err(|source| PipelineError::Folder { path: dir.to_path_buf(), source })?;
    let mut files: Vec<PathBuf> = listing
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.to_string_lossy().to_ascii_lowercase();
            n.ends_with(".bvh") || n.ends_with(".bvh.gz") || n.ends_with(".npz")
        })
        .collect();
    files.sort();
    Ok(files)
}

/// What a folder retarget did: per input file, the frames written or why it failed.
pub struct FolderReport {
    /// Input file and its outcome.
    pub files: Vec<(PathBuf, Result<usize, PipelineError>)>,
    /// Wall time.
    pub seconds: f64,
}

impl FolderReport {
    /// Frames written and files that failed.
    pub fn totals(&self) -> (usize, usize) {
        let frames = self.files.iter().filter_map(|(_, r)| r.as_ref().ok()).sum();
        (frames, self.files.iter().filter(|(_, r)| r.is_err()).count())
    }

    /// The folder's totals in one line, for reports (`out` is where the files went).
    pub fn summary(&self, out: &Path) -> String {
        let (frames, failed) = self.totals();
        format!(
            "{} files ({failed} failed) -> {}: {frames} frames in {:.1} s ({:.0} frames/s on {} threads)",
            self.files.len(),
            out.display(),
            self.seconds,
            frames as f64 / self.seconds,
            rayon::current_num_threads()
        )
    }
}

/// Retargets every motion file of `input` in parallel into `out/STEM.EXT` (`ext`: `csv` or `npz`);
/// a file that fails is reported and the others go on. `on_file` is called after each file.
pub fn retarget_folder(input: &Path, out: &Path, ext: &str, spec: &RobotSpec, options: RetargetOptions, profile: Option<&RigProfile>, native: bool, on_file: &(dyn Fn() + Sync)) -> Result<FolderReport, PipelineError> {
    let files = motion_files(input)?;
    if files.is_empty() {
        return Err(PipelineError::NoFiles { path: input.to_path_buf() });
    }
    std::fs::create_dir_all(out).map_err(|source| PipelineError::Folder { path: out.to_path_buf(), source })?;
    let start = Instant::now();
    let files = files
        .into_par_iter()
        .map(|f| {
            let stem = f.file_name().and_then(|n| n.to_str()).unwrap_or("motion");
            let stem = stem.trim_end_matches(".gz").trim_end_matches(".bvh").trim_end_matches(".npz");
            let target = out.join(format!("{stem}.{ext}"));
            let r = retarget_file(&f, spec, options, profile, native).and_then(|done| {
                write_joint_states(&target, &joint_states(spec, &done.retargeted))?;
                Ok(done.retargeted.report.frames)
            });
            on_file();
            (f, r)
        })
        .collect();
    Ok(FolderReport { files, seconds: start.elapsed().as_secs_f64() })
}

/// `wbwam bench --only retarget`: retargeting speed on one core, end to end (read, canonicalize,
/// IK, ground) and IK alone, on the two LAFAN1 clips of `data/humanoid/lafan1_human_bvh`, else (no
/// such folder) on two clips of the synthetic source written into a temporary folder.
pub fn bench_retarget(spec: &RobotSpec, data: &Path) -> Result<RetargetBench, PipelineError> {
    let tmp = tempfile::tempdir().map_err(|source| PipelineError::Folder { path: std::env::temp_dir(), source })?;
    let mut files = motion_files(&data.join("humanoid/lafan1_human_bvh")).unwrap_or_default();
    let (what, profile) = if files.is_empty() {
        files = wbwam_motion::synthetic::write_dataset(tmp.path(), 0, 2, 20.0, 30.0)?;
        ("synthetic (no LAFAN1 clips in the data folder)", None)
    } else {
        ("LAFAN1 dance1 + walk4", RigProfile::by_name("lafan1"))
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a one-thread pool");
    let mut b = RetargetBench { data: what.into(), frames: 0, total_seconds: 0.0, ik_seconds: 0.0, end_to_end_fps_per_core: 0.0, ik_fps_per_core: 0.0 };
    pool.install(|| {
        for f in &files {
            let t0 = Instant::now();
            let loaded = load_motion(f, profile.clone(), CANONICAL_FPS)?;
            let human = human_from_canonical(&loaded.motion);
            let t1 = Instant::now();
            let done = Retargeter::new(spec, &spec.smplx_config, RetargetOptions::default())
                .run(&human)
                .map_err(|source| PipelineError::Retarget { path: f.clone(), source })?;
            b.ik_seconds += t1.elapsed().as_secs_f64();
            b.total_seconds += t0.elapsed().as_secs_f64();
            b.frames += done.report.frames;
        }
        (b.end_to_end_fps_per_core, b.ik_fps_per_core) = (b.frames as f64 / b.total_seconds, b.frames as f64 / b.ik_seconds);
        Ok(b)
    })
}

/// The figures of [`bench_retarget`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct RetargetBench {
    /// What was retargeted.
    pub data: String,
    /// Frames retargeted.
    pub frames: usize,
    /// Seconds end to end.
    pub total_seconds: f64,
    /// Seconds in the IK (targets, both stages, both starts, report).
    pub ik_seconds: f64,
    /// Frames per second end to end.
    pub end_to_end_fps_per_core: f64,
    /// Frames per second of the IK alone.
    pub ik_fps_per_core: f64,
}

impl RetargetBench {
    /// The figures as a text table, with GMR's for comparison; `cpu` names the machine.
    pub fn table(&self, cpu: &str) -> String {
        let (e2e, ik) = (self.end_to_end_fps_per_core, self.ik_fps_per_core);
        format!(
            "retargeting onto the G1, one core of {cpu}, data: {}\n\
             \x20 end to end (read BVH, canonicalize, FK, two-stage IK, ground): {e2e:>7.0} frames/s ({} frames in {:.2} s)\n\
             \x20 IK alone (targets, both stages, both starts, report):          {ik:>7.0} frames/s\n\
             \x20 GMR for comparison: 35-45 fps (i9-13900K) and 60-70 (Threadripper 7960X) per its README; its IK loop alone 156-230 frames/s on one core of this machine type\n",
            self.data, self.frames, self.total_seconds
        )
    }
}
