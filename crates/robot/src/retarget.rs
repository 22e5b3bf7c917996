//! GMR-style retargeting of human motion onto a robot: per frame, whole-body IK of the robot's root
//! pose and joints so that its mapped bodies follow the scaled human bodies.
//!
//! The path the paper's pipeline needs, and the one measured: a canonical motion (the 63-D plus root
//! orientation and translation) is posed by forward kinematics of the canonical skeleton, turned
//! from its Y-up world to the robot's Z-up world by +90 degrees about X (as AMASS stores SMPL-X, the
//! world GMR's offsets assume), and tracked with GMR's `smplx_to_<robot>.json`, whose body names are
//! the canonical skeleton's SMPL-X names.
//!
//! Per frame (GMR @ 62ecdff, `motion_retarget.py`): scale the human (root position by the root's
//! factor, every other body's position relative to the root by its factor, all factors times
//! `human height / human_height_assumption`), apply table 1's offsets, then solve stage 1
//! (orientation-heavy) and stage 2 (position-heavy) with [`IkSolver::solve`], warm-started from the
//! previous frame.
//!
//! Height: the canonical skeleton is a 1.70 m adult while the root translation keeps the source's
//! metres, so a sequence's feet need not meet the ground. Before IK the whole sequence is shifted
//! vertically, once, so that the 5th percentile over frames of the lowest foot target sits at the
//! height that foot target has when the robot stands flat at its zero pose. After IK any frame whose
//! lowest sole point is below the ground has its root raised by exactly that much, so no frame
//! penetrates; the report says how many frames that touched and by how much.

use wbwam_motion::motion::forward_kinematics;
use wbwam_motion::rotation::{add, norm, sub};
use wbwam_motion::skeleton::{JOINT_NAMES, NUM_SKELETON_JOINTS, CANONICAL_HEIGHT_M, Z_UP_TO_Y_UP};
use wbwam_motion::{CanonicalMotion, Quat};

use crate::builtin::RobotSpec;
use crate::gmr::{IkConfig, IkEntry};
use crate::ik::{FrameTask, IkOptions, IkSolver};
use crate::kinematics::{forward, Pose, RobotState};

/// The canonical world (Y up, facing +Z) to the robot world (Z up): +90 degrees about X, the
/// inverse of the motion library's [`Z_UP_TO_Y_UP`].
pub const Y_UP_TO_Z_UP: Quat = Quat { w: Z_UP_TO_Y_UP.w, x: -Z_UP_TO_Y_UP.x, y: -Z_UP_TO_Y_UP.y, z: -Z_UP_TO_Y_UP.z };

/// A problem retargeting.
#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    /// The IK configuration names a robot body the model lacks.
    #[error("IK config: robot body `{0}` is not in the model")]
    MissingRobotBody(String),
    /// The IK configuration names a human body the motion lacks.
    #[error("IK config: human body `{0}` is not in the motion (it has {1})")]
    MissingHumanBody(String, String),
    /// A tracked human body has no scale factor (GMR would drop it).
    #[error("IK config: human body `{0}` is tracked but has no human_scale_table entry")]
    MissingScale(String),
    /// The motion has no frames.
    #[error("the motion has no frames")]
    Empty,
}

/// Human body poses over time in the robot's world (Z up, metres).
#[derive(Clone, Debug)]
pub struct HumanMotion {
    /// Frames per second.
    pub fps: f64,
    /// Body names.
    pub names: Vec<String>,
    /// Parent of each body (`-1` for the root), for pictures.
    pub parents: Vec<i32>,
    /// `[frame][body]` poses.
    pub frames: Vec<Vec<Pose>>,
    /// Height of the human in metres (for GMR's scale ratio).
    pub height: f64,
}

/// Poses the canonical skeleton for every frame and turns it into the robot's Z-up world.
pub fn human_from_canonical(motion: &CanonicalMotion) -> HumanMotion {
    let frames = (0..motion.frames())
        .map(|t| {
            let mut local = [Quat::IDENTITY; NUM_SKELETON_JOINTS];
            local[0] = motion.root_quat(t);
            for (j, l) in local.iter_mut().enumerate().skip(1) {
                *l = motion.joint_quat(t, j - 1);
            }
            let (global, pos) = forward_kinematics(&local, motion.root_trans(t));
            (0..NUM_SKELETON_JOINTS)
                .map(|j| Pose { pos: Y_UP_TO_Z_UP.rotate(pos[j]), quat: (Y_UP_TO_Z_UP * global[j]).normalize() })
                .collect()
        })
        .collect();
    HumanMotion {
        fps: motion.fps,
        names: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        parents: wbwam_motion::skeleton::PARENTS.to_vec(),
        frames,
        height: CANONICAL_HEIGHT_M,
    }
}

/// The height GMR assumes for LAFAN1 performers, metres (its `utils/lafan1.py`).
pub const LAFAN1_HEIGHT_M: f64 = 1.75;

/// A BVH's own skeleton posed in the robot's world, as GMR's LAFAN1 loader makes it: every joint's
/// world pose turned by +90 degrees about X (Y up to Z up) and scaled by `meters_per_unit`, plus
/// `LeftFootMod` / `RightFootMod` (the foot's position with the toe's orientation) when the rig has
/// `LeftFoot` and `LeftToe`. For GMR's `bvh_lafan1_to_g1.json`, the optional native cross-check.
pub fn human_from_bvh(bvh: &wbwam_motion::bvh::Bvh, meters_per_unit: f64) -> HumanMotion {
    let mut names: Vec<String> = bvh.joints.iter().map(|j| j.name.clone()).collect();
    let mut parents: Vec<i32> = bvh.joints.iter().map(|j| j.parent.map_or(-1, |p| p as i32)).collect();
    let mods: Vec<(&str, usize, usize)> = ["Left", "Right"]
        .iter()
        .filter_map(|side| Some((*side, bvh.joint(&format!("{side}Foot"))?, bvh.joint(&format!("{side}Toe"))?)))
        .collect();
    for (side, foot, _) in &mods {
        names.push(format!("{side}FootMod"));
        parents.push(bvh.joints[*foot].parent.map_or(-1, |p| p as i32));
    }
    let frames = (0..bvh.frames())
        .map(|t| {
            let (g, p) = bvh.world(t);
            let mut out: Vec<Pose> = g
                .iter()
                .zip(&p)
                .map(|(q, x)| Pose {
                    pos: Y_UP_TO_Z_UP.rotate(wbwam_motion::rotation::scale(*x, meters_per_unit)),
                    quat: (Y_UP_TO_Z_UP * *q).normalize(),
                })
                .collect();
            for (_, foot, toe) in &mods {
                out.push(Pose { pos: out[*foot].pos, quat: out[*toe].quat });
            }
            out
        })
        .collect();
    HumanMotion { fps: bvh.fps(), names, parents, frames, height: LAFAN1_HEIGHT_M }
}

/// Which joint ranges the IK solver enforces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LimitSet {
    /// The hardware limits of the robot's URDF (what counts as a violation).
    #[default]
    Hardware,
    /// The IK model's own ranges (GMR's tighter ones).
    IkModel,
}

/// A limit-set name that is neither `hardware` nor `ik-model`.
#[derive(Debug, thiserror::Error)]
#[error("unknown limit set {0:?}; limit sets: hardware, ik-model")]
pub struct UnknownLimitSet(pub String);

impl std::str::FromStr for LimitSet {
    type Err = UnknownLimitSet;
    fn from_str(s: &str) -> Result<LimitSet, UnknownLimitSet> {
        match s {
            "hardware" => Ok(LimitSet::Hardware),
            "ik-model" => Ok(LimitSet::IkModel),
            _ => Err(UnknownLimitSet(s.to_string())),
        }
    }
}

/// Retargeting settings.
#[derive(Clone, Copy, Debug, Default)]
pub struct RetargetOptions {
    /// Which ranges the solver enforces.
    pub limits: LimitSet,
    /// Solver settings (GMR's by default).
    pub ik: IkOptions,
    /// Only the warm start from the previous frame, as GMR solves (no fresh start from the zero pose).
    pub warm_start_only: bool,
}

/// Quality figures of one retargeted sequence.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RetargetReport {
    /// Frames retargeted.
    pub frames: usize,
    /// Mean distance of the position-tracked robot bodies from their scaled human targets, cm.
    pub mean_position_error_cm: f64,
    /// The same per tracked robot body, cm.
    pub position_error_cm_by_body: Vec<(String, f64)>,
    /// Joint values outside the hardware limits (frames x joints); the solver keeps this 0.
    pub limit_violations: usize,
    /// Lowest sole point over all frames after the ground fix, metres (>= 0: no penetration).
    pub min_sole_height_m: f64,
    /// Frames whose root was raised to keep the feet out of the ground.
    pub lifted_frames: usize,
    /// Largest such raise, metres.
    pub max_lift_m: f64,
    /// The vertical shift applied to the whole human sequence before IK, metres.
    pub human_ground_shift_m: f64,
    /// Largest frame-to-frame change of any joint, radians.
    pub max_joint_step_rad: f64,
    /// Frame-to-frame joint changes above 0.35 rad (20 degrees in one frame), counted.
    pub joint_jumps: usize,
    /// Mean IK steps per frame (both stages, both starts).
    pub mean_ik_steps: f64,
    /// Frames where the fresh start beat the warm start.
    pub restarts: usize,
}

impl RetargetReport {
    /// Speed and solver figures in one line, for a retarget that took `seconds` on one core.
    pub fn speed_line(&self, seconds: f64) -> String {
        format!(
            "{} frames in {seconds:.2} s ({:.0} frames/s, one core), {:.1} IK steps per frame, {} fresh starts taken",
            self.frames,
            self.frames as f64 / seconds,
            self.mean_ik_steps,
            self.restarts
        )
    }

    /// The quality figures in one line, for reports.
    pub fn quality_line(&self) -> String {
        format!(
            "body position error {:.1} cm; limit violations {}; lowest sole {:.3} m ({} frames lifted, max {:.3} m); human shifted {:+.3} m; max joint step {:.1} deg, {} jumps > 20 deg",
            self.mean_position_error_cm,
            self.limit_violations,
            self.min_sole_height_m,
            self.lifted_frames,
            self.max_lift_m,
            -self.human_ground_shift_m,
            self.max_joint_step_rad.to_degrees(),
            self.joint_jumps
        )
    }
}

/// A fresh start replaces the warm one when its task cost is below this fraction of the warm cost.
const RESTART_GAIN: f64 = 0.8;

/// A retargeted sequence.
#[derive(Clone, Debug)]
pub struct Retargeted {
    /// Frames per second (the input's).
    pub fps: f64,
    /// Robot state per frame.
    pub states: Vec<RobotState>,
    /// Quality figures.
    pub report: RetargetReport,
}

/// One task of a stage, resolved to indices.
#[derive(Clone, Debug)]
struct Tracked {
    robot_body: usize,
    human_body: usize,
    pos_cost: f64,
    rot_cost: f64,
}

/// A retargeter of one robot and IK configuration.
pub struct Retargeter<'a> {
    spec: &'a RobotSpec,
    config: &'a IkConfig,
    solver: IkSolver,
    options: RetargetOptions,
}

impl<'a> Retargeter<'a> {
    /// A retargeter for `spec` with the IK configuration `config` (its SMPL-X one for canonical motion).
    pub fn new(spec: &'a RobotSpec, config: &'a IkConfig, options: RetargetOptions) -> Retargeter<'a> {
        let limits = match options.limits {
            LimitSet::Hardware => spec.hardware_limits.clone(),
            LimitSet::IkModel => spec.ik_model_limits(),
        };
        Retargeter { spec, config, solver: IkSolver::new(&spec.model, limits), options }
    }

    /// Retargets a whole sequence.
    pub fn run(&mut self, human: &HumanMotion) -> Result<Retargeted, RetargetError> {
        if human.frames.is_empty() {
            return Err(RetargetError::Empty);
        }
        let model = &self.spec.model;
        let human_index = |name: &str| {
            human.names.iter().position(|n| n == name).ok_or_else(|| RetargetError::MissingHumanBody(name.into(), human.names.join(", ")))
        };
        let resolve = |entries: &[IkEntry]| -> Result<Vec<Tracked>, RetargetError> {
            entries
                .iter()
                .map(|e| {
                    Ok(Tracked {
                        robot_body: model.body_index(&e.robot_body).ok_or_else(|| RetargetError::MissingRobotBody(e.robot_body.clone()))?,
                        human_body: human_index(&e.human_body)?,
                        pos_cost: e.pos_weight,
                        rot_cost: e.rot_weight,
                    })
                })
                .collect()
        };
        let stage1 = resolve(&self.config.stage1)?;
        let stage2 = resolve(&self.config.stage2)?;
        let (targets, shift) = self.targets(human, &stage1, &stage2)?;

        let mut state = RobotState::zero(model);
        let root_task = stage1.iter().chain(&stage2).find(|t| t.robot_body == 0);
        if let Some(t) = root_task {
            state.root_pos = targets[0][t.human_body].pos;
            state.root_quat = targets[0][t.human_body].quat;
        }
        self.solver.clamp(&mut state);
        let mut states = Vec::with_capacity(targets.len());
        let mut tasks = Vec::new();
        let mut steps = 0usize;
        let mut restarts = 0usize;
        for frame in &targets {
            let warm = state.clone();
            let (cost, n) = self.solve_frame(&mut state, frame, &stage1, &stage2, &mut tasks);
            steps += n;
            if self.options.warm_start_only {
                states.push(state.clone());
                continue;
            }
            // Warm starting can leave a limb pinned on its joint limits in a worse branch (a
            // shoulder at both its pitch and roll bounds) from which damped steps never leave.
            // A second start from the zero joint pose, keeping the root, is taken when clearly
            // better; the hysteresis keeps consecutive frames on one branch otherwise.
            let mut fresh = RobotState { q: vec![0.0; model.dof()], ..warm };
            self.solver.clamp(&mut fresh);
            let (fresh_cost, n) = self.solve_frame(&mut fresh, frame, &stage1, &stage2, &mut tasks);
            steps += n;
            if fresh_cost < RESTART_GAIN * cost {
                state = fresh;
                restarts += 1;
            }
            states.push(state.clone());
        }
        let mut report = self.ground_and_report(&mut states, &targets, &stage2);
        report.mean_ik_steps = steps as f64 / targets.len() as f64;
        report.human_ground_shift_m = shift;
        report.restarts = restarts;
        Ok(Retargeted { fps: human.fps, states, report })
    }

    /// Solves both stages of one frame from `state`; returns (stage 2 task cost, IK steps).
    fn solve_frame(&mut self, state: &mut RobotState, frame: &[Pose], stage1: &[Tracked], stage2: &[Tracked], tasks: &mut Vec<FrameTask>) -> (f64, usize) {
        let model = &self.spec.model;
        let mut steps = 0;
        for stage in [stage1, stage2] {
            tasks.clear();
            tasks.extend(stage.iter().map(|t| FrameTask { body: t.robot_body, pos_cost: t.pos_cost, rot_cost: t.rot_cost, target: frame[t.human_body] }));
            if !tasks.is_empty() {
                steps += self.solver.solve(model, state, tasks, &self.options.ik).0;
            }
        }
        (self.solver.cost(model, state, tasks), steps)
    }

    /// Scaled, offset and grounded target poses `[frame][human body]` (GMR's `update_targets`),
    /// and the vertical shift applied to the whole sequence.
    fn targets(&self, human: &HumanMotion, stage1: &[Tracked], stage2: &[Tracked]) -> Result<(Vec<Vec<Pose>>, f64), RetargetError> {
        let cfg = self.config;
        let ratio = human.height / cfg.human_height_assumption;
        let root = human.names.iter().position(|n| *n == cfg.human_root).ok_or_else(|| RetargetError::MissingHumanBody(cfg.human_root.clone(), human.names.join(", ")))?;
        let mut scale = vec![None; human.names.len()];
        for (i, name) in human.names.iter().enumerate() {
            scale[i] = cfg.human_scale.get(name).map(|s| s * ratio);
        }
        // Table 1's offsets apply to both stages (see `gmr`); index them by human body.
        let mut offset: Vec<Option<(wbwam_motion::Vec3, Quat)>> = vec![None; human.names.len()];
        for e in &cfg.stage1 {
            if let Some(i) = human.names.iter().position(|n| *n == e.human_body) {
                offset[i] = Some((e.pos_offset, e.rot_offset));
            }
        }
        for t in stage1.iter().chain(stage2) {
            if scale[t.human_body].is_none() {
                return Err(RetargetError::MissingScale(human.names[t.human_body].clone()));
            }
        }
        let root_scale = scale[root].ok_or_else(|| RetargetError::MissingScale(cfg.human_root.clone()))?;
        let mut out: Vec<Vec<Pose>> = human
            .frames
            .iter()
            .map(|frame| {
                let root_pos = frame[root].pos;
                let scaled_root = [root_pos[0] * root_scale, root_pos[1] * root_scale, root_pos[2] * root_scale];
                frame
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let s = scale[i].unwrap_or(1.0);
                        let pos = if i == root { scaled_root } else { add(wbwam_motion::rotation::scale(sub(p.pos, root_pos), s), scaled_root) };
                        let (dp, dq) = offset[i].unwrap_or(([0.0; 3], Quat::IDENTITY));
                        let quat = (p.quat * dq).normalize();
                        let pos = add(pos, quat.rotate(dp));
                        Pose { pos: [pos[0], pos[1], pos[2] - cfg.ground_height], quat }
                    })
                    .collect()
            })
            .collect();
        let shift = self.ground_shift(&out, stage1.iter().chain(stage2));
        for frame in &mut out {
            for p in frame.iter_mut() {
                p.pos[2] -= shift;
            }
        }
        Ok((out, shift))
    }

    /// The vertical shift that puts the 5th percentile of each frame's lowest foot target at the
    /// height that target has when the robot stands flat at its zero pose.
    fn ground_shift<'t>(&self, targets: &[Vec<Pose>], tracked: impl Iterator<Item = &'t Tracked>) -> f64 {
        let model = &self.spec.model;
        let mut zero = vec![Pose::IDENTITY; model.bodies.len()];
        forward(model, &RobotState::zero(model), &mut zero);
        let sole_min = self.min_sole_height(&zero);
        // (human body, its robot body's height above the soles when standing) for the foot targets.
        let mut feet: Vec<(usize, f64)> = Vec::new();
        for t in tracked {
            let on_foot = self.spec.feet.iter().any(|f| model.body_index(&f.body).is_some_and(|b| model.is_ancestor(b, t.robot_body)));
            if on_foot && t.pos_cost > 0.0 && !feet.iter().any(|(h, _)| *h == t.human_body) {
                feet.push((t.human_body, zero[t.robot_body].pos[2] - sole_min));
            }
        }
        if feet.is_empty() {
            return 0.0;
        }
        let mut lows: Vec<f64> =
            targets.iter().map(|f| feet.iter().map(|(h, rest)| f[*h].pos[2] - rest).fold(f64::INFINITY, f64::min)).collect();
        lows.sort_by(f64::total_cmp);
        lows[(lows.len() - 1) * 5 / 100]
    }

    /// Lowest sole point of the feet for body poses `poses`, metres.
    fn min_sole_height(&self, poses: &[Pose]) -> f64 {
        let model = &self.spec.model;
        let mut low = f64::INFINITY;
        for f in &self.spec.feet {
            if let Some(b) = model.body_index(&f.body) {
                for p in &f.sole {
                    low = low.min(poses[b].transform(*p)[2]);
                }
            }
        }
        low
    }

    /// Raises frames whose soles are below the ground and measures the sequence.
    fn ground_and_report(&self, states: &mut [RobotState], targets: &[Vec<Pose>], stage2: &[Tracked]) -> RetargetReport {
        let model = &self.spec.model;
        let mut poses = vec![Pose::IDENTITY; model.bodies.len()];
        let tracked: Vec<&Tracked> = stage2.iter().filter(|t| t.pos_cost > 0.0).collect();
        let mut err_sum = vec![0.0; tracked.len()];
        let mut report = RetargetReport { frames: states.len(), min_sole_height_m: f64::INFINITY, ..Default::default() };
        for (t, state) in states.iter_mut().enumerate() {
            forward(model, state, &mut poses);
            let low = self.min_sole_height(&poses);
            if low < 0.0 {
                state.root_pos[2] -= low;
                report.lifted_frames += 1;
                report.max_lift_m = report.max_lift_m.max(-low);
                forward(model, state, &mut poses);
            }
            report.min_sole_height_m = report.min_sole_height_m.min(self.min_sole_height(&poses));
            for (k, tr) in tracked.iter().enumerate() {
                err_sum[k] += norm(sub(poses[tr.robot_body].pos, targets[t][tr.human_body].pos));
            }
            for (q, [lo, hi]) in state.q.iter().zip(&self.spec.hardware_limits) {
                if q < lo || q > hi {
                    report.limit_violations += 1;
                }
            }
        }
        let n = states.len().max(1) as f64;
        report.position_error_cm_by_body =
            tracked.iter().zip(&err_sum).map(|(tr, e)| (model.bodies[tr.robot_body].name.clone(), 100.0 * e / n)).collect();
        report.mean_position_error_cm = if tracked.is_empty() { 0.0 } else { 100.0 * err_sum.iter().sum::<f64>() / (n * tracked.len() as f64) };
        for w in states.windows(2) {
            for (a, b) in w[0].q.iter().zip(&w[1].q) {
                let d = (b - a).abs();
                report.max_joint_step_rad = report.max_joint_step_rad.max(d);
                if d > 0.35 {
                    report.joint_jumps += 1;
                }
            }
        }
        report
    }
}

/// The canonical root metadata (Y-up world, pelvis in SMPL's body frame) of a robot root pose:
/// undoes the turn into the Z-up world and the IK configuration's pelvis rotation offset, so a
/// humanoid clip's root motion rides beside its 63-D like a human clip's.
pub fn canonical_root_from_robot(config: &IkConfig, root_pos: wbwam_motion::Vec3, root_quat: Quat) -> (wbwam_motion::Vec3, Quat) {
    let offset = config
        .stage1
        .iter()
        .chain(&config.stage2)
        .find(|e| e.robot_body == config.robot_root)
        .map_or(Quat::IDENTITY, |e| e.rot_offset);
    let back = Y_UP_TO_Z_UP.conj();
    (back.rotate(root_pos), (back * root_quat * offset.conj()).normalize())
}

#[cfg(test)]
mod tests {
    use super::LimitSet;

    #[test]
    fn limit_sets_parse_by_their_command_line_names() {
        assert_eq!("hardware".parse::<LimitSet>().unwrap(), LimitSet::Hardware);
        assert_eq!("ik-model".parse::<LimitSet>().unwrap(), LimitSet::IkModel);
        assert!("ik_model".parse::<LimitSet>().unwrap_err().to_string().contains("hardware, ik-model"));
    }
}
