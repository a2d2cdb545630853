//! A fail-safe run: every way out of `omnipilot run` after the robot is reached stops it and
//! disables the motors, and says why. Each test drives the simulator served over TCP (as
//! MobileSim is), injects one fault, and reads the robot emulator's timed command log:
//! either the motors were never enabled (a fault found while building), or VEL 0 and then
//! ENABLE 0 reached the robot within 200 ms of the fault. A recording that fails mid-run
//! is counted and does not stop the driving.

use std::io::{Cursor, Seek, SeekFrom, Write};
use std::net::TcpListener;
use std::path::Path;
use std::process::Command as Process;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use omnipilot::camera::{CameraError, Frame, FrameSource, Grab};
use omnipilot::config::Config;
use omnipilot::decide::{Policy, PolicyInput};
use omnipilot::motion::Command;
use omnipilot::robot::command::Command as Arcos;
use omnipilot::runtime::run::{run, run_with, RunHooks, RunOptions};
use omnipilot::sim::emulator::{Emulator, EmulatorHandle, EmulatorOptions};

/// Longest time from a fault to ENABLE 0 at the robot.
const STOP_WITHIN: Duration = Duration::from_millis(200);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The simulated Pioneer served on a loopback port.
struct TcpRobot {
    handle: EmulatorHandle,
    port: u16,
    server: Option<JoinHandle<std::io::Result<()>>>,
}

impl TcpRobot {
    fn start() -> Self {
        let body = crate::fixtures::sim_body("office.toml", 3);
        let emulator = Emulator::new(body, EmulatorOptions::default());
        let handle = emulator.handle();
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let server = Some(std::thread::spawn(move || emulator.serve_tcp(listener)));
        Self {
            handle,
            port,
            server,
        }
    }

    fn endpoint(&self) -> String {
        format!("tcp:127.0.0.1:{}", self.port)
    }

    /// The commands the robot received, with their arrival times (waits a moment for the
    /// last ones to be read).
    fn log(&self) -> Vec<(Instant, Arcos)> {
        std::thread::sleep(Duration::from_millis(100));
        self.handle.command_log_timed()
    }
}

impl Drop for TcpRobot {
    fn drop(&mut self) {
        self.handle.stop();
        if let Some(s) = self.server.take() {
            let _ = s.join();
        }
    }
}

fn options(out: &Path, robot: &TcpRobot, duration_s: f64) -> RunOptions {
    RunOptions {
        robot: Some(robot.endpoint()),
        world: Some(root().join("worlds/office.toml")),
        record: true,
        ..crate::fixtures::run_options(out, duration_s)
    }
}

fn config(name: &str) -> Config {
    Config::load(&root().join("models").join(name)).unwrap()
}

fn enabled(log: &[(Instant, Arcos)]) -> bool {
    log.iter().any(|(_, c)| *c == Arcos::Enable(true))
}

/// VEL 0, then ENABLE 0, then CLOSE arrived after `fault`, ENABLE 0 within
/// [`STOP_WITHIN`]; returns the delay to ENABLE 0.
fn assert_stopped_after(log: &[(Instant, Arcos)], fault: Instant) -> Duration {
    let after: Vec<&(Instant, Arcos)> = log.iter().filter(|(t, _)| *t >= fault).collect();
    let disable = after
        .iter()
        .position(|(_, c)| *c == Arcos::Enable(false))
        .unwrap_or_else(|| panic!("no ENABLE 0 after the fault: {after:?}"));
    let vel0 = after[..disable].iter().any(|(_, c)| *c == Arcos::Vel(0));
    assert!(vel0, "VEL 0 before ENABLE 0: {:?}", &after[..=disable]);
    assert!(
        after[disable..].iter().any(|(_, c)| *c == Arcos::Close),
        "CLOSE after ENABLE 0"
    );
    let delay = after[disable].0 - fault;
    assert!(delay <= STOP_WITHIN, "ENABLE 0 {delay:?} after the fault");
    delay
}

#[test]
fn a_recording_that_cannot_be_created_never_enables_the_motors() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    std::fs::create_dir(out.path().join("run.mcap")).unwrap();
    let err = run(&config("wander.toml"), &options(out.path(), &robot, 3.0)).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("run.mcap"), "{text}");
    let log = robot.log();
    assert!(!enabled(&log), "ENABLE 1 was sent: {log:?}");
    assert!(
        log.iter().any(|(_, c)| *c == Arcos::Close),
        "the link was closed: {log:?}"
    );
}

#[test]
fn a_controller_that_cannot_be_built_never_reaches_the_robot() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let dir = tempfile::tempdir().unwrap();
    // The learned set with its corridor model replaced by a damaged file.
    let text = std::fs::read_to_string(root().join("models/learned.toml")).unwrap();
    for entry in std::fs::read_dir(root().join("models")).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "json") {
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
    }
    std::fs::write(
        dir.path().join("corridor_ann.json"),
        "{\"format_version\": 1,",
    )
    .unwrap();
    let text = text.replace("../calib/", &format!("{}/calib/", root().display()));
    let text = text.replace("../worlds/", &format!("{}/worlds/", root().display()));
    std::fs::write(dir.path().join("learned.toml"), text).unwrap();
    let config = Config::load(&dir.path().join("learned.toml")).unwrap();
    let out = dir.path().join("out");
    let err = run(&config, &options(&out, &robot, 3.0)).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("corridor_ann.json"), "{text}");
    let log = robot.log();
    assert!(!enabled(&log), "ENABLE 1 was sent: {log:?}");
}

/// Black frames of the calibration's size; after `fail_after` grabs every grab fails (or,
/// with `panic`, panics). The time of the last failure is kept.
struct FailingCamera {
    grabs: u32,
    fail_after: u32,
    panic: bool,
    last_failure: Arc<Mutex<Option<Instant>>>,
}

impl FrameSource for FailingCamera {
    fn describe(&self) -> String {
        "failing-test-camera".into()
    }
    fn size_px(&self) -> (usize, usize) {
        (640, 480)
    }
    fn grab(&mut self, frame: &mut Frame, now_s: f64) -> Result<Grab, CameraError> {
        std::thread::sleep(Duration::from_millis(66));
        self.grabs += 1;
        if self.grabs > self.fail_after {
            *self.last_failure.lock().unwrap() = Some(Instant::now());
            if self.panic {
                panic!("injected camera panic");
            }
            return Err(CameraError::Device {
                device: "failing-test-camera".into(),
                reason: "injected: the camera was unplugged".into(),
            });
        }
        frame.rgb.fill(40);
        frame.stamp_s = now_s;
        Ok(Grab::Frame)
    }
}

fn run_with_failing_camera(panic: bool) -> (anyhow::Error, Vec<(Instant, Arcos)>, Instant) {
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let last_failure = Arc::new(Mutex::new(None));
    let hooks = RunHooks {
        camera: Some(Box::new(FailingCamera {
            grabs: 0,
            fail_after: 15,
            panic,
            last_failure: last_failure.clone(),
        })),
        ..RunHooks::default()
    };
    let err = run_with(
        &config("learned.toml"),
        &options(out.path(), &robot, 20.0),
        hooks,
    )
    .unwrap_err();
    let log = robot.log();
    let fault = last_failure.lock().unwrap().expect("the camera failed");
    (err, log, fault)
}

#[test]
fn a_camera_that_fails_mid_run_stops_the_robot_and_names_the_camera() {
    let _timing = crate::timing();
    let (err, log, fault) = run_with_failing_camera(false);
    let text = format!("{err:#}");
    assert!(
        text.contains("failing-test-camera") && text.contains("unplugged"),
        "{text}"
    );
    assert!(enabled(&log), "the motors were enabled before the fault");
    assert_stopped_after(&log, fault);
}

#[test]
fn a_panicking_grabber_thread_stops_the_robot_and_names_the_panic() {
    let _timing = crate::timing();
    let (err, log, fault) = run_with_failing_camera(true);
    let text = format!("{err:#}");
    assert!(text.contains("injected camera panic"), "{text}");
    assert_stopped_after(&log, fault);
}

/// Drives straight, then panics at `panic_at_s`.
struct PanickingPolicy {
    panic_at_s: f64,
    when: Arc<Mutex<Option<Instant>>>,
}

impl Policy for PanickingPolicy {
    fn command(&mut self, input: &PolicyInput) -> Command {
        if input.t_s >= self.panic_at_s {
            *self.when.lock().unwrap() = Some(Instant::now());
            panic!("injected control panic");
        }
        Command {
            v_m_s: 0.2,
            w_rad_s: 0.0,
        }
    }
}

#[test]
fn a_panicking_control_thread_stops_the_robot_and_names_the_panic() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let when = Arc::new(Mutex::new(None));
    let hooks = RunHooks {
        policy: Some(Box::new(PanickingPolicy {
            panic_at_s: 1.5,
            when: when.clone(),
        })),
        ..RunHooks::default()
    };
    let err = run_with(
        &config("wander.toml"),
        &options(out.path(), &robot, 20.0),
        hooks,
    )
    .unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains("control") && text.contains("injected control panic"),
        "{text}"
    );
    let log = robot.log();
    assert!(
        log.iter().any(|(_, c)| *c == Arcos::Vel(200)),
        "it drove before the panic"
    );
    assert_stopped_after(&log, when.lock().unwrap().expect("it panicked"));
}

/// A disk that is full after `capacity` bytes.
struct FullDisk {
    bytes: Cursor<Vec<u8>>,
    capacity: u64,
    failures: Arc<Mutex<u64>>,
}

impl Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.bytes.position() + buf.len() as u64 > self.capacity {
            *self.failures.lock().unwrap() += 1;
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "injected: no space left on device",
            ));
        }
        self.bytes.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for FullDisk {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.bytes.seek(pos)
    }
}

#[test]
fn a_disk_that_fills_mid_run_is_reported_and_the_robot_drives_on() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let failures = Arc::new(Mutex::new(0));
    let hooks = RunHooks {
        recording_sink: Some(Box::new(FullDisk {
            bytes: Cursor::new(Vec::new()),
            capacity: 24 * 1024,
            failures: failures.clone(),
        })),
        ..RunHooks::default()
    };
    let s = run_with(
        &config("wander.toml"),
        &options(out.path(), &robot, 5.0),
        hooks,
    )
    .expect("a recording failure does not end the run");
    assert!(*failures.lock().unwrap() >= 1, "the disk filled");
    assert_eq!(s.recording_failures, 1, "{s:?}");
    let why = s.recording_error.as_deref().unwrap_or_default();
    assert!(why.contains("no space left"), "{why}");
    assert!(s.messages_not_recorded > 10, "{}", s.messages_not_recorded);
    // The wander cruises at 0.3 m/s: 5 s drive well over a metre, most of it after the disk
    // filled (24 kB hold well under two seconds of state and commands).
    assert!(s.distance_m > 0.8, "drove {} m", s.distance_m);
    assert_eq!(s.stop_reason, "deadline");
    assert!(s.motors_disabled_on_exit);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(json["recording_failures"], 1);
    let log = robot.log();
    let last_enable = log
        .iter()
        .rposition(|(_, c)| *c == Arcos::Enable(false))
        .expect("ENABLE 0 at the end");
    assert!(
        log[..last_enable].iter().any(|(_, c)| *c == Arcos::Vel(0)),
        "VEL 0 before ENABLE 0"
    );
}

#[test]
fn sigterm_stops_the_robot_within_200_ms_and_the_binary_reports_it() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let mut child = Process::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["run", "--quiet", "--duration-s", "60", "--robot"])
        .arg(robot.endpoint())
        .arg("--out")
        .arg(out.path())
        .spawn()
        .unwrap();
    // Until the robot drives.
    let deadline = Instant::now() + Duration::from_secs(20);
    while !robot
        .handle
        .command_log()
        .iter()
        .any(|c| matches!(c, Arcos::Vel(v) if *v > 0))
    {
        assert!(Instant::now() < deadline, "the robot never drove");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    let sent = Instant::now();
    let kill = Process::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "a signal is a clean stop: {status:?}");
    assert_stopped_after(&robot.log(), sent);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(json["stop_reason"], "signal SIGTERM");
    assert_eq!(json["motors_disabled_on_exit"], true);
}

#[test]
fn the_binary_exits_non_zero_naming_the_cause_without_enabling_the_motors() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    std::fs::create_dir(out.path().join("run.mcap")).unwrap();
    let output = Process::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["run", "--quiet", "--duration-s", "5", "--robot"])
        .arg(robot.endpoint())
        .arg("--out")
        .arg(out.path())
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("error:") && stderr.contains("run.mcap"),
        "{stderr}"
    );
    assert!(!enabled(&robot.log()), "the motors were never enabled");
}

/// A robot that answers the handshake and then sends nothing: the run fails, naming it,
/// instead of ending "clean" with an infinite clearance.
#[test]
fn a_robot_that_syncs_and_goes_silent_is_a_fault() {
    let _timing = crate::timing();
    let (port, robot) = scripted_robot(Duration::ZERO);
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        robot: Some(format!("tcp:127.0.0.1:{port}")),
        world: None,
        ..crate::fixtures::run_options(out.path(), 20.0)
    };
    let t0 = Instant::now();
    let err = run(&config("wander.toml"), &opts).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("no SIP"), "{text}");
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "found within seconds"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert!(
        json["stop_reason"].as_str().unwrap().contains("no SIP"),
        "{json}"
    );
    robot.join().unwrap();
}

/// A link that drops mid-run is counted in the report, and the run goes on after it.
#[test]
fn a_lost_link_is_counted_in_the_report() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let handle = robot.handle.clone();
    let cutter = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500));
        handle.cut_link();
        std::thread::sleep(Duration::from_millis(1500));
        handle.restore_link();
    });
    let s = run(&config("wander.toml"), &options(out.path(), &robot, 7.0)).unwrap();
    cutter.join().unwrap();
    assert!(s.link_losses >= 1, "{s:?}");
    assert!(s.reconnects >= 1, "{s:?}");
    assert!(s.motors_disabled_on_exit);
}

#[test]
fn a_joystick_that_is_not_an_input_device_is_refused_before_the_robot_moves() {
    let _timing = crate::timing();
    let robot = TcpRobot::start();
    let out = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        teleop: Some("joystick:/dev/null".into()),
        live: None,
        ..options(out.path(), &robot, 3.0)
    };
    let err = format!("{:#}", run(&config("wander.toml"), &opts).unwrap_err());
    assert!(
        err.contains("/dev/null") && err.contains("not an input event device"),
        "{err}"
    );
    assert!(!enabled(&robot.log()), "the motors were never enabled");
}

/// SIGTERM while a run is still starting (here: a robot slow to answer the handshake) ends
/// it cleanly before the motors are ever enabled.
#[test]
fn sigterm_while_starting_ends_the_run_before_the_motors_are_enabled() {
    let _timing = crate::timing();
    let (port, robot) = scripted_robot(Duration::from_millis(1500));
    let out = tempfile::tempdir().unwrap();
    let mut child = Process::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["run", "--quiet", "--duration-s", "30", "--robot"])
        .arg(format!("tcp:127.0.0.1:{port}"))
        .arg("--out")
        .arg(out.path())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let kill = Process::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let t0 = Instant::now();
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(
        status.success(),
        "a signal is a clean stop: {status:?} {err}"
    );
    assert!(err.contains("stopped by SIGTERM while starting"), "{err}");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "stopped within the handshake"
    );
    let ids = robot.join().unwrap();
    // ENABLE 1 is packet 4 with the integer argument 1 (0x3B, then 1 as u16 LE): never sent.
    assert!(
        !ids.contains(&(4, vec![0x3B, 1, 0])),
        "the motors were enabled: {ids:?}"
    );
    // The last packet is CLOSE (2, after OPEN; SYNC2 shares the number but comes first).
    let open = ids
        .iter()
        .position(|(id, _)| *id == 1 && ids.len() > 3)
        .unwrap_or(0);
    assert_eq!(ids.last().map(|(id, _)| *id), Some(2), "closed: {ids:?}");
    assert!(ids.len() > open + 1, "something after OPEN: {ids:?}");
}

/// Every packet a scripted robot was sent: (id, args).
type PacketLog = Vec<(u8, Vec<u8>)>;

/// A robot on a loopback port that answers the handshake (SYNC0/1/2) only once `answer_after`
/// has passed and never sends a SIP; it returns every packet it was sent.
fn scripted_robot(answer_after: Duration) -> (u16, JoinHandle<PacketLog>) {
    use omnipilot::robot::packet::{Packet, PacketReader};
    use std::io::Read;
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let robot = std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let identity = omnipilot::robot::sync::RobotIdentity::new("mute", "Pioneer", "p3dx-sh");
        let (mut reader, mut buf) = (PacketReader::new(), [0u8; 256]);
        let (t0, mut seen) = (Instant::now(), Vec::new());
        while t0.elapsed() < Duration::from_secs(10) {
            let n = match stream.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(_) => continue,
            };
            let mut replies = Vec::new();
            reader.feed(&buf[..n], |p| {
                seen.push((p.id(), p.args().to_vec()));
                if t0.elapsed() >= answer_after {
                    match p.id() {
                        0 | 1 => replies.push(Packet::empty(p.id()).to_frame()),
                        2 => replies.push(identity.to_packet().unwrap().to_frame()),
                        _ => {}
                    }
                }
            });
            for r in replies {
                let _ = stream.write_all(&r);
            }
        }
        seen
    });
    (port, robot)
}
