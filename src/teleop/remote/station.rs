//! The teacher's end of remote teleoperation (`omnipilot wheel --device /dev/input/eventN
//! --connect ROBOT:8200`, thesis §4.2.1): it reads a steering wheel and accelerator pedal's
//! evdev events (parsed as in [`crate::teleop::joystick`]), maps them to a command
//! ([`WheelSpec::command`]: a 60° steering angle is the maximum turn rate, the first 5° are a
//! dead zone, the pedal sets v from 0 to `v_max`) and sends it as one wire line
//! ([`encode_line`]) every [`SEND_PERIOD`] (50 ms), reconnecting every second while the
//! robot is unreachable; each connection starts with `AUTH <token>` (the robot's secret,
//! `--token-file`). A failing device sends a stop. The brake pedal is not read:
//! releasing the accelerator and the robot's safety layer stop the robot.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::server::encode_line;
use crate::motion::Command;
use crate::teleop::joystick::{EventAssembler, EventRead, InputEvent, EV_ABS};

/// Steering angle at which the turn rate reaches its maximum (thesis: 60°).
pub const FULL_TURN_DEG: f64 = 60.0;
/// Steering angle below which the robot does not turn (thesis: 5°).
pub const DEAD_ZONE_DEG: f64 = 5.0;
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
        wheel_command(
            state.wheel_raw.map_or(0.0, |r| self.steering_deg(r)),
            state.pedal_raw.map_or(0.0, |r| self.pedal(r)),
            0.0,
            self.v_max_m_s,
            self.w_max_rad_s,
        )
    }
}

/// The command of a steering angle (degrees, positive to the right) and the accelerator's
/// and brake's travel (0..1), for every wheel station (this one and the browser's): ω grows
/// linearly from 0 at the 5° dead zone to `w_max_rad_s` at 60°, turning left for a wheel
/// turned left; v is the accelerator's share of `v_max_m_s`, scaled down by the brake to 0
/// at full travel. Non-finite inputs read as rest.
pub fn wheel_command(
    angle_deg: f64,
    accel: f64,
    brake: f64,
    v_max_m_s: f64,
    w_max_rad_s: f64,
) -> Command {
    let rest = |x: f64| {
        if x.is_finite() {
            x.clamp(0.0, 1.0)
        } else {
            0.0
        }
    };
    let angle_deg = if angle_deg.is_finite() {
        angle_deg
    } else {
        0.0
    };
    let turn =
        ((angle_deg.abs() - DEAD_ZONE_DEG) / (FULL_TURN_DEG - DEAD_ZONE_DEG)).clamp(0.0, 1.0);
    Command {
        v_m_s: rest(accel) * (1.0 - rest(brake)) * v_max_m_s,
        w_rad_s: -angle_deg.signum() * turn * w_max_rad_s,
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

/// The station: reads `device` on a thread, sends the command every [`SEND_PERIOD`] to
/// `robot` (reconnecting every second), and prints the command and link state on stderr
/// once a second. Runs until `stop` or the device fails (then it sends a stop and returns
/// the error).
pub fn run_station(
    spec: &WheelSpec,
    device: impl Read + Send + 'static,
    robot: &str,
    token: &str,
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
            link = connect(robot, token);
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

/// A link to the robot, logged in with `token` (the first line, `AUTH <token>`), or `None`
/// if it does not answer within half a second. Writes time out too, so a robot that stops
/// reading cannot stall the station.
fn connect(robot: &str, token: &str) -> Option<TcpStream> {
    let timeout = Duration::from_millis(500);
    let link = robot
        .to_socket_addrs()
        .ok()?
        .find_map(|addr| TcpStream::connect_timeout(&addr, timeout).ok())?;
    let _ = link.set_nodelay(true);
    link.set_write_timeout(Some(timeout)).ok()?;
    (&link)
        .write_all(format!("AUTH {token}\n").as_bytes())
        .ok()?;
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
    use crate::teleop::remote::server::parse_line;
    use std::io::{BufRead, BufReader};
    use std::net::TcpListener;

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
            let h = s.spawn(|| run_station(&spec, device, &addr, "0123456789abcdef", &stop));
            let (conn, _) = listener.accept().unwrap();
            let mut lines = BufReader::new(conn).lines();
            assert_eq!(lines.next().unwrap().unwrap(), "AUTH 0123456789abcdef");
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
}
