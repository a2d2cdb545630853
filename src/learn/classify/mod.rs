//! Scenario classification (thesis §5.1, SPEC §6): classifiers of a feature vector into
//! corridor / open room / cluttered, their cross-validation by trajectory, feature selection
//! and the one model-file kind the run time loads.
//!
//! One file per classifier, all behind [`Classifier`]: Gaussian naive Bayes (`nb`), the
//! CART classification tree (`tree`, Gini splits), the random forest (`forest`: 100 CART
//! trees on bootstrap samples, √d features tried per split, out-of-bag error and permutation
//! importance), the probabilistic neural network (`pnn`: Parzen windows, spread by CV), LDA
//! and QDA (`lda`). `select` holds mRMR and the forward-chaining wrapper; `som` the
//! unsupervised 1-D self-organising map. Every one is written here: NOTES.md found that
//! `smartcore` 0.7 has no classifier feature importance and no crate offers PNN, QDA,
//! mRMR or a seeded 1-D SOM; a hand-written flat-array forest predicts a row in ≈ 10 µs
//! without allocating, which is the run-time goal (`benches/classify.rs`), and adds no
//! crate to the build.
//!
//! Inputs are standardised (z = (x − mean)/std over the training rows; a constant input
//! gets std 1) before every classifier, so the PNN spread is in standard deviations and the
//! trees' thresholds are in the same units as the others'. Predictions write class
//! probabilities into a caller buffer and allocate nothing.
//!
//! The model file ([`ClassifierFile`], kind `scenario_classifier`) names its inputs
//! (catalog features, or the first k principal components of a PCA file beside it), holds
//! the standardisation, the fitted classifier and the training report (10-fold CV error by
//! trajectory, its confusion matrix, precision and recall); loading checks every
//! dimension, finite values, tree links and the QDA/LDA precision matrices.

pub mod forest;
pub mod lda;
pub mod nb;
pub mod pnn;
pub mod select;
pub mod som;
pub mod tree;

use serde::{Deserialize, Serialize};

use crate::learn::metrics::k_fold_by_group;
use crate::model_file::VersionedModel;
use crate::scenario::Scenario;

/// Number of classes of every classifier here (the three scenarios).
pub const CLASSES: usize = Scenario::COUNT;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ClassifyError {
    #[error("no training rows")]
    Empty,
    #[error("class {0} has no training rows")]
    EmptyClass(&'static str),
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: String,
        expected: usize,
        got: usize,
    },
    #[error("{0} is not finite")]
    NonFinite(String),
    #[error("{0}")]
    Invalid(String),
}

/// A labelled data set: `n` rows of `d` inputs, row-major, a class and a trajectory per row.
#[derive(Debug, Clone, PartialEq)]
pub struct Data {
    pub d: usize,
    pub x: Vec<f64>,
    pub y: Vec<usize>,
    pub group: Vec<usize>,
}

impl Data {
    pub fn n(&self) -> usize {
        self.y.len()
    }
    pub fn row(&self, i: usize) -> &[f64] {
        &self.x[i * self.d..(i + 1) * self.d]
    }
    /// The rows `rows` (in that order) and only the columns `cols`.
    pub fn subset(&self, rows: &[usize], cols: &[usize]) -> Data {
        let mut x = Vec::with_capacity(rows.len() * cols.len());
        for &r in rows {
            let row = self.row(r);
            x.extend(cols.iter().map(|&c| row[c]));
        }
        Data {
            d: cols.len(),
            x,
            y: rows.iter().map(|&r| self.y[r]).collect(),
            group: rows.iter().map(|&r| self.group[r]).collect(),
        }
    }
    /// Rows per class.
    pub fn class_counts(&self) -> [usize; CLASSES] {
        let mut c = [0; CLASSES];
        for &y in &self.y {
            c[y] += 1;
        }
        c
    }
    /// Mean row per class (zeros for a class without rows).
    pub fn class_means(&self) -> Vec<Vec<f64>> {
        let counts = self.class_counts();
        let mut mean = vec![vec![0.0; self.d]; CLASSES];
        for i in 0..self.n() {
            for (m, v) in mean[self.y[i]].iter_mut().zip(self.row(i)) {
                *m += v;
            }
        }
        for (m, &n) in mean.iter_mut().zip(&counts) {
            m.iter_mut().for_each(|m| *m /= n.max(1) as f64);
        }
        mean
    }
}

/// A fitted classifier: class probabilities of one standardised row.
pub trait Classifier: Send + Sync {
    /// Writes P(class | x) into `p` (length [`CLASSES`]); allocates nothing.
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]);
    /// The most probable class.
    fn predict(&self, x: &[f64]) -> usize {
        let mut p = [0.0; CLASSES];
        self.predict_proba(x, &mut p);
        argmax(&p)
    }
}

/// Index of the largest value (the first of equal ones).
pub fn argmax(p: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in p.iter().enumerate() {
        if v > p[best] {
            best = i;
        }
    }
    best
}

/// Normalises log-probabilities into probabilities in place (log-sum-exp).
pub fn softmax_in_place(p: &mut [f64; CLASSES]) {
    let m = p.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        p.fill(1.0 / CLASSES as f64);
        return;
    }
    let mut s = 0.0;
    for v in p.iter_mut() {
        *v = (*v - m).exp();
        s += *v;
    }
    for v in p.iter_mut() {
        *v /= s;
    }
}

/// Per-input mean and standard deviation of the training rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Standardize {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardize {
    pub fn fit(data: &Data) -> Self {
        let (n, d) = (data.n().max(1) as f64, data.d);
        let mut mean = vec![0.0; d];
        for i in 0..data.n() {
            for (m, v) in mean.iter_mut().zip(data.row(i)) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0; d];
        for i in 0..data.n() {
            for ((s, v), m) in var.iter_mut().zip(data.row(i)).zip(&mean) {
                *s += (v - m) * (v - m);
            }
        }
        let std = var
            .iter()
            .map(|v| {
                let s = (v / n).sqrt();
                if s > 1e-12 {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        Self { mean, std }
    }
    /// `z = (x − mean)/std` into `out`.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) {
        for (((o, v), m), s) in out.iter_mut().zip(x).zip(&self.mean).zip(&self.std) {
            *o = (v - m) / s;
        }
    }
    /// The data set standardised.
    pub fn transform(&self, data: &Data) -> Data {
        let mut out = data.clone();
        for i in 0..data.n() {
            let d = data.d;
            self.apply(data.row(i), &mut out.x[i * d..(i + 1) * d]);
        }
        out
    }
}

/// Which classifier to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Gaussian naive Bayes.
    Nb,
    /// A CART classification tree (Gini).
    Cart,
    /// Probabilistic neural network (Parzen windows), spread chosen by CV.
    Pnn,
    /// Random forest: 100 trees, out-of-bag error, permutation importance.
    Rf,
    /// Linear discriminant analysis.
    Lda,
    /// Quadratic discriminant analysis.
    Qda,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Nb => "nb",
            Method::Cart => "cart",
            Method::Pnn => "pnn",
            Method::Rf => "rf",
            Method::Lda => "lda",
            Method::Qda => "qda",
        }
    }
}

/// Fitting parameters shared by the methods.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitParams {
    /// PNN kernel spread (standard deviations of the standardised inputs).
    pub pnn_spread: f64,
    pub forest_trees: usize,
    pub seed: u64,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            pnn_spread: 0.5,
            forest_trees: forest::DEFAULT_TREES,
            seed: 1,
        }
    }
}

/// A fitted classifier of any method, as it is stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", content = "params", rename_all = "lowercase")]
pub enum Model {
    Nb(nb::NaiveBayes),
    Cart(tree::Tree),
    Pnn(pnn::Pnn),
    Rf(forest::Forest),
    Lda(lda::Discriminant),
    Qda(lda::Discriminant),
}

impl Model {
    /// Fits `method` on standardised `data`.
    pub fn fit(method: Method, data: &Data, p: &FitParams) -> Result<Model, ClassifyError> {
        if data.n() == 0 {
            return Err(ClassifyError::Empty);
        }
        let counts = data.class_counts();
        if let Some(c) = counts.iter().position(|&c| c == 0) {
            return Err(ClassifyError::EmptyClass(Scenario::ALL[c].name()));
        }
        Ok(match method {
            Method::Nb => Model::Nb(nb::NaiveBayes::fit(data)),
            Method::Cart => Model::Cart(tree::Tree::fit(data, &tree::TreeParams::cart(), p.seed)),
            Method::Pnn => Model::Pnn(pnn::Pnn::fit(data, p.pnn_spread)),
            Method::Rf => Model::Rf(forest::Forest::fit(data, p.forest_trees, p.seed).0),
            Method::Lda => Model::Lda(lda::Discriminant::fit(data, false)),
            Method::Qda => Model::Qda(lda::Discriminant::fit(data, true)),
        })
    }

    pub fn method(&self) -> Method {
        match self {
            Model::Nb(_) => Method::Nb,
            Model::Cart(_) => Method::Cart,
            Model::Pnn(_) => Method::Pnn,
            Model::Rf(_) => Method::Rf,
            Model::Lda(_) => Method::Lda,
            Model::Qda(_) => Method::Qda,
        }
    }

    fn inner(&self) -> &dyn Classifier {
        match self {
            Model::Nb(m) => m,
            Model::Cart(m) => m,
            Model::Pnn(m) => m,
            Model::Rf(m) => m,
            Model::Lda(m) | Model::Qda(m) => m,
        }
    }

    /// Checks the dimensions and values against `d` inputs.
    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        match self {
            Model::Nb(m) => m.validate(d),
            Model::Cart(m) => m.validate(d),
            Model::Pnn(m) => m.validate(d),
            Model::Rf(m) => m.validate(d),
            Model::Lda(m) | Model::Qda(m) => m.validate(d),
        }
    }
}

impl Classifier for Model {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        self.inner().predict_proba(x, p)
    }
}

/// A confusion matrix (rows: true class, columns: predicted) with its rates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Confusion {
    /// `counts[true][predicted]`.
    pub counts: [[usize; CLASSES]; CLASSES],
}

impl Confusion {
    pub fn new() -> Self {
        Self {
            counts: [[0; CLASSES]; CLASSES],
        }
    }
    pub fn add(&mut self, truth: usize, predicted: usize) {
        self.counts[truth][predicted] += 1;
    }
    pub fn total(&self) -> usize {
        self.counts.iter().flatten().sum()
    }
    /// Misclassified fraction (0 with no rows).
    pub fn error_rate(&self) -> f64 {
        let t = self.total();
        if t == 0 {
            return 0.0;
        }
        let right: usize = (0..CLASSES).map(|c| self.counts[c][c]).sum();
        1.0 - right as f64 / t as f64
    }
    /// tp / (tp + fp) per class (NaN where nothing was predicted as the class).
    pub fn precision(&self) -> [f64; CLASSES] {
        std::array::from_fn(|c| {
            let col: usize = (0..CLASSES).map(|t| self.counts[t][c]).sum();
            self.counts[c][c] as f64 / col as f64
        })
    }
    /// tp / (tp + fn) per class (NaN for a class without rows).
    pub fn recall(&self) -> [f64; CLASSES] {
        std::array::from_fn(|c| {
            let row: usize = self.counts[c].iter().sum();
            self.counts[c][c] as f64 / row as f64
        })
    }
}

impl Default for Confusion {
    fn default() -> Self {
        Self::new()
    }
}

/// k-fold cross-validation by trajectory: each fold standardises and fits on its training
/// trajectories and predicts the others; the confusion matrix sums the folds.
pub fn cross_validate(
    method: Method,
    data: &Data,
    folds: usize,
    params: &FitParams,
) -> Result<Confusion, ClassifyError> {
    let splits = k_fold_by_group(&data.group, folds, params.seed)
        .map_err(|e| ClassifyError::Invalid(e.to_string()))?;
    let cols: Vec<usize> = (0..data.d).collect();
    let mut confusion = Confusion::new();
    let mut z = vec![0.0; data.d];
    for split in &splits {
        let train = data.subset(&split.train, &cols);
        let s = Standardize::fit(&train);
        let model = Model::fit(method, &s.transform(&train), params)?;
        for &i in &split.test {
            s.apply(data.row(i), &mut z);
            confusion.add(data.y[i], model.predict(&z));
        }
    }
    Ok(confusion)
}

/// What the classifier reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Inputs {
    /// Catalog features by name, in this order.
    Features { names: Vec<String> },
    /// The first `components` projections of the PCA model `file` (relative to the
    /// classifier file), in this order of component indices (0-based).
    Pca {
        file: String,
        components: Vec<usize>,
    },
}

impl Inputs {
    pub fn len(&self) -> usize {
        match self {
            Inputs::Features { names } => names.len(),
            Inputs::Pca { components, .. } => components.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The training report stored beside the model (thesis Tables 5.2–5.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Report {
    pub rows: usize,
    pub trajectories: usize,
    pub rows_per_class: [usize; CLASSES],
    pub folds: usize,
    /// 10-fold CV error by trajectory of the stored inputs.
    pub cv_error: f64,
    pub cv_confusion: Confusion,
    pub cv_precision: [f64; CLASSES],
    pub cv_recall: [f64; CLASSES],
    /// Error on the training rows (the thesis's "bias test").
    pub training_error: f64,
    pub training_confusion: Confusion,
    /// Forest only: OOB error after 1, 2, … trees.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub oob_error: Vec<f64>,
    /// Forest only: permutation importance per input (OOB error increase).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub importance: Vec<f64>,
    /// PNN only: the CV error of each spread tried.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spread_cv: Vec<(f64, f64)>,
    /// With feature selection: the CV error after each added input.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub selection_cv: Vec<(String, f64)>,
}

/// Version of the scenario classifier file.
pub const FORMAT_VERSION: u32 = 1;
pub const KIND: &str = "scenario_classifier";

/// The scenario classifier model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierFile {
    pub format_version: u32,
    pub kind: String,
    /// Class names in index order (`corridor`, `open`, `cluttered`).
    pub classes: Vec<String>,
    pub inputs: Inputs,
    pub standardize: Standardize,
    pub model: Model,
    pub report: Option<Report>,
}

impl VersionedModel for ClassifierFile {
    const KIND: &'static str = KIND;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ClassifyError;
    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }
    fn validate(&self) -> Result<(), ClassifyError> {
        let names: Vec<&str> = Scenario::ALL.iter().map(|s| s.name()).collect();
        if self.classes != names {
            return Err(ClassifyError::Invalid(format!(
                "classes: {:?}; this build reads exactly {names:?}",
                self.classes
            )));
        }
        let d = self.inputs.len();
        if d == 0 {
            return Err(ClassifyError::Invalid("inputs: none".into()));
        }
        if let Inputs::Features { names } = &self.inputs {
            for (i, n) in names.iter().enumerate() {
                if crate::perception::features::Feature::from_name(n).is_none() {
                    return Err(ClassifyError::Invalid(format!(
                        "inputs.names[{i}]: {n:?} is not a catalog feature (omnipilot features --list)"
                    )));
                }
            }
        }
        for (what, v) in [
            ("standardize.mean", &self.standardize.mean),
            ("standardize.std", &self.standardize.std),
        ] {
            if v.len() != d {
                return Err(ClassifyError::Dimension {
                    what: what.into(),
                    expected: d,
                    got: v.len(),
                });
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ClassifyError::NonFinite(what.into()));
            }
        }
        if self.standardize.std.iter().any(|s| !(*s > 0.0)) {
            return Err(ClassifyError::Invalid(
                "standardize.std: every value must be positive".into(),
            ));
        }
        self.model.validate(d)
    }
}

impl ClassifierFile {
    pub fn new(
        inputs: Inputs,
        standardize: Standardize,
        model: Model,
        report: Option<Report>,
    ) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            kind: KIND.into(),
            classes: Scenario::ALL.iter().map(|s| s.name().to_string()).collect(),
            inputs,
            standardize,
            model,
            report,
        }
    }
}

/// Checks that a vector has `d` finite values.
pub(crate) fn check_vec(what: &str, v: &[f64], d: usize) -> Result<(), ClassifyError> {
    if v.len() != d {
        return Err(ClassifyError::Dimension {
            what: what.into(),
            expected: d,
            got: v.len(),
        });
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(ClassifyError::NonFinite(what.into()));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod test_data {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Three Gaussian blobs in `d` dimensions, class c centred at `sep·e_c` (unit σ),
    /// `per_class` rows each, in trajectories of 10 rows.
    pub fn blobs(d: usize, per_class: usize, sep: f64, seed: u64) -> Data {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut data = Data {
            d,
            x: Vec::new(),
            y: Vec::new(),
            group: Vec::new(),
        };
        for c in 0..CLASSES {
            for i in 0..per_class {
                for j in 0..d {
                    let centre = if j == c % d { sep } else { 0.0 };
                    let g: f64 =
                        rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                    data.x.push(centre + g);
                }
                data.y.push(c);
                data.group.push(c * 1000 + i / 10);
            }
        }
        data
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped classifier loads (every check of `validate`) and classifies the zero
    /// feature vector into probabilities that sum to 1.
    #[test]
    fn the_shipped_scenario_classifier_loads() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/scenario_rf.json");
        let file = ClassifierFile::load(&path).unwrap();
        assert_eq!(file.model.method(), Method::Rf);
        let d = file.inputs.len();
        let mut z = vec![0.0; d];
        file.standardize.apply(&vec![0.0; d], &mut z);
        let mut p = [0.0; CLASSES];
        file.model.predict_proba(&z, &mut p);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{p:?}");
    }

    /// Confusion rates against hand counts.
    #[test]
    fn confusion_rates_match_hand_counts() {
        let mut c = Confusion::new();
        // true 0: 8 right, 2 as 1; true 1: 5 right; true 2: 1 as 0, 4 right.
        for _ in 0..8 {
            c.add(0, 0);
        }
        for _ in 0..2 {
            c.add(0, 1);
        }
        for _ in 0..5 {
            c.add(1, 1);
        }
        c.add(2, 0);
        for _ in 0..4 {
            c.add(2, 2);
        }
        assert_eq!(c.total(), 20);
        assert!((c.error_rate() - 3.0 / 20.0).abs() < 1e-12);
        let p = c.precision();
        assert!(
            (p[0] - 8.0 / 9.0).abs() < 1e-12
                && (p[1] - 5.0 / 7.0).abs() < 1e-12
                && (p[2] - 1.0).abs() < 1e-12
        );
        let r = c.recall();
        assert!(
            (r[0] - 0.8).abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12 && (r[2] - 0.8).abs() < 1e-12
        );
    }

    /// Every method separates well-separated blobs in CV by trajectory (Bayes error of
    /// blobs 4σ apart along different axes: ≈ 2 %), and the file round-trips.
    #[test]
    fn every_method_classifies_separated_blobs_and_round_trips() {
        let data = test_data::blobs(4, 150, 4.0, 3);
        for m in [
            Method::Nb,
            Method::Cart,
            Method::Pnn,
            Method::Rf,
            Method::Lda,
            Method::Qda,
        ] {
            let p = FitParams {
                forest_trees: 30,
                ..FitParams::default()
            };
            let c = cross_validate(m, &data, 5, &p).unwrap();
            assert!(c.error_rate() < 0.08, "{m:?}: CV error {}", c.error_rate());
            let s = Standardize::fit(&data);
            let model = Model::fit(m, &s.transform(&data), &p).unwrap();
            let names = [
                "sector_00_dmin_m",
                "sector_01_dmin_m",
                "sector_02_dmin_m",
                "sector_03_dmin_m",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            let file = ClassifierFile::new(Inputs::Features { names }, s, model, None);
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("m.json");
            file.save(&path).unwrap();
            let back = ClassifierFile::load(&path).unwrap();
            let mut z = [0.0; 4];
            for i in 0..data.n() {
                back.standardize.apply(data.row(i), &mut z);
                let mut a = [0.0; CLASSES];
                let mut b = [0.0; CLASSES];
                back.model.predict_proba(&z, &mut a);
                file.model.predict_proba(&z, &mut b);
                for k in 0..CLASSES {
                    assert!((a[k] - b[k]).abs() < 1e-9, "{m:?}");
                }
            }
        }
    }
}
