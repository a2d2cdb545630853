//! The sonar wander, the thesis's teacher behavior (§5.1.3, §7.2): drive straight; when the
//! front closes, slow down and turn away from the nearer side; keep the turn direction
//! until the front is clear again, so corners and dead ends are left instead of
//! oscillated in; optionally interrupt at random times with a random heading change, so
//! demonstrations are not dominated by already-aligned states (§7.2).
//!
//! It reads sonar ranges only. The turn flag follows the thesis convention: −1 left,
//! +1 right, 0 no turn (§3.2).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp};
use serde::{Deserialize, Serialize};

use crate::geom::wrap_angle;
use crate::motion::Command;
use crate::robot::state::RobotState;

/// Parameters of the wander (the `[[behaviors]]` entry with `kind = "sonar_wander"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WanderParams {
    /// Speed on a free path (m/s).
    pub cruise_v_m_s: f64,
    /// Turn rate while avoiding (deg/s).
    pub turn_rate_deg_s: f64,
    /// Front range below which the robot slows and turns (m).
    pub front_turn_m: f64,
    /// Front range below which it turns in place (m).
    pub front_stop_m: f64,
    /// Extra front range needed before a turn ends (hysteresis, m).
    pub front_hysteresis_m: f64,
    /// Side range below which it steers away from a side obstacle (m).
    pub side_keep_m: f64,
    /// Steering gain away from side obstacles (rad/s per m of intrusion).
    pub side_gain_rad_s_per_m: f64,
    /// Mean time between random heading perturbations (s); 0 disables them.
    pub perturb_mean_interval_s: f64,
    /// Largest random heading change (deg).
    pub perturb_max_deg: f64,
    /// Sonar echoes older than this are treated as free space (s).
    pub max_sonar_age_s: f64,
}

impl Default for WanderParams {
    fn default() -> Self {
        Self {
            cruise_v_m_s: 0.3,
            turn_rate_deg_s: 35.0,
            front_turn_m: 1.0,
            front_stop_m: 0.45,
            front_hysteresis_m: 0.25,
            side_keep_m: 0.55,
            side_gain_rad_s_per_m: 1.5,
            perturb_mean_interval_s: 0.0,
            perturb_max_deg: 60.0,
            max_sonar_age_s: 1.0,
        }
    }
}

/// Sonar groups: front (±10°, ±30°), left side (90°, 50°), right side (−50°, −90°).
const FRONT: [usize; 4] = [2, 3, 4, 5];
const LEFT: [usize; 2] = [0, 1];
const RIGHT: [usize; 2] = [6, 7];

/// A heading perturbation in progress: turn until the odometry heading reaches the target.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Perturbation {
    target_heading_rad: f64,
}

#[derive(Debug, Clone)]
pub struct SonarWander {
    p: WanderParams,
    /// −1 turning left, +1 turning right, 0 not turning (thesis convention).
    turn_flag: i8,
    rng: ChaCha8Rng,
    next_perturb_s: f64,
    perturbation: Option<Perturbation>,
}

impl SonarWander {
    pub fn new(p: WanderParams, seed: u64) -> Self {
        let mut w = Self {
            p,
            turn_flag: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_perturb_s: f64::INFINITY,
            perturbation: None,
        };
        w.next_perturb_s = w.draw_interval(0.0);
        w
    }

    /// The previous-turn flag of §3.2: −1 left, +1 right, 0 none.
    pub fn turn_flag(&self) -> i8 {
        self.turn_flag
    }

    fn draw_interval(&mut self, now_s: f64) -> f64 {
        if self.p.perturb_mean_interval_s <= 0.0 {
            return f64::INFINITY;
        }
        let exp = Exp::new(1.0 / self.p.perturb_mean_interval_s)
            .expect("mean interval > 0 checked above");
        now_s + exp.sample(&mut self.rng)
    }

    fn min_range(&self, state: &RobotState, group: &[usize], now_s: f64) -> f64 {
        group
            .iter()
            .filter_map(|&i| state.sonar_range_m(i, now_s, self.p.max_sonar_age_s))
            .fold(f64::INFINITY, f64::min)
    }

    pub fn step(&mut self, state: &RobotState, t_s: f64) -> Command {
        let p = self.p;
        let front = self.min_range(state, &FRONT, t_s);
        let left = self.min_range(state, &LEFT, t_s);
        let right = self.min_range(state, &RIGHT, t_s);
        let turn_rate = p.turn_rate_deg_s.to_radians();

        // A turn ends only once the front is clear by the hysteresis margin.
        if self.turn_flag != 0 && front > p.front_turn_m + p.front_hysteresis_m {
            self.turn_flag = 0;
        }
        if self.turn_flag == 0 && front < p.front_turn_m {
            // Turn away from the nearer side; the flag then holds through the dead end.
            self.turn_flag = if left < right { 1 } else { -1 };
            self.perturbation = None;
        }
        if self.turn_flag != 0 {
            let ramp =
                ((front - p.front_stop_m) / (p.front_turn_m - p.front_stop_m)).clamp(0.0, 1.0);
            let w = -(self.turn_flag as f64) * turn_rate;
            return Command {
                v_m_s: p.cruise_v_m_s * ramp,
                w_rad_s: w,
            };
        }

        if self.perturbation.is_none() && t_s >= self.next_perturb_s {
            let max = p.perturb_max_deg.to_radians();
            let delta = self.rng.random_range(-max..=max);
            self.perturbation = Some(Perturbation {
                target_heading_rad: wrap_angle(state.odom_from_robot.heading_rad + delta),
            });
        }
        if let Some(pert) = self.perturbation {
            let err = wrap_angle(pert.target_heading_rad - state.odom_from_robot.heading_rad);
            if err.abs() < 3f64.to_radians() {
                self.perturbation = None;
                self.next_perturb_s = self.draw_interval(t_s);
            } else {
                // Half speed while re-orienting; 2 (rad/s)/rad brings the error down in ~0.5 s.
                return Command {
                    v_m_s: 0.5 * p.cruise_v_m_s,
                    w_rad_s: (2.0 * err).clamp(-turn_rate, turn_rate),
                };
            }
        }

        // Free path: keep away from side obstacles closer than side_keep_m.
        let push_left = (p.side_keep_m - right).max(0.0);
        let push_right = (p.side_keep_m - left).max(0.0);
        let w = (p.side_gain_rad_s_per_m * (push_left - push_right)).clamp(-turn_rate, turn_rate);
        Command {
            v_m_s: p.cruise_v_m_s,
            w_rad_s: w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::params::SONAR_COUNT;

    fn state_with(ranges: [f64; SONAR_COUNT], t_s: f64) -> RobotState {
        let mut s = RobotState {
            stamp_s: t_s,
            ..RobotState::default()
        };
        for (i, r) in ranges.iter().enumerate() {
            s.record_sonar(i, *r, t_s);
        }
        s
    }

    #[test]
    fn drives_straight_when_free() {
        let mut w = SonarWander::new(WanderParams::default(), 1);
        let c = w.step(&state_with([5.0; 16], 0.0), 0.0);
        assert_eq!(
            c,
            Command {
                v_m_s: 0.3,
                w_rad_s: 0.0
            }
        );
        assert_eq!(w.turn_flag(), 0);
    }

    #[test]
    fn turns_away_from_the_nearer_side_and_keeps_the_direction() {
        let p = WanderParams::default();
        let mut w = SonarWander::new(p, 1);
        let mut r = [5.0; 16];
        r[3] = 0.7; // front closing
        r[0] = 0.8; // left nearer than right
        r[7] = 2.0;
        let c = w.step(&state_with(r, 0.0), 0.0);
        assert_eq!(w.turn_flag(), 1, "turning right");
        assert!(c.w_rad_s < 0.0);
        // v ramps linearly between front_stop_m and front_turn_m.
        let ramp = (0.7 - p.front_stop_m) / (p.front_turn_m - p.front_stop_m);
        assert!((c.v_m_s - p.cruise_v_m_s * ramp).abs() < 1e-12);
        // In the dead end the right side becomes nearer: the direction is kept.
        r[0] = 2.0;
        r[7] = 0.5;
        r[3] = 0.4;
        let c = w.step(&state_with(r, 0.1), 0.1);
        assert_eq!(w.turn_flag(), 1);
        assert!(c.w_rad_s < 0.0 && c.v_m_s == 0.0);
        // Front clear but within the hysteresis: still turning; beyond it: done.
        r[3] = p.front_turn_m + 0.1;
        w.step(&state_with(r, 0.2), 0.2);
        assert_eq!(w.turn_flag(), 1);
        r[3] = p.front_turn_m + p.front_hysteresis_m + 0.1;
        w.step(&state_with(r, 0.3), 0.3);
        assert_eq!(w.turn_flag(), 0);
    }

    #[test]
    fn perturbations_are_seeded_and_reach_their_heading() {
        let p = WanderParams {
            perturb_mean_interval_s: 5.0,
            ..Default::default()
        };
        let mut a = SonarWander::new(p, 42);
        let b = SonarWander::new(p, 42);
        assert_eq!(a.next_perturb_s, b.next_perturb_s);
        let t = a.next_perturb_s;
        let mut s = state_with([5.0; 16], t);
        let c = a.step(&s, t);
        let target = a
            .perturbation
            .expect("perturbation started")
            .target_heading_rad;
        if target.abs() >= 3f64.to_radians() {
            assert_eq!(c.w_rad_s.signum(), target.signum());
        }
        s.odom_from_robot.heading_rad = target;
        a.step(&s, t + 0.1);
        assert!(a.perturbation.is_none() && a.next_perturb_s > t);
    }
}
