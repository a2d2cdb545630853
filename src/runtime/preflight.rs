//! The checks a run makes before it contacts the robot, short of opening any hardware:
//! `omnipilot check-config` runs them on each config, and a run can call [`check`] with
//! its command-line overrides, so a config that checks out does not then fail at `run` for
//! a reason that was knowable beforehand.
//!
//! In order: the scenario classifier loads, the behavior set's models load
//! (`Config::controller`; not needed to teleoperate) and they read one PCA between them; with the in-process simulator the world loads and has the start pose,
//! otherwise the robot endpoint parses; the camera the run would open (`--camera`, else
//! `camera.source`, else `auto`) resolves, its calibration loads and its perception
//! pipeline builds, and its source is there: the world of `sim:WORLD`, the file of
//! `replay:`, the device of `v4l:` — a character device of the V4L2 major number 81, so
//! `/dev/null` (major 1) is refused. `sim` needs the in-process simulator. A serial port
//! is not checked: the robot may be plugged in later.

use std::path::{Path, PathBuf};

use crate::camera::spec::CameraSpec;
use crate::config::{Config, Connection};
use crate::omni::OmniRig;
use crate::robot::transport::RobotEndpoint;
use crate::runtime::sources::resolve_camera;
use crate::runtime::tick::camera_pipeline;
use crate::sim::world::World;

/// What the command line changes about a run (as `RunOptions` holds it).
#[derive(Debug, Clone, Copy, Default)]
pub struct Overrides<'a> {
    /// `--robot`: `sim` or an endpoint, instead of `robot.connection`.
    pub robot: Option<&'a str>,
    /// `--world`, instead of `sim.world`.
    pub world: Option<&'a Path>,
    /// `--camera`, instead of `camera.source`.
    pub camera: Option<&'a str>,
    /// `--teleop`: the teacher drives, the behavior set's models are not loaded.
    pub teleop: bool,
}

/// What the checks resolved, for a run to use.
#[derive(Debug, Clone, PartialEq)]
pub struct Preflight {
    pub connection: Connection,
    /// The robot endpoint, `None` for the in-process simulator.
    pub endpoint: Option<RobotEndpoint>,
    /// The world: simulated, or only drawn in the plot with a robot.
    pub world: PathBuf,
    pub camera: CameraSpec,
}

/// A check that failed: the config, what was checked (a key or a flag), why.
#[derive(Debug, thiserror::Error)]
#[error("{config}: {what}: {why}")]
pub struct PreflightError {
    pub config: String,
    pub what: String,
    pub why: String,
}

/// The major device number of V4L2 devices on Linux (`/dev/video*`).
pub const V4L2_MAJOR: u32 = 81;

/// Runs every check of a run's build phase on `config` with `overrides`.
pub fn check(config: &Config, overrides: &Overrides) -> Result<Preflight, PreflightError> {
    let fail = |what: &str, why: String| PreflightError {
        config: config.source.clone(),
        what: what.to_string(),
        why,
    };
    let scenario = crate::runtime::tick::scenario_stage(config)
        .map_err(|e| fail("scenario.model", e.to_string()))?;
    if !overrides.teleop {
        let controller = config
            .controller()
            .map_err(|e| fail("behaviors", format!("{e:#}")))?;
        crate::runtime::tick::perception_pca(scenario.as_ref(), controller.pca())
            .map_err(|e| fail("scenario.model", e))?;
    }
    let (connection, robot_key) = match overrides.robot {
        Some("sim") => (Connection::Sim, "--robot"),
        Some(s) => (Connection::Endpoint(s.to_string()), "--robot"),
        None => (config.robot.connection.clone(), "robot.connection"),
    };
    let (world, world_key) = match overrides.world {
        Some(w) => (w.to_path_buf(), "--world"),
        None => (config.sim.world.clone(), "sim.world"),
    };
    let endpoint = match &connection {
        Connection::Sim => {
            load_world(&world, config.sim.start.as_deref()).map_err(|e| fail(world_key, e))?;
            None
        }
        Connection::Endpoint(e) => {
            Some(RobotEndpoint::parse(e).map_err(|err| fail(robot_key, err.to_string()))?)
        }
    };
    let camera_key = if overrides.camera.is_some() {
        "--camera"
    } else {
        "camera.source"
    };
    let camera = resolve_camera(config, overrides.camera, connection == Connection::Sim)
        .map_err(|e| fail(camera_key, format!("{e:#}")))?;
    if !camera.is_none() {
        let calib = &config.camera.calib;
        let rig = OmniRig::load(calib)
            .map_err(|e| fail("camera.calib", format!("{}: {e}", calib.display())))?;
        camera_pipeline(&rig)
            .map_err(|e| fail("camera.calib", format!("{}: {e}", calib.display())))?;
        check_source(&camera, config, &connection, &rig).map_err(|e| fail(camera_key, e))?;
    }
    Ok(Preflight {
        connection,
        endpoint,
        world,
        camera,
    })
}

fn load_world(path: &Path, start: Option<&str>) -> Result<(), String> {
    let world = World::load(path).map_err(|e| format!("{}: {e}", path.display()))?;
    world
        .start_or_first(start)
        .map(|_| ())
        .map_err(|e| format!("{} (sim.start): {e}", path.display()))
}

/// The camera source is there to be opened (without opening a device).
fn check_source(
    spec: &CameraSpec,
    config: &Config,
    connection: &Connection,
    rig: &OmniRig,
) -> Result<(), String> {
    match spec {
        CameraSpec::None => Ok(()),
        CameraSpec::Sim => match connection {
            Connection::Sim => Ok(()),
            Connection::Endpoint(e) => Err(format!(
                "sim renders the in-process simulator; with the robot {e} use sim:WORLD (the \
                 map the simulator loaded), v4l:DEVICE or replay:FILE.mcap"
            )),
        },
        CameraSpec::SimWorld(path) => load_world(path, config.sim.start.as_deref()),
        CameraSpec::Replay(path) => match std::fs::metadata(path) {
            Ok(m) if m.is_file() => std::fs::File::open(path)
                .map(|_| ())
                .map_err(|e| format!("replay:{}: {e}", path.display())),
            Ok(_) => Err(format!(
                "replay:{}: not a file (a run.mcap recording)",
                path.display()
            )),
            Err(e) => Err(format!("replay:{}: {e}", path.display())),
        },
        CameraSpec::V4l(v) => {
            let (cw, ch) = (rig.model.width_px(), rig.model.height_px());
            if let Some((w, h)) = v.size_px.filter(|&s| s != (cw, ch)) {
                return Err(format!(
                    "v4l:{}: {w}x{h} frames, but the calibration {} is for {cw}x{ch}",
                    v.device.display(),
                    config.camera.calib.display()
                ));
            }
            check_v4l_device(&v.device)
        }
    }
}

#[cfg(feature = "v4l")]
fn check_v4l_device(device: &Path) -> Result<(), String> {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let shown = device.display();
    let m = std::fs::metadata(device).map_err(|e| format!("v4l:{shown}: {e}"))?;
    if !m.file_type().is_char_device() {
        return Err(format!(
            "v4l:{shown}: not a character device (a V4L2 device such as /dev/video0)"
        ));
    }
    // glibc's `major()`: bits 8–19 and 32–43 of the device number.
    let rdev = m.rdev();
    let major = (((rdev >> 8) & 0xfff) | ((rdev >> 32) & !0xfff)) as u32;
    if cfg!(target_os = "linux") && major != V4L2_MAJOR {
        return Err(format!(
            "v4l:{shown}: a character device of major {major}, not a V4L2 device (major \
             {V4L2_MAJOR}, such as /dev/video0)"
        ));
    }
    Ok(())
}

#[cfg(not(feature = "v4l"))]
fn check_v4l_device(device: &Path) -> Result<(), String> {
    Err(format!(
        "v4l:{}: this omnipilot was built without V4L2 support: rebuild with the cargo \
         feature `v4l` (on by default; needs libclang-dev)",
        device.display()
    ))
}
