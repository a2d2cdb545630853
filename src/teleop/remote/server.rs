//! The robot's end of remote teleoperation (`omnipilot run --teleop
//! remote:127.0.0.1:8200[,timeout=MS][,view=PORT][,token-file=PATH]`): it listens, serves one
//! station at a time and publishes each valid line as the teleoperation command ([`serve`]).
//!
//! **Secret.** The first line of a connection must be `AUTH <token>` (the token of
//! [`crate::secret`]: printed at start, or the first line of `token-file=`, created 0600
//! with a fresh token if missing); a first line that is anything else or holds another
//! token is counted (`auth_refused`) and the connection closed before any command is read.
//! This holds on loopback too: any local user could otherwise drive.
//!
//! Wire format after it, one command per line (UTF-8, `\n`-terminated): `V_M_S W_RAD_S`, two decimal
//! numbers separated by a space, e.g. `0.250 -0.1745`; ω is positive to the left. A line that
//! does not parse, holds a non-finite or negative speed, or is longer than
//! [`MAX_LINE_BYTES`] is dropped and counted.
//!
//! Only a valid, complete line refreshes the command: it is published stamped with the
//! arrival of its first byte, so a line dribbled in over more than the 300 ms a streamed
//! command stays fresh ([`crate::teleop::MAX_STREAMED_COMMAND_AGE_S`]) is stale on arrival
//! and dropped, and bad lines or bytes without a newline leave the last command to age.
//! The control tick stops any command older than 300 ms, whatever else is configured. On
//! top of that, no valid line for `timeout` (default 300 ms, at most [`MAX_TIMEOUT_MS`])
//! publishes a stop, and no valid line for [`IDLE_DROP`] (5 s) closes the connection, so a
//! silent or babbling station cannot hold the one station slot. Times are on the run's
//! clock ([`LineSession`] is the protocol without the socket). Every command still passes
//! the safety layer (its sonar stop is the thesis's "sonar based stop behavior").

use std::io::Read;
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;
use crate::teleop::MAX_STREAMED_COMMAND_AGE_S;

/// Longest wire line accepted, its newline included; a longer one is dropped (and counted)
/// up to its newline.
pub const MAX_LINE_BYTES: usize = 128;
/// The silence after which a stop is published unless `timeout=` says otherwise (ms): six
/// station periods of 50 ms.
pub const DEFAULT_TIMEOUT_MS: u64 = 300;
/// The longest `timeout=` accepted (ms): the tick stops a streamed command after 300 ms
/// anyway, and a longer silence with the slot kept helps no one.
pub const MAX_TIMEOUT_MS: u64 = 1000;
/// A station that sent no valid line for this long loses the connection (and the slot).
pub const IDLE_DROP: Duration = Duration::from_secs(5);
/// How often a connection without bytes checks the clock: the resolution of `timeout`.
const POLL_PERIOD: Duration = Duration::from_millis(20);

/// One command as its wire line (with the newline).
pub fn encode_line(c: Command) -> String {
    format!("{:.4} {:.4}\n", c.v_m_s, c.w_rad_s)
}

/// A wire line (without or with its newline) as a command; `None` if it is not two finite
/// numbers with a non-negative speed.
pub fn parse_line(line: &str) -> Option<Command> {
    let mut it = line.split_ascii_whitespace();
    let v_m_s: f64 = it.next()?.parse().ok()?;
    let w_rad_s: f64 = it.next()?.parse().ok()?;
    let ok = it.next().is_none() && v_m_s.is_finite() && w_rad_s.is_finite() && v_m_s >= 0.0;
    ok.then_some(Command { v_m_s, w_rad_s })
}

/// The robot end's options: `remote:ADDR[,timeout=MS][,view=PORT]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RemoteSpec {
    pub listen: SocketAddr,
    /// No valid line for this long publishes a stop (1 ms ..= [`MAX_TIMEOUT_MS`]).
    pub timeout: Duration,
    /// No valid line for this long closes the connection ([`IDLE_DROP`]; not an option of
    /// the text form).
    pub idle: Duration,
    /// Where the teacher's view is served (the listen address with this port).
    pub view: Option<SocketAddr>,
    /// The file holding the secret (`token-file=`); without it one is made up and printed.
    pub token_file: Option<std::path::PathBuf>,
}

impl RemoteSpec {
    pub fn parse(text: &str) -> Result<Self, String> {
        let usage = "expected remote:ADDR:PORT[,timeout=MS][,view=PORT][,token-file=PATH], e.g. \
                     remote:127.0.0.1:8200";
        let rest = text
            .strip_prefix("remote:")
            .ok_or_else(|| format!("--teleop {text:?}: {usage}"))?;
        let mut parts = rest.split(',');
        let addr = parts.next().unwrap_or_default();
        let listen = addr
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next())
            .ok_or_else(|| format!("--teleop remote:{addr:?}: not an address ({usage})"))?;
        let mut timeout = Duration::from_millis(DEFAULT_TIMEOUT_MS);
        let mut view = None;
        let mut token_file = None;
        for p in parts {
            match p.split_once('=') {
                Some(("timeout", v)) => {
                    let ms: u64 = v
                        .parse()
                        .ok()
                        .filter(|ms| (1..=MAX_TIMEOUT_MS).contains(ms))
                        .ok_or_else(|| {
                            format!(
                                "--teleop timeout={v:?}: milliseconds in 1..={MAX_TIMEOUT_MS} \
                                 (default {DEFAULT_TIMEOUT_MS})"
                            )
                        })?;
                    timeout = Duration::from_millis(ms);
                }
                Some(("view", v)) => {
                    let port: u16 =
                        v.parse()
                            .ok()
                            .filter(|&p| p != listen.port())
                            .ok_or_else(|| {
                                format!("--teleop view={v:?}: a port other than the command port")
                            })?;
                    view = Some(SocketAddr::new(listen.ip(), port));
                }
                Some(("token-file", v)) if !v.is_empty() => {
                    token_file = Some(std::path::PathBuf::from(v));
                }
                _ => {
                    return Err(format!(
                        "--teleop: unknown option {p:?} (allowed: timeout=, view=, token-file=)"
                    ))
                }
            }
        }
        Ok(Self {
            listen,
            timeout,
            idle: IDLE_DROP,
            view,
            token_file,
        })
    }
}

/// What the robot end saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RemoteStats {
    pub connections: u64,
    /// Connections whose first line was `AUTH` with the right token.
    pub authenticated: u64,
    /// Connections closed because their first line was not `AUTH` with the right token.
    pub auth_refused: u64,
    /// Valid command lines.
    pub lines: u64,
    /// Lines dropped: not two numbers, non-finite, negative speed, not UTF-8, too long.
    pub malformed: u64,
    /// Valid lines dropped because their first byte arrived more than 300 ms before their
    /// newline.
    pub stale: u64,
    /// Times no valid line arrived within the timeout (each published a stop).
    pub timeouts: u64,
    /// Connections closed because no valid line arrived for the idle time.
    pub idle_drops: u64,
}

/// The line protocol of one station's connection, without the socket: bytes in (with the
/// time they arrived), commands out. Allocation-free; times are seconds on the run's clock.
#[derive(Debug, Clone)]
pub struct LineSession {
    line: [u8; MAX_LINE_BYTES],
    len: usize,
    /// The rest of an overlong line is being skipped.
    discarding: bool,
    /// When the first byte of the line being read arrived.
    line_start_s: f64,
    /// When the last valid line completed (or the connection opened).
    last_valid_s: f64,
    /// The last command published came from a valid line (a timeout publishes one stop,
    /// not one per poll).
    live: bool,
    timeout_s: f64,
    idle_s: f64,
    /// The secret the first line must carry.
    token: String,
    /// The first line was `AUTH` with the right token.
    authenticated: bool,
    /// The first line was not: the connection is to close, nothing more is read.
    refused: bool,
}

impl LineSession {
    /// A connection opened at `now_s` that must authenticate with `token`.
    pub fn new(spec: &RemoteSpec, token: &str, now_s: f64) -> Self {
        Self {
            token: token.to_string(),
            authenticated: false,
            refused: false,
            line: [0; MAX_LINE_BYTES],
            len: 0,
            discarding: false,
            line_start_s: now_s,
            last_valid_s: now_s,
            live: false,
            timeout_s: spec.timeout.as_secs_f64(),
            idle_s: spec.idle.as_secs_f64(),
        }
    }

    /// Takes `bytes` that arrived at `now_s`; publishes each valid, complete and fresh line
    /// stamped with the arrival of its first byte.
    pub fn feed(
        &mut self,
        bytes: &[u8],
        now_s: f64,
        commands: &mut SlotWriter<Command>,
        stats: &mut RemoteStats,
    ) {
        for &b in bytes {
            if self.refused {
                return;
            }
            if b == b'\n' {
                if !std::mem::take(&mut self.discarding) {
                    self.finish_line(now_s, commands, stats);
                }
                self.len = 0;
            } else if !self.discarding {
                if self.len + 1 >= MAX_LINE_BYTES {
                    // This byte and the newline would not fit: the line is overlong.
                    stats.malformed += 1;
                    self.discarding = true;
                    self.len = 0;
                } else {
                    if self.len == 0 {
                        self.line_start_s = now_s;
                    }
                    self.line[self.len] = b;
                    self.len += 1;
                }
            }
        }
    }

    fn finish_line(
        &mut self,
        now_s: f64,
        commands: &mut SlotWriter<Command>,
        stats: &mut RemoteStats,
    ) {
        if !self.authenticated {
            let line = std::str::from_utf8(&self.line[..self.len]).unwrap_or("");
            let token = line.trim_end_matches('\r').strip_prefix("AUTH ");
            if token.is_some_and(|t| crate::secret::same_secret(t, &self.token)) {
                self.authenticated = true;
                stats.authenticated += 1;
                // The idle clock starts with the login.
                self.last_valid_s = now_s;
            } else {
                self.refused = true;
                stats.auth_refused += 1;
            }
            return;
        }
        let Some(c) = std::str::from_utf8(&self.line[..self.len])
            .ok()
            .and_then(parse_line)
        else {
            stats.malformed += 1;
            return;
        };
        if !(now_s - self.line_start_s <= MAX_STREAMED_COMMAND_AGE_S) {
            stats.stale += 1;
            return;
        }
        stats.lines += 1;
        commands.publish(c, self.line_start_s);
        self.last_valid_s = now_s;
        self.live = true;
    }

    /// Checks the clock: publishes a stop once no valid line came for the timeout, and
    /// returns `false` once none came for the idle time (the connection should close).
    pub fn poll(
        &mut self,
        now_s: f64,
        commands: &mut SlotWriter<Command>,
        stats: &mut RemoteStats,
    ) -> bool {
        if self.refused {
            return false;
        }
        let quiet_s = now_s - self.last_valid_s;
        if self.live && quiet_s >= self.timeout_s {
            stats.timeouts += 1;
            commands.publish(Command::STOP, now_s);
            self.live = false;
        }
        quiet_s < self.idle_s
    }
}

/// Serves stations on `listener` until `stop`, one at a time, publishing the commands of
/// those that authenticate with `token` (and a stop at start, on every timeout and on every
/// lost or dropped connection).
pub fn serve(
    listener: TcpListener,
    spec: &RemoteSpec,
    token: &str,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &AtomicBool,
) -> RemoteStats {
    let mut stats = RemoteStats::default();
    commands.publish(Command::STOP, clock.now_s());
    if let Err(e) = listener.set_nonblocking(true) {
        tracing::warn!("remote teleop: {e}; not serving");
        return stats;
    }
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                stats.connections += 1;
                tracing::info!(%peer, "remote teleop station connected");
                serve_station(stream, spec, token, clock, commands, stop, &mut stats);
                commands.publish(Command::STOP, clock.now_s());
                tracing::info!(%peer, "remote teleop station gone; stopped");
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("remote teleop accept: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
    stats
}

/// One station's connection, until it closes, fails, goes idle or `stop`.
fn serve_station(
    stream: TcpStream,
    spec: &RemoteSpec,
    token: &str,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &AtomicBool,
    stats: &mut RemoteStats,
) {
    if stream.set_nonblocking(false).is_err() || stream.set_read_timeout(Some(POLL_PERIOD)).is_err()
    {
        return;
    }
    let _ = stream.set_nodelay(true);
    let mut session = LineSession::new(spec, token, clock.now_s());
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        match (&stream).read(&mut buf) {
            Ok(0) => return,
            Ok(n) => session.feed(&buf[..n], clock.now_s(), commands, stats),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(_) => return,
        }
        if !session.poll(clock.now_s(), commands, stats) {
            if session.refused {
                tracing::warn!("remote teleop: a station without the token; closed");
                return;
            }
            stats.idle_drops += 1;
            tracing::info!(
                "remote teleop station sent no valid line for {:?}; closing",
                spec.idle
            );
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{MonotonicClock, SimClock};
    use crate::decide::Policy;
    use crate::slot::{latest_slot, SlotReader};
    use crate::teleop::TeleopPolicy;
    use proptest::prelude::*;
    use proptest::strategy::ValueTree;
    use std::io::Write;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    #[test]
    fn lines_round_trip_and_bad_ones_are_refused() {
        let c = Command {
            v_m_s: 0.25,
            w_rad_s: -0.1745,
        };
        assert_eq!(parse_line(&encode_line(c)), Some(c));
        for bad in [
            "",
            "0.1",
            "0.1 0.2 0.3",
            "x 0.1",
            "-0.1 0",
            "NaN 0",
            "nan nan",
            "0.1 inf",
        ] {
            assert_eq!(parse_line(bad), None, "{bad:?}");
        }
    }

    /// Commands before `AUTH`, after a wrong token, or after a first line that is not
    /// `AUTH` are never published, and the session asks to close; the right token lets
    /// the next line drive.
    #[test]
    fn no_command_is_obeyed_before_auth_with_the_token() {
        let spec = spec(300, 5000);
        let go = b"0.300 0.0\n";
        for first in [
            &go[..],
            b"AUTH 0123456789abcdef0124\n",
            b"AUTH\n",
            b"auth 0123456789abcdef0123\n",
        ] {
            let (mut w, r) = latest_slot(Command::STOP);
            let mut policy = TeleopPolicy::streamed(r);
            let mut stats = RemoteStats::default();
            let mut s = LineSession::new(&spec, TOKEN, 0.0);
            s.feed(first, 0.1, &mut w, &mut stats);
            s.feed(go, 0.15, &mut w, &mut stats);
            s.feed(
                format!("AUTH {TOKEN}\n").as_bytes(),
                0.2,
                &mut w,
                &mut stats,
            );
            s.feed(go, 0.25, &mut w, &mut stats);
            assert_eq!(policy.command_at(0.25), Command::STOP, "{first:?}");
            assert!(!s.poll(0.25, &mut w, &mut stats));
            assert_eq!(
                (stats.auth_refused, stats.authenticated, stats.lines),
                (1, 0, 0)
            );
        }
        let (mut w, r) = latest_slot(Command::STOP);
        let mut policy = TeleopPolicy::streamed(r);
        let mut stats = RemoteStats::default();
        let mut s = LineSession::new(&spec, TOKEN, 0.0);
        s.feed(
            format!("AUTH {TOKEN}\r\n").as_bytes(),
            0.1,
            &mut w,
            &mut stats,
        );
        s.feed(go, 0.15, &mut w, &mut stats);
        assert_eq!(policy.command_at(0.2).v_m_s, 0.3);
        assert!(s.poll(0.2, &mut w, &mut stats));
        assert_eq!(
            (stats.auth_refused, stats.authenticated, stats.lines),
            (0, 1, 1)
        );
    }

    #[test]
    fn remote_spec_parses_and_names_bad_options() {
        let s = RemoteSpec::parse("remote:127.0.0.1:8200,timeout=150").unwrap();
        assert_eq!(s.listen, "127.0.0.1:8200".parse().unwrap());
        assert_eq!(s.timeout, Duration::from_millis(150));
        assert_eq!(s.idle, IDLE_DROP);
        assert_eq!(s.view, None);
        let d = RemoteSpec::parse("remote:0.0.0.0:8200,view=8201").unwrap();
        assert_eq!(d.timeout, Duration::from_millis(300));
        assert_eq!(d.view, Some("0.0.0.0:8201".parse().unwrap()));
        let most = RemoteSpec::parse("remote:127.0.0.1:8200,timeout=1000").unwrap();
        assert_eq!(most.timeout, Duration::from_millis(MAX_TIMEOUT_MS));
        for (bad, says) in [
            ("wheel:1", "expected remote:"),
            ("remote:nowhere", "not an address"),
            ("remote:127.0.0.1:1,timeout=0", "milliseconds in 1..=1000"),
            // The probe: a timeout of 28 hours.
            (
                "remote:127.0.0.1:1,timeout=100000000",
                "timeout=\"100000000\": milliseconds in 1..=1000",
            ),
            ("remote:127.0.0.1:1,timeout=1001", "1..=1000"),
            ("remote:127.0.0.1:1,fast", "unknown option"),
            ("remote:127.0.0.1:1,view=1", "other than the command port"),
            ("remote:127.0.0.1:1,view=http", "view="),
        ] {
            let err = RemoteSpec::parse(bad).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    /// The secret of the test servers and sessions.
    const TOKEN: &str = "0123456789abcdef0123";

    /// A session on `spec` opened at `now_s` and logged in at once.
    fn session(spec: &RemoteSpec, now_s: f64) -> LineSession {
        let (mut w, _r) = latest_slot(Command::STOP);
        let mut stats = RemoteStats::default();
        let mut s = LineSession::new(spec, TOKEN, now_s);
        s.feed(
            format!("AUTH {TOKEN}\n").as_bytes(),
            now_s,
            &mut w,
            &mut stats,
        );
        assert_eq!(stats.authenticated, 1);
        s
    }

    /// A station connected to `addr` and logged in.
    fn logged_in(addr: SocketAddr) -> TcpStream {
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(format!("AUTH {TOKEN}\n").as_bytes()).unwrap();
        s
    }

    fn spec(timeout_ms: u64, idle_ms: u64) -> RemoteSpec {
        RemoteSpec {
            listen: "127.0.0.1:0".parse().unwrap(),
            timeout: Duration::from_millis(timeout_ms),
            idle: Duration::from_millis(idle_ms),
            view: None,
            token_file: None,
        }
    }

    /// The session on a simulated clock: a valid line drives; `nan nan` lines, a dribble
    /// of bytes without a newline and a valid line dribbled over more than 300 ms never
    /// refresh it, so the command becomes a stop 300 ms after the last valid line however
    /// long `timeout` is; no valid line for the idle time ends the connection.
    #[test]
    fn only_valid_complete_fresh_lines_refresh_the_command() {
        let (mut w, r) = latest_slot(Command::STOP);
        let mut policy = TeleopPolicy::streamed(r);
        let mut stats = RemoteStats::default();
        let mut session = session(&spec(1000, 5000), 0.0);
        let go = Command {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        };
        session.feed(b"0.300 0.0\n", 1.0, &mut w, &mut stats);
        assert_eq!(policy.command_at(1.0), go);
        let mut t = 1.0;
        for _ in 0..10 {
            t += 0.1;
            session.feed(b"nan nan\n", t, &mut w, &mut stats);
            assert!(session.poll(t, &mut w, &mut stats));
            let want = if t - 1.0 <= MAX_STREAMED_COMMAND_AGE_S {
                go
            } else {
                Command::STOP
            };
            assert_eq!(policy.command_at(t), want, "t = {t}");
        }
        assert_eq!((stats.lines, stats.malformed), (1, 10));
        // A timeout of 1 s publishes its stop at t = 2.0 (the tick stopped at 1.3 already).
        assert_eq!(stats.timeouts, 1);
        // A fresh line drives again; then zeros without a newline leave it to age.
        session.feed(b"0.300 0.0\n", 3.0, &mut w, &mut stats);
        assert_eq!(policy.command_at(3.0), go);
        for k in 1..=8 {
            session.feed(b"0", 3.0 + 0.05 * k as f64, &mut w, &mut stats);
        }
        assert_eq!(policy.command_at(3.29), go);
        assert_eq!(policy.command_at(3.31), Command::STOP);
        // A valid line whose bytes took 0.4 s to arrive is stale on arrival: dropped.
        session.feed(b"\n", 3.4, &mut w, &mut stats);
        for (k, b) in b"0.200 0.1".iter().enumerate() {
            session.feed(&[*b], 3.5 + 0.05 * k as f64, &mut w, &mut stats);
        }
        session.feed(b"\n", 3.95, &mut w, &mut stats);
        assert_eq!(stats.stale, 1);
        assert_eq!(policy.command_at(3.95), Command::STOP);
        // Split into two reads 0.1 s apart it is fresh, stamped with its first byte.
        session.feed(b"0.200 ", 4.0, &mut w, &mut stats);
        session.feed(b"0.1\n", 4.1, &mut w, &mut stats);
        let turn = Command {
            v_m_s: 0.2,
            w_rad_s: 0.1,
        };
        assert_eq!(policy.command_at(4.1), turn);
        assert_eq!(policy.command_at(4.31), Command::STOP);
        // Five seconds after the last valid line the connection is to close.
        assert!(session.poll(9.0, &mut w, &mut stats));
        assert!(!session.poll(9.2, &mut w, &mut stats));
    }

    /// One piece of what a station (or an attacker) may send.
    fn piece() -> impl Strategy<Value = Vec<u8>> {
        prop_oneof![
            4 => (0.0f64..1.5, -1.0f64..1.0, any::<bool>()).prop_map(|(v, w, crlf)| {
                let end = if crlf { "\r\n" } else { "\n" };
                format!("{v:.3} {w:.4}{end}").into_bytes()
            }),
            2 => prop::sample::select(vec![
                &b"nan nan\n"[..],
                b"0.3\n",
                b"0.3 0.1 0.2\n",
                b"-0.3 0\n",
                b"inf 0\n",
                b"0.3 NaN\n",
                b"\n",
                b"0.3,0.1\n",
                b"\xff\xfe 0.1\n",
            ])
            .prop_map(|b| b.to_vec()),
            2 => prop::collection::vec(any::<u8>(), 0..40),
            1 => (1usize..20).prop_map(|n| vec![b'0'; n]),
            1 => (100usize..300, any::<bool>()).prop_map(|(n, nl)| {
                let mut b = vec![b'7'; n];
                if nl {
                    b.push(b'\n');
                }
                b
            }),
        ]
    }

    /// The complete lines of a byte stream with the arrival time of their first byte and
    /// of their newline: the reference the property checks against.
    #[derive(Default)]
    struct Sent {
        lines: Vec<(Option<Command>, f64, f64)>,
        partial: Vec<u8>,
        partial_start_s: f64,
    }

    impl Sent {
        fn push(&mut self, bytes: &[u8], t_s: f64) {
            for &b in bytes {
                if b == b'\n' {
                    let fits = self.partial.len() < MAX_LINE_BYTES;
                    let cmd = std::str::from_utf8(&self.partial)
                        .ok()
                        .and_then(parse_line)
                        .filter(|_| fits);
                    self.lines.push((cmd, self.partial_start_s, t_s));
                    self.partial.clear();
                } else {
                    if self.partial.is_empty() {
                        self.partial_start_s = t_s;
                    }
                    self.partial.push(b);
                }
            }
        }

        /// A complete valid line encoding `c` whose first byte was sent no later than
        /// `stamp_s` (the server reads after the bytes were sent), and, if `fresh`, whose
        /// newline followed that byte within 300 ms (the reader's own times can only tell
        /// this when they are the server's, as in the session tests).
        fn produced(&self, c: Command, stamp_s: f64, fresh: bool) -> bool {
            self.lines.iter().any(|&(cmd, start_s, end_s)| {
                cmd == Some(c)
                    && stamp_s >= start_s
                    && (!fresh || end_s - start_s <= MAX_STREAMED_COMMAND_AGE_S)
            })
        }
    }

    /// Random bytes and lines, cut at random places and spread over simulated time (each
    /// case up to ~20 s): what the control tick reads is non-zero only if a valid line,
    /// complete and fresh on arrival, produced it within the last 300 ms, and it is
    /// exactly the newest such line while that is fresh and no timeout intervened.
    #[test]
    fn random_input_never_moves_the_robot_without_a_fresh_valid_line() {
        use proptest::test_runner::{Config, TestRunner};
        let mut runner = TestRunner::new(Config {
            cases: 256,
            failure_persistence: None,
            ..Config::default()
        });
        let moving = std::cell::Cell::new(0u64);
        let strategy = (
            prop::collection::vec(piece(), 1..80),
            prop::collection::vec((0usize..32, 0u32..120), 1..300),
        );
        runner
            .run(&strategy, |(pieces, cuts)| {
                let bytes: Vec<u8> = pieces.concat();
                let spec = spec(300, 1_000_000);
                let (mut w, r) = latest_slot(Command::STOP);
                let mut policy = TeleopPolicy::streamed(r);
                let mut stats = RemoteStats::default();
                let mut session = session(&spec, 0.0);
                let mut sent = Sent::default();
                let (mut pos, mut now_s) = (0, 0.0);
                for (len, dt_ms) in cuts {
                    now_s += dt_ms as f64 / 1e3;
                    let chunk = &bytes[pos.min(bytes.len())..(pos + len).min(bytes.len())];
                    pos += len;
                    sent.push(chunk, now_s);
                    session.feed(chunk, now_s, &mut w, &mut stats);
                    prop_assert!(session.poll(now_s, &mut w, &mut stats));
                    let c = policy.command_at(now_s);
                    let stamp_s = policy.issued_s(now_s);
                    if c != Command::STOP {
                        moving.set(moving.get() + 1);
                        prop_assert!(now_s - stamp_s <= MAX_STREAMED_COMMAND_AGE_S);
                        prop_assert!(sent.produced(c, stamp_s, true), "{c:?} at {now_s}");
                    }
                    // The newest line that was valid and fresh on arrival is what drives,
                    // while it is fresh and within the timeout.
                    if let Some(&(Some(want), start_s, end_s)) = sent
                        .lines
                        .iter()
                        .rev()
                        .find(|l| l.0.is_some() && l.2 - l.1 <= MAX_STREAMED_COMMAND_AGE_S)
                    {
                        if now_s - start_s <= MAX_STREAMED_COMMAND_AGE_S
                            && now_s - end_s < spec.timeout.as_secs_f64()
                        {
                            prop_assert_eq!(c, want);
                        }
                    }
                }
                Ok(())
            })
            .unwrap();
        assert!(
            moving.get() > 1000,
            "the cases must drive often ({})",
            moving.get()
        );
    }

    /// Polls `r` until `pred` holds (≤ 2 s of wall time: the server runs on real sockets).
    fn wait_for(r: &mut SlotReader<Command>, pred: impl Fn(&Command) -> bool) -> Command {
        let t0 = std::time::Instant::now();
        loop {
            let c = r.latest().value;
            if pred(&c) || t0.elapsed() > Duration::from_secs(2) {
                return c;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// A server on loopback with its own clock, and a reader of what it publishes.
    fn start(
        spec: RemoteSpec,
        clock: Arc<dyn Clock>,
    ) -> (
        SocketAddr,
        SlotReader<Command>,
        Arc<AtomicBool>,
        std::thread::JoinHandle<RemoteStats>,
    ) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let (mut w, r) = latest_slot(Command {
            v_m_s: 9.0,
            w_rad_s: 9.0,
        });
        let stop = Arc::new(AtomicBool::new(false));
        let server = {
            let stop = stop.clone();
            std::thread::spawn(move || serve(listener, &spec, TOKEN, &*clock, &mut w, &stop))
        };
        (addr, r, stop, server)
    }

    /// The robot end over loopback: valid lines become the command, a bad line is dropped
    /// and counted, silence longer than the timeout stops the robot until the next line, a
    /// closed connection stops it, and a second station is served after the first.
    #[test]
    fn robot_end_follows_lines_and_stops_on_silence_and_loss() {
        let (addr, mut r, stop, server) = start(spec(100, 5000), Arc::new(MonotonicClock::new()));
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        let go = Command {
            v_m_s: 0.2,
            w_rad_s: 0.1,
        };
        let mut station = logged_in(addr);
        station.write_all(encode_line(go).as_bytes()).unwrap();
        assert_eq!(wait_for(&mut r, |c| *c == go), go);
        // A bad line and an overlong one change nothing (each counted once); then silence
        // (> 100 ms) stops the robot.
        station.write_all(b"forward please\n").unwrap();
        station.write_all(&[b'7'; 3 * MAX_LINE_BYTES]).unwrap();
        station.write_all(b"\n").unwrap();
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        let turn = Command {
            v_m_s: 0.0,
            w_rad_s: -0.3,
        };
        station.write_all(encode_line(turn).as_bytes()).unwrap();
        assert_eq!(wait_for(&mut r, |c| *c == turn), turn);
        drop(station);
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        let mut second = logged_in(addr);
        second.write_all(encode_line(go).as_bytes()).unwrap();
        assert_eq!(wait_for(&mut r, |c| *c == go), go);
        drop(second);
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        stop.store(true, Ordering::Relaxed);
        let stats = server.join().unwrap();
        assert_eq!(stats.connections, 2);
        assert_eq!(stats.lines, 3);
        assert_eq!(stats.malformed, 2);
        assert!(stats.timeouts >= 1, "{stats:?}");
    }

    /// A station that connects and then only babbles (bad lines, no valid one) or stays
    /// silent loses the one station slot after the idle time, and a station waiting
    /// behind it is served.
    #[test]
    fn an_idle_or_babbling_station_loses_the_slot() {
        let (addr, mut r, stop, server) = start(spec(100, 300), Arc::new(MonotonicClock::new()));
        let mut babbler = logged_in(addr);
        babbler.write_all(b"0.100 0.0\n").unwrap();
        let go = Command {
            v_m_s: 0.1,
            w_rad_s: 0.0,
        };
        assert_eq!(wait_for(&mut r, |c| *c == go), go);
        let t0 = std::time::Instant::now();
        let mut waiting = logged_in(addr);
        let turn = Command {
            v_m_s: 0.0,
            w_rad_s: 0.2,
        };
        // The waiting station sends all along; only once it is served does it drive.
        let mut served = false;
        while t0.elapsed() < Duration::from_secs(3) {
            let _ = babbler.write_all(b"nan nan\n");
            waiting.write_all(encode_line(turn).as_bytes()).unwrap();
            if r.latest().value == turn {
                served = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(served, "the waiting station was never served");
        assert!(
            t0.elapsed() >= Duration::from_millis(250),
            "{:?}",
            t0.elapsed()
        );
        // Silent from here: stopped after the 100 ms timeout, closed after the idle time.
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        waiting
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let mut buf = [0u8; 8];
        let closed = match std::io::Read::read(&mut waiting, &mut buf) {
            Ok(n) => n == 0,
            Err(e) => e.kind() == std::io::ErrorKind::ConnectionReset,
        };
        assert!(closed, "the silent station kept its connection");
        drop(babbler);
        stop.store(true, Ordering::Relaxed);
        let stats = server.join().unwrap();
        assert_eq!((stats.connections, stats.idle_drops), (2, 2), "{stats:?}");
    }

    /// `serve` itself fed random bytes and lines over loopback for a few seconds of wall
    /// time (minutes of its simulated clock): whatever it publishes, as the control tick
    /// reads it, is non-zero only if a valid line, complete and fresh on arrival, produced
    /// it — stamped no earlier than that line's first byte was sent — within 300 ms.
    #[test]
    fn serve_never_publishes_motion_without_a_fresh_valid_line() {
        use rand::{Rng, SeedableRng};
        let clock = SimClock::new();
        let (addr, r, stop, server) = start(spec(300, 5000), Arc::new(clock.clone()));
        let mut policy = TeleopPolicy::streamed(r);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
        let mut runner = proptest::test_runner::TestRunner::deterministic();
        let piece = piece();
        let mut station = logged_in(addr);
        let mut sent = Sent::default();
        let (mut moving, mut steps) = (0u64, 0u64);
        let t0 = std::time::Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            steps += 1;
            // A valid line now and then, whole, so the station never goes idle.
            let bytes = if steps % 8 == 0 {
                b"\n0.250 -0.1000\n".to_vec()
            } else {
                piece.new_tree(&mut runner).unwrap().current()
            };
            let cut = rng.random_range(0..=bytes.len());
            for chunk in [&bytes[..cut], &bytes[cut..]] {
                clock.advance(rng.random_range(0.0..0.05));
                sent.push(chunk, clock.now_s());
                station.write_all(chunk).unwrap();
                if rng.random_bool(0.3) {
                    std::thread::sleep(Duration::from_millis(1));
                }
                let now_s = clock.now_s();
                let c = policy.command_at(now_s);
                if c != Command::STOP {
                    moving += 1;
                    let stamp_s = policy.issued_s(now_s);
                    assert!(now_s - stamp_s <= MAX_STREAMED_COMMAND_AGE_S);
                    assert!(
                        sent.produced(c, stamp_s, false),
                        "{c:?} stamped {stamp_s} at {now_s}"
                    );
                }
            }
        }
        stop.store(true, Ordering::Relaxed);
        let stats = server.join().unwrap();
        assert_eq!((stats.connections, stats.idle_drops), (1, 0), "{stats:?}");
        assert!(clock.now_s() > 10.0, "{} s simulated", clock.now_s());
        assert!(
            moving > 50 && stats.lines > 100,
            "{moving} moving of {steps}; {stats:?}"
        );
    }
}
