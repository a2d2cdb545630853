//! The real-time control thread: once a control period it takes the newest robot state
//! and, with a camera, the period's frame the moment it arrives ([`control_loop`]), runs the
//! one [`ControlTick`] on them and hands the command to the robot thread through a
//! latest-value slot, with the grab time of the frame it came from; the robot thread sends
//! it at once. Missed periods are skipped, not caught up: a late command is worth less than
//! a fresh one. Safety does not depend on this thread: the robot thread filters every
//! command again, and at SIP rate, with the freshest sonar.
//!
//! For the recording the thread hands out, without blocking and without allocating, every
//! perceived frame's features (a newest-wins queue: a full one drops its oldest and counts
//! it) and, at the image record rate, a copy of the frame and its floor mask (a triple
//! buffer the recorder polls; newest wins).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use triple_buffer::Input;

use crate::camera::grabber::FrameReader;
use crate::camera::Frame;
use crate::clock::Clock;
use crate::decide::scenario::ScenarioEstimate;
use crate::decide::Policy;
use crate::learn::context::Context;
use crate::perception::features::FeatureVector;
use crate::robot::state::RobotState;
use crate::slot::{QueueSender, SlotReader, SlotWriter};

use super::latency::{LatencyHistogram, LatencySummary};
use super::robot_io::ControlCommand;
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
    /// Time from a frame's grab (the grabber handing it over) to the command computed from
    /// it reaching the robot thread's slot (ms), over the perceived frames. The robot
    /// thread's `frame_to_written_ms` adds the filter and the write to the link.
    pub frame_to_command_ms: Option<LatencySummary>,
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

/// What the recorder gets of every perceived frame.
#[derive(Debug, Clone, Copy)]
pub struct PerceivedFrame {
    pub stamp_s: f64,
    pub features: FeatureVector,
    pub scenario: Option<ScenarioEstimate>,
    /// The context the driving behavior matched on the command from this frame (a set
    /// driving by context matching).
    pub context: Option<Context>,
}

/// Where the control thread hands perception results to the recorder.
pub struct PerceptionTap {
    /// Frames and masks at `image_period_s` (by frame stamp).
    pub images: Option<Input<TappedFrame>>,
    pub image_period_s: f64,
    /// Every perceived frame's features, scenario and matched context.
    pub features: QueueSender<PerceivedFrame>,
    /// Stamp of the last frame handed to the image tap.
    pub last_image_stamp_s: f64,
}

impl PerceptionTap {
    fn hand_out(
        &mut self,
        frame: &Frame,
        features: &FeatureVector,
        scenario: Option<ScenarioEstimate>,
        context: Option<Context>,
        floor_mask: &[u8],
    ) {
        self.features.send(PerceivedFrame {
            stamp_s: frame.stamp_s,
            features: *features,
            scenario,
            context,
        });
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
    pub commands: SlotWriter<ControlCommand>,
}

/// How long before a period's due time a frame may arrive and still be that period's
/// (in periods): a frame grabbed earlier is left for a newer one.
pub const FRAME_LEAD_PERIODS: f64 = 0.25;

/// Runs `tick` once a control period on `clock` until `stop`. Without a camera the tick
/// runs at the period's due time `t0 + n·period_s`. With one it runs when the period's
/// frame arrives: the first frame grabbed at or after `due − FRAME_LEAD_PERIODS·period`, so
/// the command follows the frame by the tick's own time rather than by a wait for the next
/// due time; a frame grabbed before that is left (a newer one is on its way) and counted as
/// skipped when it is overwritten. If no such frame arrives within one period the tick runs
/// without one (the percept's staleness rule applies). A tick that ends after a whole
/// period's window has passed skips that period (`overruns`): missed periods are not caught
/// up.
pub fn control_loop<P: Policy>(
    mut tick: ControlTick<P>,
    clock: Arc<dyn Clock>,
    period_s: f64,
    mut io: ControlIo,
    stop: Arc<AtomicBool>,
) -> ControlStats {
    let mut stats = ControlStats::default();
    let t0_s = clock.now_s();
    let lead_s = if io.frames.is_some() {
        FRAME_LEAD_PERIODS * period_s
    } else {
        0.0
    };
    // Periods since t0: the due times are t0 + n·period, without accumulated rounding.
    let mut n: u64 = 0;
    let mut window = StageWindow::default();
    let mut latency = LatencyHistogram::new();
    while !stop.load(Ordering::Relaxed) {
        let opens_s = t0_s + n as f64 * period_s - lead_s;
        let now_s = clock.now_s();
        if now_s < opens_s {
            clock.sleep_until(opens_s, period_s);
            continue;
        }
        let frame_is_due = io.frames.as_mut().map(|f| {
            f.new_frame_grabbed_s()
                .is_some_and(|grabbed_s| grabbed_s >= opens_s)
        });
        if let (Some(frames), Some(false)) = (io.frames.as_mut(), frame_is_due) {
            let closes_s = opens_s + period_s;
            if now_s < closes_s {
                // Woken by the grabber's next frame; at most 50 ms so `stop` is seen.
                frames.wait_new(Duration::from_secs_f64((closes_s - now_s).min(0.05)));
                continue;
            }
        }
        let frame = match frame_is_due {
            Some(true) => io.frames.as_mut().and_then(|f| f.take_new()),
            _ => None,
        };
        let out = tick.step(&TickInput {
            now_s,
            state: &io.states.latest().value,
            frame,
            true_pose: None,
        });
        let frame_grabbed_s = frame.filter(|_| out.perceived).map(|f| f.grabbed_s);
        io.commands.publish(
            ControlCommand {
                command: out.safe.command,
                frame_grabbed_s,
            },
            now_s,
        );
        window.add(&out.times, now_s);
        if let Some(grabbed_s) = frame_grabbed_s {
            latency.record((clock.now_s() - grabbed_s) * 1e3);
        }
        if let (true, Some(tap), Some(frame), Some(pipeline)) =
            (out.perceived, io.tap.as_mut(), frame, tick.pipeline())
        {
            let _write = tracing::trace_span!("tap").entered();
            tap.hand_out(
                frame,
                pipeline.features(),
                tick.percept().scenario,
                tick.policy().matched_context(),
                &pipeline.segmentation().floor_mask,
            );
        }
        if let Some(f) = io.frames.as_ref() {
            stats.frames_skipped = f.skipped();
        }
        n += 1;
        let behind_s = clock.now_s() - (t0_s + n as f64 * period_s - lead_s);
        if behind_s >= period_s {
            let missed = (behind_s / period_s).floor() as u64;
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
    use super::*;
    use crate::camera::grabber::frame_slot;
    use crate::clock::SimClock;
    use crate::motion::Command;
    use crate::runtime::tick::TickParams;
    use crate::slot::latest_slot;
    use std::time::Instant;

    /// Waits (wall time) for the command with sequence `seq` and returns its stamp.
    fn stamp_of(r: &mut SlotReader<ControlCommand>, seq: u64) -> f64 {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let c = r.latest();
            if c.seq >= seq {
                assert_eq!(c.seq, seq, "a tick too many");
                return c.stamp_s;
            }
            assert!(Instant::now() < deadline, "tick {seq} never came");
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Gives the loop time to act on the clock as it is now (it must not tick).
    fn no_tick_yet(r: &mut SlotReader<ControlCommand>, seq: u64) {
        std::thread::sleep(Duration::from_millis(120));
        assert_eq!(r.latest().seq, seq, "ticked early");
    }

    #[test]
    fn with_a_camera_the_tick_runs_on_its_period_s_frame_and_without_one_after_a_period() {
        const PERIOD_S: f64 = 0.1;
        let clock = SimClock::new();
        let (_state_w, states) = latest_slot(RobotState::default());
        let (commands, mut r) = latest_slot(ControlCommand::STOP);
        let (mut frame_w, frames) = frame_slot(4, 2);
        let frame = Frame::new(4, 2);
        let tick = ControlTick::new(
            TickParams {
                max_frame_age_s: 1.0,
                seed_max_sonar_age_s: 1.0,
                max_free_ahead_m: 1.0,
                safety: None,
            },
            None,
            |_: &RobotState, _: f64| Command::STOP,
        );
        let stop = Arc::new(AtomicBool::new(false));
        let io = ControlIo {
            states,
            frames: Some(frames),
            tap: None,
            commands,
        };
        let thread = {
            let (clock, stop) = (Arc::new(clock.clone()) as Arc<dyn Clock>, stop.clone());
            std::thread::spawn(move || control_loop(tick, clock, PERIOD_S, io, stop))
        };
        // Period 0 (due 0 s): no frame yet, so the loop waits for one.
        no_tick_yet(&mut r, 0);
        clock.set(0.01);
        frame_w.publish(&frame, 0.01);
        assert_eq!(stamp_of(&mut r, 1), 0.01, "ticks on the frame's arrival");
        // Period 1 opens at 0.1 − 0.025 s: a frame grabbed before is left for a newer one.
        clock.set(0.06);
        frame_w.publish(&frame, 0.06);
        no_tick_yet(&mut r, 1);
        clock.set(0.08);
        no_tick_yet(&mut r, 1);
        clock.set(0.13);
        frame_w.publish(&frame, 0.13);
        assert_eq!(stamp_of(&mut r, 2), 0.13);
        // Period 2 (window 0.175–0.275 s) without a frame: a tick without one at its end.
        clock.set(0.2);
        no_tick_yet(&mut r, 2);
        clock.set(0.275);
        assert_eq!(stamp_of(&mut r, 3), 0.275);
        // Period 3 opened at 0.275 s, when the frameless tick ended: nothing was skipped.
        clock.set(0.3);
        frame_w.publish(&frame, 0.3);
        assert_eq!(stamp_of(&mut r, 4), 0.3);
        stop.store(true, Ordering::Relaxed);
        let stats = thread.join().unwrap();
        assert_eq!(stats.tick.ticks, 4);
        assert_eq!(stats.overruns, 0);
        // The 0.06 s frame was overwritten before the loop took it.
        assert_eq!(stats.frames_skipped, 1);
    }
}
