//! `omnipilot run`: connect to the robot (or start the in-process simulator and speak ARCOS
//! to it over a pseudo-terminal pair), start the robot and control threads, show a live
//! status line, stop on the deadline, Ctrl-C or SIGTERM, and leave a report behind:
//! `trajectory.svg`, `summary.json` and the MCAP recording `run.mcap` (Foxglove opens it)
//! in the output folder.
//!
//! With a camera (`--camera` or `camera.source`, see [`crate::camera::spec`]) a grabber
//! thread feeds the control thread, which perceives each new frame before the step; the
//! main thread records frames, floor masks and features. `sim` renders the in-process
//! simulator's world at its true pose; `sim:WORLD` renders WORLD at the world's start pose
//! (`sim.start`) composed with the odometry travelled since the first SIP the camera saw,
//! for MobileSim/AMRISim, whose map the omnipilot world must match.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use serde::Serialize;

use crate::act::Verdict;
use crate::camera::grabber::{Grabber, GrabberStats};
use crate::camera::replay::{ImageRecording, ReplayCamera, ReplayPacing};
use crate::camera::sim::{Pacing, PoseProvider, SimCamera, SimCameraOptions};
use crate::camera::spec::CameraSpec;
use crate::camera::FrameSource;
use crate::config::{Config, Connection};
use crate::decide::{Command, Controller};
use crate::geom::{Pose2, Vec2};
use crate::omni::{LutParams, OmniLut, OmniRig};
use crate::perception::features::{FeatureParams, FeatureVector};
use crate::perception::pipeline::Pipeline;
use crate::perception::segment::SegmentParams;
use crate::plot::TrajectoryPlot;
use crate::robot::driver::{DriverOptions, RobotDriver};
use crate::robot::state::RobotState;
use crate::robot::transport::RobotEndpoint;
use crate::runtime::clock::{Clock, MonotonicClock};
use crate::runtime::control::{
    control_loop, ControlStats, PerceptionStage, PerceptionTap, TappedFrame,
};
use crate::runtime::recorder::{calibration_attachments, Recorder};
use crate::runtime::robot_io::{robot_loop, MotorGuard, RobotIoStats};
use crate::runtime::slot::{latest_slot, SlotReader};
use crate::sim::emulator::{Emulator, EmulatorOptions, PtyEmulator};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;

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
    /// [`TeleopSpec`](crate::demo::joystick::TeleopSpec) or a steering-wheel station's
    /// [`RemoteSpec`](crate::demo::remote::RemoteSpec)): the teacher drives, every
    /// command still passes the safety layer, and the run records what a demonstration
    /// needs (features, commands, state).
    pub teleop: Option<String>,
}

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

/// The report of a run (`summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub config: String,
    pub behavior: String,
    pub robot: String,
    /// Name, class and subclass from the SYNC2 echo.
    pub robot_identity: [String; 3],
    pub world: Option<String>,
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
    /// The robot was stopped and its motors disabled before the program ended.
    pub motors_disabled_on_exit: bool,
    pub safety: std::collections::BTreeMap<&'static str, u64>,
    /// The MCAP recording of the run, if one was written, and its message count.
    pub recording: Option<String>,
    pub recorded_messages: u64,
    pub robot_io: RobotIoStats,
    pub control: ControlStats,
    /// `None` without a camera.
    pub camera: Option<CameraReport>,
}

/// The in-process simulator behind a pty.
struct InProcessSim {
    world: Arc<World>,
    body: Arc<Mutex<SimRobot>>,
    emulator: PtyEmulator,
}

fn start_sim(config: &Config, world_path: &Path) -> anyhow::Result<(InProcessSim, String)> {
    let world = Arc::new(
        World::load(world_path)
            .with_context(|| format!("loading world {}", world_path.display()))?,
    );
    let start = world
        .start_or_first(config.sim.start.as_deref())
        .map_err(|e| anyhow::anyhow!("sim.start: {e}"))?;
    let params = SimParams {
        limits: super::body_limits(&config.limits),
        ..SimParams::default()
    };
    let body = Arc::new(Mutex::new(SimRobot::new(
        world.clone(),
        start,
        params,
        config.sim.seed,
    )));
    let emulator = Emulator::new(body.clone(), EmulatorOptions::default())
        .spawn_pty()
        .context("starting the simulated robot on a pseudo-terminal")?;
    let slave_path = emulator.slave_path.clone();
    Ok((
        InProcessSim {
            world,
            body,
            emulator,
        },
        slave_path,
    ))
}

/// The camera a run uses: the command line's, the config's, or the automatic choice.
pub fn resolve_camera(
    config: &Config,
    opts: &RunOptions,
    in_process_sim: bool,
) -> anyhow::Result<CameraSpec> {
    Ok(match (&opts.camera, &config.camera.source) {
        (Some(text), _) => CameraSpec::parse(text, Path::new("")).map_err(anyhow::Error::msg)?,
        (None, Some(spec)) => spec.clone(),
        (None, None) if in_process_sim && config.behavior.needs_vision() => CameraSpec::Sim,
        (None, None) => CameraSpec::None,
    })
}

/// A pose provider for `sim:WORLD`: `start` composed with the odometry travelled since the
/// first robot state it reads (the start pose itself until a state arrives).
fn odometry_pose(start: Pose2, mut states: SlotReader<RobotState>) -> PoseProvider {
    let mut odom0: Option<Pose2> = None;
    Box::new(move || {
        let s = states.latest();
        if s.seq == 0 {
            return start;
        }
        let o = s.value.odom_from_robot;
        let o0 = *odom0.get_or_insert(o);
        let p = o0.inverse_transform_point(o.position());
        start.compose(&Pose2::new(p.x, p.y, o.heading_rad - o0.heading_rad))
    })
}

/// Opens the frame source of `spec` (not `None`).
fn open_source(
    spec: &CameraSpec,
    config: &Config,
    rig: &OmniRig,
    sim: Option<&InProcessSim>,
    odometry: Option<SlotReader<RobotState>>,
    clock: &Arc<dyn Clock>,
) -> anyhow::Result<Box<dyn FrameSource>> {
    let (w, h) = (rig.model.width_px(), rig.model.height_px());
    let sim_options = SimCameraOptions {
        pacing: Pacing::Paced {
            fps: config.camera.fps,
            clock: clock.clone(),
        },
        ..SimCameraOptions::default()
    };
    Ok(match spec {
        CameraSpec::None => anyhow::bail!("no camera"),
        CameraSpec::Sim => {
            let s = sim.ok_or_else(|| {
                anyhow::anyhow!(
                    "camera sim renders the in-process simulator; with an external robot use \
                     sim:WORLD (the map the simulator loaded), v4l:DEVICE or replay:FILE.mcap"
                )
            })?;
            let body = s.body.clone();
            let true_pose: PoseProvider = Box::new(move || match body.lock() {
                Ok(b) => b.pose(),
                Err(poisoned) => poisoned.into_inner().pose(),
            });
            Box::new(SimCamera::new(rig, &s.world, true_pose, sim_options)?)
        }
        CameraSpec::SimWorld(path) => {
            let world = World::load(path)
                .with_context(|| format!("loading the camera world {}", path.display()))?;
            let start = world
                .start_or_first(config.sim.start.as_deref())
                .map_err(|e| anyhow::anyhow!("sim.start: {e}"))?;
            let states = odometry.context("the odometry slot of sim:WORLD")?;
            Box::new(SimCamera::new(
                rig,
                &world,
                odometry_pose(start, states),
                sim_options,
            )?)
        }
        CameraSpec::Replay(path) => {
            let recording = ImageRecording::open(path, None, Some((w, h)))?;
            if let Some(why) = &recording.truncated {
                tracing::warn!("{}: read up to a cut ({why})", path.display());
            }
            Box::new(ReplayCamera::new(
                recording,
                ReplayPacing::Recorded {
                    clock: clock.clone(),
                },
            ))
        }
        CameraSpec::V4l(v) => open_v4l(v, config, (w, h))?,
    })
}

#[cfg(feature = "v4l")]
fn open_v4l(
    v: &crate::camera::spec::V4lSpec,
    config: &Config,
    calib_size_px: (usize, usize),
) -> anyhow::Result<Box<dyn FrameSource>> {
    let (width_px, height_px) = v.size_px.unwrap_or(calib_size_px);
    let options = crate::camera::v4l::V4lOptions {
        width_px,
        height_px,
        format: v.format.unwrap_or(config.camera.format),
        fps: v.fps.unwrap_or(config.camera.fps),
    };
    Ok(Box::new(crate::camera::v4l::V4lCamera::open(
        &v.device, options,
    )?))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l(
    v: &crate::camera::spec::V4lSpec,
    _config: &Config,
    _calib_size_px: (usize, usize),
) -> anyhow::Result<Box<dyn FrameSource>> {
    anyhow::bail!(
        "camera v4l:{}: this omnipilot was built without V4L2 support: rebuild with the cargo feature `v4l` (on by default; needs libclang-dev)",
        v.device.display()
    )
}

/// The camera end of a run: the grabber, the stage for the control thread, and the
/// recorder's ends of the tap.
struct CameraRun {
    source: String,
    /// For drawing the sonar into the teleoperation view.
    rig: OmniRig,
    grabber: Grabber,
    images: Option<triple_buffer::Output<TappedFrame>>,
    features: std::sync::mpsc::Receiver<(f64, FeatureVector)>,
    size_px: (usize, usize),
    images_recorded: u64,
    features_recorded: u64,
    last_image_seq: u64,
}

impl CameraRun {
    /// Writes the features and the tapped image that arrived since the last call; a new
    /// image also goes to `view` (the remote teacher's view), with `sonar_m`'s echoes drawn.
    fn record(
        &mut self,
        rec: &mut Recorder,
        t_start: f64,
        jpeg_quality: u8,
        view: Option<(&crate::demo::remote::ViewFeed, &[Option<f64>])>,
    ) -> anyhow::Result<()> {
        while let Ok((stamp_s, features)) = self.features.try_recv() {
            rec.record_features(&features, stamp_s - t_start)?;
            self.features_recorded += 1;
        }
        if let Some(images) = self.images.as_mut() {
            let tapped = images.read();
            if tapped.seq != 0 && tapped.seq != self.last_image_seq {
                self.last_image_seq = tapped.seq;
                let (w, h) = self.size_px;
                let t_s = tapped.stamp_s - t_start;
                rec.record_image(&tapped.rgb, w, h, jpeg_quality, t_s)?;
                rec.record_floor_mask(&tapped.floor_mask, w, h, t_s)?;
                self.images_recorded += 1;
                if let Some((feed, sonar_m)) = view {
                    let mut img = image::RgbImage::from_raw(w as u32, h as u32, tapped.rgb.clone())
                        .context("the tapped frame has width × height × 3 bytes")?;
                    crate::demo::remote::draw_sonar(
                        &mut img,
                        &self.rig,
                        sonar_m,
                        LutParams::default().max_range_m,
                    );
                    let mut jpeg = Vec::new();
                    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, jpeg_quality)
                        .encode_image(&img)
                        .context("encoding the teleoperation view")?;
                    feed.publish(jpeg);
                }
            }
        }
        Ok(())
    }
}

fn start_camera(
    spec: &CameraSpec,
    config: &Config,
    sim: Option<&InProcessSim>,
    odometry: Option<SlotReader<RobotState>>,
    clock: &Arc<dyn Clock>,
    record: bool,
) -> anyhow::Result<(CameraRun, PerceptionStage)> {
    let calib = &config.camera.calib;
    let rig = OmniRig::load(calib)
        .with_context(|| format!("loading the camera calibration {}", calib.display()))?;
    let source = open_source(spec, config, &rig, sim, odometry, clock)
        .with_context(|| format!("opening the camera {spec}"))?;
    let (w, h) = source.size_px();
    let (cw, ch) = (rig.model.width_px(), rig.model.height_px());
    anyhow::ensure!(
        (w, h) == (cw, ch),
        "camera {} delivers {w}×{h} frames but the calibration {} is for {cw}×{ch}",
        source.describe(),
        calib.display()
    );
    let lut = OmniLut::new(&rig, LutParams::default())?;
    let pipeline = Pipeline::new(
        &rig,
        lut,
        SegmentParams::default(),
        &FeatureParams::default(),
    )?;
    let describe = source.describe();
    // 64 feature vectors ≈ 6 s at 10 Hz: the recorder drains them every 50 ms.
    let (features_tx, features_rx) = std::sync::mpsc::sync_channel(64);
    let (images_in, images_out) = if record && config.camera.record_image_hz > 0.0 {
        let (i, o) = triple_buffer::triple_buffer(&TappedFrame::new(w, h));
        (Some(i), Some(o))
    } else {
        (None, None)
    };
    let (grabber, frames) = Grabber::spawn(source, clock.clone(), 50)?;
    let stage = PerceptionStage {
        frames,
        pipeline,
        max_frame_age_s: config.camera.max_frame_age_s,
        max_sonar_age_s: config.safety.max_sonar_age_s,
        max_free_ahead_m: config.camera.max_free_ahead_m,
        tap: record.then(|| PerceptionTap {
            images: images_in,
            image_period_s: if config.camera.record_image_hz > 0.0 {
                1.0 / config.camera.record_image_hz
            } else {
                f64::INFINITY
            },
            features: features_tx,
        }),
        last_image_stamp_s: f64::NEG_INFINITY,
    };
    Ok((
        CameraRun {
            source: describe,
            rig,
            grabber,
            images: images_out,
            features: features_rx,
            size_px: (w, h),
            images_recorded: 0,
            features_recorded: 0,
            last_image_seq: 0,
        },
        stage,
    ))
}

/// Where a teleoperated run's commands come from, opened before the robot is.
enum TeleopInput {
    Joystick(crate::demo::joystick::TeleopSpec, std::fs::File),
    Remote {
        spec: crate::demo::remote::RemoteSpec,
        commands: std::net::TcpListener,
        view: Option<std::net::TcpListener>,
    },
}

/// Parses `--teleop` (`joystick:…` or `remote:…`) and opens the device or the listening
/// socket, so that a wrong path or a taken port fails the run before anything moves.
fn open_teleop(text: &str) -> anyhow::Result<TeleopInput> {
    if text.starts_with("remote:") {
        let spec = crate::demo::remote::RemoteSpec::parse(text).map_err(anyhow::Error::msg)?;
        let commands = std::net::TcpListener::bind(spec.listen)
            .with_context(|| format!("listening for the teleop station on {}", spec.listen))?;
        let view = spec
            .view
            .map(|addr| {
                std::net::TcpListener::bind(addr)
                    .with_context(|| format!("serving the teleop view on {addr}"))
            })
            .transpose()?;
        return Ok(TeleopInput::Remote {
            spec,
            commands,
            view,
        });
    }
    let spec = crate::demo::joystick::TeleopSpec::parse(text)
        .map_err(|e| anyhow::anyhow!("{e} (or remote:ADDR:PORT for a steering-wheel station)"))?;
    let device = std::fs::File::open(&spec.device)
        .with_context(|| format!("opening joystick {}", spec.device.display()))?;
    Ok(TeleopInput::Joystick(spec, device))
}

/// What a started teleoperation hands the run: its command slot and, for a station with
/// a view, the feed the run loop fills.
type TeleopHandles = (
    crate::runtime::slot::SlotReader<Command>,
    Option<Arc<crate::demo::remote::ViewFeed>>,
);

/// Starts the teleoperation thread (joystick reader or station server, and the view
/// server); the slot carries its command. The threads are not joined: a blocking read on
/// an idle device would hold the shutdown, and the process ends with the run.
fn start_teleop(
    input: TeleopInput,
    clock: &Arc<dyn Clock>,
    stop: &Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<TeleopHandles> {
    let (mut w, r) = crate::runtime::slot::latest_slot(Command::STOP);
    let mut feed = None;
    let input = match input {
        TeleopInput::Remote {
            spec,
            commands,
            view: Some(listener),
        } => {
            let f = Arc::new(crate::demo::remote::ViewFeed::default());
            let (f2, stop) = (f.clone(), stop.clone());
            std::thread::Builder::new()
                .name("teleop-view".into())
                .spawn(move || crate::demo::remote::serve_view(listener, f2, stop))?;
            feed = Some(f);
            TeleopInput::Remote {
                spec,
                commands,
                view: None,
            }
        }
        other => other,
    };
    let (clock, stop) = (clock.clone(), stop.clone());
    std::thread::Builder::new()
        .name("teleop".into())
        .spawn(move || match input {
            TeleopInput::Joystick(spec, device) => {
                let stats = crate::demo::joystick::read_loop(device, &spec, &*clock, &mut w, &stop);
                tracing::info!(?stats, "joystick reader ended");
            }
            TeleopInput::Remote { spec, commands, .. } => {
                let stats = crate::demo::remote::serve(commands, &spec, &*clock, &mut w, &stop);
                tracing::info!(?stats, "teleop station server ended");
            }
        })?;
    Ok((r, feed))
}

pub fn run(config: &Config, opts: &RunOptions) -> anyhow::Result<RunSummary> {
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }

    let connection = match &opts.robot {
        Some(s) if s == "sim" => Connection::Sim,
        Some(s) => Connection::Endpoint(s.clone()),
        None => config.robot.connection.clone(),
    };
    let world_path = opts
        .world
        .clone()
        .unwrap_or_else(|| config.sim.world.clone());
    // The camera is checked before anything starts, so a bad one costs no connection.
    let camera_spec = resolve_camera(config, opts, connection == Connection::Sim)?;
    if let (CameraSpec::Sim, Connection::Endpoint(e)) = (&camera_spec, &connection) {
        anyhow::bail!(
            "camera sim renders the in-process simulator; with the robot {e} use \
             sim:WORLD (the map the simulator loaded), v4l:DEVICE or replay:FILE.mcap"
        );
    }
    // So is the teleoperation input (joystick device or station socket): opened now, its
    // thread started with the control thread.
    let teleop_input = opts.teleop.as_deref().map(open_teleop).transpose()?;
    let (sim, endpoint_text) = match &connection {
        Connection::Sim => {
            let (sim, slave) = start_sim(config, &world_path)?;
            (Some(sim), format!("serial:{slave}"))
        }
        Connection::Endpoint(e) => (None, e.clone()),
    };
    let endpoint = RobotEndpoint::parse(&endpoint_text)
        .with_context(|| format!("robot endpoint {endpoint_text:?}"))?;
    let mut driver_opts = DriverOptions {
        link_timeout: Duration::from_secs_f64(config.robot.link_timeout_s),
        ..DriverOptions::default()
    };
    driver_opts.link.host_baud = config.robot.host_baud;
    let driver = RobotDriver::connect(endpoint, driver_opts)
        .with_context(|| format!("connecting to the robot at {endpoint_text}"))?;
    let identity = {
        let i = driver.identity();
        [i.name.clone(), i.class.clone(), i.subclass.clone()]
    };
    tracing::info!(robot = %endpoint_text, ?identity, "connected");

    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let (state_w, state_r) = latest_slot(RobotState::default());
    let (cmd_w, cmd_r) = latest_slot(Command::STOP);
    let (verdict_w, mut verdict_r) = latest_slot((Command::STOP, Verdict::StaleState));
    let (report_state_w, mut report_state_r) = latest_slot(RobotState::default());
    let mut writers = vec![state_w, report_state_w];
    let odometry = if matches!(camera_spec, CameraSpec::SimWorld(_)) {
        let (w, r) = latest_slot(RobotState::default());
        writers.push(w);
        Some(r)
    } else {
        None
    };
    let (mut camera, stage) = if camera_spec.is_none() {
        (None, None)
    } else {
        let (c, stage) = start_camera(
            &camera_spec,
            config,
            sim.as_ref(),
            odometry,
            &clock,
            opts.record,
        )?;
        tracing::info!(camera = %c.source, "camera started");
        (Some(c), Some(stage))
    };

    let robot_thread = {
        let (clock, stop, limits, safety) =
            (clock.clone(), stop.clone(), config.limits, config.safety);
        let guard = MotorGuard::new(driver);
        std::thread::Builder::new()
            .name("robot-io".into())
            .spawn(move || {
                robot_loop(
                    guard, clock, limits, safety, cmd_r, writers, verdict_w, stop,
                )
            })?
    };
    let (control_thread, view_feed) = {
        let (clock, stop) = (clock.clone(), stop.clone());
        let controller = Controller::new(config)?;
        let period = config.control_period_s();
        let (teleop, feed) = match teleop_input {
            Some(input) => {
                let (slot, feed) = start_teleop(input, &clock, &stop)?;
                (Some(slot), feed)
            }
            None => (None, None),
        };
        let thread = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || {
                control_loop(
                    controller, clock, period, state_r, stage, teleop, cmd_w, stop,
                )
            })?;
        (thread, feed)
    };

    let recording_path = opts.out_dir.join("run.mcap");
    let mut recorder = if opts.record {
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
        let mut rec = Recorder::create(&recording_path, &config.source, &config.text, &metadata)?;
        if let Some(c) = &camera {
            rec.add_camera(&calibration_attachments(&config.camera.calib)?)?;
            tracing::debug!(camera = %c.source, "recording camera frames");
        }
        Some(rec)
    } else {
        None
    };
    let (mut recorded_state_seq, mut recorded_verdict_seq) = (0, 0);

    // Main thread: status line, trajectory, clearance and recording, sampled at 20 Hz.
    let t_start = clock.now_s();
    let mut path: Vec<Vec2> = Vec::new();
    let mut min_clearance_m = f64::INFINITY;
    let mut last_status_s = f64::NEG_INFINITY;
    let tty = std::io::stderr().is_terminal();
    let mut control_died = false;
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let now = clock.now_s() - t_start;
        if stop.load(Ordering::Relaxed) || opts.duration_s.is_some_and(|d| now >= d) {
            break;
        }
        if control_thread.is_finished() || robot_thread.is_finished() {
            control_died = true;
            break;
        }
        let state = report_state_r.latest();
        let pose = match &sim {
            Some(s) => {
                let b = s
                    .body
                    .lock()
                    .map_err(|_| anyhow::anyhow!("simulator thread panicked"))?;
                min_clearance_m = min_clearance_m.min(b.clearance_m());
                b.pose()
            }
            None => state.value.odom_from_robot,
        };
        path.push(pose.position());
        if let Some(rec) = recorder.as_mut() {
            if state.seq != recorded_state_seq {
                recorded_state_seq = state.seq;
                rec.record_state(&state.value, state.stamp_s - t_start)?;
                if sim.is_some() {
                    rec.record_truth(&pose, state.stamp_s - t_start)?;
                }
            }
            let verdict = verdict_r.latest();
            if verdict.seq != recorded_verdict_seq {
                recorded_verdict_seq = verdict.seq;
                rec.record_command(verdict.value.0, verdict.value.1, verdict.stamp_s - t_start)?;
            }
            if let Some(c) = camera.as_mut() {
                let sonar_m: [Option<f64>; crate::robot::params::SONAR_COUNT] =
                    std::array::from_fn(|i| {
                        let max_age_s = config.safety.max_sonar_age_s;
                        state.value.sonar_range_m(i, now, max_age_s)
                    });
                let view = view_feed.as_deref().map(|f| (f, &sonar_m[..]));
                c.record(rec, t_start, config.camera.jpeg_quality, view)?;
            }
            rec.maybe_flush(now)?;
        }
        if opts.status_line && now - last_status_s >= if tty { 0.25 } else { 5.0 } {
            last_status_s = now;
            let (cmd, verdict) = verdict_r.latest().value;
            let front = [2usize, 3, 4, 5]
                .iter()
                .map(|&i| state.value.sonar[i].range_m)
                .fold(f64::INFINITY, f64::min);
            let line = format!(
                "[{now:6.1} s] v {:5.2} m/s  ω {:6.1}°/s  front {:4.2} m  safety {:<16} battery {:4.1} V",
                cmd.v_m_s,
                cmd.w_rad_s.to_degrees(),
                front,
                verdict.name(),
                state.value.battery_v
            );
            let mut err = std::io::stderr().lock();
            if tty {
                let _ = write!(err, "\r{line}\x1b[K");
            } else {
                let _ = writeln!(err, "{line}");
            }
            let _ = err.flush();
        }
    }
    if tty && opts.status_line {
        eprintln!();
    }
    stop.store(true, Ordering::Relaxed);
    let control_result = control_thread.join();
    let robot_result = robot_thread.join();
    let duration_s = clock.now_s() - t_start;
    let robot_io = robot_result.map_err(|_| {
        anyhow::anyhow!("the robot thread panicked (motors were disabled by its guard)")
    })?;
    let control = control_result.map_err(|_| {
        anyhow::anyhow!("the control thread panicked (the robot stopped: stale command)")
    })?;
    let camera_report = match camera.take() {
        Some(mut c) => {
            // What the control thread perceived before it stopped goes into the file too.
            if let Some(rec) = recorder.as_mut() {
                c.record(rec, t_start, config.camera.jpeg_quality, None)?;
            }
            let grabber = c.grabber.stop();
            Some(CameraReport {
                source: c.source.clone(),
                grabber,
                frames_perceived: control.frames_perceived,
                frames_skipped: control.frames_skipped,
                perception_errors: control.perception_errors,
                images_recorded: c.images_recorded,
                features_recorded: c.features_recorded,
            })
        }
        None => None,
    };
    if control_died {
        anyhow::bail!("a worker thread ended early; the robot was stopped");
    }

    let (collisions, clearance_source, world) = match &sim {
        Some(s) => {
            let b = s
                .body
                .lock()
                .map_err(|_| anyhow::anyhow!("simulator thread panicked"))?;
            (b.collisions() as u64, "sim_truth", Some(s.world.clone()))
        }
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
    if let Some(s) = sim {
        s.emulator.handle.stop();
        let _ = s.emulator.join.join();
    }
    let recorded_messages = match recorder {
        Some(rec) => rec.finish().context("finishing the recording")?,
        None => 0,
    };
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
        duration_s,
        distance_m,
        min_clearance_m,
        clearance_source,
        collisions,
        packets_dropped: robot_io.packets_dropped,
        packets_ok: robot_io.packets_ok,
        max_command_gap_ms: robot_io.max_command_gap_ms,
        reconnects: robot_io.reconnects,
        motors_disabled_on_exit: robot_io.motors_disabled_on_exit,
        safety: robot_io.safety.clone(),
        recording: opts.record.then(|| recording_path.display().to_string()),
        recorded_messages,
        robot_io,
        control,
        camera: camera_report,
    };
    write_report(&summary, world.as_deref(), &path, &opts.out_dir)?;
    Ok(summary)
}

/// Walls and boxes of a world, in the plot's terms.
pub fn world_plot(world: &World, title: String) -> TrajectoryPlot {
    TrajectoryPlot {
        title,
        walls: world.walls().iter().map(|w| (w.a, w.b)).collect(),
        boxes: world.boxes().iter().map(|b| b.corners().to_vec()).collect(),
        ..Default::default()
    }
}

fn write_report(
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
        Some(w) => world_plot(w, title),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_world_pose_is_the_start_composed_with_the_odometry_travelled() {
        // Start at (1, 2) facing +y; the odometry starts at (5, 5, 0) and then moves 1 m
        // along its +x and turns 30°: in the world that is 1 m along +y, heading 120°.
        let start = Pose2::new(1.0, 2.0, 90f64.to_radians());
        let (mut w, r) = latest_slot(RobotState::default());
        let mut pose = odometry_pose(start, r);
        assert_eq!(pose(), start, "no state yet: the start pose");
        let at = |x: f64, y: f64, h_deg: f64| RobotState {
            odom_from_robot: Pose2::new(x, y, h_deg.to_radians()),
            ..RobotState::default()
        };
        w.publish(at(5.0, 5.0, 0.0), 0.1);
        let p = pose();
        assert!((p.x_m - 1.0).abs() < 1e-12 && (p.y_m - 2.0).abs() < 1e-12);
        w.publish(at(6.0, 5.0, 30.0), 0.2);
        let p = pose();
        assert!((p.x_m - 1.0).abs() < 1e-12, "{p:?}");
        assert!((p.y_m - 3.0).abs() < 1e-12, "{p:?}");
        assert!((p.heading_rad - 120f64.to_radians()).abs() < 1e-12, "{p:?}");
    }
}
