//! Integration tests: one test binary, one module per area.

use std::sync::Mutex;

/// Held by tests that assert wall-clock timing (`run`: command gaps, odometry against truth
/// over a few seconds) and by CPU-heavy tests (`learn`: training subprocesses). On two cores
/// a concurrent training run starved the real-time loop (a 258 ms command gap against the
/// 250 ms bound), so the two kinds never overlap. Take it before `robot::PTY_LOCK`.
pub static TIMING_LOCK: Mutex<()> = Mutex::new(());

mod bad_input;
mod behaviors;
mod camera;
mod cli;
mod config;
mod doctor;
mod failsafe;
mod features;
mod fixtures;
mod layers;
mod learn;
#[cfg(feature = "live")]
mod live;
mod omni;
mod package;
mod perceive;
mod progress;
mod record;
mod recordings;
mod render;
mod rl;
mod robot;
mod run;
mod safety;
mod scenario;
mod segment;
mod sim;
mod teleop;
mod tick;
#[cfg(feature = "live")]
mod web;
