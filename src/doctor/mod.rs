//! `omnipilot doctor`: checks each thing a robot PC gets wrong, in the order a run meets
//! them, and says how to fix what fails. Nothing moves: the robot is synced and opened to
//! read its CONFIG and one SIP, then closed with its motors never enabled.
//!
//! 1. **config** — the behavior set parses (every later check needs it);
//! 2. **serial port** — it exists, is a device, and opens read-write for you (group,
//!    mode, a group joined after this login, another program holding it);
//! 3. **robot** — the ARCOS handshake (SYNC0–2, OPEN, CONFIG) and one SIP, with the
//!    robot's name, subclass and battery; a robot that is not a P3-DX, or a battery below
//!    the robot's own low-battery level, is a warning; not tried while an `omnipilot run`
//!    (the service) holds the port;
//! 4. **camera** — the source opens: a V4L2 device offers a format we decode (YUYV,
//!    MJPEG) at the calibration's size in the configured format, and one frame arrives;
//!    a recording has frames;
//! 5. **calibration** — the rig and its `calib_results.txt` load and its size is the
//!    camera's; the simulator's calibration on a real camera is a warning;
//! 6. **model** — every model file of the behavior set loads (one check per behavior);
//! 7. **output folder** — writable, with room for [`MIN_FREE_MIB`].
//!
//! With the in-process simulator (`--robot sim`, or `robot.connection = "sim"`) the serial
//! port is the simulator's pseudo-terminal and the handshake runs against it, so a doctor
//! of an unpacked package exercises the same path. The exit code is 0 only when no check
//! failed (warnings pass).

pub mod camera;
pub mod device;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::camera::spec::CameraSpec;
#[cfg(feature = "v4l")]
use crate::camera::{Frame, FrameSource};
use crate::config::{Config, Connection};
use crate::decide::learned::LearnedBehavior;
use crate::decide::BehaviorConfig;
use crate::omni::OmniRig;
use crate::robot::link::{Link, LinkError, LinkOptions};
use crate::robot::transport::{self, RobotEndpoint};
use crate::runtime::sources::{resolve_camera, start_sim, InProcessSim};
use crate::runtime::tick::camera_pipeline;

use device::DeviceKind;

/// Least free space in the output folder (MiB): about 25 minutes of `run.mcap` at
/// [`RECORDING_MIB_PER_MIN`].
pub const MIN_FREE_MIB: u64 = 1024;

/// Recording growth with the camera (MiB per minute), for the room estimate: the bound
/// `files` sizes recordings by (60 MiB for 90 s). Measured with the release binary: 8.1 MiB
/// for 30 s of the course with the simulated camera at 5 images/s, 16 MiB/min; a real
/// camera's JPEGs (noise, texture) are larger, so the bound is kept.
pub const RECORDING_MIB_PER_MIN: u64 = 40;

/// How long to wait for the first SIP after OPEN: ARCOS sends one every 100 ms.
const SIP_WAIT: Duration = Duration::from_millis(1500);

/// What to check.
#[derive(Debug, Clone)]
pub struct DoctorOptions {
    pub config: PathBuf,
    /// `--robot`, as `run` takes it.
    pub robot: Option<String>,
    /// `--camera`, as `run` takes it.
    pub camera: Option<String>,
    /// The run's output folder (`--out`).
    pub out_dir: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Pass,
    Warn,
    Fail,
    /// Not checked: an earlier check it needs failed.
    Skip,
}

/// One check's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: &'static str,
    pub status: Status,
    pub detail: String,
    /// How to fix it (for `Fail` and `Warn`).
    pub fix: Option<String>,
}

impl Check {
    fn pass(name: &'static str, detail: impl Into<String>) -> Self {
        Self {
            name,
            status: Status::Pass,
            detail: detail.into(),
            fix: None,
        }
    }
    fn fail(name: &'static str, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            name,
            status: Status::Fail,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
    fn warn(name: &'static str, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            name,
            status: Status::Warn,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
    fn skip(name: &'static str, detail: impl Into<String>) -> Self {
        Self {
            name,
            status: Status::Skip,
            detail: detail.into(),
            fix: None,
        }
    }
}

/// Every check, in order.
#[derive(Debug, Clone)]
pub struct Report {
    pub config: String,
    pub checks: Vec<Check>,
}

impl Report {
    pub fn failed(&self) -> usize {
        self.checks
            .iter()
            .filter(|c| c.status == Status::Fail)
            .count()
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "omnipilot doctor: {}", self.config)?;
        for c in &self.checks {
            let tag = match c.status {
                Status::Pass => "ok",
                Status::Warn => "WARN",
                Status::Fail => "FAIL",
                Status::Skip => "skip",
            };
            writeln!(f, "  {tag:<5} {:<14} {}", c.name, c.detail)?;
            if let Some(fix) = &c.fix {
                writeln!(f, "  {:<5} {:<14} fix: {fix}", "", "")?;
            }
        }
        let n = self.checks.len();
        match self.failed() {
            0 => write!(f, "all {n} checks passed"),
            k => write!(f, "{k} of {n} checks failed"),
        }
    }
}

/// Runs every check.
pub fn diagnose(opts: &DoctorOptions) -> Report {
    let mut checks = Vec::new();
    let config = match Config::load(&opts.config) {
        Ok(c) => {
            checks.push(Check::pass(
                "config",
                format!("{}: behavior set {:?}", opts.config.display(), c.name),
            ));
            c
        }
        Err(e) => {
            let fix = match &e {
                crate::config::ConfigError::Io { .. } => {
                    "name the behavior set with --config (the package installs \
                     /etc/omnipilot/behavior.toml)"
                }
                _ => {
                    "correct the key it names (`omnipilot run --print-default-config` prints a \
                     complete, commented example)"
                }
            };
            checks.push(Check::fail("config", e.to_string(), fix));
            checks.push(output_check(&opts.out_dir));
            return Report {
                config: opts.config.display().to_string(),
                checks,
            };
        }
    };
    let connection = match opts.robot.as_deref() {
        Some("sim") => Connection::Sim,
        Some(e) => Connection::Endpoint(e.to_string()),
        None => config.robot.connection.clone(),
    };
    let (robot_checks, sim) = robot_checks(&config, &connection);
    checks.extend(robot_checks);
    checks.extend(camera_checks(&config, opts, &connection, sim.as_ref()));
    drop(sim);
    checks.extend(model_checks(&config));
    checks.push(output_check(&opts.out_dir));
    Report {
        config: opts.config.display().to_string(),
        checks,
    }
}

/// The serial port and the handshake; the in-process simulator when the connection is it
/// (kept for the camera check of `camera = sim`).
fn robot_checks(config: &Config, connection: &Connection) -> (Vec<Check>, Option<InProcessSim>) {
    let mut out = Vec::new();
    let (endpoint, sim) = match connection {
        Connection::Sim => match start_sim(config, &config.sim.world) {
            Ok(sim) => {
                let path = sim.emulator.slave_path.clone();
                match RobotEndpoint::parse(&format!("serial:{path}")) {
                    Ok(e) => (e, Some(sim)),
                    Err(e) => {
                        out.push(Check::fail(
                            "serial port",
                            format!("the in-process simulator's pty {path}: {e}"),
                            "report this as a bug",
                        ));
                        return (out, Some(sim));
                    }
                }
            }
            Err(e) => {
                out.push(Check::fail(
                    "serial port",
                    format!("starting the in-process simulator: {e:#}"),
                    format!(
                        "sim.world ({}) must be a world file with a start pose",
                        config.sim.world.display()
                    ),
                ));
                out.push(Check::skip("robot", "needs the simulator"));
                return (out, None);
            }
        },
        Connection::Endpoint(text) => match RobotEndpoint::parse(text) {
            Ok(e) => (e, None),
            Err(e) => {
                out.push(Check::fail(
                    "serial port",
                    format!("robot {text:?}: {e}"),
                    "robot.connection (or --robot) is serial:/dev/pioneer[@9600], \
                     tcp:HOST:PORT or sim",
                ));
                out.push(Check::skip("robot", "needs a robot endpoint"));
                return (out, None);
            }
        },
    };
    let port_ok = match &endpoint {
        RobotEndpoint::Serial { path, baud } => {
            match device::probe(Path::new(path), DeviceKind::Serial) {
                Ok(ok) => {
                    let what = if sim.is_some() {
                        "the in-process simulator's pty "
                    } else {
                        ""
                    };
                    out.push(Check::pass(
                        "serial port",
                        format!("{what}{} at {baud} baud", ok.describe(Path::new(path))),
                    ));
                    true
                }
                Err(p) => {
                    out.push(Check::fail("serial port", p.detail, p.fix));
                    false
                }
            }
        }
        RobotEndpoint::Tcp { host, port } => {
            out.push(Check::pass(
                "serial port",
                format!("none: the robot is at tcp:{host}:{port} (MobileSim/AMRISim)"),
            ));
            true
        }
    };
    let running = match &endpoint {
        RobotEndpoint::Serial { path, .. } if port_ok => {
            device::omnipilot_run_holding(Path::new(path))
        }
        _ => None,
    };
    if let Some((pid, cmd)) = running {
        out.push(Check::fail(
            "robot",
            format!("not synced: omnipilot run (pid {pid}: {cmd}) is driving through this port"),
            "stop it first (`sudo systemctl stop omnipilot` for the service); a second client \
             would close the robot's connection under it",
        ));
    } else if port_ok {
        out.push(handshake_check(&endpoint, config.robot.host_baud));
    } else {
        out.push(Check::skip("robot", "needs the serial port"));
    }
    (out, sim)
}

/// SYNC0–2, OPEN, CONFIG, one SIP, CLOSE: the robot answers; the motors stay disabled.
fn handshake_check(endpoint: &RobotEndpoint, host_baud: Option<u32>) -> Check {
    let shown = endpoint.to_string();
    let transport = match transport::open(endpoint) {
        Ok(t) => t,
        Err(e) => {
            let fix = match endpoint {
                RobotEndpoint::Tcp { .. } => {
                    "start the simulator first (MobileSim, AMRISim or `omnipilot sim`) and check \
                     the host and port"
                        .to_string()
                }
                RobotEndpoint::Serial { path, .. } if e.to_string().contains("busy") => format!(
                    "another program holds {path} exclusively: `sudo fuser -v {path}`; \
                     `sudo systemctl stop omnipilot` if it is the service"
                ),
                RobotEndpoint::Serial { .. } => {
                    "unplug and plug in the adapter; `dmesg | tail` shows what the kernel says"
                        .to_string()
                }
            };
            return Check::fail("robot", e.to_string(), fix);
        }
    };
    let opts = LinkOptions {
        enable_motors: false,
        sonar_on: false,
        request_config: true,
        host_baud,
        ..LinkOptions::default()
    };
    let mut link = match Link::connect(transport, &opts) {
        Ok(l) => l,
        Err(e) => return Check::fail("robot", format!("{shown}: {e}"), sync_fix(&e, endpoint)),
    };
    let id = link.identity().clone();
    let config = link.config().cloned();
    let started = Instant::now();
    let sip = link.next_sip(SIP_WAIT);
    let _ = link.close();
    let mut detail = format!("{shown}: {} {} {:?}", id.class, id.subclass, id.name);
    if let Some(c) = &config {
        detail.push_str(&format!(
            ", CONFIG: top speed {} mm/s, {} °/s",
            c.trans_vel_top_mm_s, c.rot_vel_top_deg_s
        ));
    }
    let sip = match sip {
        Ok(Some(s)) => s,
        Ok(None) | Err(_) => {
            return Check::fail(
                "robot",
                format!(
                    "{detail}; but no SIP in the {:.1} s after OPEN",
                    started.elapsed().as_secs_f64()
                ),
                "the robot synced but sends no status: a link that carries only one direction \
                 (check the cable's TX/RX), or not an ARCOS robot; power-cycle the robot \
                 (`run` stops with a fault after 3 s without SIP)",
            )
        }
    };
    // Both fields are tenths of a volt; the 16-bit one also holds batteries above 25.5 V.
    let battery_v = f64::from(sip.battery_x10_dv.unwrap_or(u16::from(sip.battery_dv))) / 10.0;
    detail.push_str(&format!("; battery {battery_v:.1} V"));
    if !id.subclass.to_ascii_lowercase().starts_with("p3dx") {
        return Check::warn(
            "robot",
            detail,
            "omnipilot's footprint, sonar ring and wheel geometry are the P3-DX's (subclass \
             p3dx-sh): on another robot the safety layer's distances are wrong",
        );
    }
    if let Some(low_dv) = config.as_ref().map(|c| c.low_battery_dv).filter(|&d| d > 0) {
        if battery_v * 10.0 < f64::from(low_dv) {
            return Check::warn(
                "robot",
                detail,
                format!(
                    "the battery is below the robot's own low-battery level {:.1} V: charge it",
                    f64::from(low_dv) / 10.0
                ),
            );
        }
    }
    Check::pass("robot", detail)
}

/// How to fix a failed handshake.
fn sync_fix(e: &LinkError, endpoint: &RobotEndpoint) -> String {
    let baud_hint = match endpoint {
        RobotEndpoint::Serial { path, baud } => format!(
            " ARCOS answers at 9600 baud after power-on unless its HostBaud parameter was \
             changed (this tries {baud}: serial:{path}@9600 forces it)."
        ),
        RobotEndpoint::Tcp { .. } => String::new(),
    };
    match e {
        LinkError::NoSync { stage: 0, .. } => format!(
            "no answer at all: is the robot switched on (the red power switch; the status \
             light blinks while it waits for a client), is the cable in the robot's HOST \
             serial port, straight-through rather than null-modem?{baud_hint} A robot left \
             open by a crashed client answers after its RESET button."
        ),
        LinkError::NoSync { stage, .. } => format!(
            "it answered SYNC0 but not SYNC{stage}: bytes are lost or garbled on the way \
             (a long or unshielded cable, a cheap adapter, a wrong baud rate).{baud_hint}"
        ),
        LinkError::BadBaud(_) => {
            "robot.host_baud must be one of 9600, 19200, 38400, 57600, 115200".into()
        }
        LinkError::Io(_) | LinkError::Packet(_) => {
            "the link failed while syncing: unplug and plug in the adapter, `dmesg | tail`".into()
        }
    }
}

/// The camera source and the calibration.
fn camera_checks(
    config: &Config,
    opts: &DoctorOptions,
    connection: &Connection,
    sim: Option<&InProcessSim>,
) -> Vec<Check> {
    let spec = match resolve_camera(
        config,
        opts.camera.as_deref(),
        *connection == Connection::Sim,
    ) {
        Ok(s) => s,
        Err(e) => {
            return vec![
                Check::fail(
                    "camera",
                    format!("{e:#}"),
                    "camera.source (or --camera) is one of none, sim, sim:WORLD, \
                     v4l:DEVICE[,WxH][,yuyv|mjpeg][,FPSfps], replay:FILE.mcap",
                ),
                Check::skip("calibration", "needs the camera"),
            ]
        }
    };
    if spec.is_none() {
        let camera = if config.behavior.needs_vision() {
            Check::fail(
                "camera",
                "none, but the behavior set reads visual features (without frames it stops \
                 the robot)",
                "set camera.source = \"v4l:/dev/omnicam\" in the config (or --camera)",
            )
        } else {
            Check::pass("camera", "none: the behavior set reads no visual features")
        };
        return vec![camera, Check::skip("calibration", "no camera")];
    }
    let calib = &config.camera.calib;
    let rig = OmniRig::load(calib)
        .map_err(|e| e.to_string())
        .and_then(|rig| {
            camera_pipeline(&rig)
                .map(|_| rig)
                .map_err(|e| format!("{}: {e}", calib.display()))
        });
    let calib_px = rig
        .as_ref()
        .ok()
        .map(|r| (r.model.width_px(), r.model.height_px()));
    let found = camera_source_check(&spec, config, sim, calib_px);
    let calibration = match rig {
        Err(e) => Check::fail(
            "calibration",
            e,
            format!(
                "camera.calib must name a rig.toml beside its OCamCalib calib_results.txt \
                 (calib/README.md); the package's simulated camera has \
                 /usr/share/omnipilot/calib/sim_omni_640x480/rig.toml (from {})",
                config.source
            ),
        ),
        Ok(rig) => calibration_check(calib, &rig, &spec, found.delivered_px, found.size_problem),
    };
    vec![found.check, calibration]
}

/// What checking a camera source found.
struct SourceFindings {
    check: Check,
    /// The frame size the source delivers, when it is known apart from the calibration.
    delivered_px: Option<(usize, usize)>,
    /// A size problem found on the way, (detail, fix), for the calibration check.
    size_problem: Option<(String, String)>,
}

impl SourceFindings {
    fn of(check: Check) -> Self {
        Self {
            check,
            delivered_px: None,
            size_problem: None,
        }
    }
    fn delivering(check: Check, delivered_px: Option<(usize, usize)>) -> Self {
        Self {
            check,
            delivered_px,
            size_problem: None,
        }
    }
}

/// The camera check of `spec`.
fn camera_source_check(
    spec: &CameraSpec,
    config: &Config,
    sim: Option<&InProcessSim>,
    calib_px: Option<(usize, usize)>,
) -> SourceFindings {
    let fail = |detail: String, fix: &str| SourceFindings::of(Check::fail("camera", detail, fix));
    match spec {
        CameraSpec::None => SourceFindings::of(Check::pass("camera", "none")),
        CameraSpec::Sim => match sim {
            Some(_) => SourceFindings::delivering(
                Check::pass(
                    "camera",
                    "sim: the in-process simulator's camera, rendered at the calibration's size",
                ),
                calib_px,
            ),
            None => fail(
                "sim renders the in-process simulator, and the robot is not it".into(),
                "use v4l:/dev/omnicam for a real camera, sim:WORLD (the map MobileSim loaded) \
                 or replay:FILE.mcap",
            ),
        },
        CameraSpec::SimWorld(path) => match crate::sim::world::World::load(path) {
            Ok(w) => match w.start_or_first(config.sim.start.as_deref()) {
                Ok(_) => SourceFindings::delivering(
                    Check::pass(
                        "camera",
                        format!(
                            "sim:{}: rendered at the calibration's size from the odometry",
                            path.display()
                        ),
                    ),
                    calib_px,
                ),
                Err(e) => fail(
                    format!("sim:{}: {e}", path.display()),
                    "sim.start must name one of the world's start poses",
                ),
            },
            Err(e) => fail(
                format!("sim:{}: {e}", path.display()),
                "give a world file (TOML or ARIA .map) that loads",
            ),
        },
        CameraSpec::Replay(path) => {
            match crate::camera::replay::ImageRecording::open(path, None, None) {
                Ok(r) if !r.frames.is_empty() => SourceFindings::delivering(
                    Check::pass(
                        "camera",
                        format!(
                            "replay:{}: {} frames of {}x{}",
                            path.display(),
                            r.frames.len(),
                            r.width_px,
                            r.height_px
                        ),
                    ),
                    Some((r.width_px, r.height_px)),
                ),
                Ok(_) => fail(
                    format!("replay:{}: no image frames", path.display()),
                    "replay a run.mcap recorded with a camera",
                ),
                Err(e) => fail(
                    format!("replay:{}: {e}", path.display()),
                    "replay a run.mcap recorded with a camera",
                ),
            }
        }
        CameraSpec::V4l(v) => v4l_check(v, config, calib_px),
    }
}

/// A V4L2 camera: the node opens, it offers a decodable format at the wanted size (the
/// source's own or the calibration's) in the configured format, and one frame arrives.
fn v4l_check(
    v: &crate::camera::spec::V4lSpec,
    config: &Config,
    calib_px: Option<(usize, usize)>,
) -> SourceFindings {
    let shown = format!("v4l:{}", v.device.display());
    let node = match device::probe(&v.device, DeviceKind::Camera) {
        Ok(ok) => ok,
        Err(p) => return SourceFindings::of(Check::fail("camera", p.detail, p.fix)),
    };
    let (card, offered) = match camera::query(&v.device) {
        Ok(q) => q,
        Err(e) => {
            return SourceFindings::of(Check::fail(
                "camera",
                format!("{shown}: {e}"),
                "name the camera's capture node: `v4l2-ctl --list-devices`",
            ))
        }
    };
    let opens = || {
        Check::pass(
            "camera",
            format!(
                "{shown} ({card}) opens; offers {}",
                camera::describe_offer(&offered)
            ),
        )
    };
    let Some(want_px) = v.size_px.or(calib_px) else {
        return SourceFindings::of(opens());
    };
    let format = v.format.unwrap_or(config.camera.format);
    let want = (want_px.0 as u32, want_px.1 as u32);
    let format = match camera::judge(&offered, want, format) {
        Ok(f) => f,
        Err(camera::OfferProblem::SizeNotOffered { detail, fix }) => {
            return SourceFindings {
                check: opens(),
                delivered_px: None,
                size_problem: Some((detail, fix)),
            }
        }
        Err(
            camera::OfferProblem::NoDecodableFormat { detail, fix }
            | camera::OfferProblem::WrongFormat { detail, fix },
        ) => {
            return SourceFindings::of(Check::fail(
                "camera",
                format!("{shown} ({card}): {detail}"),
                fix,
            ))
        }
    };
    match grab_one(v, want_px, format, config) {
        Ok(()) => SourceFindings::delivering(
            Check::pass(
                "camera",
                format!(
                    "{} ({card}): {}x{} {} frames arrive",
                    node.describe(&v.device),
                    want_px.0,
                    want_px.1,
                    format.name()
                ),
            ),
            Some(want_px),
        ),
        Err(e) => SourceFindings::of(Check::fail(
            "camera",
            format!("{shown} ({card}): {e}"),
            "another program may be streaming from it (`sudo fuser -v DEVICE`); unplug and \
             plug in the camera, `dmesg | tail`",
        )),
    }
}

#[cfg(feature = "v4l")]
fn grab_one(
    v: &crate::camera::spec::V4lSpec,
    (width_px, height_px): (usize, usize),
    format: crate::camera::spec::PixelFormat,
    config: &Config,
) -> Result<(), String> {
    let mut cam = crate::camera::v4l::V4lCamera::open(
        &v.device,
        crate::camera::v4l::V4lOptions {
            width_px,
            height_px,
            format,
            fps: v.fps.unwrap_or(config.camera.fps),
        },
    )
    .map_err(|e| e.to_string())?;
    let mut frame = Frame::new(width_px, height_px);
    match cam.grab(&mut frame, 0.0) {
        Ok(crate::camera::Grab::Frame) => Ok(()),
        Ok(crate::camera::Grab::Ended) => Err("the stream ended before a frame".into()),
        Err(e) => Err(format!("no frame: {e}")),
    }
}

#[cfg(not(feature = "v4l"))]
fn grab_one(
    _v: &crate::camera::spec::V4lSpec,
    _size: (usize, usize),
    _format: crate::camera::spec::PixelFormat,
    _config: &Config,
) -> Result<(), String> {
    Err("this omnipilot was built without V4L2 support (cargo feature `v4l`)".into())
}

/// The calibration loaded: its size is the camera's; the simulator's on a real camera is a
/// warning.
fn calibration_check(
    calib: &Path,
    rig: &OmniRig,
    spec: &CameraSpec,
    delivered_px: Option<(usize, usize)>,
    size_problem: Option<(String, String)>,
) -> Check {
    let (cw, ch) = (rig.model.width_px(), rig.model.height_px());
    let shown = calib.display();
    if let Some((detail, fix)) = size_problem {
        return Check::fail("calibration", format!("{shown}: {detail}"), fix);
    }
    if let Some((w, h)) = delivered_px.filter(|&d| d != (cw, ch)) {
        return Check::fail(
            "calibration",
            format!("{shown} is for {cw}x{ch} frames, and the camera delivers {w}x{h}"),
            format!(
                "calibrate the camera at {w}x{h} (calib/README.md) and point camera.calib at \
                 that rig.toml, or use the calibration that was made at {w}x{h}: a \
                 calibration does not carry over to another resolution"
            ),
        );
    }
    let detail = format!(
        "{shown}: {cw}x{ch}, mirror viewpoint {:.2} m above the floor",
        rig.camera_height_m
    );
    if matches!(spec, CameraSpec::V4l(_)) && is_simulator_calibration(calib) {
        return Check::warn(
            "calibration",
            detail,
            "this is the simulated camera's calibration: floor distances from a real camera \
             will be wrong until you calibrate it (calib/README.md) and set camera.calib",
        );
    }
    Check::pass("calibration", detail)
}

/// Whether the rig's `calib_results.txt` is the one `omni::simrig` generated.
fn is_simulator_calibration(rig_path: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(rig_path) else {
        return false;
    };
    let Ok(raw) = toml::from_str::<crate::omni::rig::RigFile>(&text) else {
        return false;
    };
    let base = rig_path.parent().unwrap_or(Path::new("."));
    std::fs::read_to_string(base.join(raw.calib_results)).is_ok_and(|t| {
        t.lines()
            .take(3)
            .any(|l| l.contains("omnipilot::omni::simrig"))
    })
}

/// One check per behavior (the coordinated ones, the scenario ones, the escape): its model
/// (and speed law) load as a run loads them; and one for the scenario classifier, when the
/// config has one.
fn model_checks(config: &Config) -> Vec<Check> {
    let mut checks = behavior_model_checks(config);
    if let Some(s) = &config.scenario {
        let shown = s.model.display();
        checks.push(
            match crate::decide::scenario::ScenarioStage::load(&s.model, s.hysteresis_frames) {
                Ok(_) => Check::pass("model", format!("scenario classifier: {shown}")),
                Err(e) => Check::fail(
                    "model",
                    format!("scenario classifier: {e}"),
                    "reinstall the shipped classifier (`sudo apt-get install --reinstall \
                     omnipilot`) or train it again (`omnipilot train scenario`, README \
                     \"Scenario classification\")",
                ),
            },
        );
    }
    checks
}

fn behavior_model_checks(config: &Config) -> Vec<Check> {
    let set = match &config.behavior {
        BehaviorConfig::SonarWander(_) => {
            return vec![Check::pass("model", "the sonar wander reads no model file")]
        }
        BehaviorConfig::Learned(set) => set,
    };
    set.all_behaviors()
        .map(|b| {
            let files = match &b.speed_model {
                Some(s) => format!("{} and {}", b.model.display(), s.display()),
                None => b.model.display().to_string(),
            };
            match LearnedBehavior::load(
                b.kind,
                &b.model,
                b.speed_model.as_deref(),
                b.cruise_v_m_s,
                config.limits.max_v_m_s,
                config.limits.max_rot_deg_s.to_radians(),
            ) {
                Ok(_) => Check::pass("model", format!("{}: {files}", b.kind.name())),
                Err(e) => {
                    let missing = e.chain().any(|c| {
                        c.downcast_ref::<std::io::Error>()
                            .is_some_and(|io| io.kind() == std::io::ErrorKind::NotFound)
                    }) || format!("{e:#}").contains("No such file");
                    let fix = if missing {
                        "the file is not there: check the behaviors' model paths in the config \
                         (relative ones resolve against its folder)"
                    } else {
                        "the file is damaged or is not this behavior's model: reinstall the \
                         shipped ones (`sudo apt-get install --reinstall omnipilot`), or train \
                         it again (`omnipilot train behavior`, README \"Learning\")"
                    };
                    Check::fail("model", format!("{}: {e:#}", b.kind.name()), fix)
                }
            }
        })
        .collect()
}

/// The output folder (or the nearest folder above it that exists, where the run would
/// create it) is writable and has [`MIN_FREE_MIB`] free.
fn output_check(out: &Path) -> Check {
    let shown = out.display();
    let mut existing = out.to_path_buf();
    while !existing.is_dir() {
        match existing.parent() {
            Some(p) if !p.as_os_str().is_empty() => existing = p.to_path_buf(),
            _ => {
                existing = PathBuf::from(".");
                break;
            }
        }
    }
    let created = if existing.as_path() == out {
        String::new()
    } else {
        format!(" (the run creates it in {})", existing.display())
    };
    let probe = existing.join(format!(".omnipilot-doctor-{}", std::process::id()));
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe);
    match written {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
        }
        Err(e) => {
            return Check::fail(
                "output folder",
                format!(
                    "{shown}{created}: cannot write into {}: {e}",
                    existing.display()
                ),
                format!(
                    "give the run a folder you can write: --out DIR, or `sudo mkdir -p {shown} \
                     && sudo chown $USER {shown}` (the service writes /var/lib/omnipilot/run)"
                ),
            )
        }
    }
    let free_mib = match free_bytes(&existing) {
        Ok(b) => b / (1024 * 1024),
        Err(e) => {
            return Check::fail(
                "output folder",
                format!("{shown}: cannot read its file system's free space: {e}"),
                "give --out a folder on a local disk",
            )
        }
    };
    let detail = format!(
        "{shown}{created}: writable, {free_mib} MiB free (about {} min of recording with the \
         camera at {RECORDING_MIB_PER_MIN} MiB/min)",
        free_mib / RECORDING_MIB_PER_MIN
    );
    if free_mib < MIN_FREE_MIB {
        return Check::fail(
            "output folder",
            detail,
            format!(
                "free at least {MIN_FREE_MIB} MiB (old runs: `du -sh {shown}/..`), or point --out \
                 at a bigger disk; `run --no-record` writes no recording"
            ),
        );
    }
    Check::pass("output folder", detail)
}

/// Free bytes for an unprivileged user on the file system holding `path`.
fn free_bytes(path: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    // SAFETY: `c` is a NUL-terminated path that outlives the call; `st` is plain data the
    // call fills in, read only when it returned 0.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // Both are u64 on 64-bit Linux, narrower on 32-bit targets.
    #[allow(clippy::useless_conversion)]
    let (blocks, block_size) = (u64::from(st.f_bavail), u64::from(st.f_frsize));
    Ok(blocks * block_size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_prints_each_fix_under_its_check_and_counts_failures() {
        let r = Report {
            config: "c.toml".into(),
            checks: vec![
                Check::pass("config", "c.toml"),
                Check::fail("serial port", "/dev/pioneer does not exist", "plug it in"),
                Check::skip("robot", "needs the serial port"),
            ],
        };
        let text = r.to_string();
        assert!(
            text.contains("FAIL  serial port    /dev/pioneer does not exist"),
            "{text}"
        );
        assert!(text.contains("fix: plug it in"), "{text}");
        assert!(text.ends_with("1 of 3 checks failed"), "{text}");
        assert_eq!(r.failed(), 1);
    }

    #[test]
    fn an_unwritable_output_folder_fails_and_a_missing_one_is_judged_by_its_parent() {
        let dir = tempfile::tempdir().unwrap();
        let c = output_check(&dir.path().join("a/b"));
        assert_eq!(c.status, Status::Pass, "{c:?}");
        assert!(c.detail.contains("the run creates it in"), "{}", c.detail);
        // /proc refuses new files even to root.
        let c = output_check(Path::new("/proc/omnipilot-out"));
        assert_eq!(c.status, Status::Fail, "{c:?}");
    }

    #[test]
    fn the_simulator_calibration_is_recognised() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert!(is_simulator_calibration(
            &root.join("calib/sim_omni_640x480/rig.toml")
        ));
        assert!(!is_simulator_calibration(&root.join("Cargo.toml")));
    }
}
