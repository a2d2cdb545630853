//! Integration tests: one test binary, one module per area.

use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

/// Orders the tests that must not share the two cores with heavy work, or the process with
/// a stray panic. On two cores a concurrent training run starved a real-time loop (a 258 ms
/// command gap against the 250 ms bound), so the two kinds never overlap; the timing tests
/// themselves mostly wait on real-time runs (a run with the simulated camera uses a fraction
/// of a core), so they overlap one another. In-process runs may overlap because a panic in
/// a run's threads stops only that run (`omnipilot::threads`); a panic in a thread of no run
/// stops every run of the process, so the test that panics on purpose there runs alone. (A
/// failing test's own panic also stops the runs beside it: the first failure is the one to
/// read.) A poisoned lock (a failed test) is taken all the same.
static TIMING: RwLock<()> = RwLock::new(());

/// Held by tests that assert wall-clock timing (`run`: command gaps, odometry against truth
/// over a few seconds; stop latencies): shared with the other timing tests.
pub fn timing() -> RwLockReadGuard<'static, ()> {
    TIMING.read().unwrap_or_else(|e| e.into_inner())
}

/// Held by tests that run alone among the timing tests and each other: CPU-heavy ones
/// (training subprocesses, lockstep evaluations, packing, headless Chromium) and a panic on
/// purpose in a thread of no run.
pub fn alone() -> RwLockWriteGuard<'static, ()> {
    TIMING.write().unwrap_or_else(|e| e.into_inner())
}

mod bad_input;
mod behaviors;
mod camera;
mod cli;
mod config;
mod doctor;
mod doors;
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
