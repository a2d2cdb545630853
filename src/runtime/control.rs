//! The control thread: wakes at the fixed control rate, takes the newest robot state (and,
//! with the perception stage, the newest frame), runs `Controller::step`, and hands the
//! command to the robot thread through a latest-value slot. Missed periods are skipped, not
//! caught up: a late command is worth less than a fresh one.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::camera::grabber::FrameReader;
use crate::decide::{Command, Controller, Percept};
use crate::robot::state::RobotState;
use crate::runtime::clock::Clock;
use crate::runtime::slot::{SlotReader, SlotWriter};

/// What the control thread measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ControlStats {
    pub ticks: u64,
    /// Periods skipped because a tick overran (the loop never catches up).
    pub overruns: u64,
    /// Longest `Controller::step` (µs).
    pub max_step_us: f64,
}

/// Runs until `stop`. `frames` is the grabber's reader when the behavior set uses the camera
/// (the newest frame, if a new one arrived, updates the percept before the step).
pub fn control_loop(
    mut controller: Controller,
    clock: Arc<dyn Clock>,
    period_s: f64,
    mut states: SlotReader<RobotState>,
    mut frames: Option<FrameReader>,
    mut commands: SlotWriter<Command>,
    stop: Arc<AtomicBool>,
) -> ControlStats {
    let mut stats = ControlStats::default();
    let mut next_s = clock.now_s();
    let mut percept = Percept::default();
    while !stop.load(Ordering::Relaxed) {
        let now_s = clock.now_s();
        if now_s < next_s {
            std::thread::sleep(Duration::from_secs_f64((next_s - now_s).min(period_s)));
            continue;
        }
        let state = states.latest();
        if let Some(frame) = frames.as_mut().and_then(|r| r.take_new()) {
            percept.frame_stamp_s = Some(frame.stamp_s);
        }
        let t0 = clock.now_s();
        let cmd = controller.step(&percept, &state.value, t0);
        let t1 = clock.now_s();
        commands.publish(cmd, t1);
        stats.ticks += 1;
        stats.max_step_us = stats.max_step_us.max((t1 - t0) * 1e6);
        next_s += period_s;
        if t1 > next_s {
            let missed = ((t1 - next_s) / period_s).ceil();
            stats.overruns += missed as u64;
            next_s += missed * period_s;
        }
    }
    stats
}
