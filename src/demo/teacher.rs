//! Scripted teachers: closed-loop controllers on the simulator's ground truth that produce
//! the demonstrations the behaviors learn from (SPEC §5: "scripted teachers in simulation
//! stand in for the human").
//!
//! Every teacher passes its rotational command through a first-order lag
//! ω ← ω + (dt/τ)(ω_target − ω), as a human on a joystick does, so that the demonstrated
//! (ω, x₁, x₂) trajectories are smooth and ω̇ is a function of the state (the dynamical
//! systems of SPEC §6 learn exactly that).
//! - Corridor: ω_target = −k_y·offset − k_θ·sin(heading), constant cruise speed.
//! - Avoid: steer toward the true θsafe (a free lane as in the catalog's definition and
//!   parameters, ties to the previous turn), ω_target = k·θsafe; the stop model
//!   v/vmax = clamp((dc − d_stop)/(d_slow − d_stop), 0, 1) with dc the true nearest obstacle
//!   over ±30° (slow down as the free space ahead shrinks, turn on the spot when it is
//!   gone); no free lane: turn on the spot toward the previous turn side.
//! - Homing: the polar pose controller (Astolfi): ω_target = k_α·αg + k_β·βg,
//!   v = min(v_max, k_ρ·ρg·cos αg), stop inside `stop_radius_m`. The gains put both roots of
//!   the linearised (α, β) dynamics, λ² + (k_α − k_ρ)λ + k_ρk_β = 0, at 0.25 and 0.6 s⁻¹,
//!   faster than ρ's k_ρ = 0.15 s⁻¹, so the heading has converged when the robot arrives.

use std::sync::Arc;

use crate::decide::{Policy, PolicyInput};
use crate::motion::Command;
use crate::perception::features::FeatureParams;
use crate::sim::truth::{
    corridor_truth, homing_truth, lane_free_length_m, min_range_m, safe_heading_truth,
};
use crate::sim::world::{MarkerPair, World};

/// The joystick lag shared by every teacher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lag {
    /// Time constant τ (s).
    pub tau_s: f64,
    /// Control period dt (s).
    pub dt_s: f64,
    w_rad_s: f64,
}

impl Lag {
    pub fn new(tau_s: f64, dt_s: f64) -> Self {
        Self {
            tau_s,
            dt_s,
            w_rad_s: 0.0,
        }
    }
    fn step(&mut self, target_rad_s: f64) -> f64 {
        self.w_rad_s += (self.dt_s / self.tau_s).min(1.0) * (target_rad_s - self.w_rad_s);
        self.w_rad_s
    }
}

fn clamp_abs(x: f64, max: f64) -> f64 {
    x.clamp(-max, max)
}

/// Half-width of the critical zone dc is measured over (the catalog's ±30°).
const CRITICAL_ZONE_HALF_DEG: f64 = 30.0;

/// How far along its axis the corridor teacher looks for the two walls (m); without them
/// it has no corridor to follow.
pub const CORRIDOR_TEACHER_LOOKAHEAD_M: f64 = 5.0;

/// Corridor centering.
#[derive(Debug, Clone)]
pub struct CorridorTeacher {
    pub world: Arc<World>,
    pub cruise_v_m_s: f64,
    pub max_w_rad_s: f64,
    /// rad/s per metre of offset.
    pub k_offset: f64,
    /// rad/s per unit sin(heading).
    pub k_heading: f64,
    pub lag: Lag,
}

impl CorridorTeacher {
    pub fn new(world: Arc<World>, dt_s: f64) -> Self {
        Self {
            world,
            cruise_v_m_s: 0.3,
            max_w_rad_s: 40f64.to_radians(),
            // ÿ + k_θ ẏ + v k_y y = 0 critically damped at v = 0.3: k_θ² = 4 v k_y.
            k_offset: 0.8,
            k_heading: 1.0,
            lag: Lag::new(0.4, dt_s),
        }
    }
}

impl Policy for CorridorTeacher {
    fn command(&mut self, input: &PolicyInput) -> Command {
        let Some(pose) = input.true_pose else {
            return Command::STOP;
        };
        let target = match corridor_truth(&self.world, &pose, CORRIDOR_TEACHER_LOOKAHEAD_M) {
            Some(c) => clamp_abs(
                -self.k_offset * c.offset_left_m - self.k_heading * c.heading_rad.sin(),
                self.max_w_rad_s,
            ),
            None => 0.0,
        };
        Command {
            v_m_s: self.cruise_v_m_s,
            w_rad_s: self.lag.step(target),
        }
    }
}

/// Obstacle evasion with the stop behavior.
#[derive(Debug, Clone)]
pub struct AvoidTeacher {
    pub world: Arc<World>,
    pub max_v_m_s: f64,
    pub max_w_rad_s: f64,
    /// rad/s per rad of θsafe.
    pub k_safe: f64,
    /// The lane the teacher's θsafe keeps free.
    pub lane_half_width_m: f64,
    pub lane_length_m: f64,
    /// Stop model: v = 0 at dc ≤ d_stop, v_max at dc ≥ d_slow. With d_stop below
    /// lane half-width / sin 30° (0.9 m) an obstacle that stops the robot always lies in
    /// the lane straight ahead, so θsafe ≠ 0 then and the robot turns: no deadlock.
    pub d_stop_m: f64,
    pub d_slow_m: f64,
    /// +1 last turned left, −1 right.
    turn_sign: f64,
    pub lag: Lag,
}

impl AvoidTeacher {
    pub fn new(world: Arc<World>, dt_s: f64, first_turn_left: bool) -> Self {
        Self {
            world,
            max_v_m_s: 0.3,
            max_w_rad_s: 40f64.to_radians(),
            k_safe: 1.5,
            // The catalog's θsafe lane, so the feature the behavior learns from describes
            // the lane the teacher steers along.
            lane_half_width_m: FeatureParams::default().safe_clearance_m,
            lane_length_m: FeatureParams::default().safe_lookahead_m,
            d_stop_m: 0.45,
            d_slow_m: 1.2,
            turn_sign: if first_turn_left { 1.0 } else { -1.0 },
            lag: Lag::new(0.4, dt_s),
        }
    }
}

impl Policy for AvoidTeacher {
    fn command(&mut self, input: &PolicyInput) -> Command {
        let Some(pose) = input.true_pose else {
            return Command::STOP;
        };
        let safe = safe_heading_truth(
            &self.world,
            &pose,
            self.lane_half_width_m,
            self.lane_length_m,
            self.turn_sign,
        );
        let (target, v) = match safe {
            Some(b) => {
                if b.abs() > 1e-9 {
                    self.turn_sign = b.signum();
                }
                let zone = CRITICAL_ZONE_HALF_DEG.to_radians();
                let (dc_m, _) = min_range_m(&self.world, &pose, -zone, zone, 5.0);
                let frac =
                    ((dc_m - self.d_stop_m) / (self.d_slow_m - self.d_stop_m)).clamp(0.0, 1.0);
                (
                    clamp_abs(self.k_safe * b, self.max_w_rad_s),
                    self.max_v_m_s * frac,
                )
            }
            None => (self.turn_sign * self.max_w_rad_s, 0.0),
        };
        Command {
            v_m_s: v,
            w_rad_s: self.lag.step(target),
        }
    }
}

/// What the escape teacher is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
enum EscapePhase {
    Driving,
    /// Turning in place; +1 left, −1 right.
    Turning(f64),
}

/// The stop behavior and turning in place (see the module docs).
#[derive(Debug, Clone)]
pub struct EscapeTeacher {
    pub world: Arc<World>,
    pub cruise_v_m_s: f64,
    pub max_w_rad_s: f64,
    /// Half-width of the lane that must be free ahead (the robot's half-width, 0.21 m,
    /// plus a margin).
    pub lane_half_width_m: f64,
    /// Lane free for less than this (m, from the robot centre): blocked.
    pub block_m: f64,
    /// Lane free for at least this (m): go on.
    pub free_m: f64,
    phase: EscapePhase,
    pub lag: Lag,
}

/// Bearings whose free range says how free a side is (rad, the left side; mirrored right).
const ESCAPE_SIDE_DEG: (f64, f64) = (20.0, 160.0);
/// Ray step and range cap of that measure.
const ESCAPE_SIDE_STEP_DEG: f64 = 5.0;
const ESCAPE_SIDE_CAP_M: f64 = 3.0;

impl EscapeTeacher {
    pub fn new(world: Arc<World>, dt_s: f64) -> Self {
        Self {
            world,
            cruise_v_m_s: 0.25,
            max_w_rad_s: 40f64.to_radians(),
            lane_half_width_m: 0.3,
            block_m: 0.65,
            free_m: 1.2,
            phase: EscapePhase::Driving,
            lag: Lag::new(0.3, dt_s),
        }
    }

    /// Mean true free range (capped) over the side's bearings; `sign` +1 left, −1 right.
    fn side_free_m(&self, pose: &crate::geom::Pose2, sign: f64) -> f64 {
        let (lo, hi) = ESCAPE_SIDE_DEG;
        let n = ((hi - lo) / ESCAPE_SIDE_STEP_DEG).round() as usize;
        let total: f64 = (0..=n)
            .map(|i| {
                let b = sign * (lo + ESCAPE_SIDE_STEP_DEG * i as f64).to_radians();
                self.world
                    .raycast(pose.position(), pose.heading_rad + b, ESCAPE_SIDE_CAP_M)
                    .unwrap_or(ESCAPE_SIDE_CAP_M)
            })
            .sum();
        total / (n + 1) as f64
    }
}

impl Policy for EscapeTeacher {
    fn command(&mut self, input: &PolicyInput) -> Command {
        let Some(pose) = input.true_pose else {
            return Command::STOP;
        };
        let ahead_m =
            lane_free_length_m(&self.world, &pose, 0.0, self.lane_half_width_m, self.free_m);
        self.phase = match self.phase {
            EscapePhase::Driving if ahead_m < self.block_m => {
                let left = self.side_free_m(&pose, 1.0);
                let right = self.side_free_m(&pose, -1.0);
                EscapePhase::Turning(if left >= right { 1.0 } else { -1.0 })
            }
            EscapePhase::Turning(_) if ahead_m >= self.free_m => EscapePhase::Driving,
            phase => phase,
        };
        match self.phase {
            EscapePhase::Driving => Command {
                v_m_s: self.cruise_v_m_s,
                w_rad_s: self.lag.step(0.0),
            },
            EscapePhase::Turning(sign) => Command {
                v_m_s: 0.0,
                w_rad_s: self.lag.step(sign * self.max_w_rad_s),
            },
        }
    }
}

/// Homing to a marker pair's goal pose.
#[derive(Debug, Clone)]
pub struct HomingTeacher {
    pub pair: MarkerPair,
    pub max_v_m_s: f64,
    pub max_w_rad_s: f64,
    pub k_rho: f64,
    pub k_alpha: f64,
    pub k_beta: f64,
    pub stop_radius_m: f64,
    pub lag: Lag,
}

impl HomingTeacher {
    pub fn new(pair: MarkerPair, dt_s: f64) -> Self {
        // Astolfi's conditions k_ρ > 0, k_β < 0 (here the sign is folded into βg's
        // convention: β_Astolfi = −βg), k_α > k_ρ; roots see the module docs.
        Self {
            pair,
            max_v_m_s: 0.3,
            max_w_rad_s: 40f64.to_radians(),
            k_rho: 0.15,
            k_alpha: 1.0,
            k_beta: 1.0,
            stop_radius_m: 0.01,
            lag: Lag::new(0.3, dt_s),
        }
    }
}

impl Policy for HomingTeacher {
    fn command(&mut self, input: &PolicyInput) -> Command {
        let Some(pose) = input.true_pose else {
            return Command::STOP;
        };
        let h = homing_truth(&self.pair, &pose);
        if h.rho_m < self.stop_radius_m {
            return Command {
                v_m_s: 0.0,
                w_rad_s: self.lag.step(0.0),
            };
        }
        let target = clamp_abs(
            self.k_alpha * h.alpha_g_rad + self.k_beta * h.beta_g_rad,
            self.max_w_rad_s,
        );
        Command {
            v_m_s: (self.k_rho * h.rho_m * h.alpha_g_rad.cos().max(0.0)).min(self.max_v_m_s),
            w_rad_s: self.lag.step(target),
        }
    }
}
