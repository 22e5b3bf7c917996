//! Scripted experts: a phase plan per task, issued through the 34-D interface.
//!
//! At reset the expert reads the layout (privileged: object and goal places) and plans phases:
//! hand (palm) targets, grip, posture, leg mode and walking. Hand targets are given in the world
//! (to reach an object), in the root frame (to carry it while walking) or as where a held object's
//! centre should go (to drop it into a container whatever the grasp offset). Each frame it
//! interpolates the phase's palm targets from where the last phase ended and solves arm IK on the
//! G1 model ([`wbwam_robot::ik`]) from the measured proprioception, with the pelvis pinned, the
//! torso leaning with the posture's pitch (by a per-task factor, at a bounded rate) and a fixed
//! palm orientation per task (fingers forward, pitched down by [`Style::finger_pitch`]); the arm
//! and waist joints of the IK solution are the command.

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

/// Fastest change of the torso's pitch target, rad/s.
const LEAN_RATE: f64 = 0.6;

/// Where a palm should be at the end of a phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PalmTarget {
    /// Arms at rest: no IK for this hand.
    Rest,
    /// A world point, m.
    World([f64; 3]),
    /// A point in the root target's frame (x forward, y left, z up from the floor), m.
    Root([f64; 3]),
    /// Wherever brings the centre of held object `k` to a world point (the palm keeps its
    /// measured offset from the object), m.
    Bring(usize, [f64; 3]),
    /// Where the previous phase ended.
    Stay,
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

/// How a plan's arm IK is weighted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Style {
    /// Fingers pitched down from forward, rad.
    pub finger_pitch: f64,
    /// Palm position cost (the orientation cost is 1).
    pub palm_cost: f64,
    /// Torso pitch target as a multiple of the posture pitch (0.5: half upright, 1: with the pelvis).
    pub torso_lean: f64,
}

impl Default for Style {
    fn default() -> Self {
        Style { finger_pitch: 0.0, palm_cost: 10.0, torso_lean: 0.5 }
    }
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
    style: Style,
    lean: f64,
    dt: f64,
}

impl Expert {
    /// An expert planning on the G1 model.
    pub fn new(model: RobotModel) -> Expert {
        let ik = IkSolver::new(&model, crate::controller::joint_limits(&model));
        let body = |n: &str| model.body_index(n).expect("the G1 model has wrist and torso links");
        let palm_bodies = [body("left_wrist_yaw_link"), body("right_wrist_yaw_link")];
        let torso = body("torso_link");
        Expert { model, ik, palm_bodies, torso, phases: Vec::new(), phase: 0, elapsed: 0.0, from: [None; 2], from_posture: Command::default().posture, style: Style::default(), lean: 0.0, dt: 1.0 / crate::scene::CONTROL_HZ }
    }

    /// Plans the episode of `layout` with the robot at `start` (x, y, yaw).
    pub fn reset(&mut self, layout: &Layout, start: [f64; 3]) {
        let (phases, style) = plan(layout, start);
        self.phases = phases;
        self.style = style;
        self.lean = 0.0;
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
            return Command::default().to_vector();
        };
        let s = ((self.elapsed + self.dt) / ph.seconds).clamp(0.0, 1.0);
        let mut cmd = Command { grip: ph.grip, mode: ph.mode, posture: lerp_posture(&self.from_posture, &ph.posture, s), ..Command::default() };
        if ph.walk != [0.0, 0.0] {
            cmd.mode = Mode::Walk;
            cmd.locomotion = Locomotion { vx: ph.walk[0], vy: ph.walk[1], ..cmd.locomotion };
        }
        let palms: [Option<[f64; 3]>; 2] = [0, 1].map(|h| {
            let end = match ph.palms[h] {
                PalmTarget::Rest => return None,
                PalmTarget::World(p) => p,
                PalmTarget::Root(p) => root_to_world(root, p),
                PalmTarget::Bring(k, p) => add(p, sub(obs.privileged.palms[h], obs.privileged.world.objects[k].pos)),
                PalmTarget::Stay => [0.0; 3],
            };
            let from = self.from[h].unwrap_or_else(|| obs.privileged.palms[h]);
            let end = if ph.palms[h] == PalmTarget::Stay { from } else { end };
            Some(add(from, scale(sub(end, from), smooth(s))))
        });
        let (arms, waist) = self.arm_ik(obs, &palms, cmd.posture.pitch, root[2]);
        cmd.arms = arms;
        cmd.waist = waist;
        self.elapsed += self.dt;
        if self.elapsed >= ph.seconds - 1e-9 {
            // The next phase starts where this one ended; a resting hand starts from where it is.
            self.from = palms;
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
            // Waist straight: the torso pitches with the pelvis.
            self.lean = pitch;
            return (ARMS_REST, [0.0; 3]);
        }
        for h in 0..2 {
            if palms[h].is_none() {
                state.q[15 + 7 * h..22 + 7 * h].copy_from_slice(&ARMS_REST[7 * h..7 * h + 7]);
            }
        }
        let root = Pose { pos: state.root_pos, quat: state.root_quat };
        let st = self.style;
        // The torso's lean follows the posture at a bounded rate, so it never drops at once.
        let step = LEAN_RATE * self.dt;
        self.lean += (pitch * st.torso_lean - self.lean).clamp(-step, step);
        let mut tasks = vec![
            FrameTask { body: 0, pos_cost: 1000.0, rot_cost: 1000.0, target: root },
            // The torso leans by `lean` (upright-ish against the pelvis pitch for lean < pitch).
            FrameTask { body: self.torso, pos_cost: 0.0, rot_cost: 2.0, target: Pose { pos: [0.0; 3], quat: yaw_quat(yaw) * Quat::from_axis_angle_parts([0.0, 1.0, 0.0], self.lean) } },
        ];
        for h in 0..2 {
            if let Some(p) = palms[h] {
                let side = if h == 0 { 1.0 } else { -1.0 };
                // Fingers forward and pitched down; the palms face each other.
                let quat = yaw_quat(yaw) * Quat::from_axis_angle_parts([0.0, 1.0, 0.0], st.finger_pitch) * Quat::from_axis_angle_parts([1.0, 0.0, 0.0], side * -1.3);
                let origin = sub(p, quat.rotate(PALM));
                tasks.push(FrameTask { body: self.palm_bodies[h], pos_cost: st.palm_cost, rot_cost: 1.0, target: Pose { pos: origin, quat } });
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
    let d = crate::controller::heading_offset(root[2], p[0], p[1]);
    [root[0] + d[0], root[1] + d[1], p[2]]
}

fn world_to_root(root: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let (s, c) = root[2].sin_cos();
    let d = [p[0] - root[0], p[1] - root[1]];
    [c * d[0] + s * d[1], -s * d[0] + c * d[1], p[2]]
}

fn phase(name: &'static str, seconds: f64, palms: [PalmTarget; 2], grip: [f64; 2], posture: Posture) -> Phase {
    Phase { name, seconds, palms, grip, posture, mode: Mode::Stand, walk: [0.0, 0.0] }
}

/// Right-hand grasp of a toy: over it, down to it, close, lift; in `posture` and leg `mode`.
fn grasp_phases(o: &crate::scene::ObjectSpec, above: PalmTarget, at: PalmTarget, posture: Posture, mode: Mode) -> Vec<Phase> {
    use PalmTarget::{Rest, World};
    let p = o.pos;
    let top = p[2] + half_height(o);
    let mut v = vec![
        phase("pre-grasp", 1.8, [Rest, above], [0.0; 2], posture),
        phase("descend", 1.0, [Rest, at], [0.0; 2], posture),
        phase("grip", 0.4, [Rest, at], [0.0, 1.0], posture),
        phase("lift", 1.0, [Rest, World([p[0], p[1], top + 0.15])], [0.0, 1.0], posture),
    ];
    for ph in &mut v {
        ph.mode = mode;
    }
    v
}

/// The phases of a task's plan and the arm style it uses.
pub fn plan(layout: &Layout, start: [f64; 3]) -> (Vec<Phase>, Style) {
    use PalmTarget::{Bring, Rest, Root, Stay, World};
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
                Style::default(),
            )
        }
        TaskKind::ToyTransfer => {
            let o = &objects[0];
            let p = o.pos;
            let top = p[2] + half_height(o);
            let grip = [0.0, 1.0];
            // The toy's centre (not the palm) goes over the bin; carried high enough that a toy
            // hanging below the palm clears the bin's walls.
            let drop = Bring(0, [goal.center[0], goal.center[1], goal.rim + half_height(o) + 0.04]);
            let carry = Root(world_to_root(start, [p[0] - 0.05, p[1], top + 0.2]));
            let dy = goal.center[1] - p[1];
            let mut walk = phase("carry", dy.abs() / walk_speed, [Rest, carry], grip, stand);
            walk.walk = [0.0, walk_speed * dy.signum()];
            // Up to above the table short of the toy first, so the fingers come over it, not into it.
            let mut phases = vec![phase("raise", 1.0, [Rest, World([p[0] - 0.15, p[1], top + 0.1])], [0.0; 2], stand)];
            phases.extend(grasp_phases(o, World([p[0], p[1], top + 0.1]), World([p[0], p[1], p[2] + 0.01]), stand, Mode::Stand));
            phases[1].seconds = 1.0;
            phases.extend([
                phase("hold", 0.6, [Rest, carry], grip, stand),
                walk,
                phase("settle", 1.2, [Rest, carry], grip, stand),
                phase("over-bin", 1.5, [Rest, drop], grip, stand),
                phase("release", 0.5, [Rest, Stay], [0.0; 2], stand),
                phase("rest", 1.2, [Rest, Rest], [0.0; 2], stand),
            ]);
            (phases, Style { finger_pitch: 0.5, palm_cost: 30.0, ..Style::default() })
        }
        TaskKind::ToyPickup => {
            // Bent over the low stand (hips back, pelvis pitched, torso leaning with it), fingers
            // level so the hand comes to rest flat on the toy.
            let bend = Posture { height: 0.62, pitch: 0.45, forward: -0.06, ..stand };
            let mut phases = Vec::new();
            for (k, o) in objects.iter().enumerate() {
                let p = o.pos;
                let top = p[2] + half_height(o);
                phases.extend(grasp_phases(o, World([p[0], p[1], top + 0.1]), World([p[0], p[1], p[2] + 0.01]), bend, Mode::Stand));
                // The toy's centre goes over the bin, clear of its walls; the toys side by side
                // (the first on the half nearer the robot's centre line, the second beyond it).
                let dy = if k == 0 { 0.035 } else { -0.035 };
                let drop = Bring(k, [goal.center[0], goal.center[1] + dy, goal.rim + half_height(o) + 0.04]);
                phases.push(phase("over-bin", 1.8, [Rest, drop], [0.0, 1.0], bend));
                let after = if k + 1 < objects.len() { bend } else { stand };
                phases.push(phase("release", 0.5, [Rest, Stay], [0.0; 2], after));
            }
            phases.push(phase("rest", 1.2, [Rest, Rest], [0.0; 2], stand));
            (phases, Style { finger_pitch: 0.0, palm_cost: 30.0, torso_lean: 1.0 })
        }
        TaskKind::KneelingToyStorage => {
            let o = &objects[0];
            let p = o.pos;
            let top = p[2] + half_height(o);
            let grip = [0.0, 1.0];
            // Kneeling rolls the feet onto the toes and puts the knees about 0.47 m ahead of where
            // the root stood: step back first so they land some 0.2 m short of the toy.
            let back = 0.33;
            let mut phases = Vec::new();
            let mut w = phase("step-back", back / walk_speed, [Rest, Rest], [0.0; 2], stand);
            w.walk = [-walk_speed, 0.0];
            phases.push(w);
            let mut sq = phase("square", 0.6, [Rest, Rest], [0.0; 2], stand);
            sq.mode = Mode::Walk;
            phases.push(sq);
            // Kneel leaning forward (the pitch KNEEL_LEGS is made for), the pelvis ahead of the
            // feet. The posture follows the controller's leg blend (same duration and smoothstep);
            // its height stays at standing so the blended pelvis height drops linearly.
            let low = Posture { pitch: 0.6, forward: 0.15, ..stand };
            // The right hand comes forward over the knee on the way down, so the arm has turned to
            // the grasp orientation before it reaches for the toy.
            let ready = Root([0.45, -0.2, 0.35]);
            for (name, seconds) in [("kneel", crate::controller::KNEEL_SECONDS), ("kneeling", 0.6)] {
                let mut k = phase(name, seconds, [Rest, ready], [0.0; 2], low);
                k.mode = Mode::Kneel;
                phases.push(k);
            }
            // The torso leans twice the pelvis pitch (the waist pitch saturates) to reach the floor.
            phases.extend(grasp_phases(o, World([p[0], p[1], top + 0.1]), World([p[0], p[1], top + 0.02]), low, Mode::Kneel));
            let up = Root([0.25, -0.15, 0.95]);
            phases.push(phase("stand-up", 2.2, [Rest, up], grip, stand));
            let mut fw = phase("forward", back / walk_speed, [Rest, up], grip, stand);
            fw.walk = [walk_speed, 0.0];
            phases.push(fw);
            let mut settle = phase("settle", 0.8, [Rest, up], grip, stand);
            settle.mode = Mode::Walk;
            phases.push(settle);
            let drop = Bring(0, [goal.center[0], goal.center[1], goal.rim + half_height(o) + 0.03]);
            phases.push(phase("over-box", 1.8, [Rest, drop], grip, stand));
            phases.push(phase("steady", 0.4, [Rest, drop], grip, stand));
            phases.push(phase("release", 0.5, [Rest, Stay], [0.0; 2], stand));
            phases.push(phase("rest", 1.2, [Rest, Rest], [0.0; 2], stand));
            (phases, Style { finger_pitch: 0.0, palm_cost: 30.0, torso_lean: 2.0 })
        }
    }
}
