//! Fitting a model to a [`Dataset`]: a stable dynamical system (EM with K by BIC on
//! (x, ẋ), then SEDS; [`train_ds`], [`train_ds_at`], and their `_with` forms that also
//! choose SEDS's objective) and a feedforward network
//! (Levenberg–Marquardt, the hidden size by test NMSE on a 60/20/20 split by trajectory;
//! [`fit_ann`]), each returning the model file and a report. No files are read or written
//! here; the commands that do are in `crate::train`. Errors rise as anyhow chains with
//! context; the modules below return typed errors.
//!
//! The attractor of [`train_ds`] is the mean of the trajectories' last states; states are
//! shifted so it is the origin (SEDS builds b_k = 0 in), and the model file keeps it in data
//! coordinates.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::ann::{select_hidden, HiddenPoint, LmConfig, Samples};
use super::dataset::Dataset;
use super::gmm::{select_by_bic, BicPoint, EmConfig};
use super::metrics::{mse, variance};
use super::model::{AnnFile, InputRange, ModelFile};
use super::seds::{train, SedsConfig, SedsObjective};
use crate::progress::Progress;

/// Settings of [`train_ds_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DsOptions {
    /// Largest K tried.
    pub k_max: usize,
    /// EM's k-means++ seed.
    pub seed: u64,
    pub objective: SedsObjective,
}

impl DsOptions {
    /// What [`train_ds`] and [`train_ds_at`] use: the MSE objective.
    pub fn mse(k_max: usize, seed: u64) -> Self {
        Self {
            k_max,
            seed,
            objective: SedsObjective::Mse,
        }
    }
}

/// What a training run did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// K chosen by BIC.
    pub components: usize,
    pub bic_curve: Vec<BicPoint>,
    /// Points trained on (at most [`MAX_DS_POINTS`] in [`train_ds`]) of `rows_read`.
    pub points: usize,
    pub rows_read: usize,
    pub trajectories: usize,
    /// In data coordinates.
    pub attractor: Vec<f64>,
    /// MSE of ẋ of the feasible EM-derived start (mean over points and dimensions).
    pub initial_mse: f64,
    /// MSE of ẋ of the trained model, evaluated afresh on the data.
    pub training_mse: f64,
    /// Σ_d SSE_d / Σ_d SST_d = training_mse / mean_d var(ẋ_d).
    pub training_nmse: f64,
    pub lbfgs_iterations: usize,
    pub lbfgs_status: String,
    pub em_seconds: f64,
    pub seds_seconds: f64,
    pub total_seconds: f64,
    /// The SVG written beside the model (2-D states only).
    pub plot: Option<String>,
}

/// Attractor = mean of every trajectory's last state.
pub fn attractor_of(data: &Dataset) -> Vec<f64> {
    let d = data.state_names.len();
    let mut last = vec![usize::MAX; data.n_groups()];
    for (row, &g) in data.groups.iter().enumerate() {
        last[g] = row;
    }
    let mut a = vec![0.0; d];
    for &row in &last {
        for (ai, v) in a.iter_mut().zip(data.state(row)) {
            *ai += v / last.len() as f64;
        }
    }
    a
}

/// At most this many points of a data set enter EM, BIC and SEDS in [`train_ds`], by a
/// uniform stride over the rows (every trajectory keeps its share). Densely sampled
/// demonstrations are strongly correlated, and SEDS's cost is linear in the points. On
/// LASA (7 × 1000 points a shape, `make lasa`, release build, one core, README "LASA"),
/// with SEDS's window stopping test: 1000 points trained a shape in 0.25 s, 25 of 26 shapes
/// reached the attractor from every start, mean swept error area 403 mm²; 500 points
/// 0.16 s, 26 of 26, 402 mm²; 300 points 0.08 s, 26 of 26, 432 mm². (Before, 7000 → 1000
/// points took the 3 shapes then compared from 494 to 418 mm².)
pub const MAX_DS_POINTS: usize = 500;

/// Learns a stable dynamical system from `data` (at most [`MAX_DS_POINTS`] of its points,
/// K = 1..=k_max by BIC, then SEDS) with the attractor at the mean of the trajectories'
/// last states (of all points). `progress` sees EM's K values, then SEDS's iterations.
pub fn train_ds(
    data: &Dataset,
    k_max: usize,
    seed: u64,
    progress: &Progress,
) -> Result<(ModelFile, TrainReport)> {
    train_ds_with(data, &DsOptions::mse(k_max, seed), progress)
}

/// [`train_ds`] with the choice of the SEDS objective.
pub fn train_ds_with(
    data: &Dataset,
    options: &DsOptions,
    progress: &Progress,
) -> Result<(ModelFile, TrainReport)> {
    let attractor = attractor_of(data);
    let stride = data.len().div_ceil(MAX_DS_POINTS).max(1);
    if stride == 1 {
        return train_ds_at_with(data, attractor, options, progress);
    }
    let keep: Vec<usize> = (0..data.len()).step_by(stride).collect();
    let (file, mut report) =
        train_ds_at_with(&data.select_rows(&keep), attractor, options, progress)?;
    report.rows_read = data.len();
    Ok((file, report))
}

/// Learns a stable dynamical system from `data` with the attractor at `attractor` (data
/// coordinates), K by BIC.
pub fn train_ds_at(
    data: &Dataset,
    attractor: Vec<f64>,
    k_max: usize,
    seed: u64,
    progress: &Progress,
) -> Result<(ModelFile, TrainReport)> {
    train_ds_at_with(data, attractor, &DsOptions::mse(k_max, seed), progress)
}

/// [`train_ds_at`] with the choice of the SEDS objective.
pub fn train_ds_at_with(
    data: &Dataset,
    attractor: Vec<f64>,
    options: &DsOptions,
    progress: &Progress,
) -> Result<(ModelFile, TrainReport)> {
    let DsOptions {
        k_max,
        seed,
        objective,
    } = *options;
    let started = Instant::now();
    let d = data.state_names.len();
    if data.velocity_names.len() != d {
        bail!(
            "a dynamical system needs one velocity column per state column ({} states: {}; {} velocities: {})",
            d,
            data.state_names.join(", "),
            data.velocity_names.len(),
            data.velocity_names.join(", ")
        );
    }
    // A mixture over (x, ẋ) has 2d means and d(2d+1) covariance entries per Gaussian: with
    // fewer than ten points per parameter of even one Gaussian, EM fits noise (two rows
    // gave a model with training NMSE 662).
    let min_points = 10 * (2 * d + d * (2 * d + 1));
    if data.len() < min_points {
        bail!(
            "{} demonstration points are too few to learn a {d}-D dynamical system: at least \
             {min_points} (ten per parameter of one Gaussian over state and velocity)",
            data.len()
        );
    }
    let mut mean_var = 0.0;
    for i in 0..d {
        let col: Vec<f64> = data.velocities.iter().skip(i).step_by(d).cloned().collect();
        mean_var += variance(&col)? / d as f64;
    }
    if !(mean_var > 0.0) {
        bail!("the velocity columns are constant, there is no motion to learn");
    }
    anyhow::ensure!(
        attractor.len() == d,
        "the attractor has {} coordinates, the state {d}",
        attractor.len()
    );
    let states: Vec<f64> = data
        .states
        .chunks_exact(d)
        .flat_map(|x| x.iter().zip(&attractor).map(|(v, a)| v - a))
        .collect();
    let joint: Vec<f64> = states
        .chunks_exact(d)
        .zip(data.velocities.chunks_exact(d))
        .flat_map(|(x, v)| x.iter().chain(v).cloned())
        .collect();
    // The k-means++ restart beside the warm start costs EM ≈ 3× its time, still small
    // against SEDS (seconds); the SEDS fit of the 3-D test behavior (seds tests) was 2%
    // worse in NMSE from the split start alone.
    let em_config = EmConfig {
        seed,
        warm_start_restarts: 1,
        ..EmConfig::default()
    };
    let selection = select_by_bic(&joint, 2 * d, k_max, &em_config, progress)
        .context("EM on (state, velocity)")?;
    let seds_config = SedsConfig {
        objective,
        ..SedsConfig::default()
    };
    let em_seconds = started.elapsed().as_secs_f64();
    let seds_started = Instant::now();
    let trained = train(
        &states,
        &data.velocities,
        d,
        &selection.best.gmm,
        &seds_config,
        progress,
    )
    .context("SEDS")?;
    let seds_seconds = seds_started.elapsed().as_secs_f64();
    // Training error, recomputed from the final model with the metrics module.
    let mut eval = trained.model.evaluator()?;
    let mut predicted = vec![0.0; states.len()];
    for (x, p) in states.chunks_exact(d).zip(predicted.chunks_exact_mut(d)) {
        eval.velocity(x, p);
    }
    let training_mse = mse(&predicted, &data.velocities)?;
    // NMSE above 1: the model predicts the velocities worse than their mean does.
    if !(training_mse / mean_var <= 1.0) {
        bail!(
            "the learned system fits its own demonstrations worse than their mean velocity \
             (training NMSE {:.3} > 1): not saved; more or cleaner demonstrations are needed",
            training_mse / mean_var
        );
    }
    let file = ModelFile::from_seds(
        &trained.model,
        &data.state_names,
        &data.velocity_names,
        &attractor,
    );
    let report = TrainReport {
        components: trained.model.n_components(),
        bic_curve: selection.curve,
        points: data.len(),
        rows_read: data.len(),
        trajectories: data.n_groups(),
        attractor,
        initial_mse: trained.initial_mse,
        training_mse,
        training_nmse: training_mse / mean_var,
        lbfgs_iterations: trained.iterations,
        lbfgs_status: format!("{:?}", trained.status),
        em_seconds,
        seds_seconds,
        total_seconds: started.elapsed().as_secs_f64(),
        plot: None,
    };
    Ok((file, report))
}

/// What an ANN training run did.
#[derive(Debug, Clone, Serialize)]
pub struct AnnTrainReport {
    pub points: usize,
    pub trajectories: usize,
    /// Rows in the train / validation / test parts of the split by trajectory.
    pub split_rows: [usize; 3],
    /// NMSE per hidden size tried (mean over outputs, data units).
    pub curve: Vec<HiddenPoint>,
    /// The hidden size written (lowest test NMSE).
    pub hidden: usize,
    pub test_nmse: f64,
    pub seconds: f64,
}

/// One network per hidden size in `hidden` on `data` (its state columns are the inputs,
/// its velocity columns the outputs, its groups the trajectories of the 60/20/20 split);
/// the lowest test NMSE wins. `progress` sees one unit per hidden size trained.
pub fn fit_ann(
    data: &Dataset,
    hidden: std::ops::RangeInclusive<usize>,
    config: &LmConfig,
    progress: &Progress,
) -> Result<(AnnFile, AnnTrainReport)> {
    let started = Instant::now();
    let (inputs, outputs) = (&data.state_names, &data.velocity_names);
    let samples = Samples::new(&data.states, &data.velocities, inputs.len(), outputs.len())?;
    let selection = select_hidden(
        &samples,
        &data.groups,
        hidden,
        config,
        progress,
        &mut |_| {},
    )
    .with_context(|| {
        format!(
            "{} rows in {} trajectories (the split by trajectory needs at least 3)",
            data.len(),
            data.n_groups()
        )
    })?;
    let mut file = AnnFile::from_ann(&selection.best.ann, inputs, outputs)?;
    let ni = inputs.len();
    let column = |i: usize| data.states.iter().skip(i).step_by(ni).cloned();
    file.input_range = Some(InputRange {
        min: (0..ni)
            .map(|i| column(i).fold(f64::INFINITY, f64::min))
            .collect(),
        max: (0..ni)
            .map(|i| column(i).fold(f64::NEG_INFINITY, f64::max))
            .collect(),
    });
    file.validate()?;
    let best = *selection.best_point();
    let report = AnnTrainReport {
        points: data.len(),
        trajectories: data.n_groups(),
        split_rows: [
            selection.split.train.len(),
            selection.split.validation.len(),
            selection.split.test.len(),
        ],
        curve: selection.curve,
        hidden: best.hidden,
        test_nmse: best.test_nmse,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

/// What `omnipilot train ds` prints: the data, the BIC per K (the chosen one marked), the
/// chosen K and the fit.
impl std::fmt::Display for TrainReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let attractor: Vec<String> = self.attractor.iter().map(|v| format!("{v:.4}")).collect();
        if self.rows_read > self.points {
            write!(
                f,
                "{} of {} rows (a uniform stride), ",
                self.points, self.rows_read
            )?;
        } else {
            write!(f, "{} points, ", self.points)?;
        }
        writeln!(
            f,
            "{} trajectories; attractor ({})",
            self.trajectories,
            attractor.join(", ")
        )?;
        writeln!(f, "K  BIC")?;
        for p in &self.bic_curve {
            let mark = if p.components == self.components {
                "  <- chosen"
            } else {
                ""
            };
            writeln!(f, "{:<2} {:.2}{mark}", p.components, p.bic)?;
        }
        writeln!(f, "chosen K = {}", self.components)?;
        write!(
            f,
            "training MSE {:.6e} (NMSE {:.3e}; EM start {:.6e}), L-BFGS {} iterations ({}), {:.2} s",
            self.training_mse,
            self.training_nmse,
            self.initial_mse,
            self.lbfgs_iterations,
            self.lbfgs_status,
            self.total_seconds
        )
    }
}

/// What `omnipilot train ann` prints: the data and its split, the NMSE per hidden size (the
/// chosen one marked) and the choice.
impl std::fmt::Display for AnnTrainReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [train, validation, test] = self.split_rows;
        writeln!(
            f,
            "{} rows in {} trajectories; train/validation/test rows {train}/{validation}/{test}",
            self.points, self.trajectories
        )?;
        writeln!(
            f,
            "{:<6}  {:>10}  {:>10}  {:>10}  {:>6}  stop",
            "hidden", "train_NMSE", "valid_NMSE", "test_NMSE", "epochs"
        )?;
        for p in &self.curve {
            let mark = if p.hidden == self.hidden {
                "  <- chosen"
            } else {
                ""
            };
            writeln!(
                f,
                "{:<6}  {:>10.4e}  {:>10.4e}  {:>10.4e}  {:>6}  {:?}{mark}",
                p.hidden, p.training_nmse, p.validation_nmse, p.test_nmse, p.epochs, p.stop
            )?;
        }
        write!(
            f,
            "chosen hidden = {} (test NMSE {:.4e}), {:.2} s",
            self.hidden, self.test_nmse, self.seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-D data set of `n` points on a spiral into the origin.
    fn spiral(n: usize) -> Dataset {
        let (mut states, mut velocities) = (Vec::new(), Vec::new());
        for i in 0..n {
            let t = i as f64 * 0.05;
            let (x, y) = ((-0.3 * t).exp() * t.cos(), (-0.3 * t).exp() * t.sin());
            states.extend([x, y]);
            velocities.extend([-0.3 * x - y, x - 0.3 * y]);
        }
        Dataset {
            state_names: vec!["x".into(), "y".into()],
            velocity_names: vec!["vx".into(), "vy".into()],
            states,
            velocities,
            groups: vec![0; n],
            group_labels: vec!["block 0".into()],
        }
    }

    #[test]
    fn large_sets_are_thinned_by_a_uniform_stride_keeping_every_trajectory() {
        // 5 spirals of 500 rows: stride ⌈2500 / 500⌉ = 5 keeps rows 0, 5, …, 2495: 500.
        let one = spiral(500);
        let mut data = one.clone();
        data.groups.clear();
        data.states.clear();
        data.velocities.clear();
        for g in 0..5 {
            data.states.extend(&one.states);
            data.velocities.extend(&one.velocities);
            data.groups.extend(std::iter::repeat_n(g, 500));
        }
        data.group_labels = (0..5).map(|g| format!("block {g}")).collect();
        let (_, report) = train_ds(&data, 2, 1, &Progress::quiet()).unwrap();
        assert_eq!(
            (report.points, report.rows_read, report.trajectories),
            (500, 2500, 5)
        );
        // The attractor is the mean of the last rows of all data (row 499 of each spiral,
        // which the stride skips: g·500 + 499 is never a multiple of 5).
        let last = one.state(499);
        for (a, l) in report.attractor.iter().zip(last) {
            assert!((a - l).abs() < 1e-12, "{a} vs {l}");
        }
        assert!(report.to_string().contains("500 of 2500 rows"));
    }

    #[test]
    fn too_few_points_are_refused_before_em_fits_noise() {
        // Two rows once gave a saved model with training NMSE 662.
        let err = format!(
            "{:#}",
            train_ds(&spiral(2), 10, 1, &Progress::quiet()).unwrap_err()
        );
        assert!(
            err.contains("too few") && err.contains("2 demonstration points"),
            "{err}"
        );
        // The bound for 2-D: ten per parameter of one Gaussian over (x, ẋ) = 10·(4 + 10).
        let err = format!(
            "{:#}",
            train_ds(&spiral(139), 2, 1, &Progress::quiet()).unwrap_err()
        );
        assert!(err.contains("at least 140"), "{err}");
    }
}
