//! The report a run leaves behind: `summary.json` ([`RunSummary`], with the camera's
//! [`CameraReport`]), the line `omnipilot run` prints (its `Display`), and
//! `trajectory.svg`, the path over the world's walls and boxes.

use std::path::Path;

use anyhow::Context;
use serde::Serialize;

use crate::camera::grabber::GrabberStats;
use crate::geom::Vec2;
use crate::plot::TrajectoryPlot;
use crate::sim::world::World;

use super::control::ControlStats;
use super::robot_io::RobotIoStats;

/// What the camera did in a run (`summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct CameraReport {
    pub source: String,
    pub grabber: GrabberStats,
    pub frames_perceived: u64,
    pub frames_skipped: u64,
    pub perception_errors: u64,
    pub images_recorded: u64,
    pub features_recorded: u64,
}

/// What the live view did (`summary.json`'s `live`; see `runtime::live`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LiveStats {
    pub address: String,
    pub clients_connected: u64,
    /// Handshakes refused: no or wrong token, not the Foxglove subprotocol, too many clients.
    pub clients_refused: u64,
    pub messages_sent: u64,
    /// Messages a subscribed client's full queue did not take (a viewer that fell behind);
    /// the robot never waits for a viewer.
    pub messages_dropped: u64,
}

/// The report of a run (`summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub config: String,
    pub behavior: String,
    pub robot: String,
    /// Name, class and subclass from the SYNC2 echo.
    pub robot_identity: [String; 3],
    pub world: Option<String>,
    /// Why the run ended: `deadline`, `signal SIGTERM`, or `fault: …`.
    pub stop_reason: String,
    pub duration_s: f64,
    pub distance_m: f64,
    /// Smallest distance between the robot body and any obstacle (m).
    pub min_clearance_m: f64,
    /// `sim_truth` (the in-process simulator's geometry) or `sonar` (the smallest echo).
    pub clearance_source: &'static str,
    /// Contacts of the body with an obstacle (sim truth), or stall events (sonar robots).
    pub collisions: u64,
    pub packets_dropped: u64,
    pub packets_ok: u64,
    pub max_command_gap_ms: f64,
    pub reconnects: u64,
    pub link_losses: u64,
    /// The robot was stopped and its motors disabled before the program ended.
    pub motors_disabled_on_exit: bool,
    pub safety: std::collections::BTreeMap<&'static str, u64>,
    /// The MCAP recording of the run, if one was written, and its message count.
    pub recording: Option<String>,
    pub recorded_messages: u64,
    /// Writes to the recording that failed (the recording stops at the first; the run
    /// drives on), the first failure, and the messages that could not be recorded after it.
    pub recording_failures: u64,
    pub recording_error: Option<String>,
    pub messages_not_recorded: u64,
    pub robot_io: RobotIoStats,
    pub control: ControlStats,
    /// `None` without a camera.
    pub camera: Option<CameraReport>,
    /// The teleoperation input's counters (events, demonstrations; station lines, dropped
    /// and stale lines, timeouts), `None` when the behavior set drove.
    pub teleop: Option<crate::teleop::TeleopReport>,
    /// The live view's counters, `None` without `--live`.
    pub live: Option<LiveStats>,
}

pub fn write_report(
    summary: &RunSummary,
    world: Option<&World>,
    path: &[Vec2],
    out_dir: &Path,
) -> anyhow::Result<()> {
    let title = format!(
        "{} — {:.0} s, {:.1} m, min clearance {:.2} m, {} collisions",
        summary.behavior,
        summary.duration_s,
        summary.distance_m,
        summary.min_clearance_m,
        summary.collisions
    );
    let mut plot = match world {
        Some(w) => w.plot(title),
        None => TrajectoryPlot {
            title,
            ..Default::default()
        },
    };
    plot.paths.push(path.to_vec());
    let svg = out_dir.join("trajectory.svg");
    plot.write_svg(&svg)
        .with_context(|| format!("writing {}", svg.display()))?;
    let json = out_dir.join("summary.json");
    std::fs::write(&json, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(())
}

/// The one-line report `omnipilot run` prints: how long and how far, the closest approach,
/// contacts and the link's health.
impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {:.1} s, {:.2} m driven, min clearance {:.3} m ({}), {} collisions, {} packets dropped, max command gap {:.0} ms; stopped: {}",
            self.behavior,
            self.duration_s,
            self.distance_m,
            self.min_clearance_m,
            self.clearance_source,
            self.collisions,
            self.packets_dropped,
            self.max_command_gap_ms,
            self.stop_reason
        )?;
        if let Some(e) = &self.recording_error {
            write!(
                f,
                "\nthe recording failed ({e}); {} messages were not recorded",
                self.messages_not_recorded
            )?;
        }
        if let Some(l) = &self.live {
            write!(
                f,
                "\nlive view on {}: {} viewers ({} refused), {} messages sent, {} dropped for viewers that fell behind",
                l.address, l.clients_connected, l.clients_refused, l.messages_sent, l.messages_dropped
            )?;
        }
        Ok(())
    }
}
