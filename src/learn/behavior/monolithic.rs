//! Monolithic behavior fusion (thesis §7.2.1): one learned controller for corridor
//! following and obstacle avoidance together, taught by the sonar wander (`record --task
//! scenario`: the wander with a random heading change every 4 s on average, so the data is
//! not dominated by aligned states) and learned by the instance-based learner of
//! `learn::instance` on features chosen by forward chaining with inter-scenario
//! validation.
//!
//! The data: every tick with a scenario label (the `scenario` column: corridor, open,
//! cluttered) and every candidate finite, its features paired with the command (κ, or ω)
//! demonstrated a reaction time later ([`super::REACTION_DELAY_S`]), one group per stretch
//! of a demonstration within one scenario. Unlabelled ticks are left out, and so are the
//! ticks before a demonstration's first turn (`turn_flag` 0: the flag, set by every turn
//! and never cleared, then says only that the episode has just begun; a learner reading it
//! would answer a fresh start with the straight drives of those first seconds, and at run
//! time nothing would turn it — measured: a robot driving straight into a box). The heading
//! perturbations are in the data as the thesis's were (the teacher's turns to a random
//! heading, a fifth of the ticks): the output clustering is what keeps them from the answer
//! where the neighbours mostly did something else.
//!
//! The selection (§7.2.1, Fig. 7.11–7.12): the candidates are the catalog features finite
//! on at least 99 % of the ticks and not constant; forward chaining scores a subset by the
//! inter-scenario validation — for each scenario, the scaled constant model (k =
//! `k_select`, no clustering) on the other two scenarios' ticks predicting its ticks — as
//! the mean of the three RMSEs, and keeps the shortest prefix within
//! [`CHAIN_TOLERANCE_KAPPA`] (0.001 deg/cm, the thesis's stopping step) of the lowest. The
//! thesis chained each validation apart and kept the features chosen in two of three; on
//! our data the three chains agreed on one feature (`turn_flag`) and the model reading it
//! alone drove into every wall, so one chain on the mean is what is written here. Then k
//! over `ks` by the same mean, and the report's validation table in the shape
//! of Table 7.2: 5-fold by trajectory over all scenarios, each scenario against each other,
//! each against the other two, without and with the output clustering.
//!
//! Every RMSE is in the command's unit (κ in 1/m: 1 deg/cm = 1.745 1/m; ω in rad/s).

use std::time::Instant;

use anyhow::{bail, Result};
use rayon::prelude::*;
use serde::Serialize;

use super::scenario_model::{candidate_pool, scenario_dataset};
use super::{CommandVariable, DemoTable};
use crate::learn::classify::select::forward_chain_by;
use crate::learn::dataset::Dataset;
use crate::learn::fit::AnnTrainReport;
use crate::learn::instance::{distance_weights, predict_rows, Local, Scaling, MAX_NEIGHBOURS};
use crate::learn::metrics::k_fold_by_group;
use crate::learn::model::{AnnFile, InstanceFile, FORMAT_VERSION, KIND_INSTANCE};
use crate::perception::features::Feature;
use crate::progress::Progress;
use crate::scenario::Scenario;

/// The chaining's stopping step for κ: 0.001 deg/cm in 1/m (for ω, times 0.3 m/s, the
/// teacher's cruise speed).
pub const CHAIN_TOLERANCE_KAPPA: f64 = 0.001 * std::f64::consts::PI / 180.0 / 0.01;
/// Training rows of one validation in the selection (a uniform stride over them).
pub const SELECT_TRAIN_ROWS: usize = 2000;
/// Validation rows of one validation in the selection.
pub const SELECT_TEST_ROWS: usize = 800;
/// Most instances the model keeps (a uniform stride over the data): the run-time query
/// reads them all.
pub const MAX_INSTANCES: usize = 6000;
/// Folds of the validation table's cross-validation by trajectory.
pub const TABLE_FOLDS: usize = 5;

/// Which learner the monolithic behavior is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Learner {
    /// The instance-based learner (§7.2.1): the k nearest demonstration ticks answer.
    Instance,
    /// A feedforward network (§7.2.2) on the previous turn, the centroid, β, the axis
    /// ratio (as the LWR chaining keeps them) and the frontal partitions.
    Network,
}

/// What to learn.
#[derive(Debug, Clone, PartialEq)]
pub struct MonolithicOptions {
    pub command: CommandVariable,
    /// Most features the chaining adds (the thesis stops at 20).
    pub max_inputs: usize,
    /// Neighbours of the constant model that scores the subsets.
    pub k_select: usize,
    /// The k tried for the final model.
    pub ks: Vec<usize>,
    /// The output clustering's gap (`None`: no clustering), in the command's unit.
    pub cluster_gap: Option<f64>,
    /// Seed of the table's folds.
    pub seed: u64,
}

/// One step of the forward chaining.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChainStep {
    pub feature: String,
    /// The mean of the three inter-scenario validations' RMSE with it and all before it.
    pub rmse: f64,
    /// Each validation's RMSE, in the order of [`Chaining::validations`].
    pub validation_rmse: Vec<f64>,
}

/// The forward chaining by inter-scenario validation, as both learners do and report it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Chaining {
    /// The inter-scenario validations, "train -> test".
    pub validations: Vec<String>,
    /// Every step taken.
    pub steps: Vec<ChainStep>,
    /// The shortest prefix of the steps within the tolerance of their lowest mean RMSE:
    /// the features kept.
    pub kept: Vec<String>,
}

impl Chaining {
    /// Chains over the columns `candidates` of `prepared` (up to `max_inputs`), scoring a
    /// subset by the mean of `per_validation` (one RMSE per validation); returns the report
    /// and the kept columns.
    fn run(
        prepared: &Prepared,
        candidates: &[usize],
        max_inputs: usize,
        command: CommandVariable,
        per_validation: &(dyn Fn(&[usize]) -> Vec<f64> + Sync),
        progress: &Progress,
    ) -> Result<(Self, Vec<usize>)> {
        let tolerance = match command {
            CommandVariable::Curvature => CHAIN_TOLERANCE_KAPPA,
            CommandVariable::Omega => CHAIN_TOLERANCE_KAPPA * 0.3,
        };
        let pool = &prepared.pool;
        let stage = progress.stage("forward chaining", max_inputs as u64);
        let chained = forward_chain_by(
            candidates,
            max_inputs,
            tolerance,
            &mut |c, e| {
                stage.set_message(format_args!("+ {} (mean RMSE {e:.4})", pool[c]));
                stage.inc(1);
            },
            |cols| Ok::<f64, anyhow::Error>(mean(&per_validation(cols))),
        )?;
        stage.finish();
        let order: Vec<usize> = chained.curve.iter().map(|&(c, _)| c).collect();
        let steps = chained
            .curve
            .iter()
            .enumerate()
            .map(|(i, &(c, e))| ChainStep {
                feature: pool[c].clone(),
                rmse: e,
                validation_rmse: per_validation(&order[..=i]),
            })
            .collect();
        let chaining = Chaining {
            validations: prepared
                .validations
                .iter()
                .map(|(a, b)| format!("{} -> {}", names(a), names(&[*b])))
                .collect(),
            steps,
            kept: chained.inputs.iter().map(|&c| pool[c].clone()).collect(),
        };
        Ok((chaining, chained.inputs))
    }

    /// The chain as the reports print it, under `scorer` (what scored the subsets).
    fn write(&self, f: &mut std::fmt::Formatter<'_>, scorer: &str) -> std::fmt::Result {
        writeln!(
            f,
            "  forward chaining ({scorer}) by the mean RMSE of {}:",
            self.validations.join(", ")
        )?;
        for (i, s) in self.steps.iter().enumerate() {
            let each: Vec<String> = s
                .validation_rmse
                .iter()
                .map(|e| format!("{e:.4}"))
                .collect();
            let kept = if i < self.kept.len() {
                ""
            } else {
                "  (dropped)"
            };
            writeln!(
                f,
                "    + {:<34} RMSE {:.4} ({}){kept}",
                s.feature,
                s.rmse,
                each.join(" / ")
            )?;
        }
        Ok(())
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The validation RMSE of the chosen features at one k.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KPoint {
    pub k: usize,
    /// Mean over the three inter-scenario validations.
    pub rmse: f64,
}

/// One row of the validation table (Table 7.2).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationRow {
    pub train: String,
    pub test: String,
    pub test_rows: usize,
    pub rmse: f64,
    pub max_squared_error: f64,
    /// The same with the output clustering (`None` without a gap).
    pub rmse_clustered: Option<f64>,
    pub max_squared_error_clustered: Option<f64>,
}

/// What training the monolithic model did.
#[derive(Debug, Clone, Serialize)]
pub struct MonolithicReport {
    /// `kappa_per_m` or `omega_rad_s`.
    pub command: String,
    /// Ticks per scenario (corridor, open, cluttered) with every candidate finite.
    pub rows: [usize; Scenario::COUNT],
    pub trajectories: usize,
    pub candidates: Vec<String>,
    /// The selection; its kept features are the model's inputs.
    pub chain: Chaining,
    /// Neighbours of the model that scored the subsets.
    pub k_select: usize,
    pub k_curve: Vec<KPoint>,
    pub k: usize,
    pub cluster_gap: Option<f64>,
    pub validation: Vec<ValidationRow>,
    /// Instances in the model file.
    pub instances: usize,
    pub seconds: f64,
}

impl std::fmt::Display for MonolithicReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "monolithic instance model of {}: {} / {} / {} ticks (corridor / open / cluttered) in {} stretches, {} candidates",
            self.command,
            self.rows[0],
            self.rows[1],
            self.rows[2],
            self.trajectories,
            self.candidates.len()
        )?;
        self.chain
            .write(f, &format!("constant model, k = {}", self.k_select))?;
        let curve: Vec<String> = self
            .k_curve
            .iter()
            .map(|p| format!("{} {:.4}", p.k, p.rmse))
            .collect();
        writeln!(
            f,
            "k by mean validation RMSE: {} -> k = {}",
            curve.join(", "),
            self.k
        )?;
        writeln!(
            f,
            "{:<28} {:<12} {:>6} {:>8} {:>9} {:>10} {:>11}",
            "train", "test", "rows", "RMSE", "max sq", "RMSE clus", "max sq clus"
        )?;
        for r in &self.validation {
            let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
            writeln!(
                f,
                "{:<28} {:<12} {:>6} {:>8.4} {:>9.4} {:>10} {:>11}",
                r.train,
                r.test,
                r.test_rows,
                r.rmse,
                r.max_squared_error,
                opt(r.rmse_clustered),
                opt(r.max_squared_error_clustered)
            )?;
        }
        write!(f, "{} instances, {:.1} s", self.instances, self.seconds)
    }
}

/// The rows of `data` (all columns) with the scenario of each.
struct Labelled {
    data: Dataset,
    scenario: Vec<usize>,
}

impl Labelled {
    fn d(&self) -> usize {
        self.data.state_names.len()
    }

    fn rows_of(&self, scenarios: &[usize]) -> Vec<usize> {
        (0..self.data.len())
            .filter(|&i| scenarios.contains(&self.scenario[i]))
            .collect()
    }

    /// Training rows of the scenarios `train`, validation rows of `test`, thinned to at
    /// most [`SELECT_TRAIN_ROWS`] and [`SELECT_TEST_ROWS`].
    fn split(&self, train: &[usize], test: usize) -> (Vec<usize>, Vec<usize>) {
        (
            at_most(&self.rows_of(train), SELECT_TRAIN_ROWS),
            at_most(&self.rows_of(&[test]), SELECT_TEST_ROWS),
        )
    }

    /// (RMSE, max squared error) of predicting `test` from `train` on columns `cols`.
    fn errors(
        &self,
        cols: &[usize],
        w: &[f64],
        train: &[usize],
        test: &[usize],
        local: Local,
    ) -> (f64, f64) {
        let p = predict_rows(
            &self.data.states,
            self.d(),
            &self.data.velocities,
            cols,
            w,
            train,
            test,
            local,
        );
        let (mut sum, mut max) = (0.0, 0.0f64);
        for (p, &t) in p.iter().zip(test) {
            let e = (p - self.data.velocities[t]).powi(2);
            sum += e;
            max = max.max(e);
        }
        ((sum / test.len().max(1) as f64).sqrt(), max)
    }
}

/// Every `stride`-th of `rows` so that at most `max` are left.
fn at_most(rows: &[usize], max: usize) -> Vec<usize> {
    rows.iter()
        .step_by(rows.len().div_ceil(max).max(1))
        .copied()
        .collect()
}

fn names(scenarios: &[usize]) -> String {
    scenarios
        .iter()
        .map(|&s| Scenario::ALL[s].name())
        .collect::<Vec<_>>()
        .join("+")
}

/// The labelled data of every scenario and the inter-scenario validations.
struct Prepared {
    all: Labelled,
    /// The candidate features, the columns of `all`.
    pool: Vec<String>,
    /// Rows per scenario.
    rows: [usize; Scenario::COUNT],
    /// (training scenarios, validation scenario): each scenario against the other two.
    validations: Vec<(Vec<usize>, usize)>,
    /// The (training rows, validation rows) of each validation, at most
    /// [`SELECT_TRAIN_ROWS`] and [`SELECT_TEST_ROWS`].
    splits: Vec<(Vec<usize>, Vec<usize>)>,
}

/// Reads the labelled ticks of `tables` over the candidates among `features` (see the
/// module doc) and cuts the inter-scenario validations.
fn prepare(
    tables: &[DemoTable],
    features: &[String],
    command: CommandVariable,
) -> Result<Prepared> {
    let flag = Feature::TurnFlag.info().name;
    let labelled: Vec<DemoTable> = tables
        .iter()
        .map(|t| {
            let c = t.column(flag).ok();
            t.filter_rows(|t, i| t.scenario[i].is_some() && c.is_none_or(|c| t.rows[i][c] != 0.0))
        })
        .collect();
    let pool = candidate_pool(&labelled, features)?;
    if pool.is_empty() {
        bail!("no feature is finite and varying on the labelled ticks");
    }
    // One data set per scenario, concatenated with the groups renumbered.
    let mut all = Labelled {
        data: Dataset {
            state_names: pool.clone(),
            velocity_names: vec![command.state_name().to_string()],
            states: Vec::new(),
            velocities: Vec::new(),
            groups: Vec::new(),
            group_labels: Vec::new(),
        },
        scenario: Vec::new(),
    };
    let mut rows = [0usize; Scenario::COUNT];
    for (si, &s) in Scenario::ALL.iter().enumerate() {
        let of_s: Vec<DemoTable> = labelled
            .iter()
            .map(|t| t.filter_rows(|t, i| t.scenario[i] == Some(s)))
            .collect();
        let ticks: usize = of_s.iter().map(|t| t.rows.len()).sum();
        if ticks < 100 {
            bail!("{ticks} ticks labelled {s} in the demonstrations: the inter-scenario validation needs at least 100 of each scenario");
        }
        let d = scenario_dataset(&of_s, s, command, &pool)?;
        rows[si] = d.len();
        let offset = all.data.group_labels.len();
        all.data.states.extend_from_slice(&d.states);
        all.data.velocities.extend_from_slice(&d.velocities);
        all.data.groups.extend(d.groups.iter().map(|g| g + offset));
        all.data
            .group_labels
            .extend(d.group_labels.iter().map(|l| format!("{s}:{l}")));
        all.scenario.extend(std::iter::repeat_n(si, d.len()));
    }
    // Leave one scenario out: train on the other two, validate on it.
    let validations: Vec<(Vec<usize>, usize)> = (0..Scenario::COUNT)
        .map(|s| ((0..Scenario::COUNT).filter(|&o| o != s).collect(), s))
        .collect();
    let splits = validations.iter().map(|(a, b)| all.split(a, *b)).collect();
    Ok(Prepared {
        all,
        pool,
        rows,
        validations,
        splits,
    })
}

/// One validation of the table: train and test scenario names, test rows, the plain
/// model's (RMSE, largest squared error) and the clustered one's.
type ScoredValidation = (String, String, usize, (f64, f64), Option<(f64, f64)>);

/// Trains the monolithic instance model on `tables` (the app layer passes every catalog
/// feature the files have but the homing ones as `features`).
pub fn train_monolithic(
    tables: &[DemoTable],
    features: &[String],
    options: &MonolithicOptions,
    progress: &Progress,
) -> Result<(InstanceFile, MonolithicReport)> {
    let started = Instant::now();
    if !(1..=MAX_NEIGHBOURS).contains(&options.k_select)
        || options.ks.iter().any(|k| !(1..=MAX_NEIGHBOURS).contains(k))
        || options.ks.is_empty()
    {
        bail!("every k must be 1..={MAX_NEIGHBOURS}");
    }
    let prepared = prepare(tables, features, options.command)?;
    let Prepared {
        all,
        pool,
        rows,
        splits,
        ..
    } = &prepared;
    let w = distance_weights(&all.data.states, all.d(), Scaling::Range);
    let select = Local::Constant {
        k: options.k_select,
        cluster_gap: None,
    };
    let per_validation = |cols: &[usize], local: Local| -> Vec<f64> {
        splits
            .iter()
            .map(|(train, test)| all.errors(cols, &w, train, test, local).0)
            .collect()
    };
    let candidates: Vec<usize> = (0..pool.len()).collect();
    let (chain, cols) = Chaining::run(
        &prepared,
        &candidates,
        options.max_inputs.min(pool.len()),
        options.command,
        &|cols| per_validation(cols, select),
        progress,
    )?;
    // k by the mean validation RMSE.
    let k_curve: Vec<KPoint> = options
        .ks
        .par_iter()
        .map(|&k| {
            let local = Local::Constant {
                k,
                cluster_gap: None,
            };
            KPoint {
                k,
                rmse: mean(&per_validation(&cols, local)),
            }
        })
        .collect();
    let k = k_curve
        .iter()
        .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .map(|p| p.k)
        .expect("ks is not empty");
    // The validation table.
    let mut jobs: Vec<(String, String, Vec<usize>, Vec<usize>)> = Vec::new();
    let everything: Vec<usize> = (0..all.data.len()).collect();
    for fold in k_fold_by_group(&all.data.groups, TABLE_FOLDS, options.seed)? {
        jobs.push((
            format!("{TABLE_FOLDS}-fold by trajectory"),
            "fold".into(),
            at_most(&fold.train, 3 * SELECT_TRAIN_ROWS),
            at_most(&fold.test, SELECT_TEST_ROWS),
        ));
    }
    for a in 0..Scenario::COUNT {
        for b in 0..Scenario::COUNT {
            if a != b {
                let (train, test) = all.split(&[a], b);
                jobs.push((names(&[a]), names(&[b]), train, test));
            }
        }
    }
    for ((train_s, test_s), (train, test)) in prepared.validations.iter().zip(splits) {
        jobs.push((
            names(train_s),
            names(&[*test_s]),
            train.clone(),
            test.clone(),
        ));
    }
    let scored: Vec<ScoredValidation> = jobs
        .par_iter()
        .map(|(a, b, train, test)| {
            let plain = all.errors(
                &cols,
                &w,
                train,
                test,
                Local::Constant {
                    k,
                    cluster_gap: None,
                },
            );
            let clustered = options.cluster_gap.map(|g| {
                all.errors(
                    &cols,
                    &w,
                    train,
                    test,
                    Local::Constant {
                        k,
                        cluster_gap: Some(g),
                    },
                )
            });
            (a.clone(), b.clone(), test.len(), plain, clustered)
        })
        .collect();
    let mut validation: Vec<ValidationRow> = Vec::new();
    // The folds as one row: RMSE over all their rows, the largest squared error.
    let folds: Vec<_> = scored.iter().take(TABLE_FOLDS).collect();
    let pool_rows = |f: &dyn Fn(&ScoredValidation) -> Option<(f64, f64)>| {
        let n: usize = folds.iter().map(|r| r.2).sum();
        let mut sum = 0.0;
        let mut max = 0.0f64;
        for r in &folds {
            let (rmse, m) = f(r)?;
            sum += rmse * rmse * r.2 as f64;
            max = max.max(m);
        }
        Some(((sum / n.max(1) as f64).sqrt(), max))
    };
    let plain = pool_rows(&|r| Some(r.3)).expect("plain errors always exist");
    let clustered = pool_rows(&|r| r.4);
    validation.push(ValidationRow {
        train: folds[0].0.clone(),
        test: "the held-out fold".into(),
        test_rows: folds.iter().map(|r| r.2).sum(),
        rmse: plain.0,
        max_squared_error: plain.1,
        rmse_clustered: clustered.map(|c| c.0),
        max_squared_error_clustered: clustered.map(|c| c.1),
    });
    for r in scored.iter().skip(TABLE_FOLDS) {
        validation.push(ValidationRow {
            train: r.0.clone(),
            test: r.1.clone(),
            test_rows: r.2,
            rmse: r.3 .0,
            max_squared_error: r.3 .1,
            rmse_clustered: r.4.map(|c| c.0),
            max_squared_error_clustered: r.4.map(|c| c.1),
        });
    }
    // The model: the chosen columns of (at most MAX_INSTANCES) rows, weights over them.
    let kept = at_most(&everything, MAX_INSTANCES);
    let d = all.d();
    let instances: Vec<Vec<f64>> = kept
        .iter()
        .map(|&i| cols.iter().map(|&c| all.data.states[i * d + c]).collect())
        .collect();
    let flat: Vec<f64> = instances.iter().flatten().copied().collect();
    let file = InstanceFile {
        format_version: FORMAT_VERSION,
        kind: KIND_INSTANCE.to_string(),
        input_features: cols.iter().map(|&c| pool[c].clone()).collect(),
        output_features: vec![options.command.state_name().to_string()],
        distance_weights: distance_weights(&flat, cols.len(), Scaling::Range),
        k,
        cluster_gap: options.cluster_gap,
        outputs: kept.iter().map(|&i| all.data.velocities[i]).collect(),
        instances,
    };
    file.validate()?;
    let report = MonolithicReport {
        command: options.command.state_name().to_string(),
        rows: *rows,
        trajectories: all.data.group_labels.len(),
        candidates: pool.clone(),
        chain,
        k_select: options.k_select,
        k_curve,
        k,
        cluster_gap: options.cluster_gap,
        validation,
        instances: file.outputs.len(),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

/// The candidates of the network fusion (thesis §7.2.2, Table 7.3): the previous turn,
/// the x of the floor region's centroid, β and the ratio of the ellipse's axes.
pub const NETWORK_CANDIDATES: [Feature; 4] = [
    Feature::TurnFlag,
    Feature::CentroidX,
    Feature::Beta,
    Feature::AxisRatio,
];
/// The frontal partitions whose (dmin, θmin) a network variant adds (Table 7.5: none, two,
/// four or eight uniform segments of the front half).
pub const PARTITIONS: [usize; 4] = [0, 2, 4, 8];
/// Neighbours of the locally weighted regression that scores the candidate subsets.
pub const LWR_NEIGHBOURS: usize = 24;
/// Hidden neurons of the variant table's networks (the final one chooses 1..=9).
pub const VARIANT_HIDDEN: usize = 5;

/// The catalog names of the (dmin, θmin) of `n` frontal partitions.
pub fn partition_features(n: usize) -> Vec<String> {
    (0..n)
        .flat_map(|i| {
            [
                format!("part{n}_{i}_dmin_m"),
                format!("part{n}_{i}_theta_min_rad"),
            ]
        })
        .collect()
}

/// One network variant of the table (Table 7.5): the chained features plus a partition.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NetworkVariant {
    /// Frontal partitions added (0: none).
    pub partitions: usize,
    pub inputs: Vec<String>,
    /// Per validation (the order of [`Chaining::validations`]) the training
    /// and the validation RMSE.
    pub train_rmse: Vec<f64>,
    pub test_rmse: Vec<f64>,
    /// Mean of `test_rmse`: the variant with the lowest is trained.
    pub rmse: f64,
}

/// What training the network fusion did.
#[derive(Debug, Clone, Serialize)]
pub struct NetworkFusionReport {
    pub command: String,
    pub rows: [usize; Scenario::COUNT],
    pub trajectories: usize,
    /// Each candidate's correlation coefficient with the command (Table 7.3).
    pub correlations: Vec<(String, f64)>,
    /// Forward chaining over [`NETWORK_CANDIDATES`] by the locally weighted regression;
    /// its kept features lead every variant's inputs.
    pub chain: Chaining,
    /// A network on every combination of at least two candidates (Table 7.4).
    pub combinations: Vec<NetworkVariant>,
    pub variants: Vec<NetworkVariant>,
    /// The partitions of the variant trained.
    pub partitions: usize,
    /// The final network's hidden-size selection.
    pub network: AnnTrainReport,
    pub seconds: f64,
}

impl std::fmt::Display for NetworkFusionReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "monolithic network of {}: {} / {} / {} ticks (corridor / open / cluttered) in {} stretches",
            self.command, self.rows[0], self.rows[1], self.rows[2], self.trajectories
        )?;
        let corr: Vec<String> = self
            .correlations
            .iter()
            .map(|(n, r)| format!("{n} {r:+.3}"))
            .collect();
        writeln!(f, "  correlation with the command: {}", corr.join(", "))?;
        self.chain.write(f, &format!("LWR, k = {LWR_NEIGHBOURS}"))?;
        writeln!(
            f,
            "  combinations ({VARIANT_HIDDEN} hidden), mean training / validation RMSE:"
        )?;
        for v in &self.combinations {
            writeln!(
                f,
                "    {:<48} {:.4} / {:.4}",
                v.inputs.join(", "),
                mean(&v.train_rmse),
                v.rmse
            )?;
        }
        writeln!(
            f,
            "  variants ({VARIANT_HIDDEN} hidden), training / validation RMSE per validation:"
        )?;
        for v in &self.variants {
            let each: Vec<String> = v
                .train_rmse
                .iter()
                .zip(&v.test_rmse)
                .map(|(a, b)| format!("{a:.4}/{b:.4}"))
                .collect();
            writeln!(
                f,
                "    {} + {} partitions: {}  mean validation {:.4}",
                self.chain.kept.join(", "),
                v.partitions,
                each.join("  "),
                v.rmse
            )?;
        }
        write!(
            f,
            "network on {} partitions: hidden {} (test NMSE {:.4}), {:.1} s",
            self.partitions, self.network.hidden, self.network.test_nmse, self.seconds
        )
    }
}

/// RMSE of `ann` on `rows` of `data`.
fn network_rmse(ann: &crate::learn::ann::Ann, data: &Dataset, rows: &[usize]) -> Result<f64> {
    let rows = data.select_rows(rows);
    let predicted = ann.predict_rows(&rows.states)?;
    Ok(crate::learn::metrics::rmse(&predicted, &rows.velocities)?)
}

/// Trains the monolithic network (thesis §7.2.2) on `tables`: forward chaining over
/// [`NETWORK_CANDIDATES`] by the locally weighted regression's mean inter-scenario RMSE,
/// then one network per [`PARTITIONS`] variant on the kept features plus the frontal
/// partitions' (dmin, θmin), scored by the same validations; the best variant is trained
/// on every tick (hidden 1..=9 by test NMSE on a 60/20/20 split by trajectory).
pub fn train_monolithic_network(
    tables: &[DemoTable],
    features: &[String],
    command: CommandVariable,
    seed: u64,
    progress: &Progress,
) -> Result<(AnnFile, NetworkFusionReport)> {
    use super::scenario_model::with_inputs;
    use crate::learn::ann::{train_lm, LmConfig, Samples};
    use crate::learn::metrics::holdout_by_group;
    let started = Instant::now();
    let prepared = prepare(tables, features, command)?;
    let Prepared {
        all,
        pool,
        rows,
        splits,
        ..
    } = &prepared;
    let column = |name: &str| {
        pool.iter().position(|p| p == name).ok_or_else(|| {
            anyhow::anyhow!("{name} is not finite on 99 % of the labelled ticks (or missing): the network fusion needs it")
        })
    };
    let candidates: Vec<usize> = NETWORK_CANDIDATES
        .iter()
        .map(|f| column(f.info().name))
        .collect::<Result<_>>()?;
    // Table 7.3: each candidate's correlation with the command.
    let correlations: Vec<(String, f64)> = candidates
        .iter()
        .map(|&c| {
            let x = all.data.state_column(c);
            (
                pool[c].clone(),
                crate::learn::metrics::pearson(&x, &all.data.velocities),
            )
        })
        .collect();
    let w = distance_weights(&all.data.states, all.d(), Scaling::Range);
    let lwr = Local::Linear { k: LWR_NEIGHBOURS };
    let per_validation = |cols: &[usize]| -> Vec<f64> {
        splits
            .iter()
            .map(|(train, test)| all.errors(cols, &w, train, test, lwr).0)
            .collect()
    };
    let (chain, selected) = Chaining::run(
        &prepared,
        &candidates,
        candidates.len(),
        command,
        &per_validation,
        progress,
    )?;
    let config = LmConfig {
        seed,
        max_epochs: 200,
        ..LmConfig::default()
    };
    // One network (VARIANT_HIDDEN neurons) per validation on the columns `cols`.
    let score = |cols: &[usize], partitions: usize| -> Result<NetworkVariant> {
        let data = with_inputs(&all.data, cols);
        let samples = Samples::new(&data.states, &data.velocities, cols.len(), 1)?;
        let fits: Vec<Result<(f64, f64)>> = splits
            .par_iter()
            .map(|(train, test)| {
                let groups: Vec<usize> = train.iter().map(|&i| data.groups[i]).collect();
                let inner = holdout_by_group(&groups, 0.8, seed)?;
                let pick = |rows: &[usize]| rows.iter().map(|&k| train[k]).collect::<Vec<_>>();
                let fit = train_lm(
                    &samples,
                    VARIANT_HIDDEN,
                    &pick(&inner.train),
                    &pick(&inner.test),
                    &config,
                    &mut |_| {},
                )?;
                Ok((
                    network_rmse(&fit.ann, &data, train)?,
                    network_rmse(&fit.ann, &data, test)?,
                ))
            })
            .collect();
        let fits = fits.into_iter().collect::<Result<Vec<_>>>()?;
        let test_rmse: Vec<f64> = fits.iter().map(|f| f.1).collect();
        Ok(NetworkVariant {
            partitions,
            inputs: cols.iter().map(|&c| pool[c].clone()).collect(),
            train_rmse: fits.iter().map(|f| f.0).collect(),
            rmse: mean(&test_rmse),
            test_rmse,
        })
    };
    // Table 7.4: every combination of at least two of the candidates, no partitions.
    let mut combinations = Vec::new();
    for mask in 1u32..(1 << candidates.len()) {
        if mask.count_ones() >= 2 {
            let cols: Vec<usize> = (0..candidates.len())
                .filter(|i| mask & (1 << i) != 0)
                .map(|i| candidates[i])
                .collect();
            combinations.push(score(&cols, 0)?);
        }
    }
    // Table 7.5: the chain's features plus each partitioning.
    let stage = progress.stage("network variants", PARTITIONS.len() as u64);
    let mut variants = Vec::new();
    for &n in &PARTITIONS {
        let mut cols = selected.clone();
        for name in partition_features(n) {
            cols.push(column(&name)?);
        }
        variants.push(score(&cols, n)?);
        stage.inc(1);
    }
    stage.finish();
    let best = variants
        .iter()
        .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .expect("PARTITIONS is not empty")
        .clone();
    let cols: Vec<usize> = best
        .inputs
        .iter()
        .map(|n| column(n))
        .collect::<Result<_>>()?;
    let data = with_inputs(&all.data, &cols);
    let data = super::thin(&data, data.len().div_ceil(super::MAX_ANN_POINTS));
    let (file, network) = crate::learn::fit::fit_ann(
        &data,
        1..=9,
        &LmConfig {
            seed,
            ..LmConfig::default()
        },
        progress,
    )?;
    let report = NetworkFusionReport {
        command: command.state_name().to_string(),
        rows: *rows,
        trajectories: all.data.group_labels.len(),
        correlations,
        chain,
        combinations,
        variants,
        partitions: best.partitions,
        network,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Demonstration CSV text: 30 demonstrations of 60 ticks (10 Hz, 0.3 m/s) in the three
    /// scenarios in turn, random columns `names`, and ω at each tick = `omega` of the
    /// columns 0.6 s (6 ticks) earlier; `turn_flag` is ±1 throughout when among the names.
    fn demos(names: &[&str], omega: impl Fn(&[f64]) -> f64) -> DemoTable {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut csv = format!("demo,t_s,v_m_s,w_rad_s,scenario,{}\n", names.join(","));
        for demo in 0..30 {
            let scenario = Scenario::ALL[demo % 3].name();
            let mut past: Vec<Vec<f64>> = Vec::new();
            for k in 0..60 {
                let f: Vec<f64> = names
                    .iter()
                    .map(|n| match *n {
                        "turn_flag" => {
                            if rng.random_bool(0.5) {
                                1.0
                            } else {
                                -1.0
                            }
                        }
                        _ => rng.random_range(-1.0..1.0),
                    })
                    .collect();
                past.push(f.clone());
                let w = if k >= 6 { omega(&past[k - 6]) } else { 0.0 };
                let cells: Vec<String> = f.iter().map(|x| x.to_string()).collect();
                csv.push_str(&format!(
                    "{demo},{:.1},0.3,{w},{scenario},{}\n",
                    k as f64 * 0.1,
                    cells.join(",")
                ));
            }
        }
        DemoTable::parse(&csv, "m.csv").unwrap()
    }

    /// ω a smooth function of two of five columns: the chain keeps exactly those two, the
    /// validations are far below ω's spread, and the written model predicts a fresh query
    /// within the neighbours' resolution.
    #[test]
    fn the_instance_chain_keeps_the_features_the_command_depends_on() {
        let names = ["f0", "f1", "f2", "f3", "f4"];
        let omega = |f: &[f64]| 0.4 * f[1] - 0.3 * f[3];
        let table = demos(&names, omega);
        let features: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let options = MonolithicOptions {
            command: CommandVariable::Omega,
            max_inputs: 4,
            k_select: 5,
            ks: vec![1, 5, 10],
            cluster_gap: Some(0.2),
            seed: 1,
        };
        let (file, report) =
            train_monolithic(&[table], &features, &options, &Progress::quiet()).unwrap();
        let mut kept = report.chain.kept.clone();
        kept.sort();
        assert_eq!(kept, ["f1", "f3"], "{report}");
        // ω spreads over ±0.7 (std ≈ 0.29); two random inputs of 1740 ticks are resolved to
        // a few hundredths.
        for row in &report.validation {
            assert!(row.rmse < 0.08, "{report}");
        }
        let model = file.to_model().unwrap();
        let q: Vec<f64> = file
            .input_features
            .iter()
            .map(|n| if n == "f1" { 0.5 } else { -0.5 })
            .collect();
        let got = model.predict(&q, &mut Default::default());
        let want = 0.4 * 0.5 + 0.3 * 0.5;
        assert!((got - want).abs() < 0.08, "{got} vs {want}");
        // Without ticks of a scenario the validations cannot be cut: refused.
        let open_less =
            demos(&names, omega).filter_rows(|t, i| t.scenario[i] != Some(Scenario::Open));
        let err = train_monolithic(&[open_less], &features, &options, &Progress::quiet())
            .unwrap_err()
            .to_string();
        assert!(err.contains("0 ticks labelled open"), "{err}");
    }

    /// ω of β and the previous turn only: the LWR chain starts with those two and drops
    /// the centroid and the axis ratio; the network variants all validate well below ω's
    /// spread.
    #[test]
    fn the_network_chain_keeps_beta_and_the_turn() {
        let mut names: Vec<String> = NETWORK_CANDIDATES
            .iter()
            .map(|f| f.info().name.to_string())
            .collect();
        for n in PARTITIONS {
            names.extend(partition_features(n));
        }
        let refs: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
        let omega = |f: &[f64]| 0.3 * f[0] + 0.5 * (2.0 * f[2]).tanh();
        let table = demos(&refs, omega);
        let (file, report) = train_monolithic_network(
            &[table],
            &names,
            CommandVariable::Omega,
            1,
            &Progress::quiet(),
        )
        .unwrap();
        let mut first_two: Vec<&str> = report.chain.steps[..2]
            .iter()
            .map(|s| s.feature.as_str())
            .collect();
        first_two.sort();
        assert_eq!(first_two, ["beta_rad", "turn_flag"], "{report}");
        let mut selected = report.chain.kept.clone();
        selected.sort();
        assert_eq!(selected, ["beta_rad", "turn_flag"], "{report}");
        // The exact function of two inputs: every variant validates to a few hundredths
        // (ω's std ≈ 0.5); the extra partitions are noise the networks must not chase far.
        for v in &report.variants {
            assert!(v.rmse < 0.1, "{report}");
        }
        // Table 7.4: the 11 combinations of two or more of the four. Those with both the
        // previous turn and β validate to a few thousandths; those missing either stay at
        // the spread of the missing term; and the correlations rank the previous turn and β
        // above the two noise columns.
        assert_eq!(report.combinations.len(), 11);
        for v in &report.combinations {
            let has = |n: &str| v.inputs.iter().any(|i| i == n);
            if has("turn_flag") && has("beta_rad") {
                assert!(v.rmse < 0.02, "{report}");
            } else {
                assert!(v.rmse > 0.2, "{report}");
            }
        }
        let r = |name: &str| {
            report
                .correlations
                .iter()
                .find(|c| c.0 == name)
                .unwrap()
                .1
                .abs()
        };
        assert!(r("turn_flag") > 0.3 && r("beta_rad") > 0.3, "{report}");
        assert!(r("centroid_x_m") < 0.1 && r("axis_ratio") < 0.1, "{report}");
        assert_eq!(file.output_features, ["omega_rad_s"]);
        assert!(file.input_features.starts_with(&report.chain.kept));
    }
}
