//! Built-in procedural motion source: a rig of its own ("wbwam-synth") and seeded cycles of walking,
//! reaching, squatting and waving, written as BVH, so that a machine with no data can run the whole
//! pipeline.
//!
//! The rig is deliberately unlike the canonical skeleton, so that the pipeline's rig handling is
//! exercised rather than bypassed: joint names of its own, centimeters, a ground-level `Root` with the
//! `Pelvis` above it, joints the canonical skeleton lacks (`Spine_03`, `ForearmTwist_L/R`), a root
//! channel order (`Yrotation Xrotation Zrotation`) unlike the other joints' (`Zrotation Xrotation
//! Yrotation`), and an A-pose zero: at zero rotation the arms hang 70 degrees below horizontal.
//! World frame: Y up, the body faces +Z, its left is +X; joint frames at zero are world-aligned.
//!
//! Motions are authored as anatomical angles (flexion, abduction, axial rotation, in degrees) of a
//! body standing with its arms hanging straight down, then expressed in the rig's own joint frames:
//! the arm chain carries the fixed correction from the rig's A-pose zero ([`a_pose_fix`]), so an arm
//! held horizontal is a 70 degree shoulder rotation away from zero. The root height keeps the lowest
//! foot point on the ground and standing motions keep the feet planted, so root motion follows from
//! the legs instead of being authored separately.

use std::f64::consts::{PI, TAU};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::rotation::{add, Axis, EulerOrder, Quat, Vec3};

/// Rig name of the synthetic BVH files (the key the rig registry knows them by).
pub const SYNTH_RIG: &str = "wbwam-synth";
/// The synthetic rig's length unit (centimeters) in meters.
pub const UNITS_TO_METERS: f64 = 0.01;
/// Frame rate the synthetic source is written at unless asked otherwise, frames per second: the
/// canonical rate, so the default output needs no resampling.
pub const DEFAULT_FPS: f64 = crate::motion::CANONICAL_FPS;

/// Angle of the arms below horizontal at zero rotation (degrees): the rig's A-pose.
const ARM_DROP_DEG: f64 = 70.0;
/// Root channel order `Yrotation Xrotation Zrotation`: `R = Ry * Rx * Rz`.
const ROOT_ORDER: EulerOrder = EulerOrder([Axis::Y, Axis::X, Axis::Z]);
/// Channel order of every other joint, `Zrotation Xrotation Yrotation`: `R = Rz * Rx * Ry`.
const JOINT_ORDER: EulerOrder = EulerOrder([Axis::Z, Axis::X, Axis::Y]);

/// Joints of the rig; indices below follow the BVH (depth-first) order built by [`rig`].
const N_JOINTS: usize = 26;
const ROOT: usize = 0;
const PELVIS: usize = 1;
const THIGH: [usize; 2] = [2, 6];
const CALF: [usize; 2] = [3, 7];
const FOOT: [usize; 2] = [4, 8];
const TOE: [usize; 2] = [5, 9];
/// `Spine_01`, `Spine_02`, `Spine_03`, `Chest`: trunk bends are spread evenly over these four.
const SPINE: [usize; 4] = [10, 11, 12, 13];
const NECK: usize = 14;
const HEAD: usize = 15;
const CLAVICLE: [usize; 2] = [16, 21];
const UPPER_ARM: [usize; 2] = [17, 22];
const FOREARM: [usize; 2] = [18, 23];
const TWIST: [usize; 2] = [19, 24];
const HAND: [usize; 2] = [20, 25];
/// Heel contact point in the `Foot` joint frame (cm): ground level, behind the ankle.
const HEEL: Vec3 = [0.0, -7.0, -5.0];
/// `Calf` offset from `Thigh` and `Foot` offset from `Calf` (cm): the thigh and shank segments.
const THIGH_SEGMENT: Vec3 = [0.0, -42.5, 0.5];
const SHANK_SEGMENT: Vec3 = [0.0, -43.0, -1.0];
/// Hip abduction of quiet standing (degrees): feet a little apart.
const STANCE_HIP_ABD: f64 = 2.0;
/// Effective leg length (cm) used to turn hip swing into walking speed (hip height less a little
/// knee flexion), so stride and speed agree and the feet do not visibly skate.
const LEG_CM: f64 = 88.0;

/// The four kinds of synthetic motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SyntheticKind {
    /// Walking forward, sometimes on a slow turn.
    Walk,
    /// Reaching forward or up with one or both arms and back, the torso leaning with it.
    Reach,
    /// Squatting down and standing up, arms forward for balance.
    Squat,
    /// Raising one arm to the side and waving the forearm about the elbow.
    Wave,
}

impl SyntheticKind {
    /// Every kind, in the order [`generate`] emits them.
    pub const ALL: [SyntheticKind; 4] =
        [SyntheticKind::Walk, SyntheticKind::Reach, SyntheticKind::Squat, SyntheticKind::Wave];

    /// Lower-case name used in clip names (`synthetic_<name>_<index>`).
    pub fn name(self) -> &'static str {
        match self {
            SyntheticKind::Walk => "walk",
            SyntheticKind::Reach => "reach",
            SyntheticKind::Squat => "squat",
            SyntheticKind::Wave => "wave",
        }
    }
}

/// One generated clip: a complete BVH text on the `wbwam-synth` rig and its description.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticClip {
    /// Clip name, `synthetic_<kind>_<index>` with a three-digit index, e.g. `synthetic_walk_003`.
    pub name: String,
    /// What the clip shows.
    pub kind: SyntheticKind,
    /// Description; every text starts with `synthetic:` so synthetic data is never mistaken for capture.
    pub text: String,
    /// Complete BVH text (centimeters, degrees).
    pub bvh: String,
}

/// The canonical-to-synth joint mapping: (canonical SMPL joint name as in
/// [`crate::skeleton::JOINT_NAMES`], `wbwam-synth` joint name) for the pelvis and all 21 joints of the
/// 63-D, in canonical order. Each synth joint is the one whose rotation moves the canonical joint's
/// segment (`left_hip` = `Thigh_L`). `Root`, `Spine_03` and the `ForearmTwist` joints are unmapped and
/// must be folded into their neighbours.
pub fn rig_mapping() -> Vec<(&'static str, &'static str)> {
    vec![
        ("pelvis", "Pelvis"),
        ("left_hip", "Thigh_L"),
        ("right_hip", "Thigh_R"),
        ("spine1", "Spine_01"),
        ("left_knee", "Calf_L"),
        ("right_knee", "Calf_R"),
        ("spine2", "Spine_02"),
        ("left_ankle", "Foot_L"),
        ("right_ankle", "Foot_R"),
        ("spine3", "Chest"),
        ("left_foot", "Toe_L"),
        ("right_foot", "Toe_R"),
        ("neck", "Neck"),
        ("left_collar", "Clavicle_L"),
        ("right_collar", "Clavicle_R"),
        ("head", "Head"),
        ("left_shoulder", "UpperArm_L"),
        ("right_shoulder", "UpperArm_R"),
        ("left_elbow", "Forearm_L"),
        ("right_elbow", "Forearm_R"),
        ("left_wrist", "Hand_L"),
        ("right_wrist", "Hand_R"),
    ]
}

/// World positions (cm) of every rig joint at zero rotation with the root at the origin, in BVH
/// order. At zero the body stands upright on the ground (y = 0 under the feet), about 1.75 m tall,
/// arms in an A-pose 70 degrees below horizontal.
pub fn zero_pose_positions() -> Vec<(String, [f64; 3])> {
    let rig = rig();
    let (_, pos) = forward(&rig, &[Quat::IDENTITY; N_JOINTS], [0.0; 3]);
    rig.iter().zip(pos).map(|(j, p)| (j.name.to_string(), p)).collect()
}

/// Generate `clips_per_kind` clips of each kind, `seconds` long at `fps` frames per second, all
/// determined by `seed`. Clip `i` of a kind does not depend on `clips_per_kind`, and a clip's motion
/// does not depend on `fps` (the same motion sampled at another rate), so other rates exercise
/// resampling.
///
/// # Panics
/// If `seconds` or `fps` is not a positive finite number.
pub fn generate(seed: u64, clips_per_kind: usize, seconds: f64, fps: f64) -> Vec<SyntheticClip> {
    assert!(fps.is_finite() && fps > 0.0, "synthetic fps must be positive, got {fps}");
    assert!(seconds.is_finite() && seconds > 0.0, "synthetic seconds must be positive, got {seconds}");
    let rig = rig();
    let mut clips = Vec::with_capacity(SyntheticKind::ALL.len() * clips_per_kind);
    for (k, &kind) in SyntheticKind::ALL.iter().enumerate() {
        for i in 0..clips_per_kind {
            // One ChaCha stream per (kind, index): clips stay the same when more are asked for.
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(k as u64 + SyntheticKind::ALL.len() as u64 * i as u64);
            let plan = Plan::sample(kind, &mut rng, seconds);
            clips.push(SyntheticClip {
                name: format!("synthetic_{}_{:03}", kind.name(), i),
                kind,
                text: plan.text().to_string(),
                bvh: render(&rig, &plan, seconds, fps),
            });
        }
    }
    clips
}

/// Generate as [`generate`] and write `<name>.bvh` per clip plus `texts.tsv` (`name<TAB>text` per
/// line) into `dir` (created if missing). Each file is written under a hidden temporary name and
/// renamed, so a reader never sees a half-written file. Returns the BVH paths in generation order.
///
/// # Panics
/// As [`generate`].
pub fn write_dataset(dir: &Path, seed: u64, clips_per_kind: usize, seconds: f64, fps: f64) -> io::Result<Vec<PathBuf>> {
    fs::create_dir_all(dir)?;
    let clips = generate(seed, clips_per_kind, seconds, fps);
    let mut paths = Vec::with_capacity(clips.len());
    let mut tsv = String::new();
    for clip in &clips {
        let path = dir.join(format!("{}.bvh", clip.name));
        write_atomic(&path, &clip.bvh)?;
        paths.push(path);
        tsv.push_str(&format!("{}\t{}\n", clip.name, clip.text));
    }
    write_atomic(&dir.join("texts.tsv"), &tsv)?;
    Ok(paths)
}

/// Write `text` to `path` via a hidden sibling temporary file and a rename (atomic on one filesystem).
fn write_atomic(path: &Path, text: &str) -> io::Result<()> {
    let file_name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = path.with_file_name(format!(".{file_name}.tmp"));
    fs::write(&tmp, text)?;
    fs::rename(&tmp, path)
}

// ---------------------------------------------------------------------------------------------
// The rig.

/// One rig joint: parent-relative offset in cm (rig frames are world-aligned at zero).
struct JointDef {
    name: &'static str,
    parent: Option<usize>,
    offset: Vec3,
    /// Offset of the `End Site` for leaf joints (cm).
    end_site: Option<Vec3>,
}

/// The `wbwam-synth` rig in BVH order. Proportions of a 1.75 m adult (hip 92.5 cm, knee 50 cm,
/// ankle 7 cm, shoulder 143.5 cm, head top 175 cm; upper arm 32.5 cm, forearm 25.5 cm).
fn rig() -> Vec<JointDef> {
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
type Pose = [Quat; N_JOINTS];

/// Forward kinematics: world rotations and positions (cm) with the root at `root_pos`.
fn forward(rig: &[JointDef], local: &Pose, root_pos: Vec3) -> (Vec<Quat>, Vec<Vec3>) {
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

// ---------------------------------------------------------------------------------------------
// Anatomical angles (degrees) to rig-frame rotations.

/// Body side; mirroring across the sagittal plane keeps rotations about X and flips those about Y and Z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

impl Side {
    const BOTH: [Side; 2] = [Side::Left, Side::Right];

    fn i(self) -> usize {
        self as usize
    }
    /// +1 on the left (+X), -1 on the right: the sign of mirrored Y and Z rotations.
    fn s(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
    fn word(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
    fn pick(rng: &mut ChaCha8Rng) -> Side {
        if rng.gen_bool(0.5) {
            Side::Left
        } else {
            Side::Right
        }
    }
}

fn rx(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([1.0, 0.0, 0.0], deg.to_radians())
}
fn ry(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([0.0, 1.0, 0.0], deg.to_radians())
}
fn rz(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([0.0, 0.0, 1.0], deg.to_radians())
}

/// The rotation taking the rig's zero arm (70 degrees below horizontal, out to the side) to the
/// anatomical neutral arm hanging straight down: 20 degrees about Z, toward the body.
fn a_pose_fix(side: Side) -> Quat {
    rz(-side.s() * (90.0 - ARM_DROP_DEG))
}

/// A rotation `q` authored in the hanging-arm frame, expressed in the rig's A-pose frame, for joints
/// below the shoulder (their rest frame is the A-pose arm, their anatomy the hanging arm's).
fn in_arm_frame(side: Side, q: Quat) -> Quat {
    let fix = a_pose_fix(side);
    fix.conj() * q * fix
}

/// Shoulder (`UpperArm`) local rotation from anatomical angles of a hanging arm: `flex` raises it
/// forward, `abd` out to the side, `ext` turns it outward about its own axis (applied first).
fn shoulder(side: Side, flex: f64, abd: f64, ext: f64) -> Quat {
    rx(-flex) * rz(side.s() * abd) * ry(side.s() * ext) * a_pose_fix(side)
}

/// Elbow (`Forearm`) hinge flexion, forearm toward the front of the hanging arm.
fn elbow(side: Side, flex: f64) -> Quat {
    in_arm_frame(side, rx(-flex))
}

/// Forearm pronation (`ForearmTwist`): the palm turns from facing the body toward facing back.
fn forearm_twist(side: Side, pron: f64) -> Quat {
    in_arm_frame(side, ry(-side.s() * pron))
}

/// Wrist (`Hand`) extension: the back of the hand bends toward the forearm.
fn wrist(side: Side, ext: f64) -> Quat {
    in_arm_frame(side, rz(side.s() * ext))
}

/// Clavicle elevation (shrug) and protraction (shoulder forward).
fn clavicle(side: Side, elev: f64, protr: f64) -> Quat {
    rz(side.s() * elev) * ry(-side.s() * protr)
}

/// Hip (`Thigh`) local rotation: `flex` swings the thigh forward, `abd` out, `ext_rot` turns the toes
/// out. Flexion is applied last, so the ZXY middle angle stays within 90 - `abd` degrees and a thigh
/// flexed past horizontal in a squat does not reach Euler gimbal lock.
fn hip(side: Side, flex: f64, abd: f64, ext_rot: f64) -> Quat {
    rx(-flex) * rz(side.s() * abd) * ry(side.s() * ext_rot)
}

/// Hip axial rotation (degrees, as `ext_rot` of [`hip`]) that puts the ankle at lateral offset
/// `target_x` (cm, from the hip joint, pelvis frame) for the given abduction and knee flexion, so the
/// knees can push out over planted feet; the solution nearest `nominal`, or `nominal` if none reaches.
/// Hip flexion is about X and leaves the lateral offset alone, so it does not enter.
fn hip_rotation_for_ankle_x(side: Side, abd: f64, knee_flex: f64, target_x: f64, nominal: f64) -> f64 {
    // Ankle from hip in the thigh frame: v; after ry(u) its x is vx cos u + vz sin u, then rz(a)
    // gives x = cos a (vx cos u + vz sin u) - sin a vy. Solve rho cos(u - phi) = c for u.
    let v = add(THIGH_SEGMENT, knee(knee_flex).rotate(SHANK_SEGMENT));
    let a = (side.s() * abd).to_radians();
    let c = (target_x + a.sin() * v[1]) / a.cos();
    let (rho, phi) = (v[0].hypot(v[2]), v[2].atan2(v[0]));
    let want = (side.s() * nominal).to_radians();
    if rho < 1e-9 || c.abs() > rho {
        return nominal;
    }
    let spread = (c / rho).acos();
    // Signed difference from `want` in (-pi, pi], so the pick ignores whole turns.
    let off = |u: f64| (u - want + PI).rem_euclid(TAU) - PI;
    let (d1, d2) = (off(phi + spread), off(phi - spread));
    side.s() * (want + if d1.abs() <= d2.abs() { d1 } else { d2 }).to_degrees()
}

/// Knee (`Calf`) flexion: the shank swings back.
fn knee(flex: f64) -> Quat {
    rx(flex)
}

/// Ankle (`Foot`) dorsiflexion: the toes come up (negative = plantarflexion).
fn ankle(dorsi: f64) -> Quat {
    rx(-dorsi)
}

/// Toe (`Toe`) extension at the ball of the foot: the toes bend up.
fn toe(bend: f64) -> Quat {
    rx(-bend)
}

/// Trunk, neck or head bend: `flex` forward, `lat` toward the body's left, `twist` turning left.
fn bend(flex: f64, lat: f64, twist: f64) -> Quat {
    rx(flex) * rz(-lat) * ry(twist)
}

/// Smooth bump, 1 at `x = 0` and 0 at `x = +/-pi`; a higher `n` makes it narrower.
fn bump(x: f64, n: i32) -> f64 {
    (0.5 * (1.0 + x.cos())).powi(n)
}

/// Smoothstep on [0, 1], clamped outside: eases in and out with zero slope at both ends.
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Slow seeded noise (degrees): two sinusoids of 0.1-0.6 Hz, never faster than a body sways, so it
/// varies a clip without adding frame-to-frame jitter.
#[derive(Clone, Copy)]
struct Wobble {
    amp: f64,
    hz: [f64; 2],
    phase: [f64; 2],
}

impl Wobble {
    fn new(rng: &mut ChaCha8Rng, amp: f64) -> Wobble {
        Wobble {
            amp,
            hz: [rng.gen_range(0.1..0.6), rng.gen_range(0.1..0.6)],
            phase: [rng.gen_range(0.0..TAU), rng.gen_range(0.0..TAU)],
        }
    }
    fn at(&self, t: f64) -> f64 {
        let w = |k: usize| (TAU * self.hz[k] * t + self.phase[k]).sin();
        0.5 * self.amp * (w(0) + w(1))
    }
}

fn wobbles<const K: usize>(rng: &mut ChaCha8Rng, amp: f64) -> [Wobble; K] {
    std::array::from_fn(|_| Wobble::new(rng, amp))
}

// ---------------------------------------------------------------------------------------------
// Motions.

/// The sampled parameters of one clip.
enum Plan {
    Walk(Walk),
    Reach(Reach),
    Squat(Squat),
    Wave(Wave),
}

/// How a frame's root is placed on the ground plane (x, z in cm).
enum Ground {
    /// Walking: the root's own ground position.
    Travel([f64; 2]),
    /// Standing: the point midway between the ankles stays here.
    Anchor([f64; 2]),
}

/// One frame before root placement: local rotations and where on the ground the body is.
struct Sample {
    pose: Pose,
    ground: Ground,
}

impl Plan {
    fn sample(kind: SyntheticKind, rng: &mut ChaCha8Rng, seconds: f64) -> Plan {
        match kind {
            SyntheticKind::Walk => Plan::Walk(Walk::sample(rng)),
            SyntheticKind::Reach => Plan::Reach(Reach::sample(rng)),
            SyntheticKind::Squat => Plan::Squat(Squat::sample(rng)),
            SyntheticKind::Wave => Plan::Wave(Wave::sample(rng, seconds)),
        }
    }
    fn text(&self) -> &str {
        match self {
            Plan::Walk(p) => &p.text,
            Plan::Reach(p) => &p.text,
            Plan::Squat(p) => &p.text,
            Plan::Wave(p) => &p.text,
        }
    }
    fn at(&self, t: f64) -> Sample {
        match self {
            Plan::Walk(p) => p.at(t),
            Plan::Reach(p) => p.stance.planted(p.at(t)),
            Plan::Squat(p) => p.stance.planted(p.at(t)),
            Plan::Wave(p) => p.stance.planted(p.at(t)),
        }
    }
}

/// Quiet standing shared by the standing motions: heading, where the feet are, and slow sway.
struct Stance {
    /// Facing, degrees about +Y (positive turns toward the body's left).
    heading: f64,
    /// Ground point (x, z, cm) kept midway between the ankles.
    anchor: [f64; 2],
    /// Toe-out of each foot, degrees.
    toe_out: f64,
    sway: [Wobble; 4],
}

impl Stance {
    fn sample(rng: &mut ChaCha8Rng) -> Stance {
        Stance {
            heading: rng.gen_range(-30.0..30.0),
            anchor: [rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0)],
            toe_out: rng.gen_range(4.0..12.0),
            sway: wobbles(rng, 1.5),
        }
    }

    /// Standing upright, arms hanging close to the body (so 12 degrees in from the A-pose zero).
    fn pose(&self, t: f64) -> Pose {
        let mut p = [Quat::IDENTITY; N_JOINTS];
        p[ROOT] = ry(self.heading);
        p[PELVIS] = bend(0.0, self.sway[0].at(t), self.sway[1].at(t));
        for &j in &SPINE {
            p[j] = bend(0.25 * self.sway[2].at(t), 0.0, 0.0);
        }
        p[HEAD] = bend(self.sway[3].at(t), 0.0, 0.0);
        for side in Side::BOTH {
            p[THIGH[side.i()]] = hip(side, 0.0, STANCE_HIP_ABD, self.toe_out);
            p[UPPER_ARM[side.i()]] = shoulder(side, 0.0, 8.0, 0.0);
            p[FOREARM[side.i()]] = elbow(side, 12.0);
        }
        p
    }

    /// Set each `Foot` so the foot lies flat on the ground, toes out by `toe_out`, whatever the legs
    /// do above it (a one-joint inverse kinematics).
    fn planted(&self, mut pose: Pose) -> Sample {
        for side in Side::BOTH {
            let calf_world = pose[ROOT] * pose[PELVIS] * pose[THIGH[side.i()]] * pose[CALF[side.i()]];
            pose[FOOT[side.i()]] = calf_world.conj() * pose[ROOT] * ry(side.s() * self.toe_out);
        }
        Sample { pose, ground: Ground::Anchor(self.anchor) }
    }
}

/// Walking: a sinusoidal hip swing with knee flexion in swing, counter-swinging arms, pelvis
/// rotation and list, on a straight line or a slow turn.
struct Walk {
    /// Stride (two steps) duration, seconds.
    period: f64,
    /// Left-leg phase at t = 0, radians.
    phase0: f64,
    /// Hip swing amplitude and forward bias, degrees.
    hip_amp: f64,
    hip_bias: f64,
    /// Peak knee flexion in swing, degrees.
    knee_peak: f64,
    /// Shoulder swing amplitude and base elbow flexion, degrees.
    arm_amp: f64,
    elbow: f64,
    /// Pelvis axial rotation amplitude and forward trunk lean, degrees.
    pelvis_yaw: f64,
    lean: f64,
    /// Heading at t = 0 (degrees) and turn rate (degrees per second, positive = left).
    heading0: f64,
    turn_rate: f64,
    /// Start position (x, z, cm) and ground speed (cm/s).
    start: [f64; 2],
    speed: f64,
    sway: [Wobble; 3],
    text: String,
}

impl Walk {
    fn sample(rng: &mut ChaCha8Rng) -> Walk {
        let period = rng.gen_range(1.0..1.3);
        let hip_amp: f64 = rng.gen_range(14.0..20.0);
        let hip_bias: f64 = rng.gen_range(4.0..8.0);
        // Speed from the stride the hips sweep: the pelvis passes over the stance foot from hip flexion
        // bias + amp to extension amp - bias in half a cycle. Range 0.65-1.2 m/s.
        let half_stride = LEG_CM * ((hip_bias + hip_amp).to_radians().sin() + (hip_amp - hip_bias).to_radians().sin());
        let speed = 2.0 * half_stride / period;
        let turn_rate = if rng.gen_bool(0.4) { rng.gen_range(6.0..15.0) * Side::pick(rng).s() } else { 0.0 };
        let pace = if speed < 85.0 {
            " slowly"
        } else if speed > 105.0 {
            " briskly"
        } else {
            ""
        };
        let turn = match turn_rate {
            r if r > 0.0 => " while turning to the left",
            r if r < 0.0 => " while turning to the right",
            _ => "",
        };
        let verb = ["walks forward", "walks ahead", "is walking"][rng.gen_range(0..3)];
        Walk {
            period,
            phase0: rng.gen_range(0.0..TAU),
            hip_amp,
            hip_bias,
            knee_peak: rng.gen_range(45.0..62.0),
            arm_amp: rng.gen_range(10.0..22.0),
            elbow: rng.gen_range(12.0..25.0),
            pelvis_yaw: rng.gen_range(3.0..7.0),
            lean: rng.gen_range(2.0..6.0),
            heading0: rng.gen_range(-30.0..30.0),
            turn_rate,
            start: [rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0)],
            speed,
            sway: wobbles(rng, 1.5),
            text: format!("synthetic: a person {verb}{pace}{turn}"),
        }
    }

    /// Ground position (x, z, cm) at time `t`: the closed-form integral of constant speed along a
    /// heading turning at a constant rate, so any frame rate samples the same path.
    fn travel(&self, t: f64) -> [f64; 2] {
        let psi0 = self.heading0.to_radians();
        let omega = self.turn_rate.to_radians();
        let psi = psi0 + omega * t;
        let [dx, dz] = if omega.abs() < 1e-9 {
            [t * psi0.sin(), t * psi0.cos()]
        } else {
            [(psi0.cos() - psi.cos()) / omega, (psi.sin() - psi0.sin()) / omega]
        };
        [self.start[0] + self.speed * dx, self.start[1] + self.speed * dz]
    }

    fn at(&self, t: f64) -> Sample {
        let mut p = [Quat::IDENTITY; N_JOINTS];
        p[ROOT] = ry(self.heading0 + self.turn_rate * t);
        let phi = TAU * t / self.period + self.phase0;
        for side in Side::BOTH {
            // Left leg at phase phi, right half a cycle later. Swing is where the hip flexes (cos > 0).
            let ph = phi + if side == Side::Left { 0.0 } else { PI };
            let i = side.i();
            p[THIGH[i]] = hip(side, self.hip_bias + self.hip_amp * ph.sin(), 3.0, 4.0);
            // Peak flexion early in swing, a small loading bump after heel strike.
            p[CALF[i]] = knee(4.0 + self.knee_peak * bump(ph + 0.6, 3) + 10.0 * bump(ph - 2.1, 4));
            // Push-off plantarflexion before toe-off, dorsiflexion to clear the toes in swing.
            p[FOOT[i]] = ankle(6.0 * bump(ph - 0.2, 2) - 14.0 * bump(ph + 1.9, 4));
            p[TOE[i]] = toe(22.0 * bump(ph + 1.7, 4));
            // The arm swings against its own leg; the elbow bends more as the arm comes forward.
            let arm = -self.arm_amp * ph.sin();
            p[UPPER_ARM[i]] = shoulder(side, 2.0 + arm, 8.0, 0.0);
            p[FOREARM[i]] = elbow(side, self.elbow + 0.3 * self.arm_amp * (1.0 - ph.sin()));
        }
        // The pelvis turns with the swinging leg and drops on its side; the trunk counter-rotates.
        let yaw = -self.pelvis_yaw * phi.sin();
        let list = 3.0 * phi.cos();
        p[PELVIS] = bend(0.5 * self.lean, list + self.sway[0].at(t), yaw);
        for &j in &SPINE {
            p[j] = bend(0.125 * self.lean + 0.25 * self.sway[1].at(t), -0.25 * list, -0.4 * yaw);
        }
        p[NECK] = bend(-0.4 * self.lean, 0.0, 0.15 * yaw);
        p[HEAD] = bend(-0.4 * self.lean + self.sway[2].at(t), 0.0, 0.15 * yaw);
        Sample { pose: p, ground: Ground::Travel(self.travel(t)) }
    }
}

/// Which arms a reach uses.
#[derive(Clone, Copy)]
enum Arms {
    One(Side),
    Both,
}

/// Reaching forward or up and back, repeatedly; the trunk leans into it.
struct Reach {
    stance: Stance,
    arms: Arms,
    /// Peak arm angle forward of the world vertical (degrees): under 110 reaches forward, above up.
    flex: f64,
    /// Shoulder abduction at the peak, degrees (kept off the A-pose plane so the ZXY channels stay
    /// clear of gimbal lock as the arm passes horizontal).
    abd: f64,
    /// Elbow flexion at rest, degrees (the elbow straightens to 4 degrees at the peak).
    elbow_rest: f64,
    /// Peak forward trunk lean, and the trunk twist that brings a single reaching arm's shoulder
    /// forward, degrees.
    lean: f64,
    twist: f64,
    /// Reach cycle duration (s) and phase at t = 0 (radians).
    period: f64,
    phase0: f64,
    text: String,
}

impl Reach {
    fn sample(rng: &mut ChaCha8Rng) -> Reach {
        let stance = Stance::sample(rng);
        let arms = if rng.gen_bool(0.35) { Arms::Both } else { Arms::One(Side::pick(rng)) };
        let flex = rng.gen_range(75.0..150.0);
        let up = flex > 110.0;
        let lean = if up { rng.gen_range(0.0..8.0) } else { rng.gen_range(8.0..22.0) };
        let (whom, it) = match arms {
            Arms::Both => ("both arms".to_string(), "them"),
            Arms::One(side) => (format!("the {} arm", side.word()), "it"),
        };
        let text = match (up, rng.gen_bool(0.5)) {
            (true, true) => format!("synthetic: a person reaches up with {whom} and lowers {it} again"),
            (true, false) => format!("synthetic: someone stretches {whom} overhead, then back down"),
            (false, true) => {
                format!("synthetic: a person reaches forward with {whom}, leaning in, and pulls {it} back")
            }
            (false, false) => format!("synthetic: someone extends {whom} out in front and brings {it} back"),
        };
        Reach {
            stance,
            arms,
            flex,
            abd: rng.gen_range(0.0..6.0),
            elbow_rest: rng.gen_range(12.0..25.0),
            lean,
            twist: rng.gen_range(4.0..10.0),
            period: rng.gen_range(2.5..4.0),
            phase0: rng.gen_range(0.0..TAU),
            text,
        }
    }

    fn at(&self, t: f64) -> Pose {
        let mut p = self.stance.pose(t);
        let r = 0.5 * (1.0 - (TAU * t / self.period + self.phase0).cos());
        let sides: &[Side] = match self.arms {
            Arms::Both => &Side::BOTH,
            Arms::One(Side::Left) => &[Side::Left],
            Arms::One(Side::Right) => &[Side::Right],
        };
        for &side in sides {
            let i = side.i();
            p[CLAVICLE[i]] = clavicle(side, 8.0 * r * self.flex / 150.0, 10.0 * r);
            // The shoulder adds the trunk's lean, so leaning in carries the hand further, not lower.
            p[UPPER_ARM[i]] = shoulder(side, (self.flex + self.lean) * r, 8.0 + (self.abd - 8.0) * r, 0.0);
            p[FOREARM[i]] = elbow(side, self.elbow_rest + (4.0 - self.elbow_rest) * r);
            p[TWIST[i]] = forearm_twist(side, 40.0 * r);
            p[HAND[i]] = wrist(side, 15.0 * r);
        }
        // A single arm reaching turns the chest away from it (its shoulder comes forward).
        let twist = match self.arms {
            Arms::Both => 0.0,
            Arms::One(side) => -side.s() * self.twist * r,
        };
        for &j in &SPINE {
            p[j] = bend(0.25 * self.lean * r, 0.0, 0.25 * twist) * p[j];
        }
        // The gaze follows the hands: up for an overhead reach, level against a forward lean.
        let look = self.flex.max(90.0) - 90.0;
        p[NECK] = bend(-0.5 * (self.lean + 0.5 * look) * r, 0.0, -0.3 * twist);
        p[HEAD] = bend(-0.5 * (self.lean + 0.5 * look) * r, 0.0, 0.0) * p[HEAD];
        p
    }
}

/// Squatting down and up with the feet flat, arms forward for balance.
struct Squat {
    stance: Stance,
    /// Squat cycle duration (s) and phase at t = 0 (radians).
    period: f64,
    phase0: f64,
    /// At the bottom: thigh angle forward of vertical, shank angle forward of vertical (ankle
    /// dorsiflexion), forward pelvis tilt, spine flexion, arm angle forward of the world vertical
    /// (the shoulder adds the trunk's lean so the arms reach forward, not down), knees-out
    /// abduction, degrees.
    thigh: f64,
    shank: f64,
    tilt: f64,
    trunk: f64,
    arm_flex: f64,
    knees_out: f64,
    text: String,
}

impl Squat {
    fn sample(rng: &mut ChaCha8Rng) -> Squat {
        let thigh = rng.gen_range(65.0..88.0);
        let depth = if thigh > 80.0 { "deep " } else { "" };
        let text = if rng.gen_bool(0.5) {
            format!("synthetic: a person does {depth}squats, arms held out in front")
        } else {
            let how = if depth.is_empty() { "squats down" } else { "sinks into a deep squat" };
            format!("synthetic: someone {how} and stands back up")
        };
        Squat {
            stance: Stance::sample(rng),
            period: rng.gen_range(2.5..3.5),
            phase0: rng.gen_range(0.0..TAU),
            thigh,
            shank: rng.gen_range(22.0..35.0),
            tilt: rng.gen_range(10.0..20.0),
            trunk: rng.gen_range(10.0..25.0),
            arm_flex: rng.gen_range(60.0..90.0),
            knees_out: rng.gen_range(6.0..12.0),
            text,
        }
    }

    fn at(&self, t: f64) -> Pose {
        let mut p = self.stance.pose(t);
        let d = 0.5 * (1.0 - (TAU * t / self.period + self.phase0).cos());
        let (thigh, shank, tilt) = (self.thigh * d, self.shank * d, self.tilt * d);
        p[PELVIS] = bend(tilt, 0.0, 0.0) * p[PELVIS];
        for side in Side::BOTH {
            let i = side.i();
            // Tilting the pelvis forward swings the legs back with it, so the hip flexes that much more
            // for the same thigh angle; the knee angle is the thigh's plus the shank's forward lean.
            let (abd, flex) = (STANCE_HIP_ABD + self.knees_out * d, thigh + shank);
            let rest_x =
                hip(side, 0.0, STANCE_HIP_ABD, self.stance.toe_out).rotate(add(THIGH_SEGMENT, SHANK_SEGMENT))[0];
            let rotation = hip_rotation_for_ankle_x(side, abd, flex, rest_x, self.stance.toe_out);
            p[THIGH[i]] = hip(side, thigh + tilt, abd, rotation);
            p[CALF[i]] = knee(flex);
            p[UPPER_ARM[i]] = shoulder(side, (self.arm_flex + self.tilt + self.trunk) * d, 8.0 + 4.0 * d, 0.0);
            p[FOREARM[i]] = elbow(side, 12.0 + 8.0 * d);
        }
        for &j in &SPINE {
            p[j] = bend(0.25 * self.trunk * d, 0.0, 0.0) * p[j];
        }
        // Keep the gaze near level while the trunk pitches forward.
        let counter = -0.3 * (self.tilt + self.trunk) * d;
        p[NECK] = bend(counter, 0.0, 0.0);
        p[HEAD] = bend(counter, 0.0, 0.0) * p[HEAD];
        p
    }
}

/// Raising one arm to the side and waving the forearm about the elbow, then lowering it.
struct Wave {
    stance: Stance,
    side: Side,
    /// Shoulder abduction, forward flexion and external rotation of the raised arm, degrees.
    abd: f64,
    flex: f64,
    ext: f64,
    /// Mean elbow flexion and wave amplitude about it (degrees), wave frequency (Hz), phase (radians).
    elbow_mid: f64,
    elbow_amp: f64,
    hz: f64,
    phase0: f64,
    /// Time to raise and to lower the arm (s), clip length (s).
    ramp: f64,
    seconds: f64,
    /// Trunk lean away from the raised arm, degrees.
    lean: f64,
    text: String,
}

impl Wave {
    fn sample(rng: &mut ChaCha8Rng, seconds: f64) -> Wave {
        let side = Side::pick(rng);
        let hz = rng.gen_range(1.2..2.0);
        let pace = if hz > 1.7 { " quickly" } else { "" };
        let text = if rng.gen_bool(0.5) {
            format!("synthetic: a person raises the {} arm and waves{pace}", side.word())
        } else {
            format!("synthetic: someone waves{pace} hello with the {} hand", side.word())
        };
        Wave {
            stance: Stance::sample(rng),
            side,
            abd: rng.gen_range(100.0..130.0),
            flex: rng.gen_range(10.0..25.0),
            ext: rng.gen_range(70.0..90.0),
            elbow_mid: rng.gen_range(60.0..90.0),
            elbow_amp: rng.gen_range(18.0..30.0),
            hz,
            phase0: rng.gen_range(0.0..TAU),
            ramp: rng.gen_range(0.7..1.1_f64).min(seconds / 3.0),
            seconds,
            lean: rng.gen_range(2.0..5.0),
            text,
        }
    }

    fn at(&self, t: f64) -> Pose {
        let mut p = self.stance.pose(t);
        let e = smoothstep(t / self.ramp) * smoothstep((self.seconds - t) / self.ramp);
        let w = (TAU * self.hz * t + self.phase0).sin();
        let (side, i) = (self.side, self.side.i());
        p[CLAVICLE[i]] = clavicle(side, 10.0 * e, 0.0);
        p[UPPER_ARM[i]] = shoulder(side, self.flex * e, 8.0 + (self.abd - 8.0) * e, self.ext * e);
        p[FOREARM[i]] = elbow(side, 12.0 + (self.elbow_mid - 12.0 + self.elbow_amp * w) * e);
        p[HAND[i]] = wrist(side, 15.0 * e);
        for &j in &SPINE {
            p[j] = bend(0.0, -0.25 * side.s() * self.lean * e, 0.0) * p[j];
        }
        p[HEAD] = bend(0.0, 0.5 * side.s() * self.lean * e, 0.0) * p[HEAD];
        p
    }
}

// ---------------------------------------------------------------------------------------------
// BVH output.

/// Euler angles (radians) of `q` in a Tait-Bryan `order`, chosen among the equivalent triples to be
/// closest to `prev`: both decompositions `(a, b, c)` and `(a + pi, pi - b, c + pi)`, each angle
/// shifted by whole turns. Channel curves then stay continuous through +/-180 degrees and past the
/// middle angle's +/-90, which matters to anything interpolating channels directly.
fn euler_near(q: Quat, order: EulerOrder, prev: Option<Vec3>) -> Vec3 {
    let e = q.to_euler(order);
    let Some(prev) = prev else { return e };
    let unwrap = |a: f64, near: f64| a + TAU * ((near - a) / TAU).round();
    let candidates = [e, [e[0] + PI, PI - e[1], e[2] + PI]].map(|c| {
        let u = [unwrap(c[0], prev[0]), unwrap(c[1], prev[1]), unwrap(c[2], prev[2])];
        let cost: f64 = (0..3).map(|k| (u[k] - prev[k]).abs()).sum();
        (cost, u)
    });
    if candidates[1].0 < candidates[0].0 {
        candidates[1].1
    } else {
        candidates[0].1
    }
}

/// `{:.6}`, with negative zero written as zero.
fn num(v: f64) -> String {
    let s = format!("{v:.6}");
    if s == "-0.000000" {
        "0.000000".to_string()
    } else {
        s
    }
}

/// Append the BVH hierarchy block of joint `j` and everything below it, indented by `depth` tabs.
fn write_hierarchy(rig: &[JointDef], j: usize, depth: usize, out: &mut String) {
    let pad = "\t".repeat(depth);
    let def = &rig[j];
    let offset = def.offset.map(num).join(" ");
    if def.parent.is_none() {
        out.push_str(&format!("{pad}ROOT {}\n{pad}{{\n", def.name));
        out.push_str(&format!("{pad}\tOFFSET {offset}\n"));
        out.push_str(&format!("{pad}\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n"));
    } else {
        out.push_str(&format!("{pad}JOINT {}\n{pad}{{\n", def.name));
        out.push_str(&format!("{pad}\tOFFSET {offset}\n"));
        out.push_str(&format!("{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation\n"));
    }
    for c in (0..rig.len()).filter(|&c| rig[c].parent == Some(j)) {
        write_hierarchy(rig, c, depth + 1, out);
    }
    if let Some(end) = def.end_site {
        out.push_str(&format!("{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {}\n{pad}\t}}\n", end.map(num).join(" ")));
    }
    out.push_str(&format!("{pad}}}\n"));
}

/// Sample `plan` at `fps` for `seconds` (at least one frame), place the root and write the BVH.
fn render(rig: &[JointDef], plan: &Plan, seconds: f64, fps: f64) -> String {
    let frames = ((seconds * fps).round() as usize).max(1);
    let mut out = String::from("HIERARCHY\n");
    write_hierarchy(rig, ROOT, 0, &mut out);
    out.push_str(&format!("MOTION\nFrames: {frames}\nFrame Time: {:.7}\n", 1.0 / fps));
    let mut prev: Vec<Option<Vec3>> = vec![None; N_JOINTS];
    for f in 0..frames {
        let Sample { pose, ground } = plan.at(f as f64 / fps);
        let (rot, pos) = forward(rig, &pose, [0.0; 3]);
        // Lowest foot point (heel, ball, toe tip) of either foot rests on the ground.
        let floor = Side::BOTH
            .iter()
            .flat_map(|s| {
                let (foot, toe) = (FOOT[s.i()], TOE[s.i()]);
                let tip = rig[toe].end_site.unwrap_or([0.0; 3]);
                [add(pos[foot], rot[foot].rotate(HEEL)), pos[toe], add(pos[toe], rot[toe].rotate(tip))]
            })
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min);
        let [x, z] = match ground {
            Ground::Travel(xz) => xz,
            Ground::Anchor([ax, az]) => {
                let (l, r) = (pos[FOOT[0]], pos[FOOT[1]]);
                [ax - 0.5 * (l[0] + r[0]), az - 0.5 * (l[2] + r[2])]
            }
        };
        let mut line = vec![num(x), num(-floor), num(z)];
        for (j, q) in pose.iter().enumerate() {
            let order = if j == ROOT { ROOT_ORDER } else { JOINT_ORDER };
            let e = euler_near(*q, order, prev[j]);
            prev[j] = Some(e);
            line.extend(e.iter().map(|a| num(a.to_degrees())));
        }
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::{dot, norm, sub};
    use crate::skeleton::{JOINT_NAMES, PARENTS};

    /// The channel layout and values of a BVH, parsed independently of the crate's BVH reader.
    struct Parsed {
        /// (joint name, channel names) in file order.
        joints: Vec<(String, Vec<String>)>,
        frames_declared: usize,
        frame_time_line: String,
        rows: Vec<Vec<f64>>,
    }

    fn parse(bvh: &str) -> Parsed {
        let mut lines = bvh.lines();
        let mut joints: Vec<(String, Vec<String>)> = Vec::new();
        for line in lines.by_ref() {
            let w: Vec<&str> = line.split_whitespace().collect();
            match w.first().copied() {
                Some("ROOT") | Some("JOINT") => joints.push((w[1].to_string(), Vec::new())),
                Some("CHANNELS") => {
                    let n: usize = w[1].parse().unwrap();
                    assert_eq!(w.len(), n + 2, "CHANNELS count matches names: {line}");
                    joints.last_mut().unwrap().1 = w[2..].iter().map(|s| s.to_string()).collect();
                }
                Some("MOTION") => break,
                _ => {}
            }
        }
        let frames_declared = lines.next().unwrap().strip_prefix("Frames: ").unwrap().parse().unwrap();
        let frame_time_line = lines.next().unwrap().to_string();
        let rows = lines.map(|l| l.split(' ').map(|v| v.parse::<f64>().unwrap()).collect()).collect();
        Parsed { joints, frames_declared, frame_time_line, rows }
    }

    /// Per joint: local rotation from the channel values (degrees, in the listed order), and the
    /// root position (cm).
    fn decode(p: &Parsed, row: &[f64]) -> (Vec<Quat>, Vec3) {
        let mut k = 0;
        let mut rots = Vec::new();
        let mut root = [0.0; 3];
        for (_, channels) in &p.joints {
            let mut axes = Vec::new();
            let mut angles = Vec::new();
            for c in channels {
                let axis = Axis::parse(c.chars().next().unwrap()).unwrap();
                if c.ends_with("position") {
                    root[axis.index()] = row[k];
                } else {
                    axes.push(axis);
                    angles.push(row[k].to_radians());
                }
                k += 1;
            }
            let order = EulerOrder::new([axes[0], axes[1], axes[2]]).unwrap();
            rots.push(Quat::from_euler(order, [angles[0], angles[1], angles[2]]));
        }
        (rots, root)
    }

    fn decoded_frames(bvh: &str) -> Vec<(Vec<Quat>, Vec3)> {
        let p = parse(bvh);
        p.rows.iter().map(|r| decode(&p, r)).collect()
    }

    fn as_pose(rots: &[Quat]) -> Pose {
        std::array::from_fn(|j| rots[j])
    }

    fn position(name: &str) -> Vec3 {
        zero_pose_positions().into_iter().find(|(n, _)| n == name).unwrap().1
    }

    #[test]
    fn rig_indices_match_names() {
        let rig = rig();
        assert_eq!(rig.len(), N_JOINTS);
        let named = |j: usize| rig[j].name;
        assert_eq!((named(ROOT), named(PELVIS), named(NECK), named(HEAD)), ("Root", "Pelvis", "Neck", "Head"));
        assert_eq!(SPINE.map(named), ["Spine_01", "Spine_02", "Spine_03", "Chest"]);
        for (side, suffix) in [(0, "_L"), (1, "_R")] {
            for (ids, base) in [
                (THIGH, "Thigh"),
                (CALF, "Calf"),
                (FOOT, "Foot"),
                (TOE, "Toe"),
                (CLAVICLE, "Clavicle"),
                (UPPER_ARM, "UpperArm"),
                (FOREARM, "Forearm"),
                (TWIST, "ForearmTwist"),
                (HAND, "Hand"),
            ] {
                assert_eq!(named(ids[side]), format!("{base}{suffix}"));
            }
        }
        // BVH order: every parent precedes its children, so motion columns follow the rig order.
        for (j, def) in rig.iter().enumerate() {
            assert!(def.parent.map_or(j == 0, |p| p < j));
        }
    }

    #[test]
    fn mapping_covers_the_canonical_skeleton_and_keeps_its_tree() {
        let map = rig_mapping();
        let canon: Vec<&str> = map.iter().map(|m| m.0).collect();
        assert_eq!(canon, JOINT_NAMES.to_vec());
        let rig = rig();
        let index = |name: &str| rig.iter().position(|j| j.name == name).unwrap_or_else(|| panic!("{name}"));
        let synth: Vec<usize> = map.iter().map(|m| index(m.1)).collect();
        let mut unique = synth.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), synth.len(), "each synth joint mapped once");
        // The synth joint of a canonical parent is an ancestor of the child's synth joint.
        for c in 1..JOINT_NAMES.len() {
            let target = synth[PARENTS[c] as usize];
            let mut a = rig[synth[c]].parent;
            while a.is_some_and(|a| a != target) {
                a = rig[a.unwrap()].parent;
            }
            assert_eq!(a, Some(target), "{} under {}", JOINT_NAMES[c], JOINT_NAMES[PARENTS[c] as usize]);
        }
        // Some rig joints are not in the canonical skeleton, so folding is exercised.
        for extra in ["Root", "Spine_03", "ForearmTwist_L", "ForearmTwist_R"] {
            assert!(!map.iter().any(|m| m.1 == extra));
        }
    }

    #[test]
    fn zero_pose_is_an_a_pose_of_an_adult() {
        for (s, upper, fore) in [(1.0, "UpperArm_L", "Forearm_L"), (-1.0, "UpperArm_R", "Forearm_R")] {
            let d = sub(position(fore), position(upper));
            let below = (-d[1]).atan2(d[0].hypot(d[2])).to_degrees();
            assert!(below > 45.0, "{upper}: {below} degrees below horizontal");
            assert!((below - ARM_DROP_DEG).abs() < 1e-9);
            assert!(d[0] * s > 0.0, "{upper} points out to its own side");
        }
        // Left is +X, feet on the ground, head top at 1.75 m, facing +Z (toes ahead of ankles).
        assert!(position("Thigh_L")[0] > 0.0 && position("Hand_L")[0] > 0.0 && position("Hand_R")[0] < 0.0);
        assert!(position("Toe_L")[1].abs() < 1e-9);
        assert!(position("Toe_L")[2] > position("Foot_L")[2] + 10.0);
        let head_top = add(position("Head"), rig()[HEAD].end_site.unwrap());
        assert!((head_top[1] - 175.0).abs() < 1e-9);
        assert!((position("UpperArm_L")[1] - 143.5).abs() < 1e-9);
    }

    #[test]
    fn a_horizontal_arm_is_seventy_degrees_from_zero() {
        for side in Side::BOTH {
            let q = shoulder(side, 0.0, 90.0, 0.0);
            let zxy = q.to_euler(JOINT_ORDER).map(f64::to_degrees);
            assert!((zxy[0] - side.s() * 70.0).abs() < 1e-9 && zxy[1].abs() < 1e-9 && zxy[2].abs() < 1e-9);
            let rig = rig();
            let mut pose = [Quat::IDENTITY; N_JOINTS];
            pose[UPPER_ARM[side.i()]] = q;
            let (_, pos) = forward(&rig, &pose, [0.0; 3]);
            let d = sub(pos[FOREARM[side.i()]], pos[UPPER_ARM[side.i()]]);
            assert!(d[1].abs() < 1e-9 && d[2].abs() < 1e-9 && d[0] * side.s() > 0.0);
            // A neutral (hanging) arm points straight down.
            pose[UPPER_ARM[side.i()]] = shoulder(side, 0.0, 0.0, 0.0);
            let (_, pos) = forward(&rig, &pose, [0.0; 3]);
            let d = sub(pos[FOREARM[side.i()]], pos[UPPER_ARM[side.i()]]);
            assert!(d[0].abs() < 1e-9 && d[2].abs() < 1e-9 && d[1] < 0.0);
        }
    }

    #[test]
    fn hinges_bend_the_right_way() {
        let rig = rig();
        for clip in generate(2, 2, 4.0, DEFAULT_FPS) {
            for (rots, _) in decoded_frames(&clip.bvh) {
                for side in Side::BOTH {
                    // The shank never swings forward of the thigh line; the forearm never behind the arm.
                    let shank = rots[CALF[side.i()]].rotate(rig[FOOT[side.i()]].offset);
                    assert!(shank[2] < 1.0, "{}: knee hyperextends {shank:?}", clip.name);
                    let fix = a_pose_fix(side);
                    let forearm = (fix * rots[FOREARM[side.i()]] * fix.conj()).rotate([0.0, -1.0, 0.0]);
                    assert!(forearm[2] > -0.02, "{}: elbow hyperextends {forearm:?}", clip.name);
                }
            }
        }
    }

    #[test]
    fn generation_is_deterministic_and_seeded() {
        let a = generate(7, 2, 2.0, DEFAULT_FPS);
        assert_eq!(a, generate(7, 2, 2.0, DEFAULT_FPS));
        let b = generate(8, 2, 2.0, DEFAULT_FPS);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.name, y.name);
            assert_ne!(x.bvh, y.bvh, "{}", x.name);
        }
        // Clips do not depend on how many are asked for.
        let more = generate(7, 3, 2.0, DEFAULT_FPS);
        for clip in &a {
            assert!(more.contains(clip), "{}", clip.name);
        }
    }

    #[test]
    fn bvh_layout_is_consistent() {
        for fps in [DEFAULT_FPS, 60.0, 120.0] {
            for clip in generate(1, 1, 2.5, fps) {
                let p = parse(&clip.bvh);
                assert!(clip.bvh.starts_with("HIERARCHY\nROOT Root\n"));
                assert_eq!(p.joints.len(), N_JOINTS);
                assert_eq!(p.joints[0].1.join(" "), "Xposition Yposition Zposition Yrotation Xrotation Zrotation");
                assert!(p.joints[1..].iter().all(|j| j.1.join(" ") == "Zrotation Xrotation Yrotation"));
                let channels: usize = p.joints.iter().map(|j| j.1.len()).sum();
                assert_eq!(channels, 6 + 3 * (N_JOINTS - 1));
                assert_eq!(p.frames_declared, p.rows.len());
                assert_eq!(p.rows.len(), (2.5 * fps).round() as usize);
                assert!(p.rows.iter().all(|r| r.len() == channels));
                assert_eq!(p.frame_time_line, format!("Frame Time: {:.7}", 1.0 / fps));
                assert_eq!(clip.bvh.matches("End Site").count(), 5);
                assert_eq!(clip.bvh.matches('{').count(), clip.bvh.matches('}').count());
            }
        }
        assert!(generate(0, 1, 1.0, DEFAULT_FPS)[0].bvh.contains("Frame Time: 0.0333333\n"));
    }

    #[test]
    fn motion_is_smooth_at_thirty_fps() {
        for seed in 0..4 {
            for clip in generate(seed, 2, 4.0, DEFAULT_FPS) {
                let frames = decoded_frames(&clip.bvh);
                let p = parse(&clip.bvh);
                for w in frames.windows(2) {
                    for (j, (a, b)) in w[0].0.iter().zip(&w[1].0).enumerate() {
                        let deg = a.angle_to(*b).to_degrees();
                        assert!(deg < 25.0, "{} {}: {deg} degrees in one frame", clip.name, p.joints[j].0);
                    }
                    let step = norm(sub(w[1].1, w[0].1));
                    assert!(step < 5.0, "{}: root step {step} cm", clip.name);
                }
                // Channel curves are continuous too (no +/-180 wraps or Euler branch flips).
                for r in p.rows.windows(2) {
                    let jump = r[0].iter().zip(&r[1]).skip(3).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                    assert!(jump < 45.0, "{}: channel jumps {jump} degrees", clip.name);
                }
            }
        }
    }

    #[test]
    fn feet_stay_on_the_ground_and_standing_feet_stay_put() {
        let rig = rig();
        for clip in generate(3, 2, 4.0, DEFAULT_FPS) {
            let mut first_ankles: Option<[Vec3; 2]> = None;
            for (rots, root) in decoded_frames(&clip.bvh) {
                let (rot, pos) = forward(&rig, &as_pose(&rots), root);
                let lowest = Side::BOTH
                    .iter()
                    .flat_map(|s| [add(pos[FOOT[s.i()]], rot[FOOT[s.i()]].rotate(HEEL))[1], pos[TOE[s.i()]][1]])
                    .fold(f64::INFINITY, f64::min);
                assert!(lowest > -0.5, "{}: foot {lowest} cm below ground", clip.name);
                if clip.kind == SyntheticKind::Walk {
                    continue;
                }
                let ankles = [pos[FOOT[0]], pos[FOOT[1]]];
                let first = *first_ankles.get_or_insert(ankles);
                for k in 0..2 {
                    let slide = sub(ankles[k], first[k]);
                    assert!(slide[0].hypot(slide[2]) < 1.0, "{}: foot slides {slide:?}", clip.name);
                    assert!(ankles[k][1] < 10.0, "{}: a standing foot lifts", clip.name);
                }
            }
        }
    }

    #[test]
    fn walks_go_forward_and_squats_go_down() {
        for seed in 0..4 {
            for clip in generate(seed, 3, 4.0, DEFAULT_FPS) {
                let frames = decoded_frames(&clip.bvh);
                match clip.kind {
                    SyntheticKind::Walk => {
                        // Progress along the root's own facing, summed frame by frame (turns allowed).
                        let forward: f64 = frames
                            .windows(2)
                            .map(|w| {
                                let facing = w[0].0[ROOT].rotate([0.0, 0.0, 1.0]);
                                dot(sub(w[1].1, w[0].1), [facing[0], 0.0, facing[2]])
                            })
                            .sum();
                        assert!(forward > 50.0, "{}: {forward} cm forward in 4 s", clip.name);
                    }
                    SyntheticKind::Squat => {
                        let y: Vec<f64> = frames.iter().map(|f| f.1[1]).collect();
                        let drop =
                            y.iter().cloned().fold(f64::MIN, f64::max) - y.iter().cloned().fold(f64::MAX, f64::min);
                        assert!(drop >= 20.0, "{}: root goes down only {drop} cm", clip.name);
                    }
                    _ => {}
                }
            }
        }
    }

    #[test]
    fn other_frame_rates_sample_the_same_motion() {
        let base = generate(4, 1, 2.0, DEFAULT_FPS);
        for (fps, k) in [(60.0, 2), (120.0, 4)] {
            for (a, b) in base.iter().zip(generate(4, 1, 2.0, fps)) {
                assert_eq!(a.text, b.text);
                let (fa, fb) = (decoded_frames(&a.bvh), decoded_frames(&b.bvh));
                for (t, x) in fa.iter().enumerate() {
                    let y = &fb[t * k];
                    assert!(norm(sub(x.1, y.1)) < 1e-3, "{} root at frame {t}", a.name);
                    for (q, r) in x.0.iter().zip(&y.0) {
                        assert!(q.angle_to(*r).to_degrees() < 1e-3, "{} frame {t}", a.name);
                    }
                }
            }
        }
    }

    #[test]
    fn texts_names_and_kinds() {
        let clips = generate(0, 3, 2.0, DEFAULT_FPS);
        assert_eq!(clips.len(), 12);
        for kind in SyntheticKind::ALL {
            assert_eq!(clips.iter().filter(|c| c.kind == kind).count(), 3, "{kind:?}");
        }
        for clip in &clips {
            assert!(clip.text.starts_with("synthetic: ") && clip.text.contains("synthetic"));
            assert!(!clip.text.contains('\t') && !clip.text.contains('\n'));
            assert!(clip.name.starts_with(&format!("synthetic_{}_", clip.kind.name())));
        }
        assert_eq!(clips[3].name, "synthetic_reach_000");
        assert_eq!(clips[2].name, "synthetic_walk_002");
    }

    #[test]
    fn euler_branches_are_the_same_rotation() {
        let q = Quat::from_axis_angle([0.4, -1.1, 0.7]);
        for order in [ROOT_ORDER, JOINT_ORDER] {
            let e = q.to_euler(order);
            let other = euler_near(q, order, Some([e[0] + PI, PI - e[1], e[2] + PI + TAU]));
            assert!((other[1] - (PI - e[1])).abs() < 1e-9, "took the other branch");
            assert!(Quat::from_euler(order, other).angle_to(q) < 1e-9);
        }
    }

    #[test]
    fn dataset_files_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let paths = write_dataset(dir.path(), 5, 2, 1.0, DEFAULT_FPS).unwrap();
        let clips = generate(5, 2, 1.0, DEFAULT_FPS);
        assert_eq!(paths.len(), clips.len());
        for (path, clip) in paths.iter().zip(&clips) {
            assert_eq!(path.file_name().unwrap().to_str().unwrap(), format!("{}.bvh", clip.name));
            assert_eq!(fs::read_to_string(path).unwrap(), clip.bvh);
        }
        let tsv = fs::read_to_string(dir.path().join("texts.tsv")).unwrap();
        let expected: Vec<String> = clips.iter().map(|c| format!("{}\t{}", c.name, c.text)).collect();
        assert_eq!(tsv.lines().collect::<Vec<_>>(), expected);
        let leftovers = fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".tmp"));
        assert_eq!(leftovers.count(), 0);
    }
}
