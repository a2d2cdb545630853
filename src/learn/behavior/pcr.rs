//! Behaviors on principal components (thesis §6.5.1–6.5.2): a feedforward network mapping
//! principal components of the segmented floor — the projections `pc_01`…`pc_20` of the
//! frame's 20 × 20 floor-mask block average onto the eigen-images of a PCA
//! (`perception::pca`) — to the command of corridor following or obstacle avoidance.
//!
//! The thesis learns each behavior twice: on the **top** components (the scree plot flattens
//! at 4 for corridor following, 5 for avoidance: the "PCA-based" model), and on the
//! components chosen by **principal component regression** — forward chaining in which a
//! subset is scored by the 5-fold cross-validated NMSE, by trajectory, of a linear regression
//! of the command on it (the "PCR-based" model; Fig. 6.29, Tables 6.8–6.9). Either way the
//! network on the chosen components is then trained by Levenberg–Marquardt as the other
//! behavior networks are (hidden size 1..=9 by test NMSE on a 60/20/20 split by trajectory,
//! Table 6.10's shape), its input range kept for clamping.
//!
//! The data: the demonstration ticks (every tick for ω; for κ, those with v ≥ 0.05 m/s) with
//! every component finite, each paired with the command demonstrated a reaction time later
//! ([`super::REACTION_DELAY_S`]), one group per contiguous stretch of a demonstration. No
//! mirroring: a mirrored floor mask projects onto other components, not onto negated ones.
//! The tables must already hold the `pc_` columns (the app layer projects the recorded
//! masks, `crate::train::train_pcr_files`).
//!
//! Where this differs from the thesis: one PCA serves every behavior of a set (the pipeline
//! projects each frame once, `decide::Controller::pca`), fitted on the demonstrations of
//! both behaviors, where the thesis fitted avoidance's on the front half of the image only;
//! the chaining chooses among 20 components (the run time projects at most 20), where the
//! thesis's went up to component 57.

use std::time::Instant;

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::scenario_model::{candidate_pool, chain_steps, final_network, with_inputs, ChainStep};
use super::{ann_dataset, median_tick_s, thin, triplet_dataset, BehaviorSpec, CommandVariable};
use super::{DemoTable, REACTION_DELAY_S};
use crate::learn::classify::select::forward_chain_by;
use crate::learn::dataset::Dataset;
use crate::learn::fit::AnnTrainReport;
use crate::learn::metrics::{k_fold_by_group, nmse, pearson};
use crate::learn::model::AnnFile;
use crate::perception::features::catalog::PC;
use crate::progress::Progress;
use crate::task::Task;

/// Folds of the cross-validation by trajectory that scores a component subset (thesis: 5).
pub const PCR_FOLDS: usize = 5;
/// A longer prefix of the chain must beat the shortest one by more than this NMSE.
pub const PCR_TOLERANCE: f64 = 0.005;
/// At most this many rows enter the chaining (a linear fit per fold and candidate: cheap,
/// but ticks 0.1 s apart add little).
pub const MAX_PCR_POINTS: usize = 8000;
/// Ridge added to the normal equations' diagonal (relative to its mean), so a subset of
/// nearly collinear components still solves.
const RIDGE: f64 = 1e-9;

/// How the components are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ComponentSelection {
    /// Forward chaining by the cross-validated NMSE of a linear regression (PCR).
    Pcr,
    /// The first `max_inputs` components, strongest first (the scree plot's choice).
    Top,
}

/// Which part of the floor mask the fitted PCA looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MaskRegion {
    /// Every block of the 20 × 20 mask.
    Whole,
    /// The blocks whose floor lies ahead of the robot (mean floor point x > 0): thesis
    /// §6.5.1's rectangle in the front half of the image for obstacle avoidance. The
    /// others are set to 0 before the fit, so the eigen-images are 0 there and the run
    /// time's projection of a whole mask ignores them.
    Front,
}

/// What to learn.
#[derive(Debug, Clone, PartialEq)]
pub struct PcrOptions {
    /// Corridor following or obstacle avoidance.
    pub task: Task,
    /// What the network predicts: κ (the thesis) or ω.
    pub command: CommandVariable,
    pub select: ComponentSelection,
    /// Most components the chaining adds (`Pcr`) or the count taken (`Top`); at most 20.
    pub max_inputs: usize,
    /// Seed of the folds, the split and the weights.
    pub seed: u64,
}

/// What training reported (thesis Fig. 6.29, Tables 6.8–6.10).
#[derive(Debug, Clone, Serialize)]
pub struct PcrReport {
    #[serde(serialize_with = "task_name")]
    pub task: Task,
    #[serde(serialize_with = "command_name")]
    pub command: CommandVariable,
    pub select: ComponentSelection,
    /// Ticks with every component finite (before thinning), and the stretches they form.
    pub rows: usize,
    pub trajectories: usize,
    /// Correlation of each component (`pc_01` first) with the command, as in Fig. 6.29.
    pub correlations: Vec<(String, f64)>,
    /// The forward chaining (empty for `Top`).
    pub chain: Vec<ChainStep>,
    /// The components kept, in the order they were added (Table 6.8).
    pub inputs: Vec<String>,
    /// The 5-fold CV NMSE by trajectory of the linear regression on the kept components
    /// (Table 6.9).
    pub pcr_cv_nmse: f64,
    /// The network on them (Table 6.10).
    pub network: AnnTrainReport,
    pub seconds: f64,
}

fn task_name<S: serde::Serializer>(t: &Task, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(t.name())
}

fn command_name<S: serde::Serializer>(c: &CommandVariable, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(c.state_name())
}

impl std::fmt::Display for PcrReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} on principal components ({:?}): {} ticks in {} stretches",
            self.task.name(),
            self.select,
            self.rows,
            self.trajectories
        )?;
        let mut top: Vec<&(String, f64)> = self.correlations.iter().collect();
        top.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
        let top: Vec<String> = top
            .iter()
            .take(5)
            .map(|(n, r)| format!("{n} {r:+.2}"))
            .collect();
        writeln!(
            f,
            "  strongest correlations with the command: {}",
            top.join(", ")
        )?;
        for (i, s) in self.chain.iter().enumerate() {
            let kept = if i < self.inputs.len() {
                ""
            } else {
                "  (dropped)"
            };
            writeln!(
                f,
                "  + {:<6} {PCR_FOLDS}-fold CV NMSE (linear) {:.4}{kept}",
                s.feature, s.cv_nmse
            )?;
        }
        writeln!(
            f,
            "  PCR on {}: {PCR_FOLDS}-fold CV NMSE {:.4}",
            self.inputs.join(", "),
            self.pcr_cv_nmse
        )?;
        write!(
            f,
            "network -> {}: hidden {} (test NMSE {:.4}), {:.1} s",
            self.command.state_name(),
            self.network.hidden,
            self.network.test_nmse,
            self.seconds
        )
    }
}

/// Least squares with an intercept: the coefficients (bias last) of `y ≈ X·w + b` over
/// `rows` of `data` (its states, `d` columns).
fn fit_linear(data: &Dataset, rows: &[usize]) -> Option<DVector<f64>> {
    let d = data.state_names.len();
    let mut xtx = DMatrix::<f64>::zeros(d + 1, d + 1);
    let mut xty = DVector::<f64>::zeros(d + 1);
    let mut x = vec![1.0; d + 1];
    for &r in rows {
        x[..d].copy_from_slice(data.state(r));
        let y = data.velocities[r];
        for i in 0..=d {
            xty[i] += x[i] * y;
            for j in 0..=d {
                xtx[(i, j)] += x[i] * x[j];
            }
        }
    }
    let scale = (0..=d).map(|i| xtx[(i, i)]).sum::<f64>() / (d + 1) as f64;
    for i in 0..d {
        xtx[(i, i)] += RIDGE * scale.max(1e-300);
    }
    xtx.cholesky().map(|c| c.solve(&xty))
}

fn predict_linear(w: &DVector<f64>, x: &[f64]) -> f64 {
    let d = x.len();
    x.iter().zip(w.iter()).map(|(a, b)| a * b).sum::<f64>() + w[d]
}

/// The [`PCR_FOLDS`]-fold CV NMSE by trajectory of the linear regression on `data` (the
/// held-out predictions of all folds pooled).
pub fn pcr_cv_nmse(data: &Dataset, seed: u64) -> Result<f64> {
    let folds = k_fold_by_group(&data.groups, PCR_FOLDS, seed)?;
    let (mut predicted, mut target) = (Vec::new(), Vec::new());
    for fold in &folds {
        let Some(w) = fit_linear(data, &fold.train) else {
            bail!("the normal equations of a fold are singular");
        };
        for &r in &fold.test {
            predicted.push(predict_linear(&w, data.state(r)));
            target.push(data.velocities[r]);
        }
    }
    Ok(nmse(&predicted, &target)?)
}

/// Trains the behavior network on principal components (see the module doc); `tables` hold
/// the `pc_` columns, and the components finite and varying on them are the candidates.
pub fn train_pcr_behavior(
    tables: &[DemoTable],
    options: &PcrOptions,
    progress: &Progress,
) -> Result<(AnnFile, PcrReport)> {
    let started = Instant::now();
    if !matches!(options.task, Task::Corridor | Task::Avoid) {
        bail!(
            "task {}: behaviors on principal components are corridor following and obstacle \
             avoidance (thesis §6.5)",
            options.task.name()
        );
    }
    let names: Vec<String> = PC.iter().map(|f| f.name().to_string()).collect();
    let present: Vec<String> = names
        .into_iter()
        .filter(|n| tables.iter().all(|t| t.column(n).is_ok()))
        .collect();
    let pool = candidate_pool(tables, &present)?;
    if pool.is_empty() {
        bail!(
            "no pc_ column is finite and varying in the demonstrations (project the masks first)"
        );
    }
    let spec = BehaviorSpec {
        inputs: pool.clone(),
        mirror: None,
        ..BehaviorSpec::default_for(options.task, options.command)?
    };
    let reaction_rows = (REACTION_DELAY_S / median_tick_s(tables)?).round() as usize;
    let all = ann_dataset(&triplet_dataset(tables, &spec)?, reaction_rows);
    let rows = all.len();
    let correlations: Vec<(String, f64)> = (0..pool.len())
        .map(|c| {
            (
                pool[c].clone(),
                pearson(&all.state_column(c), &all.velocities),
            )
        })
        .collect();
    let max_inputs = options.max_inputs.clamp(1, pool.len());
    let selection = thin(&all, rows.div_ceil(MAX_PCR_POINTS));
    let (kept, chain): (Vec<usize>, Vec<ChainStep>) = match options.select {
        ComponentSelection::Top => ((0..max_inputs).collect(), Vec::new()),
        ComponentSelection::Pcr => {
            // Strongest correlation first: ties in the chaining go to it.
            let mut ranked: Vec<usize> = (0..pool.len()).collect();
            ranked.sort_by(|&a, &b| correlations[b].1.abs().total_cmp(&correlations[a].1.abs()));
            let stage = progress.stage("PCR forward chaining", max_inputs as u64);
            let chained = forward_chain_by(
                &ranked,
                max_inputs,
                PCR_TOLERANCE,
                &mut |c, e| {
                    stage.set_message(format_args!("+ {} (CV NMSE {e:.4})", pool[c]));
                    stage.inc(1);
                },
                |cols| pcr_cv_nmse(&with_inputs(&selection, cols), options.seed),
            )?;
            stage.finish();
            (chained.inputs, chain_steps(&chained.curve, &pool))
        }
    };
    let data = with_inputs(&all, &kept);
    let pcr = pcr_cv_nmse(
        &thin(&data, data.len().div_ceil(MAX_PCR_POINTS)),
        options.seed,
    )?;
    let (file, network) = final_network(&data, options.seed, progress)?;
    let report = PcrReport {
        task: options.task,
        command: options.command,
        select: options.select,
        rows,
        trajectories: all.n_groups(),
        correlations,
        chain,
        inputs: kept.iter().map(|&c| pool[c].clone()).collect(),
        pcr_cv_nmse: pcr,
        network,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pooled CV NMSE of an exact linear relation is 0 (to rounding), and of a
    /// relation the inputs do not carry it is about 1 (the variance is unexplained).
    #[test]
    fn pcr_cv_nmse_is_zero_for_a_linear_relation_and_one_for_noise() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = 400;
        let mut states = Vec::new();
        let (mut exact, mut noise) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let (a, b): (f64, f64) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            states.extend([a, b]);
            exact.push(0.7 * a - 2.0 * b + 0.3);
            noise.push(rng.random_range(-1.0..1.0));
        }
        let data = |v: Vec<f64>| Dataset {
            state_names: vec!["a".into(), "b".into()],
            velocity_names: vec!["y".into()],
            states: states.clone(),
            velocities: v,
            groups: (0..n).map(|i| i / 20).collect(),
            group_labels: (0..n / 20).map(|g| g.to_string()).collect(),
        };
        assert!(pcr_cv_nmse(&data(exact), 1).unwrap() < 1e-12);
        let e = pcr_cv_nmse(&data(noise), 1).unwrap();
        assert!((0.95..1.2).contains(&e), "{e}");
    }

    /// Demonstrations where κ (a reaction time later) is a linear function of pc_03 and
    /// pc_07 among eight components: PCR keeps exactly those two, the top-k selection
    /// the first k, and the network on the pair explains nearly all of κ.
    #[test]
    fn pcr_chaining_finds_the_components_the_command_depends_on() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let pcs: Vec<String> = (1..=8).map(|i| format!("pc_{i:02}")).collect();
        let csv = crate::learn::behavior::lagged_demo_csv(
            &mut rng,
            &pcs,
            ("alpha_rad", "0"),
            20,
            60,
            |cause| 0.8 * cause[2] - 0.5 * cause[6],
        );
        let table = DemoTable::parse(&csv, "pcr.csv").unwrap();
        let options = PcrOptions {
            task: Task::Corridor,
            command: CommandVariable::Curvature,
            select: ComponentSelection::Pcr,
            max_inputs: 5,
            seed: 1,
        };
        let (file, report) =
            train_pcr_behavior(std::slice::from_ref(&table), &options, &Progress::quiet()).unwrap();
        let mut kept = report.inputs.clone();
        kept.sort();
        assert_eq!(kept, ["pc_03", "pc_07"], "{report}");
        assert!(report.pcr_cv_nmse < 0.01, "{report}");
        assert!(report.network.test_nmse < 0.02, "{report}");
        assert_eq!(file.output_features, ["kappa_per_m"]);
        let top = PcrOptions {
            select: ComponentSelection::Top,
            max_inputs: 3,
            ..options.clone()
        };
        let (_, report) =
            train_pcr_behavior(std::slice::from_ref(&table), &top, &Progress::quiet()).unwrap();
        assert_eq!(report.inputs, ["pc_01", "pc_02", "pc_03"]);
        assert!(report.chain.is_empty());
        let homing = PcrOptions {
            task: Task::Homing,
            ..options
        };
        let err = train_pcr_behavior(&[table], &homing, &Progress::quiet())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("corridor following and obstacle avoidance"),
            "{err}"
        );
    }
}
