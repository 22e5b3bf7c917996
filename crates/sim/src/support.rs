//! The pelvis support: an honest stand-in for the paper's robot-side balance controller.
//!
//! Stiff PD alone cannot walk the G1 (the sim spike saw it fall within 1 to 4.5 s). Until a balance
//! or locomotion policy exists, a [`PelvisSupport`] applies an external wrench to the pelvis that
//! pulls it toward the commanded root pose. The wrench is logged every physics step and reported
//! as a realism figure: the more of the body weight it carries, the less the result says about a
//! real robot. A balance controller replaces it through the trait; one that balances with the legs
//! alone returns a zero wrench.

use wbwam_motion::rotation::{scale, sub};
use wbwam_motion::{Quat, Vec3};
use wbwam_robot::ik::rotation_error;
use wbwam_robot::kinematics::Pose;

/// Pelvis state the support reacts to.
#[derive(Clone, Copy, Debug)]
pub struct PelvisState {
    /// Pose of the pelvis body, world frame.
    pub pose: Pose,
    /// Linear velocity, m/s, world frame.
    pub linear: Vec3,
    /// Angular velocity, rad/s, world frame.
    pub angular: Vec3,
}

/// An external wrench on the pelvis, world frame, applied at its centre of mass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    /// Force, N.
    pub force: Vec3,
    /// Torque, N m.
    pub torque: Vec3,
}

/// Something that holds the pelvis up toward a target pose.
pub trait PelvisSupport {
    /// The wrench for this physics step.
    fn wrench(&mut self, target: &Pose, pelvis: &PelvisState) -> Wrench;
    /// Forgets any state before a new episode.
    fn reset(&mut self) {}
}

/// A spring-damper toward the target: `F = kp (p* - p) - kd v`, `T = kr log(q* q^-1) - kw w`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpringDamper {
    /// Position stiffness, N/m.
    pub kp: f64,
    /// Linear damping, N s/m.
    pub kd: f64,
    /// Rotational stiffness, N m/rad.
    pub kr: f64,
    /// Rotational damping, N m s/rad.
    pub kw: f64,
}

impl Default for SpringDamper {
    /// The sim spike's gains (2000 N/m, 200 N s/m, 400 N m/rad) plus 40 N m s/rad of rotational damping.
    fn default() -> Self {
        SpringDamper { kp: 2000.0, kd: 200.0, kr: 400.0, kw: 40.0 }
    }
}

impl PelvisSupport for SpringDamper {
    fn wrench(&mut self, target: &Pose, pelvis: &PelvisState) -> Wrench {
        let dp = sub(target.pos, pelvis.pose.pos);
        let dr = rotation_error(target.quat, pelvis.pose.quat);
        Wrench {
            force: sub(scale(dp, self.kp), scale(pelvis.linear, self.kd)),
            torque: sub(scale(dr, self.kr), scale(pelvis.angular, self.kw)),
        }
    }
}

/// Running statistics of the support's effort.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SupportLog {
    /// Physics steps logged.
    pub steps: usize,
    /// Sum of |F|, N.
    pub force_sum: f64,
    /// Largest |F|, N.
    pub force_peak: f64,
    /// Sum of |T|, N m.
    pub torque_sum: f64,
    /// Largest |T|, N m.
    pub torque_peak: f64,
}

impl SupportLog {
    /// Adds one step's wrench.
    pub fn push(&mut self, w: &Wrench) {
        let f = wbwam_motion::rotation::norm(w.force);
        let t = wbwam_motion::rotation::norm(w.torque);
        self.steps += 1;
        self.force_sum += f;
        self.torque_sum += t;
        self.force_peak = self.force_peak.max(f);
        self.torque_peak = self.torque_peak.max(t);
    }

    /// Merges another log into this one.
    pub fn merge(&mut self, o: &SupportLog) {
        self.steps += o.steps;
        self.force_sum += o.force_sum;
        self.torque_sum += o.torque_sum;
        self.force_peak = self.force_peak.max(o.force_peak);
        self.torque_peak = self.torque_peak.max(o.torque_peak);
    }

    /// Mean |F|, N.
    pub fn force_mean(&self) -> f64 {
        self.force_sum / self.steps.max(1) as f64
    }

    /// Mean |T|, N m.
    pub fn torque_mean(&self) -> f64 {
        self.torque_sum / self.steps.max(1) as f64
    }
}

/// A rotation about the world's vertical by `yaw` radians (heading targets).
pub fn yaw_quat(yaw: f64) -> Quat {
    Quat::from_axis_angle_parts([0.0, 0.0, 1.0], yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spring_damper_pulls_toward_target_and_damps() {
        let mut s = SpringDamper::default();
        let target = Pose { pos: [0.0, 0.0, 0.8], quat: yaw_quat(0.1) };
        let still = PelvisState { pose: Pose { pos: [0.0, 0.0, 0.7], quat: Quat::IDENTITY }, linear: [0.0; 3], angular: [0.0; 3] };
        let w = s.wrench(&target, &still);
        assert!((w.force[2] - 200.0).abs() < 1e-9);
        assert!((w.torque[2] - 40.0).abs() < 1e-6);
        let moving = PelvisState { linear: [1.0, 0.0, 0.0], angular: [0.0, 0.0, 1.0], ..still };
        let w2 = s.wrench(&target, &moving);
        assert!((w2.force[0] + 200.0).abs() < 1e-9);
        assert!((w2.torque[2] - 0.0).abs() < 1e-6);
    }

    #[test]
    fn log_mean_and_peak() {
        let mut log = SupportLog::default();
        log.push(&Wrench { force: [3.0, 4.0, 0.0], torque: [0.0; 3] });
        log.push(&Wrench { force: [0.0, 0.0, 1.0], torque: [0.0, 2.0, 0.0] });
        assert_eq!(log.force_peak, 5.0);
        assert_eq!(log.force_mean(), 3.0);
        assert_eq!(log.torque_mean(), 1.0);
    }
}
