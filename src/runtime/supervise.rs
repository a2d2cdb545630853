//! What the main thread of a run watches while the robot drives: the threads ([`Workers`]:
//! one that ended or panicked is a fault that stops the run) and the recording
//! ([`Recording`]: a failed write is counted and ends the recording, never the run).

use super::control::ControlStats;
use super::recorder::Recorder;
use super::robot_io::{RobotIoStats, RobotThread};
use super::sources::{CameraRun, InProcessSim};

/// The recording and its health: after the first failed write it is closed (best effort)
/// and every later message is counted as not recorded.
pub struct Recording {
    pub recorder: Option<Recorder>,
    pub failures: u64,
    pub first_error: Option<String>,
    pub not_recorded: u64,
    pub messages: u64,
}

impl Recording {
    pub fn new(recorder: Option<Recorder>) -> Self {
        Self {
            recorder,
            failures: 0,
            first_error: None,
            not_recorded: 0,
            messages: 0,
        }
    }

    /// Runs `write` on the recorder; a failure is counted and ends the recording.
    pub fn write(&mut self, what: &str, write: impl FnOnce(&mut Recorder) -> anyhow::Result<()>) {
        let Some(rec) = self.recorder.as_mut() else {
            if self.failures > 0 {
                self.not_recorded += 1;
            }
            return;
        };
        if let Err(e) = write(rec) {
            self.failures += 1;
            let text = format!("recording {what}: {e:#}");
            tracing::error!("{text}; the run drives on without a recording");
            self.first_error.get_or_insert(text);
            self.messages = self.recorder.take().map_or(0, |r| r.messages());
        }
    }

    pub fn failed(&self) -> bool {
        self.failures > 0
    }

    pub fn finish(&mut self) {
        if let Some(rec) = self.recorder.take() {
            match rec.finish() {
                Ok(n) => self.messages = n,
                Err(e) => {
                    self.failures += 1;
                    self.first_error
                        .get_or_insert(format!("finishing the recording: {e:#}"));
                }
            }
        }
    }
}

/// The threads the main thread supervises, and what they returned once they ended.
pub struct Workers {
    pub control: Option<std::thread::JoinHandle<ControlStats>>,
    pub control_stats: Option<ControlStats>,
    pub robot: Option<RobotThread>,
    pub robot_stats: Option<RobotIoStats>,
    pub teleop: Vec<std::thread::JoinHandle<()>>,
}

impl Workers {
    /// A fault that ends the run: a thread that died or ended early, or a camera that
    /// failed. A thread found ended is joined here, so its panic message is the fault.
    pub fn find_fault(
        &mut self,
        camera: Option<&mut CameraRun>,
        sim: Option<&InProcessSim>,
    ) -> Option<String> {
        if self.control.as_ref().is_some_and(|h| h.is_finished()) {
            let h = self.control.take().expect("checked");
            return Some(match h.join() {
                Ok(stats) => {
                    self.control_stats = Some(stats);
                    "the control thread ended".into()
                }
                Err(p) => format!(
                    "the control thread panicked: {}",
                    crate::threads::panic_message(&*p)
                ),
            });
        }
        if self.robot.as_ref().is_some_and(|r| r.is_finished()) {
            let r = self.robot.take().expect("checked");
            return Some(match r.join() {
                Ok(stats) => {
                    self.robot_stats = Some(stats);
                    "the robot thread ended".into()
                }
                Err(why) => format!("the robot thread panicked: {why}"),
            });
        }
        if let Some(c) = camera {
            let source = c.source.clone();
            if let Some(stats) = c.poll_grabber() {
                if stats.gave_up {
                    return Some(format!(
                        "camera {source} failed: {}",
                        stats.last_error.as_deref().unwrap_or("no frames")
                    ));
                }
                tracing::info!(camera = %source, "the camera source ended; features go stale");
            }
        }
        if let Some(i) = self.teleop.iter().position(|t| t.is_finished()) {
            let t = self.teleop.swap_remove(i);
            let name = t.thread().name().unwrap_or("teleop").to_string();
            if let Err(p) = t.join() {
                return Some(format!(
                    "the {name} thread panicked: {}",
                    crate::threads::panic_message(&*p)
                ));
            }
        }
        if sim.is_some_and(|s| s.is_finished()) {
            return Some("the in-process simulator stopped".into());
        }
        None
    }

    /// Joins the control and robot threads (the stop flag is raised); a panic found here
    /// becomes the fault if there was none.
    pub fn join(&mut self, fault: &mut Option<String>) -> (ControlStats, RobotIoStats) {
        if let Some(h) = self.control.take() {
            match h.join() {
                Ok(stats) => self.control_stats = Some(stats),
                Err(p) => {
                    fault.get_or_insert(format!(
                        "the control thread panicked: {}",
                        crate::threads::panic_message(&*p)
                    ));
                }
            }
        }
        if let Some(r) = self.robot.take() {
            match r.join() {
                Ok(stats) => self.robot_stats = Some(stats),
                Err(why) => {
                    fault.get_or_insert(format!("the robot thread panicked: {why}"));
                }
            }
        }
        (
            self.control_stats.take().unwrap_or_default(),
            self.robot_stats.take().unwrap_or_default(),
        )
    }
}
