//! IK recovers reachable configurations of the G1 from their own forward kinematics, never leaves
//! the enforced limits, and retargeting a canonical motion keeps the feet out of the ground.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wbwam_motion::{CanonicalMotion, Quat};
use wbwam_robot::builtin::RobotSpec;
use wbwam_robot::ik::{rotation_error, FrameTask, IkOptions, IkSolver};
use wbwam_robot::kinematics::{forward, Pose, RobotState};
use wbwam_robot::retarget::{human_from_canonical, RetargetOptions, Retargeter};

/// Every body the G1's SMPL-X table tracks, with both costs on, targeting its pose in `poses`.
fn tasks_for(spec: &RobotSpec, poses: &[Pose]) -> Vec<FrameTask> {
    spec.smplx_config
        .stage1
        .iter()
        .map(|e| {
            let body = spec.model.body_index(&e.robot_body).unwrap();
            FrameTask { body, pos_cost: 10.0, rot_cost: 10.0, target: poses[body] }
        })
        .collect()
}

fn random_state(spec: &RobotSpec, limits: &[[f64; 2]], rng: &mut ChaCha8Rng) -> RobotState {
    let mut s = RobotState::zero(&spec.model);
    // Keep away from the bounds so the recovered configuration is interior (unique) and reachable.
    for (q, [lo, hi]) in s.q.iter_mut().zip(limits) {
        let m = 0.15 * (hi - lo);
        *q = rng.gen_range(lo + m..hi - m);
    }
    s.root_pos = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(0.5..1.0)];
    s.root_quat = Quat::from_axis_angle([rng.gen_range(-0.5..0.5), rng.gen_range(-0.5..0.5), rng.gen_range(-3.0..3.0)]);
    s
}

#[test]
fn ik_recovers_random_reachable_configurations() {
    let spec = RobotSpec::g1().unwrap();
    let model = &spec.model;
    let limits = spec.ik_model_limits();
    let mut solver = IkSolver::new(model, limits.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let opts = IkOptions { damping: 1e-6, lm_damping: 1e-3, ..Default::default() };
    let mut poses = vec![Pose::IDENTITY; model.bodies.len()];
    let mut worst_q = 0.0f64;
    for _ in 0..20 {
        let truth = random_state(&spec, &limits, &mut rng);
        forward(model, &truth, &mut poses);
        let tasks = tasks_for(&spec, &poses);
        // Warm start as in retargeting: the previous frame is near, here 0.2 rad off per joint.
        let mut s = truth.clone();
        for q in s.q.iter_mut() {
            *q += rng.gen_range(-0.2..0.2);
        }
        s.root_pos[0] += 0.05;
        solver.clamp(&mut s);
        for _ in 0..60 {
            solver.step(model, &mut s, &tasks, &opts);
        }
        let mut got = vec![Pose::IDENTITY; model.bodies.len()];
        forward(model, &s, &mut got);
        for t in &tasks {
            let dp = wbwam_motion::rotation::norm(wbwam_motion::rotation::sub(got[t.body].pos, t.target.pos));
            let dr = wbwam_motion::rotation::norm(rotation_error(t.target.quat, got[t.body].quat));
            assert!(dp < 1e-4, "body {} off by {dp} m", model.bodies[t.body].name);
            assert!(dr < 1e-3, "body {} off by {dr} rad", model.bodies[t.body].name);
        }
        for (a, b) in s.q.iter().zip(&truth.q) {
            worst_q = worst_q.max((a - b).abs());
        }
    }
    // Stated tolerance: every joint within 1e-3 rad of the configuration that made the targets.
    assert!(worst_q < 1e-3, "worst joint error {worst_q} rad");
}

#[test]
fn limits_hold_for_unreachable_targets() {
    let spec = RobotSpec::g1().unwrap();
    let model = &spec.model;
    let limits = spec.hardware_limits.clone();
    let mut solver = IkSolver::new(model, limits.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut poses = vec![Pose::IDENTITY; model.bodies.len()];
    for _ in 0..10 {
        // Targets from a configuration far outside the limits: the solver must press on the bounds.
        let mut wild = RobotState::zero(model);
        for q in wild.q.iter_mut() {
            *q = rng.gen_range(-6.0..6.0);
        }
        forward(model, &wild, &mut poses);
        let tasks = tasks_for(&spec, &poses);
        let mut s = RobotState::zero(model);
        for _ in 0..30 {
            solver.step(model, &mut s, &tasks, &IkOptions::default());
            for (q, [lo, hi]) in s.q.iter().zip(&limits) {
                assert!(q >= lo && q <= hi, "joint left its range: {q} not in {lo}..{hi}");
            }
        }
    }
}

#[test]
fn retargeting_a_squat_stays_on_the_ground_within_limits() {
    // A canonical squat: knees and hips bend together, root goes down, 2 s at 30 fps.
    let mut m = CanonicalMotion::with_capacity(30.0, 60);
    for t in 0..60 {
        let a = 0.9 * (std::f64::consts::PI * t as f64 / 59.0).sin();
        let mut pose = vec![0.0f32; 63];
        // Canonical frame: X is the body's left; flexing the hip swings the thigh forward (+Z),
        // i.e. a negative rotation about X; the knee bends back (positive about X).
        for (joint, angle) in [(0usize, -a), (1, -a), (3, 2.0 * a), (4, 2.0 * a), (6, -a), (7, -a)] {
            pose[3 * joint] = angle as f32;
        }
        m.poses.extend(pose);
        m.root_orient.extend([0.0f32; 3]);
        let h = 0.90 * (1.0 - 0.25 * a);
        m.trans.extend([0.0f32, h as f32, 0.0]);
    }
    let spec = RobotSpec::g1().unwrap();
    let human = human_from_canonical(&m);
    let done = Retargeter::new(&spec, &spec.smplx_config, RetargetOptions::default()).run(&human).unwrap();
    let r = &done.report;
    assert_eq!(r.frames, 60);
    assert_eq!(r.limit_violations, 0);
    assert!(r.min_sole_height_m >= -1e-9, "feet in the ground: {}", r.min_sole_height_m);
    // The robot squats too: its knees bend well past 30 degrees at the bottom.
    let knee = spec.model.joint_index("left_knee_joint").unwrap();
    let deepest = done.states.iter().map(|s| s.q[knee]).fold(0.0, f64::max);
    assert!(deepest > 0.5, "knee only reached {deepest} rad");
    assert!(r.mean_position_error_cm < 10.0, "{} cm", r.mean_position_error_cm);
}
