//! The teacher's end of remote teleoperation (`omnipilot wheel --device /dev/input/eventN
//! --connect ROBOT:8200`, thesis §4.2.1): it reads a steering wheel and accelerator pedal's
//! evdev device (opened with [`crate::teleop::input`]), maps them to a command
//! ([`WheelMapping::command`]: a 60° steering angle is the maximum turn rate, the first 5°
//! are a dead zone, the pedal sets v from 0 to `v_max`) and sends it as one wire line
//! ([`encode_line`]) every [`SEND_PERIOD`] (50 ms), reconnecting every second while the
//! robot is unreachable; each connection starts with `AUTH <token>` (the robot's secret,
//! `--token-file`). A failing device sends a stop. The brake pedal is not read:
//! releasing the accelerator and the robot's safety layer stop the robot.
//!
//! The wheel's and the pedal's raw ranges are the ones the device reports (EVIOCGABS), the
//! pedal read as released at its maximum (as Logitech pedals are: 255 released, 0
//! pressed); `--wheel-range` and `--pedal-range` override them for a device that reports
//! nonsense or a pedal the other way round. The device's flat is not used: the thesis's 5°
//! dead zone decides. The lock to lock (`--lock-deg`, 900°) is not reported by evdev.

use std::io::Write;
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::server::encode_line;
use crate::motion::Command;
use crate::teleop::input::{axis_name, AxisRange, EventType, InputDevice, InputEvent};

/// Steering angle at which the turn rate reaches its maximum (thesis: 60°).
pub const FULL_TURN_DEG: f64 = 60.0;
/// Steering angle below which the robot does not turn (thesis: 5°).
pub const DEAD_ZONE_DEG: f64 = 5.0;
/// Period at which the station sends its command.
pub const SEND_PERIOD: Duration = Duration::from_millis(50);

/// How the station reads its wheel set, as the flags give it; [`WheelSpec::resolve`] adds
/// the device's axis ranges. Defaults are those of the common Logitech wheels under Linux
/// (wheel ABS_X over 900° of lock, accelerator ABS_Z); other sets give their codes.
#[derive(Debug, Clone, PartialEq)]
pub struct WheelSpec {
    pub device: PathBuf,
    /// evdev ABS code of the wheel.
    pub wheel_axis: u16,
    /// Raw wheel values at full left and full right instead of the device's range.
    pub wheel_range: Option<(i32, i32)>,
    /// Lock to lock, degrees: the raw range spans this many degrees of wheel rotation.
    pub lock_deg: f64,
    /// evdev ABS code of the accelerator.
    pub pedal_axis: u16,
    /// Raw pedal values released and fully pressed instead of the device's maximum and
    /// minimum.
    pub pedal_range: Option<(i32, i32)>,
    /// Full pedal, m/s; full turn, rad/s.
    pub v_max_m_s: f64,
    pub w_max_rad_s: f64,
}

impl WheelSpec {
    /// The defaults for `device` (see the type's docs): the device's ranges, v up to
    /// 0.3 m/s, ω up to 30 °/s.
    pub fn new(device: PathBuf) -> Self {
        Self {
            device,
            wheel_axis: 0x00,
            wheel_range: None,
            lock_deg: 900.0,
            pedal_axis: 0x02,
            pedal_range: None,
            v_max_m_s: 0.3,
            w_max_rad_s: 30f64.to_radians(),
        }
    }

    /// Checks the flags; the error names the option.
    pub fn validate(&self) -> Result<(), String> {
        if let Some((left, right)) = self.wheel_range.filter(|(l, r)| l >= r) {
            return Err(format!(
                "--wheel-range {left}:{right}: the left end must be below the right end"
            ));
        }
        if let Some((released, pressed)) = self.pedal_range.filter(|(r, p)| r == p) {
            return Err(format!(
                "--pedal-range {released}:{pressed}: released and pressed must differ"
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

    /// The mapping for a device whose wheel and pedal axes report `wheel` and `pedal`
    /// (`None`: no such axis); the flags' ranges replace them. A missing axis or a range
    /// without travel is refused naming the axis and the flag that overrides it.
    pub fn resolve(
        &self,
        wheel: Option<AxisRange>,
        pedal: Option<AxisRange>,
    ) -> Result<WheelMapping, String> {
        self.validate()?;
        let device = self.device.display();
        let reported = |code: u16, range: Option<AxisRange>, flag: &str| {
            let name = axis_name(code);
            let r = range.ok_or_else(|| {
                format!(
                    "wheel {device}: the device has no {name} axis; give --{flag}-axis \
                     (`evtest {device}` lists its axes)"
                )
            })?;
            if r.min >= r.max {
                return Err(format!(
                    "wheel {device}: {name} reports the range {}..{}; give --{flag}-range",
                    r.min, r.max
                ));
            }
            Ok(r)
        };
        let wheel_range = match self.wheel_range {
            Some(r) => r,
            None => {
                let r = reported(self.wheel_axis, wheel, "wheel")?;
                (r.min, r.max)
            }
        };
        let (pedal_released, pedal_pressed) = match self.pedal_range {
            Some(r) => r,
            None => {
                let r = reported(self.pedal_axis, pedal, "pedal")?;
                (r.max, r.min)
            }
        };
        Ok(WheelMapping {
            wheel_axis: self.wheel_axis,
            wheel_range,
            lock_deg: self.lock_deg,
            pedal_axis: self.pedal_axis,
            pedal_released,
            pedal_pressed,
            v_max_m_s: self.v_max_m_s,
            w_max_rad_s: self.w_max_rad_s,
        })
    }

    /// [`Self::resolve`] with the axes `device` reports.
    pub fn resolve_for(&self, device: &dyn InputDevice) -> Result<WheelMapping, String> {
        self.resolve(device.axis(self.wheel_axis), device.axis(self.pedal_axis))
    }
}

/// The wheel set's mapping with the device's ranges resolved ([`WheelSpec::resolve`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelMapping {
    pub wheel_axis: u16,
    /// Raw wheel values at full left and full right.
    pub wheel_range: (i32, i32),
    pub lock_deg: f64,
    pub pedal_axis: u16,
    pub pedal_released: i32,
    pub pedal_pressed: i32,
    pub v_max_m_s: f64,
    pub w_max_rad_s: f64,
}

impl WheelMapping {
    /// Steering angle of a raw wheel value, degrees, positive to the right (raw values
    /// above the centre).
    pub fn steering_deg(&self, raw: i32) -> f64 {
        let (lo, hi) = (self.wheel_range.0 as f64, self.wheel_range.1 as f64);
        let x = ((raw as f64 - 0.5 * (lo + hi)) / (0.5 * (hi - lo))).clamp(-1.0, 1.0);
        x * 0.5 * self.lock_deg
    }

    /// Pedal travel of a raw value, 0 (released) to 1 (pressed).
    pub fn pedal(&self, raw: i32) -> f64 {
        let span = (self.pedal_pressed as f64) - (self.pedal_released as f64);
        ((raw as f64 - self.pedal_released as f64) / span).clamp(0.0, 1.0)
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
    pub fn apply(&mut self, map: &WheelMapping, e: InputEvent) {
        if e.event_type() != EventType::ABSOLUTE {
            return;
        }
        if e.code() == map.wheel_axis {
            self.wheel_raw = Some(e.value());
        } else if e.code() == map.pedal_axis {
            self.pedal_raw = Some(e.value());
        }
    }
}

/// The station: resolves the mapping with `device`'s axis ranges (an error if they make
/// none), reads the device on a thread, sends the command every [`SEND_PERIOD`] to `robot`
/// (reconnecting every second), and prints the ranges once and the command and link state
/// on stderr once a second. Runs until `stop` or the device fails (then it sends a stop
/// and returns the error).
pub fn run_station(
    spec: &WheelSpec,
    device: Box<dyn InputDevice>,
    robot: &str,
    token: &str,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let map = spec.resolve_for(&*device).map_err(anyhow::Error::msg)?;
    let source = |given: bool| if given { "flag" } else { "device" };
    eprintln!(
        "wheel {}: {} {}..{} ({}), pedal {} released {} pressed {} ({})",
        spec.device.display(),
        axis_name(map.wheel_axis),
        map.wheel_range.0,
        map.wheel_range.1,
        source(spec.wheel_range.is_some()),
        axis_name(map.pedal_axis),
        map.pedal_released,
        map.pedal_pressed,
        source(spec.pedal_range.is_some()),
    );
    let state = std::sync::Arc::new(std::sync::Mutex::new((WheelState::default(), None)));
    {
        let state = state.clone();
        crate::threads::spawn_named("wheel", move || read_wheel(device, &map, &state))?;
    }
    let mut link: Option<TcpStream> = None;
    let mut next_connect = std::time::Instant::now();
    let mut next_status = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let (wheel, failure) = state.lock().expect("wheel state").clone();
        let command = if failure.is_some() {
            Command::STOP
        } else {
            map.command(&wheel)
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
        if let Some(error) = failure {
            anyhow::bail!(
                "wheel device {}: {error}; sent a stop",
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
/// recorded there (the sender then stops the robot) and ends the reader.
fn read_wheel(
    mut device: Box<dyn InputDevice>,
    map: &WheelMapping,
    state: &std::sync::Mutex<(WheelState, Option<String>)>,
) {
    loop {
        let fetched = device.fetch(&mut |e| state.lock().expect("wheel state").0.apply(map, e));
        if let Err(e) = fetched {
            state.lock().expect("wheel state").1 = Some(e.to_string());
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::input::{KeyCode, Scripted};
    use crate::teleop::remote::server::parse_line;
    use std::io::{BufRead, BufReader};
    use std::net::TcpListener;

    fn abs(code: u16, value: i32) -> InputEvent {
        InputEvent::new(EventType::ABSOLUTE.0, code, value)
    }

    /// A Logitech wheel set as its device reports it: ABS_X 0..16383, ABS_Z 0..255.
    const WHEEL: AxisRange = AxisRange {
        min: 0,
        max: 16383,
        flat: 0,
    };
    const PEDAL: AxisRange = AxisRange {
        min: 0,
        max: 255,
        flat: 0,
    };

    /// The thesis's mapping against hand values, with the ranges the device reports: 900°
    /// of lock over 0..16383, so one raw step is 900/16383 degrees; 5° dead zone, full
    /// turn at 60°, the pedal released at its maximum.
    #[test]
    fn wheel_and_pedal_map_to_the_thesis_command() {
        let spec = WheelSpec::new("/dev/input/event7".into());
        let map = spec.resolve(Some(WHEEL), Some(PEDAL)).unwrap();
        assert_eq!(map.wheel_range, (0, 16383));
        assert_eq!((map.pedal_released, map.pedal_pressed), (255, 0));
        let centre = 16383.0 / 2.0;
        let raw_at = |deg: f64| (centre + deg / 450.0 * centre).round() as i32;
        let mut s = WheelState::default();
        assert_eq!(map.command(&s), Command::STOP, "untouched set: stop");
        s.apply(&map, abs(map.wheel_axis, raw_at(4.0)));
        assert_eq!(map.command(&s).w_rad_s, 0.0, "inside the 5° dead zone");
        // 32.5° right: halfway from 5° to 60° → half the maximum, turning right (ω < 0).
        s.apply(&map, abs(map.wheel_axis, raw_at(32.5)));
        let w = map.command(&s).w_rad_s;
        let expected = -0.5 * 30f64.to_radians();
        // One raw step is 0.055°, i.e. 0.1 % of the 55° ramp.
        assert!(
            (w - expected).abs() < 1e-3 * 30f64.to_radians(),
            "{w} vs {expected}"
        );
        s.apply(&map, abs(map.wheel_axis, raw_at(-90.0)));
        assert_eq!(
            map.command(&s).w_rad_s,
            30f64.to_radians(),
            "beyond 60° left: max"
        );
        s.apply(&map, abs(map.wheel_axis, 0));
        assert!((map.steering_deg(0) + 450.0).abs() < 1e-9);
        // Pedal 255 released … 0 pressed: 64 is (255 − 64)/255 of the travel.
        s.apply(&map, abs(map.pedal_axis, 64));
        let v = map.command(&s).v_m_s;
        assert!((v - 0.3 * 191.0 / 255.0).abs() < 1e-12, "{v}");
        s.apply(&map, abs(map.pedal_axis, 300));
        assert_eq!(map.command(&s).v_m_s, 0.0, "beyond released clamps to 0");
        // Other axes and keys change nothing.
        let before = s;
        s.apply(&map, abs(0x05, 17));
        s.apply(&map, InputEvent::new(EventType::KEY.0, map.wheel_axis, 1));
        assert_eq!(s, before);
    }

    /// Another device's ranges change the mapping; the flags override them; a missing axis
    /// or a range without travel names the axis and the flag.
    #[test]
    fn ranges_come_from_the_device_unless_the_flags_give_them() {
        let spec = WheelSpec::new("/dev/input/event7".into());
        // A wheel of −32768..32767 (a different set): its right end is 450° right.
        let wide = AxisRange::new(-32768, 32767);
        let map = spec
            .resolve(Some(wide), Some(AxisRange::new(0, 1023)))
            .unwrap();
        assert!((map.steering_deg(32767) - 450.0).abs() < 1e-9);
        assert!(
            (map.steering_deg(0) - 450.0 / 65535.0).abs() < 1e-9,
            "centre −0.5"
        );
        assert_eq!((map.pedal_released, map.pedal_pressed), (1023, 0));
        let flags = WheelSpec {
            wheel_range: Some((100, 200)),
            pedal_range: Some((0, 255)),
            ..spec.clone()
        };
        let map = flags.resolve(Some(wide), None).unwrap();
        assert_eq!(map.wheel_range, (100, 200));
        assert_eq!((map.pedal_released, map.pedal_pressed), (0, 255));
        assert_eq!(
            map.pedal(255),
            1.0,
            "a pedal reading 0 released, by the flag"
        );
        for (wheel, pedal, says) in [
            (None, Some(PEDAL), "no ABS_X axis; give --wheel-axis"),
            (Some(WHEEL), None, "no ABS_Z axis; give --pedal-axis"),
            (
                Some(AxisRange::new(5, 5)),
                Some(PEDAL),
                "ABS_X reports the range 5..5; give --wheel-range",
            ),
            (
                Some(WHEEL),
                Some(AxisRange::new(9, 0)),
                "ABS_Z reports the range 9..0; give --pedal-range",
            ),
        ] {
            let err = spec.resolve(wheel, pedal).unwrap_err();
            assert!(
                err.contains("wheel /dev/input/event7: ") && err.contains(says),
                "{err}"
            );
        }
    }

    #[test]
    fn wheel_options_are_checked_by_name() {
        let ok = WheelSpec::new("/d".into());
        assert!(ok.validate().is_ok());
        for (bad, says) in [
            (
                WheelSpec {
                    wheel_range: Some((5, 5)),
                    ..ok.clone()
                },
                "--wheel-range",
            ),
            (
                WheelSpec {
                    pedal_range: Some((255, 255)),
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
            let err = bad.resolve(Some(WHEEL), Some(PEDAL)).unwrap_err();
            assert!(err.contains(says), "resolve checks the flags too: {err}");
        }
    }

    /// The station end over loopback, from a scripted device reporting a wheel of
    /// −512..511 and a pedal of 0..1023: the robot end receives the command mapped with
    /// those ranges (on the Logitech 0..16383 and 0..255, wheel 511 would be far left and
    /// pedal 255 released); when the device fails the station sends a stop and returns the
    /// error.
    #[test]
    fn station_sends_the_mapped_command_and_a_stop_when_the_wheel_fails() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let spec = WheelSpec::new("/scripted".into());
        let sync = InputEvent::new(EventType::SYNCHRONIZATION.0, 0, 0);
        // Wheel full right, pedal at (1023 − 255)/1023 of its travel, a button; 20 idle
        // fetches (≈ 400 ms), then the device fails.
        let mut frames = vec![vec![
            abs(spec.wheel_axis, 511),
            abs(spec.pedal_axis, 255),
            InputEvent::new(EventType::KEY.0, KeyCode::BTN_SOUTH.code(), 1),
            sync,
        ]];
        frames.extend((0..20).map(|_| Vec::new()));
        let device = Scripted {
            axes: vec![
                (spec.wheel_axis, AxisRange::new(-512, 511)),
                (spec.pedal_axis, AxisRange::new(0, 1023)),
            ],
            frames: frames.into(),
            fail_at_end: true,
        };
        let stop = AtomicBool::new(false);
        let station = std::thread::scope(|s| {
            let h =
                s.spawn(|| run_station(&spec, Box::new(device), &addr, "0123456789abcdef", &stop));
            let (conn, _) = listener.accept().unwrap();
            let mut lines = BufReader::new(conn).lines();
            assert_eq!(lines.next().unwrap().unwrap(), "AUTH 0123456789abcdef");
            let mapped = Command {
                v_m_s: 0.3 * 768.0 / 1023.0,
                w_rad_s: -30f64.to_radians(),
            };
            let mut got = Vec::new();
            for l in lines.by_ref() {
                let c = parse_line(&l.unwrap()).unwrap();
                got.push(c);
                if got.len() > 200 {
                    break;
                }
            }
            // The wire carries 4 decimals: a rounding error ≤ 5e-5.
            let first = got
                .iter()
                .position(|c| (c.v_m_s - mapped.v_m_s).abs() < 1e-4);
            assert!(first.is_some(), "{got:?}");
            assert!(
                (got[first.unwrap()].w_rad_s - mapped.w_rad_s).abs() < 1e-4,
                "{got:?}"
            );
            assert_eq!(got.last(), Some(&Command::STOP), "{got:?}");
            h.join().unwrap()
        });
        let err = station.unwrap_err().to_string();
        assert!(err.contains("/scripted: unplugged; sent a stop"), "{err}");
    }
}
