//! The grabber thread: pulls frames from a [`FrameSource`] as fast as it delivers them and
//! publishes each into a wait-free triple buffer, so the control loop always takes the
//! newest complete frame and never waits for the camera. Frames the reader did not take in
//! time are overwritten (newest wins) and counted as skipped by the reader. The three frame
//! buffers are allocated once; the source writes into them in place. Each publication also
//! rings a doorbell (a one-place channel), so a reader that wants to act on a frame the
//! moment it arrives ([`FrameReader::wait_new`]) sleeps instead of polling.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender};
use triple_buffer::{triple_buffer, Input, Output};

use super::{Frame, FrameSource, Grab};
use crate::clock::Clock;

/// What the grabber thread measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct GrabberStats {
    /// Frames published.
    pub frames: u64,
    /// Failed grabs (each logged).
    pub errors: u64,
    /// The source reported its end (a recording ran out).
    pub ended: bool,
    /// The grabber stopped after `max_consecutive_errors` failures in a row.
    pub gave_up: bool,
    pub last_error: Option<String>,
}

/// The writing end of a frame slot: what the grabber thread fills (or a test, or a
/// replay of recorded frames).
pub struct FrameWriter {
    input: Input<Frame>,
    published: u64,
    doorbell: Sender<()>,
}

impl FrameWriter {
    /// The buffer to fill in place; [`Self::publish_filled`] hands it over.
    pub fn buffer_mut(&mut self) -> &mut Frame {
        self.input.input_buffer_mut()
    }

    /// Publishes the filled buffer with the next sequence number, handed over at
    /// `grabbed_s` (the run's clock), and wakes a reader waiting in [`FrameReader::wait_new`].
    pub fn publish_filled(&mut self, grabbed_s: f64) {
        self.published += 1;
        let buf = self.input.input_buffer_mut();
        buf.seq = self.published;
        buf.grabbed_s = grabbed_s;
        self.input.publish();
        // Full means a ring is already pending: the reader wakes either way.
        let _ = self.doorbell.try_send(());
    }

    /// Copies `frame` (of the slot's size) in and publishes it as handed over at `grabbed_s`.
    pub fn publish(&mut self, frame: &Frame, grabbed_s: f64) {
        let buf = self.input.input_buffer_mut();
        buf.rgb.copy_from_slice(&frame.rgb);
        buf.stamp_s = frame.stamp_s;
        self.publish_filled(grabbed_s);
    }
}

/// A latest-frame slot of `width_px × height_px` frames (three buffers, allocated here).
pub fn frame_slot(width_px: usize, height_px: usize) -> (FrameWriter, FrameReader) {
    let (input, output) = triple_buffer(&Frame::new(width_px, height_px));
    let (doorbell, rings) = crossbeam_channel::bounded(1);
    (
        FrameWriter {
            input,
            published: 0,
            doorbell,
        },
        FrameReader {
            output,
            last_seq: 0,
            skipped: 0,
            rings,
        },
    )
}

/// The control loop's end: the newest frame, once.
pub struct FrameReader {
    output: Output<Frame>,
    last_seq: u64,
    skipped: u64,
    rings: Receiver<()>,
}

impl FrameReader {
    /// The newest frame if it is newer than the last one returned, else `None`.
    pub fn take_new(&mut self) -> Option<&Frame> {
        let frame = self.output.read();
        if frame.seq == 0 || frame.seq == self.last_seq {
            return None;
        }
        self.skipped += frame.seq - self.last_seq - 1;
        self.last_seq = frame.seq;
        Some(frame)
    }

    /// When the newest frame not yet taken was handed over (s), or `None` if there is none.
    /// Does not take it.
    pub fn new_frame_grabbed_s(&mut self) -> Option<f64> {
        let frame = self.output.read();
        (frame.seq != 0 && frame.seq != self.last_seq).then_some(frame.grabbed_s)
    }

    /// Sleeps until a frame is published or `max_wait` passes (wall time); true if one was
    /// published meanwhile (it may be taken already, or be followed by more).
    pub fn wait_new(&mut self, max_wait: Duration) -> bool {
        self.rings.recv_timeout(max_wait).is_ok()
    }

    /// Frames published but overwritten before this reader took them.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// The running grabber thread.
/// Dropping it without [`Grabber::stop`] (an early error return) still tells the thread to
/// end after its current grab.
pub struct Grabber {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<GrabberStats>>,
}

impl Drop for Grabber {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl Grabber {
    /// Starts pulling from `source`. After `max_consecutive_errors` failed grabs in a row the
    /// thread gives up (the control loop then sees no new frames and its staleness rule
    /// applies); single failures are retried after 10 ms.
    pub fn spawn(
        mut source: Box<dyn FrameSource>,
        clock: Arc<dyn Clock>,
        max_consecutive_errors: u32,
    ) -> std::io::Result<(Grabber, FrameReader)> {
        let (w, h) = source.size_px();
        let (mut writer, reader) = frame_slot(w, h);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_t = stop.clone();
        let name = source.describe();
        let handle = crate::threads::spawn_named("grabber", move || {
            let mut stats = GrabberStats::default();
            let mut consecutive = 0u32;
            while !stop_t.load(Ordering::Relaxed) {
                let _grab = tracing::trace_span!("grab").entered();
                match source.grab(writer.buffer_mut(), clock.now_s()) {
                    Ok(Grab::Frame) => {
                        stats.frames += 1;
                        writer.publish_filled(clock.now_s());
                        consecutive = 0;
                    }
                    Ok(Grab::Ended) => {
                        stats.ended = true;
                        break;
                    }
                    Err(e) => {
                        tracing::warn!("{name}: {e}");
                        stats.errors += 1;
                        stats.last_error = Some(e.to_string());
                        consecutive += 1;
                        if consecutive >= max_consecutive_errors.max(1) {
                            stats.gave_up = true;
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                }
            }
            stats
        })?;
        Ok((
            Grabber {
                stop,
                handle: Some(handle),
            },
            reader,
        ))
    }

    /// True once the thread has ended on its own (source ended or gave up).
    pub fn is_finished(&self) -> bool {
        self.handle.as_ref().is_none_or(|h| h.is_finished())
    }

    /// Stops the thread (after the grab in progress) and returns its statistics.
    pub fn stop(mut self) -> GrabberStats {
        self.stop.store(true, Ordering::Relaxed);
        let Some(handle) = self.handle.take() else {
            return GrabberStats::default();
        };
        handle.join().unwrap_or_else(|p| GrabberStats {
            last_error: Some(format!(
                "the grabber thread panicked: {}",
                crate::threads::panic_message(&*p)
            )),
            gave_up: true,
            ..GrabberStats::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{check_size, CameraError};
    use crate::clock::MonotonicClock;

    /// Fills every byte with the low byte of its frame count; ends after `frames` or fails
    /// every grab from `fail_from` on.
    struct Counter {
        n: u64,
        frames: u64,
        fail_from: u64,
        pause: Duration,
    }

    impl FrameSource for Counter {
        fn describe(&self) -> String {
            "counter".into()
        }
        fn size_px(&self) -> (usize, usize) {
            (64, 48)
        }
        fn grab(&mut self, frame: &mut Frame, now_s: f64) -> Result<Grab, CameraError> {
            check_size(frame, 64, 48)?;
            if self.n >= self.fail_from {
                return Err(CameraError::Device {
                    device: "counter".into(),
                    reason: "unplugged".into(),
                });
            }
            if self.n >= self.frames {
                return Ok(Grab::Ended);
            }
            std::thread::sleep(self.pause);
            self.n += 1;
            frame.rgb.fill(self.n as u8);
            frame.stamp_s = now_s;
            Ok(Grab::Frame)
        }
    }

    fn counter(frames: u64, fail_from: u64, pause_ms: u64) -> Box<dyn FrameSource> {
        Box::new(Counter {
            n: 0,
            frames,
            fail_from,
            pause: Duration::from_millis(pause_ms),
        })
    }

    #[test]
    fn a_slow_reader_gets_whole_newest_frames_and_counts_the_skipped() {
        let (grabber, mut reader) = Grabber::spawn(
            counter(300, u64::MAX, 1),
            Arc::new(MonotonicClock::new()),
            3,
        )
        .unwrap();
        let mut seen = 0u64;
        let mut last_seq = 0;
        let mut last_stamp = f64::NEG_INFINITY;
        while !grabber.is_finished() || last_seq < 300 {
            if let Some(f) = reader.take_new() {
                assert!(f.seq > last_seq && f.stamp_s >= last_stamp);
                // No tearing: every byte comes from the same grab.
                assert!(
                    f.rgb.iter().all(|&b| b == f.seq as u8),
                    "torn frame {}",
                    f.seq
                );
                last_seq = f.seq;
                last_stamp = f.stamp_s;
                seen += 1;
            }
            std::thread::sleep(Duration::from_millis(4));
        }
        let stats = grabber.stop();
        assert_eq!(stats.frames, 300);
        assert!(stats.ended && !stats.gave_up);
        assert_eq!(last_seq, 300, "the last frame is never lost");
        assert_eq!(seen + reader.skipped(), 300);
        assert!(reader.skipped() > 0, "a 4 ms reader must skip 1 ms frames");
        assert!(reader.take_new().is_none(), "each frame is returned once");
    }

    #[test]
    fn a_failing_source_is_retried_then_given_up_and_counted() {
        let (grabber, mut reader) =
            Grabber::spawn(counter(u64::MAX, 5, 0), Arc::new(MonotonicClock::new()), 4).unwrap();
        while !grabber.is_finished() {
            std::thread::sleep(Duration::from_millis(5));
        }
        let stats = grabber.stop();
        assert_eq!((stats.frames, stats.errors), (5, 4));
        assert!(stats.gave_up && !stats.ended);
        assert!(stats.last_error.unwrap().contains("unplugged"));
        assert_eq!(reader.take_new().map(|f| f.seq), Some(5));
    }

    #[test]
    fn a_wrong_frame_size_is_refused_by_name() {
        let mut f = Frame::new(10, 10);
        let e = check_size(&f, 64, 48).unwrap_err().to_string();
        assert!(e.contains("10×10") && e.contains("64×48"), "{e}");
        f.rgb.truncate(5);
        assert!(check_size(&f, 10, 10).is_err());
    }
}
