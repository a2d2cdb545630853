//! Folds successive SIP positions (15-bit XPOS/YPOS, 4096-per-turn THPOS) into a continuous
//! pose in metres and radians.
//!
//! XPOS/YPOS wrap every 32768 units, so only the difference between two SIPs means anything;
//! a difference beyond ±0x1000 (4 m at DistConvFactor 1) is taken as a wrap, the rule of
//! ARIA's `processMotorPacket`. The first SIP sets the pose to its raw values, as ARIA does.

use crate::geom::{wrap_angle, Pose2};

use super::params::{ANGLE_CONV_FACTOR_RAD, DIST_CONV_FACTOR};
use super::sip::Sip;

/// Largest believable position change between two SIPs, in raw units.
const WRAP_THRESHOLD: i32 = 0x1000;
/// Period of the 15-bit position counters.
const POS_PERIOD: i32 = 0x8000;

/// Continuous odometry from SIP raw positions.
#[derive(Debug, Clone, Default)]
pub struct Odometry {
    last: Option<(u16, u16, i16)>,
    x_mm: f64,
    y_mm: f64,
    heading_rad: f64,
}

/// Difference of two 15-bit counters with the ARIA wrap rule.
pub fn wrapped_delta(now: u16, last: u16) -> i32 {
    let mut q = i32::from(now & 0x7FFF) - i32::from(last & 0x7FFF);
    if q > WRAP_THRESHOLD {
        q -= POS_PERIOD;
    }
    if q < -WRAP_THRESHOLD {
        q += POS_PERIOD;
    }
    q
}

impl Odometry {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the history; the next SIP restarts from its raw pose (after SETO or reconnect).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Folds in one SIP and returns the new pose.
    pub fn update(&mut self, sip: &Sip) -> Pose2 {
        self.update_raw(sip.x_raw, sip.y_raw, sip.th_raw)
    }

    /// Folds in raw XPOS, YPOS, THPOS.
    pub fn update_raw(&mut self, x_raw: u16, y_raw: u16, th_raw: i16) -> Pose2 {
        match self.last {
            None => {
                self.x_mm = f64::from(x_raw & 0x7FFF) * DIST_CONV_FACTOR;
                self.y_mm = f64::from(y_raw & 0x7FFF) * DIST_CONV_FACTOR;
                self.heading_rad = wrap_angle(f64::from(th_raw) * ANGLE_CONV_FACTOR_RAD);
            }
            Some((lx, ly, lth)) => {
                self.x_mm += f64::from(wrapped_delta(x_raw, lx)) * DIST_CONV_FACTOR;
                self.y_mm += f64::from(wrapped_delta(y_raw, ly)) * DIST_CONV_FACTOR;
                let dth = i32::from(th_raw) - i32::from(lth);
                self.heading_rad =
                    wrap_angle(self.heading_rad + f64::from(dth) * ANGLE_CONV_FACTOR_RAD);
            }
        }
        self.last = Some((x_raw, y_raw, th_raw));
        self.pose()
    }

    /// The current pose (metres, radians in (−π, π]).
    pub fn pose(&self) -> Pose2 {
        Pose2::new(self.x_mm / 1000.0, self.y_mm / 1000.0, self.heading_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{PI, TAU};

    /// What an ARCOS robot would report for a true pose (mm, rad): 15-bit wrapped counters.
    fn raw(x_mm: f64, y_mm: f64, th_rad: f64) -> (u16, u16, i16) {
        let x = (x_mm.round() as i64).rem_euclid(0x8000) as u16;
        let y = (y_mm.round() as i64).rem_euclid(0x8000) as u16;
        let th = ((th_rad / ANGLE_CONV_FACTOR_RAD).round() as i64).rem_euclid(4096) as i16;
        (x, y, th)
    }

    #[test]
    fn delta_wrap_rule() {
        assert_eq!(wrapped_delta(10, 0x7FF0), 26);
        assert_eq!(wrapped_delta(0x7FF0, 10), -26);
        assert_eq!(wrapped_delta(500, 100), 400);
    }

    #[test]
    fn follows_a_long_circle_across_wraps() {
        // Closed form: a circle of radius 20 m at 1.5 m/s, centred at (100 m, −50 m) so both
        // counters wrap many times; one SIP per 100 ms for 5 laps.
        let (r_mm, v_mm_s, cx, cy) = (20_000.0, 1500.0, 100_000.0, -50_000.0);
        let w = v_mm_s / r_mm;
        let truth = |t: f64| {
            let a = w * t;
            (cx + r_mm * a.sin(), cy - r_mm * a.cos(), a)
        };
        let mut odo = Odometry::new();
        let (x0, y0, _) = truth(0.0);
        let (rx, ry, rth) = raw(x0, y0, 0.0);
        let start = odo.update_raw(rx, ry, rth);
        let laps = 5.0;
        let steps = (laps * TAU / w / 0.1) as usize;
        for k in 1..=steps {
            let t = k as f64 * 0.1;
            let (x, y, th) = truth(t);
            let (rx, ry, rth) = raw(x, y, th);
            let p = odo.update_raw(rx, ry, rth);
            // Rounding to whole mm per reading does not accumulate: each raw value is rounded
            // from the truth, so the error stays within 1 mm; heading within one tick.
            let ex = (p.x_m - start.x_m) * 1000.0 - (x - x0);
            let ey = (p.y_m - start.y_m) * 1000.0 - (y - y0);
            assert!(
                ex.abs() <= 1.0 && ey.abs() <= 1.0,
                "t={t}: error ({ex}, {ey}) mm"
            );
            let eth = wrap_angle(p.heading_rad - wrap_angle(th));
            assert!(
                eth.abs() <= ANGLE_CONV_FACTOR_RAD,
                "t={t}: heading error {eth}"
            );
        }
        assert!(odo.pose().heading_rad.abs() <= PI);
    }

    #[test]
    fn first_sip_sets_raw_pose_and_reset_restarts() {
        let mut odo = Odometry::new();
        let p = odo.update_raw(1000, 2000, 1024);
        assert!((p.x_m - 1.0).abs() < 1e-12 && (p.y_m - 2.0).abs() < 1e-12);
        assert!((p.heading_rad - PI / 2.0).abs() < 1e-12);
        odo.reset();
        let p = odo.update_raw(0, 0, 0);
        assert_eq!((p.x_m, p.y_m, p.heading_rad), (0.0, 0.0, 0.0));
    }
}
