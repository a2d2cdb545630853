//! Client commands of the ARCOS protocol (SPEC §1) and their argument encoding.
//!
//! Integer arguments travel as `0x3B` + u16 LE for values ≥ 0 and `0x1B` + u16 LE magnitude
//! for negative values; strings as `0x2B` + length + bytes. [`Command::encode_into`] builds
//! the client side, [`Command::decode`] parses a packet back into a command (the emulator is
//! the server side). Pure: no I/O.

use thiserror::Error;

use super::packet::{Packet, PacketError, MAX_ARGS_LEN};
use super::params::{MAX_V_M_S, MAX_W_DEG_S, VEL2_DIVISOR_MM_S};

/// Argument type byte of a non-negative integer.
pub const ARG_INT_POS: u8 = 0x3B;
/// Argument type byte of a negative integer (magnitude follows).
pub const ARG_INT_NEG: u8 = 0x1B;
/// Argument type byte of a length-prefixed string.
pub const ARG_STRING: u8 = 0x2B;

/// Command numbers (AriaCoda `ArCommands.h`).
pub mod id {
    pub const PULSE: u8 = 0;
    pub const OPEN: u8 = 1;
    pub const CLOSE: u8 = 2;
    pub const POLLING: u8 = 3;
    pub const ENABLE: u8 = 4;
    pub const SETA: u8 = 5;
    pub const SETV: u8 = 6;
    pub const SETO: u8 = 7;
    pub const SETRV: u8 = 10;
    pub const VEL: u8 = 11;
    pub const CONFIG: u8 = 18;
    pub const RVEL: u8 = 21;
    pub const SETRA: u8 = 23;
    pub const SONAR: u8 = 28;
    pub const STOP: u8 = 29;
    pub const VEL2: u8 = 32;
    pub const BUMPSTALL: u8 = 44;
    pub const HOSTBAUD: u8 = 50;
    pub const E_STOP: u8 = 55;
    /// SYNC0..2 share the numbers of PULSE, OPEN and CLOSE; they are told apart by the
    /// connection state (before OPEN the robot only answers SYNCs).
    pub const SYNC0: u8 = 0;
    pub const SYNC1: u8 = 1;
    pub const SYNC2: u8 = 2;
}

/// A client command. Velocities and accelerations are in the wire units the names say.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    Sync0,
    Sync1,
    Sync2,
    Pulse,
    Open,
    Close,
    /// Sonar polling sequence: the transducer numbers in firing order.
    Polling(Vec<u8>),
    Enable(bool),
    /// Positive: translational acceleration, negative: deceleration (mm/s²).
    SetA(i16),
    /// Maximum translational velocity (mm/s).
    SetV(i16),
    /// Resets the odometry origin.
    SetO,
    /// Maximum rotational velocity (deg/s).
    SetRv(i16),
    /// Translational velocity (mm/s).
    Vel(i16),
    /// Asks for the CONFIG packet (0x20).
    Config,
    /// Rotational velocity (deg/s, counter-clockwise positive).
    RVel(i16),
    /// Positive: rotational acceleration, negative: deceleration (deg/s²).
    SetRa(i16),
    /// Sonar on/off.
    Sonar(bool),
    Stop,
    /// Wheel velocities in units of Vel2Divisor (20 mm/s).
    Vel2 {
        left: i8,
        right: i8,
    },
    /// Stop on bumper contact: 0 off, 1 front, 2 rear, 3 both.
    BumpStall(u8),
    /// Host serial baud index: 0=9600, 1=19200, 2=38400, 3=57600, 4=115200.
    HostBaud(u8),
    EStop,
}

/// Errors decoding a command packet.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CommandError {
    #[error("unknown command number {0}")]
    Unknown(u8),
    #[error("command {id} needs an integer argument")]
    MissingInt { id: u8 },
    #[error("command {id} needs a string argument")]
    MissingString { id: u8 },
    #[error("command {id}: integer argument {value} out of range")]
    OutOfRange { id: u8, value: i32 },
    #[error(transparent)]
    Packet(#[from] PacketError),
}

/// Host baud rates in ARCOS HOSTBAUD index order.
pub const HOST_BAUD_RATES: [u32; 5] = [9600, 19200, 38400, 57600, 115200];

/// The HOSTBAUD index of a baud rate, if ARCOS supports it.
pub fn host_baud_index(baud: u32) -> Option<u8> {
    HOST_BAUD_RATES
        .iter()
        .position(|&b| b == baud)
        .map(|i| i as u8)
}

/// Small fixed argument writer so encoding needs no allocation.
struct Args {
    buf: [u8; MAX_ARGS_LEN],
    len: usize,
}

impl Args {
    fn new() -> Self {
        Self {
            buf: [0; MAX_ARGS_LEN],
            len: 0,
        }
    }
    fn int(mut self, value: i32) -> Self {
        // The wire carries a 16-bit magnitude; clamp rather than wrap silently.
        let mag = value.unsigned_abs().min(u32::from(u16::MAX)) as u16;
        self.buf[0] = if value < 0 { ARG_INT_NEG } else { ARG_INT_POS };
        self.buf[1..3].copy_from_slice(&mag.to_le_bytes());
        self.len = 3;
        self
    }
    fn string(mut self, s: &[u8]) -> Self {
        let n = s.len().min(MAX_ARGS_LEN - 2).min(255);
        self.buf[0] = ARG_STRING;
        self.buf[1] = n as u8;
        self.buf[2..2 + n].copy_from_slice(&s[..n]);
        self.len = 2 + n;
        self
    }
    fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

/// Reads the integer argument at the start of `args`.
fn read_int(args: &[u8]) -> Option<i32> {
    match args {
        [ARG_INT_POS, lo, hi, ..] => Some(i32::from(u16::from_le_bytes([*lo, *hi]))),
        [ARG_INT_NEG, lo, hi, ..] => Some(-i32::from(u16::from_le_bytes([*lo, *hi]))),
        _ => None,
    }
}

/// Reads the string argument at the start of `args` (a too-short string is cut at the end).
fn read_string(args: &[u8]) -> Option<&[u8]> {
    match args {
        [ARG_STRING, n, rest @ ..] => Some(&rest[..(*n as usize).min(rest.len())]),
        _ => None,
    }
}

/// SI twist to the VEL (mm/s) and RVEL (deg/s) wire values, rounded and clamped to the
/// P3-DX limits (2200 mm/s, 500 deg/s); NaN becomes 0 so a bad input stops the robot.
pub fn twist_to_wire(v_m_s: f64, w_rad_s: f64) -> (i16, i16) {
    let clamp = |x: f64, max: f64| {
        if x.is_nan() {
            0
        } else {
            x.round().clamp(-max, max) as i16
        }
    };
    (
        clamp(v_m_s * 1000.0, MAX_V_M_S * 1000.0),
        clamp(w_rad_s.to_degrees(), MAX_W_DEG_S),
    )
}

impl Command {
    /// Wheel-velocity command from mm/s, rounded to Vel2Divisor units and clamped to i8.
    pub fn vel2_mm_s(left_mm_s: f64, right_mm_s: f64) -> Self {
        let unit = |v: f64| {
            let u = (v / VEL2_DIVISOR_MM_S).round();
            if u.is_nan() {
                0
            } else {
                u.clamp(-128.0, 127.0) as i8
            }
        };
        Command::Vel2 {
            left: unit(left_mm_s),
            right: unit(right_mm_s),
        }
    }

    /// Command number on the wire.
    pub fn id(&self) -> u8 {
        use Command::*;
        match self {
            Sync0 => id::SYNC0,
            Sync1 => id::SYNC1,
            Sync2 => id::SYNC2,
            Pulse => id::PULSE,
            Open => id::OPEN,
            Close => id::CLOSE,
            Polling(_) => id::POLLING,
            Enable(_) => id::ENABLE,
            SetA(_) => id::SETA,
            SetV(_) => id::SETV,
            SetO => id::SETO,
            SetRv(_) => id::SETRV,
            Vel(_) => id::VEL,
            Config => id::CONFIG,
            RVel(_) => id::RVEL,
            SetRa(_) => id::SETRA,
            Sonar(_) => id::SONAR,
            Stop => id::STOP,
            Vel2 { .. } => id::VEL2,
            BumpStall(_) => id::BUMPSTALL,
            HostBaud(_) => id::HOSTBAUD,
            EStop => id::E_STOP,
        }
    }

    /// True for commands that set a motion (what the watchdog resumes).
    pub fn is_motion(&self) -> bool {
        matches!(
            self,
            Command::Vel(_) | Command::RVel(_) | Command::Vel2 { .. }
        )
    }

    /// The command as a packet.
    pub fn to_packet(&self) -> Result<Packet, PacketError> {
        use Command::*;
        let a = Args::new();
        let args = match self {
            Sync0 | Sync1 | Sync2 | Pulse | Open | Close | SetO | Config | Stop | EStop => a,
            Polling(seq) => a.string(seq),
            Enable(on) | Sonar(on) => a.int(i32::from(*on)),
            SetA(v) | SetV(v) | SetRv(v) | Vel(v) | RVel(v) | SetRa(v) => a.int(i32::from(*v)),
            Vel2 { left, right } => {
                // High byte left, low byte right, the 16 bits sent as one signed integer.
                let bits = u16::from_be_bytes([*left as u8, *right as u8]);
                a.int(i32::from(bits as i16))
            }
            BumpStall(v) | HostBaud(v) => a.int(i32::from(*v)),
        };
        Packet::new(self.id(), args.bytes())
    }

    /// Appends the framed command to `out`.
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), PacketError> {
        self.to_packet()?.encode_into(out);
        Ok(())
    }

    /// The framed command as a new vector.
    pub fn to_frame(&self) -> Result<Vec<u8>, PacketError> {
        Ok(self.to_packet()?.to_frame())
    }

    /// Parses a client command packet. IDs 0–2 decode as `Sync0..2` when `synced` is false
    /// (the robot is waiting for the handshake) and as `Pulse`/`Open`/`Close` otherwise.
    pub fn decode(packet: &Packet, synced: bool) -> Result<Command, CommandError> {
        let pid = packet.id();
        let args = packet.args();
        let int = || read_int(args).ok_or(CommandError::MissingInt { id: pid });
        let i16_arg = || {
            let v = int()?;
            i16::try_from(v).map_err(|_| CommandError::OutOfRange { id: pid, value: v })
        };
        let u8_arg = || {
            let v = int()?;
            u8::try_from(v).map_err(|_| CommandError::OutOfRange { id: pid, value: v })
        };
        Ok(match pid {
            id::SYNC0 if !synced => Command::Sync0,
            id::SYNC1 if !synced => Command::Sync1,
            id::SYNC2 if !synced => Command::Sync2,
            id::PULSE => Command::Pulse,
            id::OPEN => Command::Open,
            id::CLOSE => Command::Close,
            id::POLLING => {
                let s = read_string(args).ok_or(CommandError::MissingString { id: pid })?;
                Command::Polling(s.to_vec())
            }
            id::ENABLE => Command::Enable(int()? != 0),
            id::SETA => Command::SetA(i16_arg()?),
            id::SETV => Command::SetV(i16_arg()?),
            id::SETO => Command::SetO,
            id::SETRV => Command::SetRv(i16_arg()?),
            id::VEL => Command::Vel(i16_arg()?),
            id::CONFIG => Command::Config,
            id::RVEL => Command::RVel(i16_arg()?),
            id::SETRA => Command::SetRa(i16_arg()?),
            id::SONAR => Command::Sonar(int()? != 0),
            id::STOP => Command::Stop,
            id::VEL2 => {
                let v = i16_arg()?;
                let [left, right] = (v as u16).to_be_bytes();
                Command::Vel2 {
                    left: left as i8,
                    right: right as i8,
                }
            }
            id::BUMPSTALL => Command::BumpStall(u8_arg()?),
            id::HOSTBAUD => Command::HostBaud(u8_arg()?),
            id::E_STOP => Command::EStop,
            other => return Err(CommandError::Unknown(other)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frame(c: Command) -> Vec<u8> {
        c.to_frame().unwrap()
    }

    #[test]
    fn byte_exact_fixtures() {
        assert_eq!(frame(Command::Sync0), [0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00]);
        assert_eq!(
            frame(Command::Enable(true)),
            [0xFA, 0xFB, 0x06, 0x04, 0x3B, 0x01, 0x00, 0x05, 0x3B]
        );
        assert_eq!(
            frame(Command::Vel(300)),
            [0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C]
        );
        assert_eq!(
            frame(Command::RVel(-20)),
            [0xFA, 0xFB, 0x06, 0x15, 0x1B, 0x14, 0x00, 0x29, 0x1B]
        );
        assert_eq!(
            frame(Command::vel2_mm_s(-100.0, 100.0)),
            [0xFA, 0xFB, 0x06, 0x20, 0x1B, 0xFB, 0x04, 0x1B, 0x1F]
        );
    }

    #[test]
    fn string_argument_layout() {
        let p = Command::Polling(vec![1, 2, 3]).to_packet().unwrap();
        assert_eq!(p.args(), &[ARG_STRING, 3, 1, 2, 3]);
    }

    #[test]
    fn host_baud_indices() {
        assert_eq!(host_baud_index(9600), Some(0));
        assert_eq!(host_baud_index(38400), Some(2));
        assert_eq!(host_baud_index(115200), Some(4));
        assert_eq!(host_baud_index(14400), None);
    }

    #[test]
    fn decode_rejects_bad_input() {
        let p = Packet::new(id::VEL, &[]).unwrap();
        assert_eq!(
            Command::decode(&p, true),
            Err(CommandError::MissingInt { id: id::VEL })
        );
        let p = Packet::new(id::VEL, &[ARG_INT_POS, 0xFF, 0xFF]).unwrap();
        assert!(matches!(
            Command::decode(&p, true),
            Err(CommandError::OutOfRange { .. })
        ));
        let p = Packet::new(99, &[]).unwrap();
        assert_eq!(Command::decode(&p, true), Err(CommandError::Unknown(99)));
        let p = Packet::new(id::POLLING, &[ARG_STRING, 10, 1]).unwrap();
        assert_eq!(Command::decode(&p, true), Ok(Command::Polling(vec![1])));
    }

    fn arb_command() -> impl Strategy<Value = Command> {
        use Command::*;
        prop_oneof![
            Just(Pulse),
            Just(Open),
            Just(Close),
            proptest::collection::vec(0u8..32, 0..16).prop_map(Polling),
            any::<bool>().prop_map(Enable),
            any::<i16>().prop_map(SetA),
            any::<i16>().prop_map(SetV),
            Just(SetO),
            any::<i16>().prop_map(SetRv),
            any::<i16>().prop_map(Vel),
            Just(Config),
            any::<i16>().prop_map(RVel),
            any::<i16>().prop_map(SetRa),
            any::<bool>().prop_map(Sonar),
            Just(Stop),
            (any::<i8>(), any::<i8>()).prop_map(|(left, right)| Vel2 { left, right }),
            (0u8..4).prop_map(BumpStall),
            (0u8..5).prop_map(HostBaud),
            Just(EStop),
        ]
    }

    proptest! {
        #[test]
        fn commands_round_trip(c in arb_command()) {
            let p = c.to_packet().unwrap();
            prop_assert_eq!(Command::decode(&p, true), Ok(c));
        }

        #[test]
        fn vel2_units_follow_divisor(l in -2500.0f64..2500.0, r in -2500.0f64..2500.0) {
            if let Command::Vel2 { left, right } = Command::vel2_mm_s(l, r) {
                let expect = |v: f64| (v / 20.0).round().clamp(-128.0, 127.0);
                prop_assert_eq!(f64::from(left), expect(l));
                prop_assert_eq!(f64::from(right), expect(r));
            } else {
                prop_assert!(false, "not a Vel2");
            }
        }

        #[test]
        fn decode_never_panics(pid in any::<u8>(), args in proptest::collection::vec(any::<u8>(), 0..20), synced in any::<bool>()) {
            let p = Packet::new(pid, &args).unwrap();
            let _ = Command::decode(&p, synced);
        }
    }

    #[test]
    fn twist_conversion_rounds_and_clamps() {
        assert_eq!(twist_to_wire(0.3, 20f64.to_radians()), (300, 20));
        assert_eq!(twist_to_wire(-0.1004, -0.5f64.to_radians()), (-100, -1));
        assert_eq!(twist_to_wire(9.0, -100.0), (2200, -500));
        assert_eq!(twist_to_wire(f64::NAN, f64::INFINITY), (0, 500));
    }

    #[test]
    fn sync_ids_depend_on_state() {
        let p = Command::Sync1.to_packet().unwrap();
        assert_eq!(Command::decode(&p, false), Ok(Command::Sync1));
        assert_eq!(Command::decode(&p, true), Ok(Command::Open));
    }
}
