//! `omnipilot run` end to end: the in-process simulator over a pty, the simulator served
//! over TCP as MobileSim would be, a panicking robot thread, and SIGTERM to the binary. The
//! simulator's ground truth (pose, contacts) checks what the report says.

use std::net::TcpListener;
use std::path::Path;
use std::process::Command as Process;
use std::time::{Duration, Instant};

use omnipilot::config::Config;
use omnipilot::robot::command::Command;
use omnipilot::robot::driver::{DriverOptions, RobotDriver};
use omnipilot::robot::transport::RobotEndpoint;
use omnipilot::runtime::recorder::topics;
use omnipilot::runtime::robot_io::MotorGuard;
use omnipilot::runtime::run::{run, RunOptions};
use omnipilot::sim::emulator::{Emulator, EmulatorOptions};
use omnipilot::sim::world::World;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn wander() -> Config {
    Config::load(&root().join("models/wander.toml")).unwrap()
}

#[test]
fn run_on_the_in_process_sim_drives_and_writes_the_report() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        record: true,
        ..crate::fixtures::run_options(out.path(), 6.0)
    };
    let s = run(&wander(), &opts).unwrap();
    assert!((s.duration_s - 6.0).abs() < 0.5, "{}", s.duration_s);
    // 0.3 m/s cruise for ~5 s once the sonar ring has filled: well over a metre.
    assert!(s.distance_m > 1.0, "distance {}", s.distance_m);
    assert_eq!(s.collisions, 0);
    assert!(s.min_clearance_m > 0.0 && s.clearance_source == "sim_truth");
    assert_eq!(s.packets_dropped, 0);
    // A SIP every 100 ms, a motion command per SIP: no gap near the 500 ms keep-alive bound.
    assert!(s.max_command_gap_ms < 250.0, "gap {}", s.max_command_gap_ms);
    assert!(s.motors_disabled_on_exit);
    assert_eq!(s.robot_identity[2], "p3dx-sh");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    for key in [
        "duration_s",
        "distance_m",
        "min_clearance_m",
        "collisions",
        "packets_dropped",
        "max_command_gap_ms",
    ] {
        assert!(json[key].is_number(), "summary.json lacks {key}");
    }
    let svg = std::fs::read_to_string(out.path().join("trajectory.svg")).unwrap();
    assert!(svg.contains("<polyline"), "trajectory drawn");

    // The MCAP recording: a state per SIP, and the recorded true path is the one the
    // report measured (sampled at 10 Hz instead of 20 Hz: within 5 cm).
    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();
    let (mut states, mut all) = (0u64, 0u64);
    let mut truth = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        all += 1;
        match m.channel.topic.as_str() {
            "/robot/state" => states += 1,
            "/sim/truth" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                let p = &v["pose"]["position"];
                truth.push((p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap()));
            }
            _ => {}
        }
    }
    // The recorder samples the newest state at 20 Hz (newest wins), so on an idle machine it
    // records every 10 Hz SIP; a heavily loaded one may skip a few (54 of 60 seen at load 8).
    assert!(
        states * 10 >= s.robot_io.sips * 8 && states <= s.robot_io.sips,
        "{states} states, {} SIPs",
        s.robot_io.sips
    );
    let recorded_m: f64 = truth
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
        .sum();
    assert!(
        (recorded_m - s.distance_m).abs() < 0.05,
        "recorded {recorded_m} vs report {}",
        s.distance_m
    );
    assert_eq!(all, s.recorded_messages);
}

#[test]
fn run_over_tcp_drives_the_simulator_server_like_mobilesim() {
    let _timing = crate::timing();
    let body = crate::fixtures::sim_body("office.toml", 3);
    let start = body.lock().unwrap().pose();
    let emulator = Emulator::new(body.clone(), EmulatorOptions::default());
    let handle = emulator.handle();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || emulator.serve_tcp(listener));

    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        robot: Some(format!("tcp:127.0.0.1:{port}")),
        world: Some(root().join("worlds/office.toml")),
        record: true,
        ..crate::fixtures::run_options(out.path(), 4.0)
    };
    let s = run(&wander(), &opts).unwrap();
    handle.stop();
    server.join().unwrap().unwrap();
    assert_eq!(s.clearance_source, "sonar");
    assert!(s.robot_io.sips >= 30, "sips {}", s.robot_io.sips);
    // The odometry path in the report and the simulator's truth agree on the distance.
    let moved = (body.lock().unwrap().pose().position() - start.position()).norm();
    assert!(moved > 0.3, "truth moved {moved}");
    // The path is sampled until the deadline; the truth is read after the robot stopped,
    // which from the 0.3 m/s cruise at 0.5 m/s² takes up to v²/2a = 0.09 m more (a loaded
    // machine samples the last pose late: 0.926 m of path against 0.977 m of truth seen).
    assert!(
        s.distance_m >= moved - 0.05 - 0.09,
        "odometry path {} vs straight-line truth {moved}",
        s.distance_m
    );
    assert!(s.motors_disabled_on_exit);
}

#[test]
fn a_panicking_robot_thread_still_disables_the_motors() {
    // Its panic is in a thread of no run: it would stop every run beside it.
    let _alone = crate::alone();
    let body = crate::fixtures::sim_body("corridor_straight.toml", 1);
    let pty = Emulator::new(body, EmulatorOptions::default())
        .spawn_pty()
        .unwrap();
    let endpoint = RobotEndpoint::parse(&format!("serial:{}", pty.slave_path)).unwrap();
    let driver = RobotDriver::connect(endpoint, DriverOptions::default()).unwrap();
    let worker = std::thread::spawn(move || {
        let mut guard = MotorGuard::new(driver);
        guard.driver().send_motion(200, 0).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        panic!("a bug in the robot thread");
    });
    assert!(worker.join().is_err(), "the thread panicked");
    // Wait for the emulator to read what the guard sent while unwinding.
    let deadline = Instant::now() + Duration::from_secs(2);
    let log = loop {
        let log = pty.handle.command_log();
        if log.contains(&Command::Close) || Instant::now() > deadline {
            break log;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let last_vel = log
        .iter()
        .rposition(|c| *c == Command::Vel(200))
        .expect("VEL 200 sent");
    let tail = &log[last_vel + 1..];
    let stop = tail
        .iter()
        .position(|c| *c == Command::Vel(0))
        .expect("VEL 0 after the panic");
    let disable = tail
        .iter()
        .position(|c| *c == Command::Enable(false))
        .expect("ENABLE 0 after the panic");
    let close = tail
        .iter()
        .position(|c| *c == Command::Close)
        .expect("CLOSE after the panic");
    assert!(stop < disable && disable < close, "{tail:?}");
    pty.handle.stop();
    pty.join.join().unwrap();
}

#[test]
fn sigterm_stops_the_binary_cleanly_with_a_report() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let mut child = Process::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["run", "--quiet", "--duration-s", "60", "--out"])
        .arg(out.path())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let t0 = Instant::now();
    let kill = Process::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "exit status {status:?}");
    assert!(t0.elapsed() < Duration::from_secs(5), "stopped promptly");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert!(json["duration_s"].as_f64().unwrap() < 10.0);
    assert_eq!(
        json["motors_disabled_on_exit"],
        serde_json::Value::Bool(true)
    );
}

/// Messages of a recording by topic.
fn topic_counts(bytes: &[u8]) -> std::collections::BTreeMap<String, u64> {
    let mut counts = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        *counts.entry(m.unwrap().channel.topic.clone()).or_insert(0) += 1;
    }
    counts
}

#[test]
fn run_with_the_sim_camera_perceives_every_tick_and_records_frames_masks_features() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        record: true,
        camera: Some("sim".into()),
        ..crate::fixtures::run_options(out.path(), 5.0)
    };
    let s = run(&wander(), &opts).unwrap();
    let cam = s.camera.as_ref().expect("a camera report");
    assert!(cam.source.starts_with("sim:"), "{}", cam.source);
    // 15 fps rendered, 10 Hz control: most ticks perceive a new frame (a loaded machine
    // renders slower; 25 of ~50 ticks is the floor).
    assert!(cam.frames_perceived >= 25, "{cam:?}");
    // Frame-to-command latency of every perceived frame. The tick runs when its period's
    // frame arrives and the robot thread writes a new command at once, so neither waits for
    // the next 10 Hz period (that wait alone averaged ≈ 35 ms at 15 fps): what remains is
    // the perception, short of a loaded machine's preemption.
    let latency = s.control.frame_to_command_ms.expect("a latency summary");
    assert_eq!(latency.samples, cam.frames_perceived, "{latency:?}");
    assert!(latency.p50_ms <= latency.p99_ms && latency.p99_ms <= latency.max_ms);
    let perceive_max_ms = s.control.tick.max_perceive_us / 1e3;
    assert!(
        latency.p50_ms > 0.0 && latency.p50_ms < perceive_max_ms + 5.0,
        "{latency:?}, perception at most {perceive_max_ms} ms"
    );
    let written = s
        .robot_io
        .frame_to_written_ms
        .expect("a frame-to-wire summary");
    // The last command or two may still be in the slot when the run stops.
    assert!(
        written.samples <= latency.samples && written.samples + 2 >= latency.samples,
        "{written:?} vs {latency:?}"
    );
    assert!(
        written.p50_ms >= latency.p50_ms - 0.1,
        "{written:?} vs {latency:?}"
    );
    assert!(
        written.p50_ms < latency.p50_ms + 5.0,
        "the robot thread waited for a SIP: {written:?} vs {latency:?}"
    );
    assert_eq!(
        cam.perception_errors, 0,
        "{:?}",
        s.control.tick.first_perception_error
    );
    assert!(cam.grabber.frames >= cam.frames_perceived);
    // Every published frame was perceived or skipped, except at most the last few in flight.
    assert!(cam.frames_perceived + cam.frames_skipped <= cam.grabber.frames);
    assert!(
        cam.grabber.frames - (cam.frames_perceived + cam.frames_skipped) <= 3,
        "{cam:?}"
    );
    assert!(!cam.grabber.gave_up && cam.grabber.errors == 0);
    // Safety was not disturbed by the camera: no collision, no long command gap.
    assert_eq!(s.collisions, 0);
    assert!(s.max_command_gap_ms < 250.0, "gap {}", s.max_command_gap_ms);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert!(
        json["camera"]["frames_perceived"].is_u64(),
        "summary.json lacks the camera"
    );
    assert!(json["camera"]["frames_skipped"].is_u64());
    assert!(json["camera"]["perception_errors"].is_u64());

    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();
    let counts = topic_counts(&bytes);
    let n = |t: &str| counts.get(t).copied().unwrap_or(0);
    // Every perceived frame's features, and images at ≤ 5 Hz (≈ 25 in 5 s).
    assert_eq!(n("/perception/features"), cam.features_recorded);
    assert_eq!(
        cam.features_recorded + s.control.features_dropped,
        cam.frames_perceived
    );
    assert_eq!(n("/camera/image"), cam.images_recorded);
    assert_eq!(n("/perception/floor_mask"), cam.images_recorded);
    // The wander matches no context.
    assert_eq!(n(topics::CONTEXT), 0);
    assert!(
        (10..=27).contains(&cam.images_recorded),
        "{} images in 5 s at 5 Hz",
        cam.images_recorded
    );
    // The calibration travels with the recording.
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    let names: Vec<String> = summary
        .attachment_indexes
        .iter()
        .map(|a| a.name.clone())
        .collect();
    assert!(
        names.contains(&"rig.toml".to_string()) && names.contains(&"calib_results.txt".to_string()),
        "{names:?}"
    );
    // The recorded frames replay as a camera.
    let rec = omnipilot::camera::replay::ImageRecording::open(
        &out.path().join("run.mcap"),
        None,
        Some((640, 480)),
    )
    .unwrap();
    assert_eq!(rec.frames.len() as u64, cam.images_recorded);
}

/// A set driving by context matching records on `/decide/context` the context matched on
/// the command from each perceived frame: known context names, at most one a recorded
/// feature vector, and most frames (the corridor set drives from the start of the course).
#[test]
fn a_context_matching_set_records_the_context_it_matched() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let config = Config::load(&root().join("models/scenario-context.toml")).unwrap();
    let opts = RunOptions {
        record: true,
        ..crate::fixtures::run_options(out.path(), 4.0)
    };
    let s = run(&config, &opts).unwrap();
    let cam = s.camera.as_ref().expect("a camera report");
    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();
    let mut contexts = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == topics::CONTEXT {
            let json: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            contexts.push(json["context"].as_str().unwrap().to_string());
        }
    }
    let names: Vec<&str> = omnipilot::learn::context::Context::ALL
        .iter()
        .map(|c| c.name())
        .collect();
    assert!(
        contexts.iter().all(|c| names.contains(&c.as_str())),
        "{contexts:?}"
    );
    assert!(
        contexts.len() as u64 <= cam.features_recorded
            && 2 * contexts.len() as u64 >= cam.features_recorded,
        "{} contexts for {} perceived frames",
        contexts.len(),
        cam.features_recorded
    );
}

#[test]
fn run_replays_a_recording_as_its_camera_and_a_stalled_camera_withholds_features() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    // The bench recording: 30 frames at 15 fps, i.e. 2 s of camera, then the source ends.
    let replay = root().join("benches/data/frames.mcap");
    let opts = RunOptions {
        camera: Some(format!("replay:{}", replay.display())),
        ..crate::fixtures::run_options(out.path(), 4.0)
    };
    let s = run(&wander(), &opts).unwrap();
    let cam = s.camera.as_ref().unwrap();
    assert_eq!(cam.grabber.frames, 30);
    assert!(cam.grabber.ended);
    // 2 s of 15 fps frames at a 10 Hz control rate: ≈ 20 perceived, the rest skipped.
    assert!(cam.frames_perceived >= 12, "{cam:?}");
    assert_eq!(cam.frames_perceived + cam.frames_skipped, 30, "{cam:?}");
    // After the recording ends the frames age past 0.5 s: those ticks have no features
    // (≈ 1.5 s of the 4 s run at 10 Hz), and the robot kept driving safely on sonar.
    assert!(
        s.control.tick.ticks_without_features >= 10,
        "{:?}",
        s.control
    );
    assert_eq!(s.collisions, 0);
    assert!(s.motors_disabled_on_exit);
}

#[test]
fn a_bad_camera_is_refused_with_the_allowed_forms_before_the_robot_moves() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let opts = |camera: &str| RunOptions {
        camera: Some(camera.into()),
        ..crate::fixtures::run_options(out.path(), 1.0)
    };
    let e = format!("{:#}", run(&wander(), &opts("webcam0")).unwrap_err());
    assert!(e.contains("webcam0") && e.contains("v4l:DEVICE"), "{e}");
    let e = format!(
        "{:#}",
        run(&wander(), &opts("replay:/nonexistent.mcap")).unwrap_err()
    );
    assert!(e.contains("/nonexistent.mcap"), "{e}");
    let e = format!(
        "{:#}",
        run(&wander(), &opts("v4l:/dev/omnipilot-no-such-camera")).unwrap_err()
    );
    assert!(e.contains("/dev/omnipilot-no-such-camera"), "{e}");
}

#[test]
fn run_over_tcp_renders_the_world_map_at_the_odometry_pose_with_sim_world() {
    let _timing = crate::timing();
    let body = crate::fixtures::sim_body("office.toml", 5);
    let emulator = Emulator::new(body.clone(), EmulatorOptions::default());
    let handle = emulator.handle();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || emulator.serve_tcp(listener));
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        robot: Some(format!("tcp:127.0.0.1:{port}")),
        camera: Some(format!(
            "sim:{}",
            root().join("worlds/office.toml").display()
        )),
        ..crate::fixtures::run_options(out.path(), 3.0)
    };
    let s = run(&wander(), &opts).unwrap();
    handle.stop();
    server.join().unwrap().unwrap();
    let cam = s.camera.as_ref().unwrap();
    assert!(cam.source.starts_with("sim:"), "{}", cam.source);
    assert!(cam.frames_perceived >= 10, "{cam:?}");
    assert_eq!(cam.perception_errors, 0);
    // `sim` without the in-process simulator is refused with the alternative named.
    let opts = RunOptions {
        camera: Some("sim".into()),
        robot: Some("tcp:127.0.0.1:1".into()),
        ..opts
    };
    let e = format!("{:#}", run(&wander(), &opts).unwrap_err());
    assert!(
        e.contains("--camera") && e.contains("sim renders") && e.contains("sim:WORLD"),
        "{e}"
    );
}

/// Joystick teleoperation from a scripted stick (`RunHooks::joystick`, the seam a device is
/// read through: its axis ranges, then the trigger pressed and held, turn-only at
/// 0.15 m/s): the robot drives straight at the cruise speed — about 0.15 m/s × the time
/// after the link is up, never more than 0.15 m/s × the whole run — and every command
/// still passes the safety layer. A missing device is refused naming it, and so is a
/// device without a sideways axis.
#[test]
fn teleop_joystick_drives_from_an_event_stream() {
    use omnipilot::runtime::run::{run_with, RunHooks};
    use omnipilot::teleop::input::{AxisRange, EventType, InputEvent, KeyCode, Scripted};
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let stick = |axes: Vec<(u16, AxisRange)>| Scripted {
        axes,
        frames: [vec![
            InputEvent::new(EventType::KEY.0, KeyCode::BTN_TRIGGER.code(), 1),
            InputEvent::new(EventType::SYNCHRONIZATION.0, 0, 0),
        ]]
        .into(),
        fail_at_end: false,
    };
    let hooks = |device: Scripted| RunHooks {
        joystick: Some(Box::new(device)),
        ..RunHooks::default()
    };
    let gamepad = AxisRange::new(-32768, 32767);
    let opts = RunOptions {
        teleop: Some("joystick:/dev/input/scripted,turn-only,v=0.15".into()),
        live: None,
        ..crate::fixtures::run_options(out.path(), 5.0)
    };
    let s = run_with(&wander(), &opts, hooks(stick(vec![(0x00, gamepad)]))).unwrap();
    assert!(
        s.distance_m > 0.3 && s.distance_m <= 0.15 * 5.0 + 0.02,
        "distance {}",
        s.distance_m
    );
    assert_eq!(s.collisions, 0);
    assert!(s.motors_disabled_on_exit);
    assert!(s.behavior.starts_with("teleop"), "{}", s.behavior);

    let missing = RunOptions {
        teleop: Some("joystick:/nonexistent/event9".into()),
        live: None,
        ..opts.clone()
    };
    let e = format!("{:#}", run(&wander(), &missing).unwrap_err());
    assert!(e.contains("/nonexistent/event9: No such file"), "{e}");
    let no_x = run_with(&wander(), &opts, hooks(stick(vec![(0x01, gamepad)])));
    let e = format!("{:#}", no_x.unwrap_err());
    assert!(
        e.contains("joystick /dev/input/scripted: the device has no ABS_X axis"),
        "{e}"
    );
}

/// Remote teleoperation: a station on this machine sends 0.15 m/s straight ahead for 2 s,
/// then falls silent with its connection open. The robot drives while the commands arrive
/// and stops on the silence (300 ms timeout): by the simulator's truth it covers about
/// 0.15 m/s × 2 s less the acceleration, never more than 0.15 m/s × 2.3 s, far short of
/// the 0.75 m that 5 s of driving would give. Meanwhile the teacher's view (the simulated
/// camera, recorded) streams JPEG frames of the camera's size over HTTP. A taken port is
/// refused naming it.
#[test]
fn teleop_remote_drives_while_the_station_sends_and_stops_on_silence() {
    use omnipilot::teleop::remote::encode_line;
    use std::io::{BufRead, Read, Write};
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let free_port = || {
        TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let (port, view_port) = (free_port(), free_port());
    const TOKEN: &str = "0123456789abcdef0123456789abcdef";
    let token_file = out.path().join("station.token");
    std::fs::write(&token_file, TOKEN).unwrap();
    let station = std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut link = loop {
            match std::net::TcpStream::connect(("127.0.0.1", port)) {
                Ok(s) => break s,
                Err(_) if t0.elapsed() < Duration::from_secs(5) => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => panic!("robot never listened: {e}"),
            }
        };
        link.write_all(format!("AUTH {TOKEN}\n").as_bytes())
            .unwrap();
        let go = omnipilot::motion::Command {
            v_m_s: 0.15,
            w_rad_s: 0.0,
        };
        let sending = Instant::now();
        while sending.elapsed() < Duration::from_secs(2) {
            link.write_all(encode_line(go).as_bytes()).unwrap();
            std::thread::sleep(Duration::from_millis(50));
        }
        // Silent from here, the connection kept open until the run ends; the view's
        // first frame is fetched as a browser would.
        let mut view = std::net::TcpStream::connect(("127.0.0.1", view_port)).unwrap();
        view.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        view.write_all(format!("GET /?token={TOKEN} HTTP/1.1\r\n\r\n").as_bytes())
            .unwrap();
        let mut reader = std::io::BufReader::new(view);
        let mut len = None;
        let mut blank_lines = 0;
        while blank_lines < 2 {
            let mut l = String::new();
            reader.read_line(&mut l).unwrap();
            if l == "\r\n" {
                blank_lines += 1;
            }
            if let Some(v) = l.strip_prefix("Content-Length: ") {
                len = Some(v.trim().parse::<usize>().unwrap());
            }
        }
        let mut jpeg = vec![0u8; len.expect("a part with its length")];
        reader.read_exact(&mut jpeg).unwrap();
        let size = omnipilot::camera::decode::JpegToRgb::dimensions(&jpeg).unwrap();
        let mut rgb = vec![0u8; 3 * size.0 * size.1];
        omnipilot::camera::decode::JpegToRgb::new()
            .decode_into(&jpeg, size.0, size.1, &mut rgb)
            .unwrap();
        std::thread::sleep(Duration::from_secs(2));
        size
    });
    let opts = RunOptions {
        teleop: Some(format!(
            "remote:127.0.0.1:{port},view={view_port},token-file={}",
            token_file.display()
        )),
        live: None,
        camera: Some("sim".into()),
        record: true,
        ..crate::fixtures::run_options(out.path(), 5.0)
    };
    let s = run(&wander(), &opts).unwrap();
    assert_eq!(station.join().unwrap(), (640, 480));
    assert!(
        s.distance_m > 0.15 && s.distance_m <= 0.15 * 2.3 + 0.02,
        "distance {}",
        s.distance_m
    );
    assert_eq!(s.collisions, 0);
    assert!(s.motors_disabled_on_exit);
    // The station's counters are in the report: it sent a line every 50 ms for most of 5 s.
    match s.teleop {
        Some(omnipilot::teleop::TeleopReport::Remote(r)) => {
            assert_eq!(r.connections, 1, "{r:?}");
            assert!(r.lines >= 20, "{r:?}");
        }
        other => panic!("no station counters in the report: {other:?}"),
    }

    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let busy = RunOptions {
        teleop: Some(format!("remote:{}", taken.local_addr().unwrap())),
        live: None,
        ..opts
    };
    let e = format!("{:#}", run(&wander(), &busy).unwrap_err());
    assert!(e.contains("listening for the teleop station"), "{e}");
}

/// A recorded run with the camera becomes a demonstration CSV in the `record` format:
/// one row per perceived frame with its command (the wander's 0.3 m/s cruise), the pose
/// from the simulator's truth, every feature; the same file cut short (a killed run) still
/// exports its complete chunks and says it was truncated.
#[test]
fn a_recorded_run_exports_as_a_demonstration_csv() {
    use omnipilot::demo::export::export;
    use omnipilot::learn::behavior::DemoTable;
    use omnipilot::task::Task;
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        record: true,
        camera: Some("sim".into()),
        ..crate::fixtures::run_options(out.path(), 4.0)
    };
    let s = run(&wander(), &opts).unwrap();
    let recorded = s.camera.as_ref().unwrap().features_recorded as usize;
    let world = World::load(root().join("worlds/office.toml")).unwrap();
    let csv = out.path().join("demo.csv");
    let e = export(
        &out.path().join("run.mcap"),
        Task::Wander,
        Some(&world),
        &csv,
    )
    .unwrap();
    assert!(e.rows >= 10, "{e:?}");
    assert_eq!(e.rows + e.skipped_frames, recorded, "{e:?}");
    assert!(!e.damage.any(), "{e:?}");
    let table = DemoTable::read(&csv).unwrap();
    assert_eq!(table.rows.len(), e.rows);
    let (v, dmin) = (
        table.column("v_m_s").unwrap(),
        table.column("dmin_front_m").unwrap(),
    );
    let moving = table.rows.iter().filter(|r| r[v] > 0.2).count();
    assert!(
        moving * 2 > table.rows.len(),
        "{moving} of {}",
        table.rows.len()
    );
    assert!(table
        .rows
        .iter()
        .all(|r| r[dmin].is_finite() && r[dmin] > 0.0));

    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();
    let cut = out.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let partial = export(&cut, Task::Wander, None, &out.path().join("cut.csv")).unwrap();
    assert!(partial.damage.truncated.is_some(), "{partial:?}");
    assert!(
        partial.rows > 0 && partial.rows < e.rows,
        "{partial:?} vs {e:?}"
    );
}
