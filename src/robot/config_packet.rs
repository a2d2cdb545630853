//! The CONFIG reply packet (type 0x20) that answers command 18.
//!
//! Field list and order follow AriaCoda `ArRobotConfigPacketReader::packetHandler`: type,
//! subtype and serial strings, the "top" limits, name, baud settings, accessories, the current
//! velocity/acceleration limits and PID gains, bumpers, gyro, and the later firmware fields.
//! ARCOS versions differ in how much they send, so parsing is tolerant: a base field that is
//! missing reads as 0 (or an empty string), exactly as ARIA's buffer reader does, and the
//! later group (from the firmware version on) is an `Option`. Fields after `gyro_rate_limit`
//! (temperature shutdown, power bits, state of charge, bootloader version, config flags) are
//! not modelled and are ignored if present.

use super::packet::{Packet, PacketError};

/// Packet type of the CONFIG reply.
pub const CONFIG_PACKET_ID: u8 = 0x20;

/// Fields sent by every ARCOS version we know (up to `shutdown_voltage`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ConfigPacket {
    pub robot_type: String,
    pub subtype: String,
    pub serial: String,
    /// The 4MOTS byte (unused by ARIA).
    pub four_mots: u8,
    pub rot_vel_top_deg_s: u16,
    pub trans_vel_top_mm_s: u16,
    pub rot_accel_top_deg_s2: u16,
    pub trans_accel_top_mm_s2: u16,
    pub pwm_max: u16,
    pub name: String,
    pub sip_cycle_ms: u8,
    /// HOSTBAUD index (0=9600 … 4=115200).
    pub host_baud: u8,
    pub aux1_baud: u8,
    pub has_gripper: u16,
    pub front_sonar: u16,
    pub rear_sonar: u8,
    pub low_battery_dv: u16,
    pub rev_count: u16,
    pub watchdog_ms: u16,
    pub normal_motor_packets: u8,
    pub stall_val: u16,
    pub stall_count: u16,
    pub joy_vel_mm_s: u16,
    pub joy_rot_vel_deg_s: u16,
    pub rot_vel_max_deg_s: u16,
    pub trans_vel_max_mm_s: u16,
    pub rot_accel_deg_s2: u16,
    pub rot_decel_deg_s2: u16,
    pub rot_kp: u16,
    pub rot_kv: u16,
    pub rot_ki: u16,
    pub trans_accel_mm_s2: u16,
    pub trans_decel_mm_s2: u16,
    pub trans_kp: u16,
    pub trans_kv: u16,
    pub trans_ki: u16,
    pub front_bumps: u8,
    pub rear_bumps: u8,
    pub has_charger: u8,
    pub sonar_cycle_ms: u8,
    /// 2 means the robot resets the host baud on disconnect.
    pub reset_baud: u8,
    pub gyro_type: u8,
    pub drift_factor: i16,
    pub aux2_baud: u8,
    pub aux3_baud: u8,
    pub ticks_mm: u16,
    pub shutdown_voltage_dv: u16,
    /// Newer firmware fields.
    pub ext: Option<ConfigExt>,
}

/// Fields of newer ARCOS versions, starting with the firmware version string.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ConfigExt {
    pub firmware_version: String,
    pub gyro_cw: u16,
    pub gyro_ccw: u16,
    pub kinematics_delay_ms: u8,
    pub lat_vel_top_mm_s: u16,
    pub lat_accel_top_mm_s2: u16,
    pub lat_vel_max_mm_s: u16,
    pub lat_accel_mm_s2: u16,
    pub lat_decel_mm_s2: u16,
    pub powerbot_charge_threshold: u16,
    pub pdb_port: u8,
    pub gyro_rate_limit: u16,
}

/// Tolerant little-endian reader: past the end it yields zeros and empty strings, as ARIA's
/// `ArBasePacket` does.
struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn at_end(&self) -> bool {
        self.pos >= self.data.len()
    }
    fn u8(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    fn string(&mut self) -> String {
        let rest = self.data.get(self.pos..).unwrap_or(&[]);
        let end = rest.iter().position(|&b| b == 0).unwrap_or(rest.len());
        let s = String::from_utf8_lossy(&rest[..end]).into_owned();
        self.pos += end + 1;
        s
    }
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.0.extend(s.bytes().filter(|&b| b != 0));
        self.0.push(0);
    }
}

impl ConfigPacket {
    /// Parses the arguments of a 0x20 packet. Never fails: missing fields read as 0.
    pub fn parse(args: &[u8]) -> Self {
        let mut r = Reader { data: args, pos: 0 };
        let mut c = ConfigPacket {
            robot_type: r.string(),
            subtype: r.string(),
            serial: r.string(),
            four_mots: r.u8(),
            rot_vel_top_deg_s: r.u16(),
            trans_vel_top_mm_s: r.u16(),
            rot_accel_top_deg_s2: r.u16(),
            trans_accel_top_mm_s2: r.u16(),
            pwm_max: r.u16(),
            name: r.string(),
            sip_cycle_ms: r.u8(),
            host_baud: r.u8(),
            aux1_baud: r.u8(),
            has_gripper: r.u16(),
            front_sonar: r.u16(),
            rear_sonar: r.u8(),
            low_battery_dv: r.u16(),
            rev_count: r.u16(),
            watchdog_ms: r.u16(),
            normal_motor_packets: r.u8(),
            stall_val: r.u16(),
            stall_count: r.u16(),
            joy_vel_mm_s: r.u16(),
            joy_rot_vel_deg_s: r.u16(),
            rot_vel_max_deg_s: r.u16(),
            trans_vel_max_mm_s: r.u16(),
            rot_accel_deg_s2: r.u16(),
            rot_decel_deg_s2: r.u16(),
            rot_kp: r.u16(),
            rot_kv: r.u16(),
            rot_ki: r.u16(),
            trans_accel_mm_s2: r.u16(),
            trans_decel_mm_s2: r.u16(),
            trans_kp: r.u16(),
            trans_kv: r.u16(),
            trans_ki: r.u16(),
            front_bumps: r.u8(),
            rear_bumps: r.u8(),
            has_charger: r.u8(),
            sonar_cycle_ms: r.u8(),
            reset_baud: r.u8(),
            gyro_type: r.u8(),
            drift_factor: r.u16() as i16,
            aux2_baud: r.u8(),
            aux3_baud: r.u8(),
            ticks_mm: r.u16(),
            shutdown_voltage_dv: r.u16(),
            ext: None,
        };
        if !r.at_end() {
            c.ext = Some(ConfigExt {
                firmware_version: r.string(),
                gyro_cw: r.u16(),
                gyro_ccw: r.u16(),
                kinematics_delay_ms: r.u8(),
                lat_vel_top_mm_s: r.u16(),
                lat_accel_top_mm_s2: r.u16(),
                lat_vel_max_mm_s: r.u16(),
                lat_accel_mm_s2: r.u16(),
                lat_decel_mm_s2: r.u16(),
                powerbot_charge_threshold: r.u16(),
                pdb_port: r.u8(),
                gyro_rate_limit: r.u16(),
            });
        }
        c
    }

    /// Parses a 0x20 packet; `None` for any other type.
    pub fn from_packet(p: &Packet) -> Option<Self> {
        (p.id() == CONFIG_PACKET_ID).then(|| Self::parse(p.args()))
    }

    /// Encodes the CONFIG reply. Fails only if the strings are too long to fit.
    pub fn to_packet(&self) -> Result<Packet, PacketError> {
        let mut w = Writer(Vec::with_capacity(160));
        w.string(&self.robot_type);
        w.string(&self.subtype);
        w.string(&self.serial);
        w.u8(self.four_mots);
        for v in [
            self.rot_vel_top_deg_s,
            self.trans_vel_top_mm_s,
            self.rot_accel_top_deg_s2,
            self.trans_accel_top_mm_s2,
            self.pwm_max,
        ] {
            w.u16(v);
        }
        w.string(&self.name);
        w.u8(self.sip_cycle_ms);
        w.u8(self.host_baud);
        w.u8(self.aux1_baud);
        w.u16(self.has_gripper);
        w.u16(self.front_sonar);
        w.u8(self.rear_sonar);
        w.u16(self.low_battery_dv);
        w.u16(self.rev_count);
        w.u16(self.watchdog_ms);
        w.u8(self.normal_motor_packets);
        for v in [
            self.stall_val,
            self.stall_count,
            self.joy_vel_mm_s,
            self.joy_rot_vel_deg_s,
            self.rot_vel_max_deg_s,
            self.trans_vel_max_mm_s,
            self.rot_accel_deg_s2,
            self.rot_decel_deg_s2,
            self.rot_kp,
            self.rot_kv,
            self.rot_ki,
            self.trans_accel_mm_s2,
            self.trans_decel_mm_s2,
            self.trans_kp,
            self.trans_kv,
            self.trans_ki,
        ] {
            w.u16(v);
        }
        for v in [
            self.front_bumps,
            self.rear_bumps,
            self.has_charger,
            self.sonar_cycle_ms,
            self.reset_baud,
            self.gyro_type,
        ] {
            w.u8(v);
        }
        w.u16(self.drift_factor as u16);
        w.u8(self.aux2_baud);
        w.u8(self.aux3_baud);
        w.u16(self.ticks_mm);
        w.u16(self.shutdown_voltage_dv);
        if let Some(e) = &self.ext {
            w.string(&e.firmware_version);
            w.u16(e.gyro_cw);
            w.u16(e.gyro_ccw);
            w.u8(e.kinematics_delay_ms);
            for v in [
                e.lat_vel_top_mm_s,
                e.lat_accel_top_mm_s2,
                e.lat_vel_max_mm_s,
                e.lat_accel_mm_s2,
                e.lat_decel_mm_s2,
                e.powerbot_charge_threshold,
            ] {
                w.u16(v);
            }
            w.u8(e.pdb_port);
            w.u16(e.gyro_rate_limit);
        }
        Packet::new(CONFIG_PACKET_ID, &w.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> ConfigPacket {
        ConfigPacket {
            robot_type: "Pioneer".into(),
            subtype: "p3dx-sh".into(),
            serial: "SIM0001".into(),
            rot_vel_top_deg_s: 500,
            trans_vel_top_mm_s: 2200,
            name: "omnipilot-sim".into(),
            sip_cycle_ms: 100,
            front_sonar: 1,
            rear_sonar: 1,
            watchdog_ms: 2000,
            rot_vel_max_deg_s: 300,
            trans_vel_max_mm_s: 1500,
            rot_accel_deg_s2: 100,
            rot_decel_deg_s2: 100,
            trans_accel_mm_s2: 300,
            trans_decel_mm_s2: 300,
            drift_factor: -12,
            ..ConfigPacket::default()
        }
    }

    #[test]
    fn round_trip_with_and_without_ext() {
        let base = sample();
        assert_eq!(
            ConfigPacket::from_packet(&base.to_packet().unwrap()),
            Some(base.clone())
        );
        let ext = ConfigPacket {
            ext: Some(ConfigExt {
                firmware_version: "5.0".into(),
                gyro_rate_limit: 7,
                ..Default::default()
            }),
            ..base
        };
        assert_eq!(
            ConfigPacket::from_packet(&ext.to_packet().unwrap()),
            Some(ext)
        );
    }

    #[test]
    fn short_packet_reads_defaults() {
        let full = sample().to_packet().unwrap();
        // Cut right after the name string: everything later reads as 0.
        let args = full.args();
        let name_end = args
            .windows(13)
            .position(|w| w == b"omnipilot-sim")
            .unwrap()
            + 14;
        let short = ConfigPacket::parse(&args[..name_end]);
        assert_eq!(short.name, "omnipilot-sim");
        assert_eq!(short.trans_vel_top_mm_s, 2200);
        assert_eq!(short.trans_vel_max_mm_s, 0);
        assert_eq!(short.ext, None);
        assert_eq!(ConfigPacket::parse(&[]), ConfigPacket::default());
    }

    proptest! {
        #[test]
        fn parse_never_panics(args in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = ConfigPacket::parse(&args);
        }

        #[test]
        fn numeric_fields_round_trip(vals in any::<[u16; 8]>(), bytes in any::<[u8; 4]>()) {
            let c = ConfigPacket {
                rot_vel_max_deg_s: vals[0], trans_vel_max_mm_s: vals[1], rot_accel_deg_s2: vals[2],
                rot_decel_deg_s2: vals[3], trans_accel_mm_s2: vals[4], trans_decel_mm_s2: vals[5],
                ticks_mm: vals[6], shutdown_voltage_dv: vals[7], host_baud: bytes[0],
                front_bumps: bytes[1], gyro_type: bytes[2], aux3_baud: bytes[3],
                drift_factor: vals[0] as i16,
                ..sample()
            };
            prop_assert_eq!(ConfigPacket::from_packet(&c.to_packet().unwrap()), Some(c));
        }
    }
}
