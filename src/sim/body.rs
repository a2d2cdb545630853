//! The seam between the ARCOS robot emulator and a simulated body.
//!
//! The emulator (`sim::emulator`) speaks the protocol; a `RobotBody` moves, senses and
//! collides. The emulator converts wire units (mm, deg, 4096ths of a turn) into the SI
//! values below, so a body never sees the protocol.

use crate::geom::Pose2;
use crate::robot::limits::Limits;

/// A motion request as ARCOS understands it, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BodyMotion {
    /// Translational and rotational velocity setpoints (VEL, RVEL, STOP = zero twist).
    Twist { v_m_s: f64, w_rad_s: f64 },
    /// Independent wheel velocity setpoints (VEL2).
    Wheels { left_m_s: f64, right_m_s: f64 },
    /// E_STOP: stop as fast as the hardware can, ignoring the deceleration limit.
    EmergencyStop,
}

/// Velocity and acceleration limits (SETV, SETRV, SETA, SETRA); all positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyLimits {
    pub max_v_m_s: f64,
    pub max_w_rad_s: f64,
    pub accel_m_s2: f64,
    pub decel_m_s2: f64,
    pub rot_accel_rad_s2: f64,
    pub rot_decel_rad_s2: f64,
}

impl Default for BodyLimits {
    /// The P3-DX firmware defaults (ARCOS: TransVelMax 1500 mm/s, TransAccel/Decel 300 mm/s²,
    /// RotVelMax 300 deg/s, RotAccel/Decel 100 deg/s²).
    fn default() -> Self {
        Self::from_limits(&Limits::FIRMWARE)
    }
}

impl BodyLimits {
    /// The limits a behavior set's `[limits]` configure on the robot (SETV, SETRV, SETA,
    /// SETRA), in the body's units.
    pub fn from_limits(l: &Limits) -> Self {
        Self {
            max_v_m_s: l.max_v_m_s,
            max_w_rad_s: l.max_rot_deg_s.to_radians(),
            accel_m_s2: l.accel_m_s2,
            decel_m_s2: l.decel_m_s2,
            rot_accel_rad_s2: l.rot_accel_deg_s2.to_radians(),
            rot_decel_rad_s2: l.rot_decel_deg_s2.to_radians(),
        }
    }
}

/// One sonar echo: transducer number 0–15 and range in metres (5.0 = no echo).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarEcho {
    pub index: u8,
    pub range_m: f64,
}

/// What the emulator needs from a simulated robot body.
pub trait RobotBody: Send {
    /// Applies a new motion setpoint; the body ramps towards it within its limits.
    fn command(&mut self, motion: BodyMotion);
    fn set_limits(&mut self, limits: BodyLimits);
    fn limits(&self) -> BodyLimits;
    /// Advances the simulation by `dt_s` seconds (kinematics, collisions, sonar firing).
    fn advance(&mut self, dt_s: f64);
    /// The pose the wheel encoders report, relative to where the body was created.
    fn odometry(&self) -> Pose2;
    /// Measured wheel velocities (left, right) in m/s.
    fn wheel_velocities_m_s(&self) -> (f64, f64);
    /// Stall flags (left, right): a wheel pushes but the body cannot move.
    fn stalled(&self) -> (bool, bool);
    /// Bumper bits: (front bits 0–6, rear bits 0–6). A P3-DX without bumpers reports (0, 0).
    fn bumpers(&self) -> (u8, u8);
    /// Moves every sonar echo measured since the last call into `out` (appends).
    fn drain_sonar(&mut self, out: &mut Vec<SonarEcho>);
    /// Battery voltage in volts.
    fn battery_v(&self) -> f64;
}
