//! The motion limits a behavior set runs under: what SETV, SETRV, SETA and SETRA configure
//! on the robot after the handshake, what the safety layer enforces, and what the simulated
//! body ramps within. Config units (m/s, deg/s) as in the `[limits]` section.

use serde::Deserialize;

use crate::robot::command::Command;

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
            decel_m_s2: 0.5,
            rot_accel_deg_s2: 100.0,
            rot_decel_deg_s2: 100.0,
        }
    }
}

impl Limits {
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
}
