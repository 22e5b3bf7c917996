//! The environment end to end: scene layout, grasp rule, determinism and the scripted experts.

use wbwam_sim::action::Command;
use wbwam_sim::env::{Env, ObsMode, STATE_DIM};
use wbwam_sim::expert::Expert;
use wbwam_sim::scene::{build_scene, g1_joints, ROBOT_NQ};
use wbwam_sim::task::{InitState, Layout, TaskKind};

fn g1() -> wbwam_robot::model::RobotModel {
    wbwam_robot::builtin::model_by_name("g1-hw").unwrap().unwrap()
}

/// Runs the expert on `seed` to the end; returns (points, fell, final qpos).
fn run_expert(task: TaskKind, seed: u64) -> (f64, bool, Vec<f64>) {
    let mut env = Env::new(task, ObsMode::State).unwrap();
    let mut obs = env.reset(seed).unwrap();
    let (init, layout) = env.layout().map(|(i, l)| (i.clone(), l.clone())).unwrap();
    let mut expert = Expert::new(g1());
    expert.reset(&layout, init.robot);
    loop {
        let step = env.step(&expert.act(&obs)).unwrap();
        obs = step.observation;
        if step.done || expert.finished() {
            break;
        }
    }
    let e = env.evaluate().unwrap();
    (e.points, e.fell, env.physics_state().0)
}

#[test]
fn scene_puts_the_robot_first_and_actuates_every_joint_in_model_order() {
    let layout = Layout::new(&InitState::from_seed(TaskKind::ToyPickup, 0));
    let xml = build_scene(&layout.scene).unwrap();
    assert!(!xml.contains("mesh="), "mesh geoms are dropped");
    let model = mujoco_rs::prelude::MjModel::from_xml_string(&xml).unwrap();
    assert_eq!(model.nq() as usize, ROBOT_NQ + 7 * layout.scene.objects.len());
    assert_eq!(model.nu(), 29);
    assert!((model.opt().timestep - 1.0 / 600.0).abs() < 1e-12);
    let joints = g1_joints().unwrap();
    let names: Vec<String> = joints.iter().map(|j| j.name.clone()).collect();
    assert_eq!(names, g1().joint_names().iter().map(|s| s.to_string()).collect::<Vec<_>>());
    for (k, j) in joints.iter().enumerate() {
        let id = model.name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_JOINT, &j.name).unwrap();
        assert_eq!(model.jnt_qposadr()[id] as usize, 7 + k, "{} sits at qpos[{}]", j.name, 7 + k);
    }
}

#[test]
fn a_grip_closed_far_from_every_object_grasps_nothing() {
    let mut env = Env::new(TaskKind::ToyTransfer, ObsMode::State).unwrap();
    env.reset(0).unwrap();
    let cmd = Command { grip: [1.0, 1.0], ..Command::default() };
    let mut last = None;
    for _ in 0..10 {
        last = Some(env.step(&cmd.to_vector()).unwrap());
    }
    let obs = last.unwrap().observation;
    assert_eq!(obs.privileged.world.held, [None, None]);
    assert_eq!(obs.state.len(), STATE_DIM);
    // The root quaternion is stored x, y, z, w and is a unit quaternion.
    let q = &obs.state[29 + 3..];
    assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-9);
    assert!(q[3].abs() > 0.99, "standing upright, facing about +X: w near 1");
    // Object poses use the same x, y, z, w order: the toy rests upright.
    let o = obs.privileged.world.objects[0].quat;
    assert!(o[3].abs() > 0.99 && o[0].abs() < 0.1 && o[1].abs() < 0.1, "{o:?}");
}

#[test]
fn same_seed_same_episode_same_bytes() {
    let a = run_expert(TaskKind::BoxTransfer, 5);
    let b = run_expert(TaskKind::BoxTransfer, 5);
    let bytes = |q: &[f64]| q.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    assert_eq!(bytes(&a.2), bytes(&b.2));
    let c = run_expert(TaskKind::BoxTransfer, 6);
    assert_ne!(bytes(&a.2), bytes(&c.2), "another seed is another episode");
}

#[test]
fn experts_complete_every_task() {
    for task in TaskKind::ALL {
        let (points, fell, _) = run_expert(task, 1);
        assert!(!fell, "{}", task.name());
        assert_eq!(points, task.max_points(), "{}", task.name());
    }
}

#[test]
fn standing_still_scores_nothing() {
    for task in TaskKind::ALL {
        let mut env = Env::new(task, ObsMode::State).unwrap();
        env.reset(3).unwrap();
        let hold = Command::default().to_vector();
        for _ in 0..90 {
            env.step(&hold).unwrap();
        }
        let e = env.evaluate().unwrap();
        assert_eq!(e.points, 0.0, "{}", task.name());
        assert!(!e.fell, "{} falls standing still", task.name());
    }
}

/// The egocentric images of control frames 0..=`frames` under a slowly moving arm, rendered only
/// at the frames in `looked_at` (the others `None`).
fn images(looked_at: &[usize], frames: usize) -> Vec<Option<Vec<u8>>> {
    let mut env = Env::new(TaskKind::ToyPickup, ObsMode::Rgb).unwrap();
    env.set_images(looked_at.contains(&0));
    let mut out = vec![env.reset(2).unwrap().image];
    for f in 1..=frames {
        let mut a = Command::default().to_vector();
        a[0] += 0.02 * f as f64;
        env.set_images(looked_at.contains(&f));
        out.push(env.step(&a).unwrap().observation.image);
    }
    out
}

/// Rendering only the frames looked at gives each of them its image: the one of every frame
/// rendered in sequence, up to llvmpipe's one-level differences in a few pixels (`eval`'s docs).
#[test]
fn images_off_between_queries_skip_those_frames_and_keep_the_others() {
    let every: Vec<usize> = (0..=12).collect();
    let all = images(&every, 12);
    assert!(all.iter().all(Option::is_some));
    assert_ne!(all[4], all[12], "the view changes");
    let sparse = images(&[0, 4, 12], 12);
    for (f, (a, s)) in all.iter().zip(&sparse).enumerate() {
        match (f, a, s) {
            (0 | 4 | 12, Some(a), Some(s)) => {
                let off: Vec<i16> = a.iter().zip(s).map(|(&x, &y)| x as i16 - y as i16).filter(|&d| d != 0).collect();
                assert!(off.len() * 1000 <= a.len() && off.iter().all(|d| d.abs() <= 1), "frame {f}: {} values differ, by up to {:?}", off.len(), off.iter().map(|d| d.abs()).max());
            }
            (0 | 4 | 12, _, None) => panic!("frame {f} was asked for and has no image"),
            _ => assert!(s.is_none(), "frame {f} was not asked for"),
        }
    }
}
