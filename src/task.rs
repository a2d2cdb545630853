//! The tasks of the system: the three coordinated learned behaviors (corridor following,
//! obstacle avoidance, homing), the escape a blocked robot hands over to, the sonar wander
//! that teaches them, and the coordinated course. One enum for the demonstrations, the
//! training, the behavior sets and the evaluation.

use std::fmt;

/// What a demonstration, an evaluation episode or a learned behavior is about. The first
/// three are the coordinated learned behaviors ([`Task::BEHAVIORS`], indexed by
/// `task as usize`); escape is learned too but not coordinated by weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Task {
    /// Follow the corridor's centre line.
    Corridor,
    /// Drive through clutter without touching anything (obstacle avoidance).
    Avoid,
    /// Reach the goal pose of a homing marker pair.
    Homing,
    /// The sonar wander (the thesis's teacher behavior).
    Wander,
    /// The coordinated course: corridor with boxes, a marked door, the goal in the room.
    Course,
    /// The sonar wander with frequent heading perturbations through a world's labelled
    /// scenarios: records scenario-labelled frames, evaluates the scenario classifier.
    Scenario,
    /// When blocked, stop and turn in place towards the freer side until the way ahead is
    /// free, then go on (the thesis's stop behavior and turning in place); the behavior a
    /// learned set hands over to while the safety layer holds the robot.
    Escape,
}

impl Task {
    pub const ALL: [Task; 7] = [
        Task::Corridor,
        Task::Avoid,
        Task::Homing,
        Task::Wander,
        Task::Course,
        Task::Scenario,
        Task::Escape,
    ];

    /// The coordinated behaviors, in their index order.
    pub const BEHAVIORS: [Task; 3] = [Task::Corridor, Task::Avoid, Task::Homing];

    /// The tasks `train behavior` learns a behavior for: the coordinated three and escape.
    pub const LEARNED: [Task; 4] = [Task::Corridor, Task::Avoid, Task::Homing, Task::Escape];

    pub fn name(self) -> &'static str {
        match self {
            Task::Corridor => "corridor",
            Task::Avoid => "avoid",
            Task::Homing => "homing",
            Task::Wander => "wander",
            Task::Course => "course",
            Task::Scenario => "scenario",
            Task::Escape => "escape",
        }
    }

    /// Default episode length (s).
    pub fn default_duration_s(self) -> f64 {
        match self {
            Task::Corridor => 60.0,
            Task::Avoid => 120.0,
            Task::Homing => 60.0,
            Task::Wander => 300.0,
            Task::Course => 180.0,
            Task::Scenario => 60.0,
            Task::Escape => 120.0,
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    /// The command line (clap's `ValueEnum`) and the reports (`name`, `Display`) spell each
    /// task the same way.
    #[test]
    fn command_line_names_are_the_task_names() {
        for t in Task::ALL {
            let v = t.to_possible_value().expect("no task is skipped");
            assert_eq!(v.get_name(), t.name());
            assert_eq!(Task::from_str(t.name(), false), Ok(t));
        }
        assert_eq!(Task::value_variants(), &Task::ALL[..]);
    }
}
