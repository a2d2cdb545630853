//! The safety layer of SPEC §7 (thesis §4.2.2): limits, the sonar stop and the stops for
//! bumpers, stalls and stale inputs.
//!
//! The sonar stop is v = min(v, d/ts) with d the free travel of the robot's footprint
//! along the *commanded arc* before it would touch any fresh sonar echo, and ts the stop
//! time (2 s in the thesis). The robot can also brake at only `decel_m_s2`, so v is further
//! bounded by √(2·a·(d − d_stop)) — without that, at 1 m/s the d/ts rule asks for
//! 0.5 m/s² of braking, more than the P3-DX's default 0.3 m/s². Scaling v and ω by the same
//! factor keeps the path the behavior asked for, so the distance checked is the distance
//! driven. When the arc is blocked the robot may still turn in place, if the swept
//! footprint is free for that rotation.
//!
//! Echoes are points in the odometry frame, so a reading taken 300 ms ago is carried along
//! with the robot instead of being trusted in place; each echo stands for points every 5°
//! along the arc of its beam cone, because the sonar reports the nearest reflector anywhere
//! inside it. The points are remembered ([`super::echo_memory`]) until a later beam sees
//! through them, the robot has moved 1 m or turned 90° since, or 10 s have passed: an
//! obstacle that slips into a blind spot between the cones beside a front corner stays in
//! the way. Freshness is still required: the transducers facing the motion must have
//! echoes no older than `max_sonar_age_s`, or the robot stops.
//!
//! No parameter can switch this off in all but name: [`SafetyLayer::new`] clamps its
//! [`SafetyParams`] to floors and ceilings ([`SafetyParams::clamped`]) whoever built them,
//! and the config refuses values beyond them. The thesis drove at 60–150 mm/s with ts = 2 s
//! and a sonar cone of about ±15°; the bounds leave room for that and for the firmware's
//! 1.5 m/s, no more:
//!
//! - ts ≥ [`MIN_STOP_TIME_S`] = 1 s: twice the longest tolerated SIP age (0.5 s), so in
//!   the longest blind spell the layer allows, a robot at v = d/ts closes at most half the
//!   gap; and per 100 ms SIP at most a tenth of it.
//! - hard stop ≥ [`MIN_HARD_STOP_DISTANCE_M`] = 2 cm: two steps of the 1 cm free-travel
//!   search, so its rounding and a sonar range error of 1 % at 1 m cannot use it up.
//! - margin ≥ [`MIN_MARGIN_M`] = 3 cm: a remembered echo is carried by odometry for up
//!   to 1 m of travel; with 2 % odometry error it is then 2 cm off.
//! - cone half-angle ≥ [`MIN_SONAR_CONE_HALF_DEG`] = 10°: neighbouring front transducers
//!   are 20° apart, so at 10° their cone edges meet and an object between two axes lies
//!   in some cone; a zero cone would see only the axes.
//! - command age ≤ [`MAX_COMMAND_AGE_S`] = 1 s (ten ticks at 10 Hz, half the ARCOS
//!   watchdog; the sonar stop still acts on a tolerated old command every SIP), SIP age ≤
//!   [`MAX_STATE_AGE_S`] = 0.5 s (five SIPs, the ARCOS keep-alive period), echo age ≤
//!   [`MAX_SONAR_AGE_S`] = 1 s (three turns of a ring of eight firing every 40 ms).
//! - speeds and braking at most the firmware's (`Limits::FIRMWARE`: 1.5 m/s, 300 °/s,
//!   0.3 m/s², 100 °/s²): the braking bound must not assume brakes the robot lacks.

use super::echo_memory::{self, EchoMemory};
use crate::geom::{Pose2, Vec2};
use crate::motion::Command;
use crate::robot::limits::Limits;
use crate::robot::params::{FRONT_FROM_AXLE_M, REAR_FROM_AXLE_M, WIDTH_M};
use crate::robot::state::RobotState;

/// The smallest stop time ts of v = d/ts (s); see the module docs for each bound's reason.
pub const MIN_STOP_TIME_S: f64 = 1.0;
/// The smallest free travel below which translation stops (m).
pub const MIN_HARD_STOP_DISTANCE_M: f64 = 0.02;
/// The smallest inflation of the footprint (m).
pub const MIN_MARGIN_M: f64 = 0.03;
/// The smallest half-angle of a sonar beam cone (deg).
pub const MIN_SONAR_CONE_HALF_DEG: f64 = 10.0;
/// The oldest command the layer lets through (s).
pub const MAX_COMMAND_AGE_S: f64 = 1.0;
/// The oldest robot state (SIP) the layer drives on (s).
pub const MAX_STATE_AGE_S: f64 = 0.5;
/// The oldest echo the layer trusts (s).
pub const MAX_SONAR_AGE_S: f64 = 1.0;

/// Tunables of the safety layer (from the `[safety]` and `[limits]` config sections).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyParams {
    /// ts of v = d/ts (s).
    pub stop_time_s: f64,
    /// Free travel below which translation stops outright (m).
    pub hard_stop_distance_m: f64,
    /// Inflation of the footprint rectangle on every side (m).
    pub margin_m: f64,
    /// Half-angle of a sonar beam cone (rad).
    pub sonar_cone_half_rad: f64,
    /// Commands older than this stop the robot (s).
    pub max_command_age_s: f64,
    /// Robot state (SIP) older than this stops the robot (s).
    pub max_state_age_s: f64,
    /// Echoes older than this are ignored; if the transducers facing the motion have
    /// none fresher, the robot stops (s).
    pub max_sonar_age_s: f64,
    pub max_v_m_s: f64,
    pub max_w_rad_s: f64,
    /// The braking the robot is configured to (m/s², rad/s²).
    pub decel_m_s2: f64,
    pub rot_decel_rad_s2: f64,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            stop_time_s: 2.0,
            hard_stop_distance_m: 0.05,
            margin_m: 0.05,
            sonar_cone_half_rad: 15f64.to_radians(),
            max_command_age_s: 0.5,
            max_state_age_s: 0.5,
            max_sonar_age_s: 1.0,
            max_v_m_s: 0.5,
            max_w_rad_s: 60f64.to_radians(),
            decel_m_s2: 0.3,
            rot_decel_rad_s2: 100f64.to_radians(),
        }
    }
}

impl SafetyParams {
    /// These parameters with the velocity limits and braking of `limits`.
    pub fn with_limits(self, limits: &Limits) -> Self {
        Self {
            max_v_m_s: limits.max_v_m_s,
            max_w_rad_s: limits.max_rot_deg_s.to_radians(),
            decel_m_s2: limits.decel_m_s2,
            rot_decel_rad_s2: limits.rot_decel_deg_s2.to_radians(),
            ..self
        }
    }

    /// The parameters the layer applies: each one held to its floor or ceiling (see the
    /// module docs). A value that is not a number takes the bound; a speed or braking below
    /// zero becomes zero, which forbids that motion rather than disabling the check.
    pub fn clamped(self) -> Self {
        let f = Limits::FIRMWARE;
        // `max` and `min` return the bound for NaN; negative limits would flip the
        // velocity scaling or make the braking bound NaN (and so no bound at all).
        let within = |v: f64, hi: f64| if v > 0.0 { v.min(hi) } else { 0.0 };
        Self {
            stop_time_s: self.stop_time_s.max(MIN_STOP_TIME_S),
            hard_stop_distance_m: self.hard_stop_distance_m.max(MIN_HARD_STOP_DISTANCE_M),
            margin_m: self.margin_m.max(MIN_MARGIN_M),
            sonar_cone_half_rad: self
                .sonar_cone_half_rad
                .max(MIN_SONAR_CONE_HALF_DEG.to_radians()),
            max_command_age_s: self.max_command_age_s.min(MAX_COMMAND_AGE_S),
            max_state_age_s: self.max_state_age_s.min(MAX_STATE_AGE_S),
            max_sonar_age_s: self.max_sonar_age_s.min(MAX_SONAR_AGE_S),
            max_v_m_s: within(self.max_v_m_s, f.max_v_m_s),
            max_w_rad_s: within(self.max_w_rad_s, f.max_rot_deg_s.to_radians()),
            decel_m_s2: within(self.decel_m_s2, f.decel_m_s2),
            rot_decel_rad_s2: within(self.rot_decel_rad_s2, f.rot_decel_deg_s2.to_radians()),
        }
    }
}

/// Why the safety layer changed a command (the first reason that applied).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Passed unchanged.
    Clear,
    /// Scaled down to the velocity limits.
    LimitedVelocity,
    /// Slowed by the sonar stop along the arc.
    SonarSlowed,
    /// The arc was blocked: replaced by a turn in place (or nothing).
    ArcBlocked,
    StaleCommand,
    StaleState,
    StaleSonar,
    Bumper,
    Stall,
}

impl Verdict {
    pub const ALL: [Verdict; 9] = [
        Verdict::Clear,
        Verdict::LimitedVelocity,
        Verdict::SonarSlowed,
        Verdict::ArcBlocked,
        Verdict::StaleCommand,
        Verdict::StaleState,
        Verdict::StaleSonar,
        Verdict::Bumper,
        Verdict::Stall,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Clear => "clear",
            Verdict::LimitedVelocity => "limited_velocity",
            Verdict::SonarSlowed => "sonar_slowed",
            Verdict::ArcBlocked => "arc_blocked",
            Verdict::StaleCommand => "stale_command",
            Verdict::StaleState => "stale_state",
            Verdict::StaleSonar => "stale_sonar",
            Verdict::Bumper => "bumper",
            Verdict::Stall => "stall",
        }
    }
    /// True when the robot was stopped because an input could not be trusted.
    pub fn is_fault(self) -> bool {
        matches!(
            self,
            Verdict::StaleCommand
                | Verdict::StaleState
                | Verdict::StaleSonar
                | Verdict::Bumper
                | Verdict::Stall
        )
    }
}

/// A command after the safety layer, with the reason it differs from the request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeCommand {
    pub command: Command,
    pub verdict: Verdict,
    /// Free travel along the commanded arc (m), `INFINITY` when nothing is in the way.
    pub free_travel_m: f64,
}

/// How many commands ended with each verdict.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SafetyStats {
    pub counts: std::collections::BTreeMap<&'static str, u64>,
}

/// Most echo points the layer considers at once: all the memory holds.
const MAX_POINTS: usize = echo_memory::CAPACITY;
/// Resolution of the swept-footprint search: 1 cm of travel, 1° of rotation.
const TRAVEL_STEP_M: f64 = 0.01;
const ROTATION_STEP_RAD: f64 = std::f64::consts::PI / 180.0;
/// Steps tested together by one grown-footprint check in `first_contact` (even).
const BLOCK_STEPS: usize = 10;
/// Below this, a slowed arc is useless and the layer tries a turn in place instead.
const MIN_USEFUL_V_M_S: f64 = 0.01;
/// Rotation that must stay free before the robot may turn in place at all.
const MIN_FREE_ROTATION_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// The safety layer. `new` sizes everything; `filter` allocates nothing.
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    params: SafetyParams,
    counts: [u64; Verdict::ALL.len()],
    memory: EchoMemory,
    /// The remembered echoes in the robot's frame of this tick.
    points: [Vec2; MAX_POINTS],
    n_points: usize,
}

impl SafetyLayer {
    /// A layer applying `params` held to the floors and ceilings ([`SafetyParams::clamped`]).
    pub fn new(params: SafetyParams) -> Self {
        Self {
            params: params.clamped(),
            counts: [0; Verdict::ALL.len()],
            memory: EchoMemory::default(),
            points: [Vec2::default(); MAX_POINTS],
            n_points: 0,
        }
    }

    /// The parameters applied (after clamping).
    pub fn params(&self) -> &SafetyParams {
        &self.params
    }

    pub fn stats(&self) -> SafetyStats {
        let mut s = SafetyStats::default();
        for (v, n) in Verdict::ALL.iter().zip(self.counts) {
            s.counts.insert(v.name(), n);
        }
        s
    }

    /// Filters `cmd` (issued at `cmd_stamp_s`) against `state` at time `now_s`.
    pub fn filter(
        &mut self,
        cmd: Command,
        cmd_stamp_s: f64,
        state: &RobotState,
        now_s: f64,
    ) -> SafeCommand {
        let out = self.decide(cmd, cmd_stamp_s, state, now_s);
        self.counts[Verdict::ALL
            .iter()
            .position(|v| *v == out.verdict)
            .unwrap_or(0)] += 1;
        out
    }

    fn decide(
        &mut self,
        cmd: Command,
        cmd_stamp_s: f64,
        state: &RobotState,
        now_s: f64,
    ) -> SafeCommand {
        let p = self.params;
        // Every reading is taken in, whatever this tick's verdict.
        self.memory.update(state, now_s, p.sonar_cone_half_rad);
        let stop = |verdict| SafeCommand {
            command: Command::STOP,
            verdict,
            free_travel_m: 0.0,
        };
        if !(now_s - cmd_stamp_s <= p.max_command_age_s)
            || !cmd.v_m_s.is_finite()
            || !cmd.w_rad_s.is_finite()
        {
            return stop(Verdict::StaleCommand);
        }
        if !(now_s - state.stamp_s <= p.max_state_age_s) {
            return stop(Verdict::StaleState);
        }
        if state.bumped() {
            return stop(Verdict::Bumper);
        }
        if state.stalled() {
            return stop(Verdict::Stall);
        }
        // Velocity limits, scaling both components so the curvature is kept.
        let mut verdict = Verdict::Clear;
        let mut scale: f64 = 1.0;
        if cmd.v_m_s.abs() > p.max_v_m_s {
            scale = scale.min(p.max_v_m_s / cmd.v_m_s.abs());
        }
        if cmd.w_rad_s.abs() > p.max_w_rad_s {
            scale = scale.min(p.max_w_rad_s / cmd.w_rad_s.abs());
        }
        if scale < 1.0 {
            verdict = Verdict::LimitedVelocity;
        }
        let want = Command {
            v_m_s: cmd.v_m_s * scale,
            w_rad_s: cmd.w_rad_s * scale,
        };
        if want.v_m_s == 0.0 && want.w_rad_s == 0.0 {
            return SafeCommand {
                command: want,
                verdict,
                free_travel_m: f64::INFINITY,
            };
        }
        if !self.motion_sonar_fresh(state, want, now_s) {
            return stop(Verdict::StaleSonar);
        }
        self.collect_points(state, now_s);

        if want.v_m_s != 0.0 {
            let kappa = want.w_rad_s / want.v_m_s;
            let horizon_m = p.max_v_m_s * p.stop_time_s + 0.5;
            let free_m = self.free_travel_m(kappa, want.v_m_s.signum(), horizon_m);
            let allowed =
                self.allowed_speed(free_m, p.hard_stop_distance_m, p.stop_time_s, p.decel_m_s2);
            if want.v_m_s.abs() <= allowed {
                return SafeCommand {
                    command: want,
                    verdict,
                    free_travel_m: free_m,
                };
            }
            let f = allowed / want.v_m_s.abs();
            if f * want.v_m_s.abs() >= MIN_USEFUL_V_M_S {
                let slowed = Command {
                    v_m_s: want.v_m_s * f,
                    w_rad_s: want.w_rad_s * f,
                };
                return SafeCommand {
                    command: slowed,
                    verdict: Verdict::SonarSlowed,
                    free_travel_m: free_m,
                };
            }
            // The arc is blocked: the only motion left is a turn in place, if one was asked.
            if want.w_rad_s == 0.0 {
                return SafeCommand {
                    command: Command::STOP,
                    verdict: Verdict::ArcBlocked,
                    free_travel_m: free_m,
                };
            }
            let w = self.allowed_rotation(want.w_rad_s);
            return SafeCommand {
                command: Command {
                    v_m_s: 0.0,
                    w_rad_s: w,
                },
                verdict: Verdict::ArcBlocked,
                free_travel_m: free_m,
            };
        }
        let w = self.allowed_rotation(want.w_rad_s);
        let verdict = if w != want.w_rad_s {
            Verdict::SonarSlowed
        } else {
            verdict
        };
        SafeCommand {
            command: Command {
                v_m_s: 0.0,
                w_rad_s: w,
            },
            verdict,
            free_travel_m: f64::INFINITY,
        }
    }

    /// The largest speed from which the robot stops within `free_m − stop_m`: the d/ts rule
    /// and the braking bound, whichever is smaller.
    fn allowed_speed(&self, free_m: f64, stop_m: f64, stop_time_s: f64, decel: f64) -> f64 {
        if free_m <= stop_m {
            return 0.0;
        }
        (free_m / stop_time_s).min((2.0 * decel * (free_m - stop_m)).sqrt())
    }

    fn allowed_rotation(&self, w_rad_s: f64) -> f64 {
        let p = self.params;
        let free_rad = self.free_rotation_rad(w_rad_s.signum(), std::f64::consts::FRAC_PI_2);
        let allowed = self.allowed_speed(
            free_rad,
            MIN_FREE_ROTATION_RAD,
            p.stop_time_s,
            p.rot_decel_rad_s2,
        );
        w_rad_s.signum() * w_rad_s.abs().min(allowed)
    }

    /// Each transducer group facing the motion must have at least one fresh echo time.
    fn motion_sonar_fresh(&self, state: &RobotState, want: Command, now_s: f64) -> bool {
        let fresh = |i: usize| now_s - state.sonar[i].stamp_s <= self.params.max_sonar_age_s;
        let front = [2usize, 3, 4, 5].iter().all(|&i| fresh(i));
        let rear = [10usize, 11, 12, 13].iter().all(|&i| fresh(i));
        if want.v_m_s > 0.0 {
            front
        } else if want.v_m_s < 0.0 {
            rear
        } else {
            front && rear
        }
    }

    fn collect_points(&mut self, state: &RobotState, now_s: f64) {
        self.n_points = 0;
        let p = &self.params;
        let points = self.memory.points_in_robot_frame(
            state,
            now_s,
            p.max_sonar_age_s,
            p.sonar_cone_half_rad,
        );
        for p in points {
            self.points[self.n_points] = p;
            self.n_points += 1;
        }
    }

    /// Echo points remembered now (for diagnostics).
    pub fn remembered_points(&self) -> usize {
        self.memory.len()
    }

    fn inside_footprint(&self, p: Vec2) -> bool {
        self.inside_footprint_grown(p, 0.0)
    }

    /// Inside the footprint inflated by the margin plus `extra_m`.
    fn inside_footprint_grown(&self, p: Vec2, extra_m: f64) -> bool {
        let m = self.params.margin_m + extra_m;
        p.x <= FRONT_FROM_AXLE_M + m
            && p.x >= -REAR_FROM_AXLE_M - m
            && p.y.abs() <= WIDTH_M / 2.0 + m
    }

    /// Travel (m, ≥ 0) along the arc of curvature `kappa` in direction `dir` (±1) before
    /// the inflated footprint touches an echo point; `INFINITY` if none within `horizon_m`.
    pub fn free_travel_m(&self, kappa: f64, dir: f64, horizon_m: f64) -> f64 {
        let reach = horizon_m + REAR_FROM_AXLE_M + WIDTH_M + self.params.margin_m;
        let steps = (horizon_m / TRAVEL_STEP_M).ceil() as usize;
        // A footprint point at radius r from the axle moves at most δs·(1 + |κ|·r) per step.
        let per_step_m = TRAVEL_STEP_M * (1.0 + kappa.abs() * self.footprint_radius_m());
        self.first_contact(reach, steps, per_step_m, |k| {
            arc_pose(kappa, dir * k as f64 * TRAVEL_STEP_M)
        })
        .map_or(f64::INFINITY, |k| k as f64 * TRAVEL_STEP_M)
    }

    /// Rotation in place (rad, ≥ 0) in direction `dir` before contact, up to `horizon_rad`.
    pub fn free_rotation_rad(&self, dir: f64, horizon_rad: f64) -> f64 {
        let reach = self.footprint_radius_m() + 1e-9;
        let steps = (horizon_rad / ROTATION_STEP_RAD).ceil() as usize;
        let per_step_m = ROTATION_STEP_RAD * self.footprint_radius_m();
        self.first_contact(reach, steps, per_step_m, |k| {
            Pose2::new(0.0, 0.0, dir * k as f64 * ROTATION_STEP_RAD)
        })
        .map_or(f64::INFINITY, |k| k as f64 * ROTATION_STEP_RAD)
    }

    /// Distance from the axle to the farthest corner of the inflated footprint (m).
    fn footprint_radius_m(&self) -> f64 {
        let m = self.params.margin_m;
        (FRONT_FROM_AXLE_M.max(REAR_FROM_AXLE_M) + m).hypot(WIDTH_M / 2.0 + m)
    }

    /// Number of whole steps the inflated footprint can take along `pose_at(1..=steps)`
    /// before it holds an echo point (`Some(0)` if it already does), or `None` if it never
    /// does — exactly the first hit of testing every step in turn, found faster: only
    /// points within `reach_m` of the axle are tested, and blocks of [`BLOCK_STEPS`] steps
    /// are first tested at their middle pose with the footprint grown by the farthest any
    /// footprint point moves within half a block (`per_step_m` per step). A point a step of
    /// the block would hold is then surely held by the grown middle footprint, so blocks
    /// without a hit there are skipped and only the others are stepped through.
    fn first_contact(
        &self,
        reach_m: f64,
        steps: usize,
        per_step_m: f64,
        pose_at: impl Fn(usize) -> Pose2,
    ) -> Option<usize> {
        let pts = &self.points[..self.n_points];
        if pts.iter().any(|&p| self.inside_footprint(p)) {
            return Some(0);
        }
        let mut near = [Vec2::default(); MAX_POINTS];
        let mut n = 0;
        for &p in pts {
            if p.norm() <= reach_m {
                near[n] = p;
                n += 1;
            }
        }
        let near = &near[..n];
        let holds_any = |pose: &Pose2, extra_m: f64| {
            let (sin, cos) = pose.heading_rad.sin_cos();
            near.iter().any(|&p| {
                let (dx, dy) = (p.x - pose.x_m, p.y - pose.y_m);
                let local = Vec2::new(cos * dx + sin * dy, -sin * dx + cos * dy);
                self.inside_footprint_grown(local, extra_m)
            })
        };
        if near.is_empty() {
            return None;
        }
        let grow_m = (BLOCK_STEPS / 2) as f64 * per_step_m + 1e-9;
        let mut first = 1;
        while first <= steps {
            let last = (first + BLOCK_STEPS - 1).min(steps);
            if holds_any(&pose_at(first + BLOCK_STEPS / 2), grow_m) {
                if let Some(k) = (first..=last).find(|&k| holds_any(&pose_at(k), 0.0)) {
                    return Some(k - 1);
                }
            }
            first = last + 1;
        }
        None
    }

    /// Replaces the echo points (for tests and for callers with their own obstacle list).
    pub fn set_points(&mut self, pts: &[Vec2]) {
        let n = pts.len().min(MAX_POINTS);
        self.points[..n].copy_from_slice(&pts[..n]);
        self.n_points = n;
    }
}

/// The pose reached after travelling arc length `s_m` (signed) with curvature `kappa`.
pub fn arc_pose(kappa: f64, s_m: f64) -> Pose2 {
    let th = kappa * s_m;
    if th.abs() < 1e-9 {
        return Pose2::new(s_m, 0.0, 0.0);
    }
    Pose2::new(th.sin() / kappa, (1.0 - th.cos()) / kappa, th)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::params::{SONAR_COUNT, SONAR_MOUNTS};

    fn fresh_state(now_s: f64) -> RobotState {
        let mut s = RobotState {
            stamp_s: now_s,
            ..RobotState::default()
        };
        for i in 0..SONAR_COUNT {
            s.record_sonar(i, 5.0, now_s); // fresh, no echo
        }
        s
    }

    #[test]
    fn free_travel_to_a_point_ahead_matches_geometry() {
        let mut layer = SafetyLayer::new(SafetyParams {
            margin_m: MIN_MARGIN_M,
            ..Default::default()
        });
        layer.set_points(&[Vec2::new(1.21, 0.0)]);
        // Front face at 0.21 m plus the 0.03 m margin: 0.97 m of travel, found at 1 cm
        // resolution.
        let d = layer.free_travel_m(0.0, 1.0, 3.0);
        assert!((d - 0.97).abs() <= 0.011, "{d}");
        // A point beside the path (0.3 m left, half width 0.2125 + 0.03 m) never blocks a
        // straight line.
        layer.set_points(&[Vec2::new(1.0, 0.3)]);
        assert_eq!(layer.free_travel_m(0.0, 1.0, 3.0), f64::INFINITY);
        // …but blocks a left arc through it: radius 1 m, the point at (1, 0.3) sits at
        // distance 0.7 m from the centre (0, 1), within 1 ± 0.2425 m: it is hit.
        let d = layer.free_travel_m(1.0, 1.0, 3.0);
        assert!(d.is_finite() && d < 1.2, "{d}");
        // Reversing away from a point ahead is free.
        layer.set_points(&[Vec2::new(1.21, 0.0)]);
        assert_eq!(layer.free_travel_m(0.0, -1.0, 3.0), f64::INFINITY);
    }

    /// The block search must give exactly what stepping through every pose gives.
    #[test]
    fn blocked_search_equals_stepping_every_pose() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut layer = SafetyLayer::new(SafetyParams::default());
        let brute = |layer: &SafetyLayer, steps: usize, pose_at: &dyn Fn(usize) -> Pose2| {
            let pts = &layer.points[..layer.n_points];
            (0..=steps)
                .find(|&k| {
                    let pose = pose_at(k);
                    pts.iter()
                        .any(|&p| layer.inside_footprint(pose.inverse_transform_point(p)))
                })
                .map(|k| k.saturating_sub(1))
        };
        let mut hits = 0;
        for _ in 0..2000 {
            let n = rng.random_range(1..MAX_POINTS);
            let pts: Vec<Vec2> = (0..n)
                .map(|_| Vec2::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)))
                .collect();
            layer.set_points(&pts);
            let kappa = rng.random_range(-4.0..4.0) * rng.random_range(0.0f64..1.0).powi(3);
            let dir = if rng.random_bool(0.8) { 1.0 } else { -1.0 };
            let horizon_m = rng.random_range(0.05..2.5);
            let steps = (horizon_m / TRAVEL_STEP_M).ceil() as usize;
            let want = brute(&layer, steps, &|k| {
                arc_pose(kappa, dir * k as f64 * TRAVEL_STEP_M)
            })
            .map_or(f64::INFINITY, |k| k as f64 * TRAVEL_STEP_M);
            assert_eq!(
                layer.free_travel_m(kappa, dir, horizon_m),
                want,
                "κ {kappa} {pts:?}"
            );
            hits += want.is_finite() as usize;
            let steps = (1.5 / ROTATION_STEP_RAD).ceil() as usize;
            let want = brute(&layer, steps, &|k| {
                Pose2::new(0.0, 0.0, dir * k as f64 * ROTATION_STEP_RAD)
            })
            .map_or(f64::INFINITY, |k| k as f64 * ROTATION_STEP_RAD);
            assert_eq!(layer.free_rotation_rad(dir, 1.5), want);
        }
        assert!(
            hits > 200,
            "the random cases must include contacts ({hits})"
        );
    }

    #[test]
    fn arc_pose_closed_form() {
        // Quarter circle of radius 2: ends at (2, 2) facing +y.
        let p = arc_pose(0.5, std::f64::consts::PI);
        assert!((p.x_m - 2.0).abs() < 1e-12 && (p.y_m - 2.0).abs() < 1e-12);
        assert!((p.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn sonar_stop_obeys_d_over_ts_and_braking() {
        // The firmware's speed and braking: at 1.5 m/s toward a wall ~0.9 m away the d/ts
        // rule (0.45 m/s) is tighter than the braking bound (√(2·0.3·0.85) ≈ 0.71 m/s).
        let params = SafetyParams {
            margin_m: MIN_MARGIN_M,
            max_v_m_s: 1.5,
            decel_m_s2: 0.3,
            ..Default::default()
        };
        let mut layer = SafetyLayer::new(params);
        let mut s = fresh_state(0.0);
        // Sonar 3 (10° left) and 4 (10° right) see a wall ~1.0 m ahead of their transducers.
        s.record_sonar(3, 1.0, 0.0);
        s.record_sonar(4, 1.0, 0.0);
        let out = layer.filter(
            Command {
                v_m_s: 1.5,
                w_rad_s: 0.0,
            },
            0.0,
            &s,
            0.0,
        );
        assert_eq!(out.verdict, Verdict::SonarSlowed);
        // Independent computation for straight travel: of the six echo points (axis and
        // cone edges of sonars 3 and 4), those within the inflated half width block at
        // x − 0.21 m − margin.
        let mut expected_free = f64::INFINITY;
        for i in [3usize, 4] {
            let m = SONAR_MOUNTS[i];
            for a in [-15f64, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0] {
                let h = (m.heading_deg + a).to_radians();
                let (x, y) = (m.x_m + h.cos(), m.y_m + h.sin());
                if y.abs() <= WIDTH_M / 2.0 + MIN_MARGIN_M {
                    expected_free = expected_free.min(x - FRONT_FROM_AXLE_M - MIN_MARGIN_M);
                }
            }
        }
        assert!(
            (out.free_travel_m - expected_free).abs() <= 0.011,
            "{} vs {expected_free}",
            out.free_travel_m
        );
        assert!((out.command.v_m_s - out.free_travel_m / 2.0).abs() < 1e-9);
        // With a weak brake the braking bound is the tighter one.
        let mut weak = SafetyLayer::new(SafetyParams {
            decel_m_s2: 0.1,
            ..params
        });
        let out = weak.filter(
            Command {
                v_m_s: 1.5,
                w_rad_s: 0.0,
            },
            0.0,
            &s,
            0.0,
        );
        let expect = (2.0 * 0.1 * (out.free_travel_m - params.hard_stop_distance_m)).sqrt();
        assert!((out.command.v_m_s - expect).abs() < 1e-9);
    }

    #[test]
    fn slowing_keeps_the_curvature() {
        let mut layer = SafetyLayer::new(SafetyParams::default());
        let mut s = fresh_state(0.0);
        s.record_sonar(3, 0.6, 0.0);
        let cmd = Command {
            v_m_s: 0.4,
            w_rad_s: 0.2,
        };
        let out = layer.filter(cmd, 0.0, &s, 0.0);
        assert!(out.command.v_m_s < cmd.v_m_s);
        if out.command.v_m_s > 0.0 {
            let k_in = cmd.w_rad_s / cmd.v_m_s;
            let k_out = out.command.w_rad_s / out.command.v_m_s;
            assert!((k_in - k_out).abs() < 1e-12);
        }
    }

    #[test]
    fn blocked_arc_becomes_a_turn_in_place_when_rotation_is_free() {
        let mut layer = SafetyLayer::new(SafetyParams::default());
        let mut s = fresh_state(0.0);
        // Wall 0.3 m in front of the sonars: travel ≈ 0.3 − 0.05 margin → blocked soon.
        s.record_sonar(3, 0.12, 0.0);
        s.record_sonar(4, 0.12, 0.0);
        let out = layer.filter(
            Command {
                v_m_s: 0.3,
                w_rad_s: 0.5,
            },
            0.0,
            &s,
            0.0,
        );
        assert_eq!(out.verdict, Verdict::ArcBlocked);
        assert_eq!(out.command.v_m_s, 0.0);
        // The echo points at x ≈ 0.28 m lie within the rear corners' sweep (0.37 m):
        // the free rotation is finite and the turn rate respects it.
        let free = layer.free_rotation_rad(1.0, std::f64::consts::FRAC_PI_2);
        let bound = if free <= MIN_FREE_ROTATION_RAD {
            0.0
        } else {
            (free / 2.0)
                .min((2.0 * layer.params.rot_decel_rad_s2 * (free - MIN_FREE_ROTATION_RAD)).sqrt())
        };
        assert!(out.command.w_rad_s <= bound.min(0.5) + 1e-12);
    }

    #[test]
    fn stale_inputs_bumpers_and_stalls_stop() {
        let mut layer = SafetyLayer::new(SafetyParams::default());
        let go = Command {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        };
        let s = fresh_state(10.0);
        assert_eq!(layer.filter(go, 10.0, &s, 10.1).verdict, Verdict::Clear);
        assert_eq!(
            layer.filter(go, 9.0, &s, 10.1).verdict,
            Verdict::StaleCommand
        );
        assert_eq!(
            layer.filter(go, 10.9, &s, 11.0).verdict,
            Verdict::StaleState
        );
        let mut old_sonar = s;
        old_sonar.stamp_s = 12.0;
        assert_eq!(
            layer.filter(go, 12.0, &old_sonar, 12.0).verdict,
            Verdict::StaleSonar
        );
        let mut b = s;
        b.bumpers_front = 1 << 2;
        assert_eq!(layer.filter(go, 10.0, &b, 10.0).verdict, Verdict::Bumper);
        let mut st = s;
        st.stall_right = true;
        let out = layer.filter(go, 10.0, &st, 10.0);
        assert_eq!((out.verdict, out.command), (Verdict::Stall, Command::STOP));
        let nan = Command {
            v_m_s: f64::NAN,
            w_rad_s: 0.0,
        };
        assert_eq!(
            layer.filter(nan, 10.0, &s, 10.0).verdict,
            Verdict::StaleCommand
        );
        assert_eq!(layer.stats().counts["stale_command"], 2);
    }

    /// The probe: parameters that switch the layer off in all but name (a zero
    /// margin, a needle-thin cone, no stop time, five-second-old inputs, 2.2 m/s and 5 m/s²
    /// braking) are held to the floors and ceilings by `new`, whoever built them; values
    /// that are not numbers or below zero take the safe side; params within the bounds
    /// pass unchanged.
    #[test]
    fn new_clamps_params_to_the_floors_and_ceilings() {
        let off = SafetyParams {
            stop_time_s: 1e-9,
            hard_stop_distance_m: 1e-9,
            margin_m: 0.0,
            sonar_cone_half_rad: 1e-9,
            max_command_age_s: 5.0,
            max_state_age_s: 5.0,
            max_sonar_age_s: 5.0,
            max_v_m_s: 2.2,
            max_w_rad_s: 500f64.to_radians(),
            decel_m_s2: 5.0,
            rot_decel_rad_s2: 2000f64.to_radians(),
        };
        let bounds = SafetyParams {
            stop_time_s: MIN_STOP_TIME_S,
            hard_stop_distance_m: MIN_HARD_STOP_DISTANCE_M,
            margin_m: MIN_MARGIN_M,
            sonar_cone_half_rad: MIN_SONAR_CONE_HALF_DEG.to_radians(),
            max_command_age_s: MAX_COMMAND_AGE_S,
            max_state_age_s: MAX_STATE_AGE_S,
            max_sonar_age_s: MAX_SONAR_AGE_S,
            max_v_m_s: 1.5,
            max_w_rad_s: 300f64.to_radians(),
            decel_m_s2: 0.3,
            rot_decel_rad_s2: 100f64.to_radians(),
        };
        let mut layer = SafetyLayer::new(off);
        assert_eq!(*layer.params(), bounds);
        let nan = SafetyParams {
            stop_time_s: f64::NAN,
            margin_m: -1.0,
            max_command_age_s: f64::NAN,
            max_v_m_s: -1.0,
            decel_m_s2: f64::NAN,
            ..off
        };
        let p = SafetyLayer::new(nan).params;
        assert_eq!(p.stop_time_s, MIN_STOP_TIME_S);
        assert_eq!(p.margin_m, MIN_MARGIN_M);
        assert_eq!(p.max_command_age_s, MAX_COMMAND_AGE_S);
        assert_eq!((p.max_v_m_s, p.decel_m_s2), (0.0, 0.0));
        let d = SafetyParams::default();
        assert_eq!(*SafetyLayer::new(d).params(), d);

        // And what the clamped layer does with the probe's inputs: a 2 s old command
        // stops, a fresh 2.2 m/s one is held to 1.5 m/s, and a wall 0.6 m ahead of the
        // sonars slows the robot to d/ts with ts = 1 s, never the 1e-9 s asked for.
        let s = fresh_state(10.0);
        let fast = Command {
            v_m_s: 2.2,
            w_rad_s: 0.0,
        };
        assert_eq!(
            layer.filter(fast, 8.0, &s, 10.0).verdict,
            Verdict::StaleCommand
        );
        let out = layer.filter(fast, 10.0, &s, 10.0);
        assert_eq!(out.verdict, Verdict::LimitedVelocity);
        assert!((out.command.v_m_s - 1.5).abs() < 1e-12);
        let mut wall = s;
        wall.record_sonar(3, 0.6, 10.0);
        wall.record_sonar(4, 0.6, 10.0);
        let out = layer.filter(fast, 10.0, &wall, 10.0);
        assert_eq!(out.verdict, Verdict::SonarSlowed);
        let allowed = (out.free_travel_m / MIN_STOP_TIME_S)
            .min((2.0 * 0.3 * (out.free_travel_m - MIN_HARD_STOP_DISTANCE_M)).sqrt());
        assert!(
            (out.command.v_m_s - allowed).abs() < 1e-9 && out.command.v_m_s < 0.6,
            "{out:?}"
        );
    }

    #[test]
    fn velocity_limits_keep_curvature() {
        let mut layer = SafetyLayer::new(SafetyParams {
            max_v_m_s: 0.5,
            max_w_rad_s: 1.0,
            ..Default::default()
        });
        let s = fresh_state(0.0);
        let out = layer.filter(
            Command {
                v_m_s: 1.0,
                w_rad_s: 1.0,
            },
            0.0,
            &s,
            0.0,
        );
        assert_eq!(out.verdict, Verdict::LimitedVelocity);
        assert!(
            (out.command.v_m_s - 0.5).abs() < 1e-12 && (out.command.w_rad_s - 0.5).abs() < 1e-12
        );
    }
}
