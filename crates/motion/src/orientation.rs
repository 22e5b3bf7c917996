//! Reading a file's world and zero-pose orientation, for mappings found without a profile (the name
//! heuristic and the skeleton fallback): a profile states these, an automatic mapping reads them.
//!
//! Three readings, each said in a note:
//!
//! 1. **The world's up axis**, from the motion: the head stands above the feet. Over the clip's
//!    frames (up to [`SAMPLED_FRAMES`], evenly spaced) the world axis nearest the mean direction from
//!    the feet to the head is up when the head lies within 45 degrees of it in at least half the
//!    frames. A clip that never stands (a roll on the floor) leaves the zero pose to say, when it
//!    stands along +Y or +Z. +Y and +Z are read (`up` of a mapping); any other axis is an error.
//! 2. **The zero pose's orientation**: standing upright in that world and facing forward (its left,
//!    right hip to left hip, within 45 degrees of +X), it needs nothing, and the conversion is the one
//!    of a profile. Standing upright but facing another way, or standing along another world axis
//!    (lying on its back, on its side), the zero pose's turn onto the T-pose is the mapping's
//!    `zero_pose`, when its up (pelvis to head) and left lie within 30 degrees of world axes.
//! 3. **The pelvis frame**, when the zero pose does not stand (a stick whose bones all run along one
//!    local axis, as Bandai's and LAFAN1's): the pelvis joint's local axis that points up in the motion
//!    (the world's up seen from the pelvis, averaged over the frames, within 30 degrees of an axis)
//!    becomes the pelvis's `[frames]` entry, left taken from the hip line. Where no axis is that
//!    near, the spine's direction in the zero pose gives up (the rule for profiles). An up axis
//!    within 30 degrees of the hip line is an error naming the joints: no reading is consistent.
//!    The limbs of such a zero pose get their rest frames from the knees and elbows (one frame
//!    per limb, from the hinge's bone and flexion axis): the minimal swing from a stick would set
//!    each limb's twist by the stick's direction, not by the body.

use crate::bvh::Bvh;
use crate::rig::{frame_from_pairs, frame_spec, RigProfile, SignedAxis};
use crate::rotation::{add, dot, norm, normalized, scale, sub, Axis, Mat3, Vec3};

/// Frames of the clip sampled for the readings.
pub const SAMPLED_FRAMES: usize = 240;
/// The head lies within this angle of the up axis in a frame that agrees, degrees.
const HEAD_ABOVE_DEG: f64 = 45.0;
/// A zero pose stands upright in the world when its up is within this angle of the world's.
const UPRIGHT_DEG: f64 = 45.0;
/// A direction snaps to a world or local axis within this angle, degrees.
const SNAP_DEG: f64 = 30.0;
/// The pelvis up axis may not come nearer the hip line than this, degrees (as for profiles).
const HIP_LINE_DEG: f64 = 30.0;

/// Why no reading of a file's orientation is consistent, naming the joints.
#[derive(Debug, thiserror::Error)]
pub enum OrientationError {
    /// The head stands above the feet along a world axis the mapping format cannot state.
    #[error("the head `{head}` stands above the feet `{feet}` along {axis} of the file's world ({agree} of {frames} frames); only +y and +z up worlds are read")]
    WorldUp {
        /// The head joint.
        head: String,
        /// The foot joints.
        feet: String,
        /// The world axis, e.g. `-y`.
        axis: String,
        /// Frames agreeing.
        agree: usize,
        /// Frames read.
        frames: usize,
    },
    /// Neither the motion nor the zero pose says where up is.
    #[error("no up axis is consistent: the head `{head}` stands above the feet `{feet}` along one world axis in only {agree} of {frames} frames, and the zero pose does not stand along +y or +z")]
    NoWorldUp {
        /// The head joint.
        head: String,
        /// The foot joints.
        feet: String,
        /// Frames agreeing with the best axis.
        agree: usize,
        /// Frames read.
        frames: usize,
    },
    /// The pelvis's up axis from the motion runs along the hip line.
    #[error("the pelvis joint `{pelvis}` points up along its local {axis} in the motion, within {HIP_LINE_DEG} degrees of the hip line `{right_hip}` -> `{left_hip}`: no pelvis frame is consistent")]
    PelvisAlongHips {
        /// The pelvis joint.
        pelvis: String,
        /// Its local axis that points up.
        axis: String,
        /// The left hip joint.
        left_hip: String,
        /// The right hip joint.
        right_hip: String,
    },
    /// A mapping without the joints the readings need.
    #[error("the mapping `{rig}` lacks the {joint} its orientation is read from")]
    Unmapped {
        /// The mapping's name.
        rig: String,
        /// What is missing.
        joint: &'static str,
    },
}

/// Read the world's up axis, the zero pose's orientation and, where needed, the pelvis frame of
/// `bvh` into `profile` (module doc); returns one note per reading for the user.
pub fn read_orientation(bvh: &Bvh, profile: &mut RigProfile) -> Result<Vec<String>, OrientationError> {
    let joint = |c: usize| profile.joints[c].as_deref().and_then(|n| bvh.joint(n));
    let missing = |joint: &'static str| OrientationError::Unmapped { rig: profile.name.clone(), joint };
    let pelvis = joint(0).ok_or_else(|| missing("pelvis"))?;
    let head = joint(15).or(joint(12)).or(joint(9)).ok_or_else(|| missing("head, neck or spine3"))?;
    let feet = [joint(10).or(joint(7)).or(joint(4)), joint(11).or(joint(8)).or(joint(5))];
    let [Some(lf), Some(rf)] = feet else { return Err(missing("feet, ankles or knees")) };
    let (Some(lhip), Some(rhip)) = (joint(1), joint(2)) else { return Err(missing("hips")) };
    let name = |j: usize| bvh.joints[j].name.clone();
    let feet_names = format!("{}, {}", name(lf), name(rf));

    let p0 = bvh.zero_pose_positions();
    let up0 = normalized(sub(p0[head], p0[pelvis]));
    let left0 = normalized(sub(p0[lhip], p0[rhip]));
    // The zero pose stands when both feet hang below the pelvis along its up.
    let stands = up0.is_some_and(|u| {
        [lf, rf].iter().all(|&f| {
            let v = sub(p0[f], p0[pelvis]);
            dot(v, u) < -0.5 * norm(v)
        })
    });

    // 1. The world's up axis, from the motion.
    let frames: Vec<usize> = sampled(bvh.frames()).collect();
    let mut mean = [0.0; 3];
    let mut dirs = Vec::with_capacity(frames.len());
    for &t in &frames {
        let (_, p) = bvh.world(t);
        let feet_mid = scale(add(p[lf], p[rf]), 0.5);
        if let Some(d) = normalized(sub(p[head], feet_mid)) {
            mean = add(mean, d);
            dirs.push(d);
        }
    }
    let (axis, _) = SignedAxis::nearest(mean);
    let agree = dirs.iter().filter(|d| dot(**d, axis.vector()) > HEAD_ABOVE_DEG.to_radians().cos()).count();
    let mut notes = Vec::new();
    let world_up = if !dirs.is_empty() && 2 * agree >= dirs.len() {
        let up = match (axis.axis, axis.sign > 0.0) {
            (Axis::Y, true) => Axis::Y,
            (Axis::Z, true) => Axis::Z,
            _ => {
                return Err(OrientationError::WorldUp { head: name(head), feet: feet_names, axis: axis.to_string(), agree, frames: dirs.len() });
            }
        };
        notes.push(format!("world up {axis}: the head `{}` stands above the feet `{feet_names}` in {agree} of {} frames", name(head), dirs.len()));
        up
    } else {
        // The motion does not say; a standing zero pose may.
        let standing_along = up0.filter(|_| stands).map(SignedAxis::nearest).filter(|(a, deg)| *deg < UPRIGHT_DEG && a.sign > 0.0 && a.axis != Axis::X);
        let Some((a, _)) = standing_along else {
            return Err(OrientationError::NoWorldUp { head: name(head), feet: feet_names, agree, frames: dirs.len() });
        };
        notes.push(format!("world up {a}: the zero pose stands along it (the head `{}` stands above the feet in only {agree} of {} frames)", name(head), dirs.len()));
        a.axis
    };
    profile.up = world_up;

    // 2. The zero pose's orientation.
    let up_vec = world_up.unit();
    let upright = up0.is_some_and(|u| stands && dot(u, up_vec) > UPRIGHT_DEG.to_radians().cos());
    if upright {
        // Standing in the world: forward is +Z for Y up and -Y for Z up, so left is +X in both.
        let left_h = left0.and_then(|l| normalized(sub(l, scale(up_vec, dot(l, up_vec)))));
        match left_h {
            Some(l) if dot(l, [1.0, 0.0, 0.0]) > UPRIGHT_DEG.to_radians().cos() => {
                notes.push("the zero pose stands upright in the world, facing forward".to_string());
            }
            Some(l) => {
                let (left_axis, _) = SignedAxis::nearest(l);
                let up_axis = SignedAxis { axis: world_up, sign: 1.0 };
                if let Some(m) = turn(up_axis, left_axis) {
                    notes.push(zero_pose_note(&m, &format!("the zero pose stands upright but faces another way (its left is {left_axis})")));
                    profile.zero_pose = Some(m);
                }
            }
            None => notes.push("the zero pose stands upright; its hips give no left, so it is taken to face forward".to_string()),
        }
        return Ok(notes);
    }
    let snapped = |v: Option<Vec3>| v.map(SignedAxis::nearest).filter(|(_, deg)| *deg < SNAP_DEG).map(|(a, _)| a);
    if stands {
        if let Some(m) = snapped(up0).zip(snapped(left0)).and_then(|(u, l)| turn(u, l)) {
            let up_axis = snapped(up0).map_or_else(String::new, |a| a.to_string());
            notes.push(zero_pose_note(&m, &format!("the zero pose lies, its up along {up_axis} of the world")));
            profile.zero_pose = Some(m);
            return Ok(notes);
        }
    }

    // 3. The zero pose does not stand: the pelvis frame and the limb frames from the motion.
    notes.extend(pelvis_frame_from_motion(bvh, profile, &frames, [pelvis, lhip, rhip], left0, up_vec)?);
    notes.extend(limb_frames_from_hinges(bvh, profile, &frames));
    Ok(notes)
}

/// The pelvis's `[frames]` entry of a zero pose that does not stand (module doc, reading 3).
fn pelvis_frame_from_motion(bvh: &Bvh, profile: &mut RigProfile, frames: &[usize], [pelvis, lhip, rhip]: [usize; 3], hip_line: Option<Vec3>, up_vec: Vec3) -> Result<Vec<String>, OrientationError> {
    let name = |j: usize| bvh.joints[j].name.clone();
    let pelvis_name = name(pelvis);
    if profile.frames.contains_key(&pelvis_name) {
        return Ok(vec![]);
    }
    let mut local_up = [0.0; 3];
    for &t in frames {
        let (g, _) = bvh.world(t);
        local_up = add(local_up, g[pelvis].conj().rotate(up_vec));
    }
    let (up_local, deg) = SignedAxis::nearest(local_up);
    if frames.is_empty() || deg >= SNAP_DEG {
        return Ok(vec![format!(
            "the zero pose does not stand and the pelvis `{pelvis_name}` points up along no local axis in the motion (nearest {up_local}, {deg:.0} degrees off): its up is the spine's direction in the zero pose"
        )]);
    }
    // The hip line in the pelvis's own frame: the zero pose's, where every rotation is zero.
    let hip_line = hip_line.unwrap_or([0.0; 3]);
    if dot(up_local.vector(), hip_line).abs() > HIP_LINE_DEG.to_radians().cos() {
        return Err(OrientationError::PelvisAlongHips { pelvis: pelvis_name, axis: up_local.to_string(), left_hip: name(lhip), right_hip: name(rhip) });
    }
    // Left: the local axis across `up_local` nearest the hip line (only up enters the conversion).
    let left_local = SignedAxis::ALL
        .iter()
        .filter(|a| a.axis != up_local.axis)
        .copied()
        .max_by(|a, b| dot(a.vector(), hip_line).total_cmp(&dot(b.vector(), hip_line)))
        .unwrap_or(SignedAxis::ALL[0]);
    let Some(m) = frame_from_pairs(&[(up_local, axis(Axis::Y, 1.0)), (left_local, axis(Axis::X, 1.0))]) else { return Ok(vec![]) };
    let note = format!(
        "the zero pose does not stand: pelvis frame from the motion, `{pelvis_name}` local {up_local} is up (the world's up averaged over {} frames lies {deg:.1} degrees from it), [frames] {pelvis_name} = \"{}\"",
        frames.len(),
        frame_spec(&m).unwrap_or_default()
    );
    profile.frames.insert(pelvis_name, m);
    Ok(vec![note])
}

/// A limb of the canonical skeleton: its joints top down, the hinge among them and the joint
/// ending the hinge's segment, the segment's T-pose direction and the hinge's flexion axis
/// (canonical: the shin swings back about +X, a T-pose forearm forward about -Y on the left, +Y
/// on the right).
struct Limb {
    name: &'static str,
    joints: [usize; 4],
    hinge: usize,
    below: usize,
    bone: SignedAxis,
    flexion: SignedAxis,
    /// The limb's last joint (the toe) points forward in the T-pose, not along the limb: it ends
    /// the canonical tree, so the conversion does not swing it onto a segment.
    end_forward: bool,
}

const fn axis(axis: Axis, sign: f64) -> SignedAxis {
    SignedAxis { axis, sign }
}

const LIMBS: [Limb; 4] = [
    Limb { name: "left leg", joints: [1, 4, 7, 10], hinge: 4, below: 7, bone: axis(Axis::Y, -1.0), flexion: axis(Axis::X, 1.0), end_forward: true },
    Limb { name: "right leg", joints: [2, 5, 8, 11], hinge: 5, below: 8, bone: axis(Axis::Y, -1.0), flexion: axis(Axis::X, 1.0), end_forward: true },
    Limb { name: "left arm", joints: [13, 16, 18, 20], hinge: 18, below: 20, bone: axis(Axis::X, 1.0), flexion: axis(Axis::Y, -1.0), end_forward: false },
    Limb { name: "right arm", joints: [14, 17, 19, 21], hinge: 19, below: 21, bone: axis(Axis::X, -1.0), flexion: axis(Axis::Y, 1.0), end_forward: false },
];

/// Smallest mean flexion of a hinge over the clip for its axis to count, degrees.
const HINGE_MIN_DEG: f64 = 3.0;

/// The rest frames of a zero pose that does not stand, limb by limb, from the knees and elbows: a
/// BVH zero pose has every joint frame on the world's axes, so one frame serves a whole limb, fixed
/// by the hinge's bone (its offset to the joint below, a local axis) and its flexion axis (the mean
/// of its rotations over the clip, a local axis across the bone). Each limb joint without an entry
/// gets it; the conversion then swings it onto its own segment (see `canonicalize`). This is how
/// the LAFAN1 and Bandai profiles' tables were measured. A limb whose bone or hinge runs along no
/// local axis keeps the plain swings, and the note says so.
fn limb_frames_from_hinges(bvh: &Bvh, profile: &mut RigProfile, frames: &[usize]) -> Vec<String> {
    let joint = |p: &RigProfile, c: usize| p.joints[c].as_deref().and_then(|n| bvh.joint(n));
    let p0 = bvh.zero_pose_positions();
    let mut set = Vec::new();
    let mut kept = Vec::new();
    for limb in &LIMBS {
        let (Some(hinge), Some(below)) = (joint(profile, limb.hinge), joint(profile, limb.below)) else {
            kept.push(format!("{} (no joint below its hinge)", limb.name));
            continue;
        };
        let (bone, bone_deg) = SignedAxis::nearest(sub(p0[below], p0[hinge]));
        let mut flex = [0.0; 3];
        for &t in frames {
            flex = add(flex, bvh.local_rotation(hinge, bvh.frame(t)).to_axis_angle());
        }
        flex = scale(flex, 1.0 / frames.len().max(1) as f64);
        // Only the part across the bone flexes; the rest is twist.
        let across = sub(flex, scale(bone.vector(), dot(flex, bone.vector())));
        let (hinge_axis, hinge_deg) = SignedAxis::nearest(across);
        if bone_deg >= SNAP_DEG || hinge_deg >= SNAP_DEG || hinge_axis.axis == bone.axis || norm(across).to_degrees() < HINGE_MIN_DEG {
            kept.push(format!("{} (bone {bone} {bone_deg:.0} degrees off, flexion {hinge_axis} {hinge_deg:.0} degrees off, mean {:.0} degrees)", limb.name, norm(across).to_degrees()));
            continue;
        }
        let Some(m) = frame_from_pairs(&[(bone, limb.bone), (hinge_axis, limb.flexion)]) else { continue };
        let spec = frame_spec(&m).unwrap_or_default();
        for (k, &c) in limb.joints.iter().enumerate() {
            let Some(j) = joint(profile, c) else { continue };
            // The toe: its bone (from the ankle, the zero pose's direction) forward, turned about the
            // flexion axis as the ankle's swing turns the foot.
            let toe = (limb.end_forward && k == 3)
                .then(|| SignedAxis::nearest(sub(p0[j], p0[below])))
                .filter(|(_, deg)| *deg < SNAP_DEG)
                .and_then(|(v, _)| frame_from_pairs(&[(v, axis(Axis::Z, 1.0)), (hinge_axis, limb.flexion)]));
            profile.frames.entry(bvh.joints[j].name.clone()).or_insert(toe.unwrap_or(m));
        }
        set.push(format!("{} \"{spec}\" (`{}` flexes about local {hinge_axis}, its bone runs along {bone})", limb.name, bvh.joints[hinge].name));
    }
    let mut notes = Vec::new();
    if !set.is_empty() {
        notes.push(format!("limb rest frames from the hinges (one frame per limb in [frames]): {}", set.join("; ")));
    }
    if !kept.is_empty() {
        notes.push(format!("limb rest frames are minimal swings from the zero pose for the {}", kept.join("; ")));
    }
    notes
}

/// Frame indices sampled evenly over a clip of `n` frames.
fn sampled(n: usize) -> impl Iterator<Item = usize> {
    let k = n.min(SAMPLED_FRAMES);
    (0..k).map(move |i| if k > 1 { i * (n - 1) / (k - 1) } else { 0 })
}

/// The turn taking a zero pose whose up is `up` and left is `left` (world axes) onto the T-pose
/// (canonical Y up, X left); `None` when the two are not across each other.
fn turn(up: SignedAxis, left: SignedAxis) -> Option<Mat3> {
    frame_from_pairs(&[(up, SignedAxis { axis: Axis::Y, sign: 1.0 }), (left, SignedAxis { axis: Axis::X, sign: 1.0 })])
}

fn zero_pose_note(m: &Mat3, why: &str) -> String {
    format!("{why}: rest frames turned by zero_pose = \"{}\"", frame_spec(m).unwrap_or_default())
}
