//! `omnipilot train rl`: reinforcement learning of the corridor-following model
//! (`learn::rl`, thesis ch. 8) from a model file, one demonstration (`--one-shot`) or a
//! blind demonstration (`--from-scratch`). Writes the improved model, `OUT.report.json`
//! (one object per iteration: the shape of Tables 8.1–8.6), per iteration the value
//! iteration's trajectories (`OUT.iterN.rl.svg`) and the new model's own
//! (`OUT.iterN.model.svg`) in the reference corridor, and the Q-value curves
//! (`OUT.q.svg`, Figs. 8.8 / 8.10 / 8.13).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::geom::Vec2;
use crate::learn::behavior::{triplet_dataset, BehaviorSpec, CommandVariable, DemoTable};
use crate::learn::model::ModelFile;
use crate::learn::rl::{
    blind_demonstration, check_layout, run, Corridor, IterationReport, RlConfig, RlInit, RlRun,
    Rollout, DT_S, Q_CURVE_START,
};
use crate::model_file::VersionedModel;
use crate::plot::{CurvePlot, TrajectoryPlot};
use crate::progress::Progress;
use crate::task::Task;

/// Where the initial model comes from.
#[derive(Debug, Clone)]
pub enum RlStart {
    /// The model file itself.
    Model,
    /// A SEDS model learned from the first demonstration of a `record` CSV.
    OneShot(PathBuf),
    /// A SEDS model of a blind demonstration.
    FromScratch,
}

/// What `omnipilot train rl` reads and writes.
#[derive(Debug, Clone)]
pub struct RlJob {
    pub init: PathBuf,
    pub start: RlStart,
    /// A `record --task corridor` CSV whose demonstrations stay in every refit's
    /// training set (`RlInit::demonstrations`).
    pub demos: Option<PathBuf>,
    pub config: RlConfig,
    pub out: PathBuf,
}

/// The files written besides the model.
#[derive(Debug, Clone)]
pub struct RlOutput {
    pub iterations: Vec<IterationReport>,
    pub converged: bool,
    pub seconds: f64,
    pub report: PathBuf,
    pub plots: Vec<PathBuf>,
}

impl std::fmt::Display for RlOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "iteration  D_CS(old,new)  successes/14  extra/10  kept  K  seconds"
        )?;
        for r in &self.iterations {
            writeln!(
                f,
                "{:>2}-{:<2}      {:>10.4}  {:>8}/{:<3}  {:>5}/{:<2}  {:>4}  {:>2}  {:>7.3}",
                r.iteration - 1,
                r.iteration,
                r.d_cs,
                r.successes,
                r.starts,
                r.extra_successes,
                r.extra_starts,
                r.kept,
                r.components,
                r.seconds
            )?;
        }
        write!(
            f,
            "{} after {} iterations in {:.2} s",
            if self.converged {
                "converged (D_CS < 1, every start succeeds)"
            } else {
                "NOT converged (iteration cap reached)"
            },
            self.iterations.len(),
            self.seconds
        )
    }
}

/// `OUT` with its extension replaced by `suffix` (`m.json` → `m.report.json`).
pub fn beside(out: &Path, suffix: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}.{suffix}"))
}

/// The initial model and its data.
fn initial(job: &RlJob) -> Result<RlInit> {
    let file = ModelFile::load(&job.init).context("reading the initial model")?;
    check_layout(&file).with_context(|| format!("{}", job.init.display()))?;
    Ok(match &job.start {
        RlStart::Model => RlInit {
            file,
            data: None,
            joint: None,
            demonstrations: None,
        },
        RlStart::OneShot(csv) => {
            let table = DemoTable::read(csv).context("reading the one-shot demonstration")?;
            let first = table
                .demo
                .first()
                .cloned()
                .with_context(|| format!("{}: no demonstration rows", csv.display()))?;
            let one = table.filter_rows(|t, i| t.demo[i] == first);
            // One demonstration, not mirrored: one shot.
            let (states, velocities) = corridor_pairs(one, csv, &format!("demonstration {first}"))?;
            let (model, joint) =
                crate::learn::rl::fit_model(&states, &velocities, None, &job.config)
                    .context("learning the initial model from the demonstration")?;
            RlInit {
                file: model,
                data: Some((states, velocities)),
                joint: Some(joint),
                demonstrations: None,
            }
        }
        RlStart::FromScratch => {
            let (x, v) = blind_demonstration(&job.config.corridor, job.config.seed);
            let (model, joint) = crate::learn::rl::fit_model(&x, &v, None, &job.config)
                .context("learning the initial model from the blind demonstration")?;
            RlInit {
                file: model,
                data: Some((x, v)),
                joint: Some(joint),
                demonstrations: None,
            }
        }
    })
}

/// The corridor triplets (ω, α, β) and their rates of `table`'s rows, not mirrored (the
/// refits mirror what they train on).
fn corridor_pairs(table: DemoTable, csv: &Path, what: &str) -> Result<(Vec<f64>, Vec<f64>)> {
    let mut spec = BehaviorSpec::default_for(Task::Corridor, CommandVariable::Omega)?;
    spec.mirror = None;
    let data = triplet_dataset(&[table], &spec)
        .with_context(|| format!("{}: the corridor triplets of {what}", csv.display()))?;
    anyhow::ensure!(
        data.len() >= 30,
        "{}: {what} has {} usable ticks, at least 30 are needed",
        csv.display(),
        data.len()
    );
    Ok((data.states, data.velocities))
}

/// `omnipilot train rl`.
pub fn train_rl(job: &RlJob, progress: &Progress) -> Result<RlOutput> {
    anyhow::ensure!(
        job.config.max_iterations >= 1,
        "--max-iterations must be at least 1"
    );
    let mut init = initial(job)?;
    if let Some(csv) = &job.demos {
        let table = DemoTable::read(csv).context("reading the demonstrations to keep")?;
        init.demonstrations = Some(corridor_pairs(table, csv, "the demonstrations")?);
    }
    let result = run(init, &job.config, progress)?;
    result.model.save(&job.out).context("writing the model")?;
    let report = beside(&job.out, "report.json");
    std::fs::write(
        &report,
        serde_json::to_string_pretty(&result.iterations)? + "\n",
    )
    .with_context(|| format!("writing {}", report.display()))?;
    let plots = write_plots(&result, &job.config.corridor, &job.out)?;
    Ok(RlOutput {
        iterations: result.iterations,
        converged: result.converged,
        seconds: result.seconds,
        report,
        plots,
    })
}

fn trajectory_plot(title: String, rollouts: &[Rollout], corridor: &Corridor) -> TrajectoryPlot {
    let length_m = rollouts
        .iter()
        .flat_map(|r| r.path_m.iter().map(|p| p[0]))
        .fold(1.0, f64::max);
    let w = corridor.half_width_m;
    TrajectoryPlot {
        title,
        walls: vec![
            (Vec2::new(0.0, w), Vec2::new(length_m, w)),
            (Vec2::new(0.0, -w), Vec2::new(length_m, -w)),
        ],
        paths: rollouts
            .iter()
            .map(|r| r.path_m.iter().map(|p| Vec2::new(p[0], p[1])).collect())
            .collect(),
        events: rollouts
            .iter()
            .filter(|r| !r.success)
            .filter_map(|r| {
                r.path_m
                    .last()
                    .map(|p| (Vec2::new(p[0], p[1]), "fail".to_string()))
            })
            .collect(),
        marks: rollouts
            .iter()
            .filter_map(|r| r.path_m.first().map(|p| Vec2::new(p[0], p[1])))
            .collect(),
        ..TrajectoryPlot::default()
    }
}

fn write_plots(result: &RlRun, corridor: &Corridor, out: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (i, (rl, model)) in result
        .rl_rollouts
        .iter()
        .zip(&result.model_rollouts)
        .enumerate()
    {
        let it = i + 1;
        let ok = rl.iter().filter(|r| r.success).count();
        let p = beside(out, &format!("iter{it}.rl.svg"));
        trajectory_plot(
            format!("iteration {it}: value iteration, {ok}/{} succeed (x along, y across the corridor, m)", rl.len()),
            rl,
            corridor,
        )
        .write_svg(&p)
        .with_context(|| format!("writing {}", p.display()))?;
        written.push(p);
        let p = beside(out, &format!("iter{it}.model.svg"));
        trajectory_plot(
            format!("iteration {it}: the updated model's own trajectories"),
            model,
            corridor,
        )
        .write_svg(&p)
        .with_context(|| format!("writing {}", p.display()))?;
        written.push(p);
    }
    let curve = |r: &Rollout| {
        r.q.iter()
            .enumerate()
            .map(|(t, q)| (t as f64 * DT_S, *q))
            .collect::<Vec<_>>()
    };
    let p = beside(out, "q.svg");
    CurvePlot {
        title: format!(
            "Q-value from ω {} °/s, α {}°, β {}°",
            Q_CURVE_START[0], Q_CURVE_START[1], Q_CURVE_START[2]
        ),
        x_desc: "t [s]".into(),
        y_desc: "Q(s, a)".into(),
        series: vec![
            ("initial GMM".into(), curve(&result.q_initial)),
            ("RL of the initial GMM".into(), curve(&result.q_rl_initial)),
            ("final GMM".into(), curve(&result.q_final)),
        ],
    }
    .write_svg(&p)
    .with_context(|| format!("writing {}", p.display()))?;
    written.push(p);
    Ok(written)
}
