//! What a run drives and sees, opened before the robot moves: the in-process simulator
//! behind a pseudo-terminal pair, and the camera source of `--camera` / `camera.source`
//! (see [`crate::camera::spec`]). `sim` renders the in-process simulator's world at its
//! true pose; `sim:WORLD` renders WORLD at the world's start pose (`sim.start`) composed
//! with the odometry travelled since the first SIP the camera saw, for MobileSim/AMRISim,
//! whose map the omnipilot world must match. [`start_camera`] opens the source (or takes
//! the caller's), checks it against the calibration, builds the pipeline and starts the
//! grabber; [`CameraRun`] is the run's end of it: the grabber and what the control thread
//! taps for the recording and the teacher's view.

use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::Context;

use crate::camera::grabber::{FrameReader, Grabber, GrabberStats};
use crate::camera::replay::{ImageRecording, ReplayCamera, ReplayPacing};
use crate::camera::spec::CameraSpec;
use crate::camera::FrameSource;
use crate::clock::Clock;
use crate::config::Config;
use crate::geom::Pose2;
use crate::omni::{LutParams, OmniRig};
use crate::robot::state::RobotState;
use crate::sim::body::BodyLimits;
use crate::sim::camera::{Pacing, PoseProvider, SimCamera, SimCameraOptions};
use crate::sim::emulator::{Emulator, EmulatorOptions, PtyEmulator};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;
use crate::slot::{newest_wins_queue, SlotReader};
use crate::teleop::remote::ViewFeed;

use super::control::{PerceptionTap, TappedFrame};
use super::recorder::Recorder;
use super::tick::camera_pipeline;

/// The in-process simulator behind a pty.
pub struct InProcessSim {
    pub world: Arc<World>,
    pub body: Arc<Mutex<SimRobot>>,
    pub emulator: PtyEmulator,
}

/// Starts the in-process simulator of `config` on `world_path`, speaking ARCOS on a pty.
pub fn start_sim(config: &Config, world_path: &Path) -> anyhow::Result<InProcessSim> {
    let world = Arc::new(
        World::load(world_path)
            .with_context(|| format!("loading world {}", world_path.display()))?,
    );
    let start = world
        .start_or_first(config.sim.start.as_deref())
        .map_err(|e| anyhow::anyhow!("sim.start: {e}"))?;
    let params = SimParams {
        limits: BodyLimits::from_limits(&config.limits),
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
    Ok(InProcessSim {
        world,
        body,
        emulator,
    })
}

/// The camera a run uses: the command line's, the config's, or the automatic choice.
pub fn resolve_camera(
    config: &Config,
    camera: Option<&str>,
    in_process_sim: bool,
) -> anyhow::Result<CameraSpec> {
    Ok(match (camera, &config.camera.source) {
        (Some(text), _) => CameraSpec::parse(text, Path::new("")).map_err(anyhow::Error::msg)?,
        (None, Some(spec)) => spec.clone(),
        (None, None)
            if in_process_sim && (config.behavior.needs_vision() || config.scenario.is_some()) =>
        {
            CameraSpec::Sim
        }
        (None, None) => CameraSpec::None,
    })
}

/// A pose provider for `sim:WORLD`: `start` composed with the odometry travelled since the
/// first robot state it reads (the start pose itself until a state arrives).
pub fn odometry_pose(start: Pose2, mut states: SlotReader<RobotState>) -> PoseProvider {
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
pub fn open_source(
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
            if recording.damage.any() {
                tracing::warn!("{}: {}", path.display(), recording.damage);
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

impl InProcessSim {
    /// True when the emulator thread ended (it runs until stopped).
    pub fn is_finished(&self) -> bool {
        self.emulator.join.is_finished()
    }

    /// The simulator's true pose and the clearance of the body (m).
    pub fn truth(&self) -> (Pose2, f64) {
        let b = self.body.lock().unwrap_or_else(|e| e.into_inner());
        (b.pose(), b.clearance_m())
    }

    /// Contacts of the body with an obstacle so far.
    pub fn collisions(&self) -> u64 {
        let b = self.body.lock().unwrap_or_else(|e| e.into_inner());
        b.collisions() as u64
    }
}

/// The camera end of a run: the grabber and the recorder's ends of the control thread's
/// tap.
pub struct CameraRun {
    pub source: String,
    /// For drawing the sonar into the teleoperation view.
    rig: OmniRig,
    /// `None` once it ended and was joined.
    grabber: Option<Grabber>,
    grabber_stats: Option<GrabberStats>,
    images: Option<triple_buffer::Output<TappedFrame>>,
    features: crossbeam_channel::Receiver<super::control::PerceivedFrame>,
    size_px: (usize, usize),
    pub images_recorded: u64,
    pub features_recorded: u64,
    last_image_seq: u64,
    /// The bird's-eye remap of the teacher's view and its RGB buffer, built with the first
    /// view frame (≈ 90 000 table entries, once).
    birds_eye: Option<(crate::omni::Remap, Vec<u8>)>,
}

/// The teacher's bird's-eye view: 2 cm a pixel over ±3 m around the robot (300 × 300).
pub const BIRDS_EYE: crate::omni::BirdsEyeParams = crate::omni::BirdsEyeParams {
    resolution_m_per_px: 0.02,
    half_extent_m: 3.0,
};

impl CameraRun {
    /// Writes the features and the tapped image that arrived since the last call; a new
    /// image also goes to `view` (the remote teacher's view), with `sonar_m`'s echoes drawn.
    pub fn record(
        &mut self,
        rec: &mut Recorder,
        t_start: f64,
        jpeg_quality: u8,
        view: Option<(&ViewFeed, &[Option<f64>])>,
    ) -> anyhow::Result<()> {
        while let Ok(p) = self.features.try_recv() {
            let t_s = p.stamp_s - t_start;
            rec.record_features(&p.features, t_s)?;
            if let Some(e) = &p.scenario {
                rec.record_scenario(e, t_s)?;
            }
            if let Some(c) = p.context {
                rec.record_context(c, t_s)?;
            }
            self.features_recorded += 1;
        }
        let Some(images) = self.images.as_mut() else {
            return Ok(());
        };
        let tapped = images.read();
        if tapped.seq == 0 || tapped.seq == self.last_image_seq {
            return Ok(());
        }
        self.last_image_seq = tapped.seq;
        let (w, h) = self.size_px;
        let t_s = tapped.stamp_s - t_start;
        rec.record_image(&tapped.rgb, w, h, jpeg_quality, t_s)?;
        rec.record_floor_mask(&tapped.floor_mask, w, h, t_s)?;
        self.images_recorded += 1;
        if let Some((feed, sonar_m)) = view {
            let mut img = crate::codec::RgbImage::from_raw(w, h, tapped.rgb.clone())
                .context("the tapped frame")?;
            crate::teleop::remote::draw_sonar(
                &mut img,
                &self.rig,
                sonar_m,
                LutParams::default().max_range_m,
            );
            let mut jpeg = Vec::new();
            img.encode_jpeg(jpeg_quality, &mut jpeg)
                .context("encoding the teleoperation view")?;
            feed.publish(jpeg);
            if self.birds_eye.is_none() {
                let remap = crate::omni::Remap::birds_eye(&self.rig, &BIRDS_EYE)
                    .context("the bird's-eye remap of the teacher's view")?;
                let len = remap.dst_width_px() * remap.dst_height_px() * 3;
                self.birds_eye = Some((remap, vec![0; len]));
            }
            if let Some((remap, rgb)) = self.birds_eye.as_mut() {
                remap.remap_into(&tapped.rgb, rgb)?;
                let side = remap.dst_width_px();
                let mut top = crate::codec::RgbImage::from_raw(side, side, rgb.clone())
                    .context("the bird's-eye buffer")?;
                crate::teleop::remote::draw_sonar_birds_eye(&mut top, &BIRDS_EYE, sonar_m);
                let mut jpeg = Vec::new();
                top.encode_jpeg(jpeg_quality, &mut jpeg)
                    .context("encoding the bird's-eye view")?;
                feed.publish_birds_eye(jpeg);
            }
        }
        Ok(())
    }

    /// The grabber's statistics once its thread ended on its own (source ended, gave up,
    /// panicked); `None` while it runs.
    pub fn poll_grabber(&mut self) -> Option<&GrabberStats> {
        if self.grabber.as_ref().is_some_and(|g| g.is_finished()) {
            self.grabber_stats = self.grabber.take().map(Grabber::stop);
            return self.grabber_stats.as_ref();
        }
        None
    }

    pub fn stop_grabber(&mut self) -> GrabberStats {
        if let Some(g) = self.grabber.take() {
            self.grabber_stats = Some(g.stop());
        }
        self.grabber_stats.clone().unwrap_or_default()
    }
}

/// The control thread's camera inputs: the frames and the recording tap.
pub type CameraInputs = (FrameReader, Option<PerceptionTap>);

/// Opens the camera (or takes the hook's), checks it against the calibration, builds the
/// pipeline and starts the grabber.
pub fn start_camera(
    spec: &CameraSpec,
    source: Option<Box<dyn FrameSource>>,
    config: &Config,
    sim: Option<&InProcessSim>,
    odometry: Option<SlotReader<RobotState>>,
    clock: &Arc<dyn Clock>,
    record: bool,
) -> anyhow::Result<(
    CameraRun,
    CameraInputs,
    crate::perception::pipeline::Pipeline,
)> {
    let calib = &config.camera.calib;
    let rig = OmniRig::load(calib)
        .with_context(|| format!("loading the camera calibration {}", calib.display()))?;
    let source = match source {
        Some(s) => s,
        None => open_source(spec, config, &rig, sim, odometry, clock)
            .with_context(|| format!("opening the camera {spec}"))?,
    };
    let (w, h) = source.size_px();
    let (cw, ch) = (rig.model.width_px(), rig.model.height_px());
    anyhow::ensure!(
        (w, h) == (cw, ch),
        "camera {} delivers {w}×{h} frames but the calibration {} is for {cw}×{ch}",
        source.describe(),
        calib.display()
    );
    let pipeline = camera_pipeline(&rig)?;
    let describe = source.describe();
    // 64 feature vectors ≈ 6 s at 10 Hz: the recorder drains them every 50 ms.
    let (features_tx, features_rx) = newest_wins_queue(64);
    let (images_in, images_out) = if record && config.camera.record_image_hz > 0.0 {
        let (i, o) = triple_buffer::triple_buffer(&TappedFrame::new(w, h));
        (Some(i), Some(o))
    } else {
        (None, None)
    };
    let (grabber, frames) = Grabber::spawn(source, clock.clone(), 50)?;
    let tap = record.then(|| PerceptionTap {
        images: images_in,
        image_period_s: if config.camera.record_image_hz > 0.0 {
            1.0 / config.camera.record_image_hz
        } else {
            f64::INFINITY
        },
        features: features_tx,
        last_image_stamp_s: f64::NEG_INFINITY,
    });
    Ok((
        CameraRun {
            source: describe,
            rig,
            grabber: Some(grabber),
            grabber_stats: None,
            images: images_out,
            features: features_rx,
            size_px: (w, h),
            images_recorded: 0,
            features_recorded: 0,
            last_image_seq: 0,
            birds_eye: None,
        },
        (frames, tap),
        pipeline,
    ))
}

impl Drop for InProcessSim {
    /// Dropping the simulator tells its emulator thread to end (it does within one step),
    /// so a run that returns early does not leave the simulated robot running.
    fn drop(&mut self) {
        self.emulator.handle.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slot::latest_slot;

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
