//! `serve`: any [`Policy`] behind openpi's websocket protocol, as openpi's `WebsocketPolicyServer`
//! (`openpi/serving/websocket_policy_server.py`) serves one, so that openpi_client's
//! `WebsocketClientPolicy` and our `WebsocketPolicy` can query it:
//!
//! - on connect the server sends the policy's metadata, a msgpack map;
//! - each binary request is an observation (`wire::decode_observation`: a request without the motion
//!   history is an episode's first step); the reply is a msgpack map holding the actions, float32
//!   (horizon, dim), `policy_timing` (`infer_ms`, then whatever [`Policy::last_timing`] reports) and
//!   `server_timing` (`infer_ms`, and `prev_total_ms` from the second request on), as openpi's policy and
//!   server add them;
//! - an error (a malformed or oversized message, a wrong shape, a policy error or panic) is sent as a text
//!   message, then the connection is closed (code 1011, or 1009 for an oversized message), as openpi
//!   sends its traceback and closes; the server goes on serving;
//! - an HTTP `GET /healthz` on the same port answers 200 `OK`, as openpi's `process_request` hook does: the
//!   HTTP head of every connection is read before the websocket handshake.
//!
//! Threads: one per connection (at most `max_connections`); the policy itself stays on the thread that
//! called [`serve`] (it need not be `Send`) and answers the connections' queries one at a time, in the
//! order they arrive. Each connection has at most one query in flight. A policy that panics is answered
//! like one that errs, and keeps serving (whatever state the panic left it in). The openpi protocol has
//! no reset message: the server never calls [`Policy::reset`].

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use std::thread;
use std::time::{Duration, Instant};

use rmpv::Value;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::frame::CloseFrame;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Bytes, Message, WebSocket};

use crate::msgpack_numpy::{self, NdArray};
use crate::wire::{decode_observation, WireKeys};
use crate::{ActionChunk, Observation, Policy};

/// How the server listens, what it accepts and how long it waits.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The key names of requests and replies.
    pub keys: WireKeys,
    /// The largest message (and frame) accepted, in bytes; a larger one is answered with an error before
    /// its payload is read or allocated. openpi sets no limit; a 224 x 224 image is 150 KB.
    pub max_message_bytes: usize,
    /// Connections open at once (health checks included); one more is closed at once.
    pub max_connections: usize,
    /// How long a new connection may take to send its HTTP request.
    pub handshake_timeout: Duration,
    /// Keepalive pings to an idle connection every this long (`None`: none), as websockets' default
    /// `ping_interval` of 20 s; any message from the client also counts as a sign of life.
    pub ping_interval: Option<Duration>,
    /// A ping unanswered this long closes the connection (websockets' `ping_timeout`, 20 s).
    pub ping_timeout: Duration,
    /// How long a write to a client may block before the connection is dropped.
    pub write_timeout: Duration,
    /// Prints one line per connection and per error to stderr.
    pub log: bool,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            keys: WireKeys::default(),
            max_message_bytes: 64 << 20,
            max_connections: 32,
            handshake_timeout: Duration::from_secs(10),
            ping_interval: Some(Duration::from_secs(20)),
            ping_timeout: Duration::from_secs(20),
            write_timeout: Duration::from_secs(60),
            log: false,
        }
    }
}

/// Stops a running [`serve`] from another thread: it returns after closing its connections (code 1001).
#[derive(Debug, Clone, Default)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// A handle that has not been triggered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the server to stop; it does within about [`POLL`], plus a query in flight and up to 2 s of
    /// waiting for each client's reply to the close frame.
    pub fn trigger(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether [`trigger`](Self::trigger) was called.
    pub fn is_triggered(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// How often idle threads (the acceptor, idle connections) look at the shutdown flag and the keepalive.
pub const POLL: Duration = Duration::from_millis(100);

/// The largest HTTP request head read before the handshake.
const MAX_HEAD: usize = 16 << 10;

/// The reason of the close frame after an error message, as openpi's ("Traceback included in previous
/// frame").
const ERROR_REASON: &str = "Internal server error. Error message included in previous frame.";

/// One query for the policy thread.
struct Job {
    obs: Observation,
    reply: mpsc::Sender<Answer>,
}

/// The policy thread's answer: the chunk and the policy's timing, or the error's text; the time in `infer`.
struct Answer {
    result: Result<(ActionChunk, Option<serde_json::Map<String, serde_json::Value>>), String>,
    infer_ms: f64,
}

/// What the connection threads share.
struct Context<'a> {
    options: &'a ServeOptions,
    shutdown: &'a Shutdown,
    metadata: Bytes,
    open: AtomicUsize,
}

impl Context<'_> {
    fn log(&self, line: std::fmt::Arguments<'_>) {
        if self.options.log {
            eprintln!("serve: {line}");
        }
    }
}

/// Serves `policy` on `listener` until `shutdown` is triggered (the CLI never triggers it). The policy's
/// `infer` runs on the calling thread; connections are handled on threads of their own (see the module
/// documentation). Errors only if the listener cannot be switched to non-blocking accepts; a failing
/// connection, message or policy never ends the server.
pub fn serve<P: Policy + ?Sized>(
    listener: TcpListener,
    policy: &mut P,
    options: &ServeOptions,
    shutdown: &Shutdown,
) -> io::Result<()> {
    // Non-blocking accepts, so that the acceptor sees the shutdown flag.
    listener.set_nonblocking(true)?;
    let metadata = msgpack_numpy::pack(&msgpack_numpy::from_json(&serde_json::Value::Object(policy.metadata().fields.clone())));
    let context = Context { options, shutdown, metadata: Bytes::from(metadata), open: AtomicUsize::new(0) };
    let (jobs, queue) = mpsc::channel::<Job>();
    thread::scope(|scope| {
        let context = &context;
        scope.spawn(move || accept_loop(scope, &listener, context, jobs));
        // The queue ends when the acceptor and every connection have dropped their senders.
        for job in queue {
            let start = Instant::now();
            let result = panic::catch_unwind(AssertUnwindSafe(|| {
                policy.infer(&job.obs).map(|chunk| (chunk, policy.last_timing()))
            }));
            let infer_ms = start.elapsed().as_secs_f64() * 1e3;
            let result = match result {
                Ok(Ok(ok)) => Ok(ok),
                Ok(Err(e)) => Err(format!("the policy failed on this observation: {e}")),
                Err(payload) => Err(format!("the policy panicked on this observation: {}", panic_message(&*payload))),
            };
            if let Err(e) = &result {
                context.log(format_args!("{e}"));
            }
            // A connection that went away meanwhile no longer listens.
            let _ = job.reply.send(Answer { result, infer_ms });
        }
    });
    Ok(())
}

/// Accepts connections until shutdown, each on a thread of its own.
fn accept_loop<'scope>(
    scope: &'scope thread::Scope<'scope, '_>,
    listener: &TcpListener,
    context: &'scope Context<'scope>,
    jobs: mpsc::Sender<Job>,
) {
    while !context.shutdown.is_triggered() {
        let (stream, peer) = match listener.accept() {
            Ok(accepted) => accepted,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                thread::sleep(POLL);
                continue;
            }
            Err(e) => {
                // Transient (a connection reset before it was accepted, no file descriptors left): wait.
                context.log(format_args!("accept failed: {e}"));
                thread::sleep(POLL);
                continue;
            }
        };
        if context.open.load(Ordering::SeqCst) >= context.options.max_connections {
            context.log(format_args!("{peer}: refused, {} connections are open", context.options.max_connections));
            continue;
        }
        context.open.fetch_add(1, Ordering::SeqCst);
        let jobs = jobs.clone();
        scope.spawn(move || {
            // A bug here must not take the server down with it (the scope would re-raise the panic).
            if let Err(payload) = panic::catch_unwind(AssertUnwindSafe(|| connection(stream, peer, context, &jobs))) {
                context.log(format_args!("{peer}: connection thread panicked: {}", panic_message(&*payload)));
            }
            context.open.fetch_sub(1, Ordering::SeqCst);
        });
    }
}

/// The text of a panic's payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// One connection: its HTTP request, then either the health check's answer or a websocket session.
fn connection(mut stream: TcpStream, peer: SocketAddr, context: &Context<'_>, jobs: &mpsc::Sender<Job>) {
    let options = context.options;
    // Accepted sockets of a non-blocking listener may inherit the flag on some systems.
    let setup = stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_nodelay(true))
        .and_then(|()| stream.set_read_timeout(Some(options.handshake_timeout)))
        .and_then(|()| stream.set_write_timeout(Some(options.write_timeout)));
    if let Err(e) = setup {
        context.log(format_args!("{peer}: socket setup failed: {e}"));
        return;
    }
    let head = match read_head(&mut stream) {
        Ok(head) => head,
        Err(e) => {
            context.log(format_args!("{peer}: no HTTP request: {e}"));
            if e.kind() == io::ErrorKind::InvalidData {
                http_respond(stream, "431 Request Header Fields Too Large", &format!("{e}\n"), "", true);
            }
            return;
        }
    };
    match route(&head) {
        Route::Health { head_only } => {
            http_respond(stream, "200 OK", "OK\n", "", !head_only);
            return;
        }
        Route::Refuse { status, body, extra } => {
            context.log(format_args!("{peer}: {status}"));
            http_respond(stream, status, &body, extra, true);
            return;
        }
        Route::Websocket => {}
    }
    let limit = Some(options.max_message_bytes);
    let config = WebSocketConfig::default().max_message_size(limit).max_frame_size(limit);
    let mut socket = match tungstenite::accept_with_config(Prefixed { head, read: 0, stream }, Some(config)) {
        Ok(socket) => socket,
        Err(e) => {
            context.log(format_args!("{peer}: websocket handshake failed: {e}"));
            return;
        }
    };
    context.log(format_args!("{peer}: connection opened"));
    let outcome = session(&mut socket, context, jobs);
    context.log(format_args!("{peer}: connection closed{}", outcome.map_or_else(|why| format!(" ({why})"), |()| String::new())));
}

/// Where an HTTP request goes.
enum Route {
    /// `GET /healthz` (or `HEAD`): 200 OK.
    Health { head_only: bool },
    /// Not a websocket upgrade: an HTTP error.
    Refuse { status: &'static str, body: String, extra: &'static str },
    /// A websocket upgrade, for tungstenite's handshake (which checks the rest).
    Websocket,
}

/// The route of a request head (the bytes up to and including the blank line, and possibly more).
fn route(head: &[u8]) -> Route {
    let text = String::from_utf8_lossy(head);
    let mut lines = text.split("\r\n");
    let request_line = lines.next().unwrap_or_default();
    let mut parts = request_line.split(' ');
    let (method, target) = (parts.next().unwrap_or_default(), parts.next().unwrap_or_default());
    let path = target.split('?').next().unwrap_or_default();
    if path == "/healthz" && (method == "GET" || method == "HEAD") {
        return Route::Health { head_only: method == "HEAD" };
    }
    let upgrade = lines.take_while(|line| !line.is_empty()).any(|line| {
        line.split_once(':').is_some_and(|(name, value)| {
            name.trim().eq_ignore_ascii_case("upgrade") && value.to_ascii_lowercase().contains("websocket")
        })
    });
    if method != "GET" {
        let body = format!("{method} is not served here: GET with a websocket upgrade, or GET /healthz.\n");
        Route::Refuse { status: "405 Method Not Allowed", body, extra: "Allow: GET\r\n" }
    } else if !upgrade {
        let body = "Failed to open a WebSocket connection: this port serves a policy over websockets \
                    (openpi's protocol); GET /healthz is the health check.\n";
        Route::Refuse { status: "426 Upgrade Required", body: body.into(), extra: "Upgrade: websocket\r\n" }
    } else {
        Route::Websocket
    }
}

/// Reads until the blank line that ends an HTTP request head (keeping whatever came after it);
/// `InvalidData` if the head exceeds [`MAX_HEAD`], `UnexpectedEof` if the client hangs up first.
fn read_head(stream: &mut TcpStream) -> io::Result<Vec<u8>> {
    let mut head = Vec::with_capacity(1024);
    let mut chunk = [0u8; 4096];
    loop {
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "the client hung up before its request ended"));
        }
        // The terminator may straddle two reads.
        let from = head.len().saturating_sub(3);
        head.extend_from_slice(&chunk[..n]);
        if head[from..].windows(4).any(|w| w == b"\r\n\r\n") {
            return Ok(head);
        }
        if head.len() > MAX_HEAD {
            return Err(io::Error::new(io::ErrorKind::InvalidData, format!("the request head exceeds {MAX_HEAD} bytes")));
        }
    }
}

/// Writes a plain-text HTTP response and closes the connection.
fn http_respond(mut stream: TcpStream, status: &str, body: &str, extra: &str, with_body: bool) {
    let mut response = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\n{extra}Connection: close\r\n\r\n",
        body.len()
    );
    if with_body {
        response.push_str(body);
    }
    if stream.write_all(response.as_bytes()).and_then(|()| stream.flush()).is_ok() {
        linger_close(&mut stream, Duration::from_secs(1), Duration::from_secs(2));
    }
}

/// Closes the sending side, then reads and discards what the client still sends until it hangs up, it
/// is silent for `idle`, or `total` has passed: closing with unread data would reset the connection,
/// and a reset can destroy the reply before the client has read it.
fn linger_close(stream: &mut TcpStream, idle: Duration, total: Duration) {
    let _ = stream.shutdown(std::net::Shutdown::Write);
    let _ = stream.set_read_timeout(Some(idle));
    let deadline = Instant::now() + total;
    let mut sink = vec![0u8; 64 << 10];
    while Instant::now() < deadline {
        match stream.read(&mut sink) {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
    }
}

/// The TCP stream with the bytes already read (the HTTP head) put back in front of it, for tungstenite.
struct Prefixed {
    head: Vec<u8>,
    read: usize,
    stream: TcpStream,
}

impl Read for Prefixed {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.read < self.head.len() {
            let n = buf.len().min(self.head.len() - self.read);
            buf[..n].copy_from_slice(&self.head[self.read..self.read + n]);
            self.read += n;
            if self.read == self.head.len() {
                self.head = Vec::new();
                self.read = 0;
            }
            return Ok(n);
        }
        self.stream.read(buf)
    }
}

impl Write for Prefixed {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.stream.write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.stream.flush()
    }
}

/// Keepalive pings of an idle connection.
struct Keepalive {
    interval: Option<Duration>,
    timeout: Duration,
    next_ping: Instant,
    /// When the unanswered ping was sent.
    awaiting: Option<Instant>,
    sent: u32,
}

impl Keepalive {
    fn new(options: &ServeOptions) -> Self {
        let interval = options.ping_interval;
        let next_ping = Instant::now() + interval.unwrap_or(Duration::MAX / 4);
        Self { interval, timeout: options.ping_timeout, next_ping, awaiting: None, sent: 0 }
    }

    /// The client was heard from (a message or a pong).
    fn heard(&mut self) {
        self.awaiting = None;
        if let Some(interval) = self.interval {
            self.next_ping = Instant::now() + interval;
        }
    }

    /// Sends a ping when due; errors once a ping has gone unanswered for the timeout.
    fn tick(&mut self, socket: &mut WebSocket<Prefixed>) -> Result<(), String> {
        match self.awaiting {
            Some(sent) if sent.elapsed() > self.timeout => Err("keepalive ping timeout".into()),
            Some(_) => Ok(()),
            None if self.interval.is_some() && Instant::now() >= self.next_ping => {
                self.sent = self.sent.wrapping_add(1);
                socket.send(Message::Ping(Bytes::from(self.sent.to_be_bytes().to_vec()))).map_err(|e| format!("ping failed: {e}"))?;
                self.awaiting = Some(Instant::now());
                Ok(())
            }
            None => Ok(()),
        }
    }
}

/// A websocket session: the metadata, then one reply per request until the client leaves, an error or
/// shutdown. `Err` says why the connection ended abnormally (for the log).
fn session(socket: &mut WebSocket<Prefixed>, context: &Context<'_>, jobs: &mpsc::Sender<Job>) -> Result<(), String> {
    let options = context.options;
    socket.send(Message::Binary(context.metadata.clone())).map_err(|e| format!("sending the metadata: {e}"))?;
    socket.get_ref().stream.set_read_timeout(Some(POLL)).map_err(|e| e.to_string())?;
    let mut keepalive = Keepalive::new(options);
    let mut prev_total_ms: Option<f64> = None;
    loop {
        if context.shutdown.is_triggered() {
            close(socket, CloseCode::Away, "the server is shutting down");
            return Ok(());
        }
        let bytes = match socket.read() {
            Ok(Message::Binary(bytes)) => bytes,
            Ok(Message::Text(_)) => {
                return Err(fail(socket, CloseCode::Error, "expected a binary msgpack message (the observation), got a text message".into()))
            }
            Ok(Message::Pong(_)) => {
                keepalive.heard();
                continue;
            }
            // Pings are answered by tungstenite; after a close frame its reply is queued, and the next
            // read sends it and reports the connection closed.
            Ok(Message::Ping(_) | Message::Frame(_) | Message::Close(_)) => continue,
            Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => return Ok(()),
            Err(tungstenite::Error::Io(e)) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                if let Err(why) = keepalive.tick(socket) {
                    close(socket, CloseCode::Error, &why);
                    return Err(why);
                }
                continue;
            }
            Err(tungstenite::Error::Capacity(e)) => {
                // The payload is still unread; tungstenite cannot read past it, so it is drained raw.
                let message = format!(
                    "the message is too large: {e} (the server's limit is {} bytes)",
                    options.max_message_bytes
                );
                let _ = socket.send(Message::Text(message.clone().into()));
                let _ = socket.close(Some(CloseFrame { code: CloseCode::Size, reason: "Message too big. Error message included in previous frame.".into() }));
                let _ = socket.flush();
                linger_close(&mut socket.get_mut().stream, Duration::from_secs(2), Duration::from_secs(30));
                return Err(message);
            }
            Err(tungstenite::Error::Protocol(e)) => {
                let message = format!("websocket protocol error: {e}");
                let _ = socket.send(Message::Text(message.clone().into()));
                let _ = socket.close(Some(CloseFrame { code: CloseCode::Protocol, reason: "Protocol error.".into() }));
                let _ = socket.flush();
                linger_close(&mut socket.get_mut().stream, Duration::from_secs(1), Duration::from_secs(5));
                return Err(message);
            }
            Err(e) => return Err(e.to_string()),
        };
        keepalive.heard();
        let start = Instant::now();
        let obs = match decode_observation(&bytes, &options.keys) {
            Ok(obs) => obs,
            Err(e) => return Err(fail(socket, CloseCode::Error, format!("could not decode the observation: {e}"))),
        };
        drop(bytes);
        let (reply, answer) = mpsc::channel();
        let queued = Instant::now();
        if jobs.send(Job { obs, reply }).is_err() {
            close(socket, CloseCode::Away, "the server is shutting down");
            return Ok(());
        }
        let Ok(answer) = answer.recv() else {
            close(socket, CloseCode::Away, "the server is shutting down");
            return Ok(());
        };
        let server_infer_ms = queued.elapsed().as_secs_f64() * 1e3;
        let (chunk, policy_timing) = match answer.result {
            Ok(ok) => ok,
            Err(message) => return Err(fail(socket, CloseCode::Error, message)),
        };
        let reply = encode_reply(&options.keys, &chunk, answer.infer_ms, policy_timing, server_infer_ms, prev_total_ms);
        socket.send(Message::Binary(reply.into())).map_err(|e| format!("sending the reply: {e}"))?;
        prev_total_ms = Some(start.elapsed().as_secs_f64() * 1e3);
        keepalive.heard();
    }
}

/// Sends `message` as a text message, closes with `code` and waits for the closing handshake; returns the
/// message (for the log).
fn fail(socket: &mut WebSocket<Prefixed>, code: CloseCode, message: String) -> String {
    let _ = socket.send(Message::Text(message.clone().into()));
    close(socket, code, ERROR_REASON);
    message
}

/// Starts the closing handshake and waits (up to 2 s) for the client's close frame or its hanging up.
fn close(socket: &mut WebSocket<Prefixed>, code: CloseCode, reason: &str) {
    if socket.close(Some(CloseFrame { code, reason: reason.to_string().into() })).is_err() {
        return;
    }
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        match socket.read() {
            Ok(_) => {}
            Err(tungstenite::Error::Io(e)) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {}
            Err(_) => return,
        }
    }
}

/// The reply message: the actions as float32 (horizon, dim) under `keys.actions`, `policy_timing`
/// (`infer_ms`, then the policy's own entries) and `server_timing` (`infer_ms`: from the query's queueing
/// to its answer; `prev_total_ms`: the previous query from its arrival to its reply's sending).
pub fn encode_reply(
    keys: &WireKeys,
    chunk: &ActionChunk,
    infer_ms: f64,
    policy_timing: Option<serde_json::Map<String, serde_json::Value>>,
    server_infer_ms: f64,
    prev_total_ms: Option<f64>,
) -> Vec<u8> {
    let actions = NdArray::from_f32(vec![chunk.horizon(), chunk.dim()], chunk.values())
        .expect("an action chunk's values are horizon * dim");
    let mut policy = vec![(Value::from("infer_ms"), Value::F64(infer_ms))];
    for (key, value) in policy_timing.unwrap_or_default() {
        if key != "infer_ms" {
            policy.push((Value::from(key), msgpack_numpy::from_json(&value)));
        }
    }
    let mut server = vec![(Value::from("infer_ms"), Value::F64(server_infer_ms))];
    if let Some(ms) = prev_total_ms {
        server.push((Value::from("prev_total_ms"), Value::F64(ms)));
    }
    msgpack_numpy::pack(&Value::Map(vec![
        (Value::from(keys.actions.as_str()), msgpack_numpy::encode_ndarray(actions)),
        (Value::from("policy_timing"), Value::Map(policy)),
        (Value::from("server_timing"), Value::Map(server)),
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_routed_by_path_method_and_upgrade() {
        let health = b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n";
        assert!(matches!(route(health), Route::Health { head_only: false }));
        assert!(matches!(route(b"HEAD /healthz?probe=1 HTTP/1.1\r\n\r\n"), Route::Health { head_only: true }));
        let upgrade = b"GET / HTTP/1.1\r\nHost: x\r\nconnection: Upgrade\r\nUPGRADE: WebSocket\r\n\r\n";
        assert!(matches!(route(upgrade), Route::Websocket));
        assert!(matches!(route(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"), Route::Refuse { status, .. } if status.starts_with("426")));
        assert!(matches!(route(b"POST / HTTP/1.1\r\n\r\n"), Route::Refuse { status, .. } if status.starts_with("405")));
        // A header after the blank line is body, not a header.
        assert!(matches!(route(b"GET / HTTP/1.1\r\n\r\nUpgrade: websocket\r\n"), Route::Refuse { .. }));
    }

    #[test]
    fn the_reply_holds_actions_and_both_timings() {
        let chunk = ActionChunk::new(2, 3, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).expect("chunk");
        let mut parts = serde_json::Map::new();
        parts.insert("steps_ms".into(), serde_json::json!([1.5, 2.5]));
        parts.insert("infer_ms".into(), serde_json::json!(-1.0));
        let bytes = encode_reply(&WireKeys::default(), &chunk, 7.0, Some(parts), 8.0, Some(9.0));
        assert_eq!(crate::wire::decode_actions(&bytes, "actions").expect("actions"), chunk);
        let json = msgpack_numpy::to_json(&msgpack_numpy::unpack(&bytes).expect("unpack"), "reply").expect("json");
        assert_eq!(json["policy_timing"], serde_json::json!({"infer_ms": 7.0, "steps_ms": [1.5, 2.5]}));
        assert_eq!(json["server_timing"], serde_json::json!({"infer_ms": 8.0, "prev_total_ms": 9.0}));
        assert_eq!(json["actions"]["dtype"], "<f4");
    }
}
