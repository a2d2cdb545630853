//! The real-time control thread: wakes at the fixed control rate, takes the newest robot
//! state and, with a camera, the newest frame, runs the one [`ControlTick`] on them and
//! hands the command to the robot thread through a latest-value slot. Missed periods are
//! skipped, not caught up: a late command is worth less than a fresh one. Safety does not
//! depend on this thread: the robot thread filters every command again at SIP rate.
//!
//! For the recording the thread hands out, without blocking and without allocating, every
//! perceived frame's features (a newest-wins queue: a full one drops its oldest and counts
//! it) and, at the image record rate, a copy of the frame and its floor mask (a triple
//! buffer the recorder polls; newest wins).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use triple_buffer::Input;

use crate::camera::grabber::FrameReader;
use crate::camera::Frame;
use crate::clock::Clock;
use crate::decide::Policy;
use crate::motion::Command;
use crate::perception::features::FeatureVector;
use crate::robot::state::RobotState;
use crate::slot::{QueueSender, SlotReader, SlotWriter};

use super::tick::{ControlTick, StageTimes, TickInput, TickStats};

/// What the control thread measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ControlStats {
    #[serde(flatten)]
    pub tick: TickStats,
    /// Periods skipped because a tick overran (the loop never catches up).
    pub overruns: u64,
    /// Frames the grabber published that the control loop never took (newest wins).
    pub frames_skipped: u64,
    /// Feature vectors dropped (the oldest first) because the recorder fell behind.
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

/// Where the control thread hands perception results to the recorder.
pub struct PerceptionTap {
    /// Frames and masks at `image_period_s` (by frame stamp).
    pub images: Option<Input<TappedFrame>>,
    pub image_period_s: f64,
    /// (frame stamp, features) of every perceived frame.
    pub features: QueueSender<(f64, FeatureVector)>,
    /// Stamp of the last frame handed to the image tap.
    pub last_image_stamp_s: f64,
}

impl PerceptionTap {
    fn hand_out(&mut self, frame: &Frame, features: &FeatureVector, floor_mask: &[u8]) {
        self.features.send((frame.stamp_s, *features));
        let Some(images) = self.images.as_mut() else {
            return;
        };
        if frame.stamp_s - self.last_image_stamp_s < self.image_period_s {
            return;
        }
        let buf = images.input_buffer_mut();
        if buf.rgb.len() == frame.rgb.len() && buf.floor_mask.len() == floor_mask.len() {
            buf.rgb.copy_from_slice(&frame.rgb);
            buf.floor_mask.copy_from_slice(floor_mask);
            buf.stamp_s = frame.stamp_s;
            buf.seq = frame.seq;
            images.publish();
            self.last_image_stamp_s = frame.stamp_s;
        }
    }
}

/// Stage times over a window of ticks, logged at DEBUG every [`TIMING_PERIOD_S`]: with
/// `--log debug` a run shows where its time goes without a line per tick.
#[derive(Debug, Default)]
struct StageWindow {
    ticks: u32,
    sum: StageTimes,
    max: StageTimes,
    started_s: f64,
}

/// Period of the DEBUG stage-time line (s).
pub const TIMING_PERIOD_S: f64 = 10.0;

impl StageWindow {
    fn add(&mut self, t: &StageTimes, now_s: f64) {
        if self.ticks == 0 {
            self.started_s = now_s;
        }
        self.ticks += 1;
        self.sum.perceive_us += t.perceive_us;
        self.sum.decide_us += t.decide_us;
        self.sum.safety_us += t.safety_us;
        self.max.perceive_us = self.max.perceive_us.max(t.perceive_us);
        self.max.decide_us = self.max.decide_us.max(t.decide_us);
        self.max.safety_us = self.max.safety_us.max(t.safety_us);
        if now_s - self.started_s >= TIMING_PERIOD_S {
            let n = f64::from(self.ticks);
            tracing::debug!(
                ticks = self.ticks,
                perceive_mean_us = self.sum.perceive_us / n,
                perceive_max_us = self.max.perceive_us,
                decide_mean_us = self.sum.decide_us / n,
                decide_max_us = self.max.decide_us,
                safety_mean_us = self.sum.safety_us / n,
                safety_max_us = self.max.safety_us,
                "control stage times"
            );
            *self = Self::default();
        }
    }
}

/// The control thread's inputs and outputs.
pub struct ControlIo {
    pub states: SlotReader<RobotState>,
    /// The newest camera frame, when the run has a camera.
    pub frames: Option<FrameReader>,
    pub tap: Option<PerceptionTap>,
    pub commands: SlotWriter<Command>,
}

/// Runs `tick` every `period_s` on `clock` until `stop`.
pub fn control_loop<P: Policy>(
    mut tick: ControlTick<P>,
    clock: Arc<dyn Clock>,
    period_s: f64,
    mut io: ControlIo,
    stop: Arc<AtomicBool>,
) -> ControlStats {
    let mut stats = ControlStats::default();
    let t0_s = clock.now_s();
    // Periods since t0: the due times are t0 + n·period, without accumulated rounding.
    let mut n: u64 = 0;
    let mut window = StageWindow::default();
    while !stop.load(Ordering::Relaxed) {
        let due_s = t0_s + n as f64 * period_s;
        if clock.now_s() < due_s {
            clock.sleep_until(due_s, period_s);
            continue;
        }
        let now_s = clock.now_s();
        let state = io.states.latest();
        let frame = io.frames.as_mut().and_then(|f| f.take_new());
        let out = tick.step(&TickInput {
            now_s,
            state: &state.value,
            frame,
            true_pose: None,
        });
        io.commands.publish(out.safe.command, now_s);
        window.add(&out.times, now_s);
        if let (true, Some(tap), Some(frame), Some(pipeline)) =
            (out.perceived, io.tap.as_mut(), frame, tick.pipeline())
        {
            let _write = tracing::trace_span!("tap").entered();
            tap.hand_out(
                frame,
                pipeline.features(),
                &pipeline.segmentation().floor_mask,
            );
        }
        if let Some(f) = io.frames.as_ref() {
            stats.frames_skipped = f.skipped();
        }
        n += 1;
        let late_s = clock.now_s() - (t0_s + n as f64 * period_s);
        if late_s > 0.0 {
            let missed = (late_s / period_s).ceil() as u64;
            stats.overruns += missed;
            n += missed;
        }
    }
    stats.tick = tick.stats().clone();
    stats.features_dropped = io.tap.as_ref().map_or(0, |t| t.features.dropped());
    stats
}
