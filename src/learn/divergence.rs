//! Cauchy–Schwarz divergence between two Gaussian mixtures in closed form (SPEC §6, thesis
//! ch. 8: the stopping rule of reinforcement learning on the GMM compares successive
//! models with it). For p = Σ π_m N(μ_m, Σ_m) and q = Σ τ_k N(ν_k, Λ_k):
//!
//! D_CS(p, q) = −ln ∫pq + ½ ln ∫p² + ½ ln ∫q², with ∫pq = Σ_mk π_m τ_k N(μ_m; ν_k, Σ_m + Λ_k),
//!
//! because the product of two Gaussian densities integrates to a Gaussian density of the
//! difference of their means. The self terms of ∫p² include m = m', where
//! N(μ; μ, 2Σ) = |4πΣ|^(−1/2) (a public implementation uses |2πΣ|^(−1/2) there, which is
//! off by 2^(D/2) on the diagonal and makes D_CS(p, p) ≠ 0). Every sum is a log-sum-exp of
//! log densities, so mixtures far apart (∫pq ≈ e^(−1000)) still give a finite divergence.
//! D_CS ≥ 0 (Cauchy–Schwarz), = 0 iff p = q, symmetric, and invariant under any invertible
//! affine map of both mixtures (each integral scales by |det A|^(−1), which cancels).

use super::gmm::{log_sum_exp, Gmm, GmmError};
use super::linalg::{cholesky_lower, half_log_det, lower_inverse};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// ln ∫ p q dx of two mixtures of the same dimension.
pub fn log_overlap(p: &Gmm, q: &Gmm) -> Result<f64, GmmError> {
    let d = p.dim;
    if q.dim != d {
        return Err(GmmError::Shape { len: q.dim, dim: d });
    }
    let mut sum = vec![0.0; d * d];
    let mut l = vec![0.0; d * d];
    let mut u = vec![0.0; d * d];
    let mut r = vec![0.0; d];
    let mut terms = Vec::with_capacity(p.n_components() * q.n_components());
    for m in 0..p.n_components() {
        for k in 0..q.n_components() {
            for (s, (a, b)) in sum
                .iter_mut()
                .zip(p.covariance(m).iter().zip(q.covariance(k)))
            {
                *s = a + b;
            }
            if !cholesky_lower(&sum, d, &mut l) {
                return Err(GmmError::NotPositiveDefinite { component: m });
            }
            lower_inverse(&l, d, &mut u);
            for i in 0..d {
                r[i] = p.mean(m)[i] - q.mean(k)[i];
            }
            let mut maha = 0.0;
            for i in 0..d {
                let z: f64 = (0..=i).map(|j| u[i * d + j] * r[j]).sum();
                maha += z * z;
            }
            terms.push(
                p.weights[m].ln() + q.weights[k].ln()
                    - 0.5 * d as f64 * LN_2PI
                    - half_log_det(&l, d)
                    - 0.5 * maha,
            );
        }
    }
    Ok(log_sum_exp(&terms))
}

/// D_CS(p, q) ≥ 0 in nats.
pub fn cauchy_schwarz(p: &Gmm, q: &Gmm) -> Result<f64, GmmError> {
    let pq = log_overlap(p, q)?;
    let pp = log_overlap(p, p)?;
    let qq = log_overlap(q, q)?;
    // Rounding can leave −1e−16 for p = q; the divergence is non-negative by Cauchy–Schwarz.
    Ok((-pq + 0.5 * pp + 0.5 * qq).max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::gmm::sample;

    fn two_d(weights: &[f64], means: &[[f64; 2]], covs: &[[f64; 4]]) -> Gmm {
        Gmm::new(
            2,
            weights.to_vec(),
            means.iter().flatten().cloned().collect(),
            covs.iter().flatten().cloned().collect(),
        )
        .unwrap()
    }

    fn p() -> Gmm {
        two_d(
            &[0.3, 0.7],
            &[[0.0, 0.0], [2.0, 1.0]],
            &[[1.0, 0.3, 0.3, 0.5], [0.4, -0.1, -0.1, 0.8]],
        )
    }

    fn q() -> Gmm {
        two_d(
            &[0.5, 0.2, 0.3],
            &[[0.5, -0.5], [3.0, 2.0], [-1.0, 1.5]],
            &[
                [0.7, 0.0, 0.0, 0.7],
                [1.2, 0.5, 0.5, 0.9],
                [0.3, 0.1, 0.1, 0.6],
            ],
        )
    }

    /// The map x → A x + b applied to a mixture: μ → Aμ + b, Σ → AΣAᵀ.
    fn affine(g: &Gmm, a: [[f64; 2]; 2], b: [f64; 2]) -> Gmm {
        let mut means = Vec::new();
        let mut covs = Vec::new();
        for k in 0..g.n_components() {
            let m = g.mean(k);
            for i in 0..2 {
                means.push(a[i][0] * m[0] + a[i][1] * m[1] + b[i]);
            }
            let s = g.covariance(k);
            for i in 0..2 {
                for j in 0..2 {
                    let mut v = 0.0;
                    for p in 0..2 {
                        for q in 0..2 {
                            v += a[i][p] * s[p * 2 + q] * a[j][q];
                        }
                    }
                    covs.push(v);
                }
            }
        }
        Gmm::new(2, g.weights.clone(), means, covs).unwrap()
    }

    fn density(g: &Gmm, x: &[f64]) -> f64 {
        g.log_likelihood(x).unwrap().exp()
    }

    #[test]
    fn self_term_is_the_closed_form_determinant() {
        // One component: ∫p² = N(μ; μ, 2Σ) = |4πΣ|^(−1/2), in 1-D, 2-D and 3-D.
        let cases: [(usize, Vec<f64>); 3] = [
            (1, vec![0.37]),
            (2, vec![1.0, 0.3, 0.3, 0.5]),
            (3, vec![2.0, 0.2, -0.1, 0.2, 0.5, 0.05, -0.1, 0.05, 0.8]),
        ];
        for (d, cov) in cases {
            let det = nalgebra::DMatrix::from_row_slice(d, d, &cov)
                .scale(4.0 * std::f64::consts::PI)
                .determinant();
            let g = Gmm::new(d, vec![1.0], vec![0.7; d], cov).unwrap();
            let got = log_overlap(&g, &g).unwrap();
            assert!(
                (got - (-0.5 * det.ln())).abs() < 1e-12,
                "D = {d}: {got} vs {}",
                -0.5 * det.ln()
            );
        }
    }

    #[test]
    fn zero_for_itself_symmetric_and_affine_invariant() {
        let (p, q) = (p(), q());
        assert!(cauchy_schwarz(&p, &p).unwrap() < 1e-12);
        assert!(cauchy_schwarz(&q, &q).unwrap() < 1e-12);
        let pq = cauchy_schwarz(&p, &q).unwrap();
        let qp = cauchy_schwarz(&q, &p).unwrap();
        assert!(pq > 0.1, "distinct mixtures: {pq}");
        assert!((pq - qp).abs() < 1e-12 * pq, "{pq} vs {qp}");
        // Rotation, anisotropic scale and shear with a shift; |det A| = 5.2, not 1.
        let a = [[2.0, 0.8], [-0.5, 2.4]];
        let b = [10.0, -3.0];
        let mapped = cauchy_schwarz(&affine(&p, a, b), &affine(&q, a, b)).unwrap();
        assert!((mapped - pq).abs() < 1e-10 * pq, "{mapped} vs {pq}");
        // Far apart: ∫pq underflows f64 without log-sum-exp; the divergence stays finite.
        let far = affine(&q, [[1.0, 0.0], [0.0, 1.0]], [200.0, 0.0]);
        let d_far = cauchy_schwarz(&p, &far).unwrap();
        assert!(d_far.is_finite() && d_far > 1000.0, "{d_far}");
    }

    #[test]
    fn matches_a_monte_carlo_estimate_within_two_percent() {
        // ∫pq = E_p[q], ∫p² = E_p[p], ∫q² = E_q[q], each from 200 000 draws: the relative
        // standard error of each mean is < 0.5 %, so of D (0.811 nats here, by an independent
        // numpy computation of the same formula) ≈ 1 %.
        let (p, q) = (p(), q());
        let n = 200_000;
        let xp = sample(&p, n, 1);
        let xq = sample(&q, n, 2);
        let mean =
            |g: &Gmm, xs: &[f64]| xs.chunks_exact(2).map(|x| density(g, x)).sum::<f64>() / n as f64;
        let mc = -mean(&q, &xp).ln() + 0.5 * mean(&p, &xp).ln() + 0.5 * mean(&q, &xq).ln();
        let closed = cauchy_schwarz(&p, &q).unwrap();
        assert!((closed - 0.811_090_229_964_947).abs() < 1e-9, "{closed}");
        assert!(
            (mc - closed).abs() <= 0.02 * closed,
            "Monte Carlo {mc} vs closed form {closed}"
        );
    }

    #[test]
    fn matches_quadrature_in_one_dimension() {
        // An independent check of every term: the three integrals by the midpoint rule on
        // [−20, 20] with 40 000 cells (the densities are smooth; error ≪ 1e-8).
        let p = Gmm::new(1, vec![0.4, 0.6], vec![-1.0, 2.0], vec![0.5, 1.5]).unwrap();
        let q = Gmm::new(1, vec![1.0], vec![0.5], vec![2.0]).unwrap();
        let (lo, cells) = (-20.0, 40_000);
        let h = 40.0 / cells as f64;
        let (mut pq, mut pp, mut qq) = (0.0, 0.0, 0.0);
        for i in 0..cells {
            let x = [lo + (i as f64 + 0.5) * h];
            let (a, b) = (density(&p, &x), density(&q, &x));
            pq += a * b * h;
            pp += a * a * h;
            qq += b * b * h;
        }
        let quad = -pq.ln() + 0.5 * pp.ln() + 0.5 * qq.ln();
        let closed = cauchy_schwarz(&p, &q).unwrap();
        assert!(
            (quad - closed).abs() < 1e-8,
            "quadrature {quad} vs closed form {closed}"
        );
        assert!((log_overlap(&p, &q).unwrap() - pq.ln()).abs() < 1e-8);
    }

    #[test]
    fn dimension_mismatch_is_refused() {
        let one = Gmm::new(1, vec![1.0], vec![0.0], vec![1.0]).unwrap();
        assert!(cauchy_schwarz(&one, &p()).is_err());
    }
}
