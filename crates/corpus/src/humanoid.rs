//! Humanoid joint-state sources: robot motion (Unitree CSV, joint-state npz, LeRobot episodes)
//! mapped into the 63-D motion space by the robot's adapter G_e.
//!
//! The adapter is a learned model outside this crate (the corpus builds without the numeric
//! engine), so it arrives as a [`JointStateAdapter`] from the [`AdapterLoader`] the caller passes
//! to the build. Per file: read with the layout's reader, keep exactly the joints the adapter reads
//! (a sequence lacking any is rejected with their names, never zero-filled), require the root pose,
//! apply the adapter at the file's rate, turn the robot root pose into the canonical root metadata,
//! and resample to 30 fps. The quality filters then run as for every other source.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use wbwam_motion::motion::{aa_quat, resample_frames, CanonicalFrame, FramePair};
use wbwam_motion::skeleton::{NUM_SKELETON_JOINTS, POSE_DIM};
use wbwam_motion::source::{Loaded, NativeFrames};
use wbwam_motion::{Quat, CANONICAL_FPS};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::gmr::IkConfig;
use wbwam_robot::humanoid::{read_joint_npz, read_unitree_csv, HumanoidError, JointStateMotion};
use wbwam_lerobot::{list_lerobot_episodes, read_lerobot_info};
use wbwam_robot::lerobot_motion::read_lerobot_episode;
use wbwam_robot::retarget::canonical_root_from_robot;

use crate::config::{Format, JointLayout, SourceConfig};
use crate::filters::Rejection;

/// Maps robot joint states into the 63-D motion space (the adapter G_e); implemented outside the
/// corpus.
pub trait JointStateAdapter: Send + Sync {
    /// Robot joints the adapter reads, in input order (model names).
    fn joint_names(&self) -> &[String];
    /// `(frames, d_e)` joint angles (radians, [`Self::joint_names`] order, row-major) to
    /// `(frames, 63)` local axis-angle poses (radians), or why the sequence cannot be mapped.
    fn apply(&self, dof: &[f32], frames: usize) -> Result<Vec<f32>, AdapterFailure>;
}

/// An adapter's own error (the adapter crate's, which this crate cannot name: it depends on this one).
pub type AdapterFailure = Box<dyn std::error::Error + Send + Sync>;

/// Resolves a source's `adapter` path to an adapter (`wbwam_adapter::robot_motion::load_adapter`
/// loads checkpoints).
pub type AdapterLoader<'a> = &'a (dyn Fn(&Path) -> Result<Arc<dyn JointStateAdapter>, AdapterFailure> + Sync);

/// Why a humanoid source cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum HumanoidSourceError {
    /// A field a humanoid source needs is absent.
    #[error("a humanoid source needs format = \"humanoid\", robot, layout and adapter")]
    Incomplete,
    /// The build was given no adapter loader.
    #[error(
        "adapter `{adapter}`: this build was given no adapter loader, so humanoid sources cannot be built \
         (build with the `wbwam` CLI, which loads adapter checkpoints)"
    )]
    NoLoader {
        /// The source's adapter path.
        adapter: PathBuf,
    },
    /// The robot is not built in.
    #[error(transparent)]
    Robot(#[from] wbwam_robot::builtin::BuiltinError),
    /// The loader refused the adapter.
    #[error("adapter `{adapter}`: {source}")]
    Adapter {
        /// The source's adapter path.
        adapter: PathBuf,
        /// The loader's error.
        source: AdapterFailure,
    },
    /// The adapter reads joints the robot does not have.
    #[error("adapter `{adapter}` reads joints robot `{robot}` does not have: {}", joints.join(", "))]
    ForeignJoints {
        /// The source's adapter path.
        adapter: PathBuf,
        /// The robot.
        robot: String,
        /// The joints it lacks.
        joints: Vec<String>,
    },
    /// A CSV layout without a frame rate.
    #[error("layout = \"unitree-csv\" needs fps (the CSV does not store its frame rate)")]
    CsvWithoutFps,
}

/// How a humanoid source reads its files.
enum Reader {
    /// Unitree CSV: the robot model's joints in column order, at `fps` (the file does not say).
    UnitreeCsv { joints: Vec<String>, fps: f64 },
    /// Joint-state npz, at its stored rate unless overridden.
    Npz { fps: Option<f64> },
    /// LeRobot episodes, at the dataset's rate unless overridden.
    Lerobot { fps: Option<f64> },
}

/// A humanoid source ready to load files: its robot's IK configuration (for the root pose), reader
/// and adapter.
pub struct HumanoidSource {
    /// The robot's SMPL-X IK configuration: its pelvis offset defines the canonical root.
    smplx_config: IkConfig,
    reader: Reader,
    adapter: Arc<dyn JointStateAdapter>,
    /// `robot/layout`, recorded as the rig of every loaded file.
    rig: String,
}

impl HumanoidSource {
    /// Sets up humanoid source `s`: its built-in robot and its adapter through `loader`. Fails, with
    /// the message of the config error, on missing humanoid fields, an unknown robot, no loader, a
    /// checkpoint the loader refuses, or an adapter that reads joints the robot does not have.
    pub fn new(s: &SourceConfig, loader: Option<AdapterLoader<'_>>) -> Result<HumanoidSource, HumanoidSourceError> {
        let (Format::Humanoid, Some(robot), Some(layout), Some(adapter_path)) = (s.format, &s.robot, s.layout, &s.adapter) else {
            return Err(HumanoidSourceError::Incomplete);
        };
        let loader = loader.ok_or_else(|| HumanoidSourceError::NoLoader { adapter: adapter_path.clone() })?;
        let spec = RobotSpec::builtin(robot)?;
        let adapter = loader(adapter_path).map_err(|source| HumanoidSourceError::Adapter { adapter: adapter_path.clone(), source })?;
        let model_joints: Vec<String> = spec.model.joint_names().into_iter().map(String::from).collect();
        let foreign: Vec<String> = adapter.joint_names().iter().filter(|j| !model_joints.contains(j)).cloned().collect();
        if !foreign.is_empty() {
            return Err(HumanoidSourceError::ForeignJoints { adapter: adapter_path.clone(), robot: robot.clone(), joints: foreign });
        }
        let reader = match layout {
            JointLayout::UnitreeCsv => {
                let fps = s.fps.ok_or(HumanoidSourceError::CsvWithoutFps)?;
                Reader::UnitreeCsv { joints: model_joints, fps }
            }
            JointLayout::Npz => Reader::Npz { fps: s.fps },
            JointLayout::Lerobot => Reader::Lerobot { fps: s.fps },
        };
        let layout_name = match layout {
            JointLayout::UnitreeCsv => "unitree-csv",
            JointLayout::Npz => "npz",
            JointLayout::Lerobot => "lerobot",
        };
        Ok(HumanoidSource { smplx_config: spec.smplx_config, reader, adapter, rig: format!("{robot}/{layout_name}") })
    }

    /// Loads one file (a LeRobot episode's parquet file for `layout = "lerobot"`) as a canonical
    /// motion at 30 fps, or the reason it is rejected: unreadable (the reader's error, which names
    /// the file and for a CSV the line), missing joints (named), no root pose, or an adapter failure.
    ///
    /// `raw_max_abs_axis_angle` is the largest adapter output component, so the axis-angle range
    /// filter checks the adapter's raw output as it checks an SMPL file's.
    pub fn load(&self, path: &Path) -> Result<Loaded, Rejection> {
        let unreadable = |e: HumanoidError| Rejection::Unreadable { error: e.to_string() };
        let motion = self.read(path).map_err(unreadable)?;
        let motion = match motion.select(self.adapter.joint_names()) {
            Ok(m) => m,
            Err(HumanoidError::MissingJoints { missing, .. }) => return Err(Rejection::MissingJoints { joints: missing }),
            Err(e) => return Err(unreadable(e)),
        };
        let (Some(root_pos), Some(root_quat)) = (&motion.root_pos, &motion.root_quat) else {
            return Err(Rejection::NoRoot);
        };
        let frames = motion.frames();
        // The adapter works in f32, as it was trained.
        let dof: Vec<f32> = motion.dof_pos.iter().map(|&v| v as f32).collect();
        let poses = self.adapter.apply(&dof, frames).map_err(|e| Rejection::Adapter { error: e.to_string() })?;
        if poses.len() != frames * POSE_DIM {
            let error = format!("{} pose values for {frames} frames, expected {}", poses.len(), frames * POSE_DIM);
            return Err(Rejection::Adapter { error });
        }
        // A NaN anywhere makes the maximum NaN, which the range filter rejects as non-finite.
        let raw_max = poses.iter().map(|&v| f64::from(v.abs())).fold(0.0, |m: f64, v| if v.is_nan() || v > m { v } else { m });
        let frame = |t: usize| {
            let (trans, root) = canonical_root_from_robot(&self.smplx_config, root_pos[t], root_quat[t]);
            let mut local = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
            local[0] = root;
            for (j, q) in local.iter_mut().enumerate().skip(1) {
                *q = aa_quat(&poses[t * POSE_DIM + 3 * (j - 1)..]);
            }
            CanonicalFrame { local, trans }
        };
        let canonical = resample_frames(&mut FramePair::new(frame), frames, motion.fps, CANONICAL_FPS);
        Ok(Loaded {
            native: NativeFrames { fps: motion.fps, names: motion.joint_names, values: dof },
            motion: canonical,
            rig: self.rig.clone(),
            raw_max_abs_axis_angle: Some(raw_max),
            dropped_leading: 0,
            notes: vec![],
        })
    }

    /// The file's joint states, with the configured frame rate.
    fn read(&self, path: &Path) -> Result<JointStateMotion, HumanoidError> {
        let (mut motion, fps) = match &self.reader {
            Reader::UnitreeCsv { joints, fps } => (read_unitree_csv(path, joints, *fps)?, None),
            Reader::Npz { fps } => (read_joint_npz(path)?, *fps),
            Reader::Lerobot { fps } => (read_episode(path)?, *fps),
        };
        if let Some(fps) = fps {
            motion.fps = fps;
        }
        Ok(motion)
    }
}

/// The LeRobot episode at `path`: a parquet file of a listed dataset
/// (`root/data/<chunk>/episode_N.parquet`), or a dataset root whose listing failed, which
/// [`lerobot_inputs`] leaves in the file list as itself so that listing it again reports why.
fn read_episode(path: &Path) -> Result<JointStateMotion, HumanoidError> {
    if path.is_dir() {
        let episodes = list_lerobot_episodes(path)?;
        let reason = format!("a dataset root ({} episodes on disk) where an episode file was expected", episodes.len());
        return Err(HumanoidError::Invalid { path: path.to_path_buf(), reason });
    }
    let episode = path
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("episode_")?.strip_suffix(".parquet")?.parse::<usize>().ok());
    match (episode, lerobot_root(path)) {
        (Some(episode), Some(root)) => read_lerobot_episode(root, episode),
        _ => Err(HumanoidError::Invalid {
            path: path.to_path_buf(),
            reason: "not a LeRobot episode file (`<root>/data/<chunk>/episode_N.parquet`)".into(),
        }),
    }
}

/// The dataset root of a LeRobot episode file `root/data/<chunk>/episode_N.parquet`: where
/// [`list_lerobot_episodes`] finds episodes.
pub(crate) fn lerobot_root(episode_file: &Path) -> Option<&Path> {
    episode_file.parent()?.parent()?.parent()
}

/// The inputs of LeRobot dataset root `root`: its episode files on disk, ascending; or the root
/// itself when it cannot be listed (no or bad `meta/info.json`), so that the build reports it as a
/// rejection instead of failing.
pub(crate) fn lerobot_inputs(root: &Path) -> Vec<PathBuf> {
    let listed = read_lerobot_info(root).and_then(|info| {
        list_lerobot_episodes(root)?.into_iter().map(|e| info.episode_path(e)).collect::<Result<Vec<_>, _>>()
    });
    listed.unwrap_or_else(|_| vec![root.to_path_buf()])
}
