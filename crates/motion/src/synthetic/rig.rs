//! The `wbwam-synth` rig: its joints and their indices, proportions and channel orders, and forward
//! kinematics.

use crate::rotation::{add, Axis, EulerOrder, Quat, Vec3};

/// Angle of the arms below horizontal at zero rotation (degrees): the rig's A-pose.
pub(super) const ARM_DROP_DEG: f64 = 70.0;
/// Root channel order `Yrotation Xrotation Zrotation`: `R = Ry * Rx * Rz`.
pub(super) const ROOT_ORDER: EulerOrder = EulerOrder([Axis::Y, Axis::X, Axis::Z]);
/// Channel order of every other joint, `Zrotation Xrotation Yrotation`: `R = Rz * Rx * Ry`.
pub(super) const JOINT_ORDER: EulerOrder = EulerOrder([Axis::Z, Axis::X, Axis::Y]);

/// Joints of the rig; indices below follow the BVH (depth-first) order built by [`rig`].
pub(super) const N_JOINTS: usize = 26;
pub(super) const ROOT: usize = 0;
pub(super) const PELVIS: usize = 1;
pub(super) const THIGH: [usize; 2] = [2, 6];
pub(super) const CALF: [usize; 2] = [3, 7];
pub(super) const FOOT: [usize; 2] = [4, 8];
pub(super) const TOE: [usize; 2] = [5, 9];
/// `Spine_01`, `Spine_02`, `Spine_03`, `Chest`: trunk bends are spread evenly over these four.
pub(super) const SPINE: [usize; 4] = [10, 11, 12, 13];
pub(super) const NECK: usize = 14;
pub(super) const HEAD: usize = 15;
pub(super) const CLAVICLE: [usize; 2] = [16, 21];
pub(super) const UPPER_ARM: [usize; 2] = [17, 22];
pub(super) const FOREARM: [usize; 2] = [18, 23];
pub(super) const TWIST: [usize; 2] = [19, 24];
pub(super) const HAND: [usize; 2] = [20, 25];
/// Heel contact point in the `Foot` joint frame (cm): ground level, behind the ankle.
pub(super) const HEEL: Vec3 = [0.0, -7.0, -5.0];
/// `Calf` offset from `Thigh` and `Foot` offset from `Calf` (cm): the thigh and shank segments.
pub(super) const THIGH_SEGMENT: Vec3 = [0.0, -42.5, 0.5];
pub(super) const SHANK_SEGMENT: Vec3 = [0.0, -43.0, -1.0];

/// One rig joint: parent-relative offset in cm (rig frames are world-aligned at zero).
pub(super) struct JointDef {
    pub(super) name: &'static str,
    pub(super) parent: Option<usize>,
    pub(super) offset: Vec3,
    /// Offset of the `End Site` for leaf joints (cm).
    pub(super) end_site: Option<Vec3>,
}

/// The `wbwam-synth` rig in BVH order. Proportions of a 1.75 m adult (hip 92.5 cm, knee 50 cm,
/// ankle 7 cm, shoulder 143.5 cm, head top 175 cm; upper arm 32.5 cm, forearm 25.5 cm).
pub(super) fn rig() -> Vec<JointDef> {
    let drop = ARM_DROP_DEG.to_radians();
    // Along the A-pose arm: `s` = +1 left (+X), -1 right.
    let arm = |s: f64, len: f64| [s * len * drop.cos(), -len * drop.sin(), 0.0];
    let joint = |name, parent, offset, end_site| JointDef { name, parent: Some(parent), offset, end_site };
    let mut r = vec![JointDef { name: "Root", parent: None, offset: [0.0; 3], end_site: None }];
    r.push(joint("Pelvis", ROOT, [0.0, 96.0, 0.0], None));
    for (s, names) in
        [(1.0, ["Thigh_L", "Calf_L", "Foot_L", "Toe_L"]), (-1.0, ["Thigh_R", "Calf_R", "Foot_R", "Toe_R"])]
    {
        let thigh = r.len();
        r.push(joint(names[0], PELVIS, [9.0 * s, -3.5, 0.0], None));
        r.push(joint(names[1], thigh, THIGH_SEGMENT, None));
        r.push(joint(names[2], thigh + 1, SHANK_SEGMENT, None));
        r.push(joint(names[3], thigh + 2, [0.0, -7.0, 13.0], Some([0.0, 0.0, 7.5])));
    }
    r.push(joint("Spine_01", PELVIS, [0.0, 8.0, -1.0], None));
    r.push(joint("Spine_02", SPINE[0], [0.0, 11.0, -0.5], None));
    r.push(joint("Spine_03", SPINE[1], [0.0, 11.0, 0.5], None));
    r.push(joint("Chest", SPINE[2], [0.0, 12.0, 1.0], None));
    r.push(joint("Neck", SPINE[3], [0.0, 13.5, -1.5], None));
    r.push(joint("Head", NECK, [0.0, 11.0, 1.5], Some([0.0, 12.5, 0.0])));
    for (s, names) in [
        (1.0, ["Clavicle_L", "UpperArm_L", "Forearm_L", "ForearmTwist_L", "Hand_L"]),
        (-1.0, ["Clavicle_R", "UpperArm_R", "Forearm_R", "ForearmTwist_R", "Hand_R"]),
    ] {
        let clavicle = r.len();
        r.push(joint(names[0], SPINE[3], [3.0 * s, 8.5, 1.5], None));
        r.push(joint(names[1], clavicle, [16.0 * s, -3.0, -2.0], None));
        r.push(joint(names[2], clavicle + 1, arm(s, 32.5), None));
        r.push(joint(names[3], clavicle + 2, arm(s, 12.5), None));
        r.push(joint(names[4], clavicle + 3, arm(s, 13.0), Some(arm(s, 9.0))));
    }
    r
}

/// Local rotations of every rig joint; the root entry is the root's world rotation.
pub(super) type Pose = [Quat; N_JOINTS];

/// Forward kinematics: world rotations and positions (cm) with the root at `root_pos`.
pub(super) fn forward(rig: &[JointDef], local: &Pose, root_pos: Vec3) -> (Vec<Quat>, Vec<Vec3>) {
    let mut rot = Vec::with_capacity(rig.len());
    let mut pos = Vec::with_capacity(rig.len());
    for (j, def) in rig.iter().enumerate() {
        match def.parent {
            None => {
                rot.push(local[j]);
                pos.push(add(root_pos, def.offset));
            }
            Some(p) => {
                pos.push(add(pos[p], rot[p].rotate(def.offset)));
                rot.push(rot[p] * local[j]);
            }
        }
    }
    (rot, pos)
}
