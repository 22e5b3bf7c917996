//! The evaluator through the openpi wire protocol: a rollout driven by `scripts/policy/test_server.py
//! --hold` (a Python server written from the documented message format) must equal the same actions
//! run in process, bit for bit. The interpreter is `$WBWAM_PYTHON` (default `python3`); without it or
//! its modules (websockets, msgpack, numpy) the test prints why it skips and passes.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};

use wbwam_policy::{ConnectOptions, WebsocketPolicy};
use wbwam_sim::action::Command as Action;
use wbwam_sim::env::{Env, ObsMode};
use wbwam_sim::eval::{rollout, PolicyAgent, StaticAgent};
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

#[test]
fn a_served_policy_is_judged_exactly_like_the_same_policy_in_process() {
    let Some(python) = python() else { return };
    let hold = Action::default().to_vector();
    // f32 on the wire: the in-process reference gets the same rounding.
    let hold32: Vec<String> = hold.iter().map(|v| format!("{}", *v as f32)).collect();
    let port = TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).unwrap().port();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/policy/test_server.py");
    let _server = Server(
        Command::new(&python)
            .arg(script)
            .args(["--port", &port.to_string(), "--hold", &hold32.join(",")])
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let client = WebsocketPolicy::connect(&format!("ws://127.0.0.1:{port}"), ConnectOptions::default()).unwrap();
    let mut remote = PolicyAgent(client);
    let task = TaskKind::ToyTransfer;
    let init = InitState::evaluation(task).remove(0);
    let mut env = Env::new(task, ObsMode::Rgb).unwrap();
    let served = rollout(&mut env, &mut remote, init.clone(), 0, 32, |_| {}).unwrap();
    let served_state = env.physics_state();
    // StaticAgent sends the same command in f64; the wire carries f32.
    let mut local = StaticAgent;
    let mut env2 = Env::new(task, ObsMode::Rgb).unwrap();
    let reference = rollout(&mut env2, &mut local, init, 0, 32, |_| {}).unwrap();
    assert_eq!(served.points, 0.0);
    assert_eq!(served.points, reference.points);
    assert_eq!(served.milestones, reference.milestones);
    assert!((served.sim_seconds - task.time_limit()).abs() < 0.05, "ran to the time limit");
    // The same frames executed: the same final pose, up to the f32 rounding of the commands.
    let d = served_state.0.iter().zip(&env2.physics_state().0).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(d < 1e-3, "max qpos difference {d}");
}
