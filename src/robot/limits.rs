//! The motion limits a behavior set runs under: what SETV, SETRV, SETA and SETRA configure
//! on the robot after the handshake, what the safety layer enforces, and what the simulated
//! body ramps within. Config units (m/s, deg/s) as in the `[limits]` section.
//!
//! Nothing may exceed the P3-DX firmware's own limits ([`Limits::FIRMWARE`], the ceiling
//! the config validation applies), and a robot that reports lower limits in its CONFIG
//! packet lowers them further ([`Limits::clamped_to_robot`]): a behavior set cannot ask
//! the motors for more than the robot was set up to give.

use serde::Deserialize;

use crate::robot::command::Command;
use crate::robot::config_packet::ConfigPacket;
use crate::robot::params::{
    FIRMWARE_ACCEL_M_S2, FIRMWARE_MAX_V_M_S, FIRMWARE_MAX_W_DEG_S, FIRMWARE_ROT_ACCEL_DEG_S2,
};

/// Velocity and acceleration limits sent to the robot and enforced by the safety layer.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    pub max_v_m_s: f64,
    pub max_rot_deg_s: f64,
    pub accel_m_s2: f64,
    pub decel_m_s2: f64,
    pub rot_accel_deg_s2: f64,
    pub rot_decel_deg_s2: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_v_m_s: 0.4,
            max_rot_deg_s: 45.0,
            accel_m_s2: 0.3,
            decel_m_s2: 0.3,
            rot_accel_deg_s2: 100.0,
            rot_decel_deg_s2: 100.0,
        }
    }
}

impl Limits {
    /// The P3-DX firmware's limits (`robot::params::FIRMWARE_*`): the most any behavior
    /// set may configure.
    pub const FIRMWARE: Limits = Limits {
        max_v_m_s: FIRMWARE_MAX_V_M_S,
        max_rot_deg_s: FIRMWARE_MAX_W_DEG_S,
        accel_m_s2: FIRMWARE_ACCEL_M_S2,
        decel_m_s2: FIRMWARE_ACCEL_M_S2,
        rot_accel_deg_s2: FIRMWARE_ROT_ACCEL_DEG_S2,
        rot_decel_deg_s2: FIRMWARE_ROT_ACCEL_DEG_S2,
    };

    /// The ARCOS limit commands (SETV, SETRV, SETA, SETRA; a negative SETA/SETRA sets the
    /// deceleration).
    pub fn commands(&self) -> [Command; 6] {
        let mm = |v: f64| (v * 1000.0).round() as i16;
        let deg = |v: f64| v.round() as i16;
        [
            Command::SetV(mm(self.max_v_m_s)),
            Command::SetRv(deg(self.max_rot_deg_s)),
            Command::SetA(mm(self.accel_m_s2)),
            Command::SetA(-mm(self.decel_m_s2)),
            Command::SetRa(deg(self.rot_accel_deg_s2)),
            Command::SetRa(-deg(self.rot_decel_deg_s2)),
        ]
    }

    /// These limits lowered to what the robot reports in its CONFIG packet (the 0x20 reply
    /// to command 18): each value at most the robot's current maximum (TransVelMax,
    /// RotVelMax, TransAccel, TransDecel, RotAccel, RotDecel) and its "top" value, and at
    /// most [`Limits::FIRMWARE`]. A field the robot sent as 0 (older ARCOS versions send
    /// fewer fields; the parser reads missing ones as 0) says nothing and lowers nothing.
    /// Call it after the handshake and use the result both for [`Self::commands`] and for
    /// the safety layer (`SafetyParams::with_limits`), so the layer never assumes more
    /// braking than the robot was set up to give.
    pub fn clamped_to_robot(&self, robot: &ConfigPacket) -> Limits {
        // The lowest of the values the robot did report (0 = not reported), in SI units.
        let robot_limit = |reported: &[u16], scale: f64| {
            reported
                .iter()
                .filter(|&&v| v > 0)
                .map(|&v| v as f64 * scale)
                .fold(f64::INFINITY, f64::min)
        };
        let clamp = |want: f64, ceiling: f64, reported: f64| want.min(ceiling).min(reported);
        let f = Limits::FIRMWARE;
        Limits {
            max_v_m_s: clamp(
                self.max_v_m_s,
                f.max_v_m_s,
                robot_limit(&[robot.trans_vel_max_mm_s, robot.trans_vel_top_mm_s], 1e-3),
            ),
            max_rot_deg_s: clamp(
                self.max_rot_deg_s,
                f.max_rot_deg_s,
                robot_limit(&[robot.rot_vel_max_deg_s, robot.rot_vel_top_deg_s], 1.0),
            ),
            accel_m_s2: clamp(
                self.accel_m_s2,
                f.accel_m_s2,
                robot_limit(
                    &[robot.trans_accel_mm_s2, robot.trans_accel_top_mm_s2],
                    1e-3,
                ),
            ),
            decel_m_s2: clamp(
                self.decel_m_s2,
                f.decel_m_s2,
                robot_limit(
                    &[robot.trans_decel_mm_s2, robot.trans_accel_top_mm_s2],
                    1e-3,
                ),
            ),
            rot_accel_deg_s2: clamp(
                self.rot_accel_deg_s2,
                f.rot_accel_deg_s2,
                robot_limit(&[robot.rot_accel_deg_s2, robot.rot_accel_top_deg_s2], 1.0),
            ),
            rot_decel_deg_s2: clamp(
                self.rot_decel_deg_s2,
                f.rot_decel_deg_s2,
                robot_limit(&[robot.rot_decel_deg_s2, robot.rot_accel_top_deg_s2], 1.0),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A P3-DX's CONFIG reply as the firmware sends it (the values of `BodyLimits::default`,
    /// tops of ARIA's p3dx-sh), through the wire encoding and back.
    fn p3dx() -> ConfigPacket {
        let c = ConfigPacket {
            robot_type: "Pioneer".into(),
            subtype: "p3dx-sh".into(),
            rot_vel_top_deg_s: 500,
            trans_vel_top_mm_s: 2200,
            rot_accel_top_deg_s2: 300,
            trans_accel_top_mm_s2: 1000,
            rot_vel_max_deg_s: 300,
            trans_vel_max_mm_s: 1500,
            rot_accel_deg_s2: 100,
            rot_decel_deg_s2: 100,
            trans_accel_mm_s2: 300,
            trans_decel_mm_s2: 300,
            ..ConfigPacket::default()
        };
        ConfigPacket::from_packet(&c.to_packet().unwrap()).unwrap()
    }

    #[test]
    fn limits_are_clamped_to_what_the_robot_reports() {
        // Too much of everything: each value comes down to the firmware's.
        let greedy = Limits {
            max_v_m_s: 2.2,
            max_rot_deg_s: 500.0,
            accel_m_s2: 5.0,
            decel_m_s2: 5.0,
            rot_accel_deg_s2: 1000.0,
            rot_decel_deg_s2: 1000.0,
        };
        let c = greedy.clamped_to_robot(&p3dx());
        assert_eq!(c, Limits::FIRMWARE);
        assert_eq!(c.commands()[0], Command::SetV(1500));
        assert_eq!(c.commands()[1], Command::SetRv(300));
        // Limits within the robot's stay as they are.
        let modest = Limits::default();
        assert_eq!(modest.clamped_to_robot(&p3dx()), modest);
        // A robot set up slower (FLASH TransVelMax 250 mm/s, RotDecel 40 deg/s²) lowers
        // exactly those two; one that reports no limits at all (every field 0) leaves the
        // firmware ceiling.
        let slow = ConfigPacket {
            trans_vel_max_mm_s: 250,
            rot_decel_deg_s2: 40,
            ..p3dx()
        };
        let c = modest.clamped_to_robot(&slow);
        assert_eq!(
            c,
            Limits {
                max_v_m_s: 0.25,
                rot_decel_deg_s2: 40.0,
                ..modest
            }
        );
        assert_eq!(
            greedy.clamped_to_robot(&ConfigPacket::default()),
            Limits::FIRMWARE
        );
        // The top values bound too: a robot whose TransAccelTop is 200 mm/s² brakes at
        // most at 0.2 m/s², whatever its current TransDecel says.
        let weak = ConfigPacket {
            trans_accel_top_mm_s2: 200,
            ..p3dx()
        };
        let c = modest.clamped_to_robot(&weak);
        assert!((c.accel_m_s2 - 0.2).abs() < 1e-12 && (c.decel_m_s2 - 0.2).abs() < 1e-12);
    }
}
