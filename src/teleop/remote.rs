//! Remote teleoperation with a steering wheel and an accelerator pedal (SPEC §5, thesis
//! §4.2.1): the teacher sits at another PC, turns the wheel and presses the pedal; the robot
//! drives with what arrives over TCP and stops when it stops arriving.
//!
//! Two ends:
//! - the **station** (`omnipilot wheel --device /dev/input/eventN --connect ROBOT:8200`)
//!   reads the wheel set's evdev events (parsed as in [`super::joystick`]), maps them to a
//!   command ([`WheelSpec::command`]: a 60° steering angle is the maximum turn rate, the
//!   first 5° are a dead zone, the pedal sets v from 0 to `v_max`) and sends it as one text
//!   line every 50 ms, reconnecting every second while the robot is unreachable;
//! - the **robot** (`omnipilot run --teleop remote:0.0.0.0:8200[,timeout=MS]`) listens,
//!   serves one station at a time, and publishes each valid line as the teleoperation
//!   command ([`serve`]). A line that does not parse (or holds a non-finite or negative
//!   speed) is dropped and counted. No valid line for `timeout` (default 300 ms, six
//!   station periods) or a lost connection publishes a stop, which stands until the next
//!   valid line. Every command still passes the safety layer on the robot (its sonar stop
//!   is the thesis's "sonar based stop behavior").
//!
//! Wire format, one command per line (UTF-8, `\n`-terminated): `V_M_S W_RAD_S`, two decimal
//! numbers separated by a space, e.g. `0.250 -0.1745`. ω is positive to the left.
//!
//! The teacher's view (`,view=PORT`): the robot also serves its camera image with every
//! sonar echo drawn in (a ray from the transducer to the echo, red within 0.5 m) as an
//! MJPEG stream over HTTP, `http://ROBOT:PORT/`, which any browser at the station shows.
//! It is the run's recorded image tap (`camera.record_image_hz`, 5 Hz by default), so it
//! needs `--camera` and the recording (on unless `--no-record`). The thesis's bird's-eye
//! alternative is not built. The brake pedal is not read (releasing the accelerator and
//! the safety layer stop the robot).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::joystick::{EventAssembler, EventRead, InputEvent, EV_ABS};
use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;

/// Steering angle at which the turn rate reaches its maximum (thesis: 60°).
pub const FULL_TURN_DEG: f64 = 60.0;
/// Steering angle below which the robot does not turn (thesis: 5°).
pub const DEAD_ZONE_DEG: f64 = 5.0;
/// Longest wire line accepted; a longer one is dropped (and counted) up to its newline.
pub const MAX_LINE_BYTES: usize = 128;
/// Period at which the station sends its command.
pub const SEND_PERIOD: Duration = Duration::from_millis(50);

/// How the station reads its wheel set. Defaults are those of the common Logitech wheels
/// under Linux (wheel ABS_X 0..16383 over 900° of lock, accelerator ABS_Z reading 255
/// released and 0 pressed); other sets give their codes and ranges.
#[derive(Debug, Clone, PartialEq)]
pub struct WheelSpec {
    pub device: PathBuf,
    /// evdev ABS code of the wheel and its raw range, left end first.
    pub wheel_axis: u16,
    pub wheel_range: (i32, i32),
    /// Lock to lock, degrees: the raw range spans this many degrees of wheel rotation.
    pub lock_deg: f64,
    /// evdev ABS code of the accelerator and its raw value released and fully pressed.
    pub pedal_axis: u16,
    pub pedal_released: i32,
    pub pedal_pressed: i32,
    /// Full pedal, m/s; full turn, rad/s.
    pub v_max_m_s: f64,
    pub w_max_rad_s: f64,
}

impl WheelSpec {
    /// The defaults for `device` (see the type's docs): v up to 0.3 m/s, ω up to 30 °/s.
    pub fn new(device: PathBuf) -> Self {
        Self {
            device,
            wheel_axis: 0x00,
            wheel_range: (0, 16383),
            lock_deg: 900.0,
            pedal_axis: 0x02,
            pedal_released: 255,
            pedal_pressed: 0,
            v_max_m_s: 0.3,
            w_max_rad_s: 30f64.to_radians(),
        }
    }

    /// Checks the ranges; the error names the option.
    pub fn validate(&self) -> Result<(), String> {
        if self.wheel_range.0 >= self.wheel_range.1 {
            return Err(format!(
                "--wheel-range {}:{}: the left end must be below the right end",
                self.wheel_range.0, self.wheel_range.1
            ));
        }
        if self.pedal_released == self.pedal_pressed {
            return Err(format!(
                "--pedal-range {}:{}: released and pressed must differ",
                self.pedal_released, self.pedal_pressed
            ));
        }
        if !(self.lock_deg.is_finite() && self.lock_deg > 2.0 * FULL_TURN_DEG) {
            return Err(format!(
                "--lock-deg {}: must exceed {} (twice the full-turn angle)",
                self.lock_deg,
                2.0 * FULL_TURN_DEG
            ));
        }
        if !(self.v_max_m_s.is_finite() && self.v_max_m_s >= 0.0) {
            return Err(format!(
                "--v {}: must be a non-negative speed",
                self.v_max_m_s
            ));
        }
        if !(self.w_max_rad_s.is_finite() && self.w_max_rad_s >= 0.0) {
            return Err("--w: must be a non-negative turn rate".into());
        }
        Ok(())
    }

    /// Steering angle of a raw wheel value, degrees, positive to the right (raw values
    /// above the centre).
    pub fn steering_deg(&self, raw: i32) -> f64 {
        let (lo, hi) = (self.wheel_range.0 as f64, self.wheel_range.1 as f64);
        let x = ((raw as f64 - 0.5 * (lo + hi)) / (0.5 * (hi - lo))).clamp(-1.0, 1.0);
        x * 0.5 * self.lock_deg
    }

    /// Pedal travel of a raw value, 0 (released) to 1 (pressed).
    pub fn pedal(&self, raw: i32) -> f64 {
        let span = (self.pedal_pressed - self.pedal_released) as f64;
        ((raw - self.pedal_released) as f64 / span).clamp(0.0, 1.0)
    }

    /// The command of a wheel and pedal state: ω grows linearly from 0 at the 5° dead zone
    /// to the maximum at 60°, turning left for a wheel turned left; v follows the pedal.
    pub fn command(&self, state: &WheelState) -> Command {
        let angle_deg = state.wheel_raw.map_or(0.0, |r| self.steering_deg(r));
        let turn =
            ((angle_deg.abs() - DEAD_ZONE_DEG) / (FULL_TURN_DEG - DEAD_ZONE_DEG)).clamp(0.0, 1.0);
        Command {
            v_m_s: state.pedal_raw.map_or(0.0, |r| self.pedal(r)) * self.v_max_m_s,
            w_rad_s: -angle_deg.signum() * turn * self.w_max_rad_s,
        }
    }
}

/// The wheel and pedal as the events left them (`None` until the first event: a pedal
/// never touched reads released, a wheel never touched reads centred).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WheelState {
    pub wheel_raw: Option<i32>,
    pub pedal_raw: Option<i32>,
}

impl WheelState {
    pub fn apply(&mut self, spec: &WheelSpec, e: InputEvent) {
        if e.kind != EV_ABS {
            return;
        }
        if e.code == spec.wheel_axis {
            self.wheel_raw = Some(e.value);
        } else if e.code == spec.pedal_axis {
            self.pedal_raw = Some(e.value);
        }
    }
}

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

/// The latest view frame (JPEG) with its sequence number, shared by the run loop that
/// encodes it and the HTTP clients that stream it.
#[derive(Debug, Default)]
pub struct ViewFeed {
    latest: std::sync::Mutex<(u64, std::sync::Arc<Vec<u8>>)>,
}

impl ViewFeed {
    pub fn publish(&self, jpeg: Vec<u8>) {
        let mut l = self.latest.lock().expect("view feed");
        *l = (l.0 + 1, std::sync::Arc::new(jpeg));
    }

    /// The newest frame if it is newer than `seen`.
    pub fn newer_than(&self, seen: u64) -> Option<(u64, std::sync::Arc<Vec<u8>>)> {
        let l = self.latest.lock().expect("view feed");
        (l.0 > seen).then(|| (l.0, l.1.clone()))
    }
}

/// Draws each sonar echo into an omnidirectional frame: a ray on the floor from the
/// transducer along its axis to the echo (capped at `max_range_m`, not drawn without an
/// echo), red within 0.5 m, yellow beyond. `ranges_m[k]` is transducer k's echo or `None`.
pub fn draw_sonar(
    img: &mut image::RgbImage,
    rig: &crate::omni::OmniRig,
    ranges_m: &[Option<f64>],
    max_range_m: f64,
) {
    use crate::robot::params::SONAR_MOUNTS;
    let (w, h) = (img.width() as f64, img.height() as f64);
    for (m, r) in SONAR_MOUNTS.iter().zip(ranges_m) {
        let Some(r) = r.filter(|r| r.is_finite() && *r >= 0.0) else {
            continue;
        };
        let colour = if r < 0.5 {
            [255, 40, 40]
        } else {
            [255, 230, 0]
        };
        let (sin, cos) = m.heading_rad().sin_cos();
        let end_m = r.min(max_range_m);
        let steps = (end_m / 0.01).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let d = end_m * k as f64 / steps as f64;
            let p = crate::geom::Vec2::new(m.x_m + d * cos, m.y_m + d * sin);
            let (row, col) = rig.pixel_of_floor_point(p);
            let (row, col) = (row.round(), col.round());
            if row >= 0.0 && col >= 0.0 && row < h && col < w {
                img.put_pixel(col as u32, row as u32, image::Rgb(colour));
            }
        }
    }
}

/// Serves the teacher's view on `listener` until `stop`: every HTTP client (one thread
/// each) gets the feed as `multipart/x-mixed-replace` JPEG parts, a new part whenever the
/// feed has a new frame.
pub fn serve_view(
    listener: TcpListener,
    feed: std::sync::Arc<ViewFeed>,
    stop: std::sync::Arc<AtomicBool>,
) {
    if listener.set_nonblocking(true).is_err() {
        return;
    }
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let (feed, stop) = (feed.clone(), stop.clone());
                let spawned = std::thread::Builder::new()
                    .name("teleop-view".into())
                    .spawn(move || {
                        let _ = stream_view(stream, &feed, &stop);
                    });
                if let Err(e) = spawned {
                    tracing::warn!("teleop view client: {e}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// One view client: reads its request header, then streams parts until it goes away.
fn stream_view(stream: TcpStream, feed: &ViewFeed, stop: &AtomicBool) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut header = String::new();
    loop {
        header.clear();
        if reader.read_line(&mut header)? == 0 || header.trim().is_empty() {
            break;
        }
    }
    let mut out = stream;
    out.write_all(
        b"HTTP/1.0 200 OK\r\nCache-Control: no-cache\r\n\
          Content-Type: multipart/x-mixed-replace; boundary=omnipilot\r\n\r\n",
    )?;
    let mut seen = 0;
    while !stop.load(Ordering::Relaxed) {
        match feed.newer_than(seen) {
            Some((seq, jpeg)) => {
                seen = seq;
                write!(
                    out,
                    "--omnipilot\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                    jpeg.len()
                )?;
                out.write_all(&jpeg)?;
                out.write_all(b"\r\n")?;
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    Ok(())
}

/// The station: reads `device` on a thread, sends the command every [`SEND_PERIOD`] to
/// `robot` (reconnecting every second), and prints the command and link state on stderr
/// once a second. Runs until `stop` or the device fails (then it sends a stop and returns
/// the error).
pub fn run_station(
    spec: &WheelSpec,
    device: impl Read + Send + 'static,
    robot: &str,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let state = std::sync::Arc::new(std::sync::Mutex::new((WheelState::default(), None)));
    {
        let (state, spec) = (state.clone(), spec.clone());
        std::thread::Builder::new()
            .name("wheel".into())
            .spawn(move || read_wheel(device, &spec, &state))?;
    }
    let mut link: Option<TcpStream> = None;
    let mut next_connect = std::time::Instant::now();
    let mut next_status = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let (wheel, failure) = *state.lock().expect("wheel state");
        let command = if failure.is_some() {
            Command::STOP
        } else {
            spec.command(&wheel)
        };
        if link.is_none() && std::time::Instant::now() >= next_connect {
            next_connect = std::time::Instant::now() + Duration::from_secs(1);
            link = connect(robot);
        }
        if let Some(s) = &mut link {
            if s.write_all(encode_line(command).as_bytes()).is_err() {
                link = None;
            }
        }
        if let Some(kind) = failure {
            anyhow::bail!(
                "wheel device {}: {kind}; sent a stop",
                spec.device.display()
            );
        }
        if std::time::Instant::now() >= next_status {
            next_status += Duration::from_secs(1);
            eprintln!(
                "v {:.2} m/s, ω {:+.1} °/s, robot {}",
                command.v_m_s,
                command.w_rad_s.to_degrees(),
                if link.is_some() {
                    "connected"
                } else {
                    "unreachable"
                }
            );
        }
        std::thread::sleep(SEND_PERIOD);
    }
    if let Some(s) = &mut link {
        let _ = s.write_all(encode_line(Command::STOP).as_bytes());
    }
    Ok(())
}

/// A link to the robot, or `None` if it does not answer within half a second. Writes time
/// out too, so a robot that stops reading cannot stall the station.
fn connect(robot: &str) -> Option<TcpStream> {
    let timeout = Duration::from_millis(500);
    let link = robot
        .to_socket_addrs()
        .ok()?
        .find_map(|addr| TcpStream::connect_timeout(&addr, timeout).ok())?;
    let _ = link.set_nodelay(true);
    link.set_write_timeout(Some(timeout)).ok()?;
    Some(link)
}

/// The station's device reader: applies every event to the shared state; a read error is
/// recorded there (the sender then stops the robot). End of file (a replayed event file)
/// leaves the last state standing.
fn read_wheel(
    mut device: impl Read,
    spec: &WheelSpec,
    state: &std::sync::Mutex<(WheelState, Option<std::io::ErrorKind>)>,
) {
    let mut events = EventAssembler::default();
    loop {
        match events.read_from(&mut device) {
            Ok(EventRead::EndOfFile) => std::thread::sleep(Duration::from_millis(20)),
            Ok(EventRead::Partial) => {}
            Ok(EventRead::Event(e)) => state.lock().expect("wheel state").0.apply(spec, e),
            Err(e) => {
                state.lock().expect("wheel state").1 = Some(e.kind());
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn abs(code: u16, value: i32) -> InputEvent {
        InputEvent {
            kind: EV_ABS,
            code,
            value,
        }
    }

    /// The thesis's mapping against hand values: 900° of lock over 0..16383, so one raw
    /// step is 900/16383 degrees; 5° dead zone, full turn at 60°, pedal inverted.
    #[test]
    fn wheel_and_pedal_map_to_the_thesis_command() {
        let spec = WheelSpec::new("/dev/null".into());
        let centre = 16383.0 / 2.0;
        let raw_at = |deg: f64| (centre + deg / 450.0 * centre).round() as i32;
        let mut s = WheelState::default();
        assert_eq!(spec.command(&s), Command::STOP, "untouched set: stop");
        s.apply(&spec, abs(spec.wheel_axis, raw_at(4.0)));
        assert_eq!(spec.command(&s).w_rad_s, 0.0, "inside the 5° dead zone");
        // 32.5° right: halfway from 5° to 60° → half the maximum, turning right (ω < 0).
        s.apply(&spec, abs(spec.wheel_axis, raw_at(32.5)));
        let w = spec.command(&s).w_rad_s;
        let expected = -0.5 * 30f64.to_radians();
        // One raw step is 0.055°, i.e. 0.1 % of the 55° ramp.
        assert!(
            (w - expected).abs() < 1e-3 * 30f64.to_radians(),
            "{w} vs {expected}"
        );
        s.apply(&spec, abs(spec.wheel_axis, raw_at(-90.0)));
        assert_eq!(
            spec.command(&s).w_rad_s,
            30f64.to_radians(),
            "beyond 60° left: max"
        );
        s.apply(&spec, abs(spec.wheel_axis, 0));
        assert!((spec.steering_deg(0) + 450.0).abs() < 1e-9);
        // Pedal 255 released … 0 pressed: 64 is (255 − 64)/255 of the travel.
        s.apply(&spec, abs(spec.pedal_axis, 64));
        let v = spec.command(&s).v_m_s;
        assert!((v - 0.3 * 191.0 / 255.0).abs() < 1e-12, "{v}");
        s.apply(&spec, abs(spec.pedal_axis, 300));
        assert_eq!(spec.command(&s).v_m_s, 0.0, "beyond released clamps to 0");
        // Other axes and keys change nothing.
        let before = s;
        s.apply(&spec, abs(0x05, 17));
        s.apply(
            &spec,
            InputEvent {
                kind: crate::teleop::joystick::EV_KEY,
                code: spec.wheel_axis,
                value: 1,
            },
        );
        assert_eq!(s, before);
    }

    #[test]
    fn wheel_options_are_checked_by_name() {
        let ok = WheelSpec::new("/d".into());
        assert!(ok.validate().is_ok());
        for (bad, says) in [
            (
                WheelSpec {
                    wheel_range: (5, 5),
                    ..ok.clone()
                },
                "--wheel-range",
            ),
            (
                WheelSpec {
                    pedal_pressed: 255,
                    ..ok.clone()
                },
                "--pedal-range",
            ),
            (
                WheelSpec {
                    lock_deg: 90.0,
                    ..ok.clone()
                },
                "--lock-deg",
            ),
            (
                WheelSpec {
                    v_max_m_s: -1.0,
                    ..ok.clone()
                },
                "--v",
            ),
        ] {
            let err = bad.validate().unwrap_err();
            assert!(err.contains(says), "{err}");
        }
    }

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

    /// The station end over loopback, from a replayed event file: the robot end receives
    /// the mapped command; when the device fails the station sends a stop and returns the
    /// error.
    #[test]
    fn station_sends_the_mapped_command_and_a_stop_when_the_wheel_fails() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let spec = WheelSpec::new("/replayed".into());
        // Wheel full left, pedal fully pressed; then the device fails after a while.
        struct Replay(Vec<u8>, usize, std::time::Instant);
        impl Read for Replay {
            fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
                if self.1 < self.0.len() {
                    let n = out.len().min(self.0.len() - self.1);
                    out[..n].copy_from_slice(&self.0[self.1..self.1 + n]);
                    self.1 += n;
                    return Ok(n);
                }
                if self.2.elapsed() > Duration::from_millis(400) {
                    return Err(std::io::Error::other("unplugged"));
                }
                Ok(0)
            }
        }
        let mut bytes = Vec::new();
        bytes.extend(abs(spec.wheel_axis, 0).to_bytes());
        bytes.extend(abs(spec.pedal_axis, 0).to_bytes());
        let device = Replay(bytes, 0, std::time::Instant::now());
        let stop = AtomicBool::new(false);
        let station = std::thread::scope(|s| {
            let h = s.spawn(|| run_station(&spec, device, &addr, &stop));
            let (conn, _) = listener.accept().unwrap();
            let mut lines = BufReader::new(conn).lines();
            let full = Command {
                v_m_s: 0.3,
                w_rad_s: 30f64.to_radians(),
            };
            let mut got = Vec::new();
            for l in lines.by_ref() {
                let c = parse_line(&l.unwrap()).unwrap();
                got.push(c);
                if got.len() > 200 {
                    break;
                }
            }
            let first_full = got.iter().position(|c| (c.v_m_s - full.v_m_s).abs() < 1e-4);
            assert!(first_full.is_some(), "{got:?}");
            assert!((got[first_full.unwrap()].w_rad_s - full.w_rad_s).abs() < 1e-4);
            assert_eq!(got.last(), Some(&Command::STOP), "{got:?}");
            h.join().unwrap()
        });
        let err = station.unwrap_err().to_string();
        assert!(err.contains("sent a stop"), "{err}");
    }

    /// The view over loopback as a browser sees it: the HTTP response is a multipart
    /// stream whose parts are the published JPEGs, byte for byte, newest first after a
    /// client connects.
    #[test]
    fn the_view_streams_the_published_frames_as_mjpeg() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let feed = std::sync::Arc::new(ViewFeed::default());
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        feed.publish(b"first".to_vec());
        let server = {
            let (feed, stop) = (feed.clone(), stop.clone());
            std::thread::spawn(move || serve_view(listener, feed, stop))
        };
        let mut client = TcpStream::connect(addr).unwrap();
        client
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        client
            .write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
            .unwrap();
        let mut reader = BufReader::new(client);
        let read_line = |reader: &mut BufReader<TcpStream>| {
            let mut l = String::new();
            reader.read_line(&mut l).unwrap();
            l
        };
        assert_eq!(read_line(&mut reader), "HTTP/1.0 200 OK\r\n");
        let mut content_type = String::new();
        loop {
            let l = read_line(&mut reader);
            if l == "\r\n" {
                break;
            }
            if l.to_ascii_lowercase().starts_with("content-type:") {
                content_type = l;
            }
        }
        assert!(content_type.contains("multipart/x-mixed-replace; boundary=omnipilot"));
        let part = |reader: &mut BufReader<TcpStream>| -> Vec<u8> {
            let mut l = String::new();
            let mut len = None;
            loop {
                l.clear();
                reader.read_line(&mut l).unwrap();
                if l == "\r\n" && len.is_some() {
                    break;
                }
                if let Some(v) = l.strip_prefix("Content-Length: ") {
                    len = Some(v.trim().parse::<usize>().unwrap());
                }
            }
            let mut body = vec![0u8; len.unwrap()];
            reader.read_exact(&mut body).unwrap();
            body
        };
        assert_eq!(part(&mut reader), b"first");
        feed.publish(b"second frame".to_vec());
        assert_eq!(part(&mut reader), b"second frame");
        stop.store(true, Ordering::Relaxed);
        server.join().unwrap();
    }

    /// Sonar rays land where the calibration puts the floor points: on the shipped rig,
    /// transducer 3's echo at 1 m colours the pixel of the floor point 0.5 m along its axis
    /// yellow and a red ray marks an echo at 0.3 m; no echo draws nothing.
    #[test]
    fn sonar_rays_follow_the_calibration() {
        use crate::robot::params::SONAR_MOUNTS;
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480");
        let rig = crate::omni::OmniRig::load(&dir.join("rig.toml")).unwrap();
        let blank = image::RgbImage::new(640, 480);
        let mut img = blank.clone();
        let mut ranges = [None; 16];
        draw_sonar(&mut img, &rig, &ranges, 3.0);
        assert_eq!(img, blank, "no echo, no ray");
        ranges[3] = Some(1.0);
        ranges[12] = Some(0.3);
        draw_sonar(&mut img, &rig, &ranges, 3.0);
        let at = |k: usize, d: f64| {
            let m = SONAR_MOUNTS[k];
            let (s, c) = m.heading_rad().sin_cos();
            let (row, col) =
                rig.pixel_of_floor_point(crate::geom::Vec2::new(m.x_m + d * c, m.y_m + d * s));
            img.get_pixel(col.round() as u32, row.round() as u32).0
        };
        assert_eq!(at(3, 0.5), [255, 230, 0]);
        assert_eq!(at(12, 0.2), [255, 40, 40]);
        assert_eq!(at(3, 1.5), [0, 0, 0], "nothing beyond the echo");
    }
}
