//! The live view: a Foxglove WebSocket server (subprotocol `foxglove.websocket.v1`:
//! `serverInfo`, `advertise`, `subscribe`/`unsubscribe`, binary message data, opcode 1) that
//! publishes the channels of `run.mcap` — the same topics, schemas and bytes — as the
//! recorder writes them, so Foxglove shows the camera, the floor mask, the sonar ring, the
//! pose and the commands while the robot drives (`run --live 127.0.0.1:8765`).
//!
//! Written on `tungstenite` (sync) rather than the official `foxglove` SDK's server: the
//! SDK's server accepts any client that speaks the subprotocol (no hook to check a secret
//! at the handshake) and brings tokio with ~50 more crates; tungstenite adds ~12 small ones.
//!
//! **Never in the safety path.** The server is fed by the recorder's [`MessageTee`] on the
//! recording thread; the control and robot threads never see it. The tee hands each
//! message to every subscribed client's bounded queue with `try_send`: a full queue drops
//! the message and counts it (`messages_dropped`), so a viewer that stops reading costs the
//! recorder one failed `try_send`, never a wait. Each client has its own thread that owns its
//! socket; a write that cannot go out within [`WRITE_TIMEOUT`] stays buffered (one frame)
//! while the queue fills and drops. The kernel send buffer is set to
//! [`SEND_BUFFER_BYTES`] so that a stalled viewer holds at most a few frames, not seconds.
//!
//! **Secret.** The server binds loopback unless told otherwise
//! ([`LiveOptions::allow_remote`]) and refuses the WebSocket handshake (HTTP 401) of a
//! client whose URL does not carry the token: `ws://127.0.0.1:8765/?token=SECRET`. No token,
//! no data — not even the channel list.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context;
use base64::Engine;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use serde::Serialize;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::{Message, WebSocket};

use super::recorder::{ChannelInfo, MessageTee};
pub use super::report::LiveStats;
use crate::secret::{check_token, query_value, same_secret};

/// The WebSocket subprotocol of the Foxglove WebSocket protocol v1.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The environment variable that may hold the token (else `--live-token-file`, else a
/// random one printed at start).
pub const TOKEN_ENV: &str = "OMNIPILOT_LIVE_TOKEN";
/// Clients served at once; more are refused at the handshake (HTTP 503).
pub const MAX_CLIENTS: usize = 4;
/// Messages queued for one client: ≈ 1 s of a run with the camera (≈ 80 messages a second).
pub const QUEUE_MESSAGES: usize = 64;
/// How long one client's thread waits on a socket write before it goes back to reading.
pub const WRITE_TIMEOUT: Duration = Duration::from_millis(50);
/// Kernel send buffer of a client's socket (Linux doubles it): 64 KiB ≈ 1.5 camera frames.
pub const SEND_BUFFER_BYTES: i32 = 64 * 1024;
/// How long a client thread waits for the next incoming message (its loop period).
const READ_POLL: Duration = Duration::from_millis(10);

/// Where and how the server listens.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    pub addr: SocketAddr,
    /// Whether `addr` may be other than loopback.
    pub allow_remote: bool,
    pub token: String,
    pub queue_messages: usize,
}

#[derive(Default)]
struct Counters {
    connected: AtomicU64,
    refused: AtomicU64,
    sent: AtomicU64,
    dropped: AtomicU64,
}

/// One message on its way to a client.
struct Outgoing {
    channel_id: u16,
    log_time_ns: u64,
    data: Arc<[u8]>,
}

/// A connected client as the tee sees it.
struct ClientSlot {
    id: u64,
    /// Bit `c` set: channel `c` is subscribed (channel ids below 64).
    subscribed: Arc<AtomicU64>,
    queue: Sender<Outgoing>,
}

struct Shared {
    /// Every channel so far, in order; only appended to.
    channels: Mutex<Vec<ChannelInfo>>,
    clients: Mutex<Vec<ClientSlot>>,
    counters: Counters,
    token: String,
    queue_messages: usize,
    stop: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The running server: the accepting thread and, through it, the client threads.
pub struct LiveServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    accept: Option<JoinHandle<()>>,
}

/// The recorder's end: hands each written message to the subscribed clients' queues.
pub struct LiveTee {
    shared: Arc<Shared>,
}

impl MessageTee for LiveTee {
    fn channel(&mut self, channel: &ChannelInfo) {
        lock(&self.shared.channels).push(channel.clone());
    }

    fn message(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]) {
        let Some(bit) = 1u64.checked_shl(u32::from(channel_id)) else {
            return;
        };
        let clients = lock(&self.shared.clients);
        let mut payload: Option<Arc<[u8]>> = None;
        for c in clients.iter() {
            if c.subscribed.load(Ordering::Relaxed) & bit == 0 {
                continue;
            }
            let data = payload.get_or_insert_with(|| data.into()).clone();
            let out = Outgoing {
                channel_id,
                log_time_ns,
                data,
            };
            if let Err(TrySendError::Full(_)) = c.queue.try_send(out) {
                self.shared.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl LiveServer {
    /// Binds `opts.addr` and starts accepting. A non-loopback address without
    /// `allow_remote`, an empty or short token, or an address in use is an error.
    pub fn start(opts: &LiveOptions) -> anyhow::Result<Self> {
        anyhow::ensure!(
            opts.addr.ip().is_loopback() || opts.allow_remote,
            "the live view would listen on {}, which is not loopback: pass --live-allow-remote \
             to serve other machines",
            opts.addr
        );
        check_token(&opts.token, "the options")?;
        let listener = TcpListener::bind(opts.addr)
            .with_context(|| format!("binding the live view to {}", opts.addr))?;
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let shared = Arc::new(Shared {
            channels: Mutex::new(Vec::new()),
            clients: Mutex::new(Vec::new()),
            counters: Counters::default(),
            token: opts.token.clone(),
            queue_messages: opts.queue_messages.max(1),
            stop: AtomicBool::new(false),
        });
        let accept = {
            let shared = shared.clone();
            crate::threads::spawn_named("live-accept", move || accept_loop(listener, shared))
                .context("starting the live view")?
        };
        Ok(Self {
            shared,
            addr,
            accept: Some(accept),
        })
    }

    /// The address bound (the port chosen, for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The recorder's end of the server.
    pub fn tee(&self) -> LiveTee {
        LiveTee {
            shared: self.shared.clone(),
        }
    }

    pub fn stats(&self) -> LiveStats {
        let c = &self.shared.counters;
        LiveStats {
            address: self.addr.to_string(),
            clients_connected: c.connected.load(Ordering::Relaxed),
            clients_refused: c.refused.load(Ordering::Relaxed),
            messages_sent: c.sent.load(Ordering::Relaxed),
            messages_dropped: c.dropped.load(Ordering::Relaxed),
        }
    }

    /// Closes every connection and stops the threads (within ≈ 100 ms, or the 2 s handshake
    /// timeout of a client still connecting); the final counts.
    pub fn stop(mut self) -> LiveStats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    let mut clients: Vec<JoinHandle<()>> = Vec::new();
    let mut next_id = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                clients.retain(|c| !c.is_finished());
                // Threads still in a handshake count too: no thread per connection flood.
                if clients.len() >= 2 * MAX_CLIENTS {
                    shared.counters.refused.fetch_add(1, Ordering::Relaxed);
                    drop(stream);
                    continue;
                }
                next_id += 1;
                let (id, shared) = (next_id, shared.clone());
                let spawned = crate::threads::spawn_named("live-client", move || {
                    serve_client(stream, peer, id, &shared)
                });
                match spawned {
                    Ok(h) => clients.push(h),
                    Err(e) => tracing::warn!("live view: no thread for {peer}: {e}"),
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("live view: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    for c in clients {
        let _ = c.join();
    }
}

/// Sets the socket's kernel send buffer (`SO_SNDBUF`).
fn set_send_buffer(stream: &TcpStream, bytes: i32) {
    use std::os::fd::AsRawFd;
    // SAFETY: the fd is an open socket owned by `stream` for the duration of the call, and
    // the option value is a live `c_int` whose size is the length passed.
    let rc = unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        tracing::debug!(
            "live view: SO_SNDBUF not set: {}",
            std::io::Error::last_os_error()
        );
    }
}

fn refuse(status: u16, why: &str) -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(why.to_string()));
    *r.status_mut() = tungstenite::http::StatusCode::from_u16(status)
        .unwrap_or(tungstenite::http::StatusCode::BAD_REQUEST);
    r
}

/// The handshake's check: the Foxglove subprotocol, the token, room for one more client.
fn check_request(req: &Request, shared: &Shared) -> Result<(), ErrorResponse> {
    let offered = req
        .headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .filter_map(|h| h.to_str().ok())
        .flat_map(|h| h.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        return Err(refuse(
            400,
            "this server speaks the foxglove.websocket.v1 subprotocol",
        ));
    }
    let token = req.uri().query().and_then(|q| query_value(q, "token"));
    if !token.is_some_and(|t| same_secret(t, &shared.token)) {
        return Err(refuse(
            401,
            "the live view needs its token: ws://HOST:PORT/?token=SECRET",
        ));
    }
    if lock(&shared.clients).len() >= MAX_CLIENTS {
        return Err(refuse(503, "too many live-view clients"));
    }
    Ok(())
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct AdvertisedChannel<'a> {
    id: u16,
    topic: &'a str,
    encoding: &'a str,
    schema_name: &'a str,
    schema: String,
    schema_encoding: &'a str,
}

fn advertise(channels: &[ChannelInfo]) -> String {
    let list: Vec<AdvertisedChannel> = channels
        .iter()
        .map(|c| AdvertisedChannel {
            id: c.id,
            topic: &c.topic,
            encoding: c.message_encoding,
            schema_name: &c.schema_name,
            schema: if c.schema_encoding == "protobuf" {
                base64::engine::general_purpose::STANDARD.encode(&c.schema_data)
            } else {
                String::from_utf8_lossy(&c.schema_data).into_owned()
            },
            schema_encoding: c.schema_encoding,
        })
        .collect();
    serde_json::json!({"op": "advertise", "channels": list}).to_string()
}

/// The client's requests this server acts on.
#[derive(serde::Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ClientOp {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    #[serde(rename_all = "camelCase")]
    Unsubscribe {
        subscription_ids: Vec<u32>,
    },
}

#[derive(serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct Subscription {
    id: u32,
    channel_id: u16,
}

fn is_timeout(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io)
        if matches!(io.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut))
}

/// One client: handshake, serverInfo and advertise, then subscriptions and data until it
/// closes or the server stops.
fn serve_client(stream: TcpStream, peer: SocketAddr, id: u64, shared: &Shared) {
    let counters = &shared.counters;
    // The accepted socket may inherit the listener's non-blocking mode.
    let setup = stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_read_timeout(Some(Duration::from_secs(2))))
        .and_then(|()| stream.set_write_timeout(Some(Duration::from_secs(2))))
        .and_then(|()| stream.set_nodelay(true));
    if let Err(e) = setup {
        tracing::debug!("live view: {peer}: {e}");
        return;
    }
    set_send_buffer(&stream, SEND_BUFFER_BYTES);
    let accepted = tungstenite::accept_hdr(stream, |req: &Request, mut resp: Response| {
        check_request(req, shared)?;
        resp.headers_mut().insert(
            "sec-websocket-protocol",
            tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
        );
        Ok(resp)
    });
    let mut ws = match accepted {
        Ok(ws) => ws,
        Err(e) => {
            counters.refused.fetch_add(1, Ordering::Relaxed);
            tracing::info!("live view: refused {peer}: {e}");
            return;
        }
    };
    counters.connected.fetch_add(1, Ordering::Relaxed);
    tracing::info!("live view: {peer} connected");
    let timeouts = ws
        .get_ref()
        .set_read_timeout(Some(READ_POLL))
        .and_then(|()| ws.get_ref().set_write_timeout(Some(WRITE_TIMEOUT)));
    if timeouts.is_err() {
        return;
    }
    let info = serde_json::json!({
        "op": "serverInfo",
        "name": concat!("omnipilot ", env!("CARGO_PKG_VERSION")),
        "capabilities": [],
        "metadata": {},
        "sessionId": id.to_string(),
    });
    if ws.send(Message::text(info.to_string())).is_err() {
        return;
    }
    let (tx, rx) = crossbeam_channel::bounded(shared.queue_messages);
    let subscribed = Arc::new(AtomicU64::new(0));
    lock(&shared.clients).push(ClientSlot {
        id,
        subscribed: subscribed.clone(),
        queue: tx,
    });
    let why = client_loop(&mut ws, &rx, &subscribed, shared);
    lock(&shared.clients).retain(|c| c.id != id);
    let _ = ws.close(None);
    let _ = ws.flush();
    tracing::info!("live view: {peer} left ({why})");
}

/// Serves a connected client; returns why it ended.
fn client_loop(
    ws: &mut WebSocket<TcpStream>,
    rx: &Receiver<Outgoing>,
    subscribed: &AtomicU64,
    shared: &Shared,
) -> String {
    // subscription id of each channel id (index), if subscribed.
    let mut subscription: Vec<Option<u32>> = vec![None; 64];
    let mut advertised = 0usize;
    // A frame that did not fit the socket yet: nothing more is taken from the queue until
    // it went out, so the queue fills and the tee drops.
    let mut blocked = false;
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return "the run ended".into();
        }
        let new_channels: Vec<ChannelInfo> = lock(&shared.channels)[advertised..].to_vec();
        if !new_channels.is_empty() {
            advertised += new_channels.len();
            if let Err(e) = ws.send(Message::text(advertise(&new_channels))) {
                if !is_timeout(&e) {
                    return format!("advertise: {e}");
                }
                blocked = true;
            }
        }
        match ws.read() {
            Ok(Message::Text(text)) => match serde_json::from_str::<ClientOp>(text.as_str()) {
                Ok(ClientOp::Subscribe { subscriptions }) => {
                    for s in subscriptions {
                        if let Some(slot) = subscription.get_mut(usize::from(s.channel_id)) {
                            *slot = Some(s.id);
                            subscribed.fetch_or(1 << s.channel_id, Ordering::Relaxed);
                        }
                    }
                }
                Ok(ClientOp::Unsubscribe { subscription_ids }) => {
                    for (channel, slot) in subscription.iter_mut().enumerate() {
                        if slot.is_some_and(|s| subscription_ids.contains(&s)) {
                            *slot = None;
                            subscribed.fetch_and(!(1 << channel), Ordering::Relaxed);
                        }
                    }
                }
                // Other operations (parameters, services, client publishing) are not
                // offered in serverInfo; a client that sends them anyway is ignored.
                Err(_) => {}
            },
            Ok(Message::Close(_)) => return "closed by the client".into(),
            Ok(_) => {}
            Err(e) if is_timeout(&e) => {}
            Err(e) => return format!("read: {e}"),
        }
        if blocked {
            match ws.flush() {
                Ok(()) => blocked = false,
                Err(e) if is_timeout(&e) => continue,
                Err(e) => return format!("write: {e}"),
            }
        }
        while let Ok(m) = rx.try_recv() {
            let Some(sub) = subscription
                .get(usize::from(m.channel_id))
                .copied()
                .flatten()
            else {
                continue;
            };
            let mut frame = Vec::with_capacity(13 + m.data.len());
            frame.push(1);
            frame.extend_from_slice(&sub.to_le_bytes());
            frame.extend_from_slice(&m.log_time_ns.to_le_bytes());
            frame.extend_from_slice(&m.data);
            match ws.send(Message::binary(frame)) {
                Ok(()) => {
                    shared.counters.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) if is_timeout(&e) => {
                    // Buffered in the WebSocket; it goes out with a later flush.
                    shared.counters.sent.fetch_add(1, Ordering::Relaxed);
                    blocked = true;
                    break;
                }
                Err(e) => return format!("write: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::secret::random_token;

    fn channel(id: u16, topic: &str) -> ChannelInfo {
        ChannelInfo {
            id,
            topic: topic.into(),
            message_encoding: "json",
            schema_name: "T".into(),
            schema_encoding: "jsonschema",
            schema_data: b"{}".to_vec().into(),
        }
    }

    /// The next binary message within the socket's read timeout: (subscription id, time,
    /// payload); `None` when nothing came.
    fn next_data(ws: &mut WebSocket<TcpStream>) -> Option<(u32, u64, Vec<u8>)> {
        loop {
            match ws.read() {
                Ok(Message::Binary(b)) => {
                    assert_eq!(b[0], 1);
                    return Some((
                        u32::from_le_bytes(b[1..5].try_into().unwrap()),
                        u64::from_le_bytes(b[5..13].try_into().unwrap()),
                        b[13..].to_vec(),
                    ));
                }
                Ok(_) => {}
                Err(e) if is_timeout(&e) => return None,
                Err(e) => panic!("{e}"),
            }
        }
    }

    #[test]
    fn a_client_gets_what_it_subscribed_to_until_it_unsubscribes() {
        use tungstenite::client::IntoClientRequest;
        let token = random_token();
        let server = LiveServer::start(&LiveOptions {
            addr: "127.0.0.1:0".parse().unwrap(),
            allow_remote: false,
            token: token.clone(),
            queue_messages: QUEUE_MESSAGES,
        })
        .unwrap();
        let mut tee = server.tee();
        tee.channel(&channel(1, "/a"));
        tee.channel(&channel(2, "/b"));
        let addr = server.local_addr();
        let mut req = format!("ws://{addr}/?token={token}")
            .into_client_request()
            .unwrap();
        req.headers_mut()
            .insert("sec-websocket-protocol", SUBPROTOCOL.parse().unwrap());
        let stream = TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let (mut ws, resp) = tungstenite::client(req, stream).unwrap();
        assert_eq!(resp.headers()["sec-websocket-protocol"], SUBPROTOCOL);
        let text = |ws: &mut WebSocket<TcpStream>| -> serde_json::Value {
            match ws.read().unwrap() {
                Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(text(&mut ws)["op"], "serverInfo");
        let adv = text(&mut ws);
        assert_eq!(adv["op"], "advertise");
        assert_eq!(adv["channels"][1]["topic"], "/b");
        assert_eq!(adv["channels"][1]["schemaEncoding"], "jsonschema");
        let send = |ws: &mut WebSocket<TcpStream>, v: serde_json::Value| {
            ws.send(Message::text(v.to_string())).unwrap()
        };
        send(
            &mut ws,
            serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 2}]}),
        );
        // The subscription reaches the server's client thread within its poll period.
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let mut k = 0u64;
        let (sub, t, data) = loop {
            k += 1;
            tee.message(1, k, b"on a");
            tee.message(2, k, b"on b");
            std::thread::sleep(Duration::from_millis(20));
            assert!(std::time::Instant::now() < deadline);
            if let Some(m) = next_data(&mut ws) {
                break m;
            }
        };
        assert_eq!((sub, &data[..]), (7, &b"on b"[..]));
        assert!(t >= 1);
        send(
            &mut ws,
            serde_json::json!({"op": "unsubscribe", "subscriptionIds": [7]}),
        );
        send(
            &mut ws,
            serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 8, "channelId": 1}]}),
        );
        // Once /a arrives, nothing more of /b does (in-order delivery on one socket).
        let seen = loop {
            assert!(std::time::Instant::now() < deadline + Duration::from_secs(5));
            tee.message(1, 1000, b"on a");
            tee.message(2, 1000, b"on b");
            match next_data(&mut ws) {
                Some((8, _, data)) => break data,
                Some((sub, ..)) => assert_eq!(sub, 7, "the old subscription until the switch"),
                None => {}
            }
        };
        assert_eq!(seen, b"on a");
        for _ in 0..5 {
            tee.message(2, 2000, b"on b");
            tee.message(1, 2000, b"still a");
        }
        for _ in 0..5 {
            assert_eq!(next_data(&mut ws).map(|m| m.0), Some(8));
        }
        drop(ws);
        let stats = server.stop();
        assert_eq!((stats.clients_connected, stats.messages_dropped), (1, 0));
    }

    #[test]
    fn a_non_loopback_address_needs_allow_remote() {
        let opts = LiveOptions {
            addr: "0.0.0.0:0".parse().unwrap(),
            allow_remote: false,
            token: random_token(),
            queue_messages: 4,
        };
        let e = LiveServer::start(&opts).err().unwrap().to_string();
        assert!(e.contains("--live-allow-remote"), "{e}");
    }
}
