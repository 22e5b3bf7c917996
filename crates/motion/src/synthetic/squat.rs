//! Squatting: the plan of one clip, sampled from a seed, and its pose at any time.

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::anatomy::*;
use super::plan::*;
use super::rig::*;
use crate::rotation::add;

/// Squatting down and up with the feet flat, arms forward for balance.
pub(super) struct Squat {
    pub(super) stance: Stance,
    /// Squat cycle duration (s) and phase at t = 0 (radians).
    pub(super) period: f64,
    pub(super) phase0: f64,
    /// At the bottom: thigh angle forward of vertical, shank angle forward of vertical (ankle
    /// dorsiflexion), forward pelvis tilt, spine flexion, arm angle forward of the world vertical
    /// (the shoulder adds the trunk's lean so the arms reach forward, not down), knees-out
    /// abduction, degrees.
    pub(super) thigh: f64,
    pub(super) shank: f64,
    pub(super) tilt: f64,
    pub(super) trunk: f64,
    pub(super) arm_flex: f64,
    pub(super) knees_out: f64,
    pub(super) text: String,
}

impl Squat {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Squat {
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

    pub(super) fn at(&self, t: f64) -> Pose {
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
