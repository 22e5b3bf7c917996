//! Reaching: the plan of one clip, sampled from a seed, and its pose at any time.

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::anatomy::*;
use super::plan::*;
use super::rig::*;

/// Which arms a reach uses.
#[derive(Clone, Copy)]
pub(super) enum Arms {
    One(Side),
    Both,
}

/// Reaching forward or up and back, repeatedly; the trunk leans into it.
pub(super) struct Reach {
    pub(super) stance: Stance,
    pub(super) arms: Arms,
    /// Peak arm angle forward of the world vertical (degrees): under 110 reaches forward, above up.
    pub(super) flex: f64,
    /// Shoulder abduction at the peak, degrees (kept off the A-pose plane so the ZXY channels stay
    /// clear of gimbal lock as the arm passes horizontal).
    pub(super) abd: f64,
    /// Elbow flexion at rest, degrees (the elbow straightens to 4 degrees at the peak).
    pub(super) elbow_rest: f64,
    /// Peak forward trunk lean, and the trunk twist that brings a single reaching arm's shoulder
    /// forward, degrees.
    pub(super) lean: f64,
    pub(super) twist: f64,
    /// Reach cycle duration (s) and phase at t = 0 (radians).
    pub(super) period: f64,
    pub(super) phase0: f64,
    pub(super) text: String,
}

impl Reach {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Reach {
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

    pub(super) fn at(&self, t: f64) -> Pose {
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
