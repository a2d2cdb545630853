//! `omnipilot train behavior`: reads the demonstration CSVs, trains the behavior
//! (`learn::behavior`), writes the model, its speed law (`M.json` → `M_speed.json`) and
//! the plot (`M.svg`). The plot is computed through the run-time path
//! (`decide::learned::LearnedBehavior` on the saved file), which is why this lives in the
//! app layer and not in `learn`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::decide::learned::{LearnedBehavior, Proposal};
use crate::learn::behavior::{
    median_tick_s, train_behavior_ann, train_behavior_ds, train_behavior_rnn, triplet_dataset,
    BehaviorReport, BehaviorSpec, BehaviorTraining, DemoTable, Representation, SpeedLaw,
    REACTION_DELAY_S,
};
use crate::model_file::VersionedModel;
use crate::perception::features::{Feature, FeatureVector};
use crate::progress::Progress;
use crate::task::Task;

/// `omnipilot train behavior`: reads the CSVs, trains the behavior as `representation`
/// (and its speed law), writes `out` (the model) and, when the behavior has one, `out`
/// with `_speed.json` for the law.
pub fn train_behavior_files(
    csvs: &[PathBuf],
    spec: &BehaviorSpec,
    training: &BehaviorTraining,
    out: &Path,
    progress: &Progress,
) -> Result<(BehaviorReport, Option<SpeedLaw>)> {
    let (representation, seed) = (training.representation, training.seed);
    let tables: Vec<DemoTable> = csvs
        .iter()
        .map(|p| DemoTable::read(p))
        .collect::<Result<_, _>>()?;
    let report = match representation {
        Representation::Ds => {
            let (file, report) = train_behavior_ds(&tables, spec, training.k_max, seed, progress)?;
            file.save(out)?;
            BehaviorReport::Ds(report)
        }
        Representation::Ann => {
            let (file, report) =
                train_behavior_ann(&tables, spec, training.hidden.clone(), seed, progress)?;
            file.save(out)?;
            BehaviorReport::Ann(report)
        }
        Representation::Rnn => {
            let (file, report) = train_behavior_rnn(
                &tables,
                spec,
                training.hidden.clone(),
                &training.sequence_lengths,
                seed,
                progress,
            )?;
            file.save(out)?;
            BehaviorReport::Rnn(report)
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

/// The demonstration tables of `csvs` and the catalog features every one has but the
/// homing ones (the marker pair's: they say where a goal is, not what a scenario asks for,
/// and a training room with markers would teach a model to read them): what the selecting
/// trainers choose from.
fn read_selection_tables(csvs: &[PathBuf]) -> Result<(Vec<DemoTable>, Vec<String>)> {
    let tables: Vec<DemoTable> = csvs
        .iter()
        .map(|p| DemoTable::read(p))
        .collect::<Result<_, _>>()?;
    use crate::perception::features::homing::HOMING_FEATURES;
    let features: Vec<String> = crate::perception::features::catalog::visual_features()
        .filter(|f| !HOMING_FEATURES.contains(&f.feature))
        .map(|f| f.name.to_string())
        .filter(|n| tables.iter().all(|t| t.column(n).is_ok()))
        .collect();
    Ok((tables, features))
}

/// `omnipilot train monolithic`: reads the CSVs, trains the monolithic behavior
/// (`learn::behavior::monolithic`: the instance-based learner or the network), writes
/// `out`, its report (`out` with `.report.json`) and the forward chaining's validation
/// RMSE, the mean and each validation's (`out` with `.svg`); returns the printed report.
pub fn train_monolithic_files(
    csvs: &[PathBuf],
    learner: crate::learn::behavior::monolithic::Learner,
    options: &crate::learn::behavior::monolithic::MonolithicOptions,
    out: &Path,
    progress: &Progress,
) -> Result<String> {
    use crate::learn::behavior::monolithic::{
        train_monolithic, train_monolithic_network, ChainStep, Chaining, Learner,
    };
    let (tables, features) = read_selection_tables(csvs)?;
    let (text, json, chain): (String, String, Chaining) = match learner {
        Learner::Instance => {
            let (file, report) = train_monolithic(&tables, &features, options, progress)?;
            file.save(out)?;
            (
                report.to_string(),
                serde_json::to_string_pretty(&report)?,
                report.chain,
            )
        }
        Learner::Network => {
            let (file, report) = train_monolithic_network(
                &tables,
                &features,
                options.command,
                options.seed,
                progress,
            )?;
            file.save(out)?;
            (
                report.to_string(),
                serde_json::to_string_pretty(&report)?,
                report.chain,
            )
        }
    };
    let path = out.with_extension("report.json");
    std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?;
    let curve = |value: &dyn Fn(&ChainStep) -> f64| -> Vec<(f64, f64)> {
        chain
            .steps
            .iter()
            .enumerate()
            .map(|(i, s)| ((i + 1) as f64, value(s)))
            .collect()
    };
    crate::plot::CurvePlot {
        title: format!(
            "monolithic behavior ({learner:?}): forward chaining by inter-scenario validation"
        ),
        x_desc: "features".into(),
        y_desc: format!("validation RMSE ({})", options.command.state_name()),
        series: std::iter::once(("mean".to_string(), curve(&|s| s.rmse)))
            .chain(
                chain
                    .validations
                    .iter()
                    .enumerate()
                    .map(|(v, name)| (name.clone(), curve(&|s| s.validation_rmse[v]))),
            )
            .collect(),
    }
    .write_svg(&out.with_extension("svg"))?;
    Ok(text)
}

/// `omnipilot train scenario-model`: reads the CSVs, trains the scenario's curvature network
/// (`learn::behavior::scenario_model`) on every catalog feature the files have but the
/// homing ones ([`read_selection_tables`]), writes
/// `out`, its report (`out` with `.report.json`) and the chain's CV curve (`out` with
/// `.svg`).
pub fn train_scenario_model_files(
    csvs: &[PathBuf],
    options: &crate::learn::behavior::scenario_model::ScenarioModelOptions,
    out: &Path,
    progress: &Progress,
) -> Result<crate::learn::behavior::scenario_model::ScenarioModelReport> {
    use crate::learn::behavior::scenario_model::{train_scenario_model, CHAIN_FOLDS};
    let (tables, features) = read_selection_tables(csvs)?;
    let (file, report) = train_scenario_model(&tables, &features, options, progress)?;
    file.save(out)?;
    let chain = out.with_extension("report.json");
    std::fs::write(&chain, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", chain.display()))?;
    write_chain_svg(
        format!(
            "{} scenario model: forward chaining ({} kept)",
            options.scenario,
            report.inputs.len()
        ),
        "features",
        format!("{CHAIN_FOLDS}-fold CV test NMSE by trajectory"),
        &report.chain,
        &out.with_extension("svg"),
    )?;
    Ok(report)
}

/// A forward chaining's CV NMSE against the number of inputs, as SVG.
fn write_chain_svg(
    title: String,
    x_desc: &str,
    y_desc: String,
    chain: &[crate::learn::behavior::scenario_model::ChainStep],
    path: &Path,
) -> Result<()> {
    crate::plot::CurvePlot {
        title,
        x_desc: x_desc.into(),
        y_desc,
        series: vec![(
            String::new(),
            chain
                .iter()
                .enumerate()
                .map(|(i, s)| ((i + 1) as f64, s.cv_nmse))
                .collect(),
        )],
    }
    .write_svg(path)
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
    let kind = match spec.task {
        Task::Corridor | Task::Homing | Task::Escape => spec.task,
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
        // A dynamical system settles; a recurrent network sees the features held over its
        // whole window (it starts from an empty one).
        let steps = match representation {
            Representation::Ds => 300,
            Representation::Rnn => {
                behavior.reset();
                crate::learn::ann::MAX_SEQUENCE
            }
            Representation::Ann => 1,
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
    let shift_s = if representation == Representation::Ds {
        0.0
    } else {
        REACTION_DELAY_S
    };
    let mut reproductions = Vec::new();
    for g in (0..data.n_groups())
        .filter(|&g| !data.group_labels[g].ends_with("(mirrored)"))
        .take(PLOTTED_DEMOS)
    {
        // Each reproduction starts from an empty window, as a stretch does in training.
        behavior.reset();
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
                Representation::Rnn => "Elman network",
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

/// Demonstration images per demonstration the PCA of `train pca-behavior` is fitted on
/// (thesis §6.5.1: five representative images a demonstration, spread over its length).
pub const PCA_IMAGES_PER_DEMO: usize = 5;
/// Components a fitted PCA keeps (the run time projects at most 20 of them).
const PCA_COMPONENTS: usize = 20;

/// `omnipilot train pca-behavior`: reads the CSVs and their floor masks (`X.masks.csv`),
/// projects the masks onto `pca` (or a PCA fitted on [`PCA_IMAGES_PER_DEMO`] masks of
/// every demonstration, written as `out` with `_pca.json`, its scree plot and
/// eigen-images beside), trains the network on components
/// (`learn::behavior::pcr`) and writes `out` (naming its PCA), its speed law when the task
/// has one (`out` with `_speed.json`), the report (`.report.json`) and the chain's CV curve
/// (`.svg`).
pub fn train_pcr_files(
    csvs: &[PathBuf],
    pca: Option<&Path>,
    region: (crate::learn::behavior::pcr::MaskRegion, &Path),
    options: &crate::learn::behavior::pcr::PcrOptions,
    out: &Path,
    progress: &Progress,
) -> Result<crate::learn::behavior::pcr::PcrReport> {
    use crate::learn::behavior::pcr::MaskRegion;
    use crate::learn::behavior::pcr::{train_pcr_behavior, PCR_FOLDS};
    use crate::perception::features::catalog::PC;
    use crate::perception::pca::Pca;
    let mut tables: Vec<DemoTable> = csvs
        .iter()
        .map(|p| DemoTable::read(p))
        .collect::<Result<_, _>>()?;
    let mut masks: Vec<Vec<Vec<f64>>> = csvs
        .iter()
        .zip(&tables)
        .map(|(c, t)| super::scenario::read_masks(c, &(0..t.rows.len()).collect::<Vec<_>>()))
        .collect::<Result<_>>()?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let sibling = |suffix: &str| out.with_file_name(format!("{stem}{suffix}"));
    let (region, rig) = region;
    if region == MaskRegion::Front {
        anyhow::ensure!(
            pca.is_none(),
            "--region front fits its own PCA; it cannot be combined with --pca"
        );
        let side = masks
            .iter()
            .flatten()
            .next()
            .map_or(0, |m| (m.len() as f64).sqrt().round() as usize);
        let rig = crate::omni::OmniRig::load(rig)
            .with_context(|| format!("calibration {}", rig.display()))?;
        let lut = crate::omni::OmniLut::new(&rig, crate::omni::LutParams::default())?;
        let grid = crate::perception::pca::MaskGrid::new(&lut, side)?;
        let ahead: Vec<bool> = grid
            .block_centres_m(&lut)
            .iter()
            .map(|c| c.is_some_and(|(x, _)| x > 0.0))
            .collect();
        for m in masks.iter_mut().flatten() {
            for (v, &keep) in m.iter_mut().zip(&ahead) {
                if !keep {
                    *v = 0.0;
                }
            }
        }
    }
    let (pca, pca_name) = match pca {
        Some(p) => {
            let loaded = Pca::load(p)?;
            let same_dir = |a: &Path| a.parent().and_then(|d| d.canonicalize().ok());
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            match name.filter(|_| same_dir(p).is_some() && same_dir(p) == same_dir(out)) {
                Some(n) => (loaded, n),
                // Elsewhere: a copy beside the model, which names it.
                None => {
                    loaded.save(&sibling("_pca.json"))?;
                    (loaded, format!("{stem}_pca.json"))
                }
            }
        }
        None => {
            let mut images = Vec::new();
            for (t, m) in tables.iter().zip(&masks) {
                let mut start = 0;
                while start < t.rows.len() {
                    let end = (start..t.rows.len())
                        .find(|&i| t.demo[i] != t.demo[start])
                        .unwrap_or(t.rows.len());
                    let n = end - start;
                    for k in 0..PCA_IMAGES_PER_DEMO.min(n) {
                        images.push(m[start + k * n / PCA_IMAGES_PER_DEMO.min(n)].clone());
                    }
                    start = end;
                }
            }
            anyhow::ensure!(!images.is_empty(), "no mask rows in the recordings");
            let side = (images[0].len() as f64).sqrt().round() as usize;
            let fitted = Pca::fit(&images, side, PCA_COMPONENTS.min(images.len() - 1))?;
            let path = sibling("_pca.json");
            fitted.save(&path)?;
            fitted.write_scree_svg(
                &sibling("_pca_scree.svg"),
                &format!("PCA of {} demonstration floor masks", images.len()),
            )?;
            let eigen = sibling("_eigen");
            std::fs::create_dir_all(&eigen)
                .with_context(|| format!("creating {}", eigen.display()))?;
            fitted.write_images(&eigen, 5, 8)?;
            (fitted, format!("{stem}_pca.json"))
        }
    };
    let k = pca.n_components().min(PC.len());
    for (t, m) in tables.iter_mut().zip(&masks) {
        let mut columns = vec![vec![0.0; m.len()]; k];
        let mut z = vec![0.0; pca.n_components()];
        for (row, mask) in m.iter().enumerate() {
            pca.project(mask, &mut z)?;
            for c in 0..k {
                columns[c][row] = z[c];
            }
        }
        for (c, values) in columns.iter().enumerate() {
            t.set_column(PC[c].name(), values)?;
        }
    }
    let (mut file, report) = train_pcr_behavior(&tables, options, progress)?;
    file.pca = Some(pca_name);
    file.save(out)?;
    let spec = BehaviorSpec::default_for(options.task, options.command)?;
    if let Some(law) = SpeedLaw::fit(&tables, &spec)? {
        law.save(&speed_law_path(out))?;
    }
    let path = out.with_extension("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    write_chain_svg(
        format!(
            "{} on principal components: PCR forward chaining ({} kept)",
            options.task.name(),
            report.inputs.len()
        ),
        "components",
        format!("{PCR_FOLDS}-fold CV NMSE by trajectory (linear)"),
        &report.chain,
        &out.with_extension("svg"),
    )?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::behavior::CommandVariable;
    use crate::learn::model::AnnFile;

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
            sequence_lengths: vec![1],
            seed: 1,
        };
        let (report, law_file) =
            train_behavior_files(&[path], &spec, &training, &out, &Progress::quiet()).unwrap();
        assert!(law_file.is_none());
        assert!(matches!(report, BehaviorReport::Ann(_)));
        assert!(out.with_extension("svg").exists());
        let ann = AnnFile::load(&out).unwrap().to_ann().unwrap();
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
