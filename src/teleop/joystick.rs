//! Joystick teleoperation for demonstrations on the robot (SPEC §5, thesis §4.2): a Linux
//! evdev joystick or gamepad (`/dev/input/eventN`, opened with [`crate::teleop::input`]) read
//! by a thread, mapped to a motion command, in two modes:
//! - direct: the stick's forward axis (ABS_Y) gives v (up to `v_max`), its sideways axis
//!   (ABS_X) ω;
//! - turn-only: the stick gives ω only and v is a cruise speed; the safety layer's sonar
//!   stop v = min(v, d/t_s) along the commanded arc then plays the thesis's sonar "cruise
//!   control" (§4.2.2), as it does for every command.
//!
//! The trigger (BTN_TRIGGER or BTN_SOUTH) is a dead-man switch: the robot moves only while
//! it is held (its press and release bound a demonstration, as in the thesis). Each axis's
//! range is the one the device reports (EVIOCGABS); `range=` overrides both for a device
//! that reports nonsense. Around the centre a dead zone reads as zero: `dead=` (a fraction
//! of the half range), by default the larger of 0.08 and the device's flat. A read error
//! (device unplugged) publishes a stop and ends the reader.
//!
//! Text form (`omnipilot run --teleop`):
//! `joystick:DEVICE[,turn-only][,v=M_S][,w=DEG_S][,range=MIN:MAX][,dead=FRACTION]`.

use std::path::PathBuf;

use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;
use crate::teleop::input::{axis_name, AbsoluteAxisCode, AxisRange, InputDevice, InputEvent};
use evdev::{EventSummary, KeyCode};

/// The dead zone where neither `dead=` nor a larger flat of the device says otherwise: 8 %
/// of the half range, past the rest-position scatter of common gamepad sticks.
pub const DEFAULT_DEAD_ZONE: f64 = 0.08;

/// Two raw axis values written `A:B` (e.g. `-32768:32767`), as the teleoperation options
/// give axis ranges.
pub fn parse_raw_pair(text: &str) -> Option<(i32, i32)> {
    let (a, b) = text.split_once(':')?;
    Some((a.parse().ok()?, b.parse().ok()?))
}

/// How the stick maps to a command, as `--teleop` gives it; [`TeleopSpec::resolve`] adds
/// the device's axis ranges.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopSpec {
    pub device: PathBuf,
    /// Turn-rate only, v = `v_m_s` while the trigger is held.
    pub turn_only: bool,
    /// Full forward stick (direct) or the cruise speed (turn-only), m/s.
    pub v_m_s: f64,
    /// Full sideways stick, rad/s.
    pub w_rad_s: f64,
    /// Raw range of both axes instead of the device's (`range=`).
    pub range: Option<(i32, i32)>,
    /// Fraction of the half range around the centre that reads as zero, instead of the
    /// default (`dead=`).
    pub dead_zone: Option<f64>,
}

impl TeleopSpec {
    /// Parses the text form (see the module docs); defaults: direct, v 0.3 m/s, ω 30 °/s,
    /// the device's ranges and the default dead zone.
    pub fn parse(text: &str) -> Result<Self, String> {
        let rest = text.strip_prefix("joystick:").ok_or_else(|| {
            format!("--teleop {text:?}: expected joystick:DEVICE[,turn-only][,v=M_S][,w=DEG_S][,range=MIN:MAX][,dead=FRACTION]")
        })?;
        let mut parts = rest.split(',');
        let device = parts.next().filter(|d| !d.is_empty()).ok_or_else(|| {
            format!("--teleop {text:?}: no device (e.g. joystick:/dev/input/event0)")
        })?;
        let mut spec = Self {
            device: PathBuf::from(device),
            turn_only: false,
            v_m_s: 0.3,
            w_rad_s: 30f64.to_radians(),
            range: None,
            dead_zone: None,
        };
        let number = |key: &str, v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("--teleop {key}={v:?}: not a number"))
        };
        for p in parts {
            match p.split_once('=') {
                None if p == "turn-only" => spec.turn_only = true,
                Some(("v", v)) => spec.v_m_s = number("v", v)?,
                Some(("w", v)) => spec.w_rad_s = number("w", v)?.to_radians(),
                Some(("dead", v)) => spec.dead_zone = Some(number("dead", v)?),
                Some(("range", v)) => {
                    let (a, b) = parse_raw_pair(v)
                        .ok_or_else(|| format!("--teleop range={v:?}: expected MIN:MAX"))?;
                    if a >= b {
                        return Err(format!("--teleop range={a}:{b}: MIN must be below MAX"));
                    }
                    spec.range = Some((a, b));
                }
                _ => {
                    return Err(format!(
                        "--teleop: unknown option {p:?} (allowed: turn-only, v=, w=, range=, dead=)"
                    ))
                }
            }
        }
        if let Some(dead) = spec.dead_zone.filter(|d| !(0.0..1.0).contains(d)) {
            return Err(format!("--teleop dead={dead}: must be in [0, 1)"));
        }
        if !(spec.v_m_s >= 0.0 && spec.w_rad_s >= 0.0) {
            return Err("--teleop v= and w= must not be negative".into());
        }
        Ok(spec)
    }

    /// The mapping for a device whose ABS_X and ABS_Y report `x` and `y` (`None`: no such
    /// axis): `range=` replaces them, `dead=` the dead zone. Direct mode needs both axes,
    /// turn-only ABS_X. A range with MIN ≥ MAX, or a flat that leaves no travel, is refused
    /// naming the axis and the option that overrides it.
    pub fn resolve(
        &self,
        x: Option<AxisRange>,
        y: Option<AxisRange>,
    ) -> Result<StickMapping, String> {
        let device = self.device.display();
        let axis =
            |code: AbsoluteAxisCode, reported: Option<AxisRange>| -> Result<StickAxis, String> {
                let name = axis_name(code.0);
                let range = match (self.range, reported) {
                    (Some((min, max)), _) => AxisRange::new(min, max),
                    (None, Some(r)) => r,
                    (None, None) => {
                        return Err(format!(
                            "joystick {device}: the device has no {name} axis (is it a joystick? \
                         `evtest {device}` lists its axes)"
                        ))
                    }
                };
                if range.min >= range.max {
                    return Err(format!(
                        "joystick {device}: {name} reports the range {}..{}; give range=MIN:MAX",
                        range.min, range.max
                    ));
                }
                let half = 0.5 * (range.max as f64 - range.min as f64);
                let dead_zone = self
                    .dead_zone
                    .unwrap_or_else(|| DEFAULT_DEAD_ZONE.max(range.flat as f64 / half));
                if dead_zone >= 1.0 {
                    return Err(format!(
                        "joystick {device}: {name} reports a flat of {} over a half range of \
                     {half}: no travel left; give dead=FRACTION",
                        range.flat
                    ));
                }
                Ok(StickAxis { range, dead_zone })
            };
        Ok(StickMapping {
            turn_only: self.turn_only,
            v_m_s: self.v_m_s,
            w_rad_s: self.w_rad_s,
            x: axis(AbsoluteAxisCode::ABS_X, x)?,
            y: match self.turn_only {
                true => None,
                false => Some(axis(AbsoluteAxisCode::ABS_Y, y)?),
            },
        })
    }

    /// [`Self::resolve`] with the axes `device` reports.
    pub fn resolve_for(&self, device: &dyn InputDevice) -> Result<StickMapping, String> {
        self.resolve(
            device.axis(AbsoluteAxisCode::ABS_X.0),
            device.axis(AbsoluteAxisCode::ABS_Y.0),
        )
    }
}

/// One stick axis as the mapping reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StickAxis {
    pub range: AxisRange,
    /// Fraction of the half range around the centre that reads as zero.
    pub dead_zone: f64,
}

impl StickAxis {
    /// A raw value as −1..1 with the dead zone removed (and the rest rescaled, so the
    /// output is continuous at the zone's edge).
    pub fn normalised(&self, raw: i32) -> f64 {
        let (min, max) = (self.range.min as f64, self.range.max as f64);
        let x = ((raw as f64 - 0.5 * (min + max)) / (0.5 * (max - min))).clamp(-1.0, 1.0);
        if x.abs() <= self.dead_zone {
            0.0
        } else {
            x.signum() * (x.abs() - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }
}

/// The stick mapping with the device's axes resolved ([`TeleopSpec::resolve`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StickMapping {
    pub turn_only: bool,
    pub v_m_s: f64,
    pub w_rad_s: f64,
    /// ABS_X, sideways.
    pub x: StickAxis,
    /// ABS_Y, forward; not read in turn-only mode.
    pub y: Option<StickAxis>,
}

/// The stick and trigger as the events left them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StickState {
    pub x_raw: i32,
    pub y_raw: i32,
    pub trigger: bool,
    /// The axes have been centred or moved at least once (until then they read 0).
    pub seen_x: bool,
    pub seen_y: bool,
}

impl StickState {
    pub fn apply(&mut self, e: InputEvent) {
        match e.destructure() {
            EventSummary::AbsoluteAxis(_, AbsoluteAxisCode::ABS_X, value) => {
                self.x_raw = value;
                self.seen_x = true;
            }
            EventSummary::AbsoluteAxis(_, AbsoluteAxisCode::ABS_Y, value) => {
                self.y_raw = value;
                self.seen_y = true;
            }
            EventSummary::Key(_, KeyCode::BTN_TRIGGER | KeyCode::BTN_SOUTH, value) => {
                self.trigger = value != 0
            }
            _ => {}
        }
    }

    /// The command: stick forward (negative y, as evdev reports it) drives forward,
    /// stick left (negative x) turns left (positive ω). Nothing moves without the trigger.
    pub fn command(&self, map: &StickMapping) -> Command {
        if !self.trigger {
            return Command::STOP;
        }
        let w_rad_s = match self.seen_x {
            true => -map.x.normalised(self.x_raw) * map.w_rad_s,
            false => 0.0,
        };
        let v_m_s = match (map.turn_only, map.y) {
            (true, _) => map.v_m_s,
            (false, Some(y)) if self.seen_y => (-y.normalised(self.y_raw) * map.v_m_s).max(0.0),
            (false, _) => 0.0,
        };
        Command { v_m_s, w_rad_s }
    }
}

/// What the reader thread saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct TeleopStats {
    pub events: u64,
    /// Trigger presses: demonstrations started.
    pub demonstrations: u64,
    /// The device failed (unplugged): the reader published a stop and ended.
    pub lost: bool,
}

/// Reads `device` until `stop` (or a read error), publishing the command after every batch
/// of events the device delivers (whole SYN_REPORT frames, so an X and a Y moved together
/// act together); on an error it publishes a stop and ends. `on_counts` gets the counters
/// after each batch (a fetch blocked on an idle device never returns them otherwise).
pub fn read_loop(
    device: &mut dyn InputDevice,
    map: &StickMapping,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &std::sync::atomic::AtomicBool,
    on_counts: &mut dyn FnMut(&TeleopStats),
) -> TeleopStats {
    use std::sync::atomic::Ordering;
    let mut stats = TeleopStats::default();
    let mut state = StickState::default();
    commands.publish(Command::STOP, clock.now_s());
    while !stop.load(Ordering::Relaxed) {
        let fetched = device.fetch(&mut |e| {
            let was = state.trigger;
            state.apply(e);
            stats.events += 1;
            if state.trigger && !was {
                stats.demonstrations += 1;
            }
        });
        if let Err(e) = fetched {
            tracing::warn!("joystick read failed: {e}; stopping");
            commands.publish(Command::STOP, clock.now_s());
            stats.lost = true;
            break;
        }
        commands.publish(state.command(map), clock.now_s());
        on_counts(&stats);
    }
    on_counts(&stats);
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::input::{EventType, Scripted};

    fn abs(code: AbsoluteAxisCode, value: i32) -> InputEvent {
        InputEvent::new(EventType::ABSOLUTE.0, code.0, value)
    }

    fn key(code: KeyCode, value: i32) -> InputEvent {
        InputEvent::new(EventType::KEY.0, code.code(), value)
    }

    const GAMEPAD: AxisRange = AxisRange {
        min: -32768,
        max: 32767,
        flat: 0,
    };

    #[test]
    fn parses_the_text_form_and_names_bad_options() {
        let s =
            TeleopSpec::parse("joystick:/dev/input/event3,turn-only,v=0.2,w=20,dead=0.1").unwrap();
        assert_eq!(s.device, PathBuf::from("/dev/input/event3"));
        assert!(s.turn_only);
        assert_eq!(s.v_m_s, 0.2);
        assert!((s.w_rad_s - 20f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.dead_zone, Some(0.1));
        assert_eq!(s.range, None, "the device's ranges unless range= is given");
        let s = TeleopSpec::parse("joystick:/dev/js,range=0:255").unwrap();
        assert_eq!(s.range, Some((0, 255)));
        for (bad, says) in [
            ("gamepad:/dev/x", "expected joystick:"),
            ("joystick:", "no device"),
            ("joystick:/d,fast", "unknown option"),
            ("joystick:/d,range=5:1", "MIN must be below MAX"),
            ("joystick:/d,v=abc", "not a number"),
            ("joystick:/d,dead=1.5", "[0, 1)"),
        ] {
            let err = TeleopSpec::parse(bad).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    /// The device's ranges and flat are the defaults; `range=` and `dead=` override them;
    /// a missing axis or a nonsense range names the axis and the option.
    #[test]
    fn axis_ranges_come_from_the_device_unless_overridden() {
        let spec = TeleopSpec::parse("joystick:/d").unwrap();
        // A stick of 0..255 with a flat of 15: centre 127.5, half range 127.5, so the dead
        // zone is 15/127.5 = 0.1176 (above the 0.08 default).
        let stick = AxisRange {
            min: 0,
            max: 255,
            flat: 15,
        };
        let m = spec.resolve(Some(stick), Some(GAMEPAD)).unwrap();
        assert_eq!(m.x.range, stick);
        assert!((m.x.dead_zone - 15.0 / 127.5).abs() < 1e-12);
        let y = m.y.unwrap();
        assert_eq!((y.range, y.dead_zone), (GAMEPAD, DEFAULT_DEAD_ZONE));
        // 255 is full right on that stick; on the gamepad default range it would be 0.8 %.
        assert_eq!(m.x.normalised(255), 1.0);
        let over = TeleopSpec::parse("joystick:/d,range=-100:100,dead=0.2").unwrap();
        let m = over.resolve(Some(stick), Some(stick)).unwrap();
        assert_eq!(m.x.range, AxisRange::new(-100, 100));
        assert_eq!(m.y.unwrap().dead_zone, 0.2);
        // Turn-only needs no ABS_Y.
        let turn = TeleopSpec::parse("joystick:/d,turn-only").unwrap();
        assert_eq!(turn.resolve(Some(stick), None).unwrap().y, None);
        for (x, y, says) in [
            (None, Some(GAMEPAD), "no ABS_X axis"),
            (Some(GAMEPAD), None, "no ABS_Y axis"),
            (
                Some(AxisRange::new(0, 0)),
                Some(GAMEPAD),
                "ABS_X reports the range 0..0; give range=",
            ),
            (
                Some(AxisRange {
                    min: 0,
                    max: 10,
                    flat: 5,
                }),
                Some(GAMEPAD),
                "give dead=",
            ),
        ] {
            let err = spec.resolve(x, y).unwrap_err();
            assert!(err.contains("joystick /d: ") && err.contains(says), "{err}");
        }
    }

    /// Dead zone, rescaling, signs and the dead-man trigger against hand values.
    #[test]
    fn stick_maps_to_commands() {
        let spec = TeleopSpec::parse("joystick:/d,v=0.4,w=30,dead=0.2").unwrap();
        let range = AxisRange::new(-100, 100);
        let map = spec.resolve(Some(range), Some(range)).unwrap();
        // Range −100..100: +10 raw reads 0.1, inside the dead zone; 60 reads
        // (0.6 − 0.2)/0.8 = 0.5 after the rescaling.
        assert_eq!(map.x.normalised(10), 0.0);
        assert!((map.x.normalised(60) - 0.5).abs() < 1e-12);
        assert!((map.x.normalised(100) - 1.0).abs() < 1e-12);
        assert!((map.x.normalised(-100) + 1.0).abs() < 1e-12);
        let mut s = StickState::default();
        s.apply(abs(AbsoluteAxisCode::ABS_Y, -100)); // full forward
        s.apply(abs(AbsoluteAxisCode::ABS_X, -100)); // full left
        assert_eq!(s.command(&map), Command::STOP, "no trigger, no motion");
        s.apply(key(KeyCode::BTN_SOUTH, 1));
        let c = s.command(&map);
        assert!((c.v_m_s - 0.4).abs() < 1e-12);
        assert!((c.w_rad_s - 30f64.to_radians()).abs() < 1e-12);
        // Half right: ω = −0.5 of the maximum.
        s.apply(abs(AbsoluteAxisCode::ABS_X, 60));
        assert!((s.command(&map).w_rad_s + 0.5 * 30f64.to_radians()).abs() < 1e-12);
        // Backward stick does not reverse (v ≥ 0); turn-only cruises at v.
        s.apply(abs(AbsoluteAxisCode::ABS_Y, 100));
        assert_eq!(s.command(&map).v_m_s, 0.0);
        let turn_only = StickMapping {
            turn_only: true,
            ..map
        };
        assert_eq!(s.command(&turn_only).v_m_s, 0.4);
        // Other axes and keys change nothing; releasing the trigger stops.
        let before = s;
        s.apply(abs(AbsoluteAxisCode::ABS_RZ, 7));
        s.apply(key(KeyCode::BTN_EAST, 1));
        s.apply(InputEvent::new(EventType::SYNCHRONIZATION.0, 0, 0));
        assert_eq!(s, before);
        s.apply(key(KeyCode::BTN_SOUTH, 0));
        assert_eq!(s.command(&map), Command::STOP);
    }

    /// The reader publishes the command after each frame the device delivers, with the
    /// device's ranges, and a stop when the device fails.
    #[test]
    fn reader_publishes_and_stops_on_a_read_error() {
        let spec = TeleopSpec::parse("joystick:/d").unwrap();
        let stick = AxisRange::new(0, 1023);
        let sync = InputEvent::new(EventType::SYNCHRONIZATION.0, 0, 0);
        let mut device = Scripted {
            axes: vec![(0x00, stick), (0x01, stick)],
            frames: [
                vec![key(KeyCode::BTN_TRIGGER, 1), sync],
                // Full forward and full left on the device's 0..1023.
                vec![
                    abs(AbsoluteAxisCode::ABS_Y, 0),
                    abs(AbsoluteAxisCode::ABS_X, 0),
                    sync,
                ],
            ]
            .into(),
            fail_at_end: true,
        };
        let map = spec.resolve_for(&device).unwrap();
        let clock = crate::clock::SimClock::new();
        let (mut w, mut r) = crate::slot::latest_slot(Command::STOP);
        let stop = std::sync::atomic::AtomicBool::new(false);
        let mut published = Vec::new();
        let mut last = TeleopStats::default();
        let stats = read_loop(&mut device, &map, &clock, &mut w, &stop, &mut |s| {
            last = *s;
            published.push(r.latest().value);
        });
        assert_eq!(last, stats, "the counters handed out end as returned");
        assert_eq!(stats.events, 5);
        assert_eq!(stats.demonstrations, 1);
        assert!(stats.lost);
        let full = Command {
            v_m_s: 0.3,
            w_rad_s: 30f64.to_radians(),
        };
        assert_eq!(
            published[0],
            Command::STOP,
            "trigger alone: the axes unseen"
        );
        assert!(
            (published[1].v_m_s - full.v_m_s).abs() < 1e-12,
            "{published:?}"
        );
        assert!(
            (published[1].w_rad_s - full.w_rad_s).abs() < 1e-12,
            "{published:?}"
        );
        assert_eq!(published.last(), Some(&Command::STOP), "{published:?}");
    }
}
