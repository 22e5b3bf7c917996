//! The canonical skeleton: SMPL-X body joints 0-21 (pelvis + the 21 joints of the 63-D) and its rest pose.
//!
//! World frame of the canonical skeleton: Y up, the body faces +Z, its left is +X (as SMPL).
//! Rest pose: a T-pose (arms straight out along +/-X, palms down, legs straight down) of a 1.70 m adult.
//! Units: meters.
//!
//! Segment lengths are fractions of body height H from D. A. Winter, *Biomechanics and Motor Control
//! of Human Movement*, 4th ed., Wiley 2009, Fig. 4.1 ("segment lengths expressed as a fraction of body
//! height H"): hip (greater trochanter) height 0.530H, knee height 0.285H, ankle height 0.039H, foot
//! length 0.152H, shoulder height 0.818H, chin height 0.870H, shoulder width 0.259H, hip width 0.191H,
//! upper arm 0.186H, forearm 0.146H. Where the table has no landmark for an SMPL joint we state the choice:
//! hip joint centres sit at a quarter of the hip width either side of the pelvis centre; the spine
//! joints divide pelvis-to-neck (0.530H to 0.818H) in four equal parts; the collars sit at neck height,
//! a quarter of the shoulder width out; the SMPL "foot" joint is the ball of the foot, 3/4 of the foot
//! length ahead of the ankle at ground level.

use std::f64::consts::FRAC_1_SQRT_2;

use crate::rotation::{Quat, Vec3};

/// The turn from a Z-up world (AMASS, 3ds Max exports) into the canonical Y-up one: -90 degrees
/// about X, so +Z (up) becomes +Y and +Y becomes -Z. Its inverse ([`Quat::conj`]) turns the
/// canonical world into a Z-up one (the robot world).
pub const Z_UP_TO_Y_UP: Quat = Quat { w: FRAC_1_SQRT_2, x: -FRAC_1_SQRT_2, y: 0.0, z: 0.0 };

/// Number of joints in the 63-D motion space (SMPL-X body joints 1-21).
pub const NUM_JOINTS: usize = 21;
/// Floats per frame in the motion space (21 joints x axis-angle).
pub const POSE_DIM: usize = NUM_JOINTS * 3;
/// Joints of the canonical skeleton including the pelvis (joint 0).
pub const NUM_SKELETON_JOINTS: usize = NUM_JOINTS + 1;
/// Height of the canonical adult in meters.
pub const CANONICAL_HEIGHT_M: f64 = 1.70;

/// Joint names, pelvis first, then SMPL order (index i >= 1 is 63-D slot i - 1).
pub const JOINT_NAMES: [&str; NUM_SKELETON_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
];

/// Parent of each skeleton joint (pelvis = -1), SMPL kinematic tree.
pub const PARENTS: [i32; NUM_SKELETON_JOINTS] =
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19];

/// Index of a skeleton joint by name.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

/// Children of a skeleton joint.
pub fn children(j: usize) -> impl Iterator<Item = usize> {
    (0..NUM_SKELETON_JOINTS).filter(move |&c| PARENTS[c] == j as i32)
}

/// Rest offsets, parent-relative, in meters, pelvis first (the pelvis entry is its rest position
/// above the ground). See the module doc for the anthropometric source.
pub fn rest_offsets() -> [Vec3; NUM_SKELETON_JOINTS] {
    let h = CANONICAL_HEIGHT_M;
    let hip_y = 0.530 * h;
    let knee_y = 0.285 * h;
    let ankle_y = 0.039 * h;
    let neck_y = 0.818 * h;
    let spine_step = (neck_y - hip_y) / 4.0;
    let hip_x = 0.191 * h / 4.0;
    let collar_x = 0.259 * h / 4.0;
    let shoulder_x = 0.259 * h / 2.0;
    let upper_arm = 0.186 * h;
    let forearm = 0.146 * h;
    let head = (0.870 - 0.818) * h;
    let toe_z = 0.75 * 0.152 * h;
    let mut o = [[0.0; 3]; NUM_SKELETON_JOINTS];
    o[0] = [0.0, hip_y, 0.0];
    o[1] = [hip_x, 0.0, 0.0];
    o[2] = [-hip_x, 0.0, 0.0];
    o[3] = [0.0, spine_step, 0.0];
    o[4] = [0.0, knee_y - hip_y, 0.0];
    o[5] = [0.0, knee_y - hip_y, 0.0];
    o[6] = [0.0, spine_step, 0.0];
    o[7] = [0.0, ankle_y - knee_y, 0.0];
    o[8] = [0.0, ankle_y - knee_y, 0.0];
    o[9] = [0.0, spine_step, 0.0];
    o[10] = [0.0, -ankle_y, toe_z];
    o[11] = [0.0, -ankle_y, toe_z];
    o[12] = [0.0, spine_step, 0.0];
    o[13] = [collar_x, spine_step, 0.0];
    o[14] = [-collar_x, spine_step, 0.0];
    o[15] = [0.0, head, 0.0];
    o[16] = [shoulder_x - collar_x, 0.0, 0.0];
    o[17] = [-(shoulder_x - collar_x), 0.0, 0.0];
    o[18] = [upper_arm, 0.0, 0.0];
    o[19] = [-upper_arm, 0.0, 0.0];
    o[20] = [forearm, 0.0, 0.0];
    o[21] = [-forearm, 0.0, 0.0];
    o
}

/// Rest direction of the segment that a joint's rotation swings, in the canonical world: the
/// direction from the joint to its main child (wrists and head, which end the tree here, point
/// along their incoming segment: hand along the forearm, head top straight up).
pub fn segment_child(j: usize) -> Option<usize> {
    match j {
        0 => Some(3),   // pelvis -> spine1 (canonicalize takes the pelvis frame from the source pelvis)
        9 => Some(12),  // spine3 -> neck (the collars give the left axis)
        15 | 20 | 21 | 10 | 11 => None,
        _ => children(j).next(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn z_up_to_y_up_turns_up_into_up_and_is_a_rotation() {
        let close = |a: Vec3, b: Vec3| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-15);
        assert!(close(Z_UP_TO_Y_UP.rotate([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0]), "Z-up's up is the canonical up");
        assert!(close(Z_UP_TO_Y_UP.rotate([0.0, 1.0, 0.0]), [0.0, 0.0, -1.0]));
        assert!(close(Z_UP_TO_Y_UP.conj().rotate([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]), "the inverse turns Y up into Z up");
        let q = Quat::from_axis_angle([-std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        assert!(close([q.w, q.x, q.y], [Z_UP_TO_Y_UP.w, Z_UP_TO_Y_UP.x, Z_UP_TO_Y_UP.y]), "-90 degrees about X");
    }

    #[test]
    fn tree_is_topological_and_named() {
        for (j, p) in PARENTS.iter().enumerate().skip(1) {
            assert!((*p as usize) < j, "parent of {} comes after it", JOINT_NAMES[j]);
        }
        assert_eq!(joint_index("left_wrist"), Some(20));
        assert_eq!(JOINT_NAMES[PARENTS[18] as usize], "left_shoulder");
    }

    #[test]
    fn rest_pose_proportions() {
        // Forward kinematics of the T-pose: heights match Winter's fractions.
        let o = rest_offsets();
        let mut p = [[0.0; 3]; NUM_SKELETON_JOINTS];
        for j in 0..NUM_SKELETON_JOINTS {
            let base = if PARENTS[j] < 0 { [0.0; 3] } else { p[PARENTS[j] as usize] };
            p[j] = crate::rotation::add(base, o[j]);
        }
        let h = CANONICAL_HEIGHT_M;
        assert!((p[4][1] - 0.285 * h).abs() < 1e-12);
        assert!((p[7][1] - 0.039 * h).abs() < 1e-12);
        assert!(p[10][1].abs() < 1e-12, "ball of the foot on the ground");
        assert!((p[16][1] - 0.818 * h).abs() < 1e-12);
        assert!((p[16][0] - 0.259 * h / 2.0).abs() < 1e-12);
        assert!((p[20][0] - p[16][0] - (0.186 + 0.146) * h).abs() < 1e-12);
        // Left is +X.
        assert!(p[1][0] > 0.0 && p[20][0] > 0.0 && p[2][0] < 0.0);
    }
}
