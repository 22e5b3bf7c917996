//! End to end against `scripts/policy/test_server.py`, a small openpi-style policy server written from the
//! documented message format (websockets + msgpack + numpy, no openpi). The interpreter is `$WBWAM_PYTHON`
//! (default `python3`); without it or its modules the tests print why they skip and pass.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use wbwam_policy::{ConnectOptions, Observation, Policy, PolicyError, RgbImage, StateHistory, WebsocketPolicy, WireKeys, HISTORY};

/// The server's action chunk shape.
const HORIZON: usize = 32;
const DIM: usize = 34;

/// A running test server, killed when dropped (also when a test panics).
struct Server {
    child: Child,
    url: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The interpreter, if it can import what the server needs; otherwise prints why the test skips.
fn python() -> Option<String> {
    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    let check = Command::new(&python).args(["-c", "import websockets.asyncio.server, msgpack, numpy"]).output();
    match check {
        Ok(out) if out.status.success() => Some(python),
        Ok(out) => {
            let why = String::from_utf8_lossy(&out.stderr);
            eprintln!(
                "skipping: {python} lacks websockets (>= 13), msgpack or numpy ({}); set WBWAM_PYTHON",
                why.trim().lines().last().unwrap_or("no message")
            );
            None
        }
        Err(e) => {
            eprintln!("skipping: cannot run {python} ({e}); set WBWAM_PYTHON");
            None
        }
    }
}

/// Starts the server on a free port; it listens only after `startup_delay` seconds, so `connect` has to retry.
fn start(python: &str, startup_delay: f64, ping_interval: f64) -> Server {
    let port = TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/policy/test_server.py");
    let child = Command::new(python)
        .arg(script)
        .args(["--port", &port.to_string()])
        .args(["--startup-delay", &startup_delay.to_string()])
        .args(["--ping-interval", &ping_interval.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .expect("start the test server");
    Server { child, url: format!("ws://127.0.0.1:{port}") }
}

fn options() -> ConnectOptions {
    ConnectOptions {
        connect_timeout: Duration::from_secs(60),
        retry_interval: Duration::from_millis(50),
        ..ConnectOptions::default()
    }
}

/// An observation `steps` control steps into an episode: every state differs (step `t` adds `t / 64`).
fn observation_at(seed: usize, steps: usize, image: bool, prompt: &str) -> Observation {
    let image = image.then(|| {
        let data = (0..224 * 224 * 3).map(|i| ((i * 7 + seed * 31 + i / 1000) % 256) as u8).collect();
        RgbImage::new(224, 224, data).expect("image")
    });
    let state = |t: usize| -> Vec<f32> { (0..36).map(|i| (i as f32 - 17.0) * 0.125 + seed as f32 + t as f32 / 64.0).collect() };
    let mut history = StateHistory::new(&state(0));
    (1..=steps).for_each(|t| history.push(&state(t)));
    Observation::from_history(image, &history, prompt)
}

fn observation(seed: usize, image: bool, prompt: &str) -> Observation {
    observation_at(seed, 20, image, prompt)
}

/// The server's actions, computed as it does: in f64, `(state[j % n] + t) + 1000 * mean(image)`, then
/// rounded to f32. The image mean is a sum of integers (exact in f64) divided once, so this is bit exact.
fn expected(obs: &Observation) -> Vec<f32> {
    let mean =
        obs.image.as_ref().map_or(0.0, |im| im.data.iter().map(|&b| f64::from(b)).sum::<f64>() / im.data.len() as f64);
    let n = obs.state.len();
    (0..HORIZON)
        .flat_map(|t| (0..DIM).map(move |j| (f64::from(obs.state[j % n]) + t as f64 + 1000.0 * mean) as f32))
        .collect()
}

#[test]
fn round_trips_metadata_actions_and_errors() {
    let Some(python) = python() else { return };
    let server = start(&python, 0.5, 20.0);
    let mut policy = WebsocketPolicy::connect(&server.url, options()).expect("connect");

    // Metadata: a plain int, a numpy int64 scalar and a float32 array, as JSON values.
    let meta = policy.metadata();
    assert_eq!(meta.get("name"), Some(&serde_json::json!("wbwam-test-server")));
    assert_eq!(meta.get("action_horizon"), Some(&serde_json::json!(32)));
    assert_eq!(meta.get("action_dim"), Some(&serde_json::json!(34)));
    assert_eq!(meta.get("state_scale"), Some(&serde_json::json!({"dtype": "<f4", "shape": [2], "data": [0.5, 2.0]})));

    // Several round trips, each checked value by value; float64 and big-endian float32 replies included.
    for (seed, image, prompt) in [
        (0, true, "walk to the table"),
        (1, false, "wave"),
        (2, true, "float64"),
        (3, true, "big-endian"),
        (4, true, "squat"),
    ] {
        let obs = observation(seed, image, prompt);
        let chunk = policy.infer(&obs).unwrap_or_else(|e| panic!("infer {prompt:?}: {e}"));
        assert_eq!((chunk.horizon(), chunk.dim()), (HORIZON, DIM), "{prompt}");
        assert_eq!(chunk.values(), &expected(&obs)[..], "{prompt}");
    }

    // An int32 reply is refused, and the connection stays usable (the reply was a whole message).
    let err = policy.infer(&observation(5, false, "int32")).expect_err("int32 actions");
    assert!(matches!(&err, PolicyError::ActionDtype { dtype, .. } if dtype == "<i4"), "{err}");
    let obs = observation(6, true, "after the refusal");
    assert_eq!(policy.infer(&obs).expect("still connected").values(), &expected(&obs)[..]);

    // A server-side error surfaces the server's traceback; the server then closes the connection.
    let err = policy.infer(&observation(7, true, "raise")).expect_err("server error");
    let PolicyError::Server { url, message } = &err else { panic!("not a server error: {err}") };
    assert_eq!(url, &server.url);
    assert!(message.contains("Traceback") && message.contains("RuntimeError: deliberate test failure"), "{message}");
    assert!(err.to_string().contains("deliberate test failure"), "{err}");
    let err = policy.infer(&observation(8, true, "again")).expect_err("connection dropped");
    assert!(matches!(err, PolicyError::Disconnected { .. }), "{err}");

    // The server outlives one client's error: a new connection works.
    let mut policy = WebsocketPolicy::connect(&server.url, options()).expect("reconnect");
    let obs = observation(9, true, "new connection");
    assert_eq!(policy.infer(&obs).expect("infer").values(), &expected(&obs)[..]);

    // A reply later than the reply timeout is an error, and the connection is not reused.
    let impatient = ConnectOptions { reply_timeout: Some(Duration::from_millis(300)), ..options() };
    let mut policy = WebsocketPolicy::connect(&server.url, impatient).expect("connect");
    let err = policy.infer(&observation(10, false, "slow")).expect_err("timeout");
    assert!(matches!(&err, PolicyError::ReplyTimeout { url, .. } if *url == server.url), "{err}");
    let err = policy.infer(&observation(11, false, "fast")).expect_err("connection dropped");
    assert!(matches!(err, PolicyError::Disconnected { .. }), "{err}");
}

#[test]
fn replaces_a_connection_the_server_closed_while_idle() {
    let Some(python) = python() else { return };
    // Pings every 0.2 s, unanswered for 0.2 s close the connection: an idle client is dropped quickly.
    let server = start(&python, 0.0, 0.2);
    let mut policy = WebsocketPolicy::connect(&server.url, options()).expect("connect");
    let obs = observation(0, true, "first");
    assert_eq!(policy.infer(&obs).expect("infer").values(), &expected(&obs)[..]);
    std::thread::sleep(Duration::from_millis(1500));
    let obs = observation(1, true, "after a pause");
    assert_eq!(policy.infer(&obs).expect("infer after idling").values(), &expected(&obs)[..]);
    assert!(policy.reconnects() >= 1, "the server should have closed the idle connection");
}

/// The server's reply to the "history" prompt: `actions[t, j] = history[t % HISTORY, j % n]`.
fn echoed(history: &[Vec<f32>]) -> Vec<f32> {
    let n = history[0].len();
    (0..HORIZON).flat_map(|t| (0..DIM).map(move |j| history[t % HISTORY][j % n])).collect()
}

#[test]
fn the_history_reaches_the_server_and_its_absence_is_an_episode_start() {
    let Some(python) = python() else { return };
    let server = start(&python, 0.0, 20.0);
    let mut policy = WebsocketPolicy::connect(&server.url, options()).expect("connect");
    // The server checks the shape (16, 36), the dtype and that the newest row is the state, then echoes it.
    for steps in [0, 3, 15, 40] {
        let obs = observation_at(steps, steps, steps % 2 == 0, "history");
        assert_eq!(obs.state_history.len(), HISTORY);
        let chunk = policy.infer(&obs).unwrap_or_else(|e| panic!("infer after {steps} steps: {e}"));
        assert_eq!(chunk.values(), &echoed(&obs.state_history)[..], "after {steps} steps");
    }
    // A client that leaves the key out (as openpi's own clients do) is at the start of an episode: the
    // server fills the history with the state.
    let plain = ConnectOptions { keys: WireKeys { state_history: None, ..WireKeys::default() }, ..options() };
    let mut policy = WebsocketPolicy::connect(&server.url, plain).expect("connect");
    let obs = observation_at(1, 30, true, "history");
    let chunk = policy.infer(&obs).expect("infer without the key");
    assert_eq!(chunk.values(), &echoed(&vec![obs.state.clone(); HISTORY])[..]);
    assert_ne!(chunk.values(), &echoed(&obs.state_history)[..]);
    // A history whose newest row is not the state is refused by the server.
    let mut policy = WebsocketPolicy::connect(&server.url, options()).expect("connect");
    let mut bad = observation_at(2, 5, false, "history");
    bad.state_history[HISTORY - 1][0] += 1.0;
    let err = policy.infer(&bad).expect_err("newest row is not the state");
    assert!(matches!(&err, PolicyError::Server { message, .. } if message.contains("must equal observation/state")), "{err}");
}
