//! The one control tick: perceive the newest frame (seeded by the newest sonar), decide,
//! pass the safety layer. The real-time control thread ([`super::control`]) and the
//! lockstep driver ([`super::lockstep`]: eval, record, benches) both call
//! [`ControlTick::step`] on a tick built by [`ControlTick::new`] from the behavior-set
//! config, so what `eval` measures is what `run` does (`tests/tick.rs` feeds both drivers
//! the same SIPs and frames and compares the commands bit for bit).
//!
//! - Perception runs only on a frame that arrived since the last tick; the percept keeps the
//!   last frame's stamp, and once that frame is older than `camera.max_frame_age_ms` (a
//!   stalled camera) or failed to perceive, the percept has no features: the controller
//!   never acts on old features.
//! - The floor seed is [`floor_seed`] of the tick's robot state: echoes younger than
//!   `safety.max_sonar_age_ms`, the free strip ahead capped at `camera.max_free_ahead_m`.
//! - The turn flag (a feature: θsafe breaks ties towards it) comes from the command the
//!   safety layer let through last tick, i.e. what the robot executed: −1 left when
//!   ω > 0.05 rad/s, +1 right when ω < −0.05 rad/s; a straighter command keeps the last
//!   flag, so the tie-break keeps to the side the robot last turned to (0 before any turn).
//! - The policy is told how long the safety layer has been holding the robot
//!   ([`PolicyInput::held_s`], from [`held_motion`] on this tick's own safety verdicts), so
//!   a learned set can hand over to its escape instead of asking to go on forever, and how
//!   far the layer would let it drive straight ahead after its last verdict
//!   ([`PolicyInput::clear_ahead_m`]), so the escape goes on only where the sonar agrees.
//! - Safety here uses the tick's state; on the robot the robot thread filters the result
//!   again at SIP rate with the freshest sonar, which stays the last word.
//!
//! - With a scenario classifier (`[scenario]` in the config) every perceived frame is
//!   classified after its features (and PCA projection): `percept.scenario` holds the
//!   label after hysteresis and the probabilities; it is cleared with the features.
//!
//! `step` allocates nothing (`tests/alloc.rs`); each stage has a trace span.

use std::time::Instant;

use crate::act::{SafeCommand, SafetyLayer, SafetyParams, Verdict};
use crate::camera::Frame;
use crate::config::Config;
use crate::decide::scenario::{ScenarioStage, ScenarioStageError};
use crate::decide::{Percept, Policy, PolicyInput};
use crate::geom::Pose2;
use crate::motion::Command;
use crate::omni::{LutParams, OmniLut, OmniRig};
use crate::perception::features::FeatureParams;
use crate::perception::pca::Pca;
use crate::perception::pipeline::{floor_seed, Pipeline, PipelineError};
use crate::perception::segment::SegmentParams;
use crate::robot::state::RobotState;

/// |ω| above this sets the turn flag (rad/s).
pub const TURN_FLAG_MIN_W_RAD_S: f64 = 0.05;

/// Whether the safety layer held the motion asked for: the policy asked to move
/// (|v| ≥ 0.02 m/s) and the layer cut it to under a quarter or to a crawl under 0.05 m/s
/// (a crawl asked for and let through is not held), or asked to turn in place
/// (|ω| ≥ 0.05 rad/s) and got under a quarter of the turn.
pub fn held_motion(requested: Command, safe: Command) -> bool {
    let (v, w) = (requested.v_m_s.abs(), requested.w_rad_s.abs());
    if v >= 0.02 {
        let got = safe.v_m_s.abs();
        got < v - 1e-9 && got < (0.25 * v).max(0.05)
    } else {
        w >= 0.05 && safe.w_rad_s.abs() < 0.25 * w
    }
}

/// The tick's parameters, all from the behavior-set config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickParams {
    /// Features of a frame older than this are withheld (s).
    pub max_frame_age_s: f64,
    /// Echoes older than this do not seed the floor model (s).
    pub seed_max_sonar_age_s: f64,
    /// Cap of the free floor ahead that seeds the floor model (m).
    pub max_free_ahead_m: f64,
    /// `None`: no safety layer (the lockstep evaluator measuring a behavior alone).
    pub safety: Option<SafetyParams>,
}

impl TickParams {
    pub fn from_config(config: &Config) -> Self {
        Self {
            max_frame_age_s: config.camera.max_frame_age_s,
            seed_max_sonar_age_s: config.safety.max_sonar_age_s,
            max_free_ahead_m: config.camera.max_free_ahead_m,
            safety: Some(config.safety),
        }
    }
}

/// What one tick is given.
#[derive(Debug, Clone, Copy)]
pub struct TickInput<'a> {
    /// The tick's time on the run's clock (s).
    pub now_s: f64,
    /// The newest robot state.
    pub state: &'a RobotState,
    /// A frame that arrived since the last tick, if any.
    pub frame: Option<&'a Frame>,
    /// The simulator's true pose, for scripted teachers only (`None` on a robot).
    pub true_pose: Option<Pose2>,
}

/// What one tick decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The policy's command.
    pub requested: Command,
    /// What the safety layer let through, and why it differs.
    pub safe: SafeCommand,
    /// This tick perceived a new frame successfully.
    pub perceived: bool,
    /// How long each stage took (wall time; for reports only, never for decisions).
    pub times: StageTimes,
}

/// Wall time of each stage of one tick (µs); 0 for a stage that did not run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageTimes {
    pub perceive_us: f64,
    pub decide_us: f64,
    pub safety_us: f64,
}

/// What the ticks measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct TickStats {
    pub ticks: u64,
    /// Frames run through the perception pipeline.
    pub frames_perceived: u64,
    /// Frames the pipeline refused (each one leaves the percept without features).
    pub perception_errors: u64,
    pub first_perception_error: Option<String>,
    /// Ticks with a camera whose percept had no features (no frame yet, stale, or failed).
    pub ticks_without_features: u64,
    /// Longest perception of a frame (µs).
    pub max_perceive_us: f64,
    /// Longest policy decision (µs).
    pub max_step_us: f64,
}

/// Why a tick could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TickError {
    #[error("lookup tables: {0}")]
    Lut(#[from] crate::omni::LutError),
    #[error("perception: {0}")]
    Pipeline(#[from] PipelineError),
    #[error("{0}")]
    Scenario(#[from] ScenarioStageError),
}

/// The config's scenario classifier, loaded and checked (`None` without `[scenario]`).
pub fn scenario_stage(config: &Config) -> Result<Option<ScenarioStage>, TickError> {
    match &config.scenario {
        None => Ok(None),
        Some(s) => Ok(Some(ScenarioStage::load(&s.model, s.hysteresis_frames)?)),
    }
}

/// The one PCA the pipeline projects onto for the scenario classifier and the policy, and
/// how many components (the more either reads); refused when they name different PCAs.
pub fn perception_pca<'a>(
    scenario: Option<&'a ScenarioStage>,
    policy: Option<(&'a Pca, usize)>,
) -> Result<Option<(&'a Pca, usize)>, String> {
    match (scenario.and_then(|s| s.pca()), policy) {
        (Some((a, ka)), Some((b, kb))) if a == b => Ok(Some((a, ka.max(kb)))),
        (Some(_), Some(_)) => Err(
            "the scenario classifier and the behaviors read the components of different PCA \
             models; the pipeline projects onto one (train both on the same PCA file)"
                .into(),
        ),
        (a, b) => Ok(a.or(b)),
    }
}

/// The perception pipeline of a run's camera, from its calibration.
pub fn camera_pipeline(rig: &OmniRig) -> Result<Pipeline, TickError> {
    let lut = OmniLut::new(rig, LutParams::default())?;
    Ok(Pipeline::new(
        rig,
        lut,
        SegmentParams::default(),
        &FeatureParams::default(),
    )?)
}

/// Perceive → decide → safety, with its state between ticks.
pub struct ControlTick<P: Policy> {
    params: TickParams,
    pipeline: Option<Pipeline>,
    scenario: Option<ScenarioStage>,
    policy: P,
    safety: Option<SafetyLayer>,
    percept: Percept,
    turn_flag: i8,
    /// Since when the safety layer has held the motion asked for (s).
    held_since_s: Option<f64>,
    /// How far the safety layer would let the robot drive straight ahead after the last
    /// verdict (m; +∞ beyond [`CLEAR_AHEAD_HORIZON_M`] or without a layer).
    clear_ahead_m: f64,
    stats: TickStats,
}

/// The straight-ahead clearance the policy is told ([`PolicyInput::clear_ahead_m`]) is
/// searched this far (m): a little beyond the escape's go threshold, which is all it is
/// compared against, so the search stays short.
pub const CLEAR_AHEAD_HORIZON_M: f64 = crate::decide::escape::GO_CLEAR_M + 0.05;

impl<P: Policy> ControlTick<P> {
    /// A tick deciding with `policy`; `pipeline` perceives the frames of a run with a
    /// camera (`None`: no camera, the percept never has features).
    pub fn new(params: TickParams, pipeline: Option<Pipeline>, policy: P) -> Self {
        let mut tick = Self {
            safety: params.safety.map(SafetyLayer::new),
            params,
            pipeline,
            scenario: None,
            policy,
            percept: Percept::default(),
            turn_flag: 0,
            held_since_s: None,
            clear_ahead_m: f64::INFINITY,
            stats: TickStats::default(),
        };
        tick.attach_pca();
        tick
    }

    /// The same tick perceiving with `pipeline` (projecting onto the set's PCA when the
    /// scenario classifier or a behavior reads components).
    pub fn with_pipeline(mut self, pipeline: Pipeline) -> Self {
        self.pipeline = Some(pipeline);
        self.attach_pca();
        self
    }

    /// The same tick classifying every perceived frame's scenario with `stage`.
    pub fn with_scenario(mut self, stage: Option<ScenarioStage>) -> Self {
        self.scenario = stage;
        self.attach_pca();
        self
    }

    fn attach_pca(&mut self) {
        let Some(p) = self.pipeline.as_mut() else {
            return;
        };
        match perception_pca(self.scenario.as_ref(), self.policy.pca()) {
            // The loads checked k against the models; a grid mismatch leaves the
            // projection empty (components read as NaN: the networks on them stand still).
            Ok(Some((pca, k))) => {
                if let Err(e) = p.set_pca(pca.clone(), k) {
                    tracing::warn!("PCA not projected: {e}");
                }
            }
            Ok(None) => {}
            // The preflight refuses this before a run; a tick built anyway projects
            // nothing, and the networks on components stand still.
            Err(e) => tracing::error!("PCA not projected: {e}"),
        }
    }

    /// The scenario stage, when the set has one.
    pub fn scenario(&self) -> Option<&ScenarioStage> {
        self.scenario.as_ref()
    }

    /// The same tick without the safety layer: behavior evaluation in lockstep only, never
    /// on a robot.
    pub fn without_safety(mut self) -> Self {
        self.params.safety = None;
        self.safety = None;
        self
    }

    /// Runs one tick. Allocates nothing (but for the text of the first perception error).
    pub fn step(&mut self, input: &TickInput) -> TickOutput {
        let _tick = tracing::trace_span!("tick", t_s = input.now_s).entered();
        self.stats.ticks += 1;
        let t_perceive = Instant::now();
        let perceived = self.perceive(input);
        let perceive_us = if input.frame.is_some() && self.pipeline.is_some() {
            t_perceive.elapsed().as_secs_f64() * 1e6
        } else {
            0.0
        };
        let t0 = Instant::now();
        let requested = {
            let _decide = tracing::trace_span!("decide").entered();
            self.policy.command(&PolicyInput {
                percept: &self.percept,
                state: input.state,
                t_s: input.now_s,
                true_pose: input.true_pose,
                held_s: self.held_since_s.map_or(0.0, |s| input.now_s - s),
                clear_ahead_m: self.clear_ahead_m,
            })
        };
        let step_us = t0.elapsed().as_secs_f64() * 1e6;
        self.stats.max_step_us = self.stats.max_step_us.max(step_us);
        let t_safety = Instant::now();
        let safe = match self.safety.as_mut() {
            Some(layer) => {
                let _safety = tracing::trace_span!("safety").entered();
                let issued_s = self.policy.issued_s(input.now_s);
                let safe = layer.filter(requested, issued_s, input.state, input.now_s);
                self.clear_ahead_m = layer.free_travel_m(0.0, 1.0, CLEAR_AHEAD_HORIZON_M);
                safe
            }
            None => SafeCommand {
                command: requested,
                verdict: Verdict::Clear,
                free_travel_m: f64::INFINITY,
            },
        };
        self.held_since_s = if held_motion(requested, safe.command) {
            self.held_since_s.or(Some(input.now_s))
        } else {
            None
        };
        let w = safe.command.w_rad_s;
        if w > TURN_FLAG_MIN_W_RAD_S {
            self.turn_flag = -1;
        } else if w < -TURN_FLAG_MIN_W_RAD_S {
            self.turn_flag = 1;
        }
        TickOutput {
            requested,
            safe,
            perceived,
            times: StageTimes {
                perceive_us,
                decide_us: step_us,
                safety_us: t_safety.elapsed().as_secs_f64() * 1e6,
            },
        }
    }

    /// Perceives the new frame, if any, then withholds stale features. True when a new
    /// frame was perceived.
    fn perceive(&mut self, input: &TickInput) -> bool {
        let Some(pipeline) = self.pipeline.as_mut() else {
            return false;
        };
        let mut perceived = false;
        if let Some(frame) = input.frame {
            let _perceive = tracing::trace_span!("perceive", seq = frame.seq).entered();
            let seed = floor_seed(
                input.state,
                input.now_s,
                self.params.seed_max_sonar_age_s,
                self.params.max_free_ahead_m,
            );
            let t0 = Instant::now();
            let result = pipeline.process(frame, &seed, self.turn_flag);
            let us = t0.elapsed().as_secs_f64() * 1e6;
            self.stats.max_perceive_us = self.stats.max_perceive_us.max(us);
            self.percept.frame_stamp_s = Some(frame.stamp_s);
            match result.copied() {
                Ok(features) => {
                    self.stats.frames_perceived += 1;
                    self.percept.features = Some(features);
                    self.percept.scenario = self
                        .scenario
                        .as_mut()
                        .map(|s| s.classify(&features, pipeline.projection()));
                    perceived = true;
                }
                Err(e) => {
                    self.percept.scenario = None;
                    self.stats.perception_errors += 1;
                    if self.stats.first_perception_error.is_none() {
                        self.stats.first_perception_error = Some(e.to_string());
                    }
                    self.percept.features = None;
                }
            }
        }
        if self
            .percept
            .frame_stamp_s
            .is_none_or(|s| input.now_s - s > self.params.max_frame_age_s)
        {
            self.percept.features = None;
            self.percept.scenario = None;
        }
        if self.percept.features.is_none() {
            self.stats.ticks_without_features += 1;
        }
        perceived
    }

    /// The percept the policy was given last.
    pub fn percept(&self) -> &Percept {
        &self.percept
    }
    /// The perception stage, when the run has a camera.
    pub fn pipeline(&self) -> Option<&Pipeline> {
        self.pipeline.as_ref()
    }
    pub fn policy(&self) -> &P {
        &self.policy
    }
    pub fn policy_mut(&mut self) -> &mut P {
        &mut self.policy
    }
    pub fn safety(&self) -> Option<&SafetyLayer> {
        self.safety.as_ref()
    }
    pub fn params(&self) -> &TickParams {
        &self.params
    }
    pub fn stats(&self) -> &TickStats {
        &self.stats
    }
    /// The turn flag the next frame is perceived with.
    pub fn turn_flag(&self) -> i8 {
        self.turn_flag
    }
}
