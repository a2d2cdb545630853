//! The CLI entry points of learning: `train_ds_from_csv` (EM with K by BIC on (x, ẋ), then
//! SEDS, then the model file), `rollout` (integrate a model file from a start and write the
//! states as CSV) and `train_ann_from_csv` (a feedforward network by Levenberg–Marquardt,
//! the hidden size by test NMSE on a 60/20/20 split by trajectory, then the model file).
//! Errors rise as anyhow chains with context; the modules below return typed errors.
//!
//! For a 2-D state, training also writes an SVG beside the model file (`M.json` →
//! `M.svg`): the BIC curve and stream lines of the learned field over the demonstrations.
//!
//! The attractor is the mean of the trajectories' last states; states are shifted so it is
//! the origin (SEDS builds b_k = 0 in), and the model file keeps it in data coordinates.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::ann::{select_hidden, EpochProgress, HiddenPoint, LmConfig, Samples};
use super::dataset::{read_csv, Dataset};
use super::gmm::{select_by_bic, BicPoint, EmConfig};
use super::metrics::{mse, variance};
use super::model::{AnnFile, InputRange, ModelFile};
use super::seds::{train, SedsConfig};
use crate::plot::DsPlot;

/// What a training run did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// K chosen by BIC.
    pub components: usize,
    pub bic_curve: Vec<BicPoint>,
    pub points: usize,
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

/// Learns a stable dynamical system from `data` (K = 1..=k_max by BIC, then SEDS) with the
/// attractor at the mean of the trajectories' last states.
pub fn train_ds(data: &Dataset, k_max: usize, seed: u64) -> Result<(ModelFile, TrainReport)> {
    train_ds_at(data, attractor_of(data), k_max, seed)
}

/// Learns a stable dynamical system from `data` with the attractor at `attractor` (data
/// coordinates).
pub fn train_ds_at(
    data: &Dataset,
    attractor: Vec<f64>,
    k_max: usize,
    seed: u64,
) -> Result<(ModelFile, TrainReport)> {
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
    let selection =
        select_by_bic(&joint, 2 * d, k_max, &em_config).context("EM on (state, velocity)")?;
    let em_seconds = started.elapsed().as_secs_f64();
    let seds_started = Instant::now();
    let trained = train(
        &states,
        &data.velocities,
        d,
        &selection.best.gmm,
        &SedsConfig::default(),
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

/// `omnipilot train ds`: reads the CSV, learns the system, writes the model file to `out`
/// and, for a 2-D state, the plot beside it (`out` with extension `svg`).
pub fn train_ds_from_csv(
    csv: &Path,
    state: &[String],
    velocity: &[String],
    group: Option<&str>,
    k_max: usize,
    seed: u64,
    out: &Path,
) -> Result<TrainReport> {
    let data = read_csv(csv, state, velocity, group)
        .with_context(|| format!("reading demonstrations {}", csv.display()))?;
    let (file, report) =
        train_ds(&data, k_max, seed).with_context(|| format!("training on {}", csv.display()))?;
    file.save(out)
        .with_context(|| format!("writing model {}", out.display()))?;
    let mut report = report;
    if data.state_names.len() == 2 {
        let svg = out.with_extension("svg");
        write_ds_svg(&file, &data, &report, &svg)
            .with_context(|| format!("writing plot {}", svg.display()))?;
        report.plot = Some(svg.display().to_string());
    }
    Ok(report)
}

/// Seeds per side of the stream-line grid: 7×7 = 49 lines fill the plane without hiding
/// the demonstrations.
const STREAM_GRID: usize = 7;
/// RK4 steps per stream line; with dt = 1/200 of the time to cross the plane at the
/// data's top speed, 600 steps cross it three times at that speed.
const STREAM_STEPS: usize = 600;

/// The SVG of a 2-D model: BIC curve, stream lines of the learned field from a grid of
/// seeds over the demonstrations' bounding box (padded 15%), the demonstrations on top.
pub fn write_ds_svg(
    file: &ModelFile,
    data: &Dataset,
    report: &TrainReport,
    path: &Path,
) -> Result<()> {
    if file.state_features.len() != 2 {
        bail!(
            "the plot needs a 2-D state, the model has {}",
            file.state_features.len()
        );
    }
    let seds = file.to_seds()?;
    let at = (file.attractor[0], file.attractor[1]);
    let (mut x0, mut x1, mut y0, mut y1) = (at.0, at.0, at.1, at.1);
    for x in data.states.chunks_exact(2) {
        x0 = x0.min(x[0]);
        x1 = x1.max(x[0]);
        y0 = y0.min(x[1]);
        y1 = y1.max(x[1]);
    }
    let pad = 0.15 * (x1 - x0).max(y1 - y0).max(1e-9);
    let bounds = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let diag = ((bounds.1 - bounds.0).powi(2) + (bounds.3 - bounds.2).powi(2)).sqrt();
    let top_speed = data
        .velocities
        .chunks_exact(2)
        .map(|v| v[0].hypot(v[1]))
        .fold(0.0, f64::max)
        .max(1e-12);
    let dt = diag / top_speed / 200.0;
    let mut streams = Vec::with_capacity(STREAM_GRID * STREAM_GRID);
    for i in 0..STREAM_GRID {
        for j in 0..STREAM_GRID {
            let f = |a: f64, b: f64, t: usize| a + (b - a) * (t as f64 + 0.5) / STREAM_GRID as f64;
            let start = [
                f(bounds.0, bounds.1, i) - at.0,
                f(bounds.2, bounds.3, j) - at.1,
            ];
            let path = seds.rollout(&start, dt, STREAM_STEPS)?;
            let mut line = Vec::new();
            for x in path.chunks_exact(2) {
                line.push((x[0] + at.0, x[1] + at.1));
                // Stop at the attractor (1e-3 of the plane) so lines do not pile up there.
                if x[0].hypot(x[1]) < 1e-3 * diag {
                    break;
                }
            }
            streams.push(line);
        }
    }
    let mut demos = vec![Vec::new(); data.n_groups()];
    for (row, &g) in data.groups.iter().enumerate() {
        let x = data.state(row);
        demos[g].push((x[0], x[1]));
    }
    let plot = DsPlot {
        title: format!(
            "SEDS: K = {} by BIC, training NMSE {:.2e}, {} demonstrations",
            report.components, report.training_nmse, report.trajectories
        ),
        x_name: file.state_features[0].clone(),
        y_name: file.state_features[1].clone(),
        bic: report
            .bic_curve
            .iter()
            .map(|p| (p.components, p.bic))
            .collect(),
        chosen: report.components,
        demos,
        streams,
        attractor: at,
        bounds,
    };
    plot.write_svg(path)
}

/// `omnipilot rollout`: integrates the model file from `start` (data coordinates) with RK4
/// steps of `dt_s` and writes CSV: a header of the state feature names, then steps + 1 rows
/// (the start, then one row per step), the state columns in the file's order.
pub fn rollout(
    model: &Path,
    start: &[f64],
    dt_s: f64,
    steps: usize,
    out: &mut impl Write,
) -> Result<()> {
    let file =
        ModelFile::load(model).with_context(|| format!("loading model {}", model.display()))?;
    let d = file.state_features.len();
    if start.len() != d {
        bail!(
            "the start has {} values; the model's states are {} ({})",
            start.len(),
            d,
            file.state_features.join(", ")
        );
    }
    let seds = file.to_seds()?;
    let shifted: Vec<f64> = start
        .iter()
        .zip(&file.attractor)
        .map(|(s, a)| s - a)
        .collect();
    let path = seds.rollout(&shifted, dt_s, steps)?;
    writeln!(out, "{}", file.state_features.join(",")).context("writing rollout")?;
    let mut line = String::new();
    for x in path.chunks_exact(d) {
        line.clear();
        for (i, (v, a)) in x.iter().zip(&file.attractor).enumerate() {
            if i > 0 {
                line.push(',');
            }
            line.push_str(&format!("{}", v + a));
        }
        writeln!(out, "{line}").context("writing rollout")?;
    }
    Ok(())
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

/// What `omnipilot train ann` reads and writes.
#[derive(Debug, Clone)]
pub struct AnnTrainJob<'a> {
    pub csv: &'a Path,
    pub inputs: &'a [String],
    pub outputs: &'a [String],
    /// Trajectory-id column; without it, blank lines separate trajectories.
    pub group: Option<&'a str>,
    /// Hidden sizes tried (1..=9 in the thesis; N..=N for a fixed size).
    pub hidden: std::ops::RangeInclusive<usize>,
    pub out: &'a Path,
}

/// `omnipilot train ann`: reads the job's input and output columns, trains one network per
/// hidden size (Levenberg–Marquardt, `config`), writes the lowest-test-NMSE one to
/// `job.out`. `on_epoch` sees every epoch (for progress lines).
pub fn train_ann_from_csv(
    job: &AnnTrainJob,
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<AnnTrainReport> {
    let AnnTrainJob {
        csv,
        inputs,
        outputs,
        group,
        ref hidden,
        out,
    } = *job;
    // The dataset reader's "state" columns are the inputs, its "velocity" columns the outputs.
    let data = read_csv(csv, inputs, outputs, group)
        .with_context(|| format!("reading {}", csv.display()))?;
    let (file, report) = fit_ann(&data, hidden.clone(), config, on_epoch)
        .with_context(|| format!("training on {}", csv.display()))?;
    file.save(out)
        .with_context(|| format!("writing model {}", out.display()))?;
    Ok(report)
}

/// One network per hidden size in `hidden` on `data` (its state columns are the inputs,
/// its velocity columns the outputs, its groups the trajectories of the 60/20/20 split);
/// the lowest test NMSE wins.
pub fn fit_ann(
    data: &Dataset,
    hidden: std::ops::RangeInclusive<usize>,
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<(AnnFile, AnnTrainReport)> {
    let started = Instant::now();
    let (inputs, outputs) = (&data.state_names, &data.velocity_names);
    let samples = Samples::new(&data.states, &data.velocities, inputs.len(), outputs.len())?;
    let selection =
        select_hidden(&samples, &data.groups, hidden, config, on_epoch).with_context(|| {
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
        writeln!(
            f,
            "{} points in {} trajectories; attractor ({})",
            self.points,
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

    /// Five demonstrations of ẋ = −(x − g) + 0.8 J (x − g) (a stable spiral) towards
    /// g = (1, 2), as CSV with a trajectory column, Euler-sampled at 0.05 s.
    fn write_demos(path: &Path) {
        let mut text = String::from("t,traj,px,py,vx,vy\n");
        for tr in 0..5 {
            let a = tr as f64 * 1.3;
            let (mut x, mut y) = (1.0 + 4.0 * a.cos(), 2.0 + 4.0 * a.sin());
            for i in 0..120 {
                let (dx, dy) = (x - 1.0, y - 2.0);
                let (vx, vy) = (-dx - 0.8 * dy, -dy + 0.8 * dx);
                text.push_str(&format!("{},{tr},{x},{y},{vx},{vy}\n", i as f64 * 0.05));
                x += 0.05 * vx;
                y += 0.05 * vy;
            }
        }
        std::fs::write(path, text).unwrap();
    }

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn train_then_rollout_reaches_the_attractor() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("demos.csv");
        let model = dir.path().join("model.json");
        write_demos(&csv);
        let report = train_ds_from_csv(
            &csv,
            &names(&["px", "py"]),
            &names(&["vx", "vy"]),
            Some("traj"),
            4,
            7,
            &model,
        )
        .unwrap();
        assert_eq!(
            (report.points, report.trajectories, report.bic_curve.len()),
            (600, 5, 4)
        );
        let best = report
            .bic_curve
            .iter()
            .min_by(|a, b| a.bic.total_cmp(&b.bic))
            .unwrap();
        assert_eq!(best.components, report.components);
        assert!(report.training_mse < report.initial_mse);
        let svg = std::fs::read_to_string(dir.path().join("model.svg")).unwrap();
        assert!(svg.contains("K = ") && svg.matches("<polyline").count() >= 5 + 49);
        assert_eq!(
            report.plot.as_deref(),
            Some(dir.path().join("model.svg").to_str().unwrap())
        );
        // A linear spiral is inside the model class (one component suffices): near-exact fit.
        assert!(report.training_nmse < 1e-4, "NMSE {}", report.training_nmse);
        // Last states are ≈ (1, 2) ± e^{−6}·4 ≈ 0.01.
        assert!(
            (report.attractor[0] - 1.0).abs() < 0.02 && (report.attractor[1] - 2.0).abs() < 0.02
        );
        let mut out = Vec::new();
        rollout(&model, &[-5.0, 9.0], 0.05, 400, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "px,py");
        assert_eq!(lines.len(), 1 + 401);
        assert_eq!(lines[1], "-5,9");
        let last: Vec<f64> = lines[401].split(',').map(|v| v.parse().unwrap()).collect();
        let r = ((last[0] - report.attractor[0]).powi(2) + (last[1] - report.attractor[1]).powi(2))
            .sqrt();
        assert!(r < 1e-3, "ends {r} from the attractor");
    }

    #[test]
    fn errors_carry_context() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("demos.csv");
        write_demos(&csv);
        let model = dir.path().join("m.json");
        let e = train_ds_from_csv(
            &csv,
            &names(&["px", "pz"]),
            &names(&["vx", "vy"]),
            None,
            3,
            0,
            &model,
        )
        .unwrap_err();
        let chain = format!("{e:#}");
        assert!(
            chain.contains("no column named \"pz\"; the file has: t, traj, px, py, vx, vy"),
            "{chain}"
        );
        let e = train_ds_from_csv(
            &csv,
            &names(&["px", "py"]),
            &names(&["vx"]),
            None,
            3,
            0,
            &model,
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("one velocity column per state column"));
        let e = rollout(
            &dir.path().join("missing.json"),
            &[0.0, 0.0],
            0.1,
            3,
            &mut Vec::new(),
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("loading model"));
    }
}
