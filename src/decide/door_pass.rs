//! Door passing without floor markers (thesis App. E's "door passing behavior"): steer at
//! the door the detector (`learn::doors`) finds nearest ahead, then drive straight through
//! once it is too close to be detected.
//!
//! Each tick takes the detections of the newest panorama. The *target* is the detection
//! within ±[`ACQUIRE_HALF_RAD`] of the heading nearest to it; ω = k·azimuth with k =
//! [`GAIN_PER_S`], clamped to ±[`MAX_TURN_RAD_S`], at v = [`CRUISE_M_S`] while the target
//! lies within ±[`DRIVE_HALF_RAD`] (beyond, the robot turns in place). Without a target the
//! last ω decays by half a tick while the robot keeps going: the detector misses a door
//! closer than about 1.5 m (a 0.9 m door spans more than the 32° window), which is where
//! the robot, already aimed, needs only to go straight. A behavior of its own, not fed to
//! the learned homing behavior.

use crate::learn::doors::Detection;

/// Detections this far off the heading are not taken as the door to pass.
pub const ACQUIRE_HALF_RAD: f64 = 50.0 * std::f64::consts::PI / 180.0;
/// Beyond this the robot turns in place towards the target.
pub const DRIVE_HALF_RAD: f64 = 25.0 * std::f64::consts::PI / 180.0;
/// Turn rate per radian of target azimuth (1/s): 10° off turns 8.6°/s.
pub const GAIN_PER_S: f64 = 0.86;
/// The thesis's robot ran at ≤ 10–15 °/s.
pub const MAX_TURN_RAD_S: f64 = 15.0 * std::f64::consts::PI / 180.0;
/// The thesis's 60–150 mm/s.
pub const CRUISE_M_S: f64 = 0.15;

/// The behavior's state: the last turn rate.
#[derive(Debug, Clone, Default)]
pub struct DoorPass {
    w_rad_s: f64,
}

impl DoorPass {
    pub fn new() -> Self {
        Self::default()
    }

    /// (v m/s, ω rad/s) for this tick's detections.
    pub fn step(&mut self, detections: &[Detection]) -> (f64, f64) {
        let target = detections
            .iter()
            .filter(|d| d.azimuth_rad.abs() <= ACQUIRE_HALF_RAD)
            .min_by(|a, b| a.azimuth_rad.abs().total_cmp(&b.azimuth_rad.abs()));
        match target {
            Some(d) => {
                self.w_rad_s = (GAIN_PER_S * d.azimuth_rad).clamp(-MAX_TURN_RAD_S, MAX_TURN_RAD_S);
                let v = if d.azimuth_rad.abs() <= DRIVE_HALF_RAD {
                    CRUISE_M_S
                } else {
                    0.0
                };
                (v, self.w_rad_s)
            }
            None => {
                self.w_rad_s *= 0.5;
                (CRUISE_M_S, self.w_rad_s)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(deg: f64) -> Detection {
        Detection {
            azimuth_rad: deg.to_radians(),
            peak: 0.9,
            width_rad: 0.2,
        }
    }

    /// The nearest detection ahead is steered at proportionally (10° → 8.6°/s), a far-off
    /// one turns in place at the clamp, none beyond 50° is taken, and without a target the
    /// turn halves each tick while the robot drives on.
    #[test]
    fn steers_at_the_nearest_door_ahead() {
        let mut b = DoorPass::new();
        let (v, w) = b.step(&[det(-40.0), det(10.0), det(120.0)]);
        assert_eq!(v, CRUISE_M_S);
        assert!((w - 0.86 * 10f64.to_radians()).abs() < 1e-12);
        let (v, w) = b.step(&[det(40.0)]);
        assert_eq!(v, 0.0);
        assert!((w - MAX_TURN_RAD_S).abs() < 1e-12);
        let (v, w) = b.step(&[det(60.0)]);
        assert_eq!(v, CRUISE_M_S);
        assert!((w - MAX_TURN_RAD_S / 2.0).abs() < 1e-12);
    }
}
