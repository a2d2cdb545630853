//! `omnipilot train ds` and `omnipilot rollout`: a stable dynamical system learned from a
//! CSV of states and velocities (`learn::fit::train_ds`), written as a model file and, for
//! a 2-D state, an SVG beside it (`M.json` → `M.svg`: the BIC curve and stream lines of the
//! learned field over the demonstrations); a model file integrated from a start and
//! written as CSV.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::learn::dataset::{read_csv, Dataset};
use crate::learn::fit::{train_ds_with, DsOptions, TrainReport};
use crate::learn::model::ModelFile;
use crate::model_file::VersionedModel;
use crate::plot::DsPlot;
use crate::progress::Progress;

/// What `omnipilot train ds` reads and writes.
#[derive(Debug, Clone)]
pub struct DsTrainJob<'a> {
    pub csv: &'a Path,
    pub state: &'a [String],
    /// The time derivatives of `state`, in the same order.
    pub velocity: &'a [String],
    /// Trajectory-id column; without it, blank lines separate trajectories.
    pub group: Option<&'a str>,
    /// Largest K tried by BIC, EM seed, SEDS objective.
    pub options: DsOptions,
    pub out: &'a Path,
}

/// `omnipilot train ds`: reads the CSV, learns the system, writes the model file to
/// `job.out` and, for a 2-D state, the plot beside it (`out` with extension `svg`).
/// `progress` sees EM's K values, then SEDS's iterations.
pub fn train_ds_from_csv(job: &DsTrainJob, progress: &Progress) -> Result<TrainReport> {
    let DsTrainJob {
        csv,
        state,
        velocity,
        group,
        options,
        out,
    } = *job;
    let data = read_csv(csv, state, velocity, group).context("reading the demonstrations")?;
    let (file, report) = train_ds_with(&data, &options, progress)
        .with_context(|| format!("training on {}", csv.display()))?;
    file.save(out).context("writing the model")?;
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
    let file = ModelFile::load(model).context("loading model")?;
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
    writeln!(out, "{}", file.state_features.join(",")).context("writing rollout")?;
    // Streamed: a rollout of 10⁹ steps writes 10⁹ lines, it does not hold them.
    let mut line = String::new();
    seds.rollout_each(&shifted, dt_s, steps, |x| -> Result<()> {
        line.clear();
        for (i, (v, a)) in x.iter().zip(&file.attractor).enumerate() {
            if i > 0 {
                line.push(',');
            }
            line.push_str(&format!("{}", v + a));
        }
        writeln!(out, "{line}").context("writing rollout")?;
        Ok(())
    })
    .with_context(|| format!("rolling out {}", model.display()))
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
            &DsTrainJob {
                csv: &csv,
                state: &names(&["px", "py"]),
                velocity: &names(&["vx", "vy"]),
                group: Some("traj"),
                options: DsOptions::mse(4, 7),
                out: &model,
            },
            &Progress::quiet(),
        )
        .unwrap();
        // 600 rows, thinned to at most learn::fit::MAX_DS_POINTS = 500 by stride 2.
        assert_eq!((report.points, report.rows_read), (300, 600));
        assert_eq!((report.trajectories, report.bic_curve.len()), (5, 4));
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
            &DsTrainJob {
                csv: &csv,
                state: &names(&["px", "pz"]),
                velocity: &names(&["vx", "vy"]),
                group: None,
                options: DsOptions::mse(3, 0),
                out: &model,
            },
            &Progress::quiet(),
        )
        .unwrap_err();
        let chain = format!("{e:#}");
        assert!(
            chain.contains("no column named \"pz\"; the file has: t, traj, px, py, vx, vy"),
            "{chain}"
        );
        let e = train_ds_from_csv(
            &DsTrainJob {
                csv: &csv,
                state: &names(&["px", "py"]),
                velocity: &names(&["vx"]),
                group: None,
                options: DsOptions::mse(3, 0),
                out: &model,
            },
            &Progress::quiet(),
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
