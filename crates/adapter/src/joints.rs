//! The canonical joints a robot cannot express, and body-part groups of the 21 joints, so that
//! evaluation can report them apart.
//!
//! The 63-D truth of a pair is the human's pose, so it moves joints the robot has no actuator for;
//! G_e can only guess those from correlations with the joints the robot has. The Unitree G1
//! 29-DoF (legs 6 x 2, waist yaw/roll/pitch, arms 7 x 2; see `shared/robots/README.md`) has no
//! neck or head joint, no clavicle (collar) joint and no toe joint (SMPL's `*_foot` joints are
//! the ankle-to-toe rotation). Its 3-DoF waist covers the spine's total rotation but not how the
//! three spine joints share it, so the spine counts as expressed.

use wbwam_motion::skeleton::JOINT_NAMES;

/// The 21 joint names of the 63-D space, in slot order (slot `i` holds floats `3i..3i+3`).
pub fn pose_joint_names() -> &'static [&'static str] {
    &JOINT_NAMES[1..]
}

/// Canonical joints the Unitree G1 cannot express.
pub const G1_LACKING: [&str; 6] = ["neck", "head", "left_collar", "right_collar", "left_foot", "right_foot"];

/// The canonical joints `robot` cannot express; empty for a robot this table does not know
/// (then "without lacking joints" equals "all joints"). Robot names are matched
/// case-insensitively: `g1`, `unitree_g1`, `unitree_g1_29dof`, `g1_29dof`.
pub fn lacking_joints(robot: &str) -> Vec<String> {
    match robot.to_ascii_lowercase().as_str() {
        "g1" | "unitree_g1" | "unitree_g1_29dof" | "g1_29dof" => G1_LACKING.iter().map(|s| s.to_string()).collect(),
        _ => vec![],
    }
}

/// Body-part groups of the 21 joints (each joint in exactly one), for per-group MPJRE.
pub const BODY_GROUPS: [(&str, &[&str]); 4] = [
    ("legs", &["left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot"]),
    ("spine", &["spine1", "spine2", "spine3"]),
    ("head", &["neck", "head"]),
    ("arms", &["left_collar", "right_collar", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"]),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_partition_the_21_joints_and_g1_names_exist() {
        let mut all: Vec<&str> = BODY_GROUPS.iter().flat_map(|g| g.1.iter().copied()).collect();
        all.sort_unstable();
        let mut want = pose_joint_names().to_vec();
        want.sort_unstable();
        assert_eq!(all, want);
        assert!(G1_LACKING.iter().all(|j| pose_joint_names().contains(j)));
        assert_eq!(lacking_joints("G1").len(), 6);
        assert!(lacking_joints("h1").is_empty());
    }
}
