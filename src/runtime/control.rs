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
use crate::decide::scenario::ScenarioEstimate;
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
    /// Time from a frame's capture to the command computed from it reaching the robot
    /// thread's slot (ms), over the perceived frames: it includes the wait for the next
    /// control period (up to one period at the fixed rate).
    pub frame_to_command_ms: Option<LatencySummary>,
}

/// Percentiles of a latency (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LatencySummary {
    pub samples: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// A latency histogram in 0.1 ms bins up to 1 s (one more bin for anything longer),
/// allocated once; recording allocates nothing.
struct LatencyHistogram {
    bins: Vec<u32>,
    samples: u64,
    max_ms: f64,
}

impl LatencyHistogram {
    const BIN_MS: f64 = 0.1;
    const BINS: usize = 10_000;

    fn new() -> Self {
        Self {
            bins: vec![0; Self::BINS + 1],
            samples: 0,
            max_ms: 0.0,
        }
    }

    fn record(&mut self, ms: f64) {
        let ms = ms.max(0.0);
        let bin = ((ms / Self::BIN_MS) as usize).min(Self::BINS);
        self.bins[bin] += 1;
        self.samples += 1;
        self.max_ms = self.max_ms.max(ms);
    }

    /// The upper edge of the bin holding quantile `q`.
    fn quantile_ms(&self, q: f64) -> f64 {
        let rank = ((q * self.samples as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                // Bin edges as tenths: (i + 1) / 10 prints as the decimal it is.
                return ((i + 1) as f64 / (1.0 / Self::BIN_MS)).min(self.max_ms);
            }
        }
        self.max_ms
    }

    fn summary(&self) -> Option<LatencySummary> {
        (self.samples > 0).then(|| LatencySummary {
            samples: self.samples,
            p50_ms: self.quantile_ms(0.5),
            p99_ms: self.quantile_ms(0.99),
            max_ms: self.max_ms,
        })
    }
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
    /// (frame stamp, features, scenario) of every perceived frame.
    pub features: QueueSender<(f64, FeatureVector, Option<ScenarioEstimate>)>,
    /// Stamp of the last frame handed to the image tap.
    pub last_image_stamp_s: f64,
}

impl PerceptionTap {
    fn hand_out(
        &mut self,
        frame: &Frame,
        features: &FeatureVector,
        scenario: Option<ScenarioEstimate>,
        floor_mask: &[u8],
    ) {
        self.features.send((frame.stamp_s, *features, scenario));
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
    let mut latency = LatencyHistogram::new();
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
        if let (true, Some(f)) = (out.perceived, frame) {
            latency.record((clock.now_s() - f.stamp_s) * 1e3);
        }
        if let (true, Some(tap), Some(frame), Some(pipeline)) =
            (out.perceived, io.tap.as_mut(), frame, tick.pipeline())
        {
            let _write = tracing::trace_span!("tap").entered();
            tap.hand_out(
                frame,
                pipeline.features(),
                tick.percept().scenario,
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
    stats.frame_to_command_ms = latency.summary();
    stats.features_dropped = io.tap.as_ref().map_or(0, |t| t.features.dropped());
    stats
}

#[cfg(test)]
mod tests {
    use super::LatencyHistogram;

    #[test]
    fn latency_percentiles_are_the_bins_of_the_ranks() {
        let mut h = LatencyHistogram::new();
        assert!(h.summary().is_none());
        // 1.05, 2.05, …, 100.05 ms: the median is the 50th value, p99 the 99th.
        for k in 1..=100 {
            h.record(k as f64 + 0.05);
        }
        let s = h.summary().unwrap();
        assert_eq!(s.samples, 100);
        assert!((s.p50_ms - 50.1).abs() < 1e-9, "{s:?}");
        assert!((s.p99_ms - 99.1).abs() < 1e-9, "{s:?}");
        assert_eq!(s.max_ms, 100.05);
        // Beyond the last bin: counted, and the maximum is exact.
        h.record(5000.0);
        assert_eq!(h.summary().unwrap().max_ms, 5000.0);
    }
}
