//! A clip's plan: the sampled parameters of one of the four motions, sampled per frame, and the
//! quiet standing the standing motions share.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::anatomy::*;
use super::reach::Reach;
use super::rig::*;
use super::squat::Squat;
use super::walk::Walk;
use super::wave::Wave;
use super::SyntheticKind;
use crate::rotation::Quat;

/// Hip abduction of quiet standing (degrees): feet a little apart.
pub(super) const STANCE_HIP_ABD: f64 = 2.0;

/// The sampled parameters of one clip.
pub(super) enum Plan {
    Walk(Walk),
    Reach(Reach),
    Squat(Squat),
    Wave(Wave),
}

/// How a frame's root is placed on the ground plane (x, z in cm).
pub(super) enum Ground {
    /// Walking: the root's own ground position.
    Travel([f64; 2]),
    /// Standing: the point midway between the ankles stays here.
    Anchor([f64; 2]),
}

/// One frame before root placement: local rotations and where on the ground the body is.
pub(super) struct Sample {
    pub(super) pose: Pose,
    pub(super) ground: Ground,
}

impl Plan {
    pub(super) fn sample(kind: SyntheticKind, rng: &mut ChaCha8Rng, seconds: f64) -> Plan {
        match kind {
            SyntheticKind::Walk => Plan::Walk(Walk::sample(rng)),
            SyntheticKind::Reach => Plan::Reach(Reach::sample(rng)),
            SyntheticKind::Squat => Plan::Squat(Squat::sample(rng)),
            SyntheticKind::Wave => Plan::Wave(Wave::sample(rng, seconds)),
        }
    }
    pub(super) fn text(&self) -> &str {
        match self {
            Plan::Walk(p) => &p.text,
            Plan::Reach(p) => &p.text,
            Plan::Squat(p) => &p.text,
            Plan::Wave(p) => &p.text,
        }
    }
    pub(super) fn at(&self, t: f64) -> Sample {
        match self {
            Plan::Walk(p) => p.at(t),
            Plan::Reach(p) => p.stance.planted(p.at(t)),
            Plan::Squat(p) => p.stance.planted(p.at(t)),
            Plan::Wave(p) => p.stance.planted(p.at(t)),
        }
    }
}

/// Quiet standing shared by the standing motions: heading, where the feet are, and slow sway.
pub(super) struct Stance {
    /// Facing, degrees about +Y (positive turns toward the body's left).
    pub(super) heading: f64,
    /// Ground point (x, z, cm) kept midway between the ankles.
    pub(super) anchor: [f64; 2],
    /// Toe-out of each foot, degrees.
    pub(super) toe_out: f64,
    pub(super) sway: [Wobble; 4],
}

impl Stance {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Stance {
        Stance {
            heading: rng.gen_range(-30.0..30.0),
            anchor: [rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0)],
            toe_out: rng.gen_range(4.0..12.0),
            sway: wobbles(rng, 1.5),
        }
    }

    /// Standing upright, arms hanging close to the body (so 12 degrees in from the A-pose zero).
    pub(super) fn pose(&self, t: f64) -> Pose {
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
    pub(super) fn planted(&self, mut pose: Pose) -> Sample {
        for side in Side::BOTH {
            let calf_world = pose[ROOT] * pose[PELVIS] * pose[THIGH[side.i()]] * pose[CALF[side.i()]];
            pose[FOOT[side.i()]] = calf_world.conj() * pose[ROOT] * ry(side.s() * self.toe_out);
        }
        Sample { pose, ground: Ground::Anchor(self.anchor) }
    }
}
