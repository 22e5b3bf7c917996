//! The low-level controller: a 34-D [`Command`] becomes 29 joint targets and the pelvis-support
//! target, at the control rate (30 Hz).
//!
//! - **Root target.** A planar pose (x, y, yaw) integrated from the locomotion rates in walk mode,
//!   the planar velocity capped at what the gait can follow ([`gait_velocity`]).
//!   The pelvis target sits at the root plus the posture's forward and lateral offsets (heading
//!   frame), at the posture's height, with yaw from the root and the posture's pitch and roll.
//! - **Legs.** Footholds are planned from the root path: each swing moves one foot to its nominal
//!   place (half the stance width beside the root pose predicted at the swing's end), at most
//!   `step_length` per step, along a smoothstep in the plane and a half sine in height. The foot
//!   with the larger error swings next. In stand mode a foot steps only to square up (error above
//!   [`SQUARE_TOLERANCE`]). Leg joints come from whole-body IK ([`wbwam_robot::ik`]) with the
//!   pelvis held at its target and each foot (its `ankle_roll_link` origin) at its planned pose.
//! - **Kneel.** The legs blend over [`KNEEL_SECONDS`] into [`KNEEL_LEGS`] while the pelvis target
//!   drops to [`KNEEL_HEIGHT`]; leaving kneel re-plants the feet where they are.
//! - **Arms and waist** pass through from the command.

use wbwam_motion::rotation::{add, sub};
use wbwam_motion::Quat;
use wbwam_robot::ik::{FrameTask, IkOptions, IkSolver};
use wbwam_robot::kinematics::{forward, Pose, RobotState};
use wbwam_robot::model::RobotModel;

use crate::action::{Command, Mode};
use crate::scene::NJ;
use crate::support::yaw_quat;

/// Height of a planted foot's `ankle_roll_link` origin: its contact spheres sit 3 cm below it with
/// 5 mm radius.
pub const FOOT_Z: f64 = 0.035;
/// A standing foot off its nominal place by more than this takes a squaring step, m.
pub const SQUARE_TOLERANCE: f64 = 0.04;
/// Pelvis height when kneeling, m.
pub const KNEEL_HEIGHT: f64 = 0.38;
/// Time to blend into or out of kneeling, s.
pub const KNEEL_SECONDS: f64 = 1.2;
/// Leg joints when kneeling (left then right: hip pitch, roll, yaw, knee, ankle pitch, roll), rad:
/// made for the pelvis pitched 0.6 rad forward (the kneeling expert's lean): thighs 0.8 rad forward
/// of vertical (sitting back toward the heels), shins rising 0.08 rad toward the feet so that the
/// pointed toes just touch the floor (the ankle cannot point them flat). The pelvis then sits 0.13 m
/// ahead of the ankles, the knees 0.18 m ahead of the pelvis, the pelvis 0.38 m above the floor.
pub const KNEEL_LEGS: [f64; 12] = [-1.4, 0.05, 0.0, 2.45, 0.5, 0.0, -1.4, -0.05, 0.0, 2.45, 0.5, 0.0];

/// Leg joints the IK starts from (knees bent, away from the straight-leg singularity), rad.
const BENT_LEGS: [f64; 12] = [-0.3, 0.0, 0.0, 0.6, -0.3, 0.0, -0.3, 0.0, 0.0, 0.6, -0.3, 0.0];
/// Smallest knee angle an IK solve starts from, rad.
const MIN_KNEE_SEED: f64 = 0.15;

/// A foot's planned pose in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FootPlan {
    /// `ankle_roll_link` origin, m.
    pub pos: [f64; 3],
    /// Heading of the foot, rad.
    pub yaw: f64,
}

#[derive(Clone, Copy, Debug)]
struct Swing {
    foot: usize,
    from: FootPlan,
    to: FootPlan,
    elapsed: f64,
    period: f64,
    height: f64,
}

/// What the controller sends to the simulator for one control frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Targets {
    /// Joint position targets in model order, rad.
    pub joints: [f64; NJ],
    /// The pelvis support's target pose.
    pub pelvis: Pose,
    /// Which feet are planted (stance) this frame, left then right.
    pub planted: [bool; 2],
}

/// The low-level controller of one episode.
pub struct LowLevel {
    model: RobotModel,
    ik: IkSolver,
    ik_state: RobotState,
    feet_bodies: [usize; 2],
    root: [f64; 3],
    feet: [FootPlan; 2],
    swing: Option<Swing>,
    last_swing_foot: usize,
    kneel: f64,
    legs: [f64; 12],
    dt: f64,
}

/// A planar offset given in the heading frame (forward, left) turned into the world, m.
pub(crate) fn heading_offset(yaw: f64, forward: f64, left: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * forward - s * left, s * forward + c * left]
}

fn smoothstep(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

impl LowLevel {
    /// A controller for the G1 model (Unitree's MJCF, hardware limits), standing at `(x, y, yaw)`
    /// with feet at the default stance, stepping at `dt` seconds per frame.
    pub fn new(model: RobotModel, start: [f64; 3], dt: f64) -> LowLevel {
        let ik = IkSolver::new(&model, joint_limits(&model));
        let ik_state = RobotState::zero(&model);
        let body = |n: &str| model.body_index(n).expect("the G1 model has ankle roll links");
        let feet_bodies = [body("left_ankle_roll_link"), body("right_ankle_roll_link")];
        let stance = Command::default().posture.stance_width;
        let feet = [0, 1].map(|i| {
            let side = if i == 0 { 0.5 } else { -0.5 };
            let o = heading_offset(start[2], 0.0, side * stance);
            FootPlan { pos: [start[0] + o[0], start[1] + o[1], FOOT_Z], yaw: start[2] }
        });
        let mut c = LowLevel { model, ik, ik_state, feet_bodies, root: start, feet, swing: None, last_swing_foot: 1, kneel: 0.0, legs: BENT_LEGS, dt };
        c.ik_state.root_pos = [start[0], start[1], Command::default().posture.height];
        c.ik_state.root_quat = yaw_quat(start[2]);
        c.solve_legs(&Command::default());
        c
    }

    /// The robot model the controller plans on.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The planar root target (x, y, yaw).
    pub fn root(&self) -> [f64; 3] {
        self.root
    }

    /// The feet's planned poses, left then right.
    pub fn feet(&self) -> [FootPlan; 2] {
        self.feet
    }

    /// Joint targets and pelvis target for one control frame.
    pub fn update(&mut self, cmd: &Command) -> Targets {
        let dt = self.dt;
        let want_kneel = cmd.mode == Mode::Kneel;
        let was_kneeling = self.kneel > 0.0;
        let rate = dt / KNEEL_SECONDS;
        self.kneel = (self.kneel + if want_kneel { rate } else { -rate }).clamp(0.0, 1.0);
        if was_kneeling && self.kneel == 0.0 {
            self.replant();
        }
        if cmd.mode == Mode::Walk && self.kneel == 0.0 {
            self.root[2] += cmd.locomotion.yaw_rate * dt;
            let [vx, vy] = gait_velocity(cmd);
            let d = heading_offset(self.root[2], vx * dt, vy * dt);
            self.root[0] += d[0];
            self.root[1] += d[1];
        }
        if self.kneel == 0.0 {
            self.advance_gait(cmd);
        } else if let Some(sw) = self.swing.take() {
            // Kneeling cuts a swing short: that foot is planned back on the floor where it is.
            self.feet[sw.foot].pos[2] = FOOT_Z;
        }
        let pelvis = self.pelvis_target(cmd);
        self.ik_state.root_pos = pelvis.pos;
        self.ik_state.root_quat = pelvis.quat;
        self.solve_legs(cmd);
        let stand_legs = self.legs;
        let s = smoothstep(self.kneel);
        let legs: [f64; 12] = std::array::from_fn(|i| stand_legs[i] * (1.0 - s) + KNEEL_LEGS[i] * s);
        let mut joints = [0.0; NJ];
        joints[..12].copy_from_slice(&legs);
        joints[12..15].copy_from_slice(&cmd.waist);
        joints[15..29].copy_from_slice(&cmd.arms);
        let planted = match self.swing {
            Some(sw) => [sw.foot != 0, sw.foot != 1],
            None => [self.kneel == 0.0; 2],
        };
        Targets { joints, pelvis, planted }
    }

    fn pelvis_target(&self, cmd: &Command) -> Pose {
        let p = cmd.posture;
        let o = heading_offset(self.root[2], p.forward, p.lateral);
        let s = smoothstep(self.kneel);
        let height = p.height * (1.0 - s) + KNEEL_HEIGHT * s;
        let quat = yaw_quat(self.root[2])
            * Quat::from_axis_angle_parts([0.0, 1.0, 0.0], p.pitch)
            * Quat::from_axis_angle_parts([1.0, 0.0, 0.0], p.roll);
        Pose { pos: [self.root[0] + o[0], self.root[1] + o[1], height], quat }
    }

    fn nominal(&self, foot: usize, root: [f64; 3], width: f64) -> FootPlan {
        let side = if foot == 0 { 0.5 } else { -0.5 };
        let o = heading_offset(root[2], 0.0, side * width);
        FootPlan { pos: [root[0] + o[0], root[1] + o[1], FOOT_Z], yaw: root[2] }
    }

    fn advance_gait(&mut self, cmd: &Command) {
        let l = cmd.locomotion;
        if let Some(mut sw) = self.swing {
            sw.elapsed += self.dt;
            let s = (sw.elapsed / sw.period).min(1.0);
            let a = smoothstep(s);
            let mut pos = add(sw.from.pos, wbwam_motion::rotation::scale(sub(sw.to.pos, sw.from.pos), a));
            pos[2] = FOOT_Z + sw.height * (std::f64::consts::PI * s).sin();
            let dyaw = wrap(sw.to.yaw - sw.from.yaw);
            self.feet[sw.foot] = FootPlan { pos, yaw: sw.from.yaw + dyaw * a };
            self.swing = if s >= 1.0 {
                self.feet[sw.foot] = sw.to;
                None
            } else {
                Some(sw)
            };
            if self.swing.is_some() {
                return;
            }
        }
        let walking = cmd.mode == Mode::Walk;
        let period = l.step_period;
        let ahead = if walking {
            let yaw = self.root[2] + l.yaw_rate * period;
            let [vx, vy] = gait_velocity(cmd);
            let d = heading_offset(self.root[2], vx * period, vy * period);
            [self.root[0] + d[0], self.root[1] + d[1], yaw]
        } else {
            self.root
        };
        let width = cmd.posture.stance_width;
        let errors = [0, 1].map(|f| {
            let n = self.nominal(f, ahead, width);
            let e = sub(n.pos, self.feet[f].pos);
            (e[0].hypot(e[1]) + 0.15 * wrap(n.yaw - self.feet[f].yaw).abs(), n)
        });
        let moving = walking && (l.vx.abs() + l.vy.abs() > 1e-3 || l.yaw_rate.abs() > 1e-3);
        let tolerance = if moving { 0.0 } else if walking { 0.02 } else { SQUARE_TOLERANCE };
        // Alternate feet while moving; otherwise the worse foot goes first.
        let foot = if moving { 1 - self.last_swing_foot } else if errors[0].0 >= errors[1].0 { 0 } else { 1 };
        if errors[foot].0 <= tolerance {
            return;
        }
        let mut to = errors[foot].1;
        let from = self.feet[foot];
        let step = sub(to.pos, from.pos);
        let len = step[0].hypot(step[1]);
        if len > l.step_length {
            let k = l.step_length / len;
            to.pos = [from.pos[0] + step[0] * k, from.pos[1] + step[1] * k, FOOT_Z];
        }
        self.last_swing_foot = foot;
        self.swing = Some(Swing { foot, from, to, elapsed: 0.0, period, height: l.step_height.max(0.02) });
    }

    /// Leg joints from IK: pelvis at the IK state's root, feet at their plans.
    fn solve_legs(&mut self, cmd: &Command) {
        for (i, q) in self.legs.iter().enumerate() {
            self.ik_state.q[i] = *q;
        }
        // A straight knee is singular for vertical foot motion: start IK from a slight bend.
        for knee in [3, 9] {
            self.ik_state.q[knee] = self.ik_state.q[knee].max(MIN_KNEE_SEED);
        }
        self.ik_state.q[12..15].copy_from_slice(&cmd.waist);
        self.ik_state.q[15..29].copy_from_slice(&cmd.arms);
        let root = Pose { pos: self.ik_state.root_pos, quat: self.ik_state.root_quat };
        let mut tasks = vec![FrameTask { body: 0, pos_cost: 100.0, rot_cost: 100.0, target: root }];
        for (f, &body) in self.feet_bodies.iter().enumerate() {
            let plan = self.feet[f];
            tasks.push(FrameTask { body, pos_cost: 100.0, rot_cost: 30.0, target: Pose { pos: plan.pos, quat: yaw_quat(plan.yaw) } });
        }
        let opts = IkOptions { max_iters: 20, min_improvement: 1e-5, ..IkOptions::default() };
        self.ik.solve(&self.model, &mut self.ik_state, &tasks, &opts);
        self.legs.copy_from_slice(&self.ik_state.q[..12]);
    }

    /// After kneeling, the feet are planned where the leg joints put them now.
    fn replant(&mut self) {
        let mut poses = vec![Pose::IDENTITY; self.model.bodies.len()];
        let mut st = self.ik_state.clone();
        st.q[..12].copy_from_slice(&KNEEL_LEGS);
        forward(&self.model, &st, &mut poses);
        for f in 0..2 {
            let p = poses[self.feet_bodies[f]].pos;
            self.feet[f].pos = [p[0], p[1], FOOT_Z];
        }
        self.legs = BENT_LEGS;
    }
}

/// The commanded planar velocity, scaled down to what the gait can follow: each foot moves at most
/// `step_length` once every two swings, so the root may go `step_length / (2 step_period)` m/s
/// (0.28 m/s with the default gait).
pub fn gait_velocity(cmd: &Command) -> [f64; 2] {
    let l = cmd.locomotion;
    let vmax = l.step_length / (2.0 * l.step_period);
    let v = l.vx.hypot(l.vy);
    let k = if v > vmax { vmax / v } else { 1.0 };
    [l.vx * k, l.vy * k]
}

/// Each joint's range (every G1 joint states one; an unlimited joint gets a full turn), rad.
pub fn joint_limits(model: &RobotModel) -> Vec<[f64; 2]> {
    let pi = std::f64::consts::PI;
    model.joints.iter().map(|j| j.range.unwrap_or([-pi, pi])).collect()
}

/// An angle wrapped into (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut a = a % t;
    if a > std::f64::consts::PI {
        a -= t;
    } else if a <= -std::f64::consts::PI {
        a += t;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller(start: [f64; 3]) -> LowLevel {
        let model = wbwam_robot::builtin::model_by_name("g1-hw").unwrap().unwrap();
        LowLevel::new(model, start, 1.0 / 30.0)
    }

    fn walk(vx: f64, vy: f64) -> Command {
        let mut c = Command { mode: Mode::Walk, ..Command::default() };
        c.locomotion.vx = vx;
        c.locomotion.vy = vy;
        c
    }

    #[test]
    fn root_moves_in_the_heading_frame() {
        let mut c = controller([1.0, 2.0, std::f64::consts::FRAC_PI_2]);
        for _ in 0..30 {
            c.update(&walk(0.2, 0.0));
        }
        let r = c.root();
        // Facing +Y: forward velocity moves the root along +Y, 0.2 m in 1 s.
        assert!((r[0] - 1.0).abs() < 1e-9 && (r[1] - 2.2).abs() < 1e-9, "{r:?}");
        // Standing ignores velocities.
        let mut stand = walk(0.2, 0.0);
        stand.mode = Mode::Stand;
        c.update(&stand);
        assert!((c.root()[1] - 2.2).abs() < 1e-9);
    }

    #[test]
    fn feet_alternate_within_the_step_length_and_stay_beside_the_root() {
        let mut c = controller([0.0, 0.0, 0.0]);
        let cmd = walk(0.4, 0.0);
        let mut last = c.feet();
        let mut swings = Vec::new();
        for _ in 0..150 {
            let t = c.update(&cmd);
            let now = c.feet();
            for f in 0..2 {
                let d = (now[f].pos[0] - last[f].pos[0]).hypot(now[f].pos[1] - last[f].pos[1]);
                assert!(d <= cmd.locomotion.step_length + 1e-9);
                if !t.planted[f] && swings.last() != Some(&f) {
                    swings.push(f);
                }
                // A planted foot does not move.
                if t.planted[f] {
                    assert!(d < 1e-12 || now[f].pos[2] == FOOT_Z);
                }
            }
            last = now;
        }
        assert!(swings.len() >= 6, "{swings:?}");
        assert!(swings.windows(2).all(|w| w[0] != w[1]), "feet alternate: {swings:?}");
        // 0.4 m/s asked, 0.25 / (2 * 0.45) = 0.278 m/s walked, and the feet keep up: half a stance
        // width to each side of the root, their midpoint within one step of it.
        let r = c.root();
        let vmax = cmd.locomotion.step_length / (2.0 * cmd.locomotion.step_period);
        assert!((r[0] - 150.0 / 30.0 * vmax).abs() < 1e-9, "{r:?}");
        let f = c.feet();
        assert!(f[0].pos[1] > 0.05 && f[1].pos[1] < -0.05);
        assert!((0.5 * (f[0].pos[0] + f[1].pos[0]) - r[0]).abs() < cmd.locomotion.step_length, "{f:?} {r:?}");
    }

    #[test]
    fn kneeling_mid_swing_puts_the_foot_down() {
        let mut c = controller([0.0, 0.0, 0.0]);
        let cmd = walk(0.4, 0.0);
        while c.update(&cmd).planted == [true, true] {}
        let kneel = Command { mode: Mode::Kneel, ..Command::default() };
        let t = c.update(&kneel);
        assert!(c.feet().iter().all(|f| f.pos[2] == FOOT_Z), "{:?}", c.feet());
        assert_eq!(t.planted, [false, false], "kneeling feet are not stance feet");
        // The legs reach the kneeling pose after KNEEL_SECONDS.
        let mut t = t;
        for _ in 0..(KNEEL_SECONDS * 30.0).ceil() as usize {
            t = c.update(&kneel);
        }
        assert!(t.joints[..12].iter().zip(&KNEEL_LEGS).all(|(a, b)| (a - b).abs() < 1e-9));
        assert!((t.pelvis.pos[2] - KNEEL_HEIGHT).abs() < 1e-9);
    }

    #[test]
    fn wrap_maps_into_the_half_open_interval() {
        use std::f64::consts::PI;
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(-PI) - PI).abs() < 1e-12);
        assert!((wrap(0.5) - 0.5).abs() < 1e-12);
        assert!((wrap(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }
}
