//! The browser teaching station (`omnipilot run --teleop web[:ADDR:PORT]`, thesis §4.2.1):
//! the robot serves one page (HTML and JS compiled into the binary, no CDN) that shows the
//! live omnidirectional view or the bird's-eye view (switchable), the sonar ring, the
//! commanded and the safety-limited velocities and the safety verdict, and reads a
//! steering wheel and pedals through the browser's Gamepad API (a calibration per device
//! id kept in the browser; the keyboard's arrows otherwise).
//!
//! **Protocol.** `GET /?token=SECRET` answers 303 to `/` with an HttpOnly, SameSite=Strict
//! session cookie; `GET /` with the cookie is the page; `GET /ws` with the cookie and an
//! `Origin` equal to `http://` + `Host` upgrades to a WebSocket. Anything else without the
//! cookie is 401; a wrong token is 401 and counted. On the socket the page sends, every
//! 50 ms as a heartbeat, `{"wheel_deg":A,"accel":P,"brake":B}` (wheel angle positive to
//! the right, pedal travels 0..1), `{"hidden":true}` when its tab is hidden, `{"ack":SEQ}`
//! for each frame it showed, `{"view":"omni"|"birds_eye"}` and `{"claim":true}` (take the
//! free driving slot). The robot sends `{"type":"hello",…}` once, `{"type":"status",…}`
//! every 100 ms, and each frame as a binary message: one byte (0 omni, 1 bird's-eye), the
//! sequence number (u64 little-endian), the JPEG. A frame is sent only once the previous
//! one was acknowledged (or 1 s passed), newest first, so a page that falls behind skips
//! frames instead of queueing them: the latency stays one frame.
//!
//! **Who drives.** One client at a time: the first to connect, or a watcher that claims the
//! slot once it is free; the others watch, and their commands are counted and ignored.
//! Each command is published stamped with its arrival and goes stale after 300 ms
//! ([`crate::teleop::MAX_STREAMED_COMMAND_AGE_S`]); a hidden tab or a closed socket
//! publishes a stop at once. The mapping is the steering-wheel station's
//! ([`crate::teleop::remote::station::wheel_command`]: 60° = the maximum turn rate, a 5° dead
//! zone, the accelerator sets v and the brake scales it down to 0). Every command passes
//! the safety layer.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;
use crate::teleop::remote::ViewFeed;

/// The page, compiled in.
pub const PAGE_HTML: &str = include_str!("page.html");
/// Default address: loopback, port 8200.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8200";
/// The session cookie's name.
pub const COOKIE: &str = "omnipilot_session";
/// The longest request header read.
const MAX_HEADER_BYTES: usize = 8 * 1024;
/// How long a request header may take.
const HEADER_DEADLINE: Duration = Duration::from_secs(2);
/// How often the page is told the robot's status.
const STATUS_PERIOD: Duration = Duration::from_millis(100);
/// An unacknowledged frame is given up after this long and the next one sent.
const ACK_TIMEOUT: Duration = Duration::from_secs(1);
/// Connections handled at once (one thread each); more are closed at once.
const MAX_CONNECTIONS: usize = 16;

/// `web[:ADDR:PORT][,allow-remote][,token-file=PATH][,v=M_S][,w=DEG_S][,lock=DEG]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WebSpec {
    pub listen: SocketAddr,
    /// Whether `listen` may be other than loopback.
    pub allow_remote: bool,
    pub token_file: Option<std::path::PathBuf>,
    /// Full accelerator (m/s) and full turn (rad/s).
    pub v_max_m_s: f64,
    pub w_max_rad_s: f64,
}

impl WebSpec {
    pub fn parse(text: &str) -> Result<Self, String> {
        let usage = "expected web[:ADDR:PORT][,allow-remote][,token-file=PATH][,v=M_S][,w=DEG_S], \
                     e.g. web or web:127.0.0.1:8200";
        let rest = text
            .strip_prefix("web")
            .ok_or_else(|| format!("--teleop {text:?}: {usage}"))?;
        let (addr, opts) = match rest.split_once(',') {
            Some((a, o)) => (a, Some(o)),
            None => (rest, None),
        };
        let listen: SocketAddr = match addr.strip_prefix(':') {
            None if addr.is_empty() => DEFAULT_ADDR.parse().expect("default address"),
            Some(a) => a
                .parse()
                .map_err(|_| format!("--teleop web:{a:?}: not ADDR:PORT ({usage})"))?,
            None => return Err(format!("--teleop {text:?}: {usage}")),
        };
        let mut spec = WebSpec {
            listen,
            allow_remote: false,
            token_file: None,
            v_max_m_s: 0.3,
            w_max_rad_s: 30f64.to_radians(),
        };
        for p in opts.into_iter().flat_map(|o| o.split(',')) {
            let number = |v: &str, what: &str| -> Result<f64, String> {
                v.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite() && *x >= 0.0)
                    .ok_or_else(|| format!("--teleop web {what}={v:?}: a non-negative number"))
            };
            match p.split_once('=') {
                None if p == "allow-remote" => spec.allow_remote = true,
                Some(("token-file", v)) if !v.is_empty() => spec.token_file = Some(v.into()),
                Some(("v", v)) => spec.v_max_m_s = number(v, "v")?,
                Some(("w", v)) => spec.w_max_rad_s = number(v, "w")?.to_radians(),
                _ => {
                    return Err(format!(
                        "--teleop web: unknown option {p:?} (allowed: allow-remote, token-file=, \
                         v=, w=)"
                    ))
                }
            }
        }
        if !spec.listen.ip().is_loopback() && !spec.allow_remote {
            return Err(format!(
                "--teleop web would listen on {}, which is not loopback: add ,allow-remote to \
                 serve other machines (or keep loopback and use ssh -L)",
                spec.listen
            ));
        }
        Ok(spec)
    }
}

/// What the station counted (`summary.json`'s `teleop.web`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct WebStats {
    /// Pages served, sockets opened.
    pub pages: u64,
    pub sockets: u64,
    /// Requests with a wrong token (each refused 401).
    pub wrong_tokens: u64,
    /// Requests refused 401 for want of the token or the cookie, 403 for a foreign origin.
    pub unauthorized: u64,
    pub foreign_origin: u64,
    /// Commands obeyed (from the driving client) and ignored (from watchers).
    pub commands: u64,
    pub commands_ignored: u64,
    /// Stops published because the driver's tab was hidden or its socket closed.
    pub hidden_stops: u64,
    pub close_stops: u64,
    /// Frames sent and frames skipped because the page had not acknowledged the last one.
    pub frames_sent: u64,
    pub frames_skipped: u64,
}

#[derive(Default)]
struct Counters {
    pages: AtomicU64,
    sockets: AtomicU64,
    wrong_tokens: AtomicU64,
    unauthorized: AtomicU64,
    foreign_origin: AtomicU64,
    commands: AtomicU64,
    commands_ignored: AtomicU64,
    hidden_stops: AtomicU64,
    close_stops: AtomicU64,
    frames_sent: AtomicU64,
    frames_skipped: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> WebStats {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        WebStats {
            pages: g(&self.pages),
            sockets: g(&self.sockets),
            wrong_tokens: g(&self.wrong_tokens),
            unauthorized: g(&self.unauthorized),
            foreign_origin: g(&self.foreign_origin),
            commands: g(&self.commands),
            commands_ignored: g(&self.commands_ignored),
            hidden_stops: g(&self.hidden_stops),
            close_stops: g(&self.close_stops),
            frames_sent: g(&self.frames_sent),
            frames_skipped: g(&self.frames_skipped),
        }
    }
}

fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

/// What every connection's thread shares.
struct Station {
    spec: WebSpec,
    token: String,
    /// The cookie's value: a second secret made at start, so the token is not kept in the
    /// browser.
    session: String,
    clock: Arc<dyn Clock>,
    commands: Mutex<SlotWriter<Command>>,
    /// The driving client's id.
    driver: Mutex<Option<u64>>,
    feed: Arc<ViewFeed>,
    counters: Counters,
    stop: Arc<AtomicBool>,
}

impl Station {
    fn publish(&self, c: Command) {
        let now_s = self.clock.now_s();
        self.commands
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .publish(c, now_s);
    }

    fn driver(&self) -> std::sync::MutexGuard<'_, Option<u64>> {
        self.driver.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Serves the station on `listener` until `stop`; publishes a stop at start and the
/// driving client's commands. Returns the counters; `report` is kept current meanwhile.
#[allow(clippy::too_many_arguments)]
pub fn serve(
    listener: TcpListener,
    spec: &WebSpec,
    token: &str,
    clock: Arc<dyn Clock>,
    mut commands: SlotWriter<Command>,
    feed: Arc<ViewFeed>,
    stop: Arc<AtomicBool>,
    report: &mut dyn FnMut(WebStats),
) -> WebStats {
    commands.publish(Command::STOP, clock.now_s());
    let station = Arc::new(Station {
        spec: spec.clone(),
        token: token.to_string(),
        session: crate::secret::random_token(),
        clock,
        commands: Mutex::new(commands),
        driver: Mutex::new(None),
        feed,
        counters: Counters::default(),
        stop,
    });
    if let Err(e) = listener.set_nonblocking(true) {
        tracing::warn!("web station: {e}; not serving");
        return WebStats::default();
    }
    let mut threads: Vec<std::thread::JoinHandle<()>> = Vec::new();
    let mut next_id = 0u64;
    let mut last_report = Instant::now();
    while !station.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _peer)) => {
                threads.retain(|t| !t.is_finished());
                if threads.len() >= MAX_CONNECTIONS {
                    continue;
                }
                next_id += 1;
                let (id, st) = (next_id, station.clone());
                match crate::threads::spawn_named("teleop-web", move || {
                    if let Err(e) = handle(stream, id, &st) {
                        tracing::debug!("web station connection: {e}");
                    }
                }) {
                    Ok(t) => threads.push(t),
                    Err(e) => tracing::warn!("web station: no thread: {e}"),
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("web station accept: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        if last_report.elapsed() >= Duration::from_millis(200) {
            last_report = Instant::now();
            report(station.counters.snapshot());
        }
    }
    for t in threads {
        let _ = t.join();
    }
    station.publish(Command::STOP);
    let stats = station.counters.snapshot();
    report(stats);
    stats
}

/// A parsed request header.
struct Head {
    path: String,
    query: String,
    cookie: Option<String>,
    origin: Option<String>,
    host: Option<String>,
    ws_key: Option<String>,
}

/// Reads and parses one request header within [`HEADER_DEADLINE`] and
/// [`MAX_HEADER_BYTES`]; `Err(status)` for what is refused before routing.
fn read_head(stream: &mut TcpStream) -> std::io::Result<Result<Head, &'static str>> {
    let mut buf = vec![0u8; MAX_HEADER_BYTES];
    let mut len = 0;
    let deadline = Instant::now() + HEADER_DEADLINE;
    loop {
        if len == buf.len() {
            return Ok(Err("431 Request Header Fields Too Large"));
        }
        let Some(left) = deadline
            .checked_duration_since(Instant::now())
            .filter(|d| !d.is_zero())
        else {
            return Ok(Err("408 Request Timeout"));
        };
        stream.set_read_timeout(Some(left))?;
        let n = match stream.read(&mut buf[len..]) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(Err("408 Request Timeout"))
            }
            Err(e) => return Err(e),
        };
        len += n;
        let mut headers = [httparse::EMPTY_HEADER; 48];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&buf[..len]) {
            Ok(httparse::Status::Partial) => continue,
            Err(_) => return Ok(Err("400 Bad Request")),
            Ok(httparse::Status::Complete(_)) => {
                if req.method != Some("GET") {
                    return Ok(Err("405 Method Not Allowed"));
                }
                let target = req.path.unwrap_or("/");
                let (path, query) = target.split_once('?').unwrap_or((target, ""));
                let header = |name: &str| {
                    req.headers
                        .iter()
                        .find(|h| h.name.eq_ignore_ascii_case(name))
                        .and_then(|h| std::str::from_utf8(h.value).ok())
                        .map(str::to_string)
                };
                let cookie = req
                    .headers
                    .iter()
                    .filter(|h| h.name.eq_ignore_ascii_case("cookie"))
                    .filter_map(|h| std::str::from_utf8(h.value).ok())
                    .flat_map(|v| v.split(';'))
                    .filter_map(|kv| kv.trim().split_once('='))
                    .find_map(|(k, v)| (k == COOKIE).then(|| v.to_string()));
                return Ok(Ok(Head {
                    path: path.to_string(),
                    query: query.to_string(),
                    cookie,
                    origin: header("origin"),
                    host: header("host"),
                    ws_key: header("sec-websocket-key"),
                }));
            }
        }
    }
}

fn answer(stream: &mut TcpStream, status: &str, headers: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nCache-Control: no-store\r\n\
         Connection: close\r\n{headers}\r\n",
        body.len()
    )?;
    stream.write_all(body)?;
    stream.flush()
}

const NEEDS_TOKEN: &[u8] = b"401: this teaching station needs its token: open the URL printed \
at the robot's start, http://HOST:PORT/?token=SECRET\n";

/// One connection: the page, the cookie, or the socket.
fn handle(mut stream: TcpStream, id: u64, st: &Station) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let head = match read_head(&mut stream)? {
        Ok(h) => h,
        Err(status) => return answer(&mut stream, status, "", b""),
    };
    let text = "Content-Type: text/plain; charset=utf-8\r\n";
    if let Some(given) = crate::secret::query_value(&head.query, "token") {
        if head.path == "/" && crate::secret::same_secret(given, &st.token) {
            let cookie = format!(
                "Location: /\r\nSet-Cookie: {COOKIE}={}; HttpOnly; SameSite=Strict; Path=/\r\n",
                st.session
            );
            return answer(&mut stream, "303 See Other", &cookie, b"");
        }
        bump(&st.counters.wrong_tokens);
        tracing::warn!("web station: a request with a wrong token; refused");
        return answer(&mut stream, "401 Unauthorized", text, NEEDS_TOKEN);
    }
    let has_cookie = head
        .cookie
        .as_deref()
        .is_some_and(|c| crate::secret::same_secret(c, &st.session));
    if !has_cookie {
        bump(&st.counters.unauthorized);
        return answer(&mut stream, "401 Unauthorized", text, NEEDS_TOKEN);
    }
    match head.path.as_str() {
        "/" => {
            bump(&st.counters.pages);
            answer(
                &mut stream,
                "200 OK",
                "Content-Type: text/html; charset=utf-8\r\n",
                PAGE_HTML.as_bytes(),
            )
        }
        "/ws" => {
            let same_origin = match (&head.origin, &head.host) {
                (Some(o), Some(h)) => *o == format!("http://{h}"),
                _ => false,
            };
            if !same_origin {
                bump(&st.counters.foreign_origin);
                return answer(&mut stream, "403 Forbidden", text, b"403: foreign origin\n");
            }
            let Some(key) = head.ws_key else {
                return answer(
                    &mut stream,
                    "400 Bad Request",
                    text,
                    b"400: not a WebSocket\n",
                );
            };
            let accept = tungstenite::handshake::derive_accept_key(key.trim().as_bytes());
            write!(
                stream,
                "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\
                 Connection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
            )?;
            bump(&st.counters.sockets);
            socket(stream, id, st)
        }
        _ => answer(&mut stream, "404 Not Found", text, b"404\n"),
    }
}

/// A message from the page (every field optional; unknown ones ignored).
#[derive(Debug, Default, serde::Deserialize)]
struct FromPage {
    wheel_deg: Option<f64>,
    accel: Option<f64>,
    brake: Option<f64>,
    hidden: Option<bool>,
    ack: Option<u64>,
    view: Option<String>,
    claim: Option<bool>,
}

#[derive(serde::Serialize)]
struct Status<'a> {
    r#type: &'static str,
    role: &'static str,
    commanded: Command,
    #[serde(flatten)]
    robot: &'a crate::teleop::remote::Telemetry,
    stats: WebStats,
}

/// The page's socket until it closes, fails or the run stops.
fn socket(stream: TcpStream, id: u64, st: &Station) -> std::io::Result<()> {
    use tungstenite::protocol::Role;
    use tungstenite::{Message, WebSocket};
    stream.set_read_timeout(Some(Duration::from_millis(10)))?;
    stream.set_write_timeout(Some(Duration::from_millis(500)))?;
    let _ = stream.set_nodelay(true);
    let mut ws = WebSocket::from_raw_socket(stream, Role::Server, None);
    {
        let mut d = st.driver();
        if d.is_none() {
            *d = Some(id);
        }
    }
    let is_driver = || *st.driver() == Some(id);
    let hello = serde_json::json!({
        "type": "hello",
        "driver": is_driver(),
        "v_max_m_s": st.spec.v_max_m_s,
        "w_max_rad_s": st.spec.w_max_rad_s,
        "full_turn_deg": crate::teleop::remote::FULL_TURN_DEG,
        "dead_zone_deg": crate::teleop::remote::DEAD_ZONE_DEG,
        "sonar_heading_deg": crate::robot::params::SONAR_MOUNTS
            .iter()
            .map(|m| m.heading_rad().to_degrees())
            .collect::<Vec<_>>(),
        "sonar_xy_m": crate::robot::params::SONAR_MOUNTS
            .iter()
            .map(|m| [m.x_m, m.y_m])
            .collect::<Vec<_>>(),
    });
    let result = (|| -> Result<(), tungstenite::Error> {
        ws.send(Message::text(hello.to_string()))?;
        let mut commanded = Command::STOP;
        let mut hidden = false;
        let mut birds_eye = false;
        let (mut seen_omni, mut seen_bird) = (0u64, 0u64);
        let mut in_flight: Option<(u64, Instant)> = None;
        let mut next_seq = 0u64;
        let mut last_status = Instant::now() - STATUS_PERIOD;
        while !st.stop.load(Ordering::Relaxed) {
            match ws.read() {
                Ok(Message::Text(t)) => {
                    let Ok(m) = serde_json::from_str::<FromPage>(t.as_str()) else {
                        continue;
                    };
                    if m.claim == Some(true) {
                        let mut d = st.driver();
                        if d.is_none() {
                            *d = Some(id);
                        }
                    }
                    if let Some(v) = m.view {
                        birds_eye = v == "birds_eye";
                    }
                    if let Some(seq) = m.ack {
                        if in_flight.is_some_and(|(s, _)| s == seq) {
                            in_flight = None;
                        }
                    }
                    if let Some(h) = m.hidden {
                        if h && !hidden && is_driver() {
                            st.publish(Command::STOP);
                            commanded = Command::STOP;
                            bump(&st.counters.hidden_stops);
                        }
                        hidden = h;
                    }
                    if m.wheel_deg.is_some() || m.accel.is_some() {
                        if is_driver() && !hidden {
                            commanded = crate::teleop::remote::station::wheel_command(
                                m.wheel_deg.unwrap_or(0.0),
                                m.accel.unwrap_or(0.0),
                                m.brake.unwrap_or(0.0),
                                st.spec.v_max_m_s,
                                st.spec.w_max_rad_s,
                            );
                            st.publish(commanded);
                            bump(&st.counters.commands);
                        } else {
                            bump(&st.counters.commands_ignored);
                        }
                    }
                }
                Ok(Message::Close(_)) => return Ok(()),
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(e),
            }
            if last_status.elapsed() >= STATUS_PERIOD {
                last_status = Instant::now();
                let robot = st.feed.telemetry();
                let status = Status {
                    r#type: "status",
                    role: if is_driver() { "driver" } else { "watcher" },
                    commanded,
                    robot: &robot,
                    stats: st.counters.snapshot(),
                };
                let text = serde_json::to_string(&status).unwrap_or_default();
                ws.send(Message::text(text))?;
            }
            if in_flight.is_some_and(|(_, t)| t.elapsed() >= ACK_TIMEOUT) {
                in_flight = None;
            }
            let newer = if birds_eye {
                st.feed.birds_eye_newer_than(seen_bird)
            } else {
                st.feed.newer_than(seen_omni)
            };
            if let Some((seq, jpeg)) = newer {
                if in_flight.is_some() {
                    // The page has not shown the last one: this one is skipped, not queued.
                    *(if birds_eye {
                        &mut seen_bird
                    } else {
                        &mut seen_omni
                    }) = seq;
                    bump(&st.counters.frames_skipped);
                } else {
                    if birds_eye {
                        seen_bird = seq;
                    } else {
                        seen_omni = seq;
                    }
                    next_seq += 1;
                    let mut msg = Vec::with_capacity(jpeg.len() + 9);
                    msg.push(u8::from(birds_eye));
                    msg.extend_from_slice(&next_seq.to_le_bytes());
                    msg.extend_from_slice(&jpeg);
                    ws.send(Message::binary(msg))?;
                    in_flight = Some((next_seq, Instant::now()));
                    bump(&st.counters.frames_sent);
                }
            }
        }
        let _ = ws.close(None);
        let _ = ws.flush();
        Ok(())
    })();
    {
        let mut d = st.driver();
        if *d == Some(id) {
            *d = None;
            st.publish(Command::STOP);
            bump(&st.counters.close_stops);
        }
    }
    result.map_err(|e| std::io::Error::other(e.to_string()))
}
