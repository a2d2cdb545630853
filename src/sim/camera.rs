//! The simulated omnidirectional camera: a [`FrameSource`] that renders a [`World`] through
//! the rig with [`OmniRenderer`] at the pose a pose provider reports at each grab, then
//! optionally adds sensor noise ([`SensorNoise`]) and an MJPEG-like JPEG round trip
//! ([`JpegRoundTrip`]), in that order.
//!
//! Two pacings: [`Pacing::Unpaced`] renders at once and stamps the frame with the `now_s`
//! the caller passes (lockstep runs and tests: the same poses and seed give the same bytes);
//! [`Pacing::Paced`] sleeps until the next frame time `t0 + k/fps` on the given clock and
//! stamps the frame with that clock's time after the sleep. Pacing waits on the clock it is
//! given, so it suits a real-time clock; a simulated clock must be advanced by someone else.
//! The true floor mask and the pose of the last frame stay readable
//! ([`SimCamera::truth_mask`], [`SimCamera::last_pose`]) for scoring perception.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use thiserror::Error;

use crate::camera::{check_size, CameraError, Frame, FrameSource, Grab};
use crate::clock::Clock;
use crate::geom::Pose2;
use crate::omni::OmniRig;
use crate::sim::render::{
    Illumination, JpegRoundTrip, OmniRenderer, RenderError, RenderParams, SensorNoise,
};
use crate::sim::world::World;

#[derive(Debug, Error)]
pub enum SimCameraError {
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("pacing fps = {0}: must be a positive number of frames per second")]
    Fps(f64),
}

/// Where the camera is: called once per grab.
pub type PoseProvider = Box<dyn FnMut() -> Pose2 + Send>;

/// A pose provider reading a pose another thread (the simulator) keeps up to date.
pub fn shared_pose(pose: Arc<Mutex<Pose2>>) -> PoseProvider {
    Box::new(move || match pose.lock() {
        Ok(p) => *p,
        Err(poisoned) => *poisoned.into_inner(),
    })
}

/// A pose provider that always answers the same pose.
pub fn fixed_pose(pose: Pose2) -> PoseProvider {
    Box::new(move || pose)
}

/// When `grab` returns.
#[derive(Clone)]
pub enum Pacing {
    /// Immediately; the stamp is the caller's `now_s`.
    Unpaced,
    /// At `fps` frames per second on `clock`: frame k is due at t0 + k/fps (t0 the first
    /// grab's time); a late caller gets the frame at once and the schedule restarts from it.
    Paced { fps: f64, clock: Arc<dyn Clock> },
}

impl std::fmt::Debug for Pacing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Pacing::Unpaced => write!(f, "Unpaced"),
            Pacing::Paced { fps, .. } => write!(f, "Paced {{ fps: {fps} }}"),
        }
    }
}

/// Post steps and lighting of the simulated camera.
#[derive(Debug, Clone)]
pub struct SimCameraOptions {
    pub render: RenderParams,
    pub illumination: Illumination,
    /// Gaussian sensor noise σ in grey levels (`None`: no noise).
    pub noise_sigma: Option<f32>,
    /// Seed of the noise.
    pub seed: u64,
    /// JPEG round-trip quality 1..=100 (`None`: raw frames).
    pub jpeg_quality: Option<u8>,
    pub pacing: Pacing,
}

impl Default for SimCameraOptions {
    /// Noise-free, no JPEG, unpaced, default lighting.
    fn default() -> Self {
        Self {
            render: RenderParams::default(),
            illumination: Illumination::default(),
            noise_sigma: None,
            seed: 1,
            jpeg_quality: None,
            pacing: Pacing::Unpaced,
        }
    }
}

/// The simulated camera; see the module docs.
pub struct SimCamera {
    renderer: OmniRenderer,
    world_name: String,
    pose: PoseProvider,
    illumination: Illumination,
    noise: Option<SensorNoise>,
    jpeg: Option<JpegRoundTrip>,
    pacing: Pacing,
    next_due_s: Option<f64>,
    clean: Vec<u8>,
    scratch: Vec<u8>,
    truth: Vec<u8>,
    last_pose: Option<Pose2>,
}

impl SimCamera {
    /// Builds the renderer (the only allocating step; grabs allocate nothing but the JPEG
    /// codec's internals).
    pub fn new(
        rig: &OmniRig,
        world: &World,
        pose: PoseProvider,
        options: SimCameraOptions,
    ) -> Result<Self, SimCameraError> {
        let renderer = OmniRenderer::new(rig, world, options.render.clone())?;
        Self::from_renderer(renderer, world.name(), pose, options)
    }

    /// The camera around a renderer already built for `world_name` (with
    /// `options.render`): lockstep episodes in one world clone one renderer instead of
    /// building its tables each time.
    pub fn from_renderer(
        renderer: OmniRenderer,
        world_name: &str,
        pose: PoseProvider,
        options: SimCameraOptions,
    ) -> Result<Self, SimCameraError> {
        let (w, h) = (renderer.width_px(), renderer.height_px());
        if let Pacing::Paced { fps, .. } = &options.pacing {
            if !(fps.is_finite() && *fps > 0.0) {
                return Err(SimCameraError::Fps(*fps));
            }
        }
        let noise = options
            .noise_sigma
            .map(|s| SensorNoise::new(s, options.seed))
            .transpose()?;
        let jpeg = options
            .jpeg_quality
            .map(|q| JpegRoundTrip::new(w, h, q))
            .transpose()?;
        Ok(Self {
            renderer,
            world_name: world_name.to_string(),
            pose,
            illumination: options.illumination,
            noise,
            jpeg,
            pacing: options.pacing,
            next_due_s: None,
            clean: vec![0; 3 * w * h],
            scratch: vec![0; 3 * w * h],
            truth: vec![0; w * h],
            last_pose: None,
        })
    }

    /// The true floor mask of the last frame (255 floor or marker, 0 elsewhere).
    pub fn truth_mask(&self) -> &[u8] {
        &self.truth
    }

    /// The pose the last frame was rendered from.
    pub fn last_pose(&self) -> Option<Pose2> {
        self.last_pose
    }

    /// Renders (and adds noise to) from now on only the pixels flagged in `wanted` (one
    /// flag per pixel; `None`: all): a lockstep run passes what its perception reads
    /// ([`crate::perception::pipeline::Pipeline::pixels_read`]), which it then sees exactly
    /// as in a full frame. With a JPEG round trip every pixel is rendered (its blocks mix
    /// neighbours).
    pub fn render_only(&mut self, wanted: Option<&[bool]>) {
        let wanted = wanted.filter(|_| self.jpeg.is_none());
        self.renderer.render_only(wanted);
        if let Some(n) = self.noise.as_mut() {
            n.apply_only(wanted);
        }
    }

    /// The renderer, e.g. to change the floor with `set_floor`.
    pub fn renderer_mut(&mut self) -> &mut OmniRenderer {
        &mut self.renderer
    }

    /// Sleeps until the next frame is due; returns the stamp.
    fn wait(&mut self, now_s: f64) -> f64 {
        let Pacing::Paced { fps, clock } = &self.pacing else {
            return now_s;
        };
        let period = 1.0 / fps;
        let mut now = clock.now_s();
        let due = self.next_due_s.unwrap_or(now);
        while now < due {
            // Short sleeps so a clock that is not wall time cannot strand the caller long.
            std::thread::sleep(Duration::from_secs_f64((due - now).min(0.05)));
            now = clock.now_s();
        }
        // A caller more than one period late restarts the schedule from now.
        self.next_due_s = Some(if now - due > period {
            now + period
        } else {
            due + period
        });
        now
    }
}

impl FrameSource for SimCamera {
    fn describe(&self) -> String {
        format!("sim:{}", self.world_name)
    }

    fn size_px(&self) -> (usize, usize) {
        (self.renderer.width_px(), self.renderer.height_px())
    }

    fn grab(&mut self, frame: &mut Frame, now_s: f64) -> Result<Grab, CameraError> {
        let (w, h) = self.size_px();
        check_size(frame, w, h)?;
        let stamp_s = self.wait(now_s);
        let pose = (self.pose)();
        let device = |e: RenderError| CameraError::Device {
            device: format!("sim:{}", self.world_name),
            reason: e.to_string(),
        };
        self.renderer
            .render(&pose, &self.illumination, &mut self.clean, &mut self.truth)
            .map_err(device)?;
        match (&mut self.noise, &mut self.jpeg) {
            (None, None) => frame.rgb.copy_from_slice(&self.clean),
            (Some(n), None) => n.apply(&self.clean, &mut frame.rgb).map_err(device)?,
            (None, Some(j)) => j.apply(&self.clean, &mut frame.rgb).map_err(device)?,
            (Some(n), Some(j)) => {
                n.apply(&self.clean, &mut self.scratch).map_err(device)?;
                j.apply(&self.scratch, &mut frame.rgb).map_err(device)?;
            }
        }
        frame.stamp_s = stamp_s;
        self.last_pose = Some(pose);
        Ok(Grab::Frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use std::path::PathBuf;

    fn rig() -> OmniRig {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480/rig.toml");
        OmniRig::load(&p).unwrap()
    }

    fn world() -> World {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("worlds/corridor_straight.toml");
        World::load(&p).unwrap()
    }

    fn pose(k: usize) -> Pose2 {
        Pose2::new(2.0 + 0.1 * k as f64, 0.2, 0.1 * k as f64)
    }

    /// A provider walking through `pose(0), pose(1), …`.
    fn walking() -> PoseProvider {
        let mut k = 0;
        Box::new(move || {
            k += 1;
            pose(k - 1)
        })
    }

    #[test]
    fn frames_match_the_renderer_with_the_same_noise_seed() {
        let (rig, world) = (rig(), world());
        let opts = SimCameraOptions {
            noise_sigma: Some(2.0),
            seed: 7,
            ..Default::default()
        };
        let mut cam = SimCamera::new(&rig, &world, walking(), opts).unwrap();
        let (w, h) = cam.size_px();
        let mut frame = Frame::new(w, h);
        let mut r = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
        let mut noise = SensorNoise::new(2.0, 7).unwrap();
        let (mut rgb, mut noisy, mut mask) =
            (vec![0; 3 * w * h], vec![0; 3 * w * h], vec![0; w * h]);
        for k in 0..2 {
            assert_eq!(cam.grab(&mut frame, k as f64).unwrap(), Grab::Frame);
            r.render(&pose(k), &Illumination::default(), &mut rgb, &mut mask)
                .unwrap();
            noise.apply(&rgb, &mut noisy).unwrap();
            assert!(frame.rgb == noisy, "frame {k} differs from render + noise");
            assert!(
                cam.truth_mask() == &mask[..],
                "frame {k}: truth mask differs"
            );
            assert_eq!(cam.last_pose(), Some(pose(k)));
        }
    }

    #[test]
    fn unpaced_grabs_are_deterministic_and_stamped_with_the_callers_time() {
        let (rig, world) = (rig(), world());
        let opts = || SimCameraOptions {
            noise_sigma: Some(3.0),
            jpeg_quality: Some(80),
            seed: 3,
            ..Default::default()
        };
        let mut a = SimCamera::new(&rig, &world, walking(), opts()).unwrap();
        let mut b = SimCamera::new(&rig, &world, walking(), opts()).unwrap();
        let (w, h) = a.size_px();
        let (mut fa, mut fb) = (Frame::new(w, h), Frame::new(w, h));
        for (k, t) in [0.0, 0.0667, 0.25].into_iter().enumerate() {
            a.grab(&mut fa, t).unwrap();
            b.grab(&mut fb, t).unwrap();
            assert!(
                fa.rgb == fb.rgb,
                "grab {k}: same poses and seed, different bytes"
            );
            assert_eq!(fa.stamp_s, t);
        }
    }

    #[test]
    fn paced_stamps_follow_the_given_clock() {
        // A simulated clock already past each due time: no sleeping, the stamp is the
        // clock's time (not the caller's `now_s`).
        let (rig, world) = (rig(), world());
        let clock = Arc::new(SimClock::new());
        let opts = SimCameraOptions {
            pacing: Pacing::Paced {
                fps: 10.0,
                clock: clock.clone(),
            },
            ..Default::default()
        };
        let mut cam = SimCamera::new(&rig, &world, fixed_pose(pose(0)), opts).unwrap();
        let (w, h) = cam.size_px();
        let mut f = Frame::new(w, h);
        for t in [1.0, 1.1, 1.25] {
            clock.set(t);
            cam.grab(&mut f, -5.0).unwrap();
            assert_eq!(f.stamp_s, clock.now_s());
        }
    }

    #[test]
    fn a_wrong_frame_size_is_refused_and_a_bad_fps_too() {
        let (rig, world) = (rig(), world());
        let mut cam =
            SimCamera::new(&rig, &world, fixed_pose(pose(0)), Default::default()).unwrap();
        let mut small = Frame::new(320, 240);
        assert!(matches!(
            cam.grab(&mut small, 0.0),
            Err(CameraError::WrongSize { .. })
        ));
        let opts = SimCameraOptions {
            pacing: Pacing::Paced {
                fps: 0.0,
                clock: Arc::new(SimClock::new()),
            },
            ..Default::default()
        };
        assert!(SimCamera::new(&rig, &world, fixed_pose(pose(0)), opts).is_err());
    }
}
