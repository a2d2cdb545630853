//! Demonstrations (SPEC §5, thesis ch. 4): the tasks, the scripted teachers that stand in
//! for the human in simulation, where episodes start, and recording of demonstration data
//! sets.
//!
//! - `teacher`: one scripted teacher per task, each a `Policy` that reads the simulator's
//!   ground truth (`sim::truth`) — corridor centering, obstacle evasion with the stop
//!   behavior, homing to a marker pair — plus the sonar wander as in the thesis (§5.1.3).
//! - `starts`: random start poses per task, deterministic by seed; the evaluator uses the
//!   same samplers on other worlds.
//! - `record`: lockstep episodes with the simulated camera and the run-time perception,
//!   written as a CSV data set (one row per control tick: demonstration id, task, time, the
//!   true pose, the command, the truth variables and every catalog feature by name).
//! - `quality`: the §4.3.2 measures per demonstration (`omnipilot demo-quality`).
//! - `joystick`: evdev joystick teleoperation on the robot (`omnipilot run --teleop`),
//!   direct or turn-rate only, with a dead-man trigger.
//!
//! - `remote`: remote teleoperation with a steering wheel and pedals (thesis §4.2.1): the
//!   station end (`omnipilot wheel`) and the robot end (`omnipilot run --teleop remote:`),
//!   a line per command over TCP, a stop on silence or loss, and the teacher's view (the
//!   camera image with the sonar, MJPEG over HTTP).
//! - `export`: a recorded run's MCAP (e.g. a teleoperated one) → a demonstration CSV
//!   (`omnipilot demo-export`).

pub mod export;
pub mod joystick;
pub mod quality;
pub mod record;
pub mod remote;
pub mod starts;
pub mod teacher;

use std::fmt;
use std::str::FromStr;

/// What a demonstration or an evaluation episode is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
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
}

impl Task {
    pub const ALL: [Task; 5] = [
        Task::Corridor,
        Task::Avoid,
        Task::Homing,
        Task::Wander,
        Task::Course,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Task::Corridor => "corridor",
            Task::Avoid => "avoid",
            Task::Homing => "homing",
            Task::Wander => "wander",
            Task::Course => "course",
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
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown task {s:?}: one of {}",
                    Task::ALL.map(|t| t.name()).join(", ")
                )
            })
    }
}
