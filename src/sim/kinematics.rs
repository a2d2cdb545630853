//! Pioneer 3-DX differential-drive kinematics with ARCOS-style velocity ramps.
//!
//! A `DiffDrive` holds the current translational and rotational velocity and ramps them
//! toward the setpoint of the last `BodyMotion`: for a `Twist` the translational and the
//! rotational velocity ramp separately (TransAccel/TransDecel, RotAccel/RotDecel); for
//! `Wheels` (VEL2) each wheel ramps on its own with the translational limits; an
//! `EmergencyStop` brings both wheels to rest at `ESTOP_DECEL_M_S2`. The pose is advanced
//! by the exact arc of a constant twist (`integrate_twist`), fed with the mean twist of
//! each sub-step, which is exact for a constant twist and second-order during a ramp.

use crate::geom::Pose2;
use crate::robot::params::{MAX_V_M_S, MAX_W_DEG_S, WHEEL_BASE_M};
use crate::sim::body::{BodyLimits, BodyMotion};

/// E_STOP deceleration per wheel: 5 m/s² stops the P3-DX from 1.5 m/s within 0.3 s, about
/// what the motor brakes do, and 17× the firmware's default 0.3 m/s².
pub const ESTOP_DECEL_M_S2: f64 = 5.0;

/// (left, right) wheel velocities of a twist for `WHEEL_BASE_M`.
pub fn twist_to_wheels(v_m_s: f64, w_rad_s: f64) -> (f64, f64) {
    let half = w_rad_s * WHEEL_BASE_M / 2.0;
    (v_m_s - half, v_m_s + half)
}

/// (v, ω) of wheel velocities for `WHEEL_BASE_M`.
pub fn wheels_to_twist(left_m_s: f64, right_m_s: f64) -> (f64, f64) {
    (
        (left_m_s + right_m_s) / 2.0,
        (right_m_s - left_m_s) / WHEEL_BASE_M,
    )
}

/// The pose after moving with constant (v, ω) for `dt_s`: the exact circular arc, and the
/// straight line when |ω·dt| is below 1e-9 rad (where the arc formula loses precision).
pub fn integrate_twist(pose: &Pose2, v_m_s: f64, w_rad_s: f64, dt_s: f64) -> Pose2 {
    let dth = w_rad_s * dt_s;
    let th = pose.heading_rad;
    if dth.abs() < 1e-9 {
        let mid = th + dth / 2.0;
        return Pose2::new(
            pose.x_m + v_m_s * dt_s * mid.cos(),
            pose.y_m + v_m_s * dt_s * mid.sin(),
            th + dth,
        );
    }
    let r = v_m_s / w_rad_s;
    Pose2::new(
        pose.x_m + r * ((th + dth).sin() - th.sin()),
        pose.y_m - r * ((th + dth).cos() - th.cos()),
        th + dth,
    )
}

/// Moves `cur` toward `target` for `dt_s`: `decel` while the speed magnitude falls (also
/// through zero when the sign changes), then `accel` while it rises. Both rates positive.
pub fn ramp(cur: f64, target: f64, accel: f64, decel: f64, dt_s: f64) -> f64 {
    let mut v = cur;
    let mut t = dt_s;
    if v != 0.0 && (target * v <= 0.0 || target.abs() < v.abs()) {
        let goal = if target * v > 0.0 { target } else { 0.0 };
        let need_s = (goal - v).abs() / decel;
        if need_s >= t {
            return v + (goal - v).signum() * decel * t;
        }
        v = goal;
        t -= need_s;
    }
    let dv = target - v;
    let step = accel * t;
    if dv.abs() <= step {
        target
    } else {
        v + dv.signum() * step
    }
}

/// The drive: setpoint, limits and current velocity state.
#[derive(Debug, Clone)]
pub struct DiffDrive {
    limits: BodyLimits,
    motion: BodyMotion,
    v_m_s: f64,
    w_rad_s: f64,
}

impl DiffDrive {
    /// At rest with a zero-twist setpoint.
    pub fn new(limits: BodyLimits) -> Self {
        Self {
            limits,
            motion: BodyMotion::Twist {
                v_m_s: 0.0,
                w_rad_s: 0.0,
            },
            v_m_s: 0.0,
            w_rad_s: 0.0,
        }
    }

    pub fn command(&mut self, motion: BodyMotion) {
        self.motion = motion;
    }

    pub fn motion(&self) -> BodyMotion {
        self.motion
    }

    pub fn limits(&self) -> BodyLimits {
        self.limits
    }

    /// Sets the limits, clamped to the platform maxima (2.2 m/s, 500 deg/s) and to positive
    /// rates (a zero acceleration would freeze the robot: 1 mm/s² is the floor).
    pub fn set_limits(&mut self, limits: BodyLimits) {
        let pos = |x: f64, max: f64| {
            if x.is_finite() {
                x.clamp(1e-3, max)
            } else {
                max
            }
        };
        self.limits = BodyLimits {
            max_v_m_s: pos(limits.max_v_m_s, MAX_V_M_S),
            max_w_rad_s: pos(limits.max_w_rad_s, MAX_W_DEG_S.to_radians()),
            accel_m_s2: pos(limits.accel_m_s2, f64::MAX),
            decel_m_s2: pos(limits.decel_m_s2, f64::MAX),
            rot_accel_rad_s2: pos(limits.rot_accel_rad_s2, f64::MAX),
            rot_decel_rad_s2: pos(limits.rot_decel_rad_s2, f64::MAX),
        };
    }

    /// Current (v, ω).
    pub fn twist(&self) -> (f64, f64) {
        (self.v_m_s, self.w_rad_s)
    }

    /// Current (left, right) wheel velocities.
    pub fn wheels(&self) -> (f64, f64) {
        twist_to_wheels(self.v_m_s, self.w_rad_s)
    }

    /// The wheel velocities the setpoint asks for (zero for an emergency stop).
    pub fn target_wheels(&self) -> (f64, f64) {
        match self.motion {
            BodyMotion::Twist { v_m_s, w_rad_s } => twist_to_wheels(
                self.clamp_v(v_m_s),
                w_rad_s.clamp(-self.limits.max_w_rad_s, self.limits.max_w_rad_s),
            ),
            BodyMotion::Wheels {
                left_m_s,
                right_m_s,
            } => (self.clamp_v(left_m_s), self.clamp_v(right_m_s)),
            BodyMotion::EmergencyStop => (0.0, 0.0),
        }
    }

    /// Stops the body instantly (a collision blocked it); the setpoint stays.
    pub fn halt(&mut self) {
        self.v_m_s = 0.0;
        self.w_rad_s = 0.0;
    }

    fn clamp_v(&self, v: f64) -> f64 {
        if v.is_finite() {
            v.clamp(-self.limits.max_v_m_s, self.limits.max_v_m_s)
        } else {
            0.0
        }
    }

    /// Ramps the velocity for `dt_s` and returns the mean (v, ω) over that interval.
    pub fn step(&mut self, dt_s: f64) -> (f64, f64) {
        let (v0, w0) = (self.v_m_s, self.w_rad_s);
        let l = self.limits;
        match self.motion {
            BodyMotion::Twist { v_m_s, w_rad_s } => {
                let w_target = if w_rad_s.is_finite() {
                    w_rad_s.clamp(-l.max_w_rad_s, l.max_w_rad_s)
                } else {
                    0.0
                };
                self.v_m_s = ramp(v0, self.clamp_v(v_m_s), l.accel_m_s2, l.decel_m_s2, dt_s);
                self.w_rad_s = ramp(w0, w_target, l.rot_accel_rad_s2, l.rot_decel_rad_s2, dt_s);
            }
            BodyMotion::Wheels {
                left_m_s,
                right_m_s,
            } => {
                let (wl, wr) = twist_to_wheels(v0, w0);
                let nl = ramp(wl, self.clamp_v(left_m_s), l.accel_m_s2, l.decel_m_s2, dt_s);
                let nr = ramp(
                    wr,
                    self.clamp_v(right_m_s),
                    l.accel_m_s2,
                    l.decel_m_s2,
                    dt_s,
                );
                (self.v_m_s, self.w_rad_s) = wheels_to_twist(nl, nr);
            }
            BodyMotion::EmergencyStop => {
                let (wl, wr) = twist_to_wheels(v0, w0);
                let nl = ramp(wl, 0.0, ESTOP_DECEL_M_S2, ESTOP_DECEL_M_S2, dt_s);
                let nr = ramp(wr, 0.0, ESTOP_DECEL_M_S2, ESTOP_DECEL_M_S2, dt_s);
                (self.v_m_s, self.w_rad_s) = wheels_to_twist(nl, nr);
            }
        }
        ((v0 + self.v_m_s) / 2.0, (w0 + self.w_rad_s) / 2.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn constant_twist_traces_the_closed_form_circle() {
        // v = 0.5 m/s, ω = 0.25 rad/s: radius 2 m, centre (0, 2) from the origin facing +x.
        let (v, w) = (0.5, 0.25);
        let mut p = Pose2::new(0.0, 0.0, 0.0);
        for k in 1..=400 {
            p = integrate_twist(&p, v, w, 0.01);
            let th = w * 0.01 * k as f64;
            let (x, y) = (2.0 * th.sin(), 2.0 - 2.0 * th.cos());
            // 400 steps of round-off: 1e-9 m is ample.
            assert!(
                (p.x_m - x).abs() < 1e-9 && (p.y_m - y).abs() < 1e-9,
                "step {k}"
            );
            assert!((crate::geom::wrap_angle(p.heading_rad - th)).abs() < 1e-9);
        }
        // One big step equals many small ones (exact arc, not Euler).
        let q = integrate_twist(&Pose2::new(0.0, 0.0, 0.0), v, w, 4.0);
        assert!((q.x_m - p.x_m).abs() < 1e-9 && (q.y_m - p.y_m).abs() < 1e-9);
        // Straight line.
        let s = integrate_twist(&Pose2::new(1.0, 1.0, PI / 4.0), 1.0, 0.0, 2.0);
        assert!(
            (s.x_m - (1.0 + 2f64.sqrt())).abs() < 1e-12
                && (s.y_m - (1.0 + 2f64.sqrt())).abs() < 1e-12
        );
    }

    #[test]
    fn ramp_times_equal_delta_v_over_a() {
        let mut d = DiffDrive::new(BodyLimits::default());
        d.command(BodyMotion::Twist {
            v_m_s: 0.6,
            w_rad_s: 0.0,
        });
        // 0.6 m/s at 0.3 m/s² takes 2.0 s: 199 steps of 10 ms are short of it, 200 reach it.
        for _ in 0..199 {
            d.step(0.01);
        }
        assert!((d.twist().0 - 0.597).abs() < 1e-9, "{:?}", d.twist());
        d.step(0.01);
        assert!((d.twist().0 - 0.6).abs() < 1e-12);
        // Reversing to −0.3 decelerates 0.6 → 0, then accelerates 0 → −0.3.
        d.set_limits(BodyLimits {
            decel_m_s2: 0.6,
            ..Default::default()
        });
        d.command(BodyMotion::Twist {
            v_m_s: -0.3,
            w_rad_s: 1.0,
        });
        // 1.0 s decel at 0.6 + 1.0 s accel at 0.3 = 2.0 s; ω = 1 rad/s at 100°/s² ≈ 0.573 s.
        d.step(0.5);
        assert!((d.twist().0 - 0.3).abs() < 1e-12);
        assert!((d.twist().1 - 0.5 * 100f64.to_radians()).abs() < 1e-12);
        d.step(1.0);
        assert!((d.twist().0 - (-0.15)).abs() < 1e-12, "{:?}", d.twist());
        assert!((d.twist().1 - 1.0).abs() < 1e-12);
        d.step(0.5);
        assert!((d.twist().0 - (-0.3)).abs() < 1e-12);
    }

    #[test]
    fn wheel_twist_conversion_uses_the_wheel_base() {
        let (l, r) = twist_to_wheels(0.4, 1.0);
        assert!(
            (l - (0.4 - WHEEL_BASE_M / 2.0)).abs() < 1e-15
                && (r - (0.4 + WHEEL_BASE_M / 2.0)).abs() < 1e-15
        );
        let (v, w) = wheels_to_twist(l, r);
        assert!((v - 0.4).abs() < 1e-15 && (w - 1.0).abs() < 1e-12);
        // Wheels mode: each wheel ramps on its own at 0.3 m/s².
        let mut d = DiffDrive::new(BodyLimits::default());
        d.command(BodyMotion::Wheels {
            left_m_s: 0.1,
            right_m_s: 0.3,
        });
        d.step(0.5);
        let (l, r) = d.wheels();
        assert!(
            (l - 0.1).abs() < 1e-12 && (r - 0.15).abs() < 1e-12,
            "{l} {r}"
        );
        d.step(0.5);
        let (v, w) = d.twist();
        assert!((v - 0.2).abs() < 1e-12 && (w - 0.2 / WHEEL_BASE_M).abs() < 1e-9);
    }

    #[test]
    fn emergency_stop_uses_the_fixed_deceleration() {
        let mut d = DiffDrive::new(BodyLimits::default());
        d.command(BodyMotion::Twist {
            v_m_s: 1.0,
            w_rad_s: 0.0,
        });
        d.step(10.0);
        d.command(BodyMotion::EmergencyStop);
        // 1.0 m/s at 5 m/s²: 0.5 after 0.1 s, at rest after 0.2 s.
        d.step(0.1);
        assert!((d.twist().0 - 0.5).abs() < 1e-12);
        d.step(0.1);
        assert_eq!(d.twist(), (0.0, 0.0));
    }
}
