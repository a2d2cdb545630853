//! The probabilistic neural network (Specht 1990; thesis §5.1.1): a Parzen-window density
//! per class, P(c | x) ∝ π_c · (1/n_c) Σ_{i∈c} exp(−‖x − x_i‖² / 2σ²) with π_c = n_c/n, i.e.
//! ∝ Σ_{i∈c} exp(…). The spread σ is in standardised units; `train scenario` picks it by
//! cross-validation by trajectory over 0.1…1.0 (the thesis's range; 0.5 there). Sums in
//! log space (log-sum-exp per class), so far rows do not underflow to a uniform answer.
//! A prediction costs one distance per stored row (O(n·d)) and allocates nothing.

use serde::{Deserialize, Serialize};

use super::{check_vec, softmax_in_place, Classifier, ClassifyError, Data, CLASSES};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pnn {
    pub spread: f64,
    pub d: usize,
    /// Training rows, row-major.
    pub x: Vec<f64>,
    pub y: Vec<usize>,
}

impl Pnn {
    pub fn fit(data: &Data, spread: f64) -> Self {
        Self {
            spread,
            d: data.d,
            x: data.x.clone(),
            y: data.y.clone(),
        }
    }

    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        if self.d != d {
            return Err(ClassifyError::Dimension {
                what: "pnn.d".into(),
                expected: d,
                got: self.d,
            });
        }
        if !(self.spread > 0.0 && self.spread.is_finite()) {
            return Err(ClassifyError::Invalid(format!(
                "pnn.spread: {} must be a positive number",
                self.spread
            )));
        }
        check_vec("pnn.x", &self.x, self.y.len() * d)?;
        if self.y.is_empty() || self.y.iter().any(|&c| c >= CLASSES) {
            return Err(ClassifyError::Invalid(format!(
                "pnn.y: needs rows, each class below {CLASSES}"
            )));
        }
        Ok(())
    }
}

impl Classifier for Pnn {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        let k = -0.5 / (self.spread * self.spread);
        let mut max = [f64::NEG_INFINITY; CLASSES];
        let dist = |i: usize| -> f64 {
            let row = &self.x[i * self.d..(i + 1) * self.d];
            row.iter()
                .zip(x)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
        };
        for (i, &c) in self.y.iter().enumerate() {
            max[c] = max[c].max(k * dist(i));
        }
        let mut sum = [0.0; CLASSES];
        for (i, &c) in self.y.iter().enumerate() {
            sum[c] += (k * dist(i) - max[c]).exp();
        }
        for c in 0..CLASSES {
            p[c] = if sum[c] > 0.0 {
                max[c] + sum[c].ln()
            } else {
                f64::NEG_INFINITY
            };
        }
        softmax_in_place(p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the kernel sums computed directly (no log-space), within 1e-12.
    #[test]
    fn posterior_is_the_ratio_of_kernel_sums() {
        let data = Data {
            d: 2,
            x: vec![0.0, 0.0, 1.0, 0.0, 3.0, 3.0, 2.5, 3.5, -2.0, 1.0],
            y: vec![0, 0, 1, 1, 2],
            group: vec![0; 5],
        };
        let pnn = Pnn::fit(&data, 0.8);
        let x = [1.0, 1.5];
        let mut direct = [0.0; CLASSES];
        for i in 0..5 {
            let d2 = (data.x[2 * i] - x[0]).powi(2) + (data.x[2 * i + 1] - x[1]).powi(2);
            direct[data.y[i]] += (-d2 / (2.0 * 0.64)).exp();
        }
        let s: f64 = direct.iter().sum();
        let mut p = [0.0; CLASSES];
        pnn.predict_proba(&x, &mut p);
        for c in 0..CLASSES {
            assert!((p[c] - direct[c] / s).abs() < 1e-12, "{p:?} {direct:?}");
        }
    }
}
