//! The evaluator through the openpi wire protocol: a rollout driven by `scripts/policy/test_server.py
//! --hold --ramp` (a Python server written from the documented message format) must equal the same
//! chunks replayed in process, bit for bit. The interpreter is `$WBWAM_PYTHON` (default `python3`); without it or
//! its modules (websockets, msgpack, numpy) the test prints why it skips and passes.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};

use wbwam_policy::{ConnectOptions, WebsocketPolicy};
use wbwam_sim::action::Command as Action;
use wbwam_sim::env::{Env, ObsMode};
use wbwam_sim::eval::{rollout, PolicyAgent, ReplayAgent, CHUNK_ROWS};
use wbwam_sim::task::{InitState, TaskKind};

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn python() -> Option<String> {
    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    match Command::new(&python).args(["-c", "import websockets.asyncio.server, msgpack, numpy"]).output() {
        Ok(out) if out.status.success() => Some(python),
        Ok(_) => {
            eprintln!("skipping: {python} lacks websockets, msgpack or numpy; set WBWAM_PYTHON");
            None
        }
        Err(e) => {
            eprintln!("skipping: cannot run {python} ({e}); set WBWAM_PYTHON");
            None
        }
    }
}

/// Dimension 7 (right shoulder pitch) moves by this per chunk row, rad.
const RAMP: f64 = 0.005;

#[test]
fn a_served_policy_is_judged_exactly_like_the_same_chunks_in_process() {
    let Some(python) = python() else { return };
    let hold = Action::default().to_vector();
    let hold32: Vec<String> = hold.iter().map(|v| format!("{}", *v as f32)).collect();
    let port = TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).unwrap().port();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/policy/test_server.py");
    let _server = Server(
        Command::new(&python)
            .arg(script)
            .args(["--port", &port.to_string(), "--hold", &hold32.join(","), "--ramp", &RAMP.to_string()])
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let client = WebsocketPolicy::connect(&format!("ws://127.0.0.1:{port}"), ConnectOptions::default()).unwrap();
    let mut remote = PolicyAgent::new(client);
    let task = TaskKind::ToyTransfer;
    let init = InitState::evaluation(task).remove(0);
    let mut env = Env::new(task, ObsMode::Rgb).unwrap();
    let served = rollout(&mut env, &mut remote, init.clone(), 0, CHUNK_ROWS, None).unwrap();
    // The same chunk as the server computes it (the printed values parsed as float64, the ramp
    // added in float64, then float32 on the wire), replayed.
    let parsed: Vec<f64> = hold32.iter().map(|v| v.parse().unwrap()).collect();
    let chunk: Vec<[f64; 34]> = (0..CHUNK_ROWS)
        .map(|t| {
            std::array::from_fn(|j| {
                let v = parsed[j] + if j == 7 { RAMP * t as f64 } else { 0.0 };
                v as f32 as f64
            })
        })
        .collect();
    let frames = (task.time_limit() * 30.0) as usize;
    let sequence: Vec<[f64; 34]> = chunk.iter().cycle().take(frames).copied().collect();
    let mut local = ReplayAgent::new(vec![sequence]);
    let mut env2 = Env::new(task, ObsMode::Rgb).unwrap();
    let reference = rollout(&mut env2, &mut local, init, 0, CHUNK_ROWS, None).unwrap();
    assert_eq!(served.milestones, reference.milestones);
    assert_eq!(served.sim_seconds, reference.sim_seconds);
    assert!((served.sim_seconds - task.time_limit()).abs() < 0.05, "ran to the time limit");
    let (a, b) = (env.physics_state().0, env2.physics_state().0);
    assert!(a == b, "served and replayed rollouts end in different states");
    // And the ramp mattered: a chunk in the wrong row order ends elsewhere.
    let reversed: Vec<[f64; 34]> = chunk.iter().rev().cycle().take(frames).copied().collect();
    let mut env3 = Env::new(task, ObsMode::Rgb).unwrap();
    rollout(&mut env3, &mut ReplayAgent::new(vec![reversed]), InitState::evaluation(task).remove(0), 0, CHUNK_ROWS, None).unwrap();
    assert!(env3.physics_state().0 != a);
}
