//! The simulator: worlds (TOML and ARIA `.map`), Pioneer 3-DX kinematics with acceleration
//! limits, the 16-sonar ring, footprint collisions, the omnidirectional camera renderer and
//! the simulated camera, the ARCOS robot emulator (server side, served over TCP by
//! `omnipilot sim`) and the ground truth (`truth`) the scripted teachers and the evaluator
//! read. Everything is deterministic by seed; `runtime::lockstep` steps it with the control
//! tick.

pub mod body;
pub mod camera;
mod edge_grid;
pub mod emulator;
pub mod kinematics;
pub mod render;
pub mod robot;
pub mod serve;
pub mod sonar;
pub mod truth;
pub mod world;
