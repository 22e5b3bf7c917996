//! A checkpoint applied to robot motion: the corpus's [`JointStateAdapter`] (so a corpus build maps
//! humanoid sources into the 63-D), a whole joint-state motion to a canonical motion with its root,
//! and the external check of G_e against the human capture of the same clip.

use std::path::Path;
use std::sync::Arc;

use wbwam_corpus::humanoid::{AdapterFailure, JointStateAdapter};
use wbwam_motion::skeleton::POSE_DIM;
use wbwam_motion::source::Loaded;
use wbwam_motion::{mpjre_degrees, CanonicalMotion};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::humanoid::canonical_joint_name;
use wbwam_robot::pipeline::RetargetedFile;
use wbwam_robot::retarget::canonical_root_from_robot;
use wbwam_robot::JointStateMotion;

use crate::checkpoint::AdapterCheckpoint;
use crate::joints::{lacking_joints, pose_joint_names};
use crate::train::checkpoint_dir;
use crate::{AdapterError, Result};

impl JointStateAdapter for AdapterCheckpoint {
    fn joint_names(&self) -> &[String] {
        AdapterCheckpoint::joint_names(self)
    }

    fn apply(&self, dof: &[f32], frames: usize) -> std::result::Result<Vec<f32>, AdapterFailure> {
        let d = AdapterCheckpoint::joint_names(self).len();
        if dof.len() != frames * d {
            let reason = format!("{} joint values for {frames} frames of {d} joints", dof.len());
            return Err(Box::new(AdapterError::BadInput { reason }));
        }
        Ok(AdapterCheckpoint::apply(self, dof)?)
    }
}

/// Loads the adapter at a corpus source's `adapter` path: a checkpoint directory, or a training
/// run's output directory holding one (`RUN/checkpoint`, as `wbwam adapter train --out RUN` writes).
/// This is the loader `wbwam corpus build` gives the corpus.
pub fn load_adapter(path: &Path) -> std::result::Result<Arc<dyn JointStateAdapter>, AdapterFailure> {
    let run_checkpoint = checkpoint_dir(path);
    let dir = if !path.join("config.json").is_file() && run_checkpoint.is_dir() { run_checkpoint } else { path.to_path_buf() };
    Ok(Arc::new(AdapterCheckpoint::load(&dir)?))
}

/// Where the root of an applied motion came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RootOrigin {
    /// The robot's floating base, through the robot's SMPL-X IK configuration (pelvis offset).
    FloatingBase,
    /// Zero: the robot is not built in, so there is no IK configuration for the pelvis offset.
    ZeroUnknownRobot,
    /// Zero: the input has no floating base.
    ZeroNoBase,
}

impl RootOrigin {
    /// A phrase for reports.
    pub fn describe(self) -> &'static str {
        match self {
            RootOrigin::FloatingBase => "root from the robot's floating base",
            RootOrigin::ZeroUnknownRobot => "root zero (robot not built in: no IK config for the pelvis offset)",
            RootOrigin::ZeroNoBase => "root zero (the input has no floating base)",
        }
    }
}

impl AdapterCheckpoint {
    /// G_e on a whole robot motion: its joints matched by their model form
    /// (`kLeftHipPitch` = `left_hip_pitch_joint`) to the checkpoint's, mapped to the 63-D at the
    /// motion's rate, with the root beside it from the robot's floating base when it has one.
    pub fn canonical_motion(&self, motion: &JointStateMotion) -> Result<(CanonicalMotion, RootOrigin)> {
        let names: Vec<String> = motion
            .joint_names
            .iter()
            .map(|n| {
                let c = canonical_joint_name(n);
                self.joint_names().iter().find(|j| canonical_joint_name(j) == c).cloned().unwrap_or_else(|| n.clone())
            })
            .collect();
        let dof: Vec<f32> = motion.dof_pos.iter().map(|&v| v as f32).collect();
        let poses = self.apply_named(&names, &dof)?;
        let frames = poses.len() / POSE_DIM;
        let spec = RobotSpec::builtin(&self.config.robot).ok();
        let (root_orient, trans, origin) = match (&motion.root_pos, &motion.root_quat, &spec) {
            (Some(pos), Some(quat), Some(spec)) => {
                let mut ro = Vec::with_capacity(frames * 3);
                let mut tr = Vec::with_capacity(frames * 3);
                for (p, q) in pos.iter().zip(quat) {
                    let (t, r) = canonical_root_from_robot(&spec.smplx_config, *p, *q);
                    ro.extend(r.to_axis_angle().map(|v| v as f32));
                    tr.extend(t.map(|v| v as f32));
                }
                (ro, tr, RootOrigin::FloatingBase)
            }
            (Some(_), Some(_), None) => (vec![0.0; frames * 3], vec![0.0; frames * 3], RootOrigin::ZeroUnknownRobot),
            _ => (vec![0.0; frames * 3], vec![0.0; frames * 3], RootOrigin::ZeroNoBase),
        };
        Ok((CanonicalMotion { fps: motion.fps, poses, root_orient, trans }, origin))
    }
}

/// The external check: G_e on a robot clip against the motion library's canonicalization of the
/// human capture of the same clip, frame for frame.
#[derive(Clone, Debug)]
pub struct ExternalCheck {
    /// Frames compared.
    pub frames: usize,
    /// Source frame the comparison starts at (the human's dropped leading frames).
    pub first_source_frame: usize,
    /// MPJRE (degrees) over all 21 joints.
    pub all_deg: f64,
    /// Per canonical joint (`pose_joint_names` order): name, MPJRE in degrees, whether the robot lacks it.
    pub per_joint: Vec<(&'static str, f64, bool)>,
    /// MPJRE over the joints the robot expresses.
    pub expressed_deg: f64,
    /// G_e on wbwam's own retarget of the human clip (all 21 joints), when given one: separates the
    /// adapter's error from the difference between the robot clip's retarget and ours.
    pub own_retarget_deg: Option<f64>,
}

impl ExternalCheck {
    /// The check as a text report: the headline, then MPJRE per joint.
    pub fn report(&self) -> String {
        let expressed = self.per_joint.iter().filter(|j| !j.2).count();
        let mut s = format!("  MPJRE all 21 joints {:.2} deg; the {expressed} the robot expresses {:.2} deg\n", self.all_deg, self.expressed_deg);
        if let Some(own) = self.own_retarget_deg {
            s += &format!("  for comparison, G_e on wbwam's own retarget of the human clip: {own:.2} deg (all 21 joints)\n");
        }
        for (name, deg, lacking) in &self.per_joint {
            s += &format!("  {:<15} {:>6.2}{}\n", name, deg, if *lacking { "  (robot lacks it)" } else { "" });
        }
        s
    }
}

/// Runs the external check of `ck` on the robot clip `robot` against `human` (canonicalized at
/// 30 fps, as the robot clip must be); `own` is wbwam's retarget of the same human file onto the
/// checkpoint's robot, if any.
pub fn external_check(ck: &AdapterCheckpoint, robot: &JointStateMotion, human: &Loaded, own: Option<(&RobotSpec, &RetargetedFile)>) -> Result<ExternalCheck> {
    if (robot.fps - wbwam_motion::CANONICAL_FPS).abs() > 1e-9 {
        let reason = format!("{}: the check compares frame for frame at 30 fps, this clip is {} fps", robot.source.display(), robot.fps);
        return Err(AdapterError::BadInput { reason });
    }
    let dof: Vec<f32> = robot.dof_pos.iter().map(|&v| v as f32).collect();
    let pred = ck.apply_named(&robot.joint_names, &dof)?;
    // The canonical human starts after its dropped leading frames; robot row i is source frame i.
    let skip = human.dropped_leading;
    let n = human.motion.frames().min((pred.len() / POSE_DIM).saturating_sub(skip));
    let truth = &human.motion.poses[..n * POSE_DIM];
    let pred = &pred[skip * POSE_DIM..(skip + n) * POSE_DIM];
    let lacking = lacking_joints(&ck.config.robot);
    let joint = |rows: &[f32], j: usize| -> Vec<f32> { rows.chunks_exact(POSE_DIM).flat_map(|r| r[3 * j..3 * j + 3].to_vec()).collect() };
    let per_joint: Vec<(&'static str, f64, bool)> = pose_joint_names()
        .iter()
        .enumerate()
        .map(|(j, &name)| (name, mpjre_degrees(&joint(pred, j), &joint(truth, j)), lacking.iter().any(|l| l == name)))
        .collect();
    let expressed: Vec<f64> = per_joint.iter().filter(|j| !j.2).map(|j| j.1).collect();
    let own_retarget_deg = match own {
        Some((spec, own)) => {
            let dof: Vec<f32> = own.retargeted.states.iter().flat_map(|s| s.q.iter().map(|&q| q as f32)).collect();
            let own = ck.apply_named(&spec.model.joint_names(), &dof)?;
            let m = (own.len() / POSE_DIM).min(human.motion.frames());
            Some(mpjre_degrees(&own[..m * POSE_DIM], &human.motion.poses[..m * POSE_DIM]))
        }
        None => None,
    };
    Ok(ExternalCheck {
        frames: n,
        first_source_frame: skip,
        all_deg: mpjre_degrees(pred, truth),
        expressed_deg: expressed.iter().sum::<f64>() / expressed.len().max(1) as f64,
        per_joint,
        own_retarget_deg,
    })
}
