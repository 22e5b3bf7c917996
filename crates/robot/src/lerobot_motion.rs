//! LeRobot episodes as robot joint-state motion: the dataset's `observation.state` column (read by
//! `wbwam-lerobot`) with its names mapped onto model joint names.
//!
//! Names go through [`canonical_joint_name`], so `kLeftShoulderPitch` becomes the model name
//! `left_shoulder_pitch_joint`. LeRobot state has no floating base, so the motions have no root pose.

use std::path::Path;

use wbwam_lerobot::read_lerobot_state;

use crate::humanoid::{canonical_joint_name, HumanoidError, JointStateMotion};

/// Reads episode `episode` of the LeRobot dataset at `root` as a [`JointStateMotion`].
///
/// The joint names are `info.json`'s state names through [`canonical_joint_name`]; the values are
/// the `observation.state` list of every row, in file order, which must be frame order when the
/// file has a `frame_index` column. No root pose. Errors name the parquet file (or `info.json`).
pub fn read_lerobot_episode(root: impl AsRef<Path>, episode: usize) -> Result<JointStateMotion, HumanoidError> {
    let state = read_lerobot_state(root, episode)?;
    let motion = JointStateMotion {
        fps: state.info.fps,
        joint_names: state.info.state_names.iter().map(|n| canonical_joint_name(n)).collect(),
        root_pos: None,
        root_quat: None,
        dof_pos: state.values,
        source: state.path,
    };
    motion.validate()?;
    Ok(motion)
}
