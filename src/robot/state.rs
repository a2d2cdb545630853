//! What the controller and the safety layer know about the robot: odometry pose,
//! measured velocities, the freshest echo of every sonar (with the pose it was taken
//! from), bumpers, stalls and motor state, each stamped with the time it was measured.
//!
//! It is filled from SIPs by the robot I/O thread, or straight from the simulator by the
//! lockstep harness; consumers never see the wire format.

use crate::geom::{Pose2, Vec2};
use crate::robot::params::{SONAR_COUNT, SONAR_MAX_RANGE_M, SONAR_MOUNTS};

/// The latest echo of one transducer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarReading {
    /// Range in metres; `SONAR_MAX_RANGE_M` or more means no echo.
    pub range_m: f64,
    /// When it was received, on the run's clock (s); `f64::NEG_INFINITY` if never.
    pub stamp_s: f64,
    /// The odometry pose of the robot when the echo was taken: the echo is a fixed point
    /// in the odometry frame, so it can be carried along as the robot moves.
    pub odom_from_robot: Pose2,
}

impl Default for SonarReading {
    fn default() -> Self {
        Self {
            range_m: SONAR_MAX_RANGE_M,
            stamp_s: f64::NEG_INFINITY,
            odom_from_robot: Pose2::default(),
        }
    }
}

impl SonarReading {
    pub fn has_echo(&self) -> bool {
        self.range_m < SONAR_MAX_RANGE_M - 1e-6
    }
}

/// Everything measured about the robot, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Time of the newest SIP (s on the run's clock); `NEG_INFINITY` before the first.
    pub stamp_s: f64,
    /// Odometry pose (starts where the robot was switched on or reset).
    pub odom_from_robot: Pose2,
    pub v_m_s: f64,
    pub w_rad_s: f64,
    pub sonar: [SonarReading; SONAR_COUNT],
    pub stall_left: bool,
    pub stall_right: bool,
    /// Bumper bits, front (bits 0–6) and rear (bits 0–6).
    pub bumpers_front: u8,
    pub bumpers_rear: u8,
    pub motors_enabled: bool,
    pub battery_v: f64,
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            stamp_s: f64::NEG_INFINITY,
            odom_from_robot: Pose2::default(),
            v_m_s: 0.0,
            w_rad_s: 0.0,
            sonar: [SonarReading::default(); SONAR_COUNT],
            stall_left: false,
            stall_right: false,
            bumpers_front: 0,
            bumpers_rear: 0,
            motors_enabled: false,
            battery_v: 0.0,
        }
    }
}

impl RobotState {
    /// Records one echo of transducer `index`, taken at the current odometry pose.
    pub fn record_sonar(&mut self, index: usize, range_m: f64, stamp_s: f64) {
        if let Some(r) = self.sonar.get_mut(index) {
            *r = SonarReading {
                range_m,
                stamp_s,
                odom_from_robot: self.odom_from_robot,
            };
        }
    }

    /// The echo point of transducer `index` in the robot's current frame, if it has an echo
    /// no older than `max_age_s` at `now_s`. The point lies on the beam axis.
    pub fn sonar_point(&self, index: usize, now_s: f64, max_age_s: f64) -> Option<Vec2> {
        let r = self.sonar.get(index)?;
        if !r.has_echo() || now_s - r.stamp_s > max_age_s {
            return None;
        }
        let m = SONAR_MOUNTS[index];
        let (s, c) = m.heading_rad().sin_cos();
        let in_then_robot = m.position() + Vec2::new(c, s) * r.range_m;
        let in_odom = r.odom_from_robot.transform_point(in_then_robot);
        Some(self.odom_from_robot.inverse_transform_point(in_odom))
    }

    /// Range of transducer `index` if fresh, else `None` (stale or never measured).
    pub fn sonar_range_m(&self, index: usize, now_s: f64, max_age_s: f64) -> Option<f64> {
        let r = self.sonar.get(index)?;
        (now_s - r.stamp_s <= max_age_s).then_some(r.range_m)
    }

    pub fn stalled(&self) -> bool {
        self.stall_left || self.stall_right
    }

    pub fn bumped(&self) -> bool {
        self.bumpers_front != 0 || self.bumpers_rear != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sonar_point_is_carried_along_with_odometry() {
        let mut s = RobotState::default();
        // Sonar 3 points 10° left of forward from (0.166, 0.027).
        s.record_sonar(3, 1.0, 0.0);
        let p0 = s.sonar_point(3, 0.0, 1.0).unwrap();
        let h = 10f64.to_radians();
        assert!((p0.x - (0.166 + h.cos())).abs() < 1e-12);
        assert!((p0.y - (0.027 + h.sin())).abs() < 1e-12);
        // Drive 0.5 m straight ahead: the same world point is 0.5 m closer in x.
        s.odom_from_robot = Pose2::new(0.5, 0.0, 0.0);
        let p1 = s.sonar_point(3, 0.2, 1.0).unwrap();
        assert!((p1.x - (p0.x - 0.5)).abs() < 1e-12 && (p1.y - p0.y).abs() < 1e-12);
        // Too old: gone.
        assert!(s.sonar_point(3, 1.5, 1.0).is_none());
    }
}
