//! The run-time loop: the injected clock, the latest-value slots between threads, the
//! control thread (fixed rate: perceive → decide) and the robot I/O thread (SIP rate:
//! safety layer with the freshest sonar → ARCOS), and the report a run leaves behind.
//!
//! ```text
//!   robot-io thread ── RobotState ──▶ control thread ── Command ──▶ robot-io thread
//!   (SIP → state, safety, VEL/RVEL)    (Controller::step)           (next SIP)
//! ```

pub mod clock;
pub mod control;
pub mod robot_io;
pub mod run;
pub mod slot;

use crate::config::Limits;
use crate::sim::body::BodyLimits;

/// The simulated body's limits for a behavior set's limits (what SETV/SETRV/SETA/SETRA would
/// configure on the robot).
pub fn body_limits(l: &Limits) -> BodyLimits {
    BodyLimits {
        max_v_m_s: l.max_v_m_s,
        max_w_rad_s: l.max_rot_deg_s.to_radians(),
        accel_m_s2: l.accel_m_s2,
        decel_m_s2: l.decel_m_s2,
        rot_accel_rad_s2: l.rot_accel_deg_s2.to_radians(),
        rot_decel_rad_s2: l.rot_decel_deg_s2.to_radians(),
    }
}
