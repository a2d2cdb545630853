//! What the control tick asks for a command: the [`Policy`] seam. The behavior set's
//! [`Controller`](super::Controller) is one; so are the scripted teachers of the
//! demonstrations, a teacher's teleoperation input, and closures in tests and benches.

use crate::geom::Pose2;
use crate::learn::context::Context;
use crate::motion::Command;
use crate::perception::pca::Pca;
use crate::robot::state::RobotState;

use super::Percept;

/// What a policy is given each tick.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    pub percept: &'a Percept,
    pub state: &'a RobotState,
    pub t_s: f64,
    /// The simulator's true pose: for scripted teachers and diagnostics only; `None` on a
    /// robot. The `Controller` never reads it.
    pub true_pose: Option<Pose2>,
    /// How long the safety layer has been holding the robot (s): the time since the first of
    /// the consecutive ticks, up to the last, whose motion it cut to a fraction of what was
    /// asked ([`crate::runtime::tick::held_motion`]); 0 when the last tick's motion passed.
    pub held_s: f64,
    /// How far the robot could drive straight ahead before the safety layer's inflated
    /// footprint touches an echo it knows (m, up to [`crate::decide::escape::GO_CLEAR_M`]
    /// and beyond; +∞ without a safety layer), as of the last tick's verdict. The escape
    /// goes on only when this says the way is free, not on the camera's word alone: a box
    /// the colour of the floor is free floor to the features and a wall to the sonar.
    pub clear_ahead_m: f64,
}

/// Anything that turns what is perceived into a command.
pub trait Policy {
    fn command(&mut self, input: &PolicyInput) -> Command;

    /// When the last command was issued (s, the tick's clock): the safety layer stops a
    /// command older than its `max_command_age_s`. A policy computed in the tick issues it
    /// now; a teleoperation input issued it when the teacher's message arrived.
    fn issued_s(&self, now_s: f64) -> f64 {
        now_s
    }

    /// The PCA the pipeline must project every frame onto for this policy (the `pc_`
    /// features), with how many components; `None` for a policy that reads none.
    fn pca(&self) -> Option<(&Pca, usize)> {
        None
    }

    /// The context a behavior driving by context matching matched on the last command
    /// (`None` for every other policy and tick).
    fn matched_context(&self) -> Option<Context> {
        None
    }
}

impl Policy for super::Controller {
    fn command(&mut self, input: &PolicyInput) -> Command {
        self.step(
            input.percept,
            input.state,
            input.t_s,
            input.held_s,
            input.clear_ahead_m,
        )
    }

    fn pca(&self) -> Option<(&Pca, usize)> {
        super::Controller::pca(self)
    }

    fn matched_context(&self) -> Option<Context> {
        super::Controller::matched_context(self)
    }
}

impl Policy for Box<dyn Policy + Send> {
    fn command(&mut self, input: &PolicyInput) -> Command {
        (**self).command(input)
    }
    fn issued_s(&self, now_s: f64) -> f64 {
        (**self).issued_s(now_s)
    }
    fn pca(&self) -> Option<(&Pca, usize)> {
        (**self).pca()
    }
    fn matched_context(&self) -> Option<Context> {
        (**self).matched_context()
    }
}

impl<F: FnMut(&RobotState, f64) -> Command> Policy for F {
    fn command(&mut self, input: &PolicyInput) -> Command {
        self(input.state, input.t_s)
    }
}
