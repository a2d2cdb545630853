//! Pioneer 3-DX parameters (subclass `p3dx-sh`), from SPEC §1 and the ARIA `p3dx-sh.p`
//! parameter file: body geometry, the 16-sonar ring, conversion factors and limits.

use crate::geom::Vec2;

/// Pose of one sonar transducer on the body: position in metres, beam heading in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarMount {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
}

impl SonarMount {
    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x_m, self.y_m)
    }
    pub fn heading_rad(&self) -> f64 {
        self.heading_deg.to_radians()
    }
}

const fn mount(x_mm: f64, y_mm: f64, heading_deg: f64) -> SonarMount {
    SonarMount {
        x_m: x_mm / 1000.0,
        y_m: y_mm / 1000.0,
        heading_deg,
    }
}

/// The 16 sonars of the P3-DX (front ring 0–7, rear ring 8–15), +x forward, +y left.
pub const SONAR_MOUNTS: [SonarMount; 16] = [
    mount(69.0, 136.0, 90.0),
    mount(114.0, 119.0, 50.0),
    mount(148.0, 78.0, 30.0),
    mount(166.0, 27.0, 10.0),
    mount(166.0, -27.0, -10.0),
    mount(148.0, -78.0, -30.0),
    mount(114.0, -119.0, -50.0),
    mount(69.0, -136.0, -90.0),
    mount(-157.0, -136.0, -90.0),
    mount(-203.0, -119.0, -130.0),
    mount(-237.0, -78.0, -150.0),
    mount(-255.0, -27.0, -170.0),
    mount(-255.0, 27.0, 170.0),
    mount(-237.0, 78.0, 150.0),
    mount(-203.0, 119.0, 130.0),
    mount(-157.0, 136.0, 90.0),
];

/// Number of sonar transducers on a P3-DX.
pub const SONAR_COUNT: usize = 16;
/// Maximum sonar range; a reading at or beyond it means "no echo".
pub const SONAR_MAX_RANGE_M: f64 = 5.0;
/// One transducer per ring fires every 40 ms.
pub const SONAR_FIRING_PERIOD_S: f64 = 0.040;
/// The robot sends a server information packet every 100 ms.
pub const SIP_PERIOD_S: f64 = 0.100;
/// ARCOS stops the motors after hearing nothing for about this long.
pub const WATCHDOG_S: f64 = 2.0;

/// Body width (mm 425).
pub const WIDTH_M: f64 = 0.425;
/// Body length (mm 511): 210 mm in front of the axle, 301 mm behind it.
pub const LENGTH_M: f64 = 0.511;
pub const FRONT_FROM_AXLE_M: f64 = 0.210;
pub const REAR_FROM_AXLE_M: f64 = 0.301;
/// Radius of the enclosing circle used by ARIA (mm 250).
pub const RADIUS_M: f64 = 0.250;

/// Wheel-to-wheel distance implied by DiffConvFactor 0.0056 (rad per mm/s of wheel speed
/// difference per second): ω = (R − L)·0.0056 rad/s per (mm/s), i.e. 1/0.0056 mm ≈ 0.1786 m.
pub const DIFF_CONV_FACTOR: f64 = 0.0056;
pub const WHEEL_BASE_M: f64 = 1.0 / DIFF_CONV_FACTOR / 1000.0;
/// ARCOS angle units: 4096 per revolution.
pub const ANGLE_CONV_FACTOR_RAD: f64 = std::f64::consts::TAU / 4096.0;
/// VEL2 wheel units: 20 mm/s.
pub const VEL2_DIVISOR_MM_S: f64 = 20.0;
pub const DIST_CONV_FACTOR: f64 = 1.0;
pub const VEL_CONV_FACTOR: f64 = 1.0;
pub const RANGE_CONV_FACTOR: f64 = 1.0;

/// Absolute limits of the platform (ARIA's `MaxVelocity`, `MaxRVelocity`): the most a
/// motion command can encode, not what a P3-DX may be driven at.
pub const MAX_V_M_S: f64 = 2.2;
pub const MAX_W_DEG_S: f64 = 500.0;

/// The P3-DX firmware's own motion limits (ARCOS FLASH defaults: TransVelMax 1500 mm/s,
/// RotVelMax 300 deg/s, TransAccel/TransDecel 300 mm/s², RotAccel/RotDecel 100 deg/s²):
/// the ceiling of every behavior set's `[limits]` and of the safety layer. A robot whose
/// CONFIG packet reports lower limits lowers them further (`Limits::clamped_to_robot`).
pub const FIRMWARE_MAX_V_M_S: f64 = 1.5;
pub const FIRMWARE_MAX_W_DEG_S: f64 = 300.0;
pub const FIRMWARE_ACCEL_M_S2: f64 = 0.3;
pub const FIRMWARE_ROT_ACCEL_DEG_S2: f64 = 100.0;

/// The four corners of the body rectangle in the robot frame (front-left first, counter-clockwise).
pub fn footprint_corners() -> [Vec2; 4] {
    let hw = WIDTH_M / 2.0;
    [
        Vec2::new(FRONT_FROM_AXLE_M, hw),
        Vec2::new(-REAR_FROM_AXLE_M, hw),
        Vec2::new(-REAR_FROM_AXLE_M, -hw),
        Vec2::new(FRONT_FROM_AXLE_M, -hw),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sonar_ring_is_left_right_symmetric() {
        // Front ring i mirrors 7−i, rear ring 8+i mirrors 15−i: y and heading negate.
        for i in 0..4 {
            for (a, b) in [(i, 7 - i), (8 + i, 15 - i)] {
                let (ma, mb) = (SONAR_MOUNTS[a], SONAR_MOUNTS[b]);
                assert_eq!(ma.x_m, mb.x_m);
                assert_eq!(ma.y_m, -mb.y_m);
                assert_eq!(ma.heading_deg, -mb.heading_deg);
            }
        }
    }

    #[test]
    fn wheel_base_matches_diff_conv_factor() {
        // 1 / 0.0056 mm = 178.57 mm
        assert!((WHEEL_BASE_M - 0.178_571).abs() < 1e-5);
    }
}
