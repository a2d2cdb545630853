//! `omnipilot train scenario`: a scenario classifier from a scenario recording (`omnipilot
//! record --task scenario`), with its reports beside the model.
//!
//! Rows: every row of the CSV with a `scenario` label, every `stride`-th of them (10 Hz
//! ticks are strongly correlated; the default 2 halves the fitting time and loses nothing
//! measurable); trajectories are the `demo` column. A feature the perception left NaN is
//! read as 0, as the run-time stage does.
//!
//! Inputs: `features` — the 132 catalog features as candidates; `pca` — the first 30
//! principal components of the 20 × 20 floor masks of `X.masks.csv`, the PCA fitted on 45
//! images a class spread evenly over the recording (thesis §5.1.2: 135 images), written as
//! `M_pca.json` beside the model. Selection: none (every candidate), `mrmr` (the first
//! `max_inputs` by mRMR) or `forward` (forward chaining over the mRMR top 20, at most
//! `max_inputs`, keeping the shortest prefix within 0.5 % of the lowest CV error). The
//! PNN's spread is chosen over 0.1…1.0 by the CV error on the final inputs.
//!
//! Writes `M.json` (the model with its report: 10-fold CV error by trajectory, confusion
//! matrix, precision, recall, training error), `M_confusion.svg`, `M_selection.svg` (CV
//! error per chained input), for the forest `M_oob.svg` and `M_importance.svg`, and with
//! masks `M_pca_scatter.svg` (the first two components coloured by class). `--classifier
//! som` trains the unsupervised map instead and writes `M.json` (its neurons' class counts),
//! `M_som_N.png` per neuron (its weights as an image) and the scatter.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::learn::classify::select::{forward_chain, mrmr};
use crate::learn::classify::som::Som;
use crate::learn::classify::{
    cross_validate, ClassifierFile, Confusion, Data, FitParams, Inputs, Method, Model, Report,
    Standardize, CLASSES,
};
use crate::learn::csv::{read_csv_text, CsvError, CsvReader};
use crate::model_file::VersionedModel;
use crate::perception::features::catalog::visual_features;
use crate::perception::pca::Pca;
use crate::plot::{BarPlot, ConfusionPlot, CurvePlot, ScatterPlot};
use crate::progress::Progress;
use crate::scenario::Scenario;

/// Principal components offered as candidates with `--inputs pca`.
pub const PCA_CANDIDATES: usize = 30;
/// Images a class the PCA is fitted on (the thesis's 45).
pub const PCA_IMAGES_PER_CLASS: usize = 45;
/// Candidates forward chaining runs over (the mRMR top).
pub const CHAIN_CANDIDATES: usize = 20;
/// Forward chaining keeps the shortest prefix within this of the lowest CV error.
pub const CHAIN_TOLERANCE: f64 = 0.005;
/// PNN spreads tried (standardised units).
pub const PNN_SPREADS: [f64; 10] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// Which inputs are candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputKind {
    Features,
    Pca,
}

/// How inputs are selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Selection {
    Mrmr,
    Forward,
}

/// The classifier to train: a supervised method or the SOM.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClassifierKind {
    Nb,
    Cart,
    Pnn,
    Rf,
    Lda,
    Qda,
    Som,
}

impl ClassifierKind {
    fn method(self) -> Option<Method> {
        Some(match self {
            ClassifierKind::Nb => Method::Nb,
            ClassifierKind::Cart => Method::Cart,
            ClassifierKind::Pnn => Method::Pnn,
            ClassifierKind::Rf => Method::Rf,
            ClassifierKind::Lda => Method::Lda,
            ClassifierKind::Qda => Method::Qda,
            ClassifierKind::Som => return None,
        })
    }
}

#[derive(Debug, Clone)]
pub struct ScenarioTrainJob {
    /// Scenario recordings; their trajectories are kept apart (each file's `demo` ids
    /// numbered after the previous file's).
    pub csv: Vec<PathBuf>,
    pub classifier: ClassifierKind,
    pub inputs: InputKind,
    pub select: Option<Selection>,
    pub max_inputs: usize,
    pub folds: usize,
    pub stride: usize,
    pub trees: usize,
    pub neurons: usize,
    pub seed: u64,
    pub out: PathBuf,
}

/// What the training printed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScenarioTrainSummary {
    pub classifier: String,
    pub rows: usize,
    pub trajectories: usize,
    pub rows_per_class: [usize; CLASSES],
    pub inputs: Vec<String>,
    pub cv_error: Option<f64>,
    pub training_error: Option<f64>,
    pub oob_error: Option<f64>,
    pub pnn_spread: Option<f64>,
    pub model: String,
}

/// The rows of a scenario recording: features (all catalog columns) and labels.
struct Table {
    data: Data,
    /// The CSV row index of each kept row (to find its mask).
    csv_rows: Vec<usize>,
}

fn read_table(csv: &Path, stride: usize) -> anyhow::Result<Table> {
    let text = read_csv_text(csv)?;
    let origin = csv.display().to_string();
    let mut r = CsvReader::new(&text, &origin)?;
    let demo = r.column("demo")?;
    let label = r.column("scenario")?;
    let cols: Vec<usize> = visual_features()
        .map(|f| r.column(f.name))
        .collect::<Result<_, _>>()?;
    let mut data = Data {
        d: cols.len(),
        x: Vec::new(),
        y: Vec::new(),
        group: Vec::new(),
    };
    let mut csv_rows = Vec::new();
    let (mut row, mut labelled) = (0usize, 0usize);
    while r.next_row()? {
        let this = row;
        row += 1;
        let text = r.text(label);
        if text.is_empty() {
            continue;
        }
        let class = Scenario::from_name(text).ok_or_else(|| CsvError::NotAScenario {
            origin: origin.clone(),
            line: r.line(),
            value: text.to_string(),
        })?;
        labelled += 1;
        if (labelled - 1) % stride != 0 {
            continue;
        }
        let g = r.finite(demo)?;
        anyhow::ensure!(
            g >= 0.0 && g.fract() == 0.0,
            "{origin}:{}: column `demo`: {g} is not a trajectory number",
            r.line()
        );
        for &c in &cols {
            let v = r.optional(c)?;
            data.x.push(if v.is_finite() { v } else { 0.0 });
        }
        data.y.push(class as usize);
        data.group.push(g as usize);
        csv_rows.push(this);
    }
    r.require_rows()?;
    anyhow::ensure!(!data.y.is_empty(), "{origin}: no row has a scenario label (record with --task scenario in a world with [[scenarios]] or --label)");
    Ok(Table { data, csv_rows })
}

/// The masks of the rows `csv_rows` from `X.masks.csv`.
pub(crate) fn read_masks(csv: &Path, csv_rows: &[usize]) -> anyhow::Result<Vec<Vec<f64>>> {
    let path = crate::demo::record::masks_path(csv);
    let text = read_csv_text(&path).with_context(|| {
        format!("--inputs pca and --classifier som read the masks {} (written by record --task scenario)", path.display())
    })?;
    let origin = path.display().to_string();
    let mut r = CsvReader::new(&text, &origin)?;
    let cols: Vec<usize> = (0..r.columns().len())
        .filter(|&c| r.columns()[c].starts_with('m'))
        .collect();
    let mut out = Vec::with_capacity(csv_rows.len());
    let (mut row, mut want) = (0usize, 0usize);
    while want < csv_rows.len() && r.next_row()? {
        if row == csv_rows[want] {
            out.push(
                cols.iter()
                    .map(|&c| r.finite(c))
                    .collect::<Result<Vec<f64>, _>>()?,
            );
            want += 1;
        }
        row += 1;
    }
    anyhow::ensure!(
        out.len() == csv_rows.len(),
        "{origin}: {} mask rows for {} CSV rows; the files do not belong together",
        row,
        csv_rows.len()
    );
    Ok(out)
}

/// Fits the PCA on 45 images a class spread evenly over the rows.
fn fit_pca(masks: &[Vec<f64>], y: &[usize]) -> anyhow::Result<Pca> {
    let mut images = Vec::new();
    for c in 0..CLASSES {
        let rows: Vec<usize> = (0..y.len()).filter(|&i| y[i] == c).collect();
        let take = PCA_IMAGES_PER_CLASS.min(rows.len());
        for k in 0..take {
            images.push(masks[rows[k * rows.len() / take]].clone());
        }
    }
    let side = (masks[0].len() as f64).sqrt().round() as usize;
    Ok(Pca::fit(&images, side, PCA_CANDIDATES)?)
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}{suffix}"))
}

fn class_names() -> Vec<String> {
    Scenario::ALL.iter().map(|s| s.name().to_string()).collect()
}

/// Trains and writes the model and its reports.
pub fn train_scenario(
    job: &ScenarioTrainJob,
    progress: &Progress,
) -> anyhow::Result<ScenarioTrainSummary> {
    anyhow::ensure!(
        job.stride >= 1,
        "--stride {}: must be at least 1",
        job.stride
    );
    anyhow::ensure!(job.folds >= 2, "--folds {}: must be at least 2", job.folds);
    anyhow::ensure!(
        job.max_inputs >= 1,
        "--max-inputs {}: must be at least 1",
        job.max_inputs
    );
    anyhow::ensure!(!job.csv.is_empty(), "no --csv given");
    let tables: Vec<Table> = job
        .csv
        .iter()
        .map(|c| read_table(c, job.stride))
        .collect::<anyhow::Result<_>>()?;
    let sources = job
        .csv
        .iter()
        .map(|c| c.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let mut data = Data {
        d: tables[0].data.d,
        x: Vec::new(),
        y: Vec::new(),
        group: Vec::new(),
    };
    for t in &tables {
        let first = data.group.iter().max().map_or(0, |g| g + 1);
        data.x.extend_from_slice(&t.data.x);
        data.y.extend_from_slice(&t.data.y);
        data.group.extend(t.data.group.iter().map(|g| g + first));
    }
    let counts = data.class_counts();
    if let Some(c) = counts.iter().position(|&c| c == 0) {
        anyhow::bail!(
            "{sources}: no row labelled {}; every scenario needs rows",
            Scenario::ALL[c]
        );
    }
    let mut trajectories = data.group.clone();
    trajectories.sort_unstable();
    trajectories.dedup();
    if let Some(dir) = job.out.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let needs_masks = job.inputs == InputKind::Pca || job.classifier == ClassifierKind::Som;
    let all_masks = job
        .csv
        .iter()
        .all(|c| crate::demo::record::masks_path(c).exists());
    let masks = if needs_masks || all_masks {
        let mut all = Vec::with_capacity(data.n());
        for (c, t) in job.csv.iter().zip(&tables) {
            all.extend(read_masks(c, &t.csv_rows)?);
        }
        Some(all)
    } else {
        None
    };
    // The PCA of the masks: inputs for --inputs pca, the scatter for every report.
    let pca = match &masks {
        Some(m) => Some(fit_pca(m, &data.y)?),
        None => None,
    };
    let projections: Option<Vec<Vec<f64>>> = match (&pca, &masks) {
        (Some(p), Some(m)) => Some(
            m.iter()
                .map(|img| {
                    let mut out = vec![0.0; p.n_components()];
                    p.project(img, &mut out).map(|_| out)
                })
                .collect::<Result<_, _>>()?,
        ),
        _ => None,
    };
    if let Some(proj) = &projections {
        ScatterPlot {
            title: format!("{sources}: first two principal components of the floor masks"),
            x_desc: "component 1".into(),
            y_desc: "component 2".into(),
            class_names: class_names(),
            points: proj
                .iter()
                .zip(&data.y)
                .map(|(p, &c)| (p[0], p.get(1).copied().unwrap_or(0.0), c))
                .collect(),
        }
        .write_svg(&sibling(&job.out, "_pca_scatter.svg"))?;
    }
    let Some(method) = job.classifier.method() else {
        return train_som(
            job,
            &data,
            masks.as_deref().unwrap_or_default(),
            trajectories.len(),
        );
    };
    // The candidate columns and their names.
    let names: Vec<String> = match job.inputs {
        InputKind::Features => visual_features().map(|f| f.name.to_string()).collect(),
        InputKind::Pca => {
            let proj = projections.as_ref().expect("read above");
            let k = proj[0].len();
            data = Data {
                d: k,
                x: proj.iter().flatten().copied().collect(),
                y: data.y,
                group: data.group,
            };
            (1..=k).map(|i| format!("pc{i}")).collect()
        }
    };
    let mut params = FitParams {
        forest_trees: job.trees,
        seed: job.seed,
        ..FitParams::default()
    };
    let mut selection_cv = Vec::new();
    let chosen: Vec<usize> = match job.select {
        None => (0..data.d).collect(),
        Some(Selection::Mrmr) => mrmr(&data, job.max_inputs),
        Some(Selection::Forward) => {
            let candidates = mrmr(&data, CHAIN_CANDIDATES);
            let stage = progress.stage(
                "forward chaining",
                job.max_inputs.min(candidates.len()) as u64,
            );
            let chained = forward_chain(
                method,
                &data,
                &candidates,
                job.max_inputs,
                CHAIN_TOLERANCE,
                job.folds,
                &params,
                &mut |c, e| {
                    stage.set_message(format_args!("{} → CV error {e:.4}", names[c]));
                    stage.inc(1);
                },
            )?;
            stage.finish();
            selection_cv = chained
                .curve
                .iter()
                .map(|&(c, e)| (names[c].clone(), e))
                .collect();
            chained.inputs
        }
    };
    let all_rows: Vec<usize> = (0..data.n()).collect();
    let data = data.subset(&all_rows, &chosen);
    let input_names: Vec<String> = chosen.iter().map(|&c| names[c].clone()).collect();
    let mut spread_cv = Vec::new();
    if method == Method::Pnn {
        for s in PNN_SPREADS {
            let p = FitParams {
                pnn_spread: s,
                ..params
            };
            spread_cv.push((
                s,
                cross_validate(method, &data, job.folds, &p)?.error_rate(),
            ));
        }
        let best = spread_cv.iter().fold(
            (0.5, f64::INFINITY),
            |b, &(s, e)| if e < b.1 { (s, e) } else { b },
        );
        params.pnn_spread = best.0;
    }
    let cv = cross_validate(method, &data, job.folds, &params)?;
    let standardize = Standardize::fit(&data);
    let z = standardize.transform(&data);
    let (model, oob) = if method == Method::Rf {
        let (f, r) = crate::learn::classify::forest::Forest::fit(&z, job.trees, job.seed);
        (Model::Rf(f), Some(r))
    } else {
        (Model::fit(method, &z, &params)?, None)
    };
    let mut training = Confusion::new();
    for i in 0..z.n() {
        use crate::learn::classify::Classifier;
        training.add(z.y[i], model.predict(z.row(i)));
    }
    let report = Report {
        rows: data.n(),
        trajectories: trajectories.len(),
        rows_per_class: counts,
        folds: job.folds,
        cv_error: cv.error_rate(),
        cv_precision: cv.precision(),
        cv_recall: cv.recall(),
        cv_confusion: cv.clone(),
        training_error: training.error_rate(),
        training_confusion: training.clone(),
        oob_error: oob
            .as_ref()
            .map(|o| o.error_by_trees.clone())
            .unwrap_or_default(),
        importance: oob
            .as_ref()
            .map(|o| o.importance.clone())
            .unwrap_or_default(),
        spread_cv: spread_cv.clone(),
        selection_cv: selection_cv.clone(),
    };
    let inputs = match job.inputs {
        InputKind::Features => Inputs::Features {
            names: input_names.clone(),
        },
        InputKind::Pca => {
            let pca_path = sibling(&job.out, "_pca.json");
            pca.as_ref().expect("fitted above").save(&pca_path)?;
            Inputs::Pca {
                file: pca_path
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                components: chosen.clone(),
            }
        }
    };
    let file = ClassifierFile::new(inputs, standardize, model, Some(report));
    file.save(&job.out)?;
    // Reports.
    let title = format!(
        "{} on {sources} ({} inputs)",
        method.name(),
        input_names.len()
    );
    ConfusionPlot {
        title: format!(
            "{title}: {}-fold CV by trajectory, error {:.3}",
            job.folds,
            cv.error_rate()
        ),
        class_names: class_names(),
        counts: cv.counts.iter().map(|r| r.to_vec()).collect(),
    }
    .write_svg(&sibling(&job.out, "_confusion.svg"))?;
    if !selection_cv.is_empty() {
        CurvePlot {
            title: format!("{title}: forward chaining"),
            x_desc: "inputs".into(),
            y_desc: format!("{}-fold CV error by trajectory", job.folds),
            series: vec![(
                String::new(),
                selection_cv
                    .iter()
                    .enumerate()
                    .map(|(i, s)| ((i + 1) as f64, s.1))
                    .collect(),
            )],
        }
        .write_svg(&sibling(&job.out, "_selection.svg"))?;
    }
    if let Some(o) = &oob {
        CurvePlot {
            title: format!("{title}: out-of-bag error"),
            x_desc: "trees".into(),
            y_desc: "OOB error".into(),
            series: vec![(
                String::new(),
                o.error_by_trees
                    .iter()
                    .enumerate()
                    .map(|(i, &e)| ((i + 1) as f64, e))
                    .collect(),
            )],
        }
        .write_svg(&sibling(&job.out, "_oob.svg"))?;
        BarPlot {
            title: format!("{title}: permutation importance"),
            x_desc: "OOB error increase".into(),
            bars: input_names
                .iter()
                .cloned()
                .zip(o.importance.iter().copied())
                .collect(),
        }
        .write_svg(&sibling(&job.out, "_importance.svg"))?;
    }
    Ok(ScenarioTrainSummary {
        classifier: method.name().into(),
        rows: data.n(),
        trajectories: trajectories.len(),
        rows_per_class: counts,
        inputs: input_names,
        cv_error: Some(cv.error_rate()),
        training_error: Some(training.error_rate()),
        oob_error: oob.and_then(|o| o.error_by_trees.last().copied()),
        pnn_spread: (method == Method::Pnn).then_some(params.pnn_spread),
        model: job.out.display().to_string(),
    })
}

/// The SOM report file.
#[derive(Debug, serde::Serialize)]
struct SomReport {
    kind: &'static str,
    neurons: usize,
    /// `class_counts[neuron][class]`: how many rows of each scenario map to each neuron.
    class_counts: Vec<[usize; CLASSES]>,
    /// Fraction of rows whose neuron's majority class is their own.
    purity: f64,
    weights: Vec<Vec<f64>>,
}

fn train_som(
    job: &ScenarioTrainJob,
    data: &Data,
    masks: &[Vec<f64>],
    trajectories: usize,
) -> anyhow::Result<ScenarioTrainSummary> {
    anyhow::ensure!(
        (3..=5).contains(&job.neurons),
        "--neurons {}: the thesis's map has 3 to 5",
        job.neurons
    );
    let som = Som::train(masks, job.neurons, 10, job.seed);
    let mut class_counts = vec![[0usize; CLASSES]; job.neurons];
    for (m, &y) in masks.iter().zip(&data.y) {
        class_counts[som.classify(m)][y] += 1;
    }
    let pure: usize = class_counts
        .iter()
        .map(|c| *c.iter().max().unwrap_or(&0))
        .sum();
    let side = (masks[0].len() as f64).sqrt().round() as usize;
    for (i, w) in som.weights.iter().enumerate() {
        let pixels: Vec<u8> = w
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        anyhow::ensure!(
            pixels.len() == side * side,
            "SOM weights ({}) are not a square image",
            pixels.len()
        );
        // 10× nearest-neighbour so the 20 × 20 images can be seen.
        let big = crate::codec::enlarge_grey(&pixels, side, side, 10);
        let path = sibling(&job.out, &format!("_som_{i}.png"));
        crate::codec::save_png(
            &path,
            &big,
            side * 10,
            side * 10,
            crate::codec::PngPixels::Grey,
        )?;
    }
    let report = SomReport {
        kind: "scenario_som",
        neurons: job.neurons,
        class_counts,
        purity: pure as f64 / masks.len().max(1) as f64,
        weights: som.weights,
    };
    std::fs::write(&job.out, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", job.out.display()))?;
    Ok(ScenarioTrainSummary {
        classifier: "som".into(),
        rows: data.n(),
        trajectories,
        rows_per_class: data.class_counts(),
        inputs: vec![format!("{side}×{side} floor mask")],
        cv_error: None,
        training_error: Some(1.0 - report.purity),
        oob_error: None,
        pnn_spread: None,
        model: job.out.display().to_string(),
    })
}
