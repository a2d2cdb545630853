//! Training the three behaviors from recorded demonstrations (SPEC §6, thesis §7.1): the
//! demonstration CSV of `omnipilot record` → the behavior triplet x = (u, f₁, f₂) per tick,
//! with u the rotational command (ω, rad/s) or the curvature (κ = ω/v, 1/m) and f₁, f₂ the
//! behavior's two visual features, and ẋ by central differences within each demonstration
//! → a stable dynamical system ẋ = Σ h_k(x) A_k x with the attractor at the origin (EM + BIC,
//! then SEDS). At run time the behavior integrates only the u row: u ← u + dt·u̇(u, f₁, f₂).
//!
//! Defaults per task (the thesis' triplets): corridor (ω, alpha_rad, beta_rad); avoid
//! (ω, sin_theta_safe, cos_theta_min_over_dmin_per_m); homing (ω, alpha_g_scaled_rad,
//! beta_g_scaled_rad), only rows with both markers seen. Every demonstration also enters
//! mirrored (§6.2.1, for corridors in the thesis; the other two scenes are as symmetric):
//! ω and the features odd under reflection negated (α, β, sin θsafe, αg, βg), the even one
//! kept (cos θmin/dmin). The translational speed of avoid and homing is a [`SpeedLaw`]
//! v/v_max = clamp(a·s + b, 0, 1) fitted by least squares on the demonstrated speeds
//! (s = dc_m for avoid, rho_g_m for homing); homing arrives: below the ρg at which its
//! demonstrations came to rest it stands still.
//!
//! Each behavior is learned as one of two representations ([`Representation`]): the
//! dynamical system above, or a feedforward network (thesis ch. 6) mapping the two features
//! straight to u, trained by Levenberg–Marquardt on the same demonstration ticks (mirrored
//! the same way; each tick's features paired with the u demonstrated a reaction time
//! later) with the hidden size 1..=9 chosen by test NMSE on a split by demonstration.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::ann::{EpochProgress, LmConfig};
use super::dataset::Dataset;
use super::model::{AnnFile, ModelFile};
use super::train::{fit_ann, train_ds_at, AnnTrainReport, TrainReport};
use crate::task::Task;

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
}

/// How `train behavior` fits: the representation and its model-size search.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BehaviorTraining {
    pub representation: Representation,
    /// Largest number of Gaussians tried by BIC (`Ds`).
    pub k_max: usize,
    /// Hidden sizes tried, the lowest test NMSE kept (`Ann`; the thesis' 1..=9).
    pub hidden: std::ops::RangeInclusive<usize>,
    /// Seed of the k-means++ starts and of the network split and weights.
    pub seed: u64,
}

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
            Task::Course => bail!(
                "the course is coordinated from the three behaviors; it has no model of its own"
            ),
        })
    }
}

/// A demonstration CSV read into columns; empty fields are NaN.
#[derive(Debug, Clone)]
pub struct DemoTable {
    pub columns: Vec<String>,
    index: HashMap<String, usize>,
    pub rows: Vec<Vec<f64>>,
    /// Demonstration id per row (`file#demo`).
    pub demo: Vec<String>,
}

impl DemoTable {
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let mut lines = text.lines();
        let header = lines
            .next()
            .with_context(|| format!("{origin}: empty file"))?;
        let columns: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
        let index: HashMap<String, usize> = columns
            .iter()
            .cloned()
            .enumerate()
            .map(|(i, c)| (c, i))
            .collect();
        let demo_col = *index.get("demo").with_context(|| {
            format!("{origin}: no `demo` column (is this a file of `omnipilot record`?)")
        })?;
        let mut rows = Vec::new();
        let mut demo = Vec::new();
        for (n, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != columns.len() {
                bail!(
                    "{origin}: line {}: {} fields, the header has {}",
                    n + 2,
                    fields.len(),
                    columns.len()
                );
            }
            demo.push(format!("{origin}#{}", fields[demo_col].trim()));
            rows.push(
                fields
                    .iter()
                    .map(|f| f.trim().parse::<f64>().unwrap_or(f64::NAN))
                    .collect(),
            );
        }
        if rows.is_empty() {
            bail!("{origin}: no data rows");
        }
        Ok(Self {
            columns,
            index,
            rows,
            demo,
        })
    }

    pub fn column(&self, name: &str) -> Result<usize> {
        self.index.get(name).copied().with_context(|| {
            format!("the demonstrations have no column {name:?} (see `omnipilot features --list` for feature names)")
        })
    }
}

/// The triplet data set of `spec` from `tables`: states (u, f₁, f₂), velocities by central
/// differences, one group per contiguous stretch of a demonstration (and per mirror).
pub fn triplet_dataset(tables: &[DemoTable], spec: &BehaviorSpec) -> Result<Dataset> {
    let mut states = Vec::new();
    let mut velocities = Vec::new();
    let mut groups = Vec::new();
    let mut labels = Vec::new();
    for table in tables {
        let t_col = table.column("t_s")?;
        let v_col = table.column("v_m_s")?;
        let w_col = table.column("w_rad_s")?;
        let in_cols: Vec<usize> = spec
            .inputs
            .iter()
            .map(|n| table.column(n))
            .collect::<Result<_>>()?;
        let req = spec
            .require
            .as_deref()
            .map(|n| table.column(n))
            .transpose()?;
        // Stretches: same demo, usable rows, consecutive ticks.
        let mut stretches: Vec<Vec<usize>> = Vec::new();
        let mut last: Option<(usize, f64)> = None;
        for (i, row) in table.rows.iter().enumerate() {
            let usable = req.is_none_or(|c| row[c] == 1.0)
                && in_cols.iter().all(|&c| row[c].is_finite())
                && row[w_col].is_finite()
                && (spec.command == CommandVariable::Omega || row[v_col] >= 0.05);
            if !usable {
                last = None;
                continue;
            }
            let continues = matches!(last, Some((j, t)) if table.demo[j] == table.demo[i] && row[t_col] - t < 0.15 + 1e-9 && row[t_col] > t);
            if !continues {
                stretches.push(Vec::new());
            }
            stretches.last_mut().expect("pushed").push(i);
            last = Some((i, row[t_col]));
        }
        for stretch in stretches.iter().filter(|s| s.len() >= 3) {
            let mirrors: &[Option<[f64; 2]>] = match &spec.mirror {
                Some(m) => &[None, Some(*m)],
                None => &[None],
            };
            for mirror in mirrors {
                let g = labels.len();
                labels.push(format!(
                    "{}{}",
                    table.demo[stretch[0]],
                    if mirror.is_some() { " (mirrored)" } else { "" }
                ));
                let (sign, [s1, s2]) = match mirror {
                    Some(m) => (-1.0, *m),
                    None => (1.0, [1.0, 1.0]),
                };
                let x_of = |i: usize| -> [f64; 3] {
                    let r = &table.rows[i];
                    let u = match spec.command {
                        CommandVariable::Omega => r[w_col],
                        CommandVariable::Curvature => r[w_col] / r[v_col],
                    };
                    [sign * u, s1 * r[in_cols[0]], s2 * r[in_cols[1]]]
                };
                for k in 1..stretch.len() - 1 {
                    let (a, b, c) = (stretch[k - 1], stretch[k], stretch[k + 1]);
                    let dt = table.rows[c][t_col] - table.rows[a][t_col];
                    let (xa, xb, xc) = (x_of(a), x_of(b), x_of(c));
                    states.extend_from_slice(&xb);
                    for d in 0..3 {
                        velocities.push((xc[d] - xa[d]) / dt);
                    }
                    groups.push(g);
                }
            }
        }
    }
    if groups.is_empty() {
        bail!(
            "no usable rows for the {} behavior (inputs {:?})",
            spec.task,
            spec.inputs
        );
    }
    let mut state_names = vec![spec.command.state_name().to_string()];
    state_names.extend(spec.inputs.iter().cloned());
    Ok(Dataset {
        velocity_names: state_names.iter().map(|n| format!("d_{n}")).collect(),
        state_names,
        states,
        velocities,
        groups,
        group_labels: labels,
    })
}

/// At most this many triplets enter EM and SEDS: ticks 0.1 s apart are strongly
/// correlated, and a uniform stride over them keeps every demonstration while bounding the
/// training time.
pub const MAX_TRAINING_POINTS: usize = 4000;

/// Every `stride`-th row of `data` (groups and labels kept).
pub fn thin(data: &Dataset, stride: usize) -> Dataset {
    let keep: Vec<usize> = (0..data.len()).step_by(stride.max(1)).collect();
    select_rows(data, &keep)
}

/// A triplet is "at rest" when every coordinate is within this fraction of its standard
/// deviation over the data set.
pub const REST_FRACTION_OF_STD: f64 = 0.1;
/// Of the points at rest only every this-many-th is kept.
pub const REST_KEEP_EVERY: usize = 10;

/// Drops most points at rest: a demonstration that has converged sits at the attractor for
/// the rest of its time, and left in, those points make EM spend its components on the
/// noise around the origin instead of on the motion toward it (measured on the corridor
/// demonstrations: 4 of 6 components at the origin with no coupling of ω̇ to α and β).
pub fn drop_rest(data: &Dataset) -> Dataset {
    let d = data.state_names.len();
    let n = data.len() as f64;
    let std: Vec<f64> = (0..d)
        .map(|j| {
            let m = data.states.iter().skip(j).step_by(d).sum::<f64>() / n;
            (data
                .states
                .iter()
                .skip(j)
                .step_by(d)
                .map(|v| (v - m).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    let mut rest_seen = 0usize;
    let keep: Vec<usize> = (0..data.len())
        .filter(|&i| {
            let x = data.state(i);
            let at_rest = x
                .iter()
                .zip(&std)
                .all(|(v, s)| v.abs() < REST_FRACTION_OF_STD * s);
            if at_rest {
                rest_seen += 1;
                rest_seen % REST_KEEP_EVERY == 1
            } else {
                true
            }
        })
        .collect();
    select_rows(data, &keep)
}

fn select_rows(data: &Dataset, keep: &[usize]) -> Dataset {
    let (d, dv) = (data.state_names.len(), data.velocity_names.len());
    Dataset {
        state_names: data.state_names.clone(),
        velocity_names: data.velocity_names.clone(),
        states: keep
            .iter()
            .flat_map(|&i| data.states[i * d..(i + 1) * d].iter().cloned())
            .collect(),
        velocities: keep
            .iter()
            .flat_map(|&i| data.velocities[i * dv..(i + 1) * dv].iter().cloned())
            .collect(),
        groups: keep.iter().map(|&i| data.groups[i]).collect(),
        group_labels: data.group_labels.clone(),
    }
}

/// Learns the behavior's dynamical system (attractor at the origin) on at most
/// [`MAX_TRAINING_POINTS`] triplets, most points at rest dropped.
pub fn train_behavior_ds(
    tables: &[DemoTable],
    spec: &BehaviorSpec,
    k_max: usize,
    seed: u64,
) -> Result<(ModelFile, TrainReport)> {
    let data = drop_rest(&triplet_dataset(tables, spec)?);
    let data = thin(&data, data.len().div_ceil(MAX_TRAINING_POINTS));
    train_ds_at(&data, vec![0.0; 3], k_max, seed)
}

/// Version of the speed-law file.
pub const SPEED_FORMAT_VERSION: u32 = 1;
pub const KIND_SPEED: &str = "linear_speed_law";

/// v/v_max = clamp(slope·s + intercept, 0, 1) of one input s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedLaw {
    pub format_version: u32,
    pub kind: String,
    /// Catalog name of s.
    pub input: String,
    /// The v_max the fraction was measured against (m/s).
    pub v_max_m_s: f64,
    pub slope: f64,
    pub intercept: f64,
    /// Rows the fit used (0 < v < v_max).
    pub points: usize,
    /// Below this input the behavior has arrived and commands standing still (v = ω = 0):
    /// the largest input at which a demonstration had come to rest (v < 5 mm/s) and stayed
    /// there to its end. `None`: the behavior never arrives.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrived_below: Option<f64>,
}

impl SpeedLaw {
    /// The fraction of v_max at input `s`.
    pub fn fraction(&self, s: f64) -> f64 {
        (self.slope * s + self.intercept).clamp(0.0, 1.0)
    }

    /// Whether input `s` means the behavior has arrived.
    pub fn arrived(&self, s: f64) -> bool {
        self.arrived_below.is_some_and(|a| s < a)
    }

    /// The stop model's ramp fitted by least squares over every demonstrated row (the
    /// behavior's rows: `spec.require`), v_max the largest demonstrated speed; see
    /// [`fit_ramp`].
    pub fn fit(tables: &[DemoTable], spec: &BehaviorSpec) -> Result<Option<SpeedLaw>> {
        let Some(input) = &spec.speed_input else {
            return Ok(None);
        };
        let mut pts = Vec::new();
        let mut v_max: f64 = 0.0;
        for t in tables {
            let (s_col, v_col) = (t.column(input)?, t.column("v_m_s")?);
            let req = spec.require.as_deref().map(|n| t.column(n)).transpose()?;
            for r in &t.rows {
                if req.is_none_or(|c| r[c] == 1.0) && r[s_col].is_finite() && r[v_col].is_finite() {
                    v_max = v_max.max(r[v_col]);
                    pts.push((r[s_col], r[v_col]));
                }
            }
        }
        if !(v_max > 0.0) {
            bail!("the demonstrations never move: no speed law for {input}");
        }
        let fractions: Vec<(f64, f64)> = pts.iter().map(|&(s, v)| (s, v / v_max)).collect();
        let ramp = fit_ramp(&fractions).with_context(|| format!("speed law on {input}"))?;
        let slope = 1.0 / (ramp.full - ramp.zero);
        let arrived_below = if spec.arrives {
            Some(arrival_input(tables, spec, input)?)
        } else {
            None
        };
        Ok(Some(SpeedLaw {
            format_version: SPEED_FORMAT_VERSION,
            kind: KIND_SPEED.into(),
            input: input.clone(),
            v_max_m_s: v_max,
            slope,
            intercept: -ramp.zero * slope,
            points: fractions.len(),
            arrived_below,
        }))
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let law: SpeedLaw = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a speed-law file", path.display()))?;
        if law.format_version != SPEED_FORMAT_VERSION || law.kind != KIND_SPEED {
            bail!("{}: format_version {} kind {:?}; this build reads version {SPEED_FORMAT_VERSION} of {KIND_SPEED:?}", path.display(), law.format_version, law.kind);
        }
        if !(law.slope.is_finite()
            && law.intercept.is_finite()
            && law.arrived_below.is_none_or(|a| a.is_finite() && a >= 0.0)
            && law.v_max_m_s.is_finite()
            && law.v_max_m_s > 0.0)
        {
            bail!(
                "{}: non-finite or non-positive coefficients",
                path.display()
            );
        }
        if crate::perception::features::Feature::from_name(&law.input).is_none() {
            bail!(
                "{}: input {:?} is not a catalog feature",
                path.display(),
                law.input
            );
        }
        Ok(law)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        std::fs::write(path, serde_json::to_string_pretty(self)? + "\n")
            .with_context(|| format!("writing {}", path.display()))
    }
}

/// The network's data set from the triplets: inputs (f₁, f₂) of one tick, output the u
/// demonstrated `reaction_rows` ticks later in the same stretch (rows without a later tick
/// are left out), the same groups.
pub fn ann_dataset(triplets: &Dataset, reaction_rows: usize) -> Dataset {
    let rows = triplets.len();
    let (mut inputs, mut outputs) = (Vec::with_capacity(2 * rows), Vec::with_capacity(rows));
    let mut groups = Vec::with_capacity(rows);
    for i in 0..rows {
        let j = i + reaction_rows;
        if j >= rows || triplets.groups[j] != triplets.groups[i] {
            continue;
        }
        inputs.extend_from_slice(&triplets.state(i)[1..]);
        outputs.push(triplets.state(j)[0]);
        groups.push(triplets.groups[i]);
    }
    Dataset {
        state_names: triplets.state_names[1..].to_vec(),
        velocity_names: triplets.state_names[..1].to_vec(),
        states: inputs,
        velocities: outputs,
        groups,
        group_labels: triplets.group_labels.clone(),
    }
}

/// The teacher's reaction time a behavior network is trained across: the features of one
/// tick are paired with the command demonstrated this much later. Measured on the corridor
/// demonstrations of `make models` (joystick lag τ = 0.4 s plus the frame, tick and
/// acceleration delays): the linear fit of ω on (α, β) has NMSE 0.49 at no delay, 0.18 at
/// 0.4 s, 0.14 at 0.6 s; the correlation of ω with the teacher's target peaks at 0.6 s
/// (0.984).
pub const REACTION_DELAY_S: f64 = 0.6;

/// The median tick period of the demonstrations (s).
fn median_tick_s(tables: &[DemoTable]) -> Result<f64> {
    let mut dts = Vec::new();
    for t in tables {
        let c = t.column("t_s")?;
        for w in t.rows.windows(2) {
            let dt = w[1][c] - w[0][c];
            if dt > 0.0 && dt.is_finite() {
                dts.push(dt);
            }
        }
    }
    if dts.is_empty() {
        bail!("the demonstrations have no two consecutive ticks");
    }
    dts.sort_by(f64::total_cmp);
    Ok(dts[dts.len() / 2])
}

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
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<(AnnFile, AnnTrainReport)> {
    let reaction_rows = (REACTION_DELAY_S / median_tick_s(tables)?).round() as usize;
    let data = ann_dataset(&triplet_dataset(tables, spec)?, reaction_rows);
    let data = thin(&data, data.len().div_ceil(MAX_ANN_POINTS));
    let config = LmConfig {
        seed,
        ..LmConfig::default()
    };
    fit_ann(&data, hidden, &config, on_epoch)
}

/// What training one behavior reported.
#[derive(Debug, Clone)]
pub enum BehaviorReport {
    Ds(TrainReport),
    Ann(AnnTrainReport),
}

/// A ramp clamp((s − zero)/(full − zero), 0, 1): 0 at and below `zero`, 1 at and above
/// `full`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub zero: f64,
    pub full: f64,
    /// Mean squared error of the fit.
    pub mse: f64,
}

impl Ramp {
    pub fn at(&self, s: f64) -> f64 {
        ((s - self.zero) / (self.full - self.zero)).clamp(0.0, 1.0)
    }
}

/// Grid steps per axis of [`fit_ramp`]'s coarse search.
const RAMP_GRID: usize = 120;

/// The ramp closest in least squares to the points (s, fraction), saturated points
/// included (they place the ends; a line through the unsaturated points alone is pulled
/// flat by the outliers of a noisy input). Grid search of (zero, full) over the inputs'
/// range widened by half its span on both sides, then a 20 × 20 refinement around the
/// best cell.
pub fn fit_ramp(points: &[(f64, f64)]) -> Result<Ramp> {
    if points.len() < 10 {
        bail!("{} samples: too few for a speed law", points.len());
    }
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.0), a.1.max(p.0))
        });
    let span = hi - lo;
    if !(span > 0.0) {
        bail!("the input is constant ({lo}) over the samples");
    }
    let mse = |zero: f64, full: f64| {
        let r = Ramp {
            zero,
            full,
            mse: 0.0,
        };
        points
            .iter()
            .map(|&(s, f)| (r.at(s) - f).powi(2))
            .sum::<f64>()
            / points.len() as f64
    };
    // Every (zero, full) on a steps × steps grid over [zero range] × [full range], full > zero.
    let search = |zeros: (f64, f64), fulls: (f64, f64), steps: usize, best: &mut Ramp| {
        for i in 0..=steps {
            let zero = zeros.0 + (zeros.1 - zeros.0) * i as f64 / steps as f64;
            for j in 0..=steps {
                let full = fulls.0 + (fulls.1 - fulls.0) * j as f64 / steps as f64;
                if full > zero {
                    let e = mse(zero, full);
                    if e < best.mse {
                        *best = Ramp { zero, full, mse: e };
                    }
                }
            }
        }
    };
    let mut best = Ramp {
        zero: lo,
        full: hi,
        mse: mse(lo, hi),
    };
    let range = (lo - 0.5 * span, hi + 0.5 * span);
    search(range, range, RAMP_GRID, &mut best);
    let h = (range.1 - range.0) / RAMP_GRID as f64;
    let c = best;
    search(
        (c.zero - h, c.zero + h),
        (c.full - h, c.full + h),
        20,
        &mut best,
    );
    Ok(best)
}

/// Rest: the demonstrated speed below this (m/s).
const REST_SPEED_M_S: f64 = 0.005;

/// The largest speed input at which a demonstration came to rest for good: per
/// demonstration the input at the first tick of its final stretch at rest (usable rows
/// only), the largest over demonstrations. Refused when no demonstration ends at rest.
fn arrival_input(tables: &[DemoTable], spec: &BehaviorSpec, input: &str) -> Result<f64> {
    let mut arrival: Option<f64> = None;
    for t in tables {
        let (s_col, v_col) = (t.column(input)?, t.column("v_m_s")?);
        let req = spec.require.as_deref().map(|n| t.column(n)).transpose()?;
        let mut i = t.rows.len();
        while i > 0 {
            let demo = &t.demo[i - 1];
            let start = t.demo[..i]
                .iter()
                .rposition(|d| d != demo)
                .map_or(0, |p| p + 1);
            let rows = &t.rows[start..i];
            let usable = |r: &&Vec<f64>| req.is_none_or(|c| r[c] == 1.0) && r[s_col].is_finite();
            let at_rest: Vec<&Vec<f64>> = rows
                .iter()
                .rev()
                .take_while(|r| r[v_col].abs() < REST_SPEED_M_S)
                .filter(usable)
                .collect();
            if let Some(first) = at_rest.last() {
                arrival = Some(arrival.map_or(first[s_col], |a: f64| a.max(first[s_col])));
            }
            i = start;
        }
    }
    arrival.with_context(|| {
        format!(
            "no {} demonstration ends at rest: no arrival distance for {input}",
            spec.task
        )
    })
}

/// `omnipilot train behavior`: reads the CSVs, trains the behavior as `representation`
/// (and its speed law), writes `out` (the model) and, when the behavior has one, `out`
/// with `_speed.json` for the law.
pub fn train_behavior_files(
    csvs: &[PathBuf],
    spec: &BehaviorSpec,
    training: &BehaviorTraining,
    out: &Path,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<(BehaviorReport, Option<SpeedLaw>)> {
    let (representation, seed) = (training.representation, training.seed);
    let tables: Vec<DemoTable> = csvs
        .iter()
        .map(|p| DemoTable::read(p))
        .collect::<Result<_>>()?;
    let report = match representation {
        Representation::Ds => {
            let (file, report) = train_behavior_ds(&tables, spec, training.k_max, seed)?;
            file.save(out)?;
            BehaviorReport::Ds(report)
        }
        Representation::Ann => {
            let (file, report) =
                train_behavior_ann(&tables, spec, training.hidden.clone(), seed, on_epoch)?;
            file.save(out)?;
            BehaviorReport::Ann(report)
        }
    };
    let law = SpeedLaw::fit(&tables, spec)?;
    if let Some(l) = &law {
        l.save(&speed_law_path(out))?;
    }
    write_behavior_plot(
        &tables,
        spec,
        representation,
        out,
        &out.with_extension("svg"),
    )?;
    Ok((report, law))
}

/// Demonstrations reproduced in the plot.
const PLOTTED_DEMOS: usize = 3;

/// The plot of a trained behavior ([`crate::plot::BehaviorPlot`]), computed through the
/// run-time path (`decide::learned::LearnedBehavior` on the saved model file): the field
/// is the network's ω for the features (a dynamical system's ω where it settles with the
/// features held), the reproductions feed each demonstration's recorded features to the
/// behavior tick by tick (a network's output drawn a reaction time later, as it was
/// trained).
pub fn write_behavior_plot(
    tables: &[DemoTable],
    spec: &BehaviorSpec,
    representation: Representation,
    model: &Path,
    svg: &Path,
) -> Result<()> {
    use crate::decide::learned::{LearnedBehavior, Proposal};
    use crate::perception::features::{Feature, FeatureVector};
    let kind = match spec.task {
        Task::Corridor => Task::Corridor,
        Task::Homing => Task::Homing,
        _ => Task::Avoid,
    };
    let (v, w_max) = (0.3, 10.0);
    let mut behavior = LearnedBehavior::load(kind, model, None, v, v, w_max)?;
    let inputs = [
        Feature::from_name(&spec.inputs[0]).context("input 1 is not a catalog feature")?,
        Feature::from_name(&spec.inputs[1]).context("input 2 is not a catalog feature")?,
    ];
    let mut f = FeatureVector::default();
    if spec.require.as_deref() == Some("markers_visible") {
        f.set(Feature::MarkersVisible, 1.0);
    }
    let dt = median_tick_s(tables)?;
    let mut settle = |a: f64, b: f64, f: &mut FeatureVector| {
        f.set(inputs[0], a);
        f.set(inputs[1], b);
        let mut last = Proposal::default();
        let steps = if representation == Representation::Ds {
            300
        } else {
            1
        };
        for _ in 0..steps {
            last = behavior.propose(f, Proposal { v_m_s: v, ..last }, dt);
        }
        last.w_rad_s
    };
    let data = triplet_dataset(tables, spec)?;
    let points: Vec<(f64, f64)> = (0..data.len())
        .step_by(data.len().div_ceil(1500).max(1))
        .map(|i| (data.state(i)[1], data.state(i)[2]))
        .collect();
    let range = |sel: fn(&(f64, f64)) -> f64| {
        let mut v: Vec<f64> = points.iter().map(sel).collect();
        v.sort_by(f64::total_cmp);
        let (lo, hi) = (v[v.len() / 100], v[v.len() - 1 - v.len() / 100]);
        let pad = 0.05 * (hi - lo).max(1e-6);
        (lo - pad, hi + pad)
    };
    let ((x0, x1), (y0, y1)) = (range(|p| p.0), range(|p| p.1));
    let cells = 40;
    let mut field = Vec::with_capacity(cells * cells);
    for r in 0..cells {
        for c in 0..cells {
            let a = x0 + (c as f64 + 0.5) * (x1 - x0) / cells as f64;
            let b = y0 + (r as f64 + 0.5) * (y1 - y0) / cells as f64;
            field.push(settle(a, b, &mut f));
        }
    }
    let shift_s = if representation == Representation::Ann {
        REACTION_DELAY_S
    } else {
        0.0
    };
    let mut reproductions = Vec::new();
    for g in (0..data.n_groups())
        .filter(|&g| !data.group_labels[g].ends_with("(mirrored)"))
        .take(PLOTTED_DEMOS)
    {
        let rows: Vec<usize> = (0..data.len()).filter(|&i| data.groups[i] == g).collect();
        let mut last = Proposal {
            v_m_s: v,
            w_rad_s: data.state(rows[0])[0],
        };
        let mut curve = Vec::with_capacity(rows.len());
        for (k, &i) in rows.iter().enumerate() {
            let x = data.state(i);
            f.set(inputs[0], x[1]);
            f.set(inputs[1], x[2]);
            last = behavior.propose(&f, Proposal { v_m_s: v, ..last }, dt);
            curve.push((k as f64 * dt + shift_s, x[0], last.w_rad_s));
        }
        // Pair each model value with the demonstrated value at its own time.
        let demonstrated: Vec<f64> = curve.iter().map(|p| p.1).collect();
        let lag = (shift_s / dt).round() as usize;
        let curve = curve
            .iter()
            .enumerate()
            .filter_map(|(k, p)| demonstrated.get(k + lag).map(|&d| (p.0, d, p.2)))
            .collect();
        reproductions.push(curve);
    }
    crate::plot::BehaviorPlot {
        title: format!(
            "{} behavior ({}), {} demonstration ticks",
            spec.task,
            match representation {
                Representation::Ds => "dynamical system",
                Representation::Ann => "network",
            },
            data.len()
        ),
        x_name: spec.inputs[0].clone(),
        y_name: spec.inputs[1].clone(),
        u_name: "omega_rad_s".into(),
        bounds: (x0, x1, y0, y1),
        field,
        cells,
        points,
        reproductions,
    }
    .write_svg(svg)
}

/// Where the speed law of the behavior model at `model` is written.
pub fn speed_law_path(model: &Path) -> PathBuf {
    let stem = model
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("model");
    model.with_file_name(format!("{stem}_speed.json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a known ramp (zero 0.45, full 1.2) with ±0.05 noise and a fifth of the
    /// inputs replaced by outliers far beyond `full` whose fraction is 0.7: the ramp is
    /// recovered within 0.06 m at both ends, where a line through the unsaturated points
    /// alone is flattened (its slope well under the true 1/0.75).
    #[test]
    fn ramp_fit_recovers_the_stop_model_despite_outliers() {
        let truth = Ramp {
            zero: 0.45,
            full: 1.2,
            mse: 0.0,
        };
        let mut pts = Vec::new();
        for i in 0..2000 {
            let s = 0.2 + 2.0 * (i as f64 * 0.618_034).fract();
            let noise = 0.05 * ((i as f64 * 12.9898).sin() * 43_758.545).fract();
            if i % 5 == 0 {
                pts.push((2.0 + s, 0.7));
            } else {
                pts.push((s, (truth.at(s) + noise).clamp(0.0, 1.0)));
            }
        }
        let r = fit_ramp(&pts).unwrap();
        assert!((r.zero - 0.45).abs() < 0.06, "{r:?}");
        assert!((r.full - 1.2).abs() < 0.06, "{r:?}");
        // The old fit: least squares through the unsaturated points.
        let inner: Vec<_> = pts.iter().filter(|p| p.1 > 0.02 && p.1 < 0.98).collect();
        let n = inner.len() as f64;
        let (ms, mf) = inner
            .iter()
            .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        let (sxy, sxx) = inner.iter().fold((0.0, 0.0), |a, p| {
            (a.0 + (p.0 - ms) * (p.1 - mf), a.1 + (p.0 - ms).powi(2))
        });
        assert!(sxy / sxx < 0.5 / 0.75, "line slope {}", sxy / sxx);
    }

    #[test]
    fn ramp_fit_refuses_too_few_or_constant_inputs() {
        assert!(fit_ramp(&[(1.0, 0.5); 5]).is_err());
        let err = fit_ramp(&[(1.0, 0.5); 50]).unwrap_err().to_string();
        assert!(err.contains("constant"), "{err}");
    }

    /// The reaction shift pairs each tick's inputs with the u `reaction_rows` later in the
    /// same group and drops the rows without one.
    #[test]
    fn ann_dataset_pairs_features_with_the_later_command() {
        let triplets = Dataset {
            state_names: vec!["omega_rad_s".into(), "a".into(), "b".into()],
            velocity_names: vec!["d_omega".into(), "d_a".into(), "d_b".into()],
            // group 0: rows 0..3, group 1: rows 3..5; u = 10·row, inputs (row, −row).
            states: (0..5)
                .flat_map(|i| [10.0 * i as f64, i as f64, -(i as f64)])
                .collect(),
            velocities: vec![0.0; 15],
            groups: vec![0, 0, 0, 1, 1],
            group_labels: vec!["g0".into(), "g1".into()],
        };
        let d = ann_dataset(&triplets, 1);
        assert_eq!(d.state_names, ["a", "b"]);
        assert_eq!(d.velocity_names, ["omega_rad_s"]);
        assert_eq!(d.groups, [0, 0, 1]);
        assert_eq!(d.states, [0.0, 0.0, 1.0, -1.0, 3.0, -3.0]);
        assert_eq!(d.velocities, [10.0, 20.0, 40.0]);
    }
}

#[cfg(test)]
mod training_tests {
    use super::*;

    /// Synthetic corridor demonstrations whose command follows the features exactly one
    /// reaction time later, ω(t + 0.6 s) = −0.8·α(t) − 0.5·β(t), with α, β decaying along
    /// each demonstration: the trained network reproduces that law within 0.02 rad/s over
    /// the demonstrated range, and training writes the model, no speed law (corridor) and
    /// the plot.
    #[test]
    fn a_behavior_network_learns_the_demonstrated_law() {
        let dir = tempfile::tempdir().unwrap();
        let mut csv = String::from("demo,t_s,v_m_s,w_rad_s,alpha_rad,beta_rad\n");
        let law = |a: f64, b: f64| -0.8 * a - 0.5 * b;
        for d in 0..12 {
            let (a0, b0) = (
                0.3 * ((d as f64) * 1.3).sin(),
                0.4 * ((d as f64) * 0.7).cos(),
            );
            let feature = |k: i64| {
                let t = k as f64 * 0.1;
                (
                    a0 * (-t / 3.0).exp(),
                    b0 * (-t / 2.0).exp() * (t * 0.8).cos(),
                )
            };
            for k in 0..150i64 {
                let (a, b) = feature(k);
                let (pa, pb) = feature(k - 6);
                csv += &format!("{d},{:.1},0.3,{},{a},{b}\n", k as f64 * 0.1, law(pa, pb));
            }
        }
        let path = dir.path().join("demo.csv");
        std::fs::write(&path, csv).unwrap();
        let spec = BehaviorSpec::default_for(Task::Corridor, CommandVariable::Omega).unwrap();
        let out = dir.path().join("corridor_ann.json");
        let training = BehaviorTraining {
            representation: Representation::Ann,
            k_max: 6,
            hidden: 1..=9,
            seed: 1,
        };
        let (report, law_file) =
            train_behavior_files(&[path], &spec, &training, &out, &mut |_| {}).unwrap();
        assert!(law_file.is_none());
        assert!(matches!(report, BehaviorReport::Ann(_)));
        assert!(out.with_extension("svg").exists());
        let ann = crate::learn::model::AnnFile::load(&out)
            .unwrap()
            .to_ann()
            .unwrap();
        for (a, b) in [(0.1, 0.1), (-0.2, 0.15), (0.0, -0.3), (0.05, 0.0)] {
            let mut y = [0.0];
            ann.predict(&[a, b], &mut y).unwrap();
            assert!(
                (y[0] - law(a, b)).abs() < 0.02,
                "({a}, {b}): {} vs {}",
                y[0],
                law(a, b)
            );
        }
    }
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
        }
    }
}

/// The law as a formula with its fit: `v/v_max = clamp(a·s + b, 0, 1) (v_max …, N points)`.
impl std::fmt::Display for SpeedLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "v/v_max = clamp({:.3}·{} + {:.3}, 0, 1) (v_max {:.2} m/s, {} points)",
            self.slope, self.input, self.intercept, self.v_max_m_s, self.points
        )
    }
}
