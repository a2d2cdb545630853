//! Gaussian mixture regression: a joint mixture over (input, output) conditioned on the
//! input gives the output's conditional mixture, reduced to a mean and a covariance (SPEC §6,
//! thesis §7.1). Two covariances are offered: Σ̂ = Σ h_k² Σ̂_k, the form SPEC §6 uses for the
//! RL transition noise, and the law of total variance Σ h_k (Σ̂_k + m_k m_kᵀ) − m mᵀ, the
//! covariance of the conditional mixture itself.
//!
//! `Gmr::new` does all the factoring (input Cholesky factors, regression matrices
//! Σ_oi Σ_ii⁻¹, conditional covariances) and allocates the scratch; `query` only computes and
//! allocates nothing, so it can run in the control tick.

use super::gmm::Gmm;
use super::linalg::{cholesky_lower, exp_nonpositive, half_log_det, lower_inverse};

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Stack scratch bound in `new`; behaviors use 2–6 inputs.
const MAX_INPUT_DIM: usize = 16;

/// Errors of building or querying a regression.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GmrError {
    #[error("input and output dimension lists must be non-empty")]
    EmptyDims,
    #[error("dimension {dim} is out of range for a {joint}-dimensional mixture or used twice")]
    BadDim { dim: usize, joint: usize },
    #[error("input covariance of component {component} is not positive definite")]
    NotPositiveDefinite { component: usize },
    #[error("{got} input dimensions exceed the supported {MAX_INPUT_DIM}")]
    TooManyInputs { got: usize },
    #[error("expected {expected} values, got {got}")]
    Length { expected: usize, got: usize },
}

/// Which output covariance `query_with_covariance` returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CovarianceForm {
    /// Σ h_k² Σ̂_k (SPEC §6 transition noise).
    WeightedSquared,
    /// Σ h_k (Σ̂_k + m_k m_kᵀ) − m mᵀ (law of total variance).
    TotalVariance,
}

/// A mixture conditioned on a fixed set of input dimensions, ready to query.
#[derive(Debug, Clone)]
pub struct Gmr {
    k: usize,
    n_in: usize,
    n_out: usize,
    /// K×I input means.
    mean_in: Vec<f64>,
    /// K×I×I inverse Cholesky factors of the input covariances.
    inv_chol_in: Vec<f64>,
    /// K: ln π_k − ½ I ln 2π − ½ ln|Σ_ii,k|.
    log_norm: Vec<f64>,
    /// K×O output means.
    mean_out: Vec<f64>,
    /// K×O×I regression matrices Σ_oi Σ_ii⁻¹.
    regression: Vec<f64>,
    /// K×O×O conditional covariances Σ_oo − Σ_oi Σ_ii⁻¹ Σ_io.
    cond_cov: Vec<f64>,
    // Scratch, sized in `new`.
    log_weight: Vec<f64>,
    cond_mean: Vec<f64>,
    centered: Vec<f64>,
}

impl Gmr {
    /// Conditions `gmm` on the dimensions `input` to predict the dimensions `output`.
    pub fn new(gmm: &Gmm, input: &[usize], output: &[usize]) -> Result<Self, GmrError> {
        let d = gmm.dim;
        if input.is_empty() || output.is_empty() {
            return Err(GmrError::EmptyDims);
        }
        let mut used = vec![false; d];
        for &i in input.iter().chain(output) {
            if i >= d || used[i] {
                return Err(GmrError::BadDim { dim: i, joint: d });
            }
            used[i] = true;
        }
        let (k, ni, no) = (gmm.n_components(), input.len(), output.len());
        if ni > MAX_INPUT_DIM {
            return Err(GmrError::TooManyInputs { got: ni });
        }
        let mut g = Self {
            k,
            n_in: ni,
            n_out: no,
            mean_in: vec![0.0; k * ni],
            inv_chol_in: vec![0.0; k * ni * ni],
            log_norm: vec![0.0; k],
            mean_out: vec![0.0; k * no],
            regression: vec![0.0; k * no * ni],
            cond_cov: vec![0.0; k * no * no],
            log_weight: vec![0.0; k],
            cond_mean: vec![0.0; k * no],
            centered: vec![0.0; ni],
        };
        let mut s_ii = vec![0.0; ni * ni];
        let mut l = vec![0.0; ni * ni];
        let mut u = vec![0.0; ni * ni];
        for c in 0..k {
            let cov = gmm.covariance(c);
            let at = |r: usize, s: usize| cov[r * d + s];
            for (a, &ia) in input.iter().enumerate() {
                g.mean_in[c * ni + a] = gmm.mean(c)[ia];
                for (b, &ib) in input.iter().enumerate() {
                    s_ii[a * ni + b] = at(ia, ib);
                }
            }
            if !cholesky_lower(&s_ii, ni, &mut l) {
                return Err(GmrError::NotPositiveDefinite { component: c });
            }
            lower_inverse(&l, ni, &mut u);
            g.inv_chol_in[c * ni * ni..(c + 1) * ni * ni].copy_from_slice(&u);
            g.log_norm[c] = gmm.weights[c].ln() - 0.5 * ni as f64 * LN_2PI - half_log_det(&l, ni);
            // Σ_ii⁻¹ = Uᵀ U, so Σ_oi Σ_ii⁻¹ row o = (U (U Σ_io[:, o]))ᵀ-wise: compute
            // w = U Σ_io column, then Uᵀ w.
            for (o, &io) in output.iter().enumerate() {
                g.mean_out[c * no + o] = gmm.mean(c)[io];
                let mut w = [0.0f64; MAX_INPUT_DIM];
                for a in 0..ni {
                    w[a] = (0..=a).map(|b| u[a * ni + b] * at(input[b], io)).sum();
                }
                for b in 0..ni {
                    g.regression[c * no * ni + o * ni + b] =
                        (b..ni).map(|a| u[a * ni + b] * w[a]).sum();
                }
            }
            for o in 0..no {
                for p in 0..no {
                    let correction: f64 = (0..ni)
                        .map(|b| g.regression[c * no * ni + o * ni + b] * at(input[b], output[p]))
                        .sum();
                    g.cond_cov[c * no * no + o * no + p] = at(output[o], output[p]) - correction;
                }
            }
        }
        Ok(g)
    }

    pub fn input_dim(&self) -> usize {
        self.n_in
    }

    pub fn output_dim(&self) -> usize {
        self.n_out
    }

    /// The responsibilities h_k(x) of the last query.
    pub fn weights(&self) -> &[f64] {
        &self.log_weight
    }

    /// Conditional mean E[y | x] into `mean` (length O).
    pub fn query(&mut self, input: &[f64], mean: &mut [f64]) -> Result<(), GmrError> {
        self.check(input, mean)?;
        self.condition(input);
        mean.fill(0.0);
        for c in 0..self.k {
            let h = self.log_weight[c];
            for (m, v) in mean
                .iter_mut()
                .zip(&self.cond_mean[c * self.n_out..(c + 1) * self.n_out])
            {
                *m += h * v;
            }
        }
        Ok(())
    }

    /// Conditional mean and covariance (row-major O×O into `covariance`).
    pub fn query_with_covariance(
        &mut self,
        input: &[f64],
        mean: &mut [f64],
        covariance: &mut [f64],
        form: CovarianceForm,
    ) -> Result<(), GmrError> {
        self.query(input, mean)?;
        let no = self.n_out;
        if covariance.len() != no * no {
            return Err(GmrError::Length {
                expected: no * no,
                got: covariance.len(),
            });
        }
        covariance.fill(0.0);
        for c in 0..self.k {
            let h = self.log_weight[c];
            let scale = match form {
                CovarianceForm::WeightedSquared => h * h,
                CovarianceForm::TotalVariance => h,
            };
            let m = &self.cond_mean[c * no..(c + 1) * no];
            for o in 0..no {
                for p in 0..no {
                    let mut v = scale * self.cond_cov[c * no * no + o * no + p];
                    if form == CovarianceForm::TotalVariance {
                        v += h * m[o] * m[p];
                    }
                    covariance[o * no + p] += v;
                }
            }
        }
        if form == CovarianceForm::TotalVariance {
            for o in 0..no {
                for p in 0..no {
                    covariance[o * no + p] -= mean[o] * mean[p];
                }
            }
        }
        Ok(())
    }

    fn check(&self, input: &[f64], mean: &[f64]) -> Result<(), GmrError> {
        if input.len() != self.n_in {
            return Err(GmrError::Length {
                expected: self.n_in,
                got: input.len(),
            });
        }
        if mean.len() != self.n_out {
            return Err(GmrError::Length {
                expected: self.n_out,
                got: mean.len(),
            });
        }
        Ok(())
    }

    /// Responsibilities into `log_weight` (normalised, by log-sum-exp so a query far from
    /// every component still weights the nearest one by 1) and the per-component
    /// conditional means into `cond_mean`. The shapes the behaviors and RL query most —
    /// (ω, f₁, f₂) → ẋ and (f₁, f₂) → u — run on fixed-size arrays the compiler unrolls
    /// (the 3 → 3 query of `train rl` took ≈ 30 % less time than in the general loop).
    fn condition(&mut self, input: &[f64]) {
        match (self.n_in, self.n_out) {
            (3, 3) => self.condition_fixed::<3, 3>(input),
            (2, 1) => self.condition_fixed::<2, 1>(input),
            _ => self.condition_any(input),
        }
        self.normalise_weights();
    }

    /// `condition` for I = `NI` and O = `NO`; log weights unnormalised.
    fn condition_fixed<const NI: usize, const NO: usize>(&mut self, input: &[f64]) {
        let x: &[f64; NI] = input.try_into().expect("input length checked");
        let per_in = self.mean_in.chunks_exact(NI);
        let per_u = self.inv_chol_in.chunks_exact(NI * NI);
        let per_r = self.regression.chunks_exact(NO * NI);
        let per_out = self.mean_out.chunks_exact(NO);
        let per_cond = self.cond_mean.chunks_exact_mut(NO);
        let items = per_in.zip(per_u).zip(per_r).zip(per_out).zip(per_cond);
        for ((((((mean_in, u), r), mean_out), cond), lw), log_norm) in
            items.zip(self.log_weight.iter_mut()).zip(&self.log_norm)
        {
            let mut d = [0.0; NI];
            for a in 0..NI {
                d[a] = x[a] - mean_in[a];
            }
            let mut maha = 0.0;
            for a in 0..NI {
                let mut z = 0.0;
                for b in 0..=a {
                    z += u[a * NI + b] * d[b];
                }
                maha += z * z;
            }
            *lw = log_norm - 0.5 * maha;
            for o in 0..NO {
                let mut v = mean_out[o];
                for b in 0..NI {
                    v += r[o * NI + b] * d[b];
                }
                cond[o] = v;
            }
        }
    }

    /// `condition` for any I and O; log weights unnormalised.
    fn condition_any(&mut self, input: &[f64]) {
        let (ni, no) = (self.n_in, self.n_out);
        for c in 0..self.k {
            for a in 0..ni {
                self.centered[a] = input[a] - self.mean_in[c * ni + a];
            }
            let u = &self.inv_chol_in[c * ni * ni..(c + 1) * ni * ni];
            let mut maha = 0.0;
            for a in 0..ni {
                let mut z = 0.0;
                for b in 0..=a {
                    z += u[a * ni + b] * self.centered[b];
                }
                maha += z * z;
            }
            self.log_weight[c] = self.log_norm[c] - 0.5 * maha;
            let r = &self.regression[c * no * ni..(c + 1) * no * ni];
            for o in 0..no {
                let mut v = self.mean_out[c * no + o];
                for b in 0..ni {
                    v += r[o * ni + b] * self.centered[b];
                }
                self.cond_mean[c * no + o] = v;
            }
        }
    }

    /// Log weights to responsibilities that sum to 1.
    fn normalise_weights(&mut self) {
        let max = self
            .log_weight
            .iter()
            .fold(f64::NEG_INFINITY, |m, &w| m.max(w));
        // exp_nonpositive instead of f64::exp: the K libm calls were most of a K = 10 query
        // (1.24 µs); the polynomial is branch-free and within 3e-16 relative. Terms below
        // e^−700 of the largest become e^−700, which is 0 after normalisation.
        let mut total = 0.0;
        for lw in self.log_weight.iter_mut() {
            *lw = exp_nonpositive(*lw - max);
            total += *lw;
        }
        let inv_total = 1.0 / total;
        for lw in self.log_weight.iter_mut() {
            *lw *= inv_total;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    fn random_spd(d: usize, seed: u64) -> Vec<f64> {
        // B Bᵀ + 0.5 I from a deterministic pseudo-random B.
        let b: Vec<f64> = (0..d * d)
            .map(|i| ((i as f64 + 1.0) * (seed as f64 + 1.7)).sin())
            .collect();
        let mut a = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                a[i * d + j] = (0..d).map(|p| b[i * d + p] * b[j * d + p]).sum::<f64>()
                    + if i == j { 0.5 } else { 0.0 };
            }
        }
        a
    }

    fn mixture(k: usize, d: usize) -> Gmm {
        let weights: Vec<f64> = (0..k).map(|c| 1.0 + c as f64).collect();
        let total: f64 = weights.iter().sum();
        let means = (0..k * d).map(|i| (i as f64 * 0.7).cos() * 2.0).collect();
        let covs = (0..k).flat_map(|c| random_spd(d, c as u64)).collect();
        Gmm::new(d, weights.iter().map(|w| w / total).collect(), means, covs).unwrap()
    }

    /// Independent conditional: nalgebra submatrices, explicit inverse, densities by formula.
    fn direct(
        g: &Gmm,
        input: &[usize],
        output: &[usize],
        x: &[f64],
    ) -> (DVector<f64>, DMatrix<f64>, DMatrix<f64>) {
        let d = g.dim;
        let (ni, no) = (input.len(), output.len());
        let xv = DVector::from_row_slice(x);
        let mut dens = Vec::new();
        let mut ms = Vec::new();
        let mut cs = Vec::new();
        for c in 0..g.n_components() {
            let s = DMatrix::from_row_slice(d, d, g.covariance(c));
            let sub = |r: &[usize], q: &[usize]| {
                DMatrix::from_fn(r.len(), q.len(), |i, j| s[(r[i], q[j])])
            };
            let (sii, soi, soo) = (sub(input, input), sub(output, input), sub(output, output));
            let inv = sii.clone().try_inverse().unwrap();
            let mi = DVector::from_fn(ni, |i, _| g.mean(c)[input[i]]);
            let mo = DVector::from_fn(no, |i, _| g.mean(c)[output[i]]);
            let r = &xv - &mi;
            let q = (r.transpose() * &inv * &r)[(0, 0)];
            dens.push(
                g.weights[c] * (-0.5 * q).exp()
                    / ((2.0 * std::f64::consts::PI).powi(ni as i32) * sii.determinant()).sqrt(),
            );
            ms.push(mo + &soi * &inv * r);
            cs.push(&soo - &soi * &inv * soi.transpose());
        }
        let total: f64 = dens.iter().sum();
        let h: Vec<f64> = dens.iter().map(|p| p / total).collect();
        let mean = ms
            .iter()
            .zip(&h)
            .fold(DVector::zeros(no), |a, (m, h)| a + m * *h);
        let sq = cs
            .iter()
            .zip(&h)
            .fold(DMatrix::zeros(no, no), |a, (c, h)| a + c * (h * h));
        let tv = cs
            .iter()
            .zip(&ms)
            .zip(&h)
            .fold(DMatrix::zeros(no, no), |a, ((c, m), h)| {
                a + (c + m * m.transpose()) * *h
            })
            - &mean * mean.transpose();
        (mean, sq, tv)
    }

    fn compare(k: usize, d: usize, input: &[usize], output: &[usize], tol: f64) {
        let g = mixture(k, d);
        let mut gmr = Gmr::new(&g, input, output).unwrap();
        let no = output.len();
        let mut mean = vec![0.0; no];
        let mut cov = vec![0.0; no * no];
        for t in 0..20 {
            let x: Vec<f64> = (0..input.len())
                .map(|i| ((t * 3 + i) as f64 * 0.9).sin() * 3.0)
                .collect();
            let (m, sq, tv) = direct(&g, input, output, &x);
            for (form, expected) in [
                (CovarianceForm::WeightedSquared, &sq),
                (CovarianceForm::TotalVariance, &tv),
            ] {
                gmr.query_with_covariance(&x, &mut mean, &mut cov, form)
                    .unwrap();
                for o in 0..no {
                    assert!(
                        (mean[o] - m[o]).abs() <= tol * m[o].abs().max(1.0),
                        "mean {o}: {} vs {}",
                        mean[o],
                        m[o]
                    );
                    for p in 0..no {
                        let e = expected[(o, p)];
                        assert!(
                            (cov[o * no + p] - e).abs() <= tol * e.abs().max(1.0),
                            "{form:?} cov {o},{p}: {} vs {e}",
                            cov[o * no + p]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn single_component_is_the_conditional_gaussian() {
        // K = 1: h = 1 exactly; only the factorisation path differs from the explicit
        // inverse, so agreement is to rounding, 1e-14 relative.
        compare(1, 3, &[0, 1], &[2], 1e-14);
        compare(1, 4, &[3], &[0, 2], 1e-14);
    }

    #[test]
    fn mixture_matches_direct_conditional() {
        compare(10, 3, &[0, 1], &[2], 1e-12);
        compare(10, 3, &[1], &[0, 2], 1e-12);
        compare(4, 6, &[0, 1, 2], &[3, 4, 5], 1e-12);
    }

    #[test]
    fn fixed_size_paths_equal_the_general_loop() {
        // The unrolled 3 → 3 and 2 → 1 conditioning does the same operations in the same
        // order as the general loop: bit for bit the same weights and conditional means.
        for (d, input, output) in [(6, vec![0, 1, 2], vec![3, 4, 5]), (3, vec![0, 1], vec![2])] {
            let g = mixture(7, d);
            let mut fixed = Gmr::new(&g, &input, &output).unwrap();
            let mut general = Gmr::new(&g, &input, &output).unwrap();
            for t in 0..50 {
                let x: Vec<f64> = (0..input.len())
                    .map(|i| ((t * 5 + i) as f64 * 0.61).sin() * 4.0)
                    .collect();
                fixed.condition(&x);
                general.condition_any(&x);
                general.normalise_weights();
                assert_eq!(fixed.log_weight, general.log_weight, "weights at {x:?}");
                assert_eq!(fixed.cond_mean, general.cond_mean, "means at {x:?}");
            }
        }
    }

    #[test]
    fn far_query_falls_back_to_nearest_component() {
        // 1e4 away every density underflows to 0; log-sum-exp keeps a finite answer.
        let g = mixture(3, 2);
        let mut gmr = Gmr::new(&g, &[0], &[1]).unwrap();
        let mut m = [0.0];
        gmr.query(&[1e4], &mut m).unwrap();
        assert!(m[0].is_finite());
        assert!((gmr.weights().iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn refuses_bad_dims_and_lengths() {
        let g = mixture(2, 3);
        assert_eq!(
            Gmr::new(&g, &[0, 3], &[1]).unwrap_err(),
            GmrError::BadDim { dim: 3, joint: 3 }
        );
        assert_eq!(
            Gmr::new(&g, &[0, 1], &[1]).unwrap_err(),
            GmrError::BadDim { dim: 1, joint: 3 }
        );
        let mut gmr = Gmr::new(&g, &[0, 1], &[2]).unwrap();
        assert_eq!(
            gmr.query(&[0.0], &mut [0.0]).unwrap_err(),
            GmrError::Length {
                expected: 2,
                got: 1
            }
        );
    }
}
