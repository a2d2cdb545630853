//! The behavior-set config (TOML): which robot to talk to, the velocity and acceleration
//! limits, the safety parameters and the behaviors to run.
//!
//! Raw serde structs (`deny_unknown_fields`, so a misspelt key is an error, not a silent
//! default) are resolved into a validated `Config`. Every error names the file, the key
//! path, the offending value and what is allowed. `omnipilot run --print-default-config`
//! prints `DEFAULT_CONFIG_TOML`, a complete annotated example.
//!
//! The optional `[camera]` section (absent from the shipped sonar-only `wander.toml`):
//!
//! ```toml
//! [camera]
//! source = "auto"     # auto | none | sim | sim:WORLD | v4l:DEVICE[,WxH][,yuyv|mjpeg][,FPSfps] | replay:FILE.mcap
//! calib = "../calib/sim_omni_640x480/rig.toml"   # the rig (OCamCalib calib_results.txt + mounting)
//! fps = 15.0                 # simulated camera rate and the V4L2 request
//! format = "mjpeg"           # V4L2 pixel format: yuyv or mjpeg (size = the calibration's)
//! max_frame_age_ms = 500     # older frames leave the percept without features
//! record_image_hz = 5.0      # /camera/image and /perception/floor_mask rate in run.mcap; 0 = none
//! jpeg_quality = 85          # of the recorded frames, 1..=100
//! max_free_ahead_m = 1.5     # cap of the sonar-verified free floor that seeds segmentation
//! ```
//!
//! `auto` is `sim` when the robot is the in-process simulator and a behavior reads visual
//! features, else `none` (the sonar wander reads none, so `make run` has no camera unless
//! asked: `--camera sim`).
//!
//! The optional `[scenario]` section puts the scenario classifier into every perceived
//! frame (thesis §5.1; the label and the class probabilities go into the percept, the
//! recording and `perceive --json`):
//!
//! ```toml
//! [scenario]
//! model = "scenario_rf.json"   # a scenario_classifier file (omnipilot train scenario)
//! hysteresis_frames = 3        # a new label must win this many frames in a row (1..=100)
//! ```
//!
//! `[limits]` may not exceed the P3-DX firmware's (`Limits::FIRMWARE`: 1.5 m/s, 300 °/s,
//! 0.3 m/s², 100 °/s²) and `[safety]` may not go below the safety layer's floors nor above
//! its ceilings (`act::safety`, the README's Safety section has the reasons); a value
//! beyond them is refused with its allowed range rather than clamped, so what a config
//! says is what runs.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::act::safety::{
    MAX_COMMAND_AGE_S, MAX_SONAR_AGE_S, MAX_STATE_AGE_S, MIN_HARD_STOP_DISTANCE_M, MIN_MARGIN_M,
    MIN_SONAR_CONE_HALF_DEG, MIN_STOP_TIME_S,
};
use crate::act::SafetyParams;
use crate::camera::spec::{CameraSpec, PixelFormat};
use crate::decide::coordinate::{CoordinationParams, Mode};
use crate::decide::wander::WanderParams;
use crate::decide::{BehaviorConfig, LearnedBehaviorConfig, LearnedSet};
use crate::perception::features::Feature;
use crate::robot::limits::Limits;
use crate::robot::transport::RobotEndpoint;
use crate::scenario::Scenario;
use crate::task::Task;

/// A complete, commented behavior set: what `--print-default-config` prints.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../models/wander.toml");

/// Errors of reading a config; each names the key and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {key}: {message}")]
    Parse {
        file: String,
        key: String,
        message: String,
    },
    #[error("{file}: {key} = {value} is not allowed: {allowed}")]
    Invalid {
        file: String,
        key: String,
        value: String,
        allowed: String,
    },
}

/// Where the robot is.
#[derive(Debug, Clone, PartialEq)]
pub enum Connection {
    /// The in-process simulator, spoken to over a pseudo-terminal pair.
    Sim,
    /// A robot endpoint: `serial:/dev/ttyUSB0[@9600]` or `tcp:HOST:PORT`.
    Endpoint(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotSection {
    pub connection: Connection,
    /// Switch the serial link to this baud rate after the handshake (HOSTBAUD).
    pub host_baud: Option<u32>,
    /// No valid SIP for this long means the link is lost (s).
    pub link_timeout_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SimSection {
    /// The world file (TOML or ARIA `.map`), resolved against the config's folder.
    pub world: PathBuf,
    /// Name of the world's start pose to use; the first one if absent.
    pub start: Option<String>,
    pub seed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlSection {
    pub rate_hz: f64,
    /// Seed of every random choice a behavior makes.
    pub seed: u64,
}

/// The camera: where frames come from, the calibration, and how they are perceived and
/// recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSection {
    /// `None` = auto (see the module docs).
    pub source: Option<CameraSpec>,
    /// The rig file (`rig.toml`), resolved against the config's folder.
    pub calib: PathBuf,
    pub fps: f64,
    /// V4L2 pixel format (unless the source names one).
    pub format: PixelFormat,
    /// A frame older than this leaves `Percept::features` empty (s).
    pub max_frame_age_s: f64,
    /// Rate of recorded images (Hz); 0 records none (features are recorded anyway).
    pub record_image_hz: f64,
    pub jpeg_quality: u8,
    /// Cap of the free floor ahead that seeds the floor model (m).
    pub max_free_ahead_m: f64,
}

/// The run-time scenario classifier.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioSection {
    /// The classifier file, resolved against the config's folder.
    pub model: PathBuf,
    /// Frames a new label must win in a row before the percept's label changes.
    pub hysteresis_frames: u32,
}

/// A validated behavior set.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub name: String,
    /// Where the config was read from (for messages); `<default>` for the built-in one.
    pub source: String,
    /// The TOML text it was parsed from (stored with every run's recording).
    pub text: String,
    pub robot: RobotSection,
    pub sim: SimSection,
    pub limits: Limits,
    pub safety: SafetyParams,
    pub control: ControlSection,
    pub camera: CameraSection,
    pub behavior: BehaviorConfig,
    /// The scenario classifier, if the set has one.
    pub scenario: Option<ScenarioSection>,
}

// ---- raw file structs ----

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    name: String,
    #[serde(default)]
    robot: RawRobot,
    #[serde(default)]
    sim: RawSim,
    #[serde(default)]
    limits: Limits,
    #[serde(default)]
    safety: RawSafety,
    #[serde(default)]
    control: RawControl,
    #[serde(default)]
    coordination: RawCoordination,
    #[serde(default)]
    camera: RawCamera,
    scenario: Option<RawScenario>,
    behaviors: Vec<RawBehavior>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    model: String,
    #[serde(default = "default_hysteresis_frames")]
    hysteresis_frames: i64,
}

fn default_hysteresis_frames() -> i64 {
    3
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawCoordination {
    mode: String,
    obstacle_feature: String,
    critical_m: f64,
    safe_m: f64,
    homing_far_m: f64,
    homing_close_m: f64,
    homing_near_m: f64,
    max_feature_age_ms: f64,
    blocked_after_ms: f64,
}

impl Default for RawCoordination {
    fn default() -> Self {
        let d = CoordinationParams::default();
        Self {
            mode: "arbitration".into(),
            obstacle_feature: d.obstacle_feature.name().into(),
            critical_m: d.critical_m,
            safe_m: d.safe_m,
            homing_far_m: d.homing_far_m,
            homing_close_m: d.homing_close_m,
            homing_near_m: d.homing_near_m,
            max_feature_age_ms: 500.0,
            blocked_after_ms: d.blocked_after_s * 1e3,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawCamera {
    source: String,
    calib: String,
    fps: f64,
    format: String,
    max_frame_age_ms: f64,
    record_image_hz: f64,
    jpeg_quality: i64,
    max_free_ahead_m: f64,
}

impl Default for RawCamera {
    fn default() -> Self {
        Self {
            source: "auto".into(),
            calib: "../calib/sim_omni_640x480/rig.toml".into(),
            fps: 15.0,
            format: "mjpeg".into(),
            max_frame_age_ms: 500.0,
            record_image_hz: 5.0,
            jpeg_quality: 85,
            max_free_ahead_m: 1.5,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLearned {
    /// The label a `kind = "scenario"` behavior is chosen by (only that kind has one).
    scenario: Option<String>,
    model: String,
    speed_model: Option<String>,
    #[serde(default = "default_cruise_v_m_s")]
    cruise_v_m_s: f64,
}

fn default_cruise_v_m_s() -> f64 {
    0.3
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawRobot {
    connection: String,
    host_baud: Option<u32>,
    link_timeout_ms: f64,
}

impl Default for RawRobot {
    fn default() -> Self {
        Self {
            connection: "sim".into(),
            host_baud: None,
            link_timeout_ms: 1000.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawSim {
    world: String,
    start: Option<String>,
    seed: u64,
}

impl Default for RawSim {
    fn default() -> Self {
        Self {
            world: "../worlds/office.toml".into(),
            start: None,
            seed: 1,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawSafety {
    stop_time_s: f64,
    hard_stop_distance_m: f64,
    margin_m: f64,
    sonar_cone_half_deg: f64,
    max_command_age_ms: f64,
    max_state_age_ms: f64,
    max_sonar_age_ms: f64,
}

impl Default for RawSafety {
    fn default() -> Self {
        let d = SafetyParams::default();
        Self {
            stop_time_s: d.stop_time_s,
            hard_stop_distance_m: d.hard_stop_distance_m,
            margin_m: d.margin_m,
            sonar_cone_half_deg: d.sonar_cone_half_rad.to_degrees(),
            max_command_age_ms: d.max_command_age_s * 1e3,
            max_state_age_ms: d.max_state_age_s * 1e3,
            max_sonar_age_ms: d.max_sonar_age_s * 1e3,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawControl {
    rate_hz: f64,
    seed: u64,
}

impl Default for RawControl {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            seed: 1,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum RawBehavior {
    SonarWander(WanderParams),
    Corridor(RawLearned),
    Avoid(RawLearned),
    Homing(RawLearned),
    Escape(RawLearned),
    Scenario(RawLearned),
    Monolithic(RawLearned),
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = crate::files::read_to_string(path, crate::files::CONFIG).map_err(|source| {
            ConfigError::Io {
                file: file.clone(),
                source,
            }
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml_str(&text, &file, base)
    }

    /// Parses and validates config text; relative paths resolve against `base_dir`.
    pub fn from_toml_str(text: &str, file: &str, base_dir: &Path) -> Result<Config, ConfigError> {
        let parse_err = |key: String, message: String| ConfigError::Parse {
            file: file.to_string(),
            key,
            message,
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| parse_err("(syntax)".into(), e.to_string().trim().to_string()))?;
        let raw: RawConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            parse_err(
                if key == "." {
                    "(top level)".into()
                } else {
                    key
                },
                e.into_inner().message().trim().to_string(),
            )
        })?;
        let mut config = resolve(raw, file, base_dir)?;
        config.text = text.to_string();
        Ok(config)
    }

    /// The built-in default behavior set (the shipped `models/wander.toml`).
    pub fn default_config() -> Config {
        Self::from_toml_str(DEFAULT_CONFIG_TOML, "<default>", Path::new("models"))
            .expect("the shipped default config is valid (tested)")
    }

    /// The period of the control loop (s).
    pub fn control_period_s(&self) -> f64 {
        1.0 / self.control.rate_hz
    }

    /// The controller of this behavior set (its models loaded; a bad file is refused).
    pub fn controller(&self) -> anyhow::Result<crate::decide::Controller> {
        crate::decide::Controller::new(
            &self.behavior,
            &self.limits,
            self.control_period_s(),
            self.control.seed,
        )
    }
}

fn resolve(raw: RawConfig, file: &str, base_dir: &Path) -> Result<Config, ConfigError> {
    let invalid = |key: &str, value: String, allowed: &str| ConfigError::Invalid {
        file: file.to_string(),
        key: key.to_string(),
        value,
        allowed: allowed.to_string(),
    };
    let range = |key: &str, v: f64, lo: f64, hi: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v > lo && v <= hi {
            Ok(v)
        } else {
            Err(invalid(
                key,
                v.to_string(),
                &format!("a number in ({lo}, {hi}]"),
            ))
        }
    };

    // A bound the safety layer sets (floor or ceiling) is part of the allowed range.
    let closed = |key: &str, v: f64, lo: f64, hi: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(invalid(
                key,
                v.to_string(),
                &format!("a number in [{lo}, {hi}]"),
            ))
        }
    };

    let non_negative = |key: &str, v: f64, hi: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && (0.0..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(invalid(
                key,
                v.to_string(),
                &format!("a number in [0, {hi}]"),
            ))
        }
    };

    let connection = match raw.robot.connection.as_str() {
        "sim" => Connection::Sim,
        s => match RobotEndpoint::parse(s) {
            Ok(_) => Connection::Endpoint(s.to_string()),
            Err(e) => {
                return Err(invalid(
                    "robot.connection",
                    format!("{s:?}"),
                    &format!("\"sim\" or a robot endpoint: {e}"),
                ))
            }
        },
    };
    if let Some(b) = raw.robot.host_baud {
        if ![9600, 19200, 38400, 57600, 115200].contains(&b) {
            return Err(invalid(
                "robot.host_baud",
                b.to_string(),
                "one of 9600, 19200, 38400, 57600, 115200",
            ));
        }
    }
    let robot = RobotSection {
        connection,
        host_baud: raw.robot.host_baud,
        link_timeout_s: range(
            "robot.link_timeout_ms",
            raw.robot.link_timeout_ms,
            100.0,
            60_000.0,
        )? / 1e3,
    };

    // The firmware's limits are the ceiling (the robot's own may be lower still: the run
    // clamps to its CONFIG packet after the handshake).
    let l = raw.limits;
    let f = Limits::FIRMWARE;
    range("limits.max_v_m_s", l.max_v_m_s, 0.0, f.max_v_m_s)?;
    range(
        "limits.max_rot_deg_s",
        l.max_rot_deg_s,
        0.0,
        f.max_rot_deg_s,
    )?;
    range("limits.accel_m_s2", l.accel_m_s2, 0.0, f.accel_m_s2)?;
    range("limits.decel_m_s2", l.decel_m_s2, 0.0, f.decel_m_s2)?;
    range(
        "limits.rot_accel_deg_s2",
        l.rot_accel_deg_s2,
        0.0,
        f.rot_accel_deg_s2,
    )?;
    range(
        "limits.rot_decel_deg_s2",
        l.rot_decel_deg_s2,
        0.0,
        f.rot_decel_deg_s2,
    )?;

    let control = ControlSection {
        rate_hz: range("control.rate_hz", raw.control.rate_hz, 0.5, 100.0)?,
        seed: raw.control.seed,
    };

    // The safety layer's floors and ceilings bound these ranges (`act::safety`).
    let s = raw.safety;
    let ms = |s: f64| s * 1e3;
    let max_command_age_ms = range(
        "safety.max_command_age_ms",
        s.max_command_age_ms,
        0.0,
        ms(MAX_COMMAND_AGE_S),
    )?;
    // Every command of the behavior set is as old as a control period before the next:
    // an age limit below that stops the robot between ticks.
    let period_ms = 1e3 / control.rate_hz;
    if !(max_command_age_ms > period_ms) {
        return Err(invalid(
            "safety.max_command_age_ms",
            max_command_age_ms.to_string(),
            &format!(
                "more than the control period 1000 / control.rate_hz = {period_ms} ms, at most {}",
                ms(MAX_COMMAND_AGE_S)
            ),
        ));
    }
    let safety = SafetyParams {
        stop_time_s: closed("safety.stop_time_s", s.stop_time_s, MIN_STOP_TIME_S, 10.0)?,
        hard_stop_distance_m: closed(
            "safety.hard_stop_distance_m",
            s.hard_stop_distance_m,
            MIN_HARD_STOP_DISTANCE_M,
            2.0,
        )?,
        margin_m: closed("safety.margin_m", s.margin_m, MIN_MARGIN_M, 0.5)?,
        sonar_cone_half_rad: closed(
            "safety.sonar_cone_half_deg",
            s.sonar_cone_half_deg,
            MIN_SONAR_CONE_HALF_DEG,
            45.0,
        )?
        .to_radians(),
        max_command_age_s: max_command_age_ms / 1e3,
        max_state_age_s: range(
            "safety.max_state_age_ms",
            s.max_state_age_ms,
            0.0,
            ms(MAX_STATE_AGE_S),
        )? / 1e3,
        max_sonar_age_s: range(
            "safety.max_sonar_age_ms",
            s.max_sonar_age_ms,
            0.0,
            ms(MAX_SONAR_AGE_S),
        )? / 1e3,
        ..SafetyParams::default()
    }
    .with_limits(&l);

    let behavior = match raw.behaviors.as_slice() {
        [RawBehavior::SonarWander(w)] => {
            let k = |f: &str| format!("behaviors[0].{f}");
            range(&k("cruise_v_m_s"), w.cruise_v_m_s, 0.0, l.max_v_m_s).map_err(|_| {
                invalid(
                    &k("cruise_v_m_s"),
                    w.cruise_v_m_s.to_string(),
                    &format!("a speed in (0, limits.max_v_m_s = {}]", l.max_v_m_s),
                )
            })?;
            range(
                &k("turn_rate_deg_s"),
                w.turn_rate_deg_s,
                0.0,
                l.max_rot_deg_s,
            )
            .map_err(|_| {
                invalid(
                    &k("turn_rate_deg_s"),
                    w.turn_rate_deg_s.to_string(),
                    &format!("a rate in (0, limits.max_rot_deg_s = {}]", l.max_rot_deg_s),
                )
            })?;
            range(&k("front_stop_m"), w.front_stop_m, 0.0, 5.0)?;
            if !(w.front_turn_m > w.front_stop_m && w.front_turn_m <= 5.0) {
                return Err(invalid(
                    &k("front_turn_m"),
                    w.front_turn_m.to_string(),
                    "a range in (front_stop_m, 5]",
                ));
            }
            non_negative(&k("front_hysteresis_m"), w.front_hysteresis_m, 5.0)?;
            non_negative(&k("side_keep_m"), w.side_keep_m, 5.0)?;
            non_negative(&k("side_gain_rad_s_per_m"), w.side_gain_rad_s_per_m, 100.0)?;
            non_negative(
                &k("perturb_mean_interval_s"),
                w.perturb_mean_interval_s,
                1e6,
            )?;
            range(&k("perturb_max_deg"), w.perturb_max_deg, 0.0, 180.0)?;
            range(&k("max_sonar_age_s"), w.max_sonar_age_s, 0.0, 10.0)?;
            BehaviorConfig::SonarWander(*w)
        }
        [] => {
            return Err(invalid(
                "behaviors",
                "[]".into(),
                "one sonar_wander, or one to three of corridor, avoid, homing, or scenario behaviors, or a monolithic one (and an escape)",
            ))
        }
        many => BehaviorConfig::Learned(resolve_learned(
            many,
            raw.scenario.is_some(),
            &raw.coordination,
            &l,
            &invalid,
            base_dir,
        )?),
    };

    let c = raw.camera;
    let source = match c.source.as_str() {
        "auto" => None,
        text => Some(CameraSpec::parse(text, base_dir).map_err(|e| {
            invalid(
                "camera.source",
                format!("{text:?}"),
                &format!(
                    "\"auto\" or {}",
                    e.split_once(": one of ").map_or(e.as_str(), |x| x.1)
                ),
            )
        })?),
    };
    let camera = CameraSection {
        source,
        calib: base_dir.join(&c.calib),
        fps: range("camera.fps", c.fps, 0.0, 120.0)?,
        format: PixelFormat::parse(&c.format).map_err(|_| {
            invalid(
                "camera.format",
                format!("{:?}", c.format),
                PixelFormat::ALLOWED,
            )
        })?,
        max_frame_age_s: range("camera.max_frame_age_ms", c.max_frame_age_ms, 0.0, 10_000.0)? / 1e3,
        record_image_hz: non_negative("camera.record_image_hz", c.record_image_hz, 60.0)?,
        jpeg_quality: if (1..=100).contains(&c.jpeg_quality) {
            c.jpeg_quality as u8
        } else {
            return Err(invalid(
                "camera.jpeg_quality",
                c.jpeg_quality.to_string(),
                "an integer in 1..=100",
            ));
        },
        max_free_ahead_m: range("camera.max_free_ahead_m", c.max_free_ahead_m, 0.0, 5.0)?,
    };

    let scenario = match raw.scenario {
        None => None,
        Some(s) => {
            if !(1..=100).contains(&s.hysteresis_frames) {
                return Err(invalid(
                    "scenario.hysteresis_frames",
                    s.hysteresis_frames.to_string(),
                    "an integer in 1..=100",
                ));
            }
            if s.model.trim().is_empty() {
                return Err(invalid(
                    "scenario.model",
                    "\"\"".into(),
                    "a scenario_classifier file",
                ));
            }
            Some(ScenarioSection {
                model: base_dir.join(&s.model),
                hysteresis_frames: s.hysteresis_frames as u32,
            })
        }
    };
    let sim = SimSection {
        world: base_dir.join(&raw.sim.world),
        start: raw.sim.start,
        seed: raw.sim.seed,
    };
    if raw.name.trim().is_empty() {
        return Err(invalid("name", "\"\"".into(), "a non-empty name"));
    }
    Ok(Config {
        name: raw.name,
        source: file.to_string(),
        text: String::new(),
        robot,
        sim,
        limits: l,
        safety,
        control,
        camera,
        behavior,
        scenario,
    })
}

/// One learned behavior's paths and speed, checked.
fn learned_config(
    i: usize,
    kind: Task,
    r: &RawLearned,
    l: &Limits,
    invalid: &dyn Fn(&str, String, &str) -> ConfigError,
    base_dir: &Path,
) -> Result<LearnedBehaviorConfig, ConfigError> {
    if !(r.cruise_v_m_s > 0.0 && r.cruise_v_m_s <= l.max_v_m_s) {
        return Err(invalid(
            &format!("behaviors[{i}].cruise_v_m_s"),
            r.cruise_v_m_s.to_string(),
            &format!("a speed in (0, limits.max_v_m_s = {}]", l.max_v_m_s),
        ));
    }
    Ok(LearnedBehaviorConfig {
        kind,
        model: base_dir.join(&r.model),
        speed_model: r.speed_model.as_ref().map(|m| base_dir.join(m)),
        cruise_v_m_s: r.cruise_v_m_s,
    })
}

/// The learned behaviors and the coordination section; `has_classifier`: the config has a
/// `[scenario]` section (scenario behaviors need it).
fn resolve_learned(
    raw: &[RawBehavior],
    has_classifier: bool,
    c: &RawCoordination,
    l: &Limits,
    invalid: &dyn Fn(&str, String, &str) -> ConfigError,
    base_dir: &Path,
) -> Result<LearnedSet, ConfigError> {
    let mut behaviors = Vec::new();
    let mut escape: Option<LearnedBehaviorConfig> = None;
    let mut monolithic: Option<LearnedBehaviorConfig> = None;
    let mut by_scenario: [Option<LearnedBehaviorConfig>; Scenario::COUNT] = [None, None, None];
    for (i, b) in raw.iter().enumerate() {
        let (kind, r) =
            match b {
                RawBehavior::SonarWander(_) => return Err(invalid(
                    &format!("behaviors[{i}].kind"),
                    "\"sonar_wander\"".into(),
                    "sonar_wander runs alone; with learned behaviors use corridor, avoid, homing, escape, scenario, monolithic",
                )),
                RawBehavior::Corridor(r) => (Task::Corridor, r),
                RawBehavior::Avoid(r) => (Task::Avoid, r),
                RawBehavior::Homing(r) => (Task::Homing, r),
                RawBehavior::Escape(r) => (Task::Escape, r),
                RawBehavior::Scenario(r) => {
                    let key = format!("behaviors[{i}].scenario");
                    let name = r.scenario.as_deref().ok_or_else(|| {
                        invalid(&key, "none".into(), "corridor, open or cluttered: the label that chooses this behavior")
                    })?;
                    let label = Scenario::from_name(name).ok_or_else(|| {
                        invalid(&key, format!("{name:?}"), "corridor, open or cluttered")
                    })?;
                    if by_scenario[label as usize].is_some() {
                        return Err(invalid(&key, format!("{name:?}"), "each scenario at most once"));
                    }
                    by_scenario[label as usize] = Some(learned_config(i, Task::Scenario, r, l, invalid, base_dir)?);
                    continue;
                }
                RawBehavior::Monolithic(r) => {
                    if monolithic.is_some() {
                        return Err(invalid(&format!("behaviors[{i}].kind"), "\"monolithic\"".into(), "at most one monolithic behavior"));
                    }
                    if let Some(name) = &r.scenario {
                        return Err(invalid(
                            &format!("behaviors[{i}].scenario"),
                            format!("{name:?}"),
                            "no scenario key: only a kind = \"scenario\" behavior is chosen by a label",
                        ));
                    }
                    monolithic = Some(learned_config(i, Task::Wander, r, l, invalid, base_dir)?);
                    continue;
                }
            };
        if let Some(name) = &r.scenario {
            return Err(invalid(
                &format!("behaviors[{i}].scenario"),
                format!("{name:?}"),
                "no scenario key: only a kind = \"scenario\" behavior is chosen by a label",
            ));
        }
        if behaviors
            .iter()
            .chain(&escape)
            .any(|b: &LearnedBehaviorConfig| b.kind == kind)
        {
            return Err(invalid(
                &format!("behaviors[{i}].kind"),
                format!("{:?}", kind.name()),
                "each of corridor, avoid, homing, escape at most once",
            ));
        }
        let b = learned_config(i, kind, r, l, invalid, base_dir)?;
        if kind == Task::Escape {
            if b.speed_model.is_none() {
                return Err(invalid(
                    &format!("behaviors[{i}].speed_model"),
                    "none".into(),
                    "the escape's speed law file (`train behavior --task escape` writes it beside the model): it says when the way is free again",
                ));
            }
            escape = Some(b);
        } else {
            behaviors.push(b);
        }
    }
    let by_scenario = match by_scenario {
        [None, None, None] => None,
        [Some(c), Some(o), Some(l)] => Some(Box::new([c, o, l])),
        partial => {
            let missing: Vec<&str> = Scenario::ALL
                .iter()
                .zip(&partial)
                .filter(|(_, b)| b.is_none())
                .map(|(s, _)| s.name())
                .collect();
            return Err(invalid(
                "behaviors",
                format!("no scenario behavior for {}", missing.join(", ")),
                "one kind = \"scenario\" behavior for each of corridor, open, cluttered",
            ));
        }
    };
    if by_scenario.is_some() {
        if !has_classifier {
            return Err(invalid(
                "scenario",
                "none".into(),
                "a [scenario] section with the classifier model: scenario behaviors are chosen by its label",
            ));
        }
        if behaviors.iter().any(|b| b.kind == Task::Corridor) {
            return Err(invalid(
                "behaviors",
                "corridor and scenario behaviors".into(),
                "either a corridor behavior or scenario behaviors: the label chooses the behavior that cruises",
            ));
        }
    }
    if monolithic.is_some()
        && (by_scenario.is_some() || behaviors.iter().any(|b| b.kind != Task::Homing))
    {
        return Err(invalid(
            "behaviors",
            "monolithic beside corridor, avoid or scenario behaviors".into(),
            "a monolithic behavior alone (homing and escape may sit beside it): it is corridor following and avoidance in one",
        ));
    }
    if escape.is_some() && behaviors.is_empty() && by_scenario.is_none() && monolithic.is_none() {
        return Err(invalid(
            "behaviors",
            "escape only".into(),
            "at least one of corridor, avoid, homing beside escape (escape only takes over when they are blocked)",
        ));
    }
    let mode = match c.mode.as_str() {
        "arbitration" => Mode::Arbitration,
        "fusion" => Mode::Fusion,
        m => {
            return Err(invalid(
                "coordination.mode",
                format!("{m:?}"),
                "\"arbitration\" or \"fusion\"",
            ))
        }
    };
    let obstacle_feature = Feature::from_name(&c.obstacle_feature)
        .filter(|f| f.info().unit == "m")
        .ok_or_else(|| {
            invalid(
                "coordination.obstacle_feature",
                format!("{:?}", c.obstacle_feature),
                "a distance feature of the catalog (unit m), e.g. \"dc_m\" or \"dmin_front_m\"",
            )
        })?;
    let positive = |key: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(invalid(key, v.to_string(), "a positive distance in m"))
        }
    };
    let p = CoordinationParams {
        mode,
        obstacle_feature,
        critical_m: positive("coordination.critical_m", c.critical_m)?,
        safe_m: positive("coordination.safe_m", c.safe_m)?,
        homing_far_m: positive("coordination.homing_far_m", c.homing_far_m)?,
        homing_close_m: positive("coordination.homing_close_m", c.homing_close_m)?,
        homing_near_m: positive("coordination.homing_near_m", c.homing_near_m)?,
        blocked_after_s: c.blocked_after_ms / 1e3,
    };
    if !(c.blocked_after_ms.is_finite() && (100.0..=10_000.0).contains(&c.blocked_after_ms)) {
        return Err(invalid(
            "coordination.blocked_after_ms",
            c.blocked_after_ms.to_string(),
            "a time in [100, 10000] ms",
        ));
    }
    if !(p.critical_m < p.safe_m) {
        return Err(invalid(
            "coordination.safe_m",
            p.safe_m.to_string(),
            &format!("greater than coordination.critical_m = {}", p.critical_m),
        ));
    }
    if !(p.homing_near_m < p.homing_close_m && p.homing_close_m < p.homing_far_m) {
        return Err(invalid(
            "coordination.homing_close_m",
            p.homing_close_m.to_string(),
            "homing_near_m < homing_close_m < homing_far_m",
        ));
    }
    let age = c.max_feature_age_ms;
    if !(age.is_finite() && age > 0.0 && age <= 5000.0) {
        return Err(invalid(
            "coordination.max_feature_age_ms",
            age.to_string(),
            "a number in (0, 5000]",
        ));
    }
    Ok(LearnedSet {
        behaviors,
        by_scenario,
        monolithic,
        escape,
        coordination: p,
        max_feature_age_s: age / 1e3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, "test.toml", Path::new("."))
    }

    const MINIMAL: &str = "name = \"t\"\n[[behaviors]]\nkind = \"sonar_wander\"\n";

    #[test]
    fn the_default_config_parses_and_names_the_wander() {
        let c = Config::default_config();
        assert!(matches!(c.behavior, BehaviorConfig::SonarWander(_)));
        assert_eq!(c.robot.connection, Connection::Sim);
    }

    #[test]
    fn minimal_config_gets_documented_defaults() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.limits, Limits::default());
        assert_eq!(c.control.rate_hz, 10.0);
        assert!((c.safety.stop_time_s - 2.0).abs() < 1e-12);
    }

    #[test]
    fn misspelt_key_is_named_with_its_path() {
        let err = parse(
            "name = \"t\"\n[limits]\nmax_vv_m_s = 0.3\n[[behaviors]]\nkind = \"sonar_wander\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("limits") && err.contains("max_vv_m_s"),
            "{err}"
        );
        assert!(err.contains("max_v_m_s"), "lists the allowed keys: {err}");
        let err = parse("name = \"t\"\n[[behaviors]]\nkind = \"sonar_wander\"\ncruise_speed = 1\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("behaviors[0]") && err.contains("cruise_speed"),
            "{err}"
        );
        let err = parse("name = \"t\"\n[[behaviors]]\nkind = \"sonar_wonder\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sonar_wonder") && err.contains("sonar_wander"),
            "{err}"
        );
    }

    #[test]
    fn the_camera_section_defaults_to_auto_and_bad_values_name_the_allowed() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.camera.source, None);
        assert_eq!(c.camera.format, PixelFormat::Mjpeg);
        assert!((c.camera.max_frame_age_s - 0.5).abs() < 1e-12);
        assert!(c.camera.calib.ends_with("calib/sim_omni_640x480/rig.toml"));
        let c = parse(&format!(
            "{MINIMAL}[camera]\nsource = \"v4l:/dev/video1,yuyv\"\nrecord_image_hz = 0\n"
        ))
        .unwrap();
        assert!(matches!(c.camera.source, Some(CameraSpec::V4l(_))));
        let err = parse(&format!("{MINIMAL}[camera]\nsource = \"usb0\"\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("camera.source")
                && err.contains("usb0")
                && err.contains("replay:FILE.mcap"),
            "{err}"
        );
        let err = parse(&format!("{MINIMAL}[camera]\nformat = \"h264\"\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("camera.format") && err.contains("yuyv, mjpeg"),
            "{err}"
        );
        let err = parse(&format!("{MINIMAL}[camera]\njpeg_quality = 0\n"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("1..=100"), "{err}");
        let err = parse(&format!("{MINIMAL}[camera]\nsourse = \"sim\"\n"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("sourse") && err.contains("source"), "{err}");
    }

    /// The issue's probe, one key at a time: a config cannot exceed the P3-DX firmware
    /// nor lower the safety layer's floors (or raise its ceilings); each refusal names the
    /// key, the value and the allowed range, and the bounds themselves are accepted.
    #[test]
    fn limits_and_safety_stay_within_the_firmware_and_the_floors() {
        for (section, key, bad, good, allowed) in [
            ("limits", "max_v_m_s", "2.2", "1.5", "(0, 1.5]"),
            ("limits", "max_rot_deg_s", "500", "300", "(0, 300]"),
            ("limits", "accel_m_s2", "5", "0.3", "(0, 0.3]"),
            ("limits", "decel_m_s2", "5", "0.3", "(0, 0.3]"),
            ("limits", "rot_accel_deg_s2", "500", "100", "(0, 100]"),
            ("limits", "rot_decel_deg_s2", "500", "100", "(0, 100]"),
            ("safety", "stop_time_s", "1e-9", "1", "[1, 10]"),
            (
                "safety",
                "hard_stop_distance_m",
                "1e-9",
                "0.02",
                "[0.02, 2]",
            ),
            ("safety", "margin_m", "0", "0.03", "[0.03, 0.5]"),
            ("safety", "sonar_cone_half_deg", "1e-9", "10", "[10, 45]"),
            ("safety", "max_command_age_ms", "5000", "1000", "(0, 1000]"),
            ("safety", "max_state_age_ms", "5000", "500", "(0, 500]"),
            ("safety", "max_sonar_age_ms", "5000", "1000", "(0, 1000]"),
        ] {
            let text = |v: &str| format!("{MINIMAL}[{section}]\n{key} = {v}\n");
            let err = parse(&text(bad)).unwrap_err().to_string();
            let value = bad.parse::<f64>().unwrap().to_string();
            assert!(
                err.contains(&format!(
                    "test.toml: {section}.{key} = {value} is not allowed"
                )) && err.contains(allowed),
                "{section}.{key} = {bad}: {err}"
            );
            let c = parse(&text(good)).unwrap_or_else(|e| panic!("{section}.{key} = {good}: {e}"));
            // What the config accepts, the safety layer applies unchanged.
            assert_eq!(c.safety.clamped(), c.safety, "{section}.{key} = {good}");
        }
        // The age of a command may not undercut the control period.
        let err = parse(&format!(
            "{MINIMAL}[control]\nrate_hz = 2\n[safety]\nmax_command_age_ms = 400\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("safety.max_command_age_ms = 400") && err.contains("500 ms"),
            "{err}"
        );
        // The safety layer runs with the config's velocity limits and braking.
        let c = parse(&format!(
            "{MINIMAL}[limits]\nmax_v_m_s = 1.2\ndecel_m_s2 = 0.2\n"
        ))
        .unwrap();
        assert_eq!((c.safety.max_v_m_s, c.safety.decel_m_s2), (1.2, 0.2));
    }

    /// Scenario behaviors: one per label, with the classifier, not beside a corridor
    /// behavior; each refusal names the key and what is allowed.
    #[test]
    fn scenario_behaviors_need_every_label_and_the_classifier() {
        let b = |label: &str| {
            format!("[[behaviors]]\nkind = \"scenario\"\nscenario = \"{label}\"\nmodel = \"{label}.json\"\n")
        };
        let all = format!("{}{}{}", b("corridor"), b("open"), b("cluttered"));
        let classifier = "[scenario]\nmodel = \"rf.json\"\n";
        let c = parse(&format!("name = \"t\"\n{classifier}{all}")).unwrap();
        match &c.behavior {
            BehaviorConfig::Learned(set) => {
                let by = set.by_scenario.as_ref().expect("scenario behaviors");
                for (s, cfg) in Scenario::ALL.iter().zip(by.iter()) {
                    assert_eq!(cfg.model, Path::new(".").join(format!("{s}.json")));
                    assert_eq!(cfg.kind, Task::Scenario);
                }
                assert!(set.behaviors.is_empty());
            }
            other => panic!("{other:?}"),
        }
        let err = |text: String| parse(&text).unwrap_err().to_string();
        let e = err(format!(
            "name = \"t\"\n{classifier}{}{}",
            b("corridor"),
            b("cluttered")
        ));
        assert!(e.contains("no scenario behavior for open"), "{e}");
        let e = err(format!("name = \"t\"\n{all}"));
        assert!(e.contains("[scenario] section"), "{e}");
        let e = err(format!("name = \"t\"\n{classifier}{all}{}", b("open")));
        assert!(
            e.contains("behaviors[3].scenario") && e.contains("at most once"),
            "{e}"
        );
        let e = err(format!("name = \"t\"\n{classifier}{}", b("hallway")));
        assert!(
            e.contains("behaviors[0].scenario")
                && e.contains("\"hallway\"")
                && e.contains("corridor, open or cluttered"),
            "{e}"
        );
        let corridor = "[[behaviors]]\nkind = \"corridor\"\nmodel = \"c.json\"\n";
        let e = err(format!("name = \"t\"\n{classifier}{all}{corridor}"));
        assert!(
            e.contains("either a corridor behavior or scenario behaviors"),
            "{e}"
        );
        let labelled_corridor = format!("{corridor}scenario = \"open\"\n");
        let e = err(format!("name = \"t\"\n{labelled_corridor}"));
        assert!(
            e.contains("behaviors[0].scenario") && e.contains("only a kind = \"scenario\""),
            "{e}"
        );
        let e = err(format!(
            "name = \"t\"\n{classifier}[[behaviors]]\nkind = \"scenario\"\nmodel = \"m.json\"\n"
        ));
        assert!(e.contains("behaviors[0].scenario = none"), "{e}");
    }

    #[test]
    fn an_escape_needs_its_speed_law_and_a_behavior_to_take_over_from() {
        let corridor = "[[behaviors]]\nkind = \"corridor\"\nmodel = \"c.json\"\n";
        let escape = "[[behaviors]]\nkind = \"escape\"\nmodel = \"e.json\"\n";
        let law = "speed_model = \"e_speed.json\"\n";
        let c = parse(&format!("name = \"t\"\n{corridor}{escape}{law}")).unwrap();
        match &c.behavior {
            BehaviorConfig::Learned(set) => {
                assert_eq!(set.behaviors.len(), 1);
                let e = set.escape.as_ref().expect("escape kept apart");
                assert_eq!(e.kind, Task::Escape);
                assert!(e.speed_model.as_ref().unwrap().ends_with("e_speed.json"));
                assert_eq!(set.coordination.blocked_after_s, 1.0);
            }
            other => panic!("{other:?}"),
        }
        let err = parse(&format!("name = \"t\"\n{corridor}{escape}"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("behaviors[1].speed_model"), "{err}");
        let err = parse(&format!("name = \"t\"\n{escape}{law}"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("escape only"), "{err}");
        let err = parse(&format!(
            "name = \"t\"\n{corridor}{escape}{law}{escape}{law}"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("behaviors[2].kind") && err.contains("at most once"),
            "{err}"
        );
        let err = parse(&format!(
            "name = \"t\"\n[coordination]\nblocked_after_ms = 50\n{corridor}{escape}{law}"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("coordination.blocked_after_ms") && err.contains("[100, 10000]"),
            "{err}"
        );
    }

    /// A monolithic behavior stands alone (homing and the escape beside it), once.
    #[test]
    fn a_monolithic_behavior_replaces_corridor_and_avoid() {
        let mono = "[[behaviors]]\nkind = \"monolithic\"\nmodel = \"m.json\"\n";
        let homing = "[[behaviors]]\nkind = \"homing\"\nmodel = \"h.json\"\n";
        let escape = "[[behaviors]]\nkind = \"escape\"\nmodel = \"e.json\"\nspeed_model = \"e_speed.json\"\n";
        let c = parse(&format!("name = \"t\"\n{mono}{homing}{escape}")).unwrap();
        match &c.behavior {
            BehaviorConfig::Learned(set) => {
                let m = set.monolithic.as_ref().expect("kept apart");
                assert_eq!(m.kind, Task::Wander);
                assert!(m.model.ends_with("m.json"));
                assert_eq!(set.behaviors.len(), 1);
                assert!(set.escape.is_some());
                assert_eq!(set.all_behaviors().count(), 3);
            }
            other => panic!("{other:?}"),
        }
        // An escape beside it alone is enough.
        parse(&format!("name = \"t\"\n{mono}{escape}")).unwrap();
        for other in ["corridor", "avoid"] {
            let b = format!("[[behaviors]]\nkind = \"{other}\"\nmodel = \"x.json\"\n");
            let err = parse(&format!("name = \"t\"\n{mono}{b}"))
                .unwrap_err()
                .to_string();
            assert!(err.contains("a monolithic behavior alone"), "{err}");
        }
        let err = parse(&format!("name = \"t\"\n{mono}{mono}"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("behaviors[1].kind") && err.contains("at most one"),
            "{err}"
        );
        let err = parse("name = \"t\"\n[[behaviors]]\nkind = \"monolithic\"\nscenario = \"open\"\nmodel = \"m.json\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("behaviors[0].scenario"), "{err}");
    }

    #[test]
    fn bad_values_name_key_value_and_range() {
        let err = parse(&format!("{MINIMAL}[limits]\nmax_v_m_s = 3.0\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("limits.max_v_m_s = 3") && err.contains("(0, 1.5]"),
            "{err}"
        );
        let err = parse(&format!("{MINIMAL}[robot]\nconnection = \"usb0\"\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("robot.connection")
                && err.contains("usb0")
                && err.contains("tcp:HOST:PORT"),
            "{err}"
        );
        let err = parse(&format!("{MINIMAL}[robot]\nhost_baud = 1234\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("robot.host_baud = 1234") && err.contains("115200"),
            "{err}"
        );
        let err = parse(&format!("{MINIMAL}[robot]\nconnection = \"tcp:\"\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("robot.connection = \"tcp:\"") && err.contains("HOST:PORT"),
            "{err}"
        );
        let err = parse("name = \"t\"\nbehaviors = []\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("behaviors"), "{err}");
        let err =
            parse("name = \"t\"\n[[behaviors]]\nkind = \"sonar_wander\"\ncruise_v_m_s = 0.9\n")
                .unwrap_err()
                .to_string();
        assert!(err.contains("behaviors[0].cruise_v_m_s = 0.9"), "{err}");
    }
}
