//! Waving: the plan of one clip, sampled from a seed, and its pose at any time.

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::anatomy::*;
use super::plan::*;
use super::rig::*;

/// Raising one arm to the side and waving the forearm about the elbow, then lowering it.
pub(super) struct Wave {
    pub(super) stance: Stance,
    pub(super) side: Side,
    /// Shoulder abduction, forward flexion and external rotation of the raised arm, degrees.
    pub(super) abd: f64,
    pub(super) flex: f64,
    pub(super) ext: f64,
    /// Mean elbow flexion and wave amplitude about it (degrees), wave frequency (Hz), phase (radians).
    pub(super) elbow_mid: f64,
    pub(super) elbow_amp: f64,
    pub(super) hz: f64,
    pub(super) phase0: f64,
    /// Time to raise and to lower the arm (s), clip length (s).
    pub(super) ramp: f64,
    pub(super) seconds: f64,
    /// Trunk lean away from the raised arm, degrees.
    pub(super) lean: f64,
    pub(super) text: String,
}

impl Wave {
    pub(super) fn sample(rng: &mut ChaCha8Rng, seconds: f64) -> Wave {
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

    pub(super) fn at(&self, t: f64) -> Pose {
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
