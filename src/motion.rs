//! The velocity command every layer passes along: what a behavior, a teacher or a teleop
//! input asks for, what the safety layer lets through, and what goes to ARCOS as VEL/RVEL.

/// A motion command: translational velocity (m/s, + forward) and rotational velocity
/// (rad/s, + counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Command {
    pub v_m_s: f64,
    pub w_rad_s: f64,
}

impl Command {
    pub const STOP: Command = Command {
        v_m_s: 0.0,
        w_rad_s: 0.0,
    };
}
