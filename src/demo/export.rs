//! Demonstration data sets from recorded runs: a `run.mcap` of a teleoperated (or any)
//! run becomes a CSV in the format of `omnipilot record`, which `train behavior` reads.
//!
//! One row per `/perception/features` message (every perceived frame, one key per catalog
//! name; `null` reads as missing): its time, the pose (the simulator's `/sim/truth` when the
//! recording has it, else `/odom`, the latest at or before the frame), the command of
//! `/command` (what the safety layer let through) first logged at or after the frame —
//! the command the features led to — and, with a world, the truth variables; without one
//! those columns stay empty.
//!
//! Demonstrations: a recording of `omnipilot record` marks each demonstration's start on
//! `/demo/episode`; its rows get that id and times from that marker, stops included (the
//! export then reproduces the recorded CSV). Without markers (a teleoperated run) rows
//! whose command is a stop (v = ω = 0, the teacher's trigger released) are left out, and a
//! stop longer than [`DEMO_GAP_S`] ends a demonstration, so each trigger press of
//! `run --teleop` becomes one demonstration id. The recording is read by `mcap_read`: a
//! chunk whose CRC fails or a message that does not parse is left out (its rows are not
//! written) and a truncated recording (a killed run) is read up to its last complete chunk;
//! the summary counts and names both.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::demo::record::{write_header, write_row};
use crate::geom::Pose2;
use crate::motion::Command;
use crate::perception::features::{catalog, FEATURE_COUNT};
use crate::sim::world::World;
use crate::task::Task;

/// A stop at least this long (s) separates two demonstrations.
pub const DEMO_GAP_S: f64 = 1.0;

/// What an export produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportSummary {
    pub rows: usize,
    pub demonstrations: usize,
    /// Feature messages without a later command, or with a stop command.
    pub skipped_frames: usize,
    /// Corrupt chunks and unreadable messages left out, and where a truncated recording
    /// (a killed run) ends.
    #[serde(flatten)]
    pub damage: crate::mcap_read::Damage,
    pub csv: PathBuf,
}

#[derive(serde::Deserialize)]
struct Position {
    x: f64,
    y: f64,
}
#[derive(serde::Deserialize)]
struct Orientation {
    z: f64,
    w: f64,
}
#[derive(serde::Deserialize)]
struct PoseBody {
    position: Position,
    orientation: Orientation,
}
#[derive(serde::Deserialize)]
struct PoseMessage {
    pose: PoseBody,
}
#[derive(serde::Deserialize)]
struct CommandMessage {
    v_m_s: f64,
    w_rad_s: f64,
}

fn pose_of(data: &[u8]) -> Result<Pose2, String> {
    let m: PoseMessage =
        serde_json::from_slice(data).map_err(|e| format!("a pose message does not parse: {e}"))?;
    let o = m.pose.orientation;
    Ok(Pose2::new(
        m.pose.position.x,
        m.pose.position.y,
        2.0 * o.z.atan2(o.w),
    ))
}

/// Converts the recording at `mcap` into the demonstration CSV `out`, every row labelled
/// `task`; `world` (the run's) fills the truth columns.
pub fn export(
    mcap: &Path,
    task: Task,
    world: Option<&World>,
    out: &Path,
) -> anyhow::Result<ExportSummary> {
    let bytes = crate::mcap_read::read_file(mcap)?;
    let mut features: Vec<(u64, Box<[f64; FEATURE_COUNT]>)> = Vec::new();
    let mut commands: Vec<(u64, Command)> = Vec::new();
    let mut odom: Vec<(u64, Pose2)> = Vec::new();
    let mut truth: Vec<(u64, Pose2)> = Vec::new();
    let mut episodes: Vec<(u64, usize)> = Vec::new();
    let mut first_ns: Option<u64> = None;
    let read = crate::mcap_read::for_each_message(&bytes, mcap, |m| {
        let t = m.log_time_ns;
        match m.topic {
            "/perception/features" => {
                let map: serde_json::Map<String, serde_json::Value> =
                    serde_json::from_slice(m.data)
                        .map_err(|e| format!("a features message is not a JSON object: {e}"))?;
                let mut f = Box::new([f64::NAN; FEATURE_COUNT]);
                for info in catalog() {
                    if let Some(v) = map.get(info.name).and_then(|v| v.as_f64()) {
                        f[info.index()] = v;
                    }
                }
                features.push((t, f));
            }
            "/command" => {
                let c = serde_json::from_slice::<CommandMessage>(m.data)
                    .map_err(|e| format!("a command message does not parse: {e}"))?;
                commands.push((
                    t,
                    Command {
                        v_m_s: c.v_m_s,
                        w_rad_s: c.w_rad_s,
                    },
                ));
            }
            "/odom" => odom.push((t, pose_of(m.data)?)),
            "/sim/truth" => truth.push((t, pose_of(m.data)?)),
            "/demo/episode" => {
                let d = serde_json::from_slice::<serde_json::Value>(m.data)
                    .ok()
                    .and_then(|v| v.get("demo")?.as_u64())
                    .ok_or("an episode marker without an integer `demo`")?;
                episodes.push((t, d as usize));
            }
            _ => {}
        }
        first_ns = Some(first_ns.map_or(t, |f| f.min(t)));
        Ok(())
    })?;
    if features.is_empty() {
        anyhow::bail!(
            "{}: no /perception/features messages (record the run with a camera: --camera)",
            mcap.display()
        );
    }
    for v in [&mut odom, &mut truth] {
        v.sort_by_key(|(t, _)| *t);
    }
    commands.sort_by_key(|(t, _)| *t);
    features.sort_by_key(|(t, _)| *t);
    episodes.sort_by_key(|(t, _)| *t);
    let poses = if truth.is_empty() { &odom } else { &truth };
    let t0 = first_ns.unwrap_or(0);

    let file = std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    write_header(&mut w)?;
    let mut summary = ExportSummary {
        rows: 0,
        demonstrations: 0,
        skipped_frames: 0,
        damage: read.damage,
        csv: out.to_path_buf(),
    };
    // Without markers: the last moving frame (a stop this long before starts a new
    // demonstration). With markers: the start of the episode the last row belonged to.
    let mut last_motion_ns: Option<u64> = None;
    let mut current_episode_ns: Option<u64> = None;
    for (t_ns, f) in &features {
        let next_cmd = commands.partition_point(|(t, _)| t < t_ns);
        let Some(&(_, cmd)) = commands.get(next_cmd) else {
            summary.skipped_frames += 1;
            continue;
        };
        let (demo, t_s) = if episodes.is_empty() {
            if cmd == Command::STOP {
                summary.skipped_frames += 1;
                continue;
            }
            let gap = last_motion_ns.is_none_or(|l| (*t_ns - l) as f64 * 1e-9 >= DEMO_GAP_S);
            if gap {
                summary.demonstrations += 1;
            }
            last_motion_ns = Some(*t_ns);
            (summary.demonstrations - 1, (*t_ns - t0) as f64 * 1e-9)
        } else {
            let at = episodes.partition_point(|(t, _)| t <= t_ns);
            let Some(&(start_ns, demo)) = at.checked_sub(1).map(|i| &episodes[i]) else {
                summary.skipped_frames += 1;
                continue;
            };
            if current_episode_ns != Some(start_ns) {
                current_episode_ns = Some(start_ns);
                summary.demonstrations += 1;
            }
            (demo, (*t_ns - start_ns) as f64 * 1e-9)
        };
        let at = poses.partition_point(|(t, _)| t <= t_ns);
        let pose = at
            .checked_sub(1)
            .map_or(Pose2::new(0.0, 0.0, 0.0), |i| poses[i].1);
        write_row(&mut w, world, demo, task, t_s, &pose, &cmd, &f[..])?;
        summary.rows += 1;
    }
    std::io::Write::flush(&mut w)?;
    Ok(summary)
}
