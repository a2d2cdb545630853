//! Versioned JSON model files (DESIGN "Formats"): learned dynamical systems
//! ([`ModelFile`], kind `seds_dynamical_system`), feedforward networks ([`AnnFile`], kind
//! `ann`) and Elman recurrent networks ([`ElmanFile`], kind `elman`); [`AnyModel`] loads any
//! of them by its `kind`, the instance-based learner (`instance`) and the context set
//! (`context_set`, `learn::context`) too. A SEDS file names the state and velocity
//! features it reads, the attractor (in data coordinates; the
//! parameters live in the frame with the attractor at the origin) and, per component, the
//! prior, state mean, state covariance and A matrix of ẋ = Σ h_k(x) A_k (x − attractor).
//!
//! Every kind loads and saves through [`VersionedModel`] (`crate::model_file`: size limit,
//! key paths, the file named in every refusal). Loading refuses a file with its reason:
//! unknown version or kind, unknown keys, wrong dimensions, non-finite values (JSON has no NaN, so a NaN arrives as `null` or an
//! unparsable token and is refused by the parser with its path), priors that are not a
//! distribution, covariances that are not symmetric positive definite, and A_k with
//! A_k + A_kᵀ not negative definite (the stability certificate of SEDS).
//!
//! An ANN file names its input and output features, stores the standardisation (mean and
//! standard deviation per input and per output) and the two layers row by row (each row's
//! weights, then its bias). Loading refuses the same kinds of damage: version, kind, unknown
//! keys, sizes that do not match the feature lists, non-finite values, standard deviations
//! that are not positive, duplicate feature names. An Elman file is an ANN file whose hidden
//! rows also carry the H context weights (I + H + 1 values) plus its `sequence_length`
//! (1..=32, refused outside) and the cross-validation record that chose it.
//!
//! An instance file ([`InstanceFile`], kind `instance`, `learn::instance`) keeps the
//! training instances themselves: the input features, one output, the distance weights,
//! k, the optional output-cluster gap and the instances row by row with their outputs.
//! Loading refuses rows of the wrong width, non-finite values, negative or all-zero
//! weights, k outside 1..=32 or above the instance count, a gap that is not positive.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::ann::{
    Ann, AnnError, Elman, SequenceLengthPoint, MAX_ELMAN_INPUTS, MAX_HIDDEN, MAX_SEQUENCE,
};
use super::instance::InstanceModel;
use super::seds::{SedsError, SedsModel};
use crate::model_file::{
    read_text_limited, Header, ModelFileError, VersionedModel, MAX_FILE_BYTES,
};

/// The only version written and read so far.
pub const FORMAT_VERSION: u32 = 1;
/// `kind` of a SEDS dynamical system.
pub const KIND_SEDS: &str = "seds_dynamical_system";
/// `kind` of a feedforward network.
pub const KIND_ANN: &str = "ann";
/// `kind` of an Elman recurrent network.
pub const KIND_ELMAN: &str = "elman";
/// `kind` of an instance-based learner (thesis §7.2.1).
pub const KIND_INSTANCE: &str = "instance";

/// Why the content of a SEDS or network file is refused (the loader adds the file).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    #[error("{what} must be positive")]
    NotPositive { what: String },
    #[error("feature name {name:?} appears twice")]
    DuplicateFeature { name: String },
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: String,
        expected: usize,
        got: usize,
    },
    #[error("{what} is not finite")]
    NonFinite { what: String },
    #[error("priors must be positive and sum to 1 (sum {sum})")]
    Priors { sum: f64 },
    #[error("component {component}: covariance is not symmetric")]
    Asymmetric { component: usize },
    #[error("component {component}: covariance is not positive definite")]
    NotPositiveDefinite { component: usize },
    #[error("component {component}: A + Aᵀ is not negative definite, the system is not certified stable")]
    Unstable { component: usize },
    #[error("no components")]
    Empty,
    #[error("{message}")]
    Invalid { message: String },
}

/// One mixture component of a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComponentFile {
    pub prior: f64,
    pub mean: Vec<f64>,
    /// Row by row.
    pub covariance: Vec<Vec<f64>>,
    /// Row by row.
    pub a: Vec<Vec<f64>>,
}

/// The file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    pub format_version: u32,
    pub kind: String,
    pub state_features: Vec<String>,
    pub velocity_features: Vec<String>,
    pub attractor: Vec<f64>,
    pub components: Vec<ComponentFile>,
}

impl ModelFile {
    /// A file for `model` reading `state_features` (velocities `velocity_features`) with the
    /// attractor at `attractor` in data coordinates.
    pub fn from_seds(
        model: &SedsModel,
        state_features: &[String],
        velocity_features: &[String],
        attractor: &[f64],
    ) -> Self {
        let d = model.dim;
        let rows = |m: &[f64]| m.chunks_exact(d).map(|r| r.to_vec()).collect::<Vec<_>>();
        Self {
            format_version: FORMAT_VERSION,
            kind: KIND_SEDS.to_string(),
            state_features: state_features.to_vec(),
            velocity_features: velocity_features.to_vec(),
            attractor: attractor.to_vec(),
            components: (0..model.n_components())
                .map(|k| ComponentFile {
                    prior: model.priors[k],
                    mean: model.means[k * d..(k + 1) * d].to_vec(),
                    covariance: rows(&model.covariances[k * d * d..(k + 1) * d * d]),
                    a: rows(model.a_matrix(k)),
                })
                .collect(),
        }
    }

    /// The content checks (see the module doc); the loader checks the header.
    pub fn validate(&self) -> Result<(), ModelError> {
        let d = self.state_features.len();
        let dim = |what: String, got: usize| {
            if got == d {
                Ok(())
            } else {
                Err(ModelError::Dimension {
                    what,
                    expected: d,
                    got,
                })
            }
        };
        if d == 0 {
            return Err(ModelError::Dimension {
                what: "state_features".into(),
                expected: 1,
                got: 0,
            });
        }
        dim("velocity_features".into(), self.velocity_features.len())?;
        dim("attractor".into(), self.attractor.len())?;
        finite("attractor", &self.attractor)?;
        if self.components.is_empty() {
            return Err(ModelError::Empty);
        }
        for (k, c) in self.components.iter().enumerate() {
            dim(format!("components[{k}].mean"), c.mean.len())?;
            dim(
                format!("components[{k}].covariance rows"),
                c.covariance.len(),
            )?;
            dim(format!("components[{k}].a rows"), c.a.len())?;
            for (i, row) in c.covariance.iter().enumerate() {
                dim(format!("components[{k}].covariance[{i}]"), row.len())?;
                finite(&format!("components[{k}].covariance[{i}]"), row)?;
            }
            for (i, row) in c.a.iter().enumerate() {
                dim(format!("components[{k}].a[{i}]"), row.len())?;
                finite(&format!("components[{k}].a[{i}]"), row)?;
            }
            finite(&format!("components[{k}].mean"), &c.mean)?;
            finite(&format!("components[{k}].prior"), &[c.prior])?;
            for i in 0..d {
                for j in 0..i {
                    let (a, b) = (c.covariance[i][j], c.covariance[j][i]);
                    // Written values read back within an ulp; 1e-9 relative admits hand edits.
                    if (a - b).abs() > 1e-9 * a.abs().max(b.abs()).max(f64::MIN_POSITIVE) {
                        return Err(ModelError::Asymmetric { component: k });
                    }
                }
            }
        }
        let sum: f64 = self.components.iter().map(|c| c.prior).sum();
        if self.components.iter().any(|c| !(c.prior > 0.0)) || (sum - 1.0).abs() > 1e-9 {
            return Err(ModelError::Priors { sum });
        }
        self.seds_unchecked().check().map_err(|e| match e {
            SedsError::NotPositiveDefinite { component } => {
                ModelError::NotPositiveDefinite { component }
            }
            SedsError::Unstable { component } => ModelError::Unstable { component },
            other => ModelError::Invalid {
                message: other.to_string(),
            },
        })
    }

    fn seds_unchecked(&self) -> SedsModel {
        let flat = |m: &Vec<Vec<f64>>| m.iter().flatten().cloned().collect::<Vec<f64>>();
        SedsModel {
            dim: self.state_features.len(),
            priors: self.components.iter().map(|c| c.prior).collect(),
            means: self
                .components
                .iter()
                .flat_map(|c| c.mean.iter().cloned())
                .collect(),
            covariances: self
                .components
                .iter()
                .flat_map(|c| flat(&c.covariance))
                .collect(),
            a_matrices: self.components.iter().flat_map(|c| flat(&c.a)).collect(),
        }
    }

    /// The dynamical system (in the attractor-at-origin frame), after validation.
    pub fn to_seds(&self) -> Result<SedsModel, ModelError> {
        self.validate()?;
        Ok(self.seds_unchecked())
    }
}

impl VersionedModel for ModelFile {
    const KIND: &'static str = KIND_SEDS;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ModelError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), ModelError> {
        ModelFile::validate(self)
    }
}

/// Mean and standard deviation per feature (population, of the training rows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Standardisation {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// A feedforward network file (kind `ann`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnnFile {
    pub format_version: u32,
    pub kind: String,
    pub input_features: Vec<String>,
    pub output_features: Vec<String>,
    pub input_standardisation: Standardisation,
    pub output_standardisation: Standardisation,
    /// One row per hidden (tanh) neuron: the weights of the standardised inputs, then the
    /// bias.
    pub hidden_layer: Vec<Vec<f64>>,
    /// One row per (linear, standardised) output: the weights of the hidden activations,
    /// then the bias.
    pub output_layer: Vec<Vec<f64>>,
    /// The range of each input over the training rows. A network's output outside the
    /// data it saw is arbitrary, so the behaviors clamp their inputs to it. Optional (older
    /// files and `train ann` models without it are read unclamped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_range: Option<InputRange>,
    /// The PCA model file (a path relative to this file) whose components the `pc_` inputs
    /// are (thesis §6.5: a network on principal components of the floor masks). A behavior
    /// requires it when an input is a `pc_` feature and refuses it otherwise
    /// (`decide::learned`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pca: Option<String>,
}

/// Per-input minimum and maximum over the training rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputRange {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl AnnFile {
    /// A file for `ann` reading `input_features` and predicting `output_features`.
    pub fn from_ann(
        ann: &Ann,
        input_features: &[String],
        output_features: &[String],
    ) -> Result<Self, ModelError> {
        let count = |what: &str, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(ModelError::Dimension {
                    what: what.to_string(),
                    expected,
                    got,
                })
            }
        };
        count("input_features", ann.n_inputs(), input_features.len())?;
        count("output_features", ann.n_outputs(), output_features.len())?;
        let rows = |m: &[f64], w: usize| m.chunks_exact(w).map(|r| r.to_vec()).collect();
        let file = Self {
            format_version: FORMAT_VERSION,
            kind: KIND_ANN.to_string(),
            input_features: input_features.to_vec(),
            output_features: output_features.to_vec(),
            input_standardisation: Standardisation {
                mean: ann.input_mean().to_vec(),
                std: ann.input_std().to_vec(),
            },
            output_standardisation: Standardisation {
                mean: ann.output_mean().to_vec(),
                std: ann.output_std().to_vec(),
            },
            hidden_layer: rows(ann.hidden_layer(), ann.n_inputs() + 1),
            output_layer: rows(ann.output_layer(), ann.n_hidden() + 1),
            input_range: None,
            pca: None,
        };
        file.validate()?;
        Ok(file)
    }

    /// All the load-time checks (see the module doc).
    pub fn validate(&self) -> Result<(), ModelError> {
        let (ni, no, nh) = (
            self.input_features.len(),
            self.output_features.len(),
            self.hidden_layer.len(),
        );
        check_features_and_standardisation(
            &self.input_features,
            &self.output_features,
            &self.input_standardisation,
            &self.output_standardisation,
        )?;
        if nh == 0 || nh > MAX_HIDDEN {
            return Err(ModelError::Invalid {
                message: format!("hidden_layer has {nh} rows, must be 1..={MAX_HIDDEN}"),
            });
        }
        check_layers(&self.hidden_layer, ni + 1, &self.output_layer, no, nh)?;
        check_input_range(self.input_range.as_ref(), ni)
    }

    /// The network, after validation.
    pub fn to_ann(&self) -> Result<Ann, ModelError> {
        self.validate()?;
        let flat = |m: &Vec<Vec<f64>>| m.iter().flatten().cloned().collect::<Vec<f64>>();
        Ann::new(
            &flat(&self.hidden_layer),
            &flat(&self.output_layer),
            self.input_standardisation.mean.clone(),
            self.input_standardisation.std.clone(),
            self.output_standardisation.mean.clone(),
            self.output_standardisation.std.clone(),
        )
        .map_err(|e: AnnError| ModelError::Invalid {
            message: e.to_string(),
        })
    }
}

impl VersionedModel for AnnFile {
    const KIND: &'static str = KIND_ANN;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ModelError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), ModelError> {
        AnnFile::validate(self)
    }
}

fn dim(what: String, expected: usize, got: usize) -> Result<(), ModelError> {
    if expected == got {
        Ok(())
    } else {
        Err(ModelError::Dimension {
            what,
            expected,
            got,
        })
    }
}

/// A network file's feature lists (non-empty, no name twice) and their standardisations
/// (one finite mean and positive deviation per feature).
fn check_features_and_standardisation(
    input_features: &[String],
    output_features: &[String],
    input_standardisation: &Standardisation,
    output_standardisation: &Standardisation,
) -> Result<(), ModelError> {
    let (ni, no) = (input_features.len(), output_features.len());
    check_feature_names(input_features, output_features)?;
    for (what, st, n) in [
        ("input_standardisation", input_standardisation, ni),
        ("output_standardisation", output_standardisation, no),
    ] {
        dim(format!("{what}.mean"), n, st.mean.len())?;
        dim(format!("{what}.std"), n, st.std.len())?;
        finite(&format!("{what}.mean"), &st.mean)?;
        finite(&format!("{what}.std"), &st.std)?;
        if let Some(i) = st.std.iter().position(|v| !(*v > 0.0)) {
            return Err(ModelError::NotPositive {
                what: format!("{what}.std[{i}]"),
            });
        }
    }
    Ok(())
}

/// A model file's feature lists: neither empty, no name twice.
fn check_feature_names(
    input_features: &[String],
    output_features: &[String],
) -> Result<(), ModelError> {
    let (ni, no) = (input_features.len(), output_features.len());
    for (what, n) in [("input_features", ni), ("output_features", no)] {
        if n == 0 {
            return Err(ModelError::Dimension {
                what: what.into(),
                expected: 1,
                got: 0,
            });
        }
    }
    for (i, name) in input_features.iter().chain(output_features).enumerate() {
        let earlier = input_features.iter().chain(output_features);
        if earlier.take(i).any(|n| n == name) {
            return Err(ModelError::DuplicateFeature { name: name.clone() });
        }
    }
    Ok(())
}

/// `hidden_layer` rows of `hidden_width` finite values, `no` output rows of `nh + 1`.
fn check_layers(
    hidden_layer: &[Vec<f64>],
    hidden_width: usize,
    output_layer: &[Vec<f64>],
    no: usize,
    nh: usize,
) -> Result<(), ModelError> {
    for (h, row) in hidden_layer.iter().enumerate() {
        dim(format!("hidden_layer[{h}]"), hidden_width, row.len())?;
        finite(&format!("hidden_layer[{h}]"), row)?;
    }
    dim("output_layer rows".into(), no, output_layer.len())?;
    for (o, row) in output_layer.iter().enumerate() {
        dim(format!("output_layer[{o}]"), nh + 1, row.len())?;
        finite(&format!("output_layer[{o}]"), row)?;
    }
    Ok(())
}

/// An optional training range: `ni` finite minima, each at most its maximum.
fn check_input_range(range: Option<&InputRange>, ni: usize) -> Result<(), ModelError> {
    if let Some(r) = range {
        dim("input_range.min".into(), ni, r.min.len())?;
        dim("input_range.max".into(), ni, r.max.len())?;
        finite("input_range.min", &r.min)?;
        finite("input_range.max", &r.max)?;
        if let Some(i) = (0..ni).find(|&i| !(r.min[i] <= r.max[i])) {
            return Err(ModelError::Invalid {
                message: format!(
                    "input_range: min[{i}] = {} exceeds max[{i}] = {}",
                    r.min[i], r.max[i]
                ),
            });
        }
    }
    Ok(())
}

/// An Elman recurrent network file (kind `elman`, thesis §6.3; `learn::ann::Elman`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElmanFile {
    pub format_version: u32,
    pub kind: String,
    pub input_features: Vec<String>,
    pub output_features: Vec<String>,
    pub input_standardisation: Standardisation,
    pub output_standardisation: Standardisation,
    /// The window L: the network reads the last L input rows, its context reset to zero
    /// before the first (1..=`MAX_SEQUENCE`).
    pub sequence_length: usize,
    /// One row per hidden (tanh) neuron: the weights of the standardised inputs, of the
    /// context (the previous step's hidden activations, H of them), then the bias.
    pub hidden_layer: Vec<Vec<f64>>,
    /// One row per (linear, standardised) output: the weights of the hidden activations,
    /// then the bias.
    pub output_layer: Vec<Vec<f64>>,
    /// The range of each input over the training rows (the behaviors clamp to it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_range: Option<InputRange>,
    /// How the sequence length was chosen: the cross-validation NMSE of every candidate
    /// (a record of the training, not read at run time).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sequence_length_cv: Vec<SequenceLengthPoint>,
}

impl ElmanFile {
    /// A file for `net` reading `input_features` and predicting `output_features`.
    pub fn from_elman(
        net: &Elman,
        input_features: &[String],
        output_features: &[String],
    ) -> Result<Self, ModelError> {
        dim(
            "input_features".into(),
            net.n_inputs(),
            input_features.len(),
        )?;
        dim(
            "output_features".into(),
            net.n_outputs(),
            output_features.len(),
        )?;
        let rows = |m: &[f64], w: usize| m.chunks_exact(w).map(|r| r.to_vec()).collect();
        let (ni, nh) = (net.n_inputs(), net.n_hidden());
        let file = Self {
            format_version: FORMAT_VERSION,
            kind: KIND_ELMAN.to_string(),
            input_features: input_features.to_vec(),
            output_features: output_features.to_vec(),
            input_standardisation: Standardisation {
                mean: net.input_mean().to_vec(),
                std: net.input_std().to_vec(),
            },
            output_standardisation: Standardisation {
                mean: net.output_mean().to_vec(),
                std: net.output_std().to_vec(),
            },
            sequence_length: net.sequence_length(),
            hidden_layer: rows(net.hidden_layer(), ni + nh + 1),
            output_layer: rows(net.output_layer(), nh + 1),
            input_range: None,
            sequence_length_cv: Vec::new(),
        };
        file.validate()?;
        Ok(file)
    }

    /// All the load-time checks: those of an ANN file, the hidden rows I + H + 1 wide (H =
    /// their number), the sequence length in range, and the cross-validation record's
    /// lengths in range and its values finite.
    pub fn validate(&self) -> Result<(), ModelError> {
        let (ni, no, nh) = (
            self.input_features.len(),
            self.output_features.len(),
            self.hidden_layer.len(),
        );
        check_features_and_standardisation(
            &self.input_features,
            &self.output_features,
            &self.input_standardisation,
            &self.output_standardisation,
        )?;
        if ni > MAX_ELMAN_INPUTS {
            return Err(ModelError::Invalid {
                message: format!(
                    "{ni} input features; an Elman network reads at most {MAX_ELMAN_INPUTS}"
                ),
            });
        }
        let length_ok = |l: usize| (1..=MAX_SEQUENCE).contains(&l);
        if !length_ok(self.sequence_length) {
            return Err(ModelError::Invalid {
                message: format!(
                    "sequence_length {} must be 1..={MAX_SEQUENCE}",
                    self.sequence_length
                ),
            });
        }
        if nh == 0 || nh > MAX_HIDDEN {
            return Err(ModelError::Invalid {
                message: format!("hidden_layer has {nh} rows, must be 1..={MAX_HIDDEN}"),
            });
        }
        check_layers(&self.hidden_layer, ni + nh + 1, &self.output_layer, no, nh)?;
        check_input_range(self.input_range.as_ref(), ni)?;
        for (k, p) in self.sequence_length_cv.iter().enumerate() {
            if !length_ok(p.sequence_length) {
                return Err(ModelError::Invalid {
                    message: format!(
                        "sequence_length_cv[{k}].sequence_length {} must be 1..={MAX_SEQUENCE}",
                        p.sequence_length
                    ),
                });
            }
            finite(&format!("sequence_length_cv[{k}].cv_nmse"), &[p.cv_nmse])?;
            finite(&format!("sequence_length_cv[{k}].fold_nmse"), &p.fold_nmse)?;
        }
        Ok(())
    }

    /// The network, after validation.
    pub fn to_elman(&self) -> Result<Elman, ModelError> {
        self.validate()?;
        let flat = |m: &Vec<Vec<f64>>| m.iter().flatten().cloned().collect::<Vec<f64>>();
        Elman::new(
            &flat(&self.hidden_layer),
            &flat(&self.output_layer),
            self.input_standardisation.mean.clone(),
            self.input_standardisation.std.clone(),
            self.output_standardisation.mean.clone(),
            self.output_standardisation.std.clone(),
            self.sequence_length,
        )
        .map_err(|e: AnnError| ModelError::Invalid {
            message: e.to_string(),
        })
    }
}

impl VersionedModel for ElmanFile {
    const KIND: &'static str = KIND_ELMAN;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ModelError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), ModelError> {
        ElmanFile::validate(self)
    }
}

/// An instance-based learner's file (kind `instance`, thesis §7.2.1; `learn::instance`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceFile {
    pub format_version: u32,
    pub kind: String,
    pub input_features: Vec<String>,
    pub output_features: Vec<String>,
    /// Per input the weight W_j of the Manhattan distance (1/range² for the scaled model).
    pub distance_weights: Vec<f64>,
    /// Neighbours a query reads.
    pub k: usize,
    /// Outputs of neighbours further apart than this split them into clusters, and the
    /// largest answers; absent: every neighbour answers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cluster_gap: Option<f64>,
    /// The instances, one row of the inputs each.
    pub instances: Vec<Vec<f64>>,
    /// The output of each instance.
    pub outputs: Vec<f64>,
}

impl InstanceFile {
    /// The load-time checks (those of [`InstanceModel::new`] and the feature lists).
    pub fn validate(&self) -> Result<(), ModelError> {
        self.to_model().map(|_| ())
    }

    /// The model, after validation.
    pub fn to_model(&self) -> Result<InstanceModel, ModelError> {
        let d = self.input_features.len();
        check_feature_names(&self.input_features, &self.output_features)?;
        dim("output_features".into(), 1, self.output_features.len())?;
        if let Some(i) = self.instances.iter().position(|r| r.len() != d) {
            return Err(ModelError::Dimension {
                what: format!("instances[{i}]"),
                expected: d,
                got: self.instances[i].len(),
            });
        }
        InstanceModel::new(
            d,
            self.instances.iter().flatten().copied().collect(),
            self.outputs.clone(),
            self.distance_weights.clone(),
            self.k,
            self.cluster_gap,
        )
        .map_err(|e| ModelError::Invalid {
            message: e.to_string(),
        })
    }
}

impl VersionedModel for InstanceFile {
    const KIND: &'static str = KIND_INSTANCE;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ModelError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), ModelError> {
        InstanceFile::validate(self)
    }
}

/// Any model file, told apart by its `kind`.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyModel {
    Seds(ModelFile),
    Ann(AnnFile),
    Elman(ElmanFile),
    Instance(InstanceFile),
    /// A context set with its context networks (`learn::context`): a behavior by context
    /// matching.
    ContextSet(super::context::ContextSetFile),
}

impl AnyModel {
    /// Reads `format_version` and `kind` first, then parses and validates the file as that
    /// kind; an unknown kind is refused naming the kinds this build reads.
    pub fn from_json(text: &str, origin: &str) -> Result<Self, ModelFileError<ModelError>> {
        let header = Header::parse(text, origin)?;
        match header.kind.as_str() {
            KIND_SEDS => Ok(Self::Seds(ModelFile::from_json(text, origin)?)),
            KIND_ANN => Ok(Self::Ann(AnnFile::from_json(text, origin)?)),
            KIND_ELMAN => Ok(Self::Elman(ElmanFile::from_json(text, origin)?)),
            KIND_INSTANCE => Ok(Self::Instance(InstanceFile::from_json(text, origin)?)),
            super::context::KIND => super::context::ContextSetFile::from_json(text, origin)
                .map(Self::ContextSet)
                .map_err(|e| {
                    e.map_reason(|r| ModelError::Invalid {
                        message: r.to_string(),
                    })
                }),
            _ => Err(ModelFileError::Kind {
                path: origin.to_string(),
                found: header.kind,
                expected: "seds_dynamical_system, ann, elman, instance or context_set",
            }),
        }
    }

    /// Reads (at most [`MAX_FILE_BYTES`]) and loads `path` as either kind.
    pub fn load(path: &Path) -> Result<Self, ModelFileError<ModelError>> {
        let text = read_text_limited(path, MAX_FILE_BYTES)?;
        Self::from_json(&text, &path.display().to_string())
    }
}

fn finite(what: &str, values: &[f64]) -> Result<(), ModelError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::NonFinite {
            what: what.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> ModelFile {
        let model = SedsModel {
            dim: 2,
            priors: vec![0.25, 0.75],
            means: vec![1.0, -0.5, 0.1, 0.2],
            covariances: vec![1.0, 0.2, 0.2, 0.5, 0.3, 0.0, 0.0, 0.3],
            a_matrices: vec![-1.0, 0.4, -0.4, -2.0, -0.5, 0.1, 0.0, -0.5],
        };
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        ModelFile::from_seds(
            &model,
            &names(&["alpha_rad", "beta_rad"]),
            &names(&["dalpha", "dbeta"]),
            &[0.5, -1.0 / 3.0],
        )
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        let m = example();
        m.save(&path).unwrap();
        let back = ModelFile::load(&path).unwrap();
        assert_eq!(back, m);
        assert_eq!(back.to_seds().unwrap(), m.seds_unchecked());
    }

    /// The refusal of `example()` edited, through the JSON loader.
    fn refused_file(edit: impl FnOnce(&mut ModelFile)) -> ModelFileError<ModelError> {
        let mut m = example();
        edit(&mut m);
        let text = serde_json::to_string(&m).unwrap();
        ModelFile::from_json(&text, "m.json").unwrap_err()
    }

    /// The content refusal of `example()` edited, as the loader reports it (file named).
    fn refused(edit: impl FnOnce(&mut ModelFile)) -> ModelError {
        let e = refused_file(edit);
        assert!(e.to_string().starts_with("m.json: "), "{e}");
        match e {
            ModelFileError::Invalid { reason, .. } => reason,
            other => panic!("not a content refusal: {other}"),
        }
    }

    #[test]
    fn refuses_wrong_dimension() {
        let e = refused(|m| m.components[1].mean.push(0.0));
        assert!(
            matches!(&e, ModelError::Dimension { what, expected: 2, got: 3 } if what == "components[1].mean"),
            "{e}"
        );
        let e = refused(|m| m.velocity_features.pop().map(|_| ()).unwrap());
        assert!(matches!(e, ModelError::Dimension { .. }), "{e}");
    }

    #[test]
    fn refuses_nan() {
        // In memory: named by validate.
        let mut m = example();
        m.components[0].a[1][0] = f64::NAN;
        let e = m.validate().unwrap_err();
        assert_eq!(e.to_string(), "components[0].a[1] is not finite");
        // On disk, serde_json writes NaN as null; the parser refuses it with its path.
        let text = serde_json::to_string(&m).unwrap();
        let e = ModelFile::from_json(&text, "m.json").unwrap_err();
        assert!(
            matches!(&e, ModelFileError::Parse { at, .. } if at == "components[0].a[1][0]"),
            "{e}"
        );
        assert!(
            e.to_string()
                .starts_with("m.json: components[0].a[1][0]: invalid type: null"),
            "{e}"
        );
        let bare = serde_json::to_string(&example())
            .unwrap()
            .replacen("-0.4", "NaN", 1);
        assert!(matches!(
            ModelFile::from_json(&bare, "m.json"),
            Err(ModelFileError::Parse { .. })
        ));
    }

    #[test]
    fn refuses_non_positive_definite_covariance() {
        // Eigenvalues of [[1, 2], [2, 1]] are 3 and −1.
        let e = refused(|m| m.components[1].covariance = vec![vec![1.0, 2.0], vec![2.0, 1.0]]);
        assert!(
            matches!(e, ModelError::NotPositiveDefinite { component: 1 }),
            "{e}"
        );
        let e = refused(|m| m.components[0].covariance[0][1] = 0.3);
        assert!(matches!(e, ModelError::Asymmetric { component: 0 }), "{e}");
    }

    #[test]
    fn refuses_unstable_a() {
        // [[0.1, 0], [0, −1]]: x₁ grows.
        let e = refused(|m| m.components[0].a = vec![vec![0.1, 0.0], vec![0.0, -1.0]]);
        assert!(matches!(e, ModelError::Unstable { component: 0 }), "{e}");
    }

    #[test]
    fn refuses_version_kind_priors_and_unknown_keys() {
        assert!(matches!(
            refused_file(|m| m.format_version = 2),
            ModelFileError::Version { found: 2, .. }
        ));
        assert!(matches!(
            refused_file(|m| m.kind = "gmm".into()),
            ModelFileError::Kind { .. }
        ));
        assert!(matches!(
            refused(|m| m.components[0].prior = 0.5),
            ModelError::Priors { .. }
        ));
        let text = serde_json::to_string(&example())
            .unwrap()
            .replacen("{", "{\"extra\":1,", 1);
        assert!(matches!(
            ModelFile::from_json(&text, "m.json"),
            Err(ModelFileError::Parse { .. })
        ));
        // Saving refuses what loading would.
        let dir = tempfile::tempdir().unwrap();
        let mut m = example();
        m.format_version = 2;
        assert!(m.save(&dir.path().join("m.json")).is_err());
    }

    /// An instance file round-trips and is refused, with the reason, for each kind of
    /// damage its validation names.
    #[test]
    fn instance_files_round_trip_and_refuse_damage() {
        let file = InstanceFile {
            format_version: FORMAT_VERSION,
            kind: KIND_INSTANCE.into(),
            input_features: vec!["dc_m".into(), "beta_rad".into()],
            output_features: vec!["omega_rad_s".into()],
            distance_weights: vec![0.25, 1.0],
            k: 2,
            cluster_gap: Some(0.2),
            instances: vec![vec![1.0, 0.1], vec![2.0, -0.1], vec![0.5, 0.0]],
            outputs: vec![0.3, -0.3, 0.0],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("i.json");
        file.save(&path).unwrap();
        match AnyModel::load(&path).unwrap() {
            AnyModel::Instance(back) => assert_eq!(back, file),
            other => panic!("loaded as {other:?}"),
        }
        let refused = |f: InstanceFile, reason: &str| {
            let text = serde_json::to_string(&f).unwrap();
            let err = AnyModel::from_json(&text, "i.json")
                .unwrap_err()
                .to_string();
            assert!(err.contains(reason), "{err} (wanted {reason:?})");
        };
        let mut f = file.clone();
        f.instances[1].pop();
        refused(f, "instances[1]");
        let mut f = file.clone();
        f.k = 4;
        refused(f, "k = 4");
        let mut f = file.clone();
        f.distance_weights = vec![0.0, 0.0];
        refused(f, "not all 0");
        let mut f = file.clone();
        f.distance_weights = vec![-1.0, 1.0];
        refused(f, "≥ 0");
        let mut f = file.clone();
        f.cluster_gap = Some(0.0);
        refused(f, "gap");
        let mut f = file.clone();
        f.outputs.pop();
        refused(f, "instances");
        let mut f = file.clone();
        f.input_features[1] = "dc_m".into();
        refused(f, "twice");
    }

    /// Format compatibility: every shipped model loads, and saving it again writes the
    /// same text line for line, except that a number may come back one ulp off (serde_json
    /// parses without its `float_roundtrip` feature; see `crate::model_file`).
    #[test]
    fn shipped_models_load_and_save_back_as_written() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let dir = tempfile::tempdir().unwrap();
        let mut seen = 0;
        for entry in std::fs::read_dir(&root).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_str().unwrap().to_string();
            // Only the kinds `AnyModel` reads: speed laws, scenario classifiers, PCA files
            // and training reports are other kinds (or none), with their own tests.
            if !name.ends_with(".json") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let kind = Header::parse::<ModelError>(&text, &name).map(|h| h.kind);
            if !kind.is_ok_and(|k| {
                [
                    KIND_SEDS,
                    KIND_ANN,
                    KIND_ELMAN,
                    KIND_INSTANCE,
                    crate::learn::context::KIND,
                ]
                .contains(&k.as_str())
            }) {
                continue;
            }
            let out = dir.path().join(&name);
            match AnyModel::load(&path).unwrap_or_else(|e| panic!("{e}")) {
                AnyModel::Seds(m) => m.save(&out).unwrap(),
                AnyModel::Ann(m) => m.save(&out).unwrap(),
                AnyModel::Elman(m) => m.save(&out).unwrap(),
                AnyModel::Instance(m) => m.save(&out).unwrap(),
                AnyModel::ContextSet(m) => m.save(&out).unwrap(),
            }
            let (was, now) = (
                std::fs::read_to_string(&path).unwrap(),
                std::fs::read_to_string(&out).unwrap(),
            );
            assert_eq!(was.lines().count(), now.lines().count(), "{name}");
            for (a, b) in was.lines().zip(now.lines()) {
                if a == b {
                    continue;
                }
                // `<indent>[<key>: ]<number>[,]`, the same but for the last digits.
                let split = |l: &str| {
                    let at = l.rfind(' ').unwrap() + 1;
                    let (head, number) = l.split_at(at);
                    let number = number.trim_end_matches(',');
                    (
                        head.to_string(),
                        l.ends_with(','),
                        number.parse::<f64>().unwrap(),
                    )
                };
                let ((ha, ca, x), (hb, cb, y)) = (split(a), split(b));
                let ulps = (x.to_bits() as i64 - y.to_bits() as i64).abs();
                assert!(
                    ha == hb && ca == cb && ulps <= 1,
                    "{name}: {a:?} became {b:?}"
                );
            }
            seen += 1;
        }
        assert_eq!(
            seen, 20,
            "three behaviors, each as a system and as a network, the corridor system improved \
             by RL, the escape network, corridor following and avoidance as Elman networks \
             and as networks on principal components, the two monolithic models, the three \
             scenario networks and the three context sets"
        );
    }

    fn ann_example() -> AnnFile {
        // I = 2, H = 3, O = 1.
        let ann = Ann::new(
            &[0.5, -1.0, 0.25, 2.0, 0.1, -0.3, -0.7, 0.4, 0.9],
            &[1.5, -0.5, 0.3, 0.2],
            vec![1.0, -2.0],
            vec![2.0, 0.5],
            vec![10.0],
            vec![3.0],
        )
        .unwrap();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        AnnFile::from_ann(&ann, &names(&["beta_rad", "alpha_rad"]), &names(&["omega"])).unwrap()
    }

    #[test]
    fn ann_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ann.json");
        let m = ann_example();
        m.save(&path).unwrap();
        let back = AnnFile::load(&path).unwrap();
        assert_eq!(back, m);
        let ann = back.to_ann().unwrap();
        assert_eq!((ann.n_inputs(), ann.n_hidden(), ann.n_outputs()), (2, 3, 1));
        assert_eq!(ann.hidden_layer()[3..6], [2.0, 0.1, -0.3]);
        // Either kind through the dispatcher.
        assert_eq!(AnyModel::load(&path).unwrap(), AnyModel::Ann(m));
        let seds = dir.path().join("seds.json");
        example().save(&seds).unwrap();
        assert_eq!(AnyModel::load(&seds).unwrap(), AnyModel::Seds(example()));
    }

    /// The refusal by the ANN loader and by the dispatcher.
    fn ann_refused(edit: impl FnOnce(&mut serde_json::Value)) -> (String, String) {
        let mut j = serde_json::to_value(ann_example()).unwrap();
        edit(&mut j);
        let text = serde_json::to_string(&j).unwrap();
        let e = AnnFile::from_json(&text, "ann.json")
            .unwrap_err()
            .to_string();
        let any = AnyModel::from_json(&text, "ann.json")
            .unwrap_err()
            .to_string();
        (e, any)
    }

    /// An edit of a file's JSON.
    type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;

    #[test]
    fn ann_files_are_refused_with_their_reason() {
        use serde_json::json;
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|j| j["format_version"] = json!(7)),
                "ann.json: format_version: 7 is not supported",
            ),
            (
                Box::new(|j| j["kind"] = json!("svm")),
                "ann.json: kind: \"svm\" is not supported",
            ),
            (
                Box::new(|j| j["hidden_layer"][1] = json!([1.0, 2.0])),
                "hidden_layer[1]: expected 3 values, got 2",
            ),
            (
                Box::new(|j| j["output_layer"][0] = json!([1.0, 2.0, 3.0])),
                "output_layer[0]: expected 4 values, got 3",
            ),
            (
                Box::new(|j| j["output_features"] = json!(["omega", "v"])),
                "output_standardisation.mean: expected 2 values, got 1",
            ),
            (
                Box::new(|j| j["output_layer"] = json!([])),
                "output_layer rows: expected 1 values, got 0",
            ),
            (
                Box::new(|j| j["input_standardisation"]["mean"] = json!([0.0])),
                "input_standardisation.mean: expected 2 values, got 1",
            ),
            (
                Box::new(|j| j["output_standardisation"]["std"] = json!([0.0])),
                "output_standardisation.std[0] must be positive",
            ),
            (
                Box::new(|j| j["hidden_layer"][2][0] = json!(null)),
                "ann.json: hidden_layer[2][0]: invalid type: null",
            ),
            (
                Box::new(|j| j["input_features"] = json!(["beta_rad", "omega"])),
                "feature name \"omega\" appears twice",
            ),
            (
                Box::new(|j| j["hidden_layer"] = json!([])),
                "hidden_layer has 0 rows",
            ),
            (Box::new(|j| j["extra"] = json!(1)), "unknown field `extra`"),
        ];
        for (edit, reason) in cases {
            let (e, any) = ann_refused(edit);
            assert!(e.contains(reason), "{e:?} lacks {reason:?}");
            assert!(any.contains(reason), "dispatcher: {any:?} lacks {reason:?}");
        }
        // A NaN in memory is named by validate; a SEDS file is refused by the ANN loader.
        let mut m = ann_example();
        m.output_layer[0][1] = f64::NAN;
        assert_eq!(
            m.validate().unwrap_err().to_string(),
            "output_layer[0] is not finite"
        );
        let seds = serde_json::to_string(&example()).unwrap();
        assert!(matches!(
            AnnFile::from_json(&seds, "m.json"),
            Err(ModelFileError::Kind {
                expected: KIND_ANN,
                ..
            })
        ));
        let e = AnyModel::from_json(&seds.replace(KIND_SEDS, "gp"), "m.json").unwrap_err();
        assert_eq!(
            e.to_string(),
            "m.json: kind: \"gp\" is not supported (expected seds_dynamical_system, ann, elman, instance or context_set)"
        );
        let text = serde_json::to_string(&ann_example()).unwrap();
        assert!(ModelFile::from_json(&text, "m.json").is_err());
    }

    fn elman_example() -> ElmanFile {
        // I = 2, H = 2, O = 1, L = 5: hidden rows of 2 + 2 + 1.
        let net = Elman::new(
            &[0.5, -1.0, 0.3, -0.2, 0.25, 2.0, 0.1, 0.05, 0.4, -0.3],
            &[1.5, -0.5, 0.2],
            vec![1.0, -2.0],
            vec![2.0, 0.5],
            vec![10.0],
            vec![3.0],
            5,
        )
        .unwrap();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let mut f = ElmanFile::from_elman(
            &net,
            &names(&["sin_theta_safe", "cos_theta_min_over_dmin_per_m"]),
            &names(&["omega_rad_s"]),
        )
        .unwrap();
        f.input_range = Some(InputRange {
            min: vec![-1.0, 0.0],
            max: vec![1.0, 3.0],
        });
        f.sequence_length_cv = vec![SequenceLengthPoint {
            sequence_length: 5,
            hidden: 2,
            cv_nmse: 0.5,
            fold_nmse: vec![0.4, 0.6],
        }];
        f
    }

    #[test]
    fn elman_round_trip_is_exact_and_dispatches_by_kind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rnn.json");
        let m = elman_example();
        m.save(&path).unwrap();
        let back = ElmanFile::load(&path).unwrap();
        assert_eq!(back, m);
        let net = back.to_elman().unwrap();
        assert_eq!(
            (
                net.n_inputs(),
                net.n_hidden(),
                net.n_outputs(),
                net.sequence_length()
            ),
            (2, 2, 1, 5)
        );
        assert_eq!(net.hidden_layer()[5..10], [2.0, 0.1, 0.05, 0.4, -0.3]);
        assert_eq!(AnyModel::load(&path).unwrap(), AnyModel::Elman(m));
    }

    #[test]
    fn elman_files_are_refused_with_their_reason() {
        use serde_json::json;
        let refused = |edit: Box<dyn FnOnce(&mut serde_json::Value)>| {
            let mut j = serde_json::to_value(elman_example()).unwrap();
            edit(&mut j);
            let text = serde_json::to_string(&j).unwrap();
            let e = ElmanFile::from_json(&text, "rnn.json")
                .unwrap_err()
                .to_string();
            let any = AnyModel::from_json(&text, "rnn.json")
                .unwrap_err()
                .to_string();
            (e, any)
        };
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|j| j["format_version"] = json!(2)),
                "rnn.json: format_version: 2 is not supported",
            ),
            (
                Box::new(|j| j["kind"] = json!("lstm")),
                "rnn.json: kind: \"lstm\" is not supported",
            ),
            // An ANN-width hidden row (no context weights).
            (
                Box::new(|j| j["hidden_layer"][1] = json!([1.0, 2.0, 3.0])),
                "hidden_layer[1]: expected 5 values, got 3",
            ),
            (
                Box::new(|j| j["output_layer"][0] = json!([1.0, 2.0])),
                "output_layer[0]: expected 3 values, got 2",
            ),
            (
                Box::new(|j| j["input_features"] = json!(["sin_theta_safe"])),
                "input_standardisation.mean: expected 1 values, got 2",
            ),
            (
                Box::new(|j| j["sequence_length"] = json!(0)),
                "sequence_length 0 must be 1..=32",
            ),
            (
                Box::new(|j| j["sequence_length"] = json!(40)),
                "sequence_length 40 must be 1..=32",
            ),
            (
                Box::new(|j| j["sequence_length"] = json!(-3)),
                "rnn.json: sequence_length: invalid value",
            ),
            (
                Box::new(|j| j["hidden_layer"][0][3] = json!(null)),
                "rnn.json: hidden_layer[0][3]: invalid type: null",
            ),
            (
                Box::new(|j| j["output_standardisation"]["std"] = json!([-1.0])),
                "output_standardisation.std[0] must be positive",
            ),
            (
                Box::new(|j| j["input_range"]["min"] = json!([2.0, 0.0])),
                "input_range: min[0] = 2 exceeds max[0] = 1",
            ),
            (
                Box::new(|j| j["sequence_length_cv"][0]["sequence_length"] = json!(99)),
                "sequence_length_cv[0].sequence_length 99 must be 1..=32",
            ),
            (
                Box::new(|j| j["hidden_layer"] = json!([])),
                "hidden_layer has 0 rows",
            ),
            (
                Box::new(|j| j["context"] = json!(1)),
                "unknown field `context`",
            ),
            (
                Box::new(|j| j["sequence_length_cv"][0]["folds"] = json!(2)),
                "unknown field `folds`",
            ),
        ];
        for (edit, reason) in cases {
            let (e, any) = refused(edit);
            assert!(e.contains(reason), "{e:?} lacks {reason:?}");
            assert!(any.contains(reason), "dispatcher: {any:?} lacks {reason:?}");
        }
        // A NaN in memory is named by validate; an ANN file is refused by the Elman loader
        // and an Elman file by the ANN loader.
        let mut m = elman_example();
        m.hidden_layer[1][2] = f64::NAN;
        assert_eq!(
            m.validate().unwrap_err().to_string(),
            "hidden_layer[1] is not finite"
        );
        let ann = serde_json::to_string(&ann_example()).unwrap();
        assert!(matches!(
            ElmanFile::from_json(&ann, "m.json"),
            Err(ModelFileError::Kind {
                expected: KIND_ELMAN,
                ..
            })
        ));
        let rnn = serde_json::to_string(&elman_example()).unwrap();
        assert!(matches!(
            AnnFile::from_json(&rnn, "m.json"),
            Err(ModelFileError::Kind { .. })
        ));
    }
}
