//! Behavior coordination (SPEC §6 "Coordination", thesis §7.1.2): gains from the obstacle
//! distance and the goal distance, weights = product of a behavior's two gains normalised
//! over the behaviors, then arbitration (the heaviest behavior's command) or command fusion
//! (the weighted sum).
//!
//! Gains, with o = ramp of the obstacle distance d from `safe_m` (0) down to `critical_m`
//! (1), h = ramp of ρg from `homing_far_m` (0) down to `homing_close_m` (1), n = ramp of ρg
//! from `homing_close_m` (0) down to `homing_near_m` (1), h = n = 0 without markers:
//! corridor (1 − o)(1 − h); avoid o(1 − n); homing h·max(1 − o, n). Near the goal (n → 1)
//! homing is not subsumed by avoidance when the goal lies close to a wall or a box.

use crate::perception::features::{Feature, FeatureVector};

/// How the weighted behaviors become one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Winner takes all (subsumption by the largest weight).
    Arbitration,
    /// Weighted sum of the commands.
    Fusion,
}

/// Thresholds of the gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoordinationParams {
    pub mode: Mode,
    /// The feature the obstacle gain reads (a distance in m).
    pub obstacle_feature: Feature,
    pub critical_m: f64,
    pub safe_m: f64,
    pub homing_far_m: f64,
    pub homing_close_m: f64,
    pub homing_near_m: f64,
    /// Held by the safety layer (or standing still, not homing) this long, the set hands
    /// over to its escape behavior (s; `decide::escape`).
    pub blocked_after_s: f64,
}

impl Default for CoordinationParams {
    fn default() -> Self {
        Self {
            mode: Mode::Arbitration,
            obstacle_feature: Feature::Dc,
            critical_m: 0.7,
            safe_m: 1.2,
            homing_far_m: 4.5,
            homing_close_m: 3.5,
            homing_near_m: 1.0,
            blocked_after_s: 1.0,
        }
    }
}

/// 0 at `zero`, 1 at `one`, linear between, clamped (either order).
pub fn ramp(x: f64, zero: f64, one: f64) -> f64 {
    ((x - zero) / (one - zero)).clamp(0.0, 1.0)
}

/// The normalised weights [corridor, avoid, homing]; `present` marks which behaviors the
/// set has and can act (absent ones get 0). Falls back to the first present behavior when
/// every weight is 0.
pub fn weights(p: &CoordinationParams, f: &FeatureVector, present: [bool; 3]) -> [f64; 3] {
    let o = ramp(f.get(p.obstacle_feature), p.safe_m, p.critical_m);
    let (h, n) = if present[2] && f.get(Feature::MarkersVisible) == 1.0 {
        let rho = f.get(Feature::RhoG);
        (
            ramp(rho, p.homing_far_m, p.homing_close_m),
            ramp(rho, p.homing_close_m, p.homing_near_m),
        )
    } else {
        (0.0, 0.0)
    };
    let mut w = [(1.0 - o) * (1.0 - h), o * (1.0 - n), h * (1.0 - o).max(n)];
    for (wi, &on) in w.iter_mut().zip(&present) {
        if !on {
            *wi = 0.0;
        }
    }
    let total: f64 = w.iter().sum();
    if total > 1e-12 {
        w.iter_mut().for_each(|wi| *wi /= total);
    } else if let Some(i) = present.iter().position(|&b| b) {
        w = [0.0; 3];
        w[i] = 1.0;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn features(dc: f64, markers: Option<f64>) -> FeatureVector {
        let mut f = FeatureVector::default();
        f.set(Feature::Dc, dc);
        if let Some(rho) = markers {
            f.set(Feature::MarkersVisible, 1.0);
            f.set(Feature::RhoG, rho);
        }
        f
    }

    #[test]
    fn gains_follow_the_thresholds() {
        let p = CoordinationParams::default();
        let all = [true; 3];
        // Free, no markers: corridor only.
        assert_eq!(weights(&p, &features(3.0, None), all), [1.0, 0.0, 0.0]);
        // At the critical distance: avoidance only.
        assert_eq!(weights(&p, &features(0.5, None), all), [0.0, 1.0, 0.0]);
        // Half way between safe and critical: o = 0.5, weights 0.5 / 0.5.
        let w = weights(&p, &features(0.95, None), all);
        assert!(
            (w[0] - 0.5).abs() < 1e-12 && (w[1] - 0.5).abs() < 1e-12,
            "{w:?}"
        );
        // Markers close (ρ ≤ close), free: homing only.
        assert_eq!(weights(&p, &features(3.0, Some(2.0)), all), [0.0, 0.0, 1.0]);
        // Near the goal next to an obstacle: homing keeps the lead (n = 1 → avoid 0).
        assert_eq!(weights(&p, &features(0.4, Some(0.8)), all), [0.0, 0.0, 1.0]);
        // Markers far beyond homing_far_m: ignored.
        assert_eq!(weights(&p, &features(3.0, Some(6.0)), all), [1.0, 0.0, 0.0]);
        // A set without avoidance falls back to what it has.
        assert_eq!(
            weights(&p, &features(0.5, None), [true, false, false]),
            [1.0, 0.0, 0.0]
        );
        // Weights always sum to 1.
        for dc in [0.3, 0.8, 1.0, 2.0] {
            for rho in [None, Some(0.5), Some(2.0), Some(4.0)] {
                let w = weights(&p, &features(dc, rho), all);
                assert!(
                    (w.iter().sum::<f64>() - 1.0).abs() < 1e-12,
                    "{dc} {rho:?} {w:?}"
                );
            }
        }
    }

    #[test]
    fn ramp_is_linear_and_clamped_in_both_orders() {
        assert_eq!(ramp(0.5, 0.0, 1.0), 0.5);
        assert_eq!(ramp(2.0, 0.0, 1.0), 1.0);
        assert!((ramp(0.9, 1.2, 0.6) - 0.5).abs() < 1e-12);
        assert_eq!(ramp(0.1, 1.2, 0.6), 1.0);
    }
}
