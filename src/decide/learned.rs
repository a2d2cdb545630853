//! The learned visual behaviors (SPEC §6, thesis §7.1): corridor following, obstacle
//! avoidance and homing, each a map from two visual features to the rotational command,
//! learned from demonstrations.
//!
//! Representation: the behavior's stable dynamical system over the triplet x = (u, f₁, f₂)
//! (`learn::behavior`), u = ω or κ as its model file names it. Each tick the behavior
//! integrates the u row from the command actually executed last tick:
//! u ← u + dt·u̇(u, f₁, f₂), so the closed loop follows the learned dynamics toward the
//! attractor (0, 0, 0). κ is turned into ω = κ·v with the behavior's speed.
//!
//! Speed: corridor following drives at its configured cruise speed; obstacle avoidance and
//! homing scale v_max by their learned speed laws (v/v_max = clamp(a·s + b, 0, 1) of dc and
//! ρg). Homing is applicable only while both markers are seen.

use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::learn::behavior::{CommandVariable, SpeedLaw};
use crate::learn::model::ModelFile;
use crate::learn::seds::SedsEvaluator;
use crate::perception::features::{Feature, FeatureVector};

/// Which of the three behaviors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BehaviorKind {
    Corridor,
    Avoid,
    Homing,
}

impl BehaviorKind {
    pub fn name(self) -> &'static str {
        match self {
            BehaviorKind::Corridor => "corridor",
            BehaviorKind::Avoid => "avoid",
            BehaviorKind::Homing => "homing",
        }
    }
}

/// What one behavior proposes this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Proposal {
    pub v_m_s: f64,
    pub w_rad_s: f64,
}

/// A learned behavior with its model and scratch.
#[derive(Debug, Clone)]
pub struct LearnedBehavior {
    pub kind: BehaviorKind,
    command: CommandVariable,
    inputs: [Feature; 2],
    ds: SedsEvaluator,
    speed: Option<SpeedLaw>,
    speed_input: Option<Feature>,
    cruise_v_m_s: f64,
    v_max_m_s: f64,
    w_max_rad_s: f64,
    state: [f64; 3],
    rate: [f64; 3],
}

impl LearnedBehavior {
    /// Loads the model (and speed law) and resolves the feature names; every mismatch is
    /// refused with the file and the reason.
    pub fn load(
        kind: BehaviorKind,
        model: &Path,
        speed_model: Option<&Path>,
        cruise_v_m_s: f64,
        v_max_m_s: f64,
        w_max_rad_s: f64,
    ) -> Result<Self> {
        let file =
            ModelFile::load(model).with_context(|| format!("behavior {} model", kind.name()))?;
        if file.state_features.len() != 3 {
            bail!(
                "{}: a behavior model has the triplet (u, f1, f2) as its state; this one has {:?}",
                model.display(),
                file.state_features
            );
        }
        let command =
            CommandVariable::from_state_name(&file.state_features[0]).with_context(|| {
                format!(
                    "{}: the first state must be omega_rad_s or kappa_per_m, not {:?}",
                    model.display(),
                    file.state_features[0]
                )
            })?;
        let feature = |name: &str| {
            Feature::from_name(name).with_context(|| {
                format!(
                    "{}: input {name:?} is not a catalog feature (`omnipilot features --list`)",
                    model.display()
                )
            })
        };
        let inputs = [
            feature(&file.state_features[1])?,
            feature(&file.state_features[2])?,
        ];
        if file.attractor.iter().any(|a| a.abs() > 1e-12) {
            bail!(
                "{}: a behavior's attractor is the origin; this model's is {:?}",
                model.display(),
                file.attractor
            );
        }
        let ds = file.to_seds()?.evaluator()?;
        let speed = speed_model.map(SpeedLaw::load).transpose()?;
        let speed_input = speed.as_ref().map(|s| feature(&s.input)).transpose()?;
        Ok(Self {
            kind,
            command,
            inputs,
            ds,
            speed,
            speed_input,
            cruise_v_m_s,
            v_max_m_s,
            w_max_rad_s,
            state: [0.0; 3],
            rate: [0.0; 3],
        })
    }

    /// Whether the behavior can act on these features (homing needs the markers).
    pub fn applicable(&self, f: &FeatureVector) -> bool {
        self.kind != BehaviorKind::Homing || f.get(Feature::MarkersVisible) == 1.0
    }

    /// The behavior's command for features `f`, given the command executed last tick and
    /// the control period. Allocates nothing.
    pub fn propose(&mut self, f: &FeatureVector, last: Proposal, dt_s: f64) -> Proposal {
        let v = match (&self.speed, self.speed_input) {
            (Some(law), Some(input)) => self.v_max_m_s * law.fraction(f.get(input)),
            _ => self.cruise_v_m_s,
        };
        let u_last = match self.command {
            CommandVariable::Omega => last.w_rad_s,
            CommandVariable::Curvature if last.v_m_s.abs() > 0.05 => last.w_rad_s / last.v_m_s,
            CommandVariable::Curvature => 0.0,
        };
        self.state = [u_last, f.get(self.inputs[0]), f.get(self.inputs[1])];
        self.ds.velocity(&self.state, &mut self.rate);
        let u = u_last + dt_s * self.rate[0];
        let w = match self.command {
            CommandVariable::Omega => u,
            CommandVariable::Curvature => u * v.max(0.05),
        };
        Proposal {
            v_m_s: v,
            w_rad_s: w.clamp(-self.w_max_rad_s, self.w_max_rad_s),
        }
    }
}
