//! `WebsocketPolicy`: a policy served by an openpi-style policy server, spoken to as openpi_client's
//! `WebsocketClientPolicy` does: connect (retrying while the connection is refused, i.e. while the server
//! is still loading its model), read the metadata message, then one binary request and one binary reply
//! per query. A text reply is the server's traceback; the server closes the connection after it.

use std::io;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::thread;
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::handshake::client::Request;
use tungstenite::handshake::HandshakeError;
use tungstenite::http::header::AUTHORIZATION;
use tungstenite::http::{HeaderValue, Uri};
use tungstenite::protocol::frame::CloseFrame;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Bytes, Message, WebSocket};

use crate::wire::{decode_actions, decode_metadata, encode_observation, WireKeys};
use crate::{ActionChunk, Observation, Policy, PolicyError, PolicyMetadata};

/// How to connect to a policy server and how long to wait for it.
#[derive(Clone)]
pub struct ConnectOptions {
    /// The whole budget of `connect`: retrying a refused connection, the handshake and the metadata.
    /// openpi_client waits forever; an evaluator wants a bound and an error naming the URL.
    pub connect_timeout: Duration,
    /// The pause between connection attempts (openpi_client pauses 5 s; shorter connects sooner).
    pub retry_interval: Duration,
    /// How long one query may wait for its reply (`None`: forever). A JAX server's first query includes
    /// compilation, which can take a minute or more.
    pub reply_timeout: Option<Duration>,
    /// Sent as the header `Authorization: Api-Key <key>`, as openpi_client does.
    pub api_key: Option<String>,
    /// The key names the server expects.
    pub keys: WireKeys,
    /// The largest message (and frame) accepted from the server, bytes; a larger one is an error
    /// before its payload is allocated. openpi_client sets no limit; a reply is an action chunk of a
    /// few KB, so the server's default of 64 MiB leaves room for any metadata.
    pub max_message_bytes: usize,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(60),
            retry_interval: Duration::from_millis(500),
            reply_timeout: Some(Duration::from_secs(300)),
            api_key: None,
            keys: WireKeys::default(),
            max_message_bytes: 64 << 20,
        }
    }
}

impl std::fmt::Debug for ConnectOptions {
    // By hand, so that the API key does not end up in logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConnectOptions")
            .field("connect_timeout", &self.connect_timeout)
            .field("retry_interval", &self.retry_interval)
            .field("reply_timeout", &self.reply_timeout)
            .field("api_key", &self.api_key.as_ref().map(|_| "<redacted>"))
            .field("keys", &self.keys)
            .field("max_message_bytes", &self.max_message_bytes)
            .finish()
    }
}

/// A policy behind an openpi-style websocket policy server (`ws://host:port`).
pub struct WebsocketPolicy {
    url: String,
    options: ConnectOptions,
    metadata: PolicyMetadata,
    /// `None` once an error has left the connection unusable.
    socket: Option<WebSocket<TcpStream>>,
    reconnects: usize,
}

impl WebsocketPolicy {
    /// Connects to the server at `url` (`ws://host:port`), retrying while refused until
    /// `options.connect_timeout`, and reads its metadata.
    pub fn connect(url: &str, options: ConnectOptions) -> Result<Self, PolicyError> {
        let (socket, metadata) = open(url, &options)?;
        Ok(Self { url: url.into(), options, metadata, socket: Some(socket), reconnects: 0 })
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// How many times a connection the server had closed while idle was replaced by a new one.
    pub fn reconnects(&self) -> usize {
        self.reconnects
    }

    /// Before a request: handles what arrived while idle, without blocking. Pings are answered (tungstenite
    /// queues the pong and sends it with the next write). A connection the server closed meanwhile (a
    /// websockets server closes a client that leaves its pings unanswered, 20 s + 20 s by default, and this
    /// client reads only while a query is in flight) is replaced by a new one, whose metadata must match.
    fn revive_if_closed_while_idle(&mut self) -> Result<(), PolicyError> {
        let Some(socket) = self.socket.as_mut() else { return Ok(()) };
        match closed_while_idle(socket, &self.url) {
            Ok(false) => Ok(()),
            Ok(true) => {
                self.socket = None;
                let (socket, metadata) = open(&self.url, &self.options)?;
                if metadata != self.metadata {
                    return Err(PolicyError::MetadataChanged {
                        url: self.url.clone(),
                        before: serde_json::Value::Object(self.metadata.fields.clone()).to_string(),
                        after: serde_json::Value::Object(metadata.fields).to_string(),
                    });
                }
                self.socket = Some(socket);
                self.reconnects += 1;
                Ok(())
            }
            Err(e) => {
                self.socket = None;
                Err(e)
            }
        }
    }
}

impl Policy for WebsocketPolicy {
    fn metadata(&self) -> &PolicyMetadata {
        &self.metadata
    }

    fn infer(&mut self, obs: &Observation) -> Result<ActionChunk, PolicyError> {
        let request = encode_observation(obs, &self.options.keys)?;
        self.revive_if_closed_while_idle()?;
        let timeout = self.options.reply_timeout;
        let socket = self.socket.as_mut().ok_or_else(|| PolicyError::Disconnected { url: self.url.clone() })?;
        let reply = socket
            .send(Message::Binary(request.into()))
            .map_err(|e| transport_error(&self.url, e, timeout))
            .and_then(|()| receive(socket, &self.url, timeout));
        match reply {
            // A malformed reply is still one whole message: the connection stays in step and usable.
            Ok(bytes) => decode_actions(&bytes, &self.options.keys.actions),
            Err(e) => {
                // After a timeout a late reply could be taken for the next query's, and after the other
                // errors the server has gone: never reuse the socket.
                self.socket = None;
                Err(e)
            }
        }
    }
}

impl Drop for WebsocketPolicy {
    fn drop(&mut self) {
        if let Some(mut socket) = self.socket.take() {
            // A polite close frame; the server handles an abrupt close as well, so failures do not matter.
            let _ = socket.close(None);
            let _ = socket.flush();
        }
    }
}

/// Connects, handshakes and reads the metadata message, all within `options.connect_timeout`.
fn open(url: &str, options: &ConnectOptions) -> Result<(WebSocket<TcpStream>, PolicyMetadata), PolicyError> {
    let (request, host, port) = handshake_request(url, options)?;
    let deadline = Instant::now() + options.connect_timeout;
    let stream = connect_tcp(url, &host, port, deadline, options)?;
    let timed_out = |what: &str| PolicyError::ConnectTimeout {
        url: url.into(),
        timeout: options.connect_timeout,
        last_error: format!("connected, but {what} did not come in time"),
    };
    set_timeouts(&stream, url, Some(time_left(deadline)))?;
    // A message size limit where openpi has none (`max_size=None`): a server cannot make this process
    // allocate without bound. tungstenite does not offer permessage-deflate, matching their
    // `compression=None`.
    let limit = Some(options.max_message_bytes);
    let config = WebSocketConfig::default().max_message_size(limit).max_frame_size(limit);
    let (mut socket, _response) =
        tungstenite::client::client_with_config(request, stream, Some(config)).map_err(|e| match e {
            HandshakeError::Interrupted(_) => timed_out("the websocket handshake"),
            HandshakeError::Failure(source) => PolicyError::Handshake { url: url.into(), source: Box::new(source) },
        })?;
    let metadata = match receive(&mut socket, url, Some(options.connect_timeout)) {
        Ok(bytes) => decode_metadata(&bytes)?,
        Err(PolicyError::ReplyTimeout { .. }) => return Err(timed_out("the metadata message")),
        Err(e) => return Err(e),
    };
    set_timeouts(socket.get_ref(), url, options.reply_timeout)?;
    Ok((socket, metadata))
}

/// The handshake request for `url`, with the API key header, and the host and port to dial.
fn handshake_request(url: &str, options: &ConnectOptions) -> Result<(Request, String, u16), PolicyError> {
    let invalid = |reason: &str| PolicyError::InvalidUrl { url: url.into(), reason: reason.into() };
    let uri: Uri = url.parse().map_err(|e: tungstenite::http::uri::InvalidUri| invalid(&e.to_string()))?;
    match uri.scheme_str() {
        Some("ws") => {}
        Some("wss") => return Err(invalid("wss:// needs TLS, which this client is built without")),
        _ => return Err(invalid("the scheme must be ws://")),
    }
    // An IPv6 literal comes bracketed ("[::1]"); the resolver wants it bare.
    let host = uri.host().ok_or_else(|| invalid("no host"))?.trim_start_matches('[').trim_end_matches(']').to_string();
    let port = uri.port_u16().unwrap_or(80);
    let mut request = uri.into_client_request().map_err(|e| invalid(&e.to_string()))?;
    if let Some(key) = &options.api_key {
        let value = HeaderValue::from_str(&format!("Api-Key {key}"))
            .map_err(|_| invalid("the API key is not a valid HTTP header value"))?;
        request.headers_mut().insert(AUTHORIZATION, value);
    }
    Ok((request, host, port))
}

/// What is left until `deadline`, at least 1 ms (a zero socket timeout is refused by the OS API).
fn time_left(deadline: Instant) -> Duration {
    deadline.saturating_duration_since(Instant::now()).max(Duration::from_millis(1))
}

/// A TCP connection to `host:port`, retrying refused (and timed-out) attempts every
/// `options.retry_interval` until `deadline`, as openpi_client retries `ConnectionRefusedError`.
fn connect_tcp(
    url: &str,
    host: &str,
    port: u16,
    deadline: Instant,
    options: &ConnectOptions,
) -> Result<TcpStream, PolicyError> {
    let failed = |source: io::Error| PolicyError::Connect { url: url.into(), source };
    let addrs: Vec<SocketAddr> = (host, port).to_socket_addrs().map_err(failed)?.collect();
    if addrs.is_empty() {
        return Err(failed(io::Error::new(io::ErrorKind::NotFound, format!("{host} has no address"))));
    }
    let mut last_error = String::from("no attempt finished");
    loop {
        for addr in &addrs {
            if Instant::now() >= deadline {
                break;
            }
            match TcpStream::connect_timeout(addr, time_left(deadline)) {
                Ok(stream) => return Ok(stream),
                Err(e) if matches!(e.kind(), io::ErrorKind::ConnectionRefused | io::ErrorKind::TimedOut) => {
                    last_error = format!("{addr}: {e}");
                }
                Err(e) => return Err(failed(e)),
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(PolicyError::ConnectTimeout { url: url.into(), timeout: options.connect_timeout, last_error });
        }
        thread::sleep(options.retry_interval.min(left));
    }
}

/// Sets the read and write timeouts of the socket.
fn set_timeouts(stream: &TcpStream, url: &str, timeout: Option<Duration>) -> Result<(), PolicyError> {
    stream
        .set_read_timeout(timeout)
        .and_then(|()| stream.set_write_timeout(timeout))
        .map_err(|e| PolicyError::Transport { url: url.into(), source: Box::new(tungstenite::Error::Io(e)) })
}

/// The next binary message; a text message is the server's error, a close frame or a dead socket an error.
fn receive(socket: &mut WebSocket<TcpStream>, url: &str, timeout: Option<Duration>) -> Result<Bytes, PolicyError> {
    loop {
        match socket.read() {
            Ok(Message::Binary(bytes)) => return Ok(bytes),
            Ok(Message::Text(text)) => return Err(PolicyError::Server { url: url.into(), message: text.to_string() }),
            Ok(Message::Close(frame)) => {
                return Err(PolicyError::Closed { url: url.into(), reason: close_reason(frame) })
            }
            // Control frames: tungstenite answers pings by itself.
            Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => {}
            Err(e) => return Err(transport_error(url, e, timeout)),
        }
    }
}

/// Whether the server closed the connection while it was idle, reading without blocking whatever arrived.
fn closed_while_idle(socket: &mut WebSocket<TcpStream>, url: &str) -> Result<bool, PolicyError> {
    let set_nonblocking = |socket: &WebSocket<TcpStream>, on: bool| {
        socket
            .get_ref()
            .set_nonblocking(on)
            .map_err(|e| PolicyError::Transport { url: url.into(), source: Box::new(tungstenite::Error::Io(e)) })
    };
    set_nonblocking(socket, true)?;
    let outcome = loop {
        match socket.read() {
            Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => {}
            Err(tungstenite::Error::Io(e)) if e.kind() == io::ErrorKind::WouldBlock => break Ok(false),
            Ok(Message::Close(_))
            | Err(
                tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed | tungstenite::Error::Io(_),
            ) => break Ok(true),
            Ok(Message::Text(text)) => break Err(PolicyError::Server { url: url.into(), message: text.to_string() }),
            Ok(Message::Binary(bytes)) => {
                break Err(PolicyError::Protocol {
                    url: url.into(),
                    detail: format!("a binary message of {} bytes arrived with no request in flight", bytes.len()),
                })
            }
            Err(e) => break Err(PolicyError::Transport { url: url.into(), source: Box::new(e) }),
        }
    };
    set_nonblocking(socket, false)?;
    outcome
}

/// The error for a failed read or write: a timeout, a closed connection or another transport failure.
fn transport_error(url: &str, error: tungstenite::Error, timeout: Option<Duration>) -> PolicyError {
    match error {
        tungstenite::Error::Io(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
            PolicyError::ReplyTimeout { url: url.into(), timeout: timeout.unwrap_or(Duration::MAX) }
        }
        tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed => {
            PolicyError::Closed { url: url.into(), reason: "the connection is closed".into() }
        }
        tungstenite::Error::Capacity(e) => PolicyError::Protocol {
            url: url.into(),
            detail: format!("the server's message is too large: {e} (raise `max_message_bytes` if it is genuine)"),
        },
        e => PolicyError::Transport { url: url.into(), source: Box::new(e) },
    }
}

/// The close code and reason, in words.
fn close_reason(frame: Option<CloseFrame>) -> String {
    match frame {
        Some(frame) if frame.reason.is_empty() => format!("close code {}", u16::from(frame.code)),
        Some(frame) => format!("close code {}: {}", u16::from(frame.code), frame.reason),
        None => "no close code".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_other_than_ws_are_refused() {
        for url in ["wss://localhost:8000", "http://localhost:8000", "localhost:8000", "ws://", "not a url"] {
            let err = WebsocketPolicy::connect(url, ConnectOptions::default()).err().expect("refused");
            assert!(matches!(&err, PolicyError::InvalidUrl { url: u, .. } if u == url), "{url}: {err}");
        }
    }

    #[test]
    fn api_key_travels_as_openpi_header_and_stays_out_of_debug() {
        let options = ConnectOptions { api_key: Some("s3cret".into()), ..ConnectOptions::default() };
        let (request, host, port) = handshake_request("ws://[::1]:8123", &options).expect("request");
        assert_eq!((host.as_str(), port), ("::1", 8123));
        assert_eq!(request.headers().get(AUTHORIZATION).and_then(|v| v.to_str().ok()), Some("Api-Key s3cret"));
        assert!(!format!("{options:?}").contains("s3cret"));
        let (_, _, port) = handshake_request("ws://localhost", &ConnectOptions::default()).expect("request");
        assert_eq!(port, 80);
    }

    #[test]
    fn connect_times_out_naming_the_url() {
        // A port that was free a moment ago: every attempt is refused, so connect retries until the deadline.
        let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("free port").port();
        let url = format!("ws://127.0.0.1:{port}");
        let options = ConnectOptions {
            connect_timeout: Duration::from_millis(600),
            retry_interval: Duration::from_millis(100),
            ..ConnectOptions::default()
        };
        let start = Instant::now();
        let err = WebsocketPolicy::connect(&url, options).err().expect("nobody listens");
        let waited = start.elapsed();
        assert!(matches!(&err, PolicyError::ConnectTimeout { url: u, .. } if *u == url), "{err}");
        assert!(err.to_string().contains(&url), "{err}");
        assert!(waited >= Duration::from_millis(550) && waited < Duration::from_secs(5), "waited {waited:?}");
    }

    /// Issue 20: a server's oversized message is an error naming the limit, not an allocation of its
    /// claimed size; the client stays usable as a value (the error is returned, nothing panics).
    #[test]
    fn an_oversized_server_message_is_an_error_naming_the_limit() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let url = format!("ws://{}", listener.local_addr().expect("addr"));
        let server = thread::spawn(move || {
            let (conn, _) = listener.accept().expect("accept");
            let mut socket = tungstenite::accept(conn).expect("handshake");
            // 2 MiB of "metadata": past the client's 1 MiB limit.
            let _ = socket.send(Message::Binary(vec![0u8; 2 << 20].into()));
            let _ = socket.flush();
        });
        let options = ConnectOptions { max_message_bytes: 1 << 20, ..ConnectOptions::default() };
        let err = WebsocketPolicy::connect(&url, options).err().expect("refused");
        assert!(matches!(&err, PolicyError::Protocol { url: u, .. } if *u == url), "{err}");
        assert!(err.to_string().contains("too large") && err.to_string().contains("max_message_bytes"), "{err}");
        server.join().expect("server thread");
    }

    #[test]
    fn a_plain_tcp_server_fails_the_handshake() {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let url = format!("ws://{}", listener.local_addr().expect("addr"));
        let server = thread::spawn(move || {
            let (mut conn, _) = listener.accept().expect("accept");
            let mut buf = [0u8; 1024];
            let _ = conn.read(&mut buf);
            let _ = conn.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n");
        });
        let err = WebsocketPolicy::connect(&url, ConnectOptions::default()).err().expect("not a websocket server");
        assert!(matches!(&err, PolicyError::Handshake { url: u, .. } if *u == url), "{err}");
        server.join().expect("server thread");
    }
}
