//! `serve` end to end: a small test policy (its actions a function of the observation) served on a free
//! port and queried by our own `WebsocketPolicy`, by raw websocket and HTTP clients, and by the real
//! `openpi_client` 0.1.2 (`scripts/policy/openpi_client_check.py`, with `$WBWAM_PYTHON`, default
//! `python3`; that test prints why it skips when `import openpi_client` fails).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::process::Command;
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use wbwam_policy::msgpack_numpy::{self, encode_ndarray, NdArray};
use wbwam_policy::rmpv::Value;
use wbwam_policy::wire::{decode_metadata, encode_observation};
use wbwam_policy::{
    serve, ActionChunk, ConnectOptions, Observation, Policy, PolicyError, PolicyMetadata, RgbImage, ServeOptions, Shutdown,
    StateHistory, WebsocketPolicy, WireKeys, HISTORY,
};

use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::{Message, WebSocket};

const HORIZON: usize = 8;
const DIM: usize = 5;

/// The test policy: `actions[t, j] = history[t % HISTORY][j % n] + t / 2 + sum(image bytes) + len(prompt)`,
/// in f32 in that order (all values dyadic and small, so every sum is exact). Prompts "fail" and "panic"
/// fail, "slow" sleeps 300 ms first.
struct Echo {
    metadata: PolicyMetadata,
    queries: u64,
}

impl Echo {
    fn new() -> Self {
        let mut fields = serde_json::Map::new();
        fields.insert("name".into(), "wbwam-echo".into());
        fields.insert("action_horizon".into(), HORIZON.into());
        fields.insert("action_dim".into(), DIM.into());
        fields.insert("scale".into(), serde_json::json!([0.5, -2.0]));
        Self { metadata: PolicyMetadata { fields }, queries: 0 }
    }
}

fn expected(obs: &Observation) -> Vec<f32> {
    let n = obs.state.len();
    let image = obs.image.as_ref().map_or(0u32, |im| im.data.iter().map(|&b| u32::from(b)).sum()) as f32;
    let prompt = obs.prompt.len() as f32;
    (0..HORIZON)
        .flat_map(|t| (0..DIM).map(move |j| (t, j)))
        .map(|(t, j)| obs.state_history[t % HISTORY][j % n] + t as f32 / 2.0 + image + prompt)
        .collect()
}

impl Policy for Echo {
    fn metadata(&self) -> &PolicyMetadata {
        &self.metadata
    }

    fn infer(&mut self, obs: &Observation) -> Result<ActionChunk, PolicyError> {
        self.queries += 1;
        match obs.prompt.as_str() {
            "fail" => return Err(PolicyError::Local { policy: "echo".into(), message: "deliberate test failure".into() }),
            "panic" => panic!("deliberate test panic"),
            "slow" => thread::sleep(Duration::from_millis(300)),
            _ => {}
        }
        obs.check_history()?;
        if obs.state.is_empty() {
            return Err(PolicyError::Local { policy: "echo".into(), message: "an empty state".into() });
        }
        ActionChunk::new(HORIZON, DIM, expected(obs))
    }

    fn last_timing(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        let mut parts = serde_json::Map::new();
        parts.insert("queries".into(), self.queries.into());
        parts.insert("steps_ms".into(), serde_json::json!([0.25, 0.5]));
        Some(parts)
    }
}

/// A server on a free port, shut down and joined when dropped.
struct Running {
    addr: SocketAddr,
    shutdown: Shutdown,
    thread: Option<JoinHandle<std::io::Result<()>>>,
}

impl Running {
    fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.shutdown.trigger();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn start(options: ServeOptions) -> Running {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr");
    let shutdown = Shutdown::new();
    let stop = shutdown.clone();
    // The policy is made on the serving thread: it need not be Send.
    let thread = thread::spawn(move || serve(listener, &mut Echo::new(), &options, &stop));
    Running { addr, shutdown, thread: Some(thread) }
}

fn options() -> ConnectOptions {
    ConnectOptions { connect_timeout: Duration::from_secs(20), retry_interval: Duration::from_millis(20), ..ConnectOptions::default() }
}

/// An observation `steps` control steps into an episode, its states dyadic: `(i - 1) / 4 + seed + t / 64`.
fn observation(seed: usize, steps: usize, image: bool, prompt: &str) -> Observation {
    let state = |t: usize| -> Vec<f32> { (0..3).map(|i| (i as f32 - 1.0) * 0.25 + seed as f32 + t as f32 / 64.0).collect() };
    let mut history = StateHistory::new(&state(0));
    (1..=steps).for_each(|t| history.push(&state(t)));
    let image = image.then(|| RgbImage::new(3, 2, (0..18).map(|i| (i * 7 + seed) as u8).collect()).expect("image"));
    Observation::from_history(image, &history, prompt)
}

/// A raw websocket client and the metadata message it read first.
fn raw_client(running: &Running) -> (WebSocket<TcpStream>, Vec<u8>) {
    let stream = TcpStream::connect(running.addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(20))).expect("timeout");
    let (mut socket, _) = tungstenite::client::client(running.url(), stream).expect("handshake");
    let Message::Binary(metadata) = socket.read().expect("metadata") else { panic!("the first message is not binary") };
    (socket, metadata.to_vec())
}

/// The text message, then the close frame's code, after a request the server refuses.
fn refused(socket: &mut WebSocket<TcpStream>) -> (String, Option<CloseCode>) {
    let text = match socket.read().expect("the error message") {
        Message::Text(text) => text.to_string(),
        other => panic!("expected a text message, got {other:?}"),
    };
    let code = loop {
        match socket.read() {
            Ok(Message::Close(frame)) => break frame.map(|f| f.code),
            Ok(_) => {}
            Err(e) => panic!("no close frame after the error: {e}"),
        }
    };
    (text, code)
}

/// One HTTP request over a raw TCP connection; the whole response.
fn http(addr: SocketAddr, request: &str) -> String {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    stream.write_all(request.as_bytes()).expect("send");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read until the server closes");
    response
}

/// After an error the server goes on: a new client gets exact answers.
fn still_serving(running: &Running) {
    let mut policy = WebsocketPolicy::connect(&running.url(), options()).expect("connect after the error");
    let obs = observation(9, 4, true, "still serving");
    assert_eq!(policy.infer(&obs).expect("infer").values(), &expected(&obs)[..]);
}

#[test]
fn our_client_gets_the_metadata_and_exact_actions_with_and_without_the_history() {
    let running = start(ServeOptions::default());
    let mut policy = WebsocketPolicy::connect(&running.url(), options()).expect("connect");
    let meta = policy.metadata();
    assert_eq!(meta.get("name"), Some(&serde_json::json!("wbwam-echo")));
    assert_eq!(meta.get("action_horizon"), Some(&serde_json::json!(HORIZON)));
    assert_eq!(meta.get("scale"), Some(&serde_json::json!([0.5, -2.0])));
    // Mid-episode histories (every row differs), with and without an image.
    for (steps, image) in [(0, true), (3, false), (15, true), (40, true)] {
        let obs = observation(steps, steps, image, "walk to the table");
        let chunk = policy.infer(&obs).unwrap_or_else(|e| panic!("after {steps} steps: {e}"));
        assert_eq!((chunk.horizon(), chunk.dim()), (HORIZON, DIM));
        assert_eq!(chunk.values(), &expected(&obs)[..], "after {steps} steps");
    }
    // Without the key the server sees an episode's first step: the state repeated.
    let plain = ConnectOptions { keys: WireKeys { state_history: None, ..WireKeys::default() }, ..options() };
    let mut policy = WebsocketPolicy::connect(&running.url(), plain).expect("connect");
    let obs = observation(1, 30, true, "wave");
    let first = Observation { state_history: vec![obs.state.clone(); HISTORY], ..obs.clone() };
    let chunk = policy.infer(&obs).expect("infer without the history");
    assert_eq!(chunk.values(), &expected(&first)[..]);
    assert_ne!(chunk.values(), &expected(&obs)[..]);
}

#[test]
fn replies_carry_policy_and_server_timing() {
    let running = start(ServeOptions::default());
    let (mut socket, metadata) = raw_client(&running);
    assert_eq!(decode_metadata(&metadata).expect("metadata").get("action_dim"), Some(&serde_json::json!(DIM)));
    for query in 1..=2u64 {
        let obs = observation(2, 5, true, "squat");
        socket.send(Message::Binary(encode_observation(&obs, &WireKeys::default()).expect("encode").into())).expect("send");
        let Message::Binary(reply) = socket.read().expect("reply") else { panic!("the reply is not binary") };
        let json = msgpack_numpy::to_json(&msgpack_numpy::unpack(&reply).expect("msgpack"), "reply").expect("json");
        assert_eq!(json["actions"]["dtype"], "<f4");
        assert_eq!(json["actions"]["shape"], serde_json::json!([HORIZON, DIM]));
        let policy = &json["policy_timing"];
        assert!(policy["infer_ms"].as_f64().is_some_and(|ms| ms >= 0.0), "{json}");
        // The policy's own parts follow the server's measurement.
        assert_eq!((&policy["queries"], &policy["steps_ms"]), (&serde_json::json!(query), &serde_json::json!([0.25, 0.5])));
        let server = &json["server_timing"];
        assert!(server["infer_ms"].as_f64().is_some_and(|ms| ms >= 0.0), "{json}");
        assert_eq!(server.get("prev_total_ms").is_some(), query > 1, "{json}");
        let chunk = wbwam_policy::wire::decode_actions(&reply, "actions").expect("actions");
        assert_eq!(chunk.values(), &expected(&obs)[..]);
    }
    socket.close(None).expect("close");
}

#[test]
fn healthz_answers_ok_on_the_same_port() {
    let running = start(ServeOptions::default());
    let response = http(running.addr, "GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n");
    assert!(response.starts_with("HTTP/1.1 200 OK\r\n"), "{response}");
    assert!(response.ends_with("\r\n\r\nOK\n"), "{response}");
    let response = http(running.addr, "HEAD /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n");
    assert!(response.starts_with("HTTP/1.1 200 OK\r\n") && response.ends_with("\r\n\r\n"), "{response}");
    // Plain HTTP elsewhere is told to upgrade; other methods are refused.
    let response = http(running.addr, "GET / HTTP/1.1\r\nHost: localhost\r\n\r\n");
    assert!(response.starts_with("HTTP/1.1 426 Upgrade Required\r\n"), "{response}");
    let response = http(running.addr, "POST /infer HTTP/1.1\r\nHost: localhost\r\nContent-Length: 0\r\n\r\n");
    assert!(response.starts_with("HTTP/1.1 405"), "{response}");
    // A request head that never ends is cut off at 16 KiB.
    let huge = format!("GET / HTTP/1.1\r\nX-Padding: {}\r\n", "a".repeat(40 << 10));
    assert!(http(running.addr, &huge).starts_with("HTTP/1.1 431"));
    still_serving(&running);
}

#[test]
fn malformed_messages_and_policy_errors_are_text_frames_and_the_server_goes_on() {
    let running = start(ServeOptions::default());
    let keys = WireKeys::default();

    // Not msgpack at all (0xc1 is never used).
    let (mut socket, _) = raw_client(&running);
    socket.send(Message::Binary(vec![0xc1, 0x00].into())).expect("send");
    let (text, code) = refused(&mut socket);
    assert!(text.contains("could not decode the observation") && text.contains("malformed msgpack"), "{text}");
    assert_eq!(code, Some(CloseCode::Error));
    still_serving(&running);

    // A history of the wrong shape.
    let (mut socket, _) = raw_client(&running);
    let request = msgpack_numpy::pack(&Value::Map(vec![
        (Value::from("observation/state"), encode_ndarray(NdArray::from_f32(vec![2], &[1.0, 2.0]).expect("f32"))),
        (Value::from("observation/state_history"), encode_ndarray(NdArray::from_f32(vec![8, 2], &[0.0; 16]).expect("f32"))),
        (Value::from("prompt"), Value::from("p")),
    ]));
    socket.send(Message::Binary(request.into())).expect("send");
    let (text, code) = refused(&mut socket);
    assert!(text.contains("state history is shape [8, 2], expected (16, 2)"), "{text}");
    assert_eq!(code, Some(CloseCode::Error));

    // A text message instead of a binary one.
    let (mut socket, _) = raw_client(&running);
    socket.send(Message::Text("{\"prompt\": \"hello\"}".into())).expect("send");
    let (text, _) = refused(&mut socket);
    assert!(text.contains("expected a binary msgpack message"), "{text}");

    // A missing key, through our client: a server error naming it; the connection is then dropped.
    let wrong = ConnectOptions { keys: WireKeys { state: "state".into(), ..keys.clone() }, ..options() };
    let mut policy = WebsocketPolicy::connect(&running.url(), wrong).expect("connect");
    let err = policy.infer(&observation(0, 0, false, "x")).expect_err("no observation/state");
    assert!(matches!(&err, PolicyError::Server { message, .. } if message.contains("missing key \"observation/state\"")), "{err}");
    assert!(matches!(policy.infer(&observation(0, 0, false, "x")), Err(PolicyError::Disconnected { .. })));

    // The policy's error and its panic reach the client as text.
    for (prompt, words) in [("fail", "the policy failed on this observation: policy echo: deliberate test failure"), ("panic", "the policy panicked on this observation: deliberate test panic")] {
        let mut policy = WebsocketPolicy::connect(&running.url(), options()).expect("connect");
        let err = policy.infer(&observation(0, 2, true, prompt)).expect_err(prompt);
        assert!(matches!(&err, PolicyError::Server { message, .. } if message.contains(words)), "{prompt}: {err}");
    }
    still_serving(&running);
}

#[test]
fn an_oversized_message_gets_an_error_not_an_allocation() {
    let running = start(ServeOptions { max_message_bytes: 1 << 20, ..ServeOptions::default() });

    // Our client sends a 3 MiB image; the server refuses it after reading the frame header.
    let mut policy = WebsocketPolicy::connect(&running.url(), options()).expect("connect");
    let mut big = observation(0, 1, false, "big");
    big.image = Some(RgbImage::new(1024, 1024, vec![7; 1024 * 1024 * 3]).expect("image"));
    let err = policy.infer(&big).expect_err("too large");
    assert!(
        matches!(&err, PolicyError::Server { message, .. } if message.contains("too large") && message.contains("1048576 bytes")),
        "{err}"
    );

    // A frame header that claims 2^40 bytes, its payload never sent: answered at once with text and 1009.
    let (mut socket, _) = raw_client(&running);
    let mut header = vec![0x82, 0x80 | 127];
    header.extend_from_slice(&(1u64 << 40).to_be_bytes());
    header.extend_from_slice(&[1, 2, 3, 4]);
    socket.get_mut().write_all(&header).expect("write the header");
    let started = Instant::now();
    let (text, code) = refused(&mut socket);
    assert!(text.contains("too large") && text.contains("1099511627776"), "{text}");
    assert_eq!(code, Some(CloseCode::Size));
    assert!(started.elapsed() < Duration::from_secs(5));
    still_serving(&running);
}

#[test]
fn connections_are_served_side_by_side_and_shutdown_ends_the_server() {
    let mut running = start(ServeOptions::default());
    let url = running.url();
    // A slow query on one connection does not stop another connection from connecting and queueing.
    let slow = thread::spawn(move || {
        let mut policy = WebsocketPolicy::connect(&url, options()).expect("connect");
        let obs = observation(3, 3, false, "slow");
        assert_eq!(policy.infer(&obs).expect("slow").values(), &expected(&obs)[..]);
    });
    // A short connect timeout: after the shutdown its reconnection attempt is refused.
    let quick = ConnectOptions { connect_timeout: Duration::from_millis(500), ..options() };
    let mut policy = WebsocketPolicy::connect(&running.url(), quick).expect("connect");
    for seed in 0..5 {
        let obs = observation(seed, seed, seed % 2 == 0, "fast");
        assert_eq!(policy.infer(&obs).expect("fast").values(), &expected(&obs)[..]);
    }
    slow.join().expect("slow client");

    // Shutdown with a connection open: serve returns, and the client's next query fails.
    let started = Instant::now();
    running.shutdown.trigger();
    let result = running.thread.take().expect("thread").join().expect("serve did not panic");
    assert!(result.is_ok(), "{result:?}");
    assert!(started.elapsed() < Duration::from_secs(5), "shutdown took {:?}", started.elapsed());
    assert!(policy.infer(&observation(0, 0, false, "after")).is_err());
}

#[test]
fn an_idle_connection_is_pinged_and_closed_and_our_client_reconnects() {
    // Pings every 0.2 s, unanswered for 0.2 s: our client, which reads only while querying, is dropped.
    let quick = Duration::from_millis(200);
    let running = start(ServeOptions { ping_interval: Some(quick), ping_timeout: quick, ..ServeOptions::default() });
    let mut policy = WebsocketPolicy::connect(&running.url(), options()).expect("connect");
    let obs = observation(0, 1, true, "first");
    assert_eq!(policy.infer(&obs).expect("infer").values(), &expected(&obs)[..]);
    thread::sleep(Duration::from_millis(1500));
    let obs = observation(1, 2, true, "after a pause");
    assert_eq!(policy.infer(&obs).expect("infer after idling").values(), &expected(&obs)[..]);
    assert!(policy.reconnects() >= 1, "the server should have closed the idle connection");
}

/// The interpreter, if it can import openpi_client; otherwise prints why the test skips.
fn python_with_openpi_client() -> Option<String> {
    let python = std::env::var("WBWAM_PYTHON").unwrap_or_else(|_| "python3".into());
    let check = Command::new(&python).args(["-c", "import openpi_client.websocket_client_policy, numpy"]).output();
    match check {
        Ok(out) if out.status.success() => Some(python),
        Ok(out) => {
            let why = String::from_utf8_lossy(&out.stderr);
            eprintln!(
                "skipping: {python} cannot import openpi_client ({}); `pip install --no-deps openpi-client==0.1.2 typing_extensions` and set WBWAM_PYTHON",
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

#[test]
fn openpi_client_queries_our_server() {
    let Some(python) = python_with_openpi_client() else { return };
    let running = start(ServeOptions::default());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/policy/openpi_client_check.py");
    let out = Command::new(&python)
        .arg(script)
        .args(["--host", "127.0.0.1", "--port", &running.addr.port().to_string()])
        .args(["--horizon", &HORIZON.to_string(), "--dim", &DIM.to_string()])
        .output()
        .expect("run openpi_client_check.py");
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "openpi_client_check.py failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("openpi_client_check: ok"), "{stdout}\n{stderr}");
    eprintln!("{}", stdout.trim());
    still_serving(&running);
}
