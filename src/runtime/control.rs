//! The control thread: wakes at the fixed control rate, takes the newest robot state and,
//! with a camera, the newest frame; perceives it ([`Pipeline::process`], seeded by the sonar
//! of that state through [`floor_seed`]), puts the features in the [`Percept`], runs
//! `Controller::step`, and hands the command to the robot thread through a latest-value
//! slot. Missed periods are skipped, not caught up: a late command is worth less than a
//! fresh one.
//!
//! Staleness: the percept keeps the stamp of the last perceived frame (`frame_stamp_s`, so
//! its age is visible), but once that frame is older than `max_frame_age_s` on the control
//! clock (a stalled or ended camera) or the last frame failed to perceive,
//! `percept.features` is `None`: the controller never acts on old features. Safety does not
//! depend on this thread at all: the robot thread applies it at SIP rate.
//!
//! For the recording the stage hands out, without blocking and without allocating, every
//! perceived frame's features (a bounded channel; a full one drops and counts) and, at the
//! image record rate, a copy of the frame and its floor mask (a triple buffer the recorder
//! polls; newest wins).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use triple_buffer::Input;

use crate::camera::grabber::FrameReader;
use crate::decide::{Command, Controller, Percept};
use crate::perception::features::FeatureVector;
use crate::perception::pipeline::{floor_seed, Pipeline};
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
    /// Frames run through the perception pipeline.
    pub frames_perceived: u64,
    /// Frames the grabber published that the control loop never took (newest wins).
    pub frames_skipped: u64,
    /// Frames the pipeline refused (each one leaves the percept without features).
    pub perception_errors: u64,
    pub first_perception_error: Option<String>,
    /// Ticks with a camera whose percept had no features (no frame yet, stale, or failed).
    pub ticks_without_features: u64,
    /// Longest `Pipeline::process` (µs).
    pub max_perceive_us: f64,
    /// Feature vectors the recorder's channel had no room for.
    pub features_dropped: u64,
}

/// A frame and its floor mask, copied for the recorder.
#[derive(Debug, Clone)]
pub struct TappedFrame {
    /// 0 = never written.
    pub seq: u64,
    pub stamp_s: f64,
    pub width_px: usize,
    pub height_px: usize,
    pub rgb: Vec<u8>,
    pub floor_mask: Vec<u8>,
}

impl TappedFrame {
    pub fn new(width_px: usize, height_px: usize) -> Self {
        Self {
            seq: 0,
            stamp_s: f64::NEG_INFINITY,
            width_px,
            height_px,
            rgb: vec![0; 3 * width_px * height_px],
            floor_mask: vec![0; width_px * height_px],
        }
    }
}

/// Where the perception stage hands its results to the recorder.
pub struct PerceptionTap {
    /// Frames and masks at `image_period_s` (by frame stamp).
    pub images: Option<Input<TappedFrame>>,
    pub image_period_s: f64,
    /// (frame stamp, features) of every perceived frame.
    pub features: SyncSender<(f64, FeatureVector)>,
}

/// The camera end of the control loop: the frame reader, the pipeline and its settings.
pub struct PerceptionStage {
    pub frames: FrameReader,
    pub pipeline: Pipeline,
    /// Features of a frame older than this are withheld (s).
    pub max_frame_age_s: f64,
    /// Sonar echoes older than this do not seed the floor model (s).
    pub max_sonar_age_s: f64,
    /// Cap of the free floor ahead that seeds the floor model (m).
    pub max_free_ahead_m: f64,
    pub tap: Option<PerceptionTap>,
    /// Stamp of the last frame handed to the recorder's image tap.
    pub last_image_stamp_s: f64,
}

/// The turn flag of the feature catalog from the last command: −1 turning left (ω > 0,
/// counter-clockwise), +1 right, 0 straight; |ω| below 1°/s counts as straight.
pub fn turn_flag(last: &Command) -> i8 {
    const STRAIGHT_RAD_S: f64 = 0.017_453_292_5;
    if last.w_rad_s > STRAIGHT_RAD_S {
        -1
    } else if last.w_rad_s < -STRAIGHT_RAD_S {
        1
    } else {
        0
    }
}

impl PerceptionStage {
    /// Perceives the newest frame, if a new one arrived, and updates `percept`; then
    /// withholds stale features. Allocates nothing.
    fn update(
        &mut self,
        percept: &mut Percept,
        state: &RobotState,
        last_cmd: &Command,
        clock: &dyn Clock,
        stats: &mut ControlStats,
    ) {
        if let Some(frame) = self.frames.take_new() {
            let seed = floor_seed(
                state,
                clock.now_s(),
                self.max_sonar_age_s,
                self.max_free_ahead_m,
            );
            let t0 = clock.now_s();
            let result = self.pipeline.process(frame, &seed, turn_flag(last_cmd));
            stats.max_perceive_us = stats.max_perceive_us.max((clock.now_s() - t0) * 1e6);
            percept.frame_stamp_s = Some(frame.stamp_s);
            match result {
                Ok(features) => {
                    stats.frames_perceived += 1;
                    percept.features = Some(*features);
                    if let Some(tap) = self.tap.as_mut() {
                        match tap.features.try_send((frame.stamp_s, *features)) {
                            Ok(()) => {}
                            Err(TrySendError::Full(_)) => stats.features_dropped += 1,
                            // The recorder ended: stop handing out.
                            Err(TrySendError::Disconnected(_)) => {}
                        }
                        if let Some(images) = tap.images.as_mut() {
                            if frame.stamp_s - self.last_image_stamp_s >= tap.image_period_s {
                                let mask = &self.pipeline.segmentation().floor_mask;
                                let buf = images.input_buffer_mut();
                                if buf.rgb.len() == frame.rgb.len()
                                    && buf.floor_mask.len() == mask.len()
                                {
                                    buf.rgb.copy_from_slice(&frame.rgb);
                                    buf.floor_mask.copy_from_slice(mask);
                                    buf.stamp_s = frame.stamp_s;
                                    buf.seq = frame.seq;
                                    images.publish();
                                    self.last_image_stamp_s = frame.stamp_s;
                                }
                            }
                        }
                    }
                }
                Err(e) => {
                    stats.perception_errors += 1;
                    if stats.first_perception_error.is_none() {
                        stats.first_perception_error = Some(e.to_string());
                    }
                    percept.features = None;
                }
            }
            stats.frames_skipped = self.frames.skipped();
        }
        if percept
            .frame_stamp_s
            .is_none_or(|s| clock.now_s() - s > self.max_frame_age_s)
        {
            percept.features = None;
        }
        if percept.features.is_none() {
            stats.ticks_without_features += 1;
        }
    }
}

/// Runs until `stop`. `camera` is the perception stage when the run has a camera;
/// `teleop`, when given, supplies the command instead of the controller (a teacher's
/// joystick, `demo::joystick`), perception still running for the recording.
#[allow(clippy::too_many_arguments)]
pub fn control_loop(
    mut controller: Controller,
    clock: Arc<dyn Clock>,
    period_s: f64,
    mut states: SlotReader<RobotState>,
    mut camera: Option<PerceptionStage>,
    mut teleop: Option<SlotReader<Command>>,
    mut commands: SlotWriter<Command>,
    stop: Arc<AtomicBool>,
) -> ControlStats {
    let mut stats = ControlStats::default();
    let mut next_s = clock.now_s();
    let mut percept = Percept::default();
    let mut last_cmd = Command::default();
    while !stop.load(Ordering::Relaxed) {
        let now_s = clock.now_s();
        if now_s < next_s {
            std::thread::sleep(Duration::from_secs_f64((next_s - now_s).min(period_s)));
            continue;
        }
        let state = states.latest();
        if let Some(stage) = camera.as_mut() {
            stage.update(&mut percept, &state.value, &last_cmd, &*clock, &mut stats);
        }
        let t0 = clock.now_s();
        let cmd = match teleop.as_mut() {
            Some(joystick) => joystick.latest().value,
            None => controller.step(&percept, &state.value, t0),
        };
        let t1 = clock.now_s();
        commands.publish(cmd, t1);
        last_cmd = cmd;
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
