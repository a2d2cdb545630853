//! The run-time scenario stage (thesis §5.1, the pipeline's classification step): after the
//! features (and the PCA projection) of every perceived frame, the scenario classifier of
//! the behavior set gives the class probabilities, and the percept's label follows the most
//! probable class with hysteresis — a new label must win `hysteresis_frames` frames in a row
//! — so a single ambiguous frame at a corridor's mouth does not flicker the label (and the
//! behaviors chosen by it).
//!
//! The stage is built from the model file once ([`ScenarioStage::load`]: a bad file is
//! refused with its reason before the motors are enabled) and classifies without
//! allocating: the inputs are gathered into a buffer of the model's size, standardised in
//! place, and the classifier writes three probabilities. A NaN feature is read as 0, as the
//! training does.

use std::path::{Path, PathBuf};

use crate::learn::classify::{argmax, Classifier, ClassifierFile, Inputs, CLASSES};
use crate::model_file::VersionedModel;
use crate::perception::features::{Feature, FeatureVector};
use crate::perception::pca::Pca;
use crate::scenario::Scenario;

/// What the stage says about one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScenarioEstimate {
    /// The label after hysteresis.
    pub label: Scenario,
    /// This frame's most probable class.
    pub frame_label: Scenario,
    /// This frame's class probabilities, in [`Scenario::ALL`] order.
    pub p: [f64; CLASSES],
}

/// Why a scenario model could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioStageError {
    #[error("scenario model: {0}")]
    Model(#[from] crate::model_file::ModelFileError<crate::learn::classify::ClassifyError>),
    #[error("scenario model's PCA {path}: {source}")]
    Pca {
        path: PathBuf,
        source: crate::model_file::ModelFileError<crate::perception::pca::PcaError>,
    },
}

/// Where each input comes from.
#[derive(Debug, Clone)]
enum Source {
    Features(Vec<usize>),
    Components(Vec<usize>),
}

/// The classifier with its buffers and the hysteresis state.
#[derive(Debug, Clone)]
pub struct ScenarioStage {
    file: ClassifierFile,
    source: Source,
    pca: Option<Pca>,
    x: Vec<f64>,
    z: Vec<f64>,
    hysteresis_frames: u32,
    label: Option<Scenario>,
    candidate: Option<Scenario>,
    streak: u32,
}

impl ScenarioStage {
    /// Loads and checks the classifier `path` (and the PCA file it names).
    pub fn load(path: &Path, hysteresis_frames: u32) -> Result<Self, ScenarioStageError> {
        let file = ClassifierFile::load(path)?;
        let (source, pca) = match &file.inputs {
            Inputs::Features { names } => (
                Source::Features(
                    names
                        .iter()
                        .map(|n| Feature::from_name(n).expect("validated at load") as usize)
                        .collect(),
                ),
                None,
            ),
            Inputs::Pca {
                file: f,
                components,
            } => {
                let pca_path = path.parent().unwrap_or(Path::new(".")).join(f);
                let pca = Pca::load(&pca_path).map_err(|source| ScenarioStageError::Pca {
                    path: pca_path.clone(),
                    source,
                })?;
                if let Some(&c) = components.iter().find(|&&c| c >= pca.n_components()) {
                    return Err(ScenarioStageError::Model(
                        crate::model_file::ModelFileError::Invalid {
                            path: path.display().to_string(),
                            reason: crate::learn::classify::ClassifyError::Invalid(format!(
                                "inputs.components: {c} is beyond the {} components of {}",
                                pca.n_components(),
                                pca_path.display()
                            )),
                        },
                    ));
                }
                (Source::Components(components.clone()), Some(pca))
            }
        };
        let d = file.inputs.len();
        Ok(Self {
            file,
            source,
            pca,
            x: vec![0.0; d],
            z: vec![0.0; d],
            hysteresis_frames: hysteresis_frames.max(1),
            label: None,
            candidate: None,
            streak: 0,
        })
    }

    /// The PCA the pipeline must project each frame onto, and how many components (the
    /// largest index used + 1), when the model reads components.
    pub fn pca(&self) -> Option<(&Pca, usize)> {
        match (&self.source, &self.pca) {
            (Source::Components(c), Some(p)) => {
                Some((p, c.iter().copied().max().map_or(0, |m| m + 1)))
            }
            _ => None,
        }
    }

    /// The model file (inputs, method, report).
    pub fn file(&self) -> &ClassifierFile {
        &self.file
    }

    /// Forgets the hysteresis state (a new episode).
    pub fn reset(&mut self) {
        self.label = None;
        self.candidate = None;
        self.streak = 0;
    }

    /// Class probabilities of one frame, without hysteresis; allocates nothing.
    pub fn probabilities(
        &mut self,
        features: &FeatureVector,
        projection: &[f64],
    ) -> [f64; CLASSES] {
        match &self.source {
            Source::Features(idx) => {
                for (x, &i) in self.x.iter_mut().zip(idx) {
                    let v = features.0[i];
                    *x = if v.is_finite() { v } else { 0.0 };
                }
            }
            Source::Components(idx) => {
                for (x, &i) in self.x.iter_mut().zip(idx) {
                    *x = projection.get(i).copied().unwrap_or(0.0);
                }
            }
        }
        self.file.standardize.apply(&self.x, &mut self.z);
        let mut p = [0.0; CLASSES];
        self.file.model.predict_proba(&self.z, &mut p);
        p
    }

    /// Classifies one frame and updates the label (see the module doc); allocates nothing.
    pub fn classify(&mut self, features: &FeatureVector, projection: &[f64]) -> ScenarioEstimate {
        let p = self.probabilities(features, projection);
        let frame_label = Scenario::ALL[argmax(&p)];
        match self.label {
            None => self.label = Some(frame_label),
            Some(l) if l == frame_label => {
                self.candidate = None;
                self.streak = 0;
            }
            Some(_) => {
                if self.candidate == Some(frame_label) {
                    self.streak += 1;
                } else {
                    self.candidate = Some(frame_label);
                    self.streak = 1;
                }
                if self.streak >= self.hysteresis_frames {
                    self.label = Some(frame_label);
                    self.candidate = None;
                    self.streak = 0;
                }
            }
        }
        ScenarioEstimate {
            label: self.label.unwrap_or(frame_label),
            frame_label,
            p,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::classify::{nb::NaiveBayes, Data, Model, Standardize};

    /// A naive Bayes model on one feature (dmin_m): small → corridor, middle → open,
    /// large → cluttered.
    fn stage(dir: &Path, hysteresis: u32) -> ScenarioStage {
        let data = Data {
            d: 1,
            x: vec![0.0, 0.2, 5.0, 5.2, 10.0, 10.2],
            y: vec![0, 0, 1, 1, 2, 2],
            group: vec![0, 0, 1, 1, 2, 2],
        };
        let s = Standardize::fit(&data);
        let model = Model::Nb(NaiveBayes::fit(&s.transform(&data)));
        let file = ClassifierFile::new(
            Inputs::Features {
                names: vec!["sector_00_dmin_m".into()],
            },
            s,
            model,
            None,
        );
        let path = dir.join("s.json");
        file.save(&path).unwrap();
        ScenarioStage::load(&path, hysteresis).unwrap()
    }

    fn frame(v: f64) -> FeatureVector {
        let mut f = FeatureVector::default();
        f.set(Feature::from_name("sector_00_dmin_m").unwrap(), v);
        f
    }

    /// The label follows a new class only after it won `hysteresis_frames` frames in a
    /// row; a single other frame leaves it.
    #[test]
    fn the_label_changes_after_the_hysteresis_frames() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = stage(dir.path(), 3);
        let seq = [0.1, 0.1, 5.1, 0.1, 5.1, 5.1, 5.1, 10.1];
        let labels: Vec<Scenario> = seq
            .iter()
            .map(|&v| s.classify(&frame(v), &[]).label)
            .collect();
        use Scenario::*;
        assert_eq!(
            labels,
            vec![Corridor, Corridor, Corridor, Corridor, Corridor, Corridor, Open, Open]
        );
        let e = s.classify(&frame(10.1), &[]);
        assert_eq!(e.frame_label, Cluttered);
        assert!((e.p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let mut s1 = stage(dir.path(), 1);
        assert_eq!(s1.classify(&frame(0.1), &[]).label, Corridor);
        assert_eq!(s1.classify(&frame(10.1), &[]).label, Cluttered);
    }
}
