//! Scenario models (thesis §5.3): one feedforward network per scenario (corridor, open room,
//! cluttered space) predicting the path curvature κ = ω/v (or ω itself) from visual
//! features chosen for that scenario by forward chaining, trained by Levenberg–Marquardt on
//! the demonstrations recorded there (the rows whose `scenario` column names it). κ keeps
//! the path when the speed changes (§6.2.2) but cannot turn a robot that stands; ω is the
//! choice for a teacher that stops and turns in place (the shipped models are κ: on ω the
//! open and cluttered networks touched boxes, README "Scenario models").
//!
//! The data: every tick of the scenario with every candidate feature finite (and, for κ,
//! v ≥ 0.05 m/s), its features paired with the command demonstrated a reaction time later
//! ([`super::REACTION_DELAY_S`]), one group per contiguous stretch of a demonstration (a
//! demonstration that leaves the scenario breaks there), at most [`MAX_CHAIN_POINTS`] rows
//! by a uniform stride for the selection.
//!
//! The selection, as the thesis's wrapper: the candidates are the catalog features finite
//! on at least 99 % of the scenario's ticks and not constant there; mRMR
//! (`classify::select::mrmr`, relevance = mutual information with κ in three
//! equal-frequency bins — right turns, straight, left turns) ranks them and keeps the first
//! [`ScenarioModelOptions::candidates`]; forward chaining over those adds, one at a time,
//! the feature whose network has the lowest [`CHAIN_FOLDS`]-fold cross-validated test NMSE
//! by trajectory (the lower of the hidden sizes [`CHAIN_HIDDEN`], each fold's network
//! early-stopped on a fifth of its training trajectories), up to `max_inputs`, and keeps the
//! shortest prefix within [`CHAIN_TOLERANCE`] of the lowest NMSE. Then the network on the
//! kept features is trained as the behaviors' networks are (hidden size 1..=9 by test NMSE
//! on a 60/20/20 split by trajectory, `fit::fit_ann`), its input range kept for clamping.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::{ann_dataset, median_tick_s, thin, triplet_dataset, BehaviorSpec, CommandVariable};
use super::{DemoTable, REACTION_DELAY_S};
use crate::learn::ann::{train_lm, LmConfig, Samples};
use crate::learn::classify::select::{forward_chain_by, mrmr};
use crate::learn::classify::Data;
use crate::learn::dataset::Dataset;
use crate::learn::fit::{fit_ann, AnnTrainReport};
use crate::learn::metrics::{holdout_by_group, k_fold_by_group};
use crate::learn::model::AnnFile;
use crate::progress::Progress;
use crate::scenario::Scenario;
use crate::task::Task;

/// Folds of the cross-validation by trajectory that scores a feature subset.
pub const CHAIN_FOLDS: usize = 5;
/// Hidden sizes tried for every subset (the lower CV NMSE counts).
pub const CHAIN_HIDDEN: [usize; 2] = [2, 5];
/// A longer prefix of the chain must beat the shortest one by more than this NMSE.
pub const CHAIN_TOLERANCE: f64 = 0.01;
/// At most this many rows enter the selection (every subset trains 10 networks).
pub const MAX_CHAIN_POINTS: usize = 2500;
/// Epochs of a selection network (early stopping usually ends it sooner).
const CHAIN_MAX_EPOCHS: usize = 200;
/// A candidate must be finite on at least this fraction of the scenario's ticks.
const MIN_FINITE_FRACTION: f64 = 0.99;

/// What to learn.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioModelOptions {
    pub scenario: Scenario,
    /// What the network predicts: κ (the thesis) or ω.
    pub command: CommandVariable,
    /// Features mRMR passes to the forward chaining.
    pub candidates: usize,
    /// Most features the network reads (the run time reads at most 20).
    pub max_inputs: usize,
    /// Seed of the folds, the splits and the weights.
    pub seed: u64,
}

/// One step of the forward chaining.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChainStep {
    /// The feature added.
    pub feature: String,
    /// The CV test NMSE with it and all before it.
    pub cv_nmse: f64,
}

/// What training a scenario model did.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioModelReport {
    pub scenario: Scenario,
    /// The command predicted (`kappa_per_m` or `omega_rad_s`).
    #[serde(serialize_with = "command_name")]
    pub command: CommandVariable,
    /// Ticks of the scenario with v ≥ 0.05 m/s and every candidate finite (before thinning).
    pub rows: usize,
    /// Stretches of demonstration they form.
    pub trajectories: usize,
    /// The mRMR ranking the chaining went over, best first.
    pub candidates: Vec<String>,
    pub chain: Vec<ChainStep>,
    /// The features kept, in the order they were added.
    pub inputs: Vec<String>,
    /// The final network's hidden-size selection.
    pub network: AnnTrainReport,
    pub seconds: f64,
}

impl std::fmt::Display for ScenarioModelReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} scenario model: {} ticks in {} stretches; candidates by mRMR: {}",
            self.scenario,
            self.rows,
            self.trajectories,
            self.candidates.join(", ")
        )?;
        for (i, s) in self.chain.iter().enumerate() {
            let kept = if i < self.inputs.len() {
                ""
            } else {
                "  (dropped)"
            };
            writeln!(
                f,
                "  + {:<36} {CHAIN_FOLDS}-fold CV NMSE {:.4}{kept}",
                s.feature, s.cv_nmse
            )?;
        }
        write!(
            f,
            "network ({}) -> {}: hidden {} (test NMSE {:.4}), {:.1} s",
            self.inputs.join(", "),
            self.command.state_name(),
            self.network.hidden,
            self.network.test_nmse,
            self.seconds
        )
    }
}

fn command_name<S: serde::Serializer>(c: &CommandVariable, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(c.state_name())
}

/// The features of `features` finite on at least [`MIN_FINITE_FRACTION`] of the rows of
/// `tables` and not constant there: the candidates of a selection.
pub(super) fn candidate_pool(tables: &[DemoTable], features: &[String]) -> Result<Vec<String>> {
    let ticks: usize = tables.iter().map(|t| t.rows.len()).sum();
    let mut pool = Vec::new();
    for name in features {
        let (mut finite, mut lo, mut hi) = (0usize, f64::INFINITY, f64::NEG_INFINITY);
        for t in tables {
            let c = t.column(name)?;
            for r in &t.rows {
                if r[c].is_finite() {
                    finite += 1;
                    (lo, hi) = (lo.min(r[c]), hi.max(r[c]));
                }
            }
        }
        if finite as f64 >= MIN_FINITE_FRACTION * ticks as f64 && hi - lo > 1e-9 {
            pool.push(name.clone());
        }
    }
    Ok(pool)
}

/// The scenario's rows of `tables` as the network's data set over `features`: inputs the
/// features of a tick, output the command (κ or ω) a reaction time later.
pub(super) fn scenario_dataset(
    tables: &[DemoTable],
    scenario: Scenario,
    command: CommandVariable,
    features: &[String],
) -> Result<Dataset> {
    let spec = BehaviorSpec {
        task: Task::Scenario,
        command,
        inputs: features.to_vec(),
        mirror: None,
        require: None,
        speed_input: None,
        arrives: false,
    };
    let reaction_rows = (REACTION_DELAY_S / median_tick_s(tables)?).round() as usize;
    let triplets = triplet_dataset(tables, &spec)
        .with_context(|| format!("the {scenario} rows of the demonstrations"))?;
    Ok(ann_dataset(&triplets, reaction_rows))
}

/// The columns `cols` of a network data set (inputs), the outputs kept.
pub(super) fn with_inputs(data: &Dataset, cols: &[usize]) -> Dataset {
    let d = data.state_names.len();
    Dataset {
        state_names: cols.iter().map(|&c| data.state_names[c].clone()).collect(),
        velocity_names: data.velocity_names.clone(),
        states: (0..data.len())
            .flat_map(|i| cols.iter().map(move |&c| data.states[i * d + c]))
            .collect(),
        velocities: data.velocities.clone(),
        groups: data.groups.clone(),
        group_labels: data.group_labels.clone(),
    }
}

/// The [`CHAIN_FOLDS`]-fold CV test NMSE by trajectory of a network on `data` (the lower
/// over [`CHAIN_HIDDEN`]); each fold's network early-stops on a fifth of its training
/// trajectories.
fn cv_nmse(data: &Dataset, seed: u64) -> Result<f64> {
    let samples = Samples::new(
        &data.states,
        &data.velocities,
        data.state_names.len(),
        data.velocity_names.len(),
    )?;
    let folds = k_fold_by_group(&data.groups, CHAIN_FOLDS, seed)?;
    let config = LmConfig {
        seed,
        max_epochs: CHAIN_MAX_EPOCHS,
        ..LmConfig::default()
    };
    let mut best = f64::INFINITY;
    for hidden in CHAIN_HIDDEN {
        let mut total = 0.0;
        for fold in &folds {
            let groups: Vec<usize> = fold.train.iter().map(|&i| data.groups[i]).collect();
            let inner = holdout_by_group(&groups, 0.8, seed)?;
            let pick = |rows: &[usize]| rows.iter().map(|&k| fold.train[k]).collect::<Vec<_>>();
            let (train, validation) = (pick(&inner.train), pick(&inner.test));
            let fit = train_lm(&samples, hidden, &train, &validation, &config, &mut |_| {})?;
            total += samples.nmse(&fit.ann, &fold.test)?;
        }
        best = best.min(total / folds.len() as f64);
    }
    Ok(best)
}

/// The network on the chosen inputs, trained as the behaviors' networks are: hidden size
/// 1..=9 by test NMSE on a 60/20/20 split by trajectory, on at most
/// [`super::MAX_ANN_POINTS`] rows by a uniform stride.
pub(super) fn final_network(
    data: &Dataset,
    seed: u64,
    progress: &Progress,
) -> Result<(AnnFile, AnnTrainReport)> {
    let data = thin(data, data.len().div_ceil(super::MAX_ANN_POINTS));
    let config = LmConfig {
        seed,
        ..LmConfig::default()
    };
    fit_ann(&data, 1..=9, &config, progress)
}

/// A forward chaining's curve (candidate index, CV NMSE) by the candidates' names.
pub(super) fn chain_steps(curve: &[(usize, f64)], names: &[String]) -> Vec<ChainStep> {
    curve
        .iter()
        .map(|&(c, e)| ChainStep {
            feature: names[c].clone(),
            cv_nmse: e,
        })
        .collect()
}

/// Equal-frequency tercile (0 right turn, 1 straight, 2 left turn) of every output.
fn terciles(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut class = vec![0; values.len()];
    for (rank, &i) in order.iter().enumerate() {
        class[i] = rank * 3 / values.len().max(1);
    }
    class
}

/// Trains the scenario model of `options.scenario` on `tables` (the app layer passes every
/// catalog feature the files have as `features`).
pub fn train_scenario_model(
    tables: &[DemoTable],
    features: &[String],
    options: &ScenarioModelOptions,
    progress: &Progress,
) -> Result<(AnnFile, ScenarioModelReport)> {
    let started = Instant::now();
    let scenario = options.scenario;
    let tables: Vec<DemoTable> = tables
        .iter()
        .map(|t| t.filter_rows(|t, i| t.scenario[i] == Some(scenario)))
        .collect();
    let ticks: usize = tables.iter().map(|t| t.rows.len()).sum();
    if ticks < 100 {
        bail!("{ticks} ticks labelled {scenario} in the demonstrations: at least 100 are needed");
    }
    let pool = candidate_pool(&tables, features)?;
    if pool.is_empty() {
        bail!("no feature is finite and varying on the {scenario} ticks");
    }
    let all = scenario_dataset(&tables, scenario, options.command, &pool)?;
    let rows = all.len();
    let selection = thin(&all, rows.div_ceil(MAX_CHAIN_POINTS));
    let ranked = mrmr(
        &Data {
            d: pool.len(),
            x: selection.states.clone(),
            y: terciles(&selection.velocities),
            group: selection.groups.clone(),
        },
        options.candidates.min(pool.len()),
    );
    let max_inputs = options.max_inputs.min(ranked.len());
    let stage = progress.stage(&format!("{scenario}: forward chaining"), max_inputs as u64);
    let chained = forward_chain_by(
        &ranked,
        max_inputs,
        CHAIN_TOLERANCE,
        &mut |c, e| {
            stage.set_message(format_args!("+ {} (CV NMSE {e:.4})", pool[c]));
            stage.inc(1);
        },
        |cols| cv_nmse(&with_inputs(&selection, cols), options.seed),
    )?;
    stage.finish();
    let (file, network) =
        final_network(&with_inputs(&all, &chained.inputs), options.seed, progress)?;
    let report = ScenarioModelReport {
        scenario,
        command: options.command,
        rows,
        trajectories: all.n_groups(),
        candidates: ranked.iter().map(|&c| pool[c].clone()).collect(),
        chain: chain_steps(&chained.curve, &pool),
        inputs: chained.inputs.iter().map(|&c| pool[c].clone()).collect(),
        network,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Demonstration rows where κ (a reaction time later) is a function of two of five
    /// columns: the chaining keeps those two and not the noise columns.
    #[test]
    fn forward_chaining_finds_the_features_the_curvature_depends_on() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let names: Vec<String> = (0..5).map(|i| format!("f{i}")).collect();
        let csv = crate::learn::behavior::lagged_demo_csv(
            &mut rng,
            &names,
            ("scenario", "corridor"),
            24,
            80,
            |cause| (1.5 * cause[1]).tanh() - 0.8 * cause[3],
        );
        let table = DemoTable::parse(&csv, "s.csv").unwrap();
        let options = ScenarioModelOptions {
            scenario: Scenario::Corridor,
            command: CommandVariable::Curvature,
            candidates: 5,
            max_inputs: 4,
            seed: 1,
        };
        let features: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let (file, report) =
            train_scenario_model(&[table], &features, &options, &Progress::quiet()).unwrap();
        let mut kept = report.inputs.clone();
        kept.sort();
        assert_eq!(kept, ["f1", "f3"], "{report}");
        assert_eq!(file.output_features, ["kappa_per_m"]);
        // The relation is exact and smooth: the final network explains nearly all of it.
        assert!(report.network.test_nmse < 0.02, "{report}");
        // The same rows as ω (v is constant, so ω = 0.3 κ): the same inputs, output ω.
        let table = DemoTable::parse(&csv, "s.csv").unwrap();
        let omega = ScenarioModelOptions {
            command: CommandVariable::Omega,
            ..options.clone()
        };
        let (file, report) =
            train_scenario_model(&[table], &features, &omega, &Progress::quiet()).unwrap();
        let mut kept_omega = report.inputs.clone();
        kept_omega.sort();
        assert_eq!(kept_omega, ["f1", "f3"], "{report}");
        assert_eq!(file.output_features, ["omega_rad_s"]);
        // No other scenario's rows: refused with the count.
        let options = ScenarioModelOptions {
            scenario: Scenario::Open,
            ..options
        };
        let table = DemoTable::parse(&csv, "s.csv").unwrap();
        let err = train_scenario_model(&[table], &features, &options, &Progress::quiet())
            .unwrap_err()
            .to_string();
        assert!(err.contains("0 ticks labelled open"), "{err}");
    }
}
