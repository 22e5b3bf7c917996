//! Scripted experts: a phase plan per task, issued through the 34-D interface.
//!
//! At reset the expert reads the layout (privileged: object and goal places) and plans phases:
//! hand (palm) targets, grip, posture, leg mode and walking. Hand targets are given in the world
//! (to reach an object) or in the root frame (to carry it while walking). Each frame it
//! interpolates the phase's palm targets from where the last phase ended and solves arm IK on the
//! G1 model ([`wbwam_robot::ik`]) from the measured proprioception, with the pelvis pinned, the
//! torso kept upright and a fixed palm orientation per task (fingers forward, pitched down by
//! `finger_pitch`); the arm and waist joints of the IK solution are the command.

use wbwam_motion::rotation::{add, scale, sub};
use wbwam_motion::Quat;
use wbwam_robot::ik::{FrameTask, IkOptions, IkSolver};
use wbwam_robot::kinematics::{Pose, RobotState};
use wbwam_robot::model::RobotModel;

use crate::action::{Command, Locomotion, Mode, Posture, ACTION_DIM, ARMS_REST};
use crate::env::{Observation, STATE_DIM};
use crate::scene::{NJ, PALM};
use crate::support::yaw_quat;
use crate::task::{half_height, Layout, TaskKind};

/// Where a palm should be at the end of a phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PalmTarget {
    /// Arms at rest: no IK for this hand.
    Rest,
    /// A world point, m.
    World([f64; 3]),
    /// A point in the root target's frame (x forward, y left, z up from the floor), m.
    Root([f64; 3]),
}

/// One phase of a plan.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    /// Name, for logs.
    pub name: &'static str,
    /// Duration, s.
    pub seconds: f64,
    /// Palm targets at the end of the phase, left then right.
    pub palms: [PalmTarget; 2],
    /// Grip during the phase.
    pub grip: [f64; 2],
    /// Posture reached at the end of the phase (interpolated).
    pub posture: Posture,
    /// Leg mode.
    pub mode: Mode,
    /// Planar velocity (vx, vy) in the heading frame while walking, m/s.
    pub walk: [f64; 2],
}

/// A scripted expert for one task.
pub struct Expert {
    model: RobotModel,
    ik: IkSolver,
    palm_bodies: [usize; 2],
    torso: usize,
    phases: Vec<Phase>,
    phase: usize,
    elapsed: f64,
    from: [Option<[f64; 3]>; 2],
    from_posture: Posture,
    finger_pitch: f64,
    dt: f64,
}

impl Expert {
    /// An expert planning on the G1 model.
    pub fn new(model: RobotModel) -> Expert {
        let limits = model.joints.iter().map(|j| j.range.unwrap_or([-3.14, 3.14])).collect();
        let ik = IkSolver::new(&model, limits);
        let body = |n: &str| model.body_index(n).expect("the G1 model has wrist and torso links");
        let palm_bodies = [body("left_wrist_yaw_link"), body("right_wrist_yaw_link")];
        let torso = body("torso_link");
        Expert { model, ik, palm_bodies, torso, phases: Vec::new(), phase: 0, elapsed: 0.0, from: [None; 2], from_posture: Command::default().posture, finger_pitch: 0.0, dt: 1.0 / crate::scene::CONTROL_HZ }
    }

    /// Plans the episode of `layout` with the robot at `start` (x, y, yaw).
    pub fn reset(&mut self, layout: &Layout, start: [f64; 3]) {
        let (phases, finger_pitch) = plan(layout, start);
        self.phases = phases;
        self.finger_pitch = finger_pitch;
        self.phase = 0;
        self.elapsed = 0.0;
        self.from = [None; 2];
        self.from_posture = Command::default().posture;
    }

    /// The plan.
    pub fn phases(&self) -> &[Phase] {
        &self.phases
    }

    /// Index of the phase being executed.
    pub fn current_phase(&self) -> usize {
        self.phase
    }

    /// Whether the plan has run out.
    pub fn finished(&self) -> bool {
        self.phase >= self.phases.len()
    }

    /// The next action.
    pub fn act(&mut self, obs: &Observation) -> [f64; ACTION_DIM] {
        let root = obs.privileged.root_target;
        let Some(ph) = self.phases.get(self.phase).cloned() else {
            let mut c = Command::default();
            c.grip = [0.0; 2];
            return c.to_vector();
        };
        let s = ((self.elapsed + self.dt) / ph.seconds).clamp(0.0, 1.0);
        let mut cmd = Command::default();
        cmd.grip = ph.grip;
        cmd.mode = ph.mode;
        cmd.posture = lerp_posture(&self.from_posture, &ph.posture, s);
        if ph.walk != [0.0, 0.0] {
            cmd.mode = Mode::Walk;
            cmd.locomotion = Locomotion { vx: ph.walk[0], vy: ph.walk[1], ..cmd.locomotion };
        }
        let palms: [Option<[f64; 3]>; 2] = [0, 1].map(|h| {
            let end = match ph.palms[h] {
                PalmTarget::Rest => return None,
                PalmTarget::World(p) => p,
                PalmTarget::Root(p) => root_to_world(root, p),
            };
            let from = self.from[h].unwrap_or_else(|| obs.privileged.palms[h]);
            Some(add(from, scale(sub(end, from), smooth(s))))
        });
        let (arms, waist) = self.arm_ik(obs, &palms, cmd.posture.pitch, root[2]);
        cmd.arms = arms;
        cmd.waist = waist;
        self.elapsed += self.dt;
        if self.elapsed >= ph.seconds - 1e-9 {
            self.from = palms.map(|p| p);
            for h in 0..2 {
                if matches!(ph.palms[h], PalmTarget::Rest) {
                    self.from[h] = None;
                }
            }
            self.from_posture = ph.posture;
            self.phase += 1;
            self.elapsed = 0.0;
        }
        cmd.to_vector()
    }

    fn arm_ik(&mut self, obs: &Observation, palms: &[Option<[f64; 3]>; 2], pitch: f64, yaw: f64) -> ([f64; 14], [f64; 3]) {
        let st = &obs.state;
        let mut state = RobotState {
            root_pos: [st[NJ], st[NJ + 1], st[NJ + 2]],
            root_quat: Quat { w: st[STATE_DIM - 1], x: st[NJ + 3], y: st[NJ + 4], z: st[NJ + 5] },
            q: st[..NJ].to_vec(),
        };
        if palms.iter().all(Option::is_none) {
            return (ARMS_REST, [0.0; 3]);
        }
        for h in 0..2 {
            if palms[h].is_none() {
                state.q[15 + 7 * h..22 + 7 * h].copy_from_slice(&ARMS_REST[7 * h..7 * h + 7]);
            }
        }
        let root = Pose { pos: state.root_pos, quat: state.root_quat };
        let mut tasks = vec![
            FrameTask { body: 0, pos_cost: 1000.0, rot_cost: 1000.0, target: root },
            // Keep the torso upright-ish against the pelvis pitch, so bending comes from the hips.
            FrameTask { body: self.torso, pos_cost: 0.0, rot_cost: 2.0, target: Pose { pos: [0.0; 3], quat: yaw_quat(yaw) * Quat::from_axis_angle_parts([0.0, 1.0, 0.0], pitch * 0.5) } },
        ];
        for h in 0..2 {
            if let Some(p) = palms[h] {
                let side = if h == 0 { 1.0 } else { -1.0 };
                // Fingers forward and pitched down; the palms face each other.
                let quat = yaw_quat(yaw) * Quat::from_axis_angle_parts([0.0, 1.0, 0.0], self.finger_pitch) * Quat::from_axis_angle_parts([1.0, 0.0, 0.0], side * -1.3);
                let origin = sub(p, quat.rotate(PALM));
                tasks.push(FrameTask { body: self.palm_bodies[h], pos_cost: 10.0, rot_cost: 1.0, target: Pose { pos: origin, quat } });
            }
        }
        let opts = IkOptions { max_iters: 30, min_improvement: 1e-5, damping: 0.05, ..IkOptions::default() };
        self.ik.solve(&self.model, &mut state, &tasks, &opts);
        let mut arms = [0.0; 14];
        arms.copy_from_slice(&state.q[15..29]);
        (arms, [state.q[12], state.q[13], state.q[14]])
    }
}

fn smooth(s: f64) -> f64 {
    s * s * (3.0 - 2.0 * s)
}

fn lerp_posture(a: &Posture, b: &Posture, s: f64) -> Posture {
    let l = |x: f64, y: f64| x + (y - x) * smooth(s);
    Posture { height: l(a.height, b.height), pitch: l(a.pitch, b.pitch), roll: l(a.roll, b.roll), stance_width: l(a.stance_width, b.stance_width), forward: l(a.forward, b.forward), lateral: l(a.lateral, b.lateral) }
}

fn root_to_world(root: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let (s, c) = root[2].sin_cos();
    [root[0] + c * p[0] - s * p[1], root[1] + s * p[0] + c * p[1], p[2]]
}

fn world_to_root(root: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let (s, c) = root[2].sin_cos();
    let d = [p[0] - root[0], p[1] - root[1]];
    [c * d[0] + s * d[1], -s * d[0] + c * d[1], p[2]]
}

fn phase(name: &'static str, seconds: f64, palms: [PalmTarget; 2], grip: [f64; 2], posture: Posture) -> Phase {
    Phase { name, seconds, palms, grip, posture, mode: Mode::Stand, walk: [0.0, 0.0] }
}

/// The phases of a task's plan and the palm pitch it uses.
pub fn plan(layout: &Layout, start: [f64; 3]) -> (Vec<Phase>, f64) {
    use PalmTarget::{Rest, Root, World};
    let stand = Command::default().posture;
    let objects = &layout.scene.objects;
    let goal = layout.goal;
    let walk_speed = 0.2;
    match layout.task {
        TaskKind::BoxTransfer => {
            let b = &objects[0];
            let c = b.pos;
            let w = b.size[1] + 0.015;
            let side = |h: usize, out: f64, up: f64| {
                let y = if h == 0 { w + out } else { -w - out };
                World([c[0] - 0.02, c[1] + y, c[2] + up])
            };
            let lift = 0.12;
            let carry = |h: usize| {
                let p = world_to_root(start, [c[0] - 0.02, c[1] + if h == 0 { w } else { -w }, c[2] + lift]);
                Root(p)
            };
            let dy = goal.center[1] - c[1];
            let place = |h: usize, up: f64| {
                World([goal.center[0] - 0.02, goal.center[1] + if h == 0 { w } else { -w }, goal.floor + b.size[2] + up])
            };
            let placed_out = |h: usize| {
                World([goal.center[0] - 0.02, goal.center[1] + if h == 0 { w + 0.1 } else { -w - 0.1 }, goal.floor + b.size[2] + 0.02])
            };
            let grip = [1.0, 1.0];
            let mut walk = phase("carry", dy.abs() / walk_speed, [carry(0), carry(1)], grip, stand);
            walk.walk = [0.0, walk_speed * dy.signum()];
            (
                vec![
                    phase("pre-grasp", 2.0, [side(0, 0.1, 0.0), side(1, 0.1, 0.0)], [0.0; 2], stand),
                    phase("close-in", 1.0, [side(0, 0.0, 0.0), side(1, 0.0, 0.0)], [0.0; 2], stand),
                    phase("grip", 0.4, [side(0, 0.0, 0.0), side(1, 0.0, 0.0)], grip, stand),
                    phase("lift", 1.2, [side(0, 0.0, lift), side(1, 0.0, lift)], grip, stand),
                    walk,
                    phase("settle", 1.2, [carry(0), carry(1)], grip, stand),
                    phase("lower", 1.2, [place(0, 0.005), place(1, 0.005)], grip, stand),
                    phase("release", 0.4, [place(0, 0.005), place(1, 0.005)], [0.0; 2], stand),
                    phase("withdraw", 1.0, [placed_out(0), placed_out(1)], [0.0; 2], stand),
                    phase("rest", 1.0, [Rest, Rest], [0.0; 2], stand),
                ],
                0.0,
            )
        }
        TaskKind::ToyTransfer | TaskKind::ToyPickup | TaskKind::KneelingToyStorage => {
            let mut phases = Vec::new();
            let kneel = layout.task == TaskKind::KneelingToyStorage;
            let bend = match layout.task {
                TaskKind::ToyPickup => Posture { height: 0.62, pitch: 0.45, forward: -0.06, ..stand },
                TaskKind::KneelingToyStorage => Posture { height: 0.47, pitch: 0.5, ..stand },
                _ => stand,
            };
            if kneel {
                let mut k = phase("kneel", 2.0, [Rest, Rest], [0.0; 2], bend);
                k.mode = Mode::Kneel;
                phases.push(k);
            }
            let mode = if kneel { Mode::Kneel } else { Mode::Stand };
            for (k, o) in objects.iter().enumerate() {
                let p = o.pos;
                let top = p[2] + half_height(o);
                let above = World([p[0], p[1], top + 0.1]);
                let at = World([p[0], p[1], p[2] + 0.01]);
                let mut push = |mut ph: Phase| {
                    ph.mode = mode;
                    phases.push(ph);
                };
                push(phase("pre-grasp", 1.8, [Rest, above], [0.0; 2], bend));
                push(phase("descend", 1.0, [Rest, at], [0.0; 2], bend));
                push(phase("grip", 0.4, [Rest, at], [0.0, 1.0], bend));
                push(phase("lift", 1.0, [Rest, World([p[0], p[1], top + 0.15])], [0.0, 1.0], bend));
                let drop = World([goal.center[0], goal.center[1], goal.rim + half_height(o) + 0.05]);
                match layout.task {
                    TaskKind::ToyTransfer => {
                        let carry = Root(world_to_root(start, [p[0] - 0.05, p[1], top + 0.15]));
                        phases.push(phase("hold", 0.6, [Rest, carry], [0.0, 1.0], stand));
                        let dy = goal.center[1] - p[1];
                        let mut w = phase("carry", dy.abs() / walk_speed, [Rest, carry], [0.0, 1.0], stand);
                        w.walk = [0.0, walk_speed * dy.signum()];
                        phases.push(w);
                        phases.push(phase("settle", 1.2, [Rest, carry], [0.0, 1.0], stand));
                        phases.push(phase("over-bin", 1.5, [Rest, drop], [0.0, 1.0], stand));
                    }
                    TaskKind::KneelingToyStorage => {
                        let up = Root(world_to_root(start, [0.25, -0.2, 1.0]));
                        phases.push(phase("stand-up", 2.0, [Rest, up], [0.0, 1.0], stand));
                        phases.push(phase("over-box", 1.8, [Rest, drop], [0.0, 1.0], stand));
                    }
                    _ => {
                        let mut ph = phase("over-bin", 1.8, [Rest, drop], [0.0, 1.0], bend);
                        ph.mode = mode;
                        phases.push(ph);
                    }
                }
                let after = if layout.task == TaskKind::ToyPickup && k + 1 < objects.len() { bend } else { stand };
                phases.push(phase("release", 0.5, [Rest, drop], [0.0; 2], after));
                let _ = k;
            }
            phases.push(phase("rest", 1.2, [Rest, Rest], [0.0; 2], stand));
            (phases, 0.5)
        }
    }
}
