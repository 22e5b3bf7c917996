//! Anatomical angles (degrees) to rig-frame rotations, body sides, and the smooth curves and slow
//! noise the motions are shaped with.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

use super::rig::*;
use crate::rotation::{add, Quat};

/// Body side; mirroring across the sagittal plane keeps rotations about X and flips those about Y and Z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Side {
    Left,
    Right,
}

impl Side {
    pub(super) const BOTH: [Side; 2] = [Side::Left, Side::Right];

    pub(super) fn i(self) -> usize {
        self as usize
    }
    /// +1 on the left (+X), -1 on the right: the sign of mirrored Y and Z rotations.
    pub(super) fn s(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
    pub(super) fn word(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
    pub(super) fn pick(rng: &mut ChaCha8Rng) -> Side {
        if rng.gen_bool(0.5) {
            Side::Left
        } else {
            Side::Right
        }
    }
}

pub(super) fn rx(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([1.0, 0.0, 0.0], deg.to_radians())
}
pub(super) fn ry(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([0.0, 1.0, 0.0], deg.to_radians())
}
pub(super) fn rz(deg: f64) -> Quat {
    Quat::from_axis_angle_parts([0.0, 0.0, 1.0], deg.to_radians())
}

/// The rotation taking the rig's zero arm (70 degrees below horizontal, out to the side) to the
/// anatomical neutral arm hanging straight down: 20 degrees about Z, toward the body.
pub(super) fn a_pose_fix(side: Side) -> Quat {
    rz(-side.s() * (90.0 - ARM_DROP_DEG))
}

/// A rotation `q` authored in the hanging-arm frame, expressed in the rig's A-pose frame, for joints
/// below the shoulder (their rest frame is the A-pose arm, their anatomy the hanging arm's).
pub(super) fn in_arm_frame(side: Side, q: Quat) -> Quat {
    let fix = a_pose_fix(side);
    fix.conj() * q * fix
}

/// Shoulder (`UpperArm`) local rotation from anatomical angles of a hanging arm: `flex` raises it
/// forward, `abd` out to the side, `ext` turns it outward about its own axis (applied first).
pub(super) fn shoulder(side: Side, flex: f64, abd: f64, ext: f64) -> Quat {
    rx(-flex) * rz(side.s() * abd) * ry(side.s() * ext) * a_pose_fix(side)
}

/// Elbow (`Forearm`) hinge flexion, forearm toward the front of the hanging arm.
pub(super) fn elbow(side: Side, flex: f64) -> Quat {
    in_arm_frame(side, rx(-flex))
}

/// Forearm pronation (`ForearmTwist`): the palm turns from facing the body toward facing back.
pub(super) fn forearm_twist(side: Side, pron: f64) -> Quat {
    in_arm_frame(side, ry(-side.s() * pron))
}

/// Wrist (`Hand`) extension: the back of the hand bends toward the forearm.
pub(super) fn wrist(side: Side, ext: f64) -> Quat {
    in_arm_frame(side, rz(side.s() * ext))
}

/// Clavicle elevation (shrug) and protraction (shoulder forward).
pub(super) fn clavicle(side: Side, elev: f64, protr: f64) -> Quat {
    rz(side.s() * elev) * ry(-side.s() * protr)
}

/// Hip (`Thigh`) local rotation: `flex` swings the thigh forward, `abd` out, `ext_rot` turns the toes
/// out. Flexion is applied last, so the ZXY middle angle stays within 90 - `abd` degrees and a thigh
/// flexed past horizontal in a squat does not reach Euler gimbal lock.
pub(super) fn hip(side: Side, flex: f64, abd: f64, ext_rot: f64) -> Quat {
    rx(-flex) * rz(side.s() * abd) * ry(side.s() * ext_rot)
}

/// Hip axial rotation (degrees, as `ext_rot` of [`hip`]) that puts the ankle at lateral offset
/// `target_x` (cm, from the hip joint, pelvis frame) for the given abduction and knee flexion, so the
/// knees can push out over planted feet; the solution nearest `nominal`, or `nominal` if none reaches.
/// Hip flexion is about X and leaves the lateral offset alone, so it does not enter.
pub(super) fn hip_rotation_for_ankle_x(side: Side, abd: f64, knee_flex: f64, target_x: f64, nominal: f64) -> f64 {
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
pub(super) fn knee(flex: f64) -> Quat {
    rx(flex)
}

/// Ankle (`Foot`) dorsiflexion: the toes come up (negative = plantarflexion).
pub(super) fn ankle(dorsi: f64) -> Quat {
    rx(-dorsi)
}

/// Toe (`Toe`) extension at the ball of the foot: the toes bend up.
pub(super) fn toe(bend: f64) -> Quat {
    rx(-bend)
}

/// Trunk, neck or head bend: `flex` forward, `lat` toward the body's left, `twist` turning left.
pub(super) fn bend(flex: f64, lat: f64, twist: f64) -> Quat {
    rx(flex) * rz(-lat) * ry(twist)
}

/// Smooth bump, 1 at `x = 0` and 0 at `x = +/-pi`; a higher `n` makes it narrower.
pub(super) fn bump(x: f64, n: i32) -> f64 {
    (0.5 * (1.0 + x.cos())).powi(n)
}

/// Smoothstep on [0, 1], clamped outside: eases in and out with zero slope at both ends.
pub(super) fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Slow seeded noise (degrees): two sinusoids of 0.1-0.6 Hz, never faster than a body sways, so it
/// varies a clip without adding frame-to-frame jitter.
#[derive(Clone, Copy)]
pub(super) struct Wobble {
    amp: f64,
    hz: [f64; 2],
    phase: [f64; 2],
}

impl Wobble {
    pub(super) fn new(rng: &mut ChaCha8Rng, amp: f64) -> Wobble {
        Wobble {
            amp,
            hz: [rng.gen_range(0.1..0.6), rng.gen_range(0.1..0.6)],
            phase: [rng.gen_range(0.0..TAU), rng.gen_range(0.0..TAU)],
        }
    }
    pub(super) fn at(&self, t: f64) -> f64 {
        let w = |k: usize| (TAU * self.hz[k] * t + self.phase[k]).sin();
        0.5 * self.amp * (w(0) + w(1))
    }
}

pub(super) fn wobbles<const K: usize>(rng: &mut ChaCha8Rng, amp: f64) -> [Wobble; K] {
    std::array::from_fn(|_| Wobble::new(rng, amp))
}
