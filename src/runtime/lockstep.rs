//! The lockstep driver: the same [`ControlTick`] as on the robot, stepped together with a
//! [`Plant`] on a simulated clock — no threads, no protocol, deterministic by seed, and far
//! faster than real time (eval, record, benches).
//!
//! Each control period the plant refreshes the robot state (the simulator does it exactly
//! as the robot thread does from SIPs: odometry, the freshest echo of each transducer with
//! the time it was measured) and, with a camera, renders the frame at the true pose; the
//! tick perceives, decides and filters; the plant executes the command for one period.
//! [`SimPlant`] is the simulator; a test can drive the same loop from recorded inputs.

use std::sync::{Arc, Mutex};

use crate::camera::{Frame, FrameSource};
use crate::config::Config;
use crate::decide::Policy;
use crate::geom::Pose2;
use crate::motion::Command;
use crate::omni::OmniRig;
use crate::robot::params::SONAR_COUNT;
use crate::robot::state::RobotState;
use crate::sim::body::{BodyLimits, BodyMotion, RobotBody};
use crate::sim::camera::{shared_pose, SimCamera, SimCameraError, SimCameraOptions};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;

use super::tick::{camera_pipeline, ControlTick, TickError, TickInput, TickOutput, TickParams};

/// What a plant senses for one tick.
#[derive(Debug, Clone, Copy)]
pub struct Sensed<'a> {
    pub frame: Option<&'a Frame>,
    pub true_pose: Option<Pose2>,
}

/// Where a lockstep tick's inputs come from and where its command goes.
pub trait Plant {
    /// Brings `state` up to time `t_s` and returns this tick's frame (if any) and the true
    /// pose (if known).
    fn sense(&mut self, t_s: f64, state: &mut RobotState) -> Sensed<'_>;
    /// Executes `command` for `dt_s`.
    fn act(&mut self, command: &Command, dt_s: f64);
}

/// The simulated camera of a [`SimPlant`], rendering at the true pose.
struct Vision {
    pose: Arc<Mutex<Pose2>>,
    camera: SimCamera,
    frame: Frame,
}

/// The simulator as a plant: a [`SimRobot`] and, optionally, its omni camera.
pub struct SimPlant {
    robot: SimRobot,
    vision: Option<Vision>,
    last_sonar_time_s: [f64; SONAR_COUNT],
}

impl SimPlant {
    pub fn new(world: Arc<World>, start: Pose2, limits: BodyLimits, seed: u64) -> Self {
        let params = SimParams {
            limits,
            ..SimParams::default()
        };
        Self {
            robot: SimRobot::new(world, start, params, seed),
            vision: None,
            last_sonar_time_s: [f64::NEG_INFINITY; SONAR_COUNT],
        }
    }

    pub fn robot(&self) -> &SimRobot {
        &self.robot
    }

    /// The last rendered frame, when the plant has a camera.
    pub fn frame(&self) -> Option<&Frame> {
        self.vision.as_ref().map(|v| &v.frame)
    }
}

impl Plant for SimPlant {
    fn sense(&mut self, t_s: f64, s: &mut RobotState) -> Sensed<'_> {
        s.stamp_s = t_s;
        s.odom_from_robot = self.robot.odometry();
        let (l, r) = self.robot.wheel_velocities_m_s();
        s.v_m_s = 0.5 * (l + r);
        s.w_rad_s = (r - l) / crate::robot::params::WHEEL_BASE_M;
        let (sl, sr) = self.robot.stalled();
        s.stall_left = sl;
        s.stall_right = sr;
        let (bf, br) = self.robot.bumpers();
        s.bumpers_front = bf;
        s.bumpers_rear = br;
        s.motors_enabled = true;
        s.battery_v = self.robot.battery_v();
        for (i, reading) in self.robot.sonar_latest().iter().enumerate() {
            if let Some(rd) = reading {
                if rd.time_s > self.last_sonar_time_s[i] {
                    self.last_sonar_time_s[i] = rd.time_s;
                    s.record_sonar(i, rd.range_m, rd.time_s);
                }
            }
        }
        let true_pose = Some(self.robot.pose());
        let frame = self.vision.as_mut().and_then(|v| {
            *v.pose.lock().unwrap_or_else(|e| e.into_inner()) = self.robot.pose();
            // A failed render is a frame the camera did not deliver.
            v.camera.grab(&mut v.frame, t_s).ok().map(|_| &v.frame)
        });
        Sensed { frame, true_pose }
    }

    fn act(&mut self, command: &Command, dt_s: f64) {
        self.robot.command(BodyMotion::Twist {
            v_m_s: command.v_m_s,
            w_rad_s: command.w_rad_s,
        });
        self.robot.advance(dt_s);
    }
}

/// What a lockstep camera needs that depends only on the rig and the world: the renderer's
/// tables, the perception pipeline and the pixels it reads. Built once per world (about
/// 0.1 s) and cloned by each episode.
#[derive(Clone)]
pub struct CameraKit {
    renderer: crate::sim::render::OmniRenderer,
    pipeline: crate::perception::pipeline::Pipeline,
    pixels_read: Vec<bool>,
}

impl CameraKit {
    pub fn new(
        rig: &OmniRig,
        world: &World,
        render: &crate::sim::render::RenderParams,
    ) -> Result<Self, VisionError> {
        let renderer = crate::sim::render::OmniRenderer::new(rig, world, render.clone())
            .map_err(SimCameraError::from)?;
        let pipeline = camera_pipeline(rig)?;
        let pixels_read = pipeline.pixels_read();
        Ok(Self {
            renderer,
            pipeline,
            pixels_read,
        })
    }
}

/// Why the camera of a lockstep run could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    #[error("camera: {0}")]
    Camera(#[from] SimCameraError),
    #[error(transparent)]
    Tick(#[from] TickError),
}

/// What one lockstep tick did, for traces and reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepTick {
    /// The time after the tick (s).
    pub t_s: f64,
    /// The true pose after the tick.
    pub pose: Pose2,
    pub requested: Command,
    pub sent: Command,
    pub verdict: crate::act::Verdict,
    pub clearance_m: f64,
}

/// One plant under one policy, on the simulated clock.
pub struct Lockstep<P: Policy, W: Plant = SimPlant> {
    plant: W,
    tick: ControlTick<P>,
    state: RobotState,
    control_period_s: f64,
    /// Ticks run so far; the time is `ticks · period`, as the real-time loop's due times.
    ticks: u64,
    t_s: f64,
}

impl<P: Policy> Lockstep<P, SimPlant> {
    /// The simulator at `start` in `world` under `policy`, with the config's limits, safety
    /// layer, control rate and perception parameters (`seed`: the sonar noise).
    pub fn new(config: &Config, world: Arc<World>, start: Pose2, policy: P, seed: u64) -> Self {
        let plant = SimPlant::new(world, start, BodyLimits::from_limits(&config.limits), seed);
        Self::with_plant(config, plant, policy)
    }

    /// Adds the simulated omni camera (rendering at the true pose every control period)
    /// and the run-time perception; the policy then gets the features in its percept. The
    /// camera renders only the pixels the perception reads ([`SimCamera::render_only`]):
    /// the rest of [`Self::frame`] is background.
    pub fn with_camera(
        self,
        rig: &OmniRig,
        options: SimCameraOptions,
    ) -> Result<Self, VisionError> {
        let kit = CameraKit::new(rig, self.plant.robot.world(), &options.render)?;
        self.with_camera_kit(&kit, options)
    }

    /// [`Self::with_camera`] from a kit built once for the world (episodes clone it);
    /// `options.render` must be what the kit was built with.
    pub fn with_camera_kit(
        mut self,
        kit: &CameraKit,
        options: SimCameraOptions,
    ) -> Result<Self, VisionError> {
        let robot = &self.plant.robot;
        let pose = Arc::new(Mutex::new(robot.pose()));
        let mut camera = SimCamera::from_renderer(
            kit.renderer.clone(),
            robot.world().name(),
            shared_pose(pose.clone()),
            options,
        )?;
        let (w, h) = camera.size_px();
        // Only what the perception reads is rendered (a third of the frame): the same
        // features, a third of the rendering and noise work.
        camera.render_only(Some(&kit.pixels_read));
        self.plant.vision = Some(Vision {
            pose,
            camera,
            frame: Frame::new(w, h),
        });
        self.tick = self.tick.with_pipeline(kit.pipeline.clone());
        Ok(self)
    }

    pub fn robot(&self) -> &SimRobot {
        self.plant.robot()
    }

    /// The last frame, when the run has a camera.
    pub fn frame(&self) -> Option<&Frame> {
        self.plant.frame()
    }

    /// Runs for `duration_s`, calling `on_tick` after every control period.
    pub fn run_for(&mut self, duration_s: f64, mut on_tick: impl FnMut(&LockstepTick)) {
        let n = (duration_s / self.control_period_s).round() as usize;
        for _ in 0..n {
            let t = self.tick();
            on_tick(&t);
        }
    }

    /// Runs one control period and reports it with the simulator's truth.
    pub fn tick(&mut self) -> LockstepTick {
        let out = self.step();
        let robot = self.plant.robot();
        LockstepTick {
            t_s: self.t_s,
            pose: robot.pose(),
            requested: out.requested,
            sent: out.safe.command,
            verdict: out.safe.verdict,
            clearance_m: robot.clearance_m(),
        }
    }
}

impl<P: Policy, W: Plant> Lockstep<P, W> {
    /// Any plant under `policy` with the config's tick (no camera: see
    /// [`Lockstep::with_pipeline`]).
    pub fn with_plant(config: &Config, plant: W, policy: P) -> Self {
        Self {
            plant,
            tick: ControlTick::new(TickParams::from_config(config), None, policy),
            state: RobotState::default(),
            control_period_s: config.control_period_s(),
            ticks: 0,
            t_s: 0.0,
        }
    }

    /// Bypasses the safety layer: behavior evaluation only, never on a robot.
    pub fn without_safety(mut self) -> Self {
        self.tick = self.tick.without_safety();
        self
    }

    /// Classifies each perceived frame's scenario with `stage` (from
    /// [`crate::runtime::tick::scenario_stage`] of the config).
    pub fn with_scenario(mut self, stage: Option<crate::decide::scenario::ScenarioStage>) -> Self {
        self.tick = self.tick.with_scenario(stage);
        self
    }

    /// Perceives the plant's frames with `pipeline`.
    pub fn with_pipeline(mut self, pipeline: crate::perception::pipeline::Pipeline) -> Self {
        self.tick = self.tick.with_pipeline(pipeline);
        self
    }

    /// Senses, runs the tick, and lets the plant act for one control period.
    pub fn step(&mut self) -> TickOutput {
        let sensed = self.plant.sense(self.t_s, &mut self.state);
        let out = self.tick.step(&TickInput {
            now_s: self.t_s,
            state: &self.state,
            frame: sensed.frame,
            true_pose: sensed.true_pose,
        });
        self.plant.act(&out.safe.command, self.control_period_s);
        self.ticks += 1;
        self.t_s = self.ticks as f64 * self.control_period_s;
        out
    }

    pub fn plant(&self) -> &W {
        &self.plant
    }
    /// The control tick (its percept, pipeline, safety layer and policy).
    pub fn control_tick(&self) -> &ControlTick<P> {
        &self.tick
    }
    pub fn percept(&self) -> &crate::decide::Percept {
        self.tick.percept()
    }
    pub fn policy(&self) -> &P {
        self.tick.policy()
    }
    pub fn policy_mut(&mut self) -> &mut P {
        self.tick.policy_mut()
    }
    pub fn state(&self) -> &RobotState {
        &self.state
    }
    pub fn time_s(&self) -> f64 {
        self.t_s
    }
}
