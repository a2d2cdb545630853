//! The server information packet (SIP, type 0x32 stopped / 0x33 moving), parsed and encoded.
//!
//! Field order follows SPEC §1 and AriaCoda `ArRobot::processMotorPacket`: the fixed part
//! (position, velocities, battery, stall/bump, control, flags, compass, sonar readings), then
//! optional trailing fields read only while bytes remain: the I/O block (gripper/analog port,
//! analog, digin, digout), battery ×10, charge state, ROTVEL. Parsing never panics and never
//! allocates; sonar readings live in a fixed 32-slot array (numbers 0–31).

use thiserror::Error;

use super::packet::Packet;

/// SIP type while the robot stands still.
pub const SIP_STOPPED: u8 = 0x32;
/// SIP type while the robot moves.
pub const SIP_MOVING: u8 = 0x33;
/// Capacity of the sonar reading array; ARCOS numbers sonars 0–31.
pub const MAX_SONAR_READINGS: usize = 32;
/// Bytes of the fixed part after the type byte, up to and including SONAR_COUNT.
const FIXED_LEN: usize = 19;

/// Errors parsing a SIP.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SipError {
    #[error("packet type 0x{0:02X} is not a SIP (0x32/0x33)")]
    NotSip(u8),
    #[error("SIP is {len} bytes, the fixed part needs {FIXED_LEN}")]
    Short { len: usize },
    #[error("SIP announces {count} sonar readings, at most {MAX_SONAR_READINGS} are allowed")]
    TooManySonar { count: usize },
    #[error("SIP announces {count} sonar readings but only {available} bytes follow")]
    SonarTruncated { count: usize, available: usize },
    #[error("sonar number {0} outside 0–31")]
    BadSonarNumber(u8),
}

/// Stall and bumper bits (SIP offset 12): bit 0 left stall, bits 1–7 rear bumpers,
/// bit 8 right stall, bits 9–15 front bumpers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StallBump {
    pub left_stall: bool,
    pub right_stall: bool,
    /// Rear bumper contacts, bits 0–6.
    pub rear_bumpers: u8,
    /// Front bumper contacts, bits 0–6.
    pub front_bumpers: u8,
}

impl StallBump {
    pub fn from_bits(bits: u16) -> Self {
        Self {
            left_stall: bits & 1 != 0,
            rear_bumpers: ((bits >> 1) & 0x7F) as u8,
            right_stall: bits & 0x100 != 0,
            front_bumpers: ((bits >> 9) & 0x7F) as u8,
        }
    }
    pub fn to_bits(self) -> u16 {
        u16::from(self.left_stall)
            | (u16::from(self.rear_bumpers & 0x7F) << 1)
            | (u16::from(self.right_stall) << 8)
            | (u16::from(self.front_bumpers & 0x7F) << 9)
    }
}

/// SIP FLAGS (offset 16): bit 0 motors enabled, bits 1–4 sonar arrays on, bit 5 e-stop;
/// other bits are kept as they came.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SipFlags {
    pub motors_enabled: bool,
    /// Sonar arrays on, bits 0–3 (array 0 = front ring, 1 = rear ring on a P3-DX).
    pub sonar_arrays: u8,
    pub e_stop: bool,
    /// Bits 6–15, undecoded.
    pub other_bits: u16,
}

impl SipFlags {
    pub fn from_bits(bits: u16) -> Self {
        Self {
            motors_enabled: bits & 1 != 0,
            sonar_arrays: ((bits >> 1) & 0x0F) as u8,
            e_stop: bits & 0x20 != 0,
            other_bits: bits & !0x3F,
        }
    }
    pub fn to_bits(self) -> u16 {
        u16::from(self.motors_enabled)
            | (u16::from(self.sonar_arrays & 0x0F) << 1)
            | (u16::from(self.e_stop) << 5)
            | (self.other_bits & !0x3F)
    }
}

/// One sonar reading of a SIP.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SonarReading {
    /// Transducer number 0–31.
    pub number: u8,
    pub range_mm: u16,
}

/// The readings a SIP carries (only those taken since the previous SIP).
#[derive(Clone, Copy, Default, PartialEq, Eq)]
pub struct SonarReadings {
    items: [SonarReading; MAX_SONAR_READINGS],
    len: u8,
}

impl SonarReadings {
    pub fn new() -> Self {
        Self::default()
    }
    /// Adds a reading; returns false (and keeps the array) when it is full.
    pub fn push(&mut self, r: SonarReading) -> bool {
        if usize::from(self.len) >= MAX_SONAR_READINGS {
            return false;
        }
        self.items[usize::from(self.len)] = r;
        self.len += 1;
        true
    }
    pub fn as_slice(&self) -> &[SonarReading] {
        &self.items[..usize::from(self.len)]
    }
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn clear(&mut self) {
        self.len = 0;
    }
}

impl std::fmt::Debug for SonarReadings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

/// The optional I/O block that follows the sonar readings.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SipIo {
    /// Low byte of the first u16 (gripper state on robots with a gripper).
    pub gripper_state: u8,
    /// High byte of the first u16: the analog port selected.
    pub analog_port: u8,
    pub analog: u8,
    pub digin: u8,
    pub digout: u8,
}

/// A server information packet, in wire units.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sip {
    /// Type 0x33 (moving) rather than 0x32 (stopped).
    pub moving: bool,
    /// XPOS, 15 bits, DistConvFactor units (mm on a P3-DX).
    pub x_raw: u16,
    /// YPOS, 15 bits.
    pub y_raw: u16,
    /// THPOS, 4096 per revolution.
    pub th_raw: i16,
    pub left_vel_mm_s: i16,
    pub right_vel_mm_s: i16,
    /// Battery voltage in tenths of a volt.
    pub battery_dv: u8,
    pub stall_bump: StallBump,
    /// CONTROL: the heading setpoint, in THPOS units.
    pub control_raw: i16,
    pub flags: SipFlags,
    /// COMPASS, in units of 2 degrees.
    pub compass_raw: u8,
    pub sonar: SonarReadings,
    pub io: Option<SipIo>,
    /// Battery voltage in tenths of a volt, 16 bits (robots with batteries above 25.5 V).
    pub battery_x10_dv: Option<u16>,
    pub charge_state: Option<u8>,
    /// Rotational velocity in tenths of a degree per second.
    pub rot_vel_ddeg_s: Option<i16>,
}

/// Little-endian field reader over a byte slice that reports running out instead of panicking.
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
    fn u8(&mut self) -> Option<u8> {
        let b = *self.data.get(self.pos)?;
        self.pos += 1;
        Some(b)
    }
    fn u16(&mut self) -> Option<u16> {
        let s = self.data.get(self.pos..self.pos + 2)?;
        self.pos += 2;
        Some(u16::from_le_bytes([s[0], s[1]]))
    }
    fn i16(&mut self) -> Option<i16> {
        self.u16().map(|v| v as i16)
    }
}

impl Sip {
    /// Parses a SIP from its packet.
    pub fn from_packet(p: &Packet) -> Result<Self, SipError> {
        Self::parse(p.id(), p.args())
    }

    /// Parses a SIP from its type byte and the bytes after it.
    pub fn parse(kind: u8, payload: &[u8]) -> Result<Self, SipError> {
        let moving = match kind {
            SIP_STOPPED => false,
            SIP_MOVING => true,
            other => return Err(SipError::NotSip(other)),
        };
        if payload.len() < FIXED_LEN {
            return Err(SipError::Short { len: payload.len() });
        }
        let mut c = Cursor {
            data: payload,
            pos: 0,
        };
        let short = SipError::Short { len: payload.len() };
        let mut sip = Sip {
            moving,
            x_raw: c.u16().ok_or(short.clone())? & 0x7FFF,
            y_raw: c.u16().ok_or(short.clone())? & 0x7FFF,
            th_raw: c.i16().ok_or(short.clone())?,
            left_vel_mm_s: c.i16().ok_or(short.clone())?,
            right_vel_mm_s: c.i16().ok_or(short.clone())?,
            battery_dv: c.u8().ok_or(short.clone())?,
            stall_bump: StallBump::from_bits(c.u16().ok_or(short.clone())?),
            control_raw: c.i16().ok_or(short.clone())?,
            flags: SipFlags::from_bits(c.u16().ok_or(short.clone())?),
            compass_raw: c.u8().ok_or(short.clone())?,
            ..Sip::default()
        };
        let count = usize::from(c.u8().ok_or(short)?);
        if count > MAX_SONAR_READINGS {
            return Err(SipError::TooManySonar { count });
        }
        if c.remaining() < 3 * count {
            return Err(SipError::SonarTruncated {
                count,
                available: c.remaining(),
            });
        }
        for _ in 0..count {
            let (Some(number), Some(range_mm)) = (c.u8(), c.u16()) else {
                return Err(SipError::SonarTruncated {
                    count,
                    available: c.remaining(),
                });
            };
            if usize::from(number) >= MAX_SONAR_READINGS {
                return Err(SipError::BadSonarNumber(number));
            }
            sip.sonar.push(SonarReading { number, range_mm });
        }
        // Optional fields: each read only if its bytes are all there (older ARCOS versions and
        // simulators send fewer). The I/O block is one group of 5 bytes, as ARIA reads it.
        if c.remaining() >= 5 {
            let port = c.u16().unwrap_or(0);
            sip.io = Some(SipIo {
                gripper_state: (port & 0xFF) as u8,
                analog_port: (port >> 8) as u8,
                analog: c.u8().unwrap_or(0),
                digin: c.u8().unwrap_or(0),
                digout: c.u8().unwrap_or(0),
            });
        } else {
            return Ok(sip);
        }
        sip.battery_x10_dv = c.u16();
        if sip.battery_x10_dv.is_none() {
            return Ok(sip);
        }
        sip.charge_state = c.u8();
        if sip.charge_state.is_none() {
            return Ok(sip);
        }
        sip.rot_vel_ddeg_s = c.i16();
        Ok(sip)
    }

    /// Encodes the SIP into a packet. Optional fields are written in order up to the first
    /// absent one: the wire has no way to skip a field, so later ones would be misread.
    pub fn to_packet(&self) -> Packet {
        let mut buf = [0u8; 160];
        let mut n = 0;
        let mut put = |bytes: &[u8]| {
            buf[n..n + bytes.len()].copy_from_slice(bytes);
            n += bytes.len();
        };
        put(&(self.x_raw & 0x7FFF).to_le_bytes());
        put(&(self.y_raw & 0x7FFF).to_le_bytes());
        put(&self.th_raw.to_le_bytes());
        put(&self.left_vel_mm_s.to_le_bytes());
        put(&self.right_vel_mm_s.to_le_bytes());
        put(&[self.battery_dv]);
        put(&self.stall_bump.to_bits().to_le_bytes());
        put(&self.control_raw.to_le_bytes());
        put(&self.flags.to_bits().to_le_bytes());
        put(&[self.compass_raw, self.sonar.len() as u8]);
        for r in self.sonar.as_slice() {
            put(&[r.number]);
            put(&r.range_mm.to_le_bytes());
        }
        'optional: {
            let Some(io) = self.io else { break 'optional };
            put(&[
                io.gripper_state,
                io.analog_port,
                io.analog,
                io.digin,
                io.digout,
            ]);
            let Some(b) = self.battery_x10_dv else {
                break 'optional;
            };
            put(&b.to_le_bytes());
            let Some(cs) = self.charge_state else {
                break 'optional;
            };
            put(&[cs]);
            let Some(rv) = self.rot_vel_ddeg_s else {
                break 'optional;
            };
            put(&rv.to_le_bytes());
        }
        let kind = if self.moving { SIP_MOVING } else { SIP_STOPPED };
        // At most 20 + 32·3 + 10 = 126 bytes, well under the 197-byte argument limit.
        Packet::new(kind, &buf[..n]).unwrap_or_else(|_| Packet::empty(kind))
    }

    /// Compass heading in degrees (ARCOS sends units of 2°).
    pub fn compass_deg(&self) -> f64 {
        2.0 * f64::from(self.compass_raw)
    }

    /// Battery voltage in volts, from the 16-bit field when present.
    pub fn battery_v(&self) -> f64 {
        match self.battery_x10_dv {
            Some(dv) => f64::from(dv) / 10.0,
            None => f64::from(self.battery_dv) / 10.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_sip() -> impl Strategy<Value = Sip> {
        let fixed = (
            any::<bool>(),
            0u16..0x8000,
            0u16..0x8000,
            any::<i16>(),
            any::<i16>(),
            any::<i16>(),
            any::<u8>(),
            any::<u16>(),
            any::<i16>(),
            any::<u16>(),
            any::<u8>(),
        );
        let sonar = proptest::collection::vec((0u8..32, any::<u16>()), 0..=32);
        let optional = (
            0usize..=4,
            any::<[u8; 5]>(),
            any::<u16>(),
            any::<u8>(),
            any::<i16>(),
        );
        (fixed, sonar, optional).prop_map(|(f, s, o)| {
            let mut readings = SonarReadings::new();
            for (number, range_mm) in s {
                readings.push(SonarReading { number, range_mm });
            }
            let (k, io, b, cs, rv) = o;
            Sip {
                moving: f.0,
                x_raw: f.1,
                y_raw: f.2,
                th_raw: f.3,
                left_vel_mm_s: f.4,
                right_vel_mm_s: f.5,
                battery_dv: f.6,
                stall_bump: StallBump::from_bits(f.7),
                control_raw: f.8,
                flags: SipFlags::from_bits(f.9),
                compass_raw: f.10,
                sonar: readings,
                io: (k >= 1).then_some(SipIo {
                    gripper_state: io[0],
                    analog_port: io[1],
                    analog: io[2],
                    digin: io[3],
                    digout: io[4],
                }),
                battery_x10_dv: (k >= 2).then_some(b),
                charge_state: (k >= 3).then_some(cs),
                rot_vel_ddeg_s: (k >= 4).then_some(rv),
            }
        })
    }

    proptest! {
        #[test]
        fn sip_round_trips(sip in arb_sip()) {
            let p = sip.to_packet();
            prop_assert_eq!(Sip::from_packet(&p), Ok(sip));
        }

        #[test]
        fn bit_fields_round_trip(bits in any::<u16>()) {
            prop_assert_eq!(StallBump::from_bits(bits).to_bits(), bits);
            prop_assert_eq!(SipFlags::from_bits(bits).to_bits(), bits);
        }

        #[test]
        fn parse_never_panics(kind in prop_oneof![Just(0x32u8), Just(0x33u8), any::<u8>()], payload in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = Sip::parse(kind, &payload);
        }
    }

    #[test]
    fn offsets_match_spec() {
        // Hand-built payload: offsets counted from the type byte (payload offset = spec - 1).
        let mut pl = vec![0u8; 19];
        pl[0..2].copy_from_slice(&0x8123u16.to_le_bytes()); // XPOS: bit 15 must be masked
        pl[2..4].copy_from_slice(&0x0456u16.to_le_bytes());
        pl[4..6].copy_from_slice(&(-1024i16).to_le_bytes());
        pl[6..8].copy_from_slice(&(-300i16).to_le_bytes());
        pl[8..10].copy_from_slice(&(250i16).to_le_bytes());
        pl[10] = 129; // 12.9 V
        pl[11..13].copy_from_slice(&0b0000_0011_0000_0101u16.to_le_bytes());
        pl[15..17].copy_from_slice(&0b10_0101u16.to_le_bytes());
        pl[17] = 45;
        pl[18] = 1;
        pl.extend_from_slice(&[3, 0xE8, 0x03]); // sonar 3 at 1000 mm
        let sip = Sip::parse(SIP_MOVING, &pl).unwrap();
        assert!(sip.moving);
        assert_eq!(sip.x_raw, 0x0123);
        assert_eq!(sip.y_raw, 0x0456);
        assert_eq!(sip.th_raw, -1024);
        assert_eq!((sip.left_vel_mm_s, sip.right_vel_mm_s), (-300, 250));
        assert!((sip.battery_v() - 12.9).abs() < 1e-9);
        assert_eq!(
            sip.stall_bump,
            StallBump {
                left_stall: true,
                rear_bumpers: 0b10,
                right_stall: true,
                front_bumpers: 0b1
            }
        );
        assert!(sip.flags.motors_enabled && sip.flags.e_stop);
        assert_eq!(sip.flags.sonar_arrays, 0b0010);
        assert_eq!(sip.compass_deg(), 90.0);
        assert_eq!(
            sip.sonar.as_slice(),
            &[SonarReading {
                number: 3,
                range_mm: 1000
            }]
        );
        assert_eq!(
            (sip.io, sip.battery_x10_dv, sip.rot_vel_ddeg_s),
            (None, None, None)
        );
    }

    #[test]
    fn malformed_sips_are_errors() {
        assert_eq!(Sip::parse(0x20, &[0; 30]), Err(SipError::NotSip(0x20)));
        assert_eq!(Sip::parse(0x32, &[0; 18]), Err(SipError::Short { len: 18 }));
        let mut pl = vec![0u8; 19];
        pl[18] = 33;
        assert_eq!(
            Sip::parse(0x32, &pl),
            Err(SipError::TooManySonar { count: 33 })
        );
        pl[18] = 2;
        pl.extend_from_slice(&[1, 2, 3, 4]);
        assert_eq!(
            Sip::parse(0x32, &pl),
            Err(SipError::SonarTruncated {
                count: 2,
                available: 4
            })
        );
        pl.truncate(19);
        pl[18] = 1;
        pl.extend_from_slice(&[32, 0, 0]);
        assert_eq!(Sip::parse(0x32, &pl), Err(SipError::BadSonarNumber(32)));
    }

    #[test]
    fn partial_optional_block_is_absent() {
        let mut pl = vec![0u8; 19];
        pl.extend_from_slice(&[1, 2, 3]); // 3 of the 5 I/O bytes
        let sip = Sip::parse(0x32, &pl).unwrap();
        assert_eq!(sip.io, None);
    }
}
