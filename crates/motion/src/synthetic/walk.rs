//! Walking: the plan of one clip, sampled from a seed, and its pose at any time.

use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::anatomy::*;
use super::plan::*;
use super::rig::*;
use crate::rotation::Quat;

/// Effective leg length (cm) used to turn hip swing into walking speed (hip height less a little
/// knee flexion), so stride and speed agree and the feet do not visibly skate.
pub(super) const LEG_CM: f64 = 88.0;

/// Walking: a sinusoidal hip swing with knee flexion in swing, counter-swinging arms, pelvis
/// rotation and list, on a straight line or a slow turn.
pub(super) struct Walk {
    /// Stride (two steps) duration, seconds.
    pub(super) period: f64,
    /// Left-leg phase at t = 0, radians.
    pub(super) phase0: f64,
    /// Hip swing amplitude and forward bias, degrees.
    pub(super) hip_amp: f64,
    pub(super) hip_bias: f64,
    /// Peak knee flexion in swing, degrees.
    pub(super) knee_peak: f64,
    /// Shoulder swing amplitude and base elbow flexion, degrees.
    pub(super) arm_amp: f64,
    pub(super) elbow: f64,
    /// Pelvis axial rotation amplitude and forward trunk lean, degrees.
    pub(super) pelvis_yaw: f64,
    pub(super) lean: f64,
    /// Heading at t = 0 (degrees) and turn rate (degrees per second, positive = left).
    pub(super) heading0: f64,
    pub(super) turn_rate: f64,
    /// Start position (x, z, cm) and ground speed (cm/s).
    pub(super) start: [f64; 2],
    pub(super) speed: f64,
    pub(super) sway: [Wobble; 3],
    pub(super) text: String,
}

impl Walk {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Walk {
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
    pub(super) fn travel(&self, t: f64) -> [f64; 2] {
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

    pub(super) fn at(&self, t: f64) -> Sample {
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
