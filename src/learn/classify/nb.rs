//! Gaussian naive Bayes: per class a prior and an independent normal per input;
//! log P(c | x) ∝ log π_c − ½ Σ_j [ln(2π σ²_cj) + (x_j − μ_cj)²/σ²_cj]. Variances get a
//! floor of 1e-6 (of the standardised unit variance), so an input constant within one class
//! (a flag) does not give infinite evidence.

use serde::{Deserialize, Serialize};

use super::{check_vec, softmax_in_place, Classifier, ClassifyError, Data, CLASSES};

/// Variance floor (standardised units).
const MIN_VAR: f64 = 1e-6;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NaiveBayes {
    pub log_prior: [f64; CLASSES],
    /// `mean[c]`: d values.
    pub mean: Vec<Vec<f64>>,
    pub var: Vec<Vec<f64>>,
}

impl NaiveBayes {
    pub fn fit(data: &Data) -> Self {
        let d = data.d;
        let counts = data.class_counts();
        let mean = data.class_means();
        let mut var = vec![vec![0.0; d]; CLASSES];
        for i in 0..data.n() {
            let c = data.y[i];
            for ((s, v), m) in var[c].iter_mut().zip(data.row(i)).zip(&mean[c]) {
                *s += (v - m) * (v - m);
            }
        }
        for c in 0..CLASSES {
            var[c]
                .iter_mut()
                .for_each(|s| *s = (*s / counts[c].max(1) as f64).max(MIN_VAR));
        }
        let n = data.n() as f64;
        Self {
            log_prior: std::array::from_fn(|c| (counts[c] as f64 / n).ln()),
            mean,
            var,
        }
    }

    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        check_vec("nb.log_prior", &self.log_prior, CLASSES)?;
        if self.mean.len() != CLASSES || self.var.len() != CLASSES {
            return Err(ClassifyError::Invalid(format!(
                "nb: {CLASSES} classes of means and variances expected"
            )));
        }
        for c in 0..CLASSES {
            check_vec(&format!("nb.mean[{c}]"), &self.mean[c], d)?;
            check_vec(&format!("nb.var[{c}]"), &self.var[c], d)?;
            if self.var[c].iter().any(|v| !(*v > 0.0)) {
                return Err(ClassifyError::Invalid(format!(
                    "nb.var[{c}]: variances must be positive"
                )));
            }
        }
        Ok(())
    }
}

impl Classifier for NaiveBayes {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        const LN_2PI: f64 = 1.837_877_066_409_345_5;
        for c in 0..CLASSES {
            let mut l = self.log_prior[c];
            for ((v, m), s) in x.iter().zip(&self.mean[c]).zip(&self.var[c]) {
                l -= 0.5 * (LN_2PI + s.ln() + (v - m) * (v - m) / s);
            }
            p[c] = l;
        }
        softmax_in_place(p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One input, two rows a class: the posterior equals the closed form of the fitted
    /// normals (priors equal) within 1e-12.
    #[test]
    fn posterior_matches_the_closed_form() {
        let data = Data {
            d: 1,
            x: vec![0.0, 2.0, 4.0, 6.0, 10.0, 14.0],
            y: vec![0, 0, 1, 1, 2, 2],
            group: vec![0; 6],
        };
        let nb = NaiveBayes::fit(&data);
        // Class means 1, 5, 12; variances 1, 1, 4.
        let x = 3.0;
        let pdf = |m: f64, v: f64| {
            (-(x - m) * (x - m) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
        };
        let l = [pdf(1.0, 1.0), pdf(5.0, 1.0), pdf(12.0, 4.0)];
        let s: f64 = l.iter().sum();
        let mut p = [0.0; CLASSES];
        nb.predict_proba(&[x], &mut p);
        for c in 0..CLASSES {
            assert!((p[c] - l[c] / s).abs() < 1e-12, "{p:?}");
        }
    }
}
