//! Demonstrations end to end: a small dataset generated twice is the same bytes, its actions
//! replayed open-loop redo the episode, and Python reads it without wbwam (pyarrow, PyAV): every
//! frame present, at its timestamp, close to what was rendered.

use std::path::Path;
use std::process::Command;

use wbwam_lerobot::read_lerobot_info;

use wbwam_sim::demos::{generate, read_actions};
use wbwam_sim::env::{Env, ObsMode};
use wbwam_sim::eval::{rollout, Agent, ExpertAgent, ReplayAgent};
use wbwam_sim::expert::Expert;
use wbwam_sim::task::{InitState, TaskKind};

/// Decoded frames must be within this PSNR of the rendered ones (H.264 QP 20 on rendered scenes
/// measured above 35 dB; 4:2:0 chroma costs most of the rest).
const MIN_PSNR_DB: f64 = 30.0;

fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn demonstrations_are_deterministic_replayable_and_readable_without_wbwam() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let task = TaskKind::ToyTransfer;
    let ra = generate(task, 2, &a, 2, false, &|_| {}).unwrap();
    let rb = generate(task, 2, &b, 1, false, &|_| {}).unwrap();
    assert_eq!((ra.episodes, rb.episodes), (2, 2));
    let info = read_lerobot_info(&a).unwrap();
    assert_eq!(info.total_episodes, Some(2));
    assert_eq!(info.state_names.len(), 36);
    // Same seeds, same bytes, whatever the number of workers.
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.iter().map(|f| &f.0).collect::<Vec<_>>(), fb.iter().map(|f| &f.0).collect::<Vec<_>>());
    for (x, y) in fa.iter().zip(&fb) {
        assert!(x.1 == y.1, "{} differs between two generations", x.0);
    }
    // The humanoid reader of the corpus accepts the dataset: the state is named by the model's joints.
    let g1 = wbwam_robot::builtin::model_by_name("g1-hw").unwrap().unwrap();
    let motion = wbwam_robot::lerobot_motion::read_lerobot_episode(&a, 0).unwrap().select(&g1.joint_names()).unwrap();
    let columns = wbwam_lerobot::read_lerobot_columns(info.episode_path(0).unwrap()).unwrap();
    let (dim, state) = &columns.float32["observation.state"];
    assert_eq!(*dim, 36);
    assert_eq!(motion.frames(), columns.rows);
    assert_eq!(motion.dof_pos[5 * 29 + 3], state[5 * 36 + 3] as f64, "frame 5, left knee");
    // The recorded actions, replayed open-loop from the same seed, redo the demonstration.
    let actions = read_actions(&a, task).unwrap();
    assert_eq!(actions.len(), 2);
    let mut env = Env::new(task, ObsMode::Rgb).unwrap();
    let mut replay = ReplayAgent::new(actions);
    let mut rendered = Vec::new();
    let r = rollout(&mut env, &mut replay, InitState::from_seed(task, 0), 0, 32, Some(&mut |rgb: &[u8]| rendered.extend_from_slice(rgb))).unwrap();
    assert_eq!(r.points, task.max_points(), "replay of demonstration 0 from seed 0");
    // The expert re-run renders the frames the dataset's video was encoded from (the replay saw one
    // more, after the last action).
    let mut expert_frames = Vec::new();
    let mut agent = ExpertAgent(Expert::new(wbwam_robot::builtin::model_by_name("g1-hw").unwrap().unwrap()));
    let mut env = Env::new(task, ObsMode::Rgb).unwrap();
    let mut obs = env.reset_to(InitState::from_seed(task, 0)).unwrap();
    agent.reset(&env, 0).unwrap();
    loop {
        expert_frames.extend_from_slice(obs.image.as_deref().unwrap());
        let step = env.step(&agent.chunk(&obs).unwrap()[0]).unwrap();
        obs = step.observation;
        if step.done {
            break;
        }
    }
    let raw = tmp.path().join("episode0.rgb");
    std::fs::write(&raw, &expert_frames).unwrap();

    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    match Command::new(&python).args(["-c", "import av, pyarrow, numpy"]).output() {
        Ok(o) if o.status.success() => {}
        _ => {
            eprintln!("skipping the Python half: {python} lacks av, pyarrow or numpy; set WBWAM_PYTHON");
            return;
        }
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/sim/check_demos.py");
    let out = Command::new(&python).arg(script).arg(&a).arg("--raw").arg(format!("0={}", raw.display())).output().unwrap();
    assert!(out.status.success(), "check_demos.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    for l in &lines {
        assert_eq!(l["frames"], l["video_frames"], "every frame present: {l}");
        assert!(l["max_dt"].as_f64().unwrap() < 1e-4, "timestamps: {l}");
    }
    let psnr = lines[0]["min_psnr"].as_f64().unwrap();
    assert!(psnr >= MIN_PSNR_DB, "decoded frames {psnr:.1} dB from the rendered ones");
    eprintln!("episode 0: {} frames, min PSNR {psnr:.1} dB", lines[0]["frames"]);
}
