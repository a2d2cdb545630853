//! The lockstep episode harness: the simulator, the same `Controller::step` and the same
//! safety layer as on the robot, stepped together on a simulated clock — no threads, no
//! protocol, deterministic by seed, and far faster than real time.
//!
//! Each control period it refreshes a `RobotState` from the simulated body exactly as the
//! robot thread does from SIPs (odometry, the freshest echo of each transducer with the time
//! it was measured), asks the policy for a command, passes it through the safety layer
//! (unless this run measures a behavior on its own), and advances the physics.

use std::sync::Arc;

use crate::act::{SafetyLayer, SafetyParams, Verdict};
use crate::decide::{Command, Controller, Percept};
use crate::geom::Pose2;
use crate::robot::params::SONAR_COUNT;
use crate::robot::state::RobotState;
use crate::sim::body::{BodyLimits, BodyMotion, RobotBody};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;

/// Anything that turns the robot state into a command: the `Controller`, or a closure in
/// tests and benches.
pub trait Policy {
    fn command(&mut self, state: &RobotState, t_s: f64) -> Command;
}

impl Policy for Controller {
    fn command(&mut self, state: &RobotState, t_s: f64) -> Command {
        self.step(&Percept::default(), state, t_s)
    }
}

impl<F: FnMut(&RobotState, f64) -> Command> Policy for F {
    fn command(&mut self, state: &RobotState, t_s: f64) -> Command {
        self(state, t_s)
    }
}

/// What one control tick did, for traces and reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub t_s: f64,
    pub pose: Pose2,
    pub requested: Command,
    pub sent: Command,
    pub verdict: Verdict,
    pub clearance_m: f64,
}

/// One simulated robot under one policy.
pub struct Lockstep<P: Policy> {
    robot: SimRobot,
    policy: P,
    safety: Option<SafetyLayer>,
    state: RobotState,
    control_period_s: f64,
    t_s: f64,
    last_sonar_time_s: [f64; SONAR_COUNT],
}

impl<P: Policy> Lockstep<P> {
    /// `safety = None` bypasses the safety layer (behavior evaluation only; never on a robot).
    pub fn new(
        world: Arc<World>,
        start: Pose2,
        limits: BodyLimits,
        policy: P,
        safety: Option<SafetyParams>,
        control_period_s: f64,
        seed: u64,
    ) -> Self {
        let params = SimParams {
            limits,
            ..SimParams::default()
        };
        let robot = SimRobot::new(world, start, params, seed);
        Self {
            robot,
            policy,
            safety: safety.map(SafetyLayer::new),
            state: RobotState::default(),
            control_period_s,
            t_s: 0.0,
            last_sonar_time_s: [f64::NEG_INFINITY; SONAR_COUNT],
        }
    }

    pub fn robot(&self) -> &SimRobot {
        &self.robot
    }
    pub fn safety(&self) -> Option<&SafetyLayer> {
        self.safety.as_ref()
    }
    pub fn state(&self) -> &RobotState {
        &self.state
    }
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    fn refresh_state(&mut self) {
        let s = &mut self.state;
        s.stamp_s = self.t_s;
        s.odom_from_robot = self.robot.odometry();
        let (l, r) = self.robot.wheel_velocities_m_s();
        s.v_m_s = 0.5 * (l + r);
        s.w_rad_s = (r - l) / crate::robot::params::WHEEL_BASE_M;
        let (sl, sr) = self.robot.stalled();
        s.stall_left = sl;
        s.stall_right = sr;
        let (bf, br) = self.robot.bumpers();
        s.bumpers_front = bf;
        s.bumpers_rear = br;
        s.motors_enabled = true;
        s.battery_v = self.robot.battery_v();
        for (i, reading) in self.robot.sonar_latest().iter().enumerate() {
            if let Some(rd) = reading {
                if rd.time_s > self.last_sonar_time_s[i] {
                    self.last_sonar_time_s[i] = rd.time_s;
                    s.record_sonar(i, rd.range_m, rd.time_s);
                }
            }
        }
    }

    /// Runs one control period: sense, decide, filter, act, advance the physics.
    pub fn tick(&mut self) -> Tick {
        self.refresh_state();
        let requested = self.policy.command(&self.state, self.t_s);
        let (sent, verdict) = match self.safety.as_mut() {
            Some(layer) => {
                let out = layer.filter(requested, self.t_s, &self.state, self.t_s);
                (out.command, out.verdict)
            }
            None => (requested, Verdict::Clear),
        };
        self.robot.command(BodyMotion::Twist {
            v_m_s: sent.v_m_s,
            w_rad_s: sent.w_rad_s,
        });
        self.robot.advance(self.control_period_s);
        self.t_s += self.control_period_s;
        Tick {
            t_s: self.t_s,
            pose: self.robot.pose(),
            requested,
            sent,
            verdict,
            clearance_m: self.robot.clearance_m(),
        }
    }

    /// Runs for `duration_s`, calling `on_tick` after every control period.
    pub fn run_for(&mut self, duration_s: f64, mut on_tick: impl FnMut(&Tick)) {
        let n = (duration_s / self.control_period_s).round() as usize;
        for _ in 0..n {
            let t = self.tick();
            on_tick(&t);
        }
    }
}
