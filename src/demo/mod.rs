//! Demonstrations (SPEC §5, thesis ch. 4): the scripted teachers that stand in
//! for the human in simulation, where episodes start, and recording of demonstration data
//! sets.
//!
//! - `teacher`: one scripted teacher per task, each a `decide::Policy` that reads the simulator's
//!   ground truth (`sim::truth`) — corridor centering, obstacle evasion with the stop
//!   behavior, homing to a marker pair — plus the sonar wander as in the thesis (§5.1.3).
//! - `starts`: random start poses per task, deterministic by seed; the evaluator uses the
//!   same samplers on other worlds.
//! - `record`: lockstep episodes with the simulated camera and the run-time perception,
//!   written as a CSV data set (one row per control tick: demonstration id, task, time, the
//!   true pose, the command, the truth variables and every catalog feature by name).
//! - `quality`: the §4.3.2 measures per demonstration (`omnipilot demo-quality`).
//! - `export`: a recorded run's MCAP (e.g. a teleoperated one) → a demonstration CSV
//!   (`omnipilot demo-export`).

pub mod export;
pub mod quality;
pub mod record;
pub mod starts;
pub mod teacher;
