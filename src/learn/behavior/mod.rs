//! Training the three behaviors from recorded demonstrations (SPEC §6, thesis §7.1): the
//! demonstration CSV of `omnipilot record` → the behavior triplet x = (u, f₁, f₂) per tick,
//! with u the rotational command (ω, rad/s) or the curvature (κ = ω/v, 1/m) and f₁, f₂ the
//! behavior's two visual features, and ẋ by central differences within each demonstration
//! → a stable dynamical system ẋ = Σ h_k(x) A_k x with the attractor at the origin (EM + BIC,
//! then SEDS). At run time the behavior integrates only the u row: u ← u + dt·u̇(u, f₁, f₂).
//!
//! Defaults per task (the thesis' triplets): corridor (ω, alpha_rad, beta_rad); avoid
//! (ω, sin_theta_safe, cos_theta_min_over_dmin_per_m); homing (ω, alpha_g_scaled_rad,
//! beta_g_scaled_rad), only rows with both markers seen; escape (ω, sin_theta_safe,
//! dmin_front_m), the turn in place of a blocked robot. Every demonstration also enters
//! mirrored (§6.2.1, for corridors in the thesis; the other two scenes are as symmetric):
//! ω and the features odd under reflection negated (α, β, sin θsafe, αg, βg), the even one
//! kept (cos θmin/dmin). The translational speed of avoid and homing is a [`SpeedLaw`]
//! v/v_max = clamp(a·s + b, 0, 1) fitted by least squares on the demonstrated speeds
//! (s = dc_m for avoid, rho_g_m for homing); homing arrives: below the ρg at which its
//! demonstrations came to rest it stands still.
//!
//! Each behavior is learned as one of three representations ([`Representation`]): the
//! dynamical system above, a feedforward network (thesis ch. 6) mapping the two features
//! straight to u, trained by Levenberg–Marquardt on the same demonstration ticks (mirrored
//! the same way; each tick's features paired with the u demonstrated a reaction time
//! later) with the hidden size 1..=9 chosen by test NMSE on a split by demonstration, or an
//! Elman recurrent network (thesis §6.3, `rnn`) reading the last L ticks' features, L by
//! cross-validation by episode.
//!
//! Here: what to learn ([`BehaviorSpec`]) and the two pure trainings on read tables
//! ([`train_behavior_ds`], [`train_behavior_ann`]); the data set in `demos`, the speed law
//! in `speed`. Reading the files, writing the model and its plot is the app layer's
//! (`crate::train`), which may use the run-time behaviors of `decide`.

use anyhow::{bail, Result};

use super::ann::LmConfig;
use super::fit::{fit_ann, train_ds_at, AnnTrainReport, TrainReport};
use super::model::{AnnFile, ModelFile};
use crate::progress::Progress;
use crate::task::Task;

pub mod demos;
pub mod monolithic;
pub mod pcr;
pub mod rnn;
pub mod scenario_model;
pub mod speed;

pub use demos::{
    ann_dataset, drop_rest, drop_standing, median_tick_s, thin, triplet_dataset, DemoTable,
    REST_FRACTION_OF_STD, REST_KEEP_EVERY, TEXT_COLUMNS,
};
pub use rnn::{
    default_sequence_lengths, rnn_dataset, train_behavior_rnn, RnnData, RnnTrainReport,
    MAX_RNN_WINDOWS,
};
pub use speed::{fit_ramp, Ramp, SpeedLaw, SpeedLawError, KIND_SPEED, SPEED_FORMAT_VERSION};

/// The command variable a behavior's dynamical system integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CommandVariable {
    /// ω (rad/s); model state name `omega_rad_s`.
    Omega,
    /// κ = ω/v (1/m); model state name `kappa_per_m`; rows with v < 0.05 m/s are left out.
    #[value(name = "kappa")]
    Curvature,
}

impl CommandVariable {
    pub fn state_name(self) -> &'static str {
        match self {
            CommandVariable::Omega => "omega_rad_s",
            CommandVariable::Curvature => "kappa_per_m",
        }
    }

    /// The variable a model file's first state names.
    pub fn from_state_name(name: &str) -> Option<Self> {
        match name {
            "omega_rad_s" => Some(CommandVariable::Omega),
            "kappa_per_m" => Some(CommandVariable::Curvature),
            _ => None,
        }
    }
}

/// How a behavior maps what it sees to its command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Representation {
    /// The stable dynamical system over (u, f₁, f₂) by EM + BIC and SEDS; the behavior
    /// integrates its u row.
    Ds,
    /// A feedforward network (f₁, f₂) → u.
    Ann,
    /// An Elman recurrent network: the last L ticks of (f₁, f₂) → u, L by cross-validation.
    Rnn,
}

/// How `train behavior` fits: the representation and its model-size search.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BehaviorTraining {
    pub representation: Representation,
    /// Largest number of Gaussians tried by BIC (`Ds`).
    pub k_max: usize,
    /// Hidden sizes tried, the lowest test NMSE kept (`Ann`, `Rnn`; the thesis' 1..=9).
    pub hidden: std::ops::RangeInclusive<usize>,
    /// Sequence lengths the cross-validation tries (`Rnn`).
    pub sequence_lengths: Vec<usize>,
    /// Seed of the k-means++ starts and of the network split and weights.
    pub seed: u64,
}

/// A representation name that is neither `ds` nor `ann`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("representation {0:?}: one of ds, ann, rnn")]
pub struct UnknownRepresentation(pub String);

/// What to learn for one behavior.
#[derive(Debug, Clone, PartialEq)]
pub struct BehaviorSpec {
    pub task: Task,
    pub command: CommandVariable,
    /// Catalog names of the two visual inputs.
    pub inputs: Vec<String>,
    /// Mirroring (thesis §6.2.1): every demonstration also enters as its mirror image, u
    /// negated and the two inputs multiplied by these signs (−1 for a feature odd under
    /// left–right reflection, +1 for an even one). `None`: not mirrored.
    pub mirror: Option<[f64; 2]>,
    /// Only rows where this column is 1 (homing: `markers_visible`).
    pub require: Option<String>,
    /// The column the speed law reads (`None`: constant speed).
    pub speed_input: Option<String>,
    /// The behavior arrives: below the speed input's value at which the demonstrations came
    /// to rest it commands standing still (homing at the goal).
    pub arrives: bool,
}

impl BehaviorSpec {
    /// The thesis' triplet for `task` (see the module docs).
    pub fn default_for(task: Task, command: CommandVariable) -> Result<Self> {
        let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        Ok(match task {
            Task::Corridor => Self {
                task,
                command,
                inputs: names(&["alpha_rad", "beta_rad"]),
                mirror: Some([-1.0, -1.0]),
                require: None,
                speed_input: None,
                arrives: false,
            },
            Task::Avoid | Task::Wander => Self {
                task,
                command,
                inputs: names(&["sin_theta_safe", "cos_theta_min_over_dmin_per_m"]),
                mirror: Some([-1.0, 1.0]),
                require: None,
                speed_input: Some("dc_m".into()),
                arrives: false,
            },
            Task::Homing => Self {
                task,
                command,
                inputs: names(&["alpha_g_scaled_rad", "beta_g_scaled_rad"]),
                mirror: Some([-1.0, -1.0]),
                require: Some("markers_visible".into()),
                speed_input: Some("rho_g_m".into()),
                arrives: true,
            },
            // The freer side (θsafe points to the nearest free lane, odd under reflection)
            // and how close the front half plane is blocked (even); the speed law on the
            // critical zone's dc says when the way ahead is free again (the front half
            // plane's dmin stays short in a lane beside a box).
            Task::Escape => Self {
                task,
                command,
                inputs: names(&["sin_theta_safe", "dmin_front_m"]),
                mirror: Some([-1.0, 1.0]),
                require: None,
                speed_input: Some("dc_m".into()),
                arrives: false,
            },
            Task::Course => bail!(
                "the course is coordinated from the three behaviors; it has no model of its own"
            ),
            Task::Scenario => bail!(
                "scenario data trains a classifier (`omnipilot train scenario`), not a behavior"
            ),
        })
    }
}

/// At most this many triplets enter EM and SEDS: ticks 0.1 s apart are strongly
/// correlated, and a uniform stride over them keeps every demonstration while bounding the
/// training time.
pub const MAX_TRAINING_POINTS: usize = 4000;

/// Learns the behavior's dynamical system (attractor at the origin) on at most
/// [`MAX_TRAINING_POINTS`] triplets, most points at rest dropped and, for a behavior that
/// arrives, the ticks after its demonstrations stood still ([`drop_standing`]).
pub fn train_behavior_ds(
    tables: &[DemoTable],
    spec: &BehaviorSpec,
    k_max: usize,
    seed: u64,
    progress: &Progress,
) -> Result<(ModelFile, TrainReport)> {
    let data = if spec.arrives {
        let moving = tables
            .iter()
            .map(drop_standing)
            .collect::<Result<Vec<_>>>()?;
        triplet_dataset(&moving, spec)?
    } else {
        triplet_dataset(tables, spec)?
    };
    let data = drop_rest(&data);
    let data = thin(&data, data.len().div_ceil(MAX_TRAINING_POINTS));
    train_ds_at(&data, vec![0.0; 3], k_max, seed, progress)
}

/// The teacher's reaction time a behavior network is trained across: the features of one
/// tick are paired with the command demonstrated this much later. Measured on the corridor
/// demonstrations of `make models` (joystick lag τ = 0.4 s plus the frame, tick and
/// acceleration delays): the linear fit of ω on (α, β) has NMSE 0.49 at no delay, 0.18 at
/// 0.4 s, 0.14 at 0.6 s; the correlation of ω with the teacher's target peaks at 0.6 s
/// (0.984).
pub const REACTION_DELAY_S: f64 = 0.6;

/// At most this many ticks train a behavior network (Levenberg–Marquardt's Jacobian is
/// rows × weights).
pub const MAX_ANN_POINTS: usize = 8000;

/// Learns the behavior's network (f₁, f₂) → u (u [`REACTION_DELAY_S`] later), the hidden
/// size over `hidden` by test NMSE.
pub fn train_behavior_ann(
    tables: &[DemoTable],
    spec: &BehaviorSpec,
    hidden: std::ops::RangeInclusive<usize>,
    seed: u64,
    progress: &Progress,
) -> Result<(AnnFile, AnnTrainReport)> {
    let reaction_rows = (REACTION_DELAY_S / median_tick_s(tables)?).round() as usize;
    let data = ann_dataset(&triplet_dataset(tables, spec)?, reaction_rows);
    let data = thin(&data, data.len().div_ceil(MAX_ANN_POINTS));
    let config = LmConfig {
        seed,
        ..LmConfig::default()
    };
    fit_ann(&data, hidden, &config, progress)
}

/// What training one behavior reported.
#[derive(Debug, Clone)]
pub enum BehaviorReport {
    Ds(TrainReport),
    Ann(AnnTrainReport),
    Rnn(RnnTrainReport),
}

impl BehaviorReport {
    /// The report for printing, its lines naming the task, the command variable and the
    /// inputs of `spec`, the behavior it was trained for.
    pub fn display<'a>(&'a self, spec: &'a BehaviorSpec) -> BehaviorReportDisplay<'a> {
        BehaviorReportDisplay { report: self, spec }
    }
}

/// What `omnipilot train behavior` prints about the fit: the data, the model (K by BIC, or
/// the test NMSE per hidden size with the chosen one marked) and the fit's error. Made by
/// [`BehaviorReport::display`]: the report alone does not know the behavior's names.
pub struct BehaviorReportDisplay<'a> {
    report: &'a BehaviorReport,
    spec: &'a BehaviorSpec,
}

impl std::fmt::Display for BehaviorReportDisplay<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let spec = self.spec;
        let (task, command, inputs) =
            (spec.task, spec.command.state_name(), spec.inputs.join(", "));
        match self.report {
            BehaviorReport::Ds(r) => {
                writeln!(
                    f,
                    "{task} behavior: {} points in {} stretches, state ({command}, {inputs}), K = {} by BIC",
                    r.points, r.trajectories, r.components
                )?;
                write!(
                    f,
                    "training MSE {:.4e} (NMSE {:.3}), L-BFGS {} iterations ({}), {:.1} s",
                    r.training_mse,
                    r.training_nmse,
                    r.lbfgs_iterations,
                    r.lbfgs_status,
                    r.total_seconds
                )
            }
            BehaviorReport::Ann(r) => {
                writeln!(
                    f,
                    "{task} behavior: network ({inputs}) -> {command} on {} ticks in {} stretches",
                    r.points, r.trajectories
                )?;
                for p in &r.curve {
                    let mark = if p.hidden == r.hidden {
                        "  <- chosen"
                    } else {
                        ""
                    };
                    writeln!(
                        f,
                        "  hidden {}: train NMSE {:.4}, validation {:.4}, test {:.4}{mark}",
                        p.hidden, p.training_nmse, p.validation_nmse, p.test_nmse
                    )?;
                }
                write!(
                    f,
                    "chosen hidden = {} (test NMSE {:.4}), {:.1} s",
                    r.hidden, r.test_nmse, r.seconds
                )
            }
            BehaviorReport::Rnn(r) => {
                writeln!(
                    f,
                    "{task} behavior: Elman network (the last L ticks of {inputs}) -> {command}"
                )?;
                write!(f, "{r}")
            }
        }
    }
}

/// Test demonstrations with a planted command: `demos` demonstrations of `ticks` ticks at
/// 10 Hz and v = 0.3 m/s, the features `names` drawn uniform in ±1 every tick (in column
/// order), each tick's κ = `kappa` of the features 6 ticks (0.6 s, the behaviors'
/// reaction time) earlier (of zeros before), and a constant column `extra` (name, value).
/// A CSV for `DemoTable::parse`.
#[cfg(test)]
pub(crate) fn lagged_demo_csv(
    rng: &mut impl rand::Rng,
    names: &[String],
    extra: (&str, &str),
    demos: usize,
    ticks: usize,
    kappa: impl Fn(&[f64]) -> f64,
) -> String {
    let n = names.len();
    let mut csv = format!("demo,t_s,v_m_s,w_rad_s,{},{}\n", extra.0, names.join(","));
    for demo in 0..demos {
        let mut past: Vec<Vec<f64>> = Vec::new();
        for k in 0..ticks {
            let f: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            past.push(f.clone());
            let cause = if k >= 6 {
                past[k - 6].clone()
            } else {
                vec![0.0; n]
            };
            let v = 0.3;
            csv.push_str(&format!(
                "{demo},{:.1},{v},{},{},{}\n",
                k as f64 * 0.1,
                kappa(&cause) * v,
                extra.1,
                f.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            ));
        }
    }
    csv
}
