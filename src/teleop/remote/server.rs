//! The robot's end of remote teleoperation (`omnipilot run --teleop
//! remote:0.0.0.0:8200[,timeout=MS][,view=PORT]`): it listens, serves one station at a time
//! and publishes each valid line as the teleoperation command ([`serve`]).
//!
//! Wire format, one command per line (UTF-8, `\n`-terminated): `V_M_S W_RAD_S`, two decimal
//! numbers separated by a space, e.g. `0.250 -0.1745`; ω is positive to the left. A line that
//! does not parse, holds a non-finite or negative speed, or is longer than
//! [`MAX_LINE_BYTES`] is dropped and counted. No valid line for `timeout` (default 300 ms,
//! six station periods) or a lost connection publishes a stop, which stands until the next
//! valid line: the robot stops when the commands stop arriving. Every command still passes
//! the safety layer (its sonar stop is the thesis's "sonar based stop behavior").

use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;

/// Longest wire line accepted; a longer one is dropped (and counted) up to its newline.
pub const MAX_LINE_BYTES: usize = 128;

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
    pub timeout: Duration,
    /// Where the teacher's view is served (the listen address with this port).
    pub view: Option<SocketAddr>,
}

impl RemoteSpec {
    pub fn parse(text: &str) -> Result<Self, String> {
        let usage = "expected remote:ADDR:PORT[,timeout=MS][,view=PORT], e.g. remote:0.0.0.0:8200";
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
        let mut timeout = Duration::from_millis(300);
        let mut view = None;
        for p in parts {
            match p.split_once('=') {
                Some(("timeout", v)) => {
                    let ms: u64 = v
                        .parse()
                        .ok()
                        .filter(|&ms| ms >= 1)
                        .ok_or_else(|| format!("--teleop timeout={v:?}: milliseconds ≥ 1"))?;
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
                _ => {
                    return Err(format!(
                        "--teleop: unknown option {p:?} (allowed: timeout=, view=)"
                    ))
                }
            }
        }
        Ok(Self {
            listen,
            timeout,
            view,
        })
    }
}

/// What the robot end saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RemoteStats {
    pub connections: u64,
    /// Valid command lines.
    pub lines: u64,
    /// Lines dropped: not two numbers, non-finite, negative speed, not UTF-8.
    pub malformed: u64,
    /// Times no valid line arrived within the timeout (each published a stop).
    pub timeouts: u64,
}

/// Serves stations on `listener` until `stop`, one at a time, publishing their commands
/// (and a stop at start, on every timeout and on every lost connection).
pub fn serve(
    listener: TcpListener,
    spec: &RemoteSpec,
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
                serve_station(stream, spec, clock, commands, stop, &mut stats);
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

/// One station's connection, until it closes, fails or `stop`.
fn serve_station(
    stream: TcpStream,
    spec: &RemoteSpec,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &AtomicBool,
    stats: &mut RemoteStats,
) {
    if stream.set_nonblocking(false).is_err()
        || stream.set_read_timeout(Some(spec.timeout)).is_err()
    {
        return;
    }
    let _ = stream.set_nodelay(true);
    let mut reader = BufReader::new(stream);
    let mut line = Vec::with_capacity(MAX_LINE_BYTES);
    // Whether the last published command came from a valid line (a timeout publishes one
    // stop, not one per timeout period), and whether the rest of an overlong line is
    // being skipped.
    let (mut live, mut discarding) = (false, false);
    while !stop.load(Ordering::Relaxed) {
        // At most MAX_LINE_BYTES are buffered: bytes without a newline cannot fill memory.
        let room = (MAX_LINE_BYTES - line.len()) as u64;
        match (&mut reader).take(room).read_until(b'\n', &mut line) {
            Ok(0) => return,
            Ok(_) if line.last() == Some(&b'\n') => {
                if discarding {
                    discarding = false;
                } else {
                    match std::str::from_utf8(&line).ok().and_then(parse_line) {
                        Some(c) => {
                            stats.lines += 1;
                            commands.publish(c, clock.now_s());
                            live = true;
                        }
                        None => stats.malformed += 1,
                    }
                }
                line.clear();
            }
            Ok(_) if line.len() >= MAX_LINE_BYTES => {
                if !discarding {
                    stats.malformed += 1;
                    discarding = true;
                }
                line.clear();
            }
            // End of stream after a partial line: the next read returns 0.
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if live {
                    stats.timeouts += 1;
                    commands.publish(Command::STOP, clock.now_s());
                    live = false;
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::sync::atomic::AtomicBool;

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
            "0.1 inf",
        ] {
            assert_eq!(parse_line(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn remote_spec_parses_and_names_bad_options() {
        let s = RemoteSpec::parse("remote:127.0.0.1:8200,timeout=150").unwrap();
        assert_eq!(s.listen, "127.0.0.1:8200".parse().unwrap());
        assert_eq!(s.timeout, Duration::from_millis(150));
        assert_eq!(s.view, None);
        let d = RemoteSpec::parse("remote:0.0.0.0:8200,view=8201").unwrap();
        assert_eq!(d.timeout, Duration::from_millis(300));
        assert_eq!(d.view, Some("0.0.0.0:8201".parse().unwrap()));
        for (bad, says) in [
            ("wheel:1", "expected remote:"),
            ("remote:nowhere", "not an address"),
            ("remote:127.0.0.1:1,timeout=0", "timeout="),
            ("remote:127.0.0.1:1,fast", "unknown option"),
            ("remote:127.0.0.1:1,view=1", "other than the command port"),
            ("remote:127.0.0.1:1,view=http", "view="),
        ] {
            let err = RemoteSpec::parse(bad).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    /// Polls `r` until `pred` holds (≤ 2 s of wall time: the server runs on real sockets).
    fn wait_for(
        r: &mut crate::slot::SlotReader<Command>,
        pred: impl Fn(&Command) -> bool,
    ) -> Command {
        let t0 = std::time::Instant::now();
        loop {
            let c = r.latest().value;
            if pred(&c) || t0.elapsed() > Duration::from_secs(2) {
                return c;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The robot end over loopback: valid lines become the command, a bad line is dropped
    /// and counted, silence longer than the timeout stops the robot until the next line, a
    /// closed connection stops it, and a second station is served after the first.
    #[test]
    fn robot_end_follows_lines_and_stops_on_silence_and_loss() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let spec = RemoteSpec {
            listen: listener.local_addr().unwrap(),
            timeout: Duration::from_millis(100),
            view: None,
        };
        let (mut w, mut r) = crate::slot::latest_slot(Command {
            v_m_s: 9.0,
            w_rad_s: 9.0,
        });
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let server = {
            let (spec, stop) = (spec.clone(), stop.clone());
            std::thread::spawn(move || {
                let clock = crate::clock::SimClock::new();
                serve(listener, &spec, &clock, &mut w, &stop)
            })
        };
        assert_eq!(wait_for(&mut r, |c| *c == Command::STOP), Command::STOP);
        let go = Command {
            v_m_s: 0.2,
            w_rad_s: 0.1,
        };
        let mut station = TcpStream::connect(spec.listen).unwrap();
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
        let mut second = TcpStream::connect(spec.listen).unwrap();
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
}
