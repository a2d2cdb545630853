//! `omnipilot run`: drive the robot (a real one, MobileSim/AMRISim, or the in-process
//! simulator spoken to over a pseudo-terminal pair) with a behavior set or a teacher's
//! teleop input, show a live status line, and leave a report behind: `trajectory.svg`,
//! `summary.json` and the MCAP recording `run.mcap` (Foxglove opens it).
//!
//! Fail-safe by construction, in three phases:
//! 1. **Build** everything that can fail — the camera and its pipeline, the teleop input,
//!    the controller and its models, the in-process simulator, the live view's listener —
//!    before the robot is contacted; then connect (the handshake leaves the motors
//!    disabled) and create the recording (which feeds the live view).
//! 2. **Drive**: the robot thread enables the motors when it starts. From then on nothing
//!    returns early: the main thread supervises every thread (a panic or an early end is a
//!    fault), records, and shows the status. A recording failure (disk full, file removed)
//!    is counted and reported, never a reason to stop braking.
//! 3. **Stop** on the deadline, a signal (SIGINT/SIGTERM) or a fault: the stop flag ends
//!    every loop, and the robot thread's guard sends VEL 0 / RVEL 0, ENABLE 0 and CLOSE
//!    before the process ends. Should the main thread itself unwind, dropping the
//!    [`RobotThread`] does the same. A fault is returned as an error naming it, after the
//!    report was written.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use crate::act::Verdict;
use crate::camera::spec::CameraSpec;
use crate::camera::FrameSource;
use crate::clock::{Clock, MonotonicClock};
use crate::config::{Config, Connection};
use crate::decide::Policy;
use crate::geom::Vec2;
use crate::motion::Command;
use crate::robot::driver::{DriverOptions, RobotDriver};
use crate::robot::state::RobotState;
use crate::robot::transport::RobotEndpoint;
use crate::sim::world::World;
use crate::slot::latest_slot;
use crate::teleop::TeleopInput;

use super::control::{control_loop, ControlIo};
use super::recorder::{calibration_attachments, RecordSink, Recorder};
use super::report::{write_report, CameraReport, RunSummary};
use super::robot_io::{ControlCommand, MotorGuard, RobotIo, RobotThread};
use super::sources::{start_camera, start_sim};
use super::supervise::{Recording, Workers};
use super::tick::{ControlTick, TickParams};

/// A robot that sends no SIP this long after the handshake is a fault (s): ARCOS sends one
/// every 100 ms.
pub const NO_SIP_FAULT_S: f64 = 3.0;

/// A run stopped by SIGINT or SIGTERM while it was starting, before the motors were
/// enabled: nothing moved, and the command line treats it as the clean stop it is.
#[derive(Debug, thiserror::Error)]
#[error("stopped by {signal} while starting; the motors were never enabled")]
pub struct Interrupted {
    pub signal: &'static str,
}

/// Options of one run, from the command line.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out_dir: PathBuf,
    /// Stop after this long (s); `None` runs until Ctrl-C.
    pub duration_s: Option<f64>,
    /// Overrides `robot.connection` (e.g. `tcp:127.0.0.1:8101`).
    pub robot: Option<String>,
    /// Overrides `sim.world`; with a real robot or MobileSim it is only drawn in the plot.
    pub world: Option<PathBuf>,
    pub status_line: bool,
    /// Write `run.mcap` (robot state, commands, truth) into `out_dir`.
    pub record: bool,
    /// Overrides `camera.source` (text form of [`CameraSpec`]; paths relative to the
    /// working directory).
    pub camera: Option<String>,
    /// Teleoperation instead of the behavior set (text form of a joystick's
    /// [`TeleopSpec`](crate::teleop::joystick::TeleopSpec) or a steering-wheel station's
    /// [`RemoteSpec`](crate::teleop::remote::RemoteSpec)): the teacher drives, every
    /// command still passes the safety layer, and the run records what a demonstration
    /// needs (features, commands, state).
    pub teleop: Option<String>,
    /// Serve the live view (Foxglove WebSocket) while the robot drives.
    pub live: Option<LiveSpec>,
}

/// The live view a run serves (`--live`): the channels of `run.mcap` over the Foxglove
/// WebSocket protocol (`runtime::live`, cargo feature `live`).
#[derive(Debug, Clone)]
pub struct LiveSpec {
    pub addr: std::net::SocketAddr,
    /// Whether `addr` may be other than loopback (`--live-allow-remote`).
    pub allow_remote: bool,
    /// The file holding the token; without it the token comes from `OMNIPILOT_LIVE_TOKEN`,
    /// else one is made up and printed.
    pub token_file: Option<PathBuf>,
}

impl LiveSpec {
    /// `ADDR:PORT`, or `PORT` alone for loopback (127.0.0.1).
    pub fn parse_addr(text: &str) -> anyhow::Result<std::net::SocketAddr> {
        if let Ok(port) = text.parse::<u16>() {
            return Ok(std::net::SocketAddr::from(([127, 0, 0, 1], port)));
        }
        text.parse().map_err(|_| {
            anyhow::anyhow!("--live {text:?}: expected ADDR:PORT (e.g. 127.0.0.1:8765) or a port")
        })
    }
}

/// What a library user (or a test) puts in place of what the options would open.
#[derive(Default)]
pub struct RunHooks {
    /// The camera, instead of opening `--camera` / `camera.source`.
    pub camera: Option<Box<dyn FrameSource>>,
    /// Where `run.mcap`'s bytes go, instead of the file.
    pub recording_sink: Option<Box<dyn RecordSink>>,
    /// What decides, instead of the behavior set (or the teleop input); its commands pass
    /// the safety layer like any other.
    pub policy: Option<Box<dyn Policy + Send>>,
    /// Told the live view's address once it listens (a test asks for port 0).
    pub live_address: Option<std::sync::mpsc::Sender<std::net::SocketAddr>>,
    /// The joystick's events and axis ranges, instead of opening the device that
    /// `--teleop joystick:` names (a test's scripted stick).
    pub joystick: Option<Box<dyn crate::teleop::input::InputDevice>>,
}

/// Runs with what the options name. See the module docs for the phases.
pub fn run(config: &Config, opts: &RunOptions) -> anyhow::Result<RunSummary> {
    run_with(config, opts, RunHooks::default())
}

/// [`run`] with a camera or a recording sink supplied by the caller.
pub fn run_with(config: &Config, opts: &RunOptions, hooks: RunHooks) -> anyhow::Result<RunSummary> {
    // ---- 1. Build, before the robot is contacted ----
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    anyhow::ensure!(
        opts.live.is_none() || opts.record,
        "--live publishes what run.mcap records: it needs the recording (drop --no-record)"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let signals = crate::signals::StopSignals::install(&stop)?;
    let panics = crate::threads::watch_panics(&stop);
    // The checks `check-config` makes, resolving the connection, world and camera.
    let preflight = super::preflight::check(
        config,
        &super::preflight::Overrides {
            robot: opts.robot.as_deref(),
            world: opts.world.as_deref(),
            camera: opts.camera.as_deref(),
            teleop: opts.teleop.is_some() || hooks.policy.is_some(),
        },
    )?;
    let (connection, world_path) = (preflight.connection.clone(), preflight.world.clone());
    let camera_spec = match &hooks.camera {
        Some(_) => None,
        None => Some(preflight.camera.clone()),
    };
    let with_camera = hooks.camera.is_some() || camera_spec.as_ref().is_some_and(|s| !s.is_none());
    let teleop_input = opts
        .teleop
        .as_deref()
        .map(|text| TeleopInput::open(text, hooks.joystick))
        .transpose()?;
    let controller: Option<Box<dyn Policy + Send>> = match (hooks.policy, &teleop_input) {
        (Some(p), _) => Some(p),
        (None, None) => Some(Box::new(config.controller()?)),
        (None, Some(_)) => None,
    };
    // Listening before the robot is contacted: an address in use or a bad token is found
    // while nothing moves.
    let live = opts.live.as_ref().map(start_live).transpose()?;
    if let (Some(tx), Some(server)) = (&hooks.live_address, &live) {
        let _ = tx.send(server.local_addr());
    }
    let sim = match &connection {
        Connection::Sim => Some(start_sim(config, &world_path)?),
        Connection::Endpoint(_) => None,
    };
    let endpoint_text = match (&sim, &connection) {
        (Some(s), _) => format!("serial:{}", s.emulator.slave_path),
        (None, Connection::Endpoint(e)) => e.clone(),
        (None, Connection::Sim) => unreachable!("the in-process simulator was started"),
    };
    let endpoint = match preflight.endpoint {
        Some(e) => e,
        None => RobotEndpoint::parse(&endpoint_text)
            .with_context(|| format!("the in-process simulator's pty {endpoint_text:?}"))?,
    };

    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let (state_w, state_r) = latest_slot(RobotState::default());
    let (cmd_w, cmd_r) = latest_slot(ControlCommand::STOP);
    let (verdict_w, mut verdict_r) = latest_slot((Command::STOP, Verdict::StaleState));
    let (report_state_w, mut report_state_r) = latest_slot(RobotState::default());
    let mut state_writers = vec![state_w, report_state_w];
    let odometry = if matches!(camera_spec, Some(CameraSpec::SimWorld(_))) {
        let (w, r) = latest_slot(RobotState::default());
        state_writers.push(w);
        Some(r)
    } else {
        None
    };
    let (mut camera, camera_inputs, pipeline) = if with_camera {
        let spec = camera_spec.clone().unwrap_or(CameraSpec::None);
        let (c, inputs, pipeline) = start_camera(
            &spec,
            hooks.camera,
            config,
            sim.as_ref(),
            odometry,
            &clock,
            opts.record,
        )?;
        tracing::info!(camera = %c.source, "camera started");
        (Some(c), Some(inputs), Some(pipeline))
    } else {
        (None, None, None)
    };
    // The scenario classifier, checked before the motors can move.
    let scenario =
        crate::runtime::tick::scenario_stage(config).context("loading the scenario classifier")?;

    // Connect: the handshake leaves the motors disabled; from here the guard closes the
    // link on any early return.
    let mut driver_opts = DriverOptions {
        link_timeout: Duration::from_secs_f64(config.robot.link_timeout_s),
        ..DriverOptions::default()
    };
    driver_opts.link.host_baud = config.robot.host_baud;
    driver_opts.link.enable_motors = false;
    // A signal while building (models, camera, simulator) ends the run here, before the
    // robot is contacted.
    if let Some(signal) = signals.received() {
        return Err(Interrupted { signal }.into());
    }
    let connected = RobotDriver::connect(endpoint, driver_opts);
    if let Some(signal) = signals.received() {
        // The guard of a connected driver closes the link as it drops.
        drop(connected.map(MotorGuard::new));
        return Err(Interrupted { signal }.into());
    }
    let driver =
        connected.with_context(|| format!("connecting to the robot at {endpoint_text}"))?;
    let guard = MotorGuard::new(driver);
    let identity = {
        let i = guard.identity();
        [i.name.clone(), i.class.clone(), i.subclass.clone()]
    };
    tracing::info!(robot = %endpoint_text, ?identity, "connected");
    // No more than the robot says it was set up to give (its CONFIG reply), and the safety
    // layer brakes with what is then configured.
    let limits = match guard.config_packet() {
        Some(packet) => config.limits.clamped_to_robot(packet),
        None => config.limits,
    };
    if limits != config.limits {
        tracing::warn!(?limits, "the robot's own limits lower the behavior set's");
    }
    let tick_params = TickParams {
        safety: Some(config.safety.with_limits(&limits)),
        ..TickParams::from_config(config)
    };

    let recording_path = opts.out_dir.join("run.mcap");
    let recorder = if opts.record {
        let metadata = [
            ("robot", endpoint_text.clone()),
            ("robot_name", identity[0].clone()),
            ("robot_class", identity[1].clone()),
            ("robot_subclass", identity[2].clone()),
            ("behavior_set", config.name.clone()),
            ("world", world_path.display().to_string()),
            (
                "camera",
                camera
                    .as_ref()
                    .map_or_else(|| "none".to_string(), |c| c.source.clone()),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let mut rec = match hooks.recording_sink {
            Some(sink) => Recorder::with_sink(sink, &config.source, &config.text, &metadata)
                .with_context(|| format!("starting the recording {}", recording_path.display()))?,
            None => Recorder::create(&recording_path, &config.source, &config.text, &metadata)?,
        };
        if camera.is_some() {
            rec.add_camera(&calibration_attachments(&config.camera.calib)?)?;
        }
        if let Some(server) = &live {
            rec.set_tee(Box::new(server.tee()));
        }
        Some(rec)
    } else {
        None
    };

    if let Some(signal) = signals.received() {
        return Err(Interrupted { signal }.into());
    }
    // ---- 2. Drive: the robot thread enables the motors; nothing below returns early ----
    let robot = RobotThread::spawn(
        guard,
        clock.clone(),
        limits,
        config.safety.with_limits(&limits),
        RobotIo {
            commands: cmd_r,
            states: state_writers,
            verdicts: verdict_w,
        },
        stop.clone(),
    )
    .context("starting the robot thread")?;
    // From here an early `?` drops `robot`, which stops and disables the motors.
    let (policy, view_feed, teleop_threads, teleop_report): (Box<dyn Policy + Send>, _, _, _) =
        match (teleop_input, controller) {
            (Some(input), None) => {
                let t = input
                    .start(&clock, &stop)
                    .context("starting the teleop input")?;
                (Box::new(t.policy), t.view, t.threads, Some(t.report))
            }
            (None, Some(c)) => (c, None, Vec::new(), None),
            (Some(_), Some(c)) => (c, None, Vec::new(), None),
            (None, None) => unreachable!("a run without teleop has a controller"),
        };
    let control_thread = {
        let tick = ControlTick::new(tick_params, pipeline, policy).with_scenario(scenario);
        let (frames, tap) = match camera_inputs {
            Some((f, t)) => (Some(f), t),
            None => (None, None),
        };
        let io = ControlIo {
            states: state_r,
            frames,
            tap,
            commands: cmd_w,
        };
        let (clock, stop, period_s) = (clock.clone(), stop.clone(), config.control_period_s());
        crate::threads::spawn_named("control", move || {
            control_loop(tick, clock, period_s, io, stop)
        })
        .context("starting the control thread")?
    };

    let mut workers = Workers {
        control: Some(control_thread),
        control_stats: None,
        robot: Some(robot),
        robot_stats: None,
        teleop: teleop_threads,
    };
    let mut recording = Recording::new(recorder);
    let t_start = clock.now_s();
    let mut path: Vec<Vec2> = Vec::new();
    let mut min_clearance_m = f64::INFINITY;
    let mut last_status_s = f64::NEG_INFINITY;
    let tty = std::io::stderr().is_terminal();
    let (mut recorded_state_seq, mut recorded_verdict_seq) = (0, 0);
    let mut fault: Option<String> = None;
    let mut stop_reason = "deadline".to_string();
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let now = clock.now_s() - t_start;
        if let Some(sig) = signals.received() {
            stop_reason = format!("signal {sig}");
            break;
        }
        if opts.duration_s.is_some_and(|d| now >= d) {
            break;
        }
        if let Some(f) = panics
            .first()
            .or_else(|| workers.find_fault(camera.as_mut(), sim.as_ref()))
        {
            fault = Some(f);
            break;
        }
        if stop.load(Ordering::Relaxed) {
            stop_reason = "stop requested".into();
            break;
        }
        let state = report_state_r.latest();
        if state.seq == 0 && now > NO_SIP_FAULT_S {
            fault = Some(format!(
                "the robot sent no SIP in the {NO_SIP_FAULT_S} s after the handshake (a link \
                 that only carries commands, or not an ARCOS robot)"
            ));
            break;
        }
        let pose = match &sim {
            Some(s) => {
                let (pose, clearance_m) = s.truth();
                min_clearance_m = min_clearance_m.min(clearance_m);
                pose
            }
            None => state.value.odom_from_robot,
        };
        path.push(pose.position());
        let _write = tracing::trace_span!("write").entered();
        if state.seq != recorded_state_seq {
            recorded_state_seq = state.seq;
            let t = state.stamp_s - t_start;
            recording.write("the robot state", |r| r.record_state(&state.value, t));
            if sim.is_some() {
                recording.write("the true pose", |r| r.record_truth(&pose, t));
            }
        }
        let verdict = verdict_r.latest();
        if let Some(feed) = view_feed.as_deref() {
            let (safe, v) = verdict.value;
            feed.set_telemetry(crate::teleop::remote::Telemetry {
                t_s: now,
                sonar_m: (0..crate::robot::params::SONAR_COUNT)
                    .map(|i| {
                        state
                            .value
                            .sonar_range_m(i, now, config.safety.max_sonar_age_s)
                    })
                    .collect(),
                safe,
                verdict: v.name(),
            });
        }
        if verdict.seq != recorded_verdict_seq {
            recorded_verdict_seq = verdict.seq;
            let (cmd, v) = verdict.value;
            let t = verdict.stamp_s - t_start;
            recording.write("the command", |r| r.record_command(cmd, v, t));
        }
        if let Some(c) = camera.as_mut() {
            let sonar_m: [Option<f64>; crate::robot::params::SONAR_COUNT] =
                std::array::from_fn(|i| {
                    state
                        .value
                        .sonar_range_m(i, now, config.safety.max_sonar_age_s)
                });
            let view = view_feed.as_deref().map(|f| (f, &sonar_m[..]));
            let q = config.camera.jpeg_quality;
            recording.write("the camera", |r| c.record(r, t_start, q, view));
        }
        recording.write("a flush", |r| r.maybe_flush(now));
        drop(_write);
        if opts.status_line && now - last_status_s >= if tty { 0.25 } else { 5.0 } {
            last_status_s = now;
            status_line(
                now,
                &verdict_r.latest().value,
                &state.value,
                &recording,
                tty,
            );
        }
    }
    if tty && opts.status_line {
        eprintln!();
    }

    // ---- 3. Stop ----
    stop.store(true, Ordering::Relaxed);
    if let Some(f) = &fault {
        tracing::error!("stopping the robot: {f}");
    }
    let (control, robot_io) = workers.join(&mut fault);
    // A polling teleop server ends within 50 ms of the stop, leaving its counters.
    let waited = std::time::Instant::now();
    while workers.teleop.iter().any(|t| !t.is_finished())
        && waited.elapsed() < Duration::from_millis(300)
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    if let Some(p) = panics.first() {
        fault.get_or_insert(p);
    }
    if let Some(f) = &fault {
        stop_reason = format!("fault: {f}");
    }
    let duration_s = clock.now_s() - t_start;
    let camera_report = camera.as_mut().map(|c| {
        // What the control thread perceived before it stopped goes into the file too.
        let q = config.camera.jpeg_quality;
        recording.write("the camera", |r| c.record(r, t_start, q, None));
        CameraReport {
            source: c.source.clone(),
            grabber: c.stop_grabber(),
            frames_perceived: control.tick.frames_perceived,
            frames_skipped: control.frames_skipped,
            perception_errors: control.tick.perception_errors,
            images_recorded: c.images_recorded,
            features_recorded: c.features_recorded,
        }
    });
    recording.finish();
    let live = live.map(|server| server.stop());
    let (collisions, clearance_source, world) = match &sim {
        Some(s) => (s.collisions(), "sim_truth", Some(s.world.clone())),
        None => {
            min_clearance_m = robot_io.min_sonar_range_m;
            let w = opts
                .world
                .as_ref()
                .and_then(|p| World::load(p).ok())
                .map(Arc::new);
            (robot_io.stall_events, "sonar", w)
        }
    };
    // The simulated robot ends with the run.
    drop(sim);
    let distance_m = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let summary = RunSummary {
        config: config.source.clone(),
        behavior: match &opts.teleop {
            Some(_) => format!("teleop (limits and safety of {})", config.name),
            None => config.name.clone(),
        },
        robot: endpoint_text.clone(),
        robot_identity: identity,
        world: world.as_ref().map(|w| w.name().to_string()),
        stop_reason,
        duration_s,
        distance_m,
        min_clearance_m,
        clearance_source,
        collisions,
        packets_dropped: robot_io.packets_dropped,
        packets_ok: robot_io.packets_ok,
        max_command_gap_ms: robot_io.max_command_gap_ms,
        reconnects: robot_io.reconnects,
        link_losses: robot_io.link_losses,
        motors_disabled_on_exit: robot_io.motors_disabled_on_exit,
        safety: robot_io.safety.clone(),
        recording: opts.record.then(|| recording_path.display().to_string()),
        recorded_messages: recording.messages,
        recording_failures: recording.failures,
        recording_error: recording.first_error.clone(),
        messages_not_recorded: recording.not_recorded,
        robot_io,
        control,
        camera: camera_report,
        teleop: teleop_report.map(|r| *r.lock().unwrap_or_else(|e| e.into_inner())),
        live,
    };
    write_report(&summary, world.as_deref(), &path, &opts.out_dir)?;
    if let Some(f) = fault {
        anyhow::bail!(
            "{f}; the robot was stopped and its motors disabled{}",
            if summary.motors_disabled_on_exit {
                ""
            } else {
                " by the robot's own watchdog (the link did not take the stop)"
            }
        );
    }
    Ok(summary)
}

/// Starts the live view of `spec`, with the token from its file, else `OMNIPILOT_LIVE_TOKEN`,
/// else a random one; says where to connect.
#[cfg(feature = "live")]
fn start_live(spec: &LiveSpec) -> anyhow::Result<super::live::LiveServer> {
    use super::live::{LiveOptions, LiveServer, TOKEN_ENV};
    let (token, source) =
        crate::secret::resolve(spec.token_file.as_deref(), false, Some(TOKEN_ENV))?;
    let shown = source.shown(&token);
    let server = LiveServer::start(&LiveOptions {
        addr: spec.addr,
        allow_remote: spec.allow_remote,
        token,
        queue_messages: super::live::QUEUE_MESSAGES,
    })?;
    eprintln!(
        "live view: in Foxglove, Open connection → Foxglove WebSocket → ws://{}/?token={shown}",
        server.local_addr()
    );
    Ok(server)
}

/// Without the `live` feature there is no live view to start.
#[cfg(not(feature = "live"))]
fn start_live(_: &LiveSpec) -> anyhow::Result<NoLiveView> {
    anyhow::bail!("this omnipilot was built without the live view: build with --features live")
}

/// Stands in for the live server in a build without it (never constructed).
#[cfg(not(feature = "live"))]
enum NoLiveView {}

#[cfg(not(feature = "live"))]
struct NoTee;

#[cfg(not(feature = "live"))]
impl super::recorder::MessageTee for NoTee {
    fn channel(&mut self, _: &super::recorder::ChannelInfo) {}
    fn message(&mut self, _: u16, _: u64, _: &[u8]) {}
}

#[cfg(not(feature = "live"))]
impl NoLiveView {
    fn local_addr(&self) -> std::net::SocketAddr {
        match *self {}
    }
    fn tee(&self) -> NoTee {
        match *self {}
    }
    fn stop(self) -> super::report::LiveStats {
        match self {}
    }
}

fn status_line(
    now: f64,
    sent: &(Command, Verdict),
    state: &RobotState,
    rec: &Recording,
    tty: bool,
) {
    let (cmd, verdict) = sent;
    let front = [2usize, 3, 4, 5]
        .iter()
        .map(|&i| state.sonar[i].range_m)
        .fold(f64::INFINITY, f64::min);
    let recording = if rec.failed() {
        "  RECORDING FAILED"
    } else {
        ""
    };
    let line = format!(
        "[{now:6.1} s] v {:5.2} m/s  ω {:6.1}°/s  front {:4.2} m  safety {:<16} battery {:4.1} V{recording}",
        cmd.v_m_s,
        cmd.w_rad_s.to_degrees(),
        front,
        verdict.name(),
        state.battery_v
    );
    let mut err = std::io::stderr().lock();
    if tty {
        let _ = write!(err, "\r{line}\x1b[K");
    } else {
        let _ = writeln!(err, "{line}");
    }
    let _ = err.flush();
}
