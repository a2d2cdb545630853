//! Remote teleoperation against bad input, end to end: `run --teleop remote:` on the
//! in-process simulator, a test station on loopback, distances from the simulator's truth
//! in the run's recording.

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use omnipilot::config::Config;
use omnipilot::runtime::recorder::topics;
use omnipilot::runtime::run::{run, RunOptions};
use omnipilot::teleop::MAX_STREAMED_COMMAND_AGE_S;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The secret of the test runs' command port (`token-file=`).
const TOKEN: &str = "0123456789abcdef0123456789abcdef";

/// A token file holding [`TOKEN`] in `dir`.
fn token_file(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("station.token");
    std::fs::write(&path, format!("{TOKEN}\n")).unwrap();
    path
}

/// Connects to the robot's command port and logs in, retrying while the run starts.
fn connect(port: u16) -> TcpStream {
    let mut s = connect_raw(port);
    s.write_all(format!("AUTH {TOKEN}\n").as_bytes()).unwrap();
    s
}

/// Connects to the robot's command port without logging in, retrying while the run starts.
fn connect_raw(port: u16) -> TcpStream {
    let t0 = Instant::now();
    loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(_) if t0.elapsed() < Duration::from_secs(5) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("robot never listened: {e}"),
        }
    }
}

/// Wall-clock time (s since the epoch): the recording's log times are wall-clock too.
fn wall_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The true positions (wall time s, x m, y m) recorded in `run.mcap`.
fn truth(out: &Path) -> Vec<(f64, f64, f64)> {
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let mut poses: Vec<(f64, f64, f64)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|m| m.channel.topic == topics::SIM_TRUTH)
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let p = &v["pose"]["position"];
            (
                m.log_time as f64 * 1e-9,
                p["x"].as_f64().unwrap(),
                p["y"].as_f64().unwrap(),
            )
        })
        .collect();
    poses.sort_by(|a, b| a.0.total_cmp(&b.0));
    poses
}

/// Distance along the true path between wall times `from_s` and `to_s` (m).
fn distance(poses: &[(f64, f64, f64)], from_s: f64, to_s: f64) -> f64 {
    poses
        .windows(2)
        .filter(|w| w[0].0 >= from_s && w[1].0 <= to_s)
        .map(|w| (w[1].1 - w[0].1).hypot(w[1].2 - w[0].2))
        .sum()
}

const GO: &[u8] = b"0.300 0.0\n";
/// How long the station drives before each probe, and how long each probe lasts (s).
const DRIVE_S: f64 = 1.2;
const PROBE_S: f64 = 2.0;

/// Sends `line` every `period` for `PROBE_S`, or nothing if it is empty.
fn probe(link: &mut TcpStream, line: &[u8], period: Duration) {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < PROBE_S {
        if !line.is_empty() {
            link.write_all(line).unwrap();
        }
        std::thread::sleep(period);
    }
}

/// The probes, on the most lenient config the floors allow (commands may be 1 s
/// old, `timeout=1000`): a station drives at 0.3 m/s, then sends `nan nan` every 100 ms;
/// drives again, then dribbles `0` bytes without a newline; drives again, then falls
/// silent with the connection open. After each switch the robot drives on for at most the
/// 300 ms a streamed command stays fresh, a control tick and a SIP (0.25 s in all), then
/// brakes at the configured 0.3 m/s², and then stands: ≤ 0.05 m from then to the end of
/// the probe. Without the 300 ms bound it would drive a whole second on each.
#[test]
fn bad_lines_a_dribble_or_silence_stop_the_robot_within_300_ms() {
    let _timing = crate::timing();
    let text = std::fs::read_to_string(root().join("models/wander.toml"))
        .unwrap()
        .replace("max_command_age_ms = 500 ", "max_command_age_ms = 1000");
    let config =
        Config::from_toml_str(&text, "wander-lenient.toml", &root().join("models")).unwrap();
    assert_eq!(config.safety.max_command_age_s, 1.0);
    let out = tempfile::tempdir().unwrap();
    let port = free_port();
    let station = std::thread::spawn(move || {
        let mut link = connect(port);
        // Let the run start serving, so the first lines are read as they are sent.
        std::thread::sleep(Duration::from_millis(800));
        let mut switches = Vec::new();
        let probes: [(&[u8], u64); 3] = [(b"nan nan\n", 100), (b"0", 50), (b"", 50)];
        for (line, period_ms) in probes {
            let t0 = Instant::now();
            while t0.elapsed().as_secs_f64() < DRIVE_S {
                link.write_all(GO).unwrap();
                std::thread::sleep(Duration::from_millis(50));
            }
            switches.push(wall_s());
            probe(&mut link, line, Duration::from_millis(period_ms));
        }
        std::thread::sleep(Duration::from_secs(1));
        switches
    });
    let tokens = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        record: true,
        teleop: Some(format!(
            "remote:127.0.0.1:{port},timeout=1000,token-file={}",
            token_file(tokens.path()).display()
        )),
        ..crate::fixtures::run_options(out.path(), 0.8 + 3.0 * (DRIVE_S + PROBE_S) + 0.4)
    };
    let s = run(&config, &opts).unwrap();
    let switches = station.join().unwrap();
    assert_eq!(s.collisions, 0);
    let poses = truth(out.path());
    let v = 0.3;
    let decel = config.limits.decel_m_s2;
    let lag_s = MAX_STREAMED_COMMAND_AGE_S + 0.25;
    let braking_m = v * v / (2.0 * decel);
    for (what, switch_s) in ["nan lines", "a dribble of 0", "silence"]
        .iter()
        .zip(switches)
    {
        let driven = distance(&poses, switch_s - DRIVE_S, switch_s);
        let after = distance(&poses, switch_s, switch_s + PROBE_S);
        let stopped_s = switch_s + lag_s + v / decel + 0.1;
        let standing = distance(&poses, stopped_s, switch_s + PROBE_S);
        assert!(driven > 0.12, "{what}: drove only {driven:.3} m before");
        assert!(
            after <= v * lag_s + braking_m + 0.02,
            "{what}: {after:.3} m after the switch (bound {:.3})",
            v * lag_s + braking_m + 0.02
        );
        assert!(standing <= 0.05, "{what}: {standing:.3} m once stopped");
    }
}

/// The station protocol's secret on loopback: `token-file=` names a missing file, which the
/// run creates (mode 0600) with a fresh token. A station that sends commands without
/// logging in, then one with a wrong token, leave the simulated robot standing (≤ 0.02 m
/// of true travel while each sends 0.3 m/s for 1.2 s); one that logs in with the file's
/// token drives it (> 0.15 m in its 1.2 s). The run's counters say so.
#[test]
fn the_station_is_obeyed_only_after_auth_with_the_token() {
    use std::os::unix::fs::PermissionsExt;
    let _timing = crate::timing();
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let path = out.path().join("made.token");
    let port = free_port();
    let file = path.clone();
    let station = std::thread::spawn(move || {
        let mut windows = Vec::new();
        let mut link = connect_raw(port);
        let token = loop {
            match std::fs::read_to_string(&file) {
                Ok(t) if t.ends_with('\n') => break t.trim().to_string(),
                _ => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        std::thread::sleep(Duration::from_millis(800));
        let wrong = format!("AUTH {}\n", "f".repeat(32));
        for first in [None, Some(wrong), Some(format!("AUTH {token}\n"))] {
            if let Some(line) = &first {
                link = connect_raw(port);
                link.write_all(line.as_bytes()).unwrap();
            }
            let t0 = wall_s();
            while wall_s() - t0 < DRIVE_S {
                // A refused station's connection is closed: its writes may fail.
                let _ = link.write_all(GO);
                std::thread::sleep(Duration::from_millis(50));
            }
            windows.push((t0, wall_s()));
        }
        drop(link);
        windows
    });
    let opts = RunOptions {
        record: true,
        teleop: Some(format!(
            "remote:127.0.0.1:{port},token-file={}",
            path.display()
        )),
        ..crate::fixtures::run_options(out.path(), 0.8 + 3.0 * DRIVE_S + 1.5)
    };
    let s = run(&config, &opts).unwrap();
    let windows = station.join().unwrap();
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "the created token file is private");
    let poses = truth(out.path());
    let moved: Vec<f64> = windows
        .iter()
        .map(|&(a, b)| distance(&poses, a, b + 0.3))
        .collect();
    assert!(moved[0] <= 0.02, "no login: moved {:.3} m", moved[0]);
    assert!(moved[1] <= 0.02, "wrong token: moved {:.3} m", moved[1]);
    assert!(
        moved[2] > 0.15,
        "with the token: moved only {:.3} m",
        moved[2]
    );
    let report = serde_json::to_value(s.teleop.unwrap()).unwrap();
    let r = &report["remote"];
    assert_eq!(r["auth_refused"], 2, "{report}");
    assert_eq!(r["authenticated"], 1, "{report}");
}
