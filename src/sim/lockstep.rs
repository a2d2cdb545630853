//! The lockstep episode harness: the simulator, the same `Controller::step` and the same
//! safety layer as on the robot, stepped together on a simulated clock — no threads, no
//! protocol, deterministic by seed, and far faster than real time.
//!
//! Each control period it refreshes a `RobotState` from the simulated body exactly as the
//! robot thread does from SIPs (odometry, the freshest echo of each transducer with the time
//! it was measured), with a camera ([`Lockstep::with_camera`]) renders the frame at the true
//! pose and runs the run-time perception `Pipeline` on it, asks the policy for a command,
//! passes it through the safety layer (unless this run measures a behavior on its own), and
//! advances the physics.
//!
//! The policy sees what the robot would see (`Percept`, `RobotState`, the time) and, for
//! scripted teachers only, the simulator's true pose ([`PolicyInput::true_pose`]); the
//! `Controller` ignores it.

use std::sync::{Arc, Mutex};

use crate::act::{SafetyLayer, SafetyParams, Verdict};
use crate::camera::sim::{shared_pose, SimCamera, SimCameraError, SimCameraOptions};
use crate::camera::{Frame, FrameSource};
use crate::decide::{Command, Controller, Percept};
use crate::geom::Pose2;
use crate::omni::{LutParams, OmniLut, OmniRig};
use crate::perception::features::FeatureParams;
use crate::perception::pipeline::{floor_seed, Pipeline};
use crate::perception::segment::SegmentParams;
use crate::robot::params::SONAR_COUNT;
use crate::robot::state::RobotState;
use crate::sim::body::{BodyLimits, BodyMotion, RobotBody};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;

/// What a policy is given each tick.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    pub percept: &'a Percept,
    pub state: &'a RobotState,
    pub t_s: f64,
    /// The simulator's true pose: for scripted teachers and diagnostics, never for a
    /// behavior that should run on a robot.
    pub true_pose: Pose2,
}

/// Anything that turns what is perceived into a command: the `Controller`, a scripted
/// teacher, or a closure of the robot state in tests and benches.
pub trait Policy {
    fn command(&mut self, input: &PolicyInput) -> Command;
}

impl Policy for Controller {
    fn command(&mut self, input: &PolicyInput) -> Command {
        self.step(input.percept, input.state, input.t_s)
    }
}

impl Policy for Box<dyn Policy> {
    fn command(&mut self, input: &PolicyInput) -> Command {
        (**self).command(input)
    }
}

impl<F: FnMut(&RobotState, f64) -> Command> Policy for F {
    fn command(&mut self, input: &PolicyInput) -> Command {
        self(input.state, input.t_s)
    }
}

/// The simulated camera and the perception stage of a lockstep run.
struct Vision {
    pose: Arc<Mutex<Pose2>>,
    camera: SimCamera,
    frame: Frame,
    pipeline: Pipeline,
    /// The previous command's turn direction for the turn-flag feature (−1 left, +1 right).
    turn_flag: i8,
}

/// Why the camera could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    #[error("camera: {0}")]
    Camera(#[from] SimCameraError),
    #[error("lookup tables: {0}")]
    Lut(#[from] crate::omni::LutError),
    #[error("perception: {0}")]
    Pipeline(#[from] crate::perception::pipeline::PipelineError),
}

/// Sonar echoes older than this do not seed the floor model (s).
const SEED_MAX_SONAR_AGE_S: f64 = 1.0;
/// The seed strip ahead is never assumed free beyond this (m).
const SEED_MAX_FREE_AHEAD_M: f64 = 3.0;
/// |ω| above this sets the turn flag (rad/s).
const TURN_FLAG_MIN_W_RAD_S: f64 = 0.05;

/// What one control tick did, for traces and reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub t_s: f64,
    pub pose: Pose2,
    pub requested: Command,
    pub sent: Command,
    pub verdict: Verdict,
    pub clearance_m: f64,
}

/// One simulated robot under one policy.
pub struct Lockstep<P: Policy> {
    robot: SimRobot,
    policy: P,
    safety: Option<SafetyLayer>,
    state: RobotState,
    percept: Percept,
    vision: Option<Vision>,
    control_period_s: f64,
    t_s: f64,
    last_sonar_time_s: [f64; SONAR_COUNT],
}

impl<P: Policy> Lockstep<P> {
    /// `safety = None` bypasses the safety layer (behavior evaluation only; never on a robot).
    pub fn new(
        world: Arc<World>,
        start: Pose2,
        limits: BodyLimits,
        policy: P,
        safety: Option<SafetyParams>,
        control_period_s: f64,
        seed: u64,
    ) -> Self {
        let params = SimParams {
            limits,
            ..SimParams::default()
        };
        let robot = SimRobot::new(world, start, params, seed);
        Self {
            robot,
            policy,
            safety: safety.map(SafetyLayer::new),
            state: RobotState::default(),
            percept: Percept::default(),
            vision: None,
            control_period_s,
            t_s: 0.0,
            last_sonar_time_s: [f64::NEG_INFINITY; SONAR_COUNT],
        }
    }

    /// Adds the simulated omni camera (rendering at the true pose every control period) and
    /// the run-time perception stage; the policy then gets the features in its percept.
    pub fn with_camera(
        mut self,
        rig: &OmniRig,
        options: SimCameraOptions,
        segment: SegmentParams,
        features: &FeatureParams,
    ) -> Result<Self, VisionError> {
        let pose = Arc::new(Mutex::new(self.robot.pose()));
        let camera = SimCamera::new(rig, self.robot.world(), shared_pose(pose.clone()), options)?;
        let lut = OmniLut::new(rig, LutParams::default())?;
        let (w, h) = (lut.width_px(), lut.height_px());
        let pipeline = Pipeline::new(rig, lut, segment, features)?;
        self.vision = Some(Vision {
            pose,
            camera,
            frame: Frame::new(w, h),
            pipeline,
            turn_flag: 0,
        });
        Ok(self)
    }

    /// The perception stage, when the run has a camera.
    pub fn pipeline(&self) -> Option<&Pipeline> {
        self.vision.as_ref().map(|v| &v.pipeline)
    }

    /// The last frame, when the run has a camera.
    pub fn frame(&self) -> Option<&Frame> {
        self.vision.as_ref().map(|v| &v.frame)
    }

    /// The last percept given to the policy.
    pub fn percept(&self) -> &Percept {
        &self.percept
    }

    pub fn policy(&self) -> &P {
        &self.policy
    }
    pub fn policy_mut(&mut self) -> &mut P {
        &mut self.policy
    }

    pub fn robot(&self) -> &SimRobot {
        &self.robot
    }
    pub fn safety(&self) -> Option<&SafetyLayer> {
        self.safety.as_ref()
    }
    pub fn state(&self) -> &RobotState {
        &self.state
    }
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    fn refresh_state(&mut self) {
        let s = &mut self.state;
        s.stamp_s = self.t_s;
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
    }

    /// Renders and perceives the frame at the true pose (a perception error leaves the
    /// percept without features, as a failed frame does on the robot).
    fn perceive(&mut self) {
        let Some(v) = self.vision.as_mut() else {
            return;
        };
        *v.pose.lock().unwrap_or_else(|e| e.into_inner()) = self.robot.pose();
        let grabbed = v.camera.grab(&mut v.frame, self.t_s).is_ok();
        let seed = floor_seed(
            &self.state,
            self.t_s,
            SEED_MAX_SONAR_AGE_S,
            SEED_MAX_FREE_AHEAD_M,
        );
        self.percept.frame_stamp_s = Some(self.t_s);
        self.percept.features = if grabbed {
            v.pipeline
                .process(&v.frame, &seed, v.turn_flag)
                .ok()
                .copied()
        } else {
            None
        };
    }

    /// Runs one control period: sense, decide, filter, act, advance the physics.
    pub fn tick(&mut self) -> Tick {
        self.refresh_state();
        self.perceive();
        let input = PolicyInput {
            percept: &self.percept,
            state: &self.state,
            t_s: self.t_s,
            true_pose: self.robot.pose(),
        };
        let requested = self.policy.command(&input);
        let (sent, verdict) = match self.safety.as_mut() {
            Some(layer) => {
                let out = layer.filter(requested, self.t_s, &self.state, self.t_s);
                (out.command, out.verdict)
            }
            None => (requested, Verdict::Clear),
        };
        if let Some(v) = self.vision.as_mut() {
            v.turn_flag = if sent.w_rad_s > TURN_FLAG_MIN_W_RAD_S {
                -1
            } else if sent.w_rad_s < -TURN_FLAG_MIN_W_RAD_S {
                1
            } else {
                v.turn_flag
            };
        }
        self.robot.command(BodyMotion::Twist {
            v_m_s: sent.v_m_s,
            w_rad_s: sent.w_rad_s,
        });
        self.robot.advance(self.control_period_s);
        self.t_s += self.control_period_s;
        Tick {
            t_s: self.t_s,
            pose: self.robot.pose(),
            requested,
            sent,
            verdict,
            clearance_m: self.robot.clearance_m(),
        }
    }

    /// Runs for `duration_s`, calling `on_tick` after every control period.
    pub fn run_for(&mut self, duration_s: f64, mut on_tick: impl FnMut(&Tick)) {
        let n = (duration_s / self.control_period_s).round() as usize;
        for _ in 0..n {
            let t = self.tick();
            on_tick(&t);
        }
    }
}
