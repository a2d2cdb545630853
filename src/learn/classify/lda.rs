//! Linear and quadratic discriminant analysis (thesis §6.5.3): Gaussian class densities with
//! one pooled covariance (LDA) or one per class (QDA); the score of class c is
//! ln π_c − ½ ln|Σ_c| − ½ (x − μ_c)ᵀ Σ_c⁻¹ (x − μ_c). Each covariance gets a ridge of
//! 10⁻⁴ · trace/d (of the standardised unit variances), so an input constant within a class
//! keeps it invertible. The precision matrices Σ_c⁻¹ are stored, so a prediction is one
//! quadratic form per class, O(d²), without a solve and without allocation.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::{check_vec, softmax_in_place, Classifier, ClassifyError, Data, CLASSES};

/// Ridge as a fraction of the mean variance.
const RIDGE: f64 = 1e-4;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Discriminant {
    pub d: usize,
    pub log_prior: [f64; CLASSES],
    pub mean: Vec<Vec<f64>>,
    /// Σ_c⁻¹ row-major (d × d) per class; all equal for LDA.
    pub precision: Vec<Vec<f64>>,
    /// ln|Σ_c| per class.
    pub log_det: [f64; CLASSES],
}

impl Discriminant {
    /// LDA with `quadratic == false`, QDA with `true`.
    pub fn fit(data: &Data, quadratic: bool) -> Self {
        let d = data.d;
        let counts = data.class_counts();
        let n = data.n() as f64;
        let mean = data.class_means();
        let mut cov = vec![DMatrix::<f64>::zeros(d, d); CLASSES];
        for i in 0..data.n() {
            let c = data.y[i];
            let r = data.row(i);
            for a in 0..d {
                let da = r[a] - mean[c][a];
                for b in 0..d {
                    cov[c][(a, b)] += da * (r[b] - mean[c][b]);
                }
            }
        }
        let covs: Vec<DMatrix<f64>> = if quadratic {
            (0..CLASSES)
                .map(|c| &cov[c] / (counts[c].max(2) - 1) as f64)
                .collect()
        } else {
            let pooled = cov.iter().fold(DMatrix::zeros(d, d), |acc, m| acc + m)
                / (data.n().max(CLASSES + 1) - CLASSES) as f64;
            vec![pooled; CLASSES]
        };
        let mut precision = Vec::with_capacity(CLASSES);
        let mut log_det = [0.0; CLASSES];
        for (c, s) in covs.into_iter().enumerate() {
            let ridge = RIDGE * (s.trace() / d as f64).max(1e-6);
            let s = s + DMatrix::identity(d, d) * ridge;
            let chol = s
                .clone()
                .cholesky()
                .expect("a covariance plus a positive ridge is positive definite");
            log_det[c] = 2.0 * chol.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
            let inv = chol.inverse();
            precision.push((0..d * d).map(|k| inv[(k / d, k % d)]).collect());
        }
        Self {
            d,
            log_prior: std::array::from_fn(|c| (counts[c] as f64 / n).ln()),
            mean,
            precision,
            log_det,
        }
    }

    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        if self.d != d || self.mean.len() != CLASSES || self.precision.len() != CLASSES {
            return Err(ClassifyError::Invalid(format!(
                "discriminant: {d} inputs and {CLASSES} classes of means and precisions expected"
            )));
        }
        check_vec("log_prior", &self.log_prior, CLASSES)?;
        check_vec("log_det", &self.log_det, CLASSES)?;
        for c in 0..CLASSES {
            check_vec(&format!("mean[{c}]"), &self.mean[c], d)?;
            check_vec(&format!("precision[{c}]"), &self.precision[c], d * d)?;
            let m = DMatrix::from_row_slice(d, d, &self.precision[c]);
            let symmetric = (0..d).all(|a| {
                (0..d).all(|b| (m[(a, b)] - m[(b, a)]).abs() <= 1e-9 * (1.0 + m[(a, b)].abs()))
            });
            if !symmetric || m.cholesky().is_none() {
                return Err(ClassifyError::Invalid(format!(
                    "precision[{c}]: must be symmetric positive definite"
                )));
            }
        }
        Ok(())
    }
}

impl Classifier for Discriminant {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        let d = self.d;
        for c in 0..CLASSES {
            let (m, prec) = (&self.mean[c], &self.precision[c]);
            let mut q = 0.0;
            for a in 0..d {
                let da = x[a] - m[a];
                let row = &prec[a * d..(a + 1) * d];
                let mut s = 0.0;
                for b in 0..d {
                    s += row[b] * (x[b] - m[b]);
                }
                q += da * s;
            }
            p[c] = self.log_prior[c] - 0.5 * self.log_det[c] - 0.5 * q;
        }
        softmax_in_place(p);
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_data::blobs;
    use super::*;

    /// QDA's scores equal the Gaussian log-densities computed with nalgebra's inverse and
    /// determinant of the fitted covariances (plus the same ridge), within 1e-9; LDA's
    /// precision is the same matrix for every class.
    #[test]
    fn qda_matches_gaussian_densities_and_lda_pools() {
        let data = blobs(3, 80, 2.0, 7);
        let q = Discriminant::fit(&data, true);
        let x = [0.3, -0.2, 1.1];
        let mut p = [0.0; CLASSES];
        q.predict_proba(&x, &mut p);
        let mut logs = [0.0; CLASSES];
        for c in 0..CLASSES {
            let rows: Vec<usize> = (0..data.n()).filter(|&i| data.y[i] == c).collect();
            let nc = rows.len() as f64;
            let mu: Vec<f64> = (0..3)
                .map(|j| rows.iter().map(|&i| data.row(i)[j]).sum::<f64>() / nc)
                .collect();
            let mut s = DMatrix::<f64>::zeros(3, 3);
            for &i in &rows {
                for a in 0..3 {
                    for b in 0..3 {
                        s[(a, b)] +=
                            (data.row(i)[a] - mu[a]) * (data.row(i)[b] - mu[b]) / (nc - 1.0);
                    }
                }
            }
            let ridge = RIDGE * s.trace() / 3.0;
            let s = s + DMatrix::identity(3, 3) * ridge;
            let dx = nalgebra::DVector::from_iterator(3, (0..3).map(|j| x[j] - mu[j]));
            let inv = s.clone().try_inverse().unwrap();
            logs[c] = (nc / data.n() as f64).ln()
                - 0.5 * s.determinant().ln()
                - 0.5 * (dx.transpose() * inv * &dx)[(0, 0)];
        }
        let mut expect = logs;
        softmax_in_place(&mut expect);
        for c in 0..CLASSES {
            assert!((p[c] - expect[c]).abs() < 1e-9, "{p:?} {expect:?}");
        }
        q.validate(3).unwrap();
        let l = Discriminant::fit(&data, false);
        assert_eq!(l.precision[0], l.precision[1]);
        assert_eq!(l.precision[1], l.precision[2]);
    }
}
