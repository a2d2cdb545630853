//! Deciding: the behaviors and the `Controller`, a pure function of what is perceived and
//! measured. `Controller::step` does no I/O, reads no clock (time is an argument) and
//! allocates nothing, so the same controller runs in real time on the robot and in lockstep
//! in the simulator.
//!
//! Behaviors available now: the sonar wander (the thesis's teacher behavior, §5.1.3, §7.2).
//! The learned, vision-based behaviors and their coordination are not built yet.

pub mod wander;

use crate::config::{BehaviorConfig, Config};
use crate::perception::features::FeatureVector;
use crate::robot::state::RobotState;

/// A motion command: translational velocity (m/s, + forward) and rotational velocity
/// (rad/s, + counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Command {
    pub v_m_s: f64,
    pub w_rad_s: f64,
}

/// What perception delivers to the controller for one control tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percept {
    /// Capture time of the frame the percept was computed from (s), if any.
    pub frame_stamp_s: Option<f64>,
    /// That frame's visual features (`perception::pipeline`), if a frame was perceived.
    pub features: Option<FeatureVector>,
}

/// One behavior of the behavior set.
#[derive(Debug, Clone)]
pub enum Behavior {
    Wander(wander::SonarWander),
}

impl Behavior {
    pub fn name(&self) -> &'static str {
        match self {
            Behavior::Wander(_) => "sonar_wander",
        }
    }
}

/// The whole decision of one tick, built from the behavior-set config.
#[derive(Debug, Clone)]
pub struct Controller {
    behavior: Behavior,
}

impl Controller {
    pub fn new(config: &Config) -> Self {
        let behavior = match &config.behavior {
            BehaviorConfig::SonarWander(p) => {
                Behavior::Wander(wander::SonarWander::new(*p, config.control.seed))
            }
        };
        Self { behavior }
    }

    pub fn behavior_name(&self) -> &'static str {
        self.behavior.name()
    }

    /// Decides the command for time `t_s` from the percept and the robot state.
    pub fn step(&mut self, _percept: &Percept, state: &RobotState, t_s: f64) -> Command {
        match &mut self.behavior {
            Behavior::Wander(w) => w.step(state, t_s),
        }
    }
}
