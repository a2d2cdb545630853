//! Joystick teleoperation for demonstrations on the robot (SPEC §5, thesis §4.2): a Linux
//! evdev joystick or gamepad (`/dev/input/eventN`) read by a thread, mapped to a motion
//! command, in two modes:
//! - direct: the stick's forward axis gives v (up to `v_max`), its sideways axis ω;
//! - turn-only: the stick gives ω only and v is a cruise speed; the safety layer's sonar
//!   stop v = min(v, d/t_s) along the commanded arc then plays the thesis's sonar "cruise
//!   control" (§4.2.2), as it does for every command.
//!
//! The trigger is a dead-man switch: the robot moves only while it is held (its press and
//! release bound a demonstration, as in the thesis). A dead zone of `dead_zone` (fraction
//! of the half range) around the centre reads as zero. A read error (device unplugged)
//! publishes a stop and ends the reader; end of file (a replayed event file) leaves the
//! last state standing.
//!
//! The event stream is parsed by hand: `struct input_event` on 64-bit Linux is 24 bytes
//! (a 16-byte timeval, u16 type, u16 code, i32 value, little-endian). Axis ranges are not
//! queried from the device (that needs the EVIOCGABS ioctl); they are options with the
//! common gamepad defaults (−32768..32767).
//!
//! Text form (`omnipilot run --teleop`):
//! `joystick:DEVICE[,turn-only][,v=M_S][,w=DEG_S][,range=MIN:MAX][,dead=FRACTION]`.

use std::io::Read;
use std::path::PathBuf;

use crate::clock::Clock;
use crate::motion::Command;
use crate::slot::SlotWriter;

/// evdev event types and codes used here (linux/input-event-codes.h).
pub const EV_KEY: u16 = 0x01;
pub const EV_ABS: u16 = 0x03;
pub const ABS_X: u16 = 0x00;
pub const ABS_Y: u16 = 0x01;
/// Joystick trigger and gamepad south button (either is the dead-man switch).
pub const BTN_TRIGGER: u16 = 0x120;
pub const BTN_SOUTH: u16 = 0x130;
/// Bytes of one `struct input_event` on 64-bit Linux.
pub const EVENT_BYTES: usize = 24;

/// One evdev event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputEvent {
    pub kind: u16,
    pub code: u16,
    pub value: i32,
}

impl InputEvent {
    /// Parses one 24-byte `struct input_event`.
    pub fn parse(bytes: &[u8; EVENT_BYTES]) -> Self {
        Self {
            kind: u16::from_le_bytes([bytes[16], bytes[17]]),
            code: u16::from_le_bytes([bytes[18], bytes[19]]),
            value: i32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]),
        }
    }

    /// The 24 bytes of this event (timestamp zero), for tests and replay files.
    pub fn to_bytes(self) -> [u8; EVENT_BYTES] {
        let mut b = [0u8; EVENT_BYTES];
        b[16..18].copy_from_slice(&self.kind.to_le_bytes());
        b[18..20].copy_from_slice(&self.code.to_le_bytes());
        b[20..24].copy_from_slice(&self.value.to_le_bytes());
        b
    }
}

/// Two raw axis values written `A:B` (e.g. `-32768:32767`), as the teleoperation options
/// give axis ranges.
pub fn parse_raw_pair(text: &str) -> Option<(i32, i32)> {
    let (a, b) = text.split_once(':')?;
    Some((a.parse().ok()?, b.parse().ok()?))
}

/// What one read of an event device gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventRead {
    /// An event completed.
    Event(InputEvent),
    /// Bytes of an event still to come (or the read was interrupted).
    Partial,
    /// End of file: a replayed event file has no more (yet); a device never says this.
    EndOfFile,
}

/// Assembles 24-byte events from a device or file that may deliver them in pieces.
#[derive(Debug, Clone, Default)]
pub struct EventAssembler {
    buf: [u8; EVENT_BYTES],
    filled: usize,
}

impl EventAssembler {
    /// Reads once from `source`; an I/O error other than an interruption is returned.
    pub fn read_from(&mut self, source: &mut impl Read) -> std::io::Result<EventRead> {
        match source.read(&mut self.buf[self.filled..]) {
            Ok(0) => Ok(EventRead::EndOfFile),
            Ok(n) => {
                self.filled += n;
                if self.filled < EVENT_BYTES {
                    return Ok(EventRead::Partial);
                }
                self.filled = 0;
                Ok(EventRead::Event(InputEvent::parse(&self.buf)))
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(EventRead::Partial),
            Err(e) => Err(e),
        }
    }
}

/// How the stick maps to a command.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopSpec {
    pub device: PathBuf,
    /// Turn-rate only, v = `v_m_s` while the trigger is held.
    pub turn_only: bool,
    /// Full forward stick (direct) or the cruise speed (turn-only), m/s.
    pub v_m_s: f64,
    /// Full sideways stick, rad/s.
    pub w_rad_s: f64,
    /// Raw axis range.
    pub axis_min: i32,
    pub axis_max: i32,
    /// Fraction of the half range around the centre that reads as zero.
    pub dead_zone: f64,
}

impl TeleopSpec {
    /// Parses the text form (see the module docs); defaults: direct, v 0.3 m/s,
    /// ω 30 °/s, range −32768..32767, dead zone 0.08.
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
            axis_min: -32768,
            axis_max: 32767,
            dead_zone: 0.08,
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
                Some(("dead", v)) => spec.dead_zone = number("dead", v)?,
                Some(("range", v)) => {
                    let (a, b) = parse_raw_pair(v)
                        .ok_or_else(|| format!("--teleop range={v:?}: expected MIN:MAX"))?;
                    spec.axis_min = a;
                    spec.axis_max = b;
                }
                _ => {
                    return Err(format!(
                        "--teleop: unknown option {p:?} (allowed: turn-only, v=, w=, range=, dead=)"
                    ))
                }
            }
        }
        if spec.axis_min >= spec.axis_max {
            return Err(format!(
                "--teleop range={}:{}: MIN must be below MAX",
                spec.axis_min, spec.axis_max
            ));
        }
        if !(0.0..1.0).contains(&spec.dead_zone) {
            return Err(format!(
                "--teleop dead={}: must be in [0, 1)",
                spec.dead_zone
            ));
        }
        if !(spec.v_m_s >= 0.0 && spec.w_rad_s >= 0.0) {
            return Err("--teleop v= and w= must not be negative".into());
        }
        Ok(spec)
    }

    /// A raw axis value as −1..1 with the dead zone removed (and the rest rescaled, so the
    /// output is continuous at the zone's edge).
    pub fn normalised(&self, raw: i32) -> f64 {
        let centre = 0.5 * (self.axis_min as f64 + self.axis_max as f64);
        let half = 0.5 * (self.axis_max as f64 - self.axis_min as f64);
        let x = ((raw as f64 - centre) / half).clamp(-1.0, 1.0);
        if x.abs() <= self.dead_zone {
            0.0
        } else {
            x.signum() * (x.abs() - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }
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
        match (e.kind, e.code) {
            (EV_ABS, ABS_X) => {
                self.x_raw = e.value;
                self.seen_x = true;
            }
            (EV_ABS, ABS_Y) => {
                self.y_raw = e.value;
                self.seen_y = true;
            }
            (EV_KEY, BTN_TRIGGER | BTN_SOUTH) => self.trigger = e.value != 0,
            _ => {}
        }
    }

    /// The command: stick forward (negative y, as evdev reports it) drives forward,
    /// stick left (negative x) turns left (positive ω). Nothing moves without the trigger.
    pub fn command(&self, spec: &TeleopSpec) -> Command {
        if !self.trigger {
            return Command::STOP;
        }
        let axis = |seen: bool, raw: i32| if seen { spec.normalised(raw) } else { 0.0 };
        let w_rad_s = -axis(self.seen_x, self.x_raw) * spec.w_rad_s;
        let v_m_s = if spec.turn_only {
            spec.v_m_s
        } else {
            (-axis(self.seen_y, self.y_raw) * spec.v_m_s).max(0.0)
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

/// Reads events from `source` until `stop` (or a read error), publishing the command after
/// every event; on an error it publishes a stop. EOF (a replayed file) keeps the last
/// command and polls for more every 20 ms. `on_counts` gets the counters after each event
/// (a read blocked on an idle device never returns them otherwise).
pub fn read_loop(
    mut source: impl Read,
    spec: &TeleopSpec,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &std::sync::atomic::AtomicBool,
    on_counts: &mut dyn FnMut(&TeleopStats),
) -> TeleopStats {
    use std::sync::atomic::Ordering;
    let mut stats = TeleopStats::default();
    let mut state = StickState::default();
    let mut events = EventAssembler::default();
    commands.publish(Command::STOP, clock.now_s());
    while !stop.load(Ordering::Relaxed) {
        match events.read_from(&mut source) {
            Ok(EventRead::EndOfFile) => std::thread::sleep(std::time::Duration::from_millis(20)),
            Ok(EventRead::Partial) => {}
            Ok(EventRead::Event(e)) => {
                let was = state.trigger;
                state.apply(e);
                stats.events += 1;
                if state.trigger && !was {
                    stats.demonstrations += 1;
                }
                commands.publish(state.command(spec), clock.now_s());
            }
            Err(e) => {
                tracing::warn!("joystick read failed: {e}; stopping");
                commands.publish(Command::STOP, clock.now_s());
                stats.lost = true;
                break;
            }
        }
        on_counts(&stats);
    }
    on_counts(&stats);
    stats
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_text_form_and_names_bad_options() {
        let s =
            TeleopSpec::parse("joystick:/dev/input/event3,turn-only,v=0.2,w=20,dead=0.1").unwrap();
        assert_eq!(s.device, PathBuf::from("/dev/input/event3"));
        assert!(s.turn_only);
        assert_eq!(s.v_m_s, 0.2);
        assert!((s.w_rad_s - 20f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.dead_zone, 0.1);
        let s = TeleopSpec::parse("joystick:/dev/js,range=0:255").unwrap();
        assert_eq!((s.axis_min, s.axis_max), (0, 255));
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

    #[test]
    fn events_round_trip_through_their_bytes() {
        let e = InputEvent {
            kind: EV_ABS,
            code: ABS_Y,
            value: -12345,
        };
        assert_eq!(InputEvent::parse(&e.to_bytes()), e);
    }

    /// Dead zone, rescaling, signs and the dead-man trigger against hand values.
    #[test]
    fn stick_maps_to_commands() {
        let spec = TeleopSpec::parse("joystick:/d,v=0.4,w=30,dead=0.2,range=-100:100").unwrap();
        // Range −100..100: +10 raw reads 0.1, inside the dead zone; 60 reads
        // (0.6 − 0.2)/0.8 = 0.5 after the rescaling.
        assert_eq!(spec.normalised(10), 0.0);
        assert!((spec.normalised(60) - 0.5).abs() < 1e-12);
        assert!((spec.normalised(100) - 1.0).abs() < 1e-12);
        assert!((spec.normalised(-100) + 1.0).abs() < 1e-12);
        let mut s = StickState::default();
        for e in [
            (EV_ABS, ABS_Y, -100), // full forward
            (EV_ABS, ABS_X, -100), // full left
        ] {
            s.apply(InputEvent {
                kind: e.0,
                code: e.1,
                value: e.2,
            });
        }
        assert_eq!(s.command(&spec), Command::STOP, "no trigger, no motion");
        s.apply(InputEvent {
            kind: EV_KEY,
            code: BTN_SOUTH,
            value: 1,
        });
        let c = s.command(&spec);
        assert!((c.v_m_s - 0.4).abs() < 1e-12);
        assert!((c.w_rad_s - 30f64.to_radians()).abs() < 1e-12);
        // Backward stick does not reverse (v ≥ 0); turn-only cruises at v.
        s.y_raw = 100;
        assert_eq!(s.command(&spec).v_m_s, 0.0);
        let turn_only = TeleopSpec {
            turn_only: true,
            ..spec
        };
        assert_eq!(s.command(&turn_only).v_m_s, 0.4);
    }

    /// The reader publishes the command after each event and a stop when the device fails.
    #[test]
    fn reader_publishes_and_stops_on_a_read_error() {
        struct Failing(Vec<u8>, usize);
        impl Read for Failing {
            fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
                if self.1 >= self.0.len() {
                    return Err(std::io::Error::other("unplugged"));
                }
                // Two bytes at a time: events arrive split across reads.
                let n = out.len().min(2).min(self.0.len() - self.1);
                out[..n].copy_from_slice(&self.0[self.1..self.1 + n]);
                self.1 += n;
                Ok(n)
            }
        }
        let spec = TeleopSpec::parse("joystick:/d").unwrap();
        let mut bytes = Vec::new();
        for e in [(EV_KEY, BTN_TRIGGER, 1), (EV_ABS, ABS_Y, -32768)] {
            bytes.extend(
                InputEvent {
                    kind: e.0,
                    code: e.1,
                    value: e.2,
                }
                .to_bytes(),
            );
        }
        let clock = crate::clock::SimClock::new();
        let (mut w, mut r) = crate::slot::latest_slot(Command::STOP);
        let stop = std::sync::atomic::AtomicBool::new(false);
        let mut last = TeleopStats::default();
        let stats = read_loop(Failing(bytes, 0), &spec, &clock, &mut w, &stop, &mut |s| {
            last = *s
        });
        assert_eq!(last, stats, "the counters handed out end as returned");
        assert_eq!(stats.events, 2);
        assert_eq!(stats.demonstrations, 1);
        assert!(stats.lost);
        assert_eq!(r.latest().value, Command::STOP);
    }
}
