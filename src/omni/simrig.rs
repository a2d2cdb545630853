//! The calibration of the simulated camera, generated from a real mirror geometry.
//!
//! The simulated rig is a central hyperbolic catadioptric camera. Such a camera is exactly
//! described by the unified (Geyer/Barreto) model: a ray at angle β from the downward axis
//! lands at sensor radius ρ = γ·sin β / (ξ + cos β), with ξ ∈ (0, 1) set by the hyperbola
//! (ξ = d/√(d² + 4p²) for foci distance d and latus rectum 4p) and γ the combined focal
//! length in px. The elevation is β − 90°. We pick ξ and γ so that the mirror annulus of a
//! 640×480 image runs from −60° at the inner edge (ρ = 40 px, the reflection of the robot
//! body and the camera) to +15° at the outer edge (ρ = 235 px): the 75° vertical field of
//! the thesis camera, 15° of it above the horizon. ρ(β) is monotone for ξ < 1
//! (dρ/dβ ∝ 1 + ξ cos β > 0).
//!
//! The OCamCalib model is then fitted to that profile the way the toolbox does it: `pol`
//! with a1 = 0 and degree 4 by linear least squares on f(ρ) = ρ·tan(elevation), and
//! `invpol` (θ → ρ) by least squares of increasing degree until the worst radius error over
//! the fit range is below `invpol_tolerance_px`. The committed
//! `calib/sim_omni_640x480/calib_results.txt` is the output of [`sim_calib_results_string`]
//! with [`SimMirrorParams::default`]; a test regenerates and compares it.

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

use super::ocam::{OcamError, OcamModel};

/// Generator parameters of the simulated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct SimMirrorParams {
    pub height_px: usize,
    pub width_px: usize,
    /// Image centre, deliberately not (240, 320) so a row/column swap shows in tests.
    pub centre_row_px: f64,
    pub centre_col_px: f64,
    pub inner_radius_px: f64,
    pub outer_radius_px: f64,
    pub inner_elevation_deg: f64,
    pub outer_elevation_deg: f64,
    /// Fit range of both polynomials: ρ ∈ [0, fit_max_radius_px].
    pub fit_max_radius_px: f64,
    pub pol_degree: usize,
    pub invpol_max_degree: usize,
    pub invpol_tolerance_px: f64,
}

impl Default for SimMirrorParams {
    fn default() -> Self {
        Self {
            height_px: 480,
            width_px: 640,
            centre_row_px: 238.6,
            centre_col_px: 321.4,
            inner_radius_px: 40.0,
            outer_radius_px: 235.0,
            inner_elevation_deg: -60.0,
            outer_elevation_deg: 15.0,
            // 5 px beyond the mirror rim so the rim pixels are inside the fitted range.
            fit_max_radius_px: 240.0,
            pol_degree: 4,
            // The brief allows 10–12; OCamCalib's own fits use 11–15.
            invpol_max_degree: 12,
            // 5× below the 0.01 px round-trip budget.
            invpol_tolerance_px: 0.002,
        }
    }
}

/// The hyperbolic mirror profile in unified-model form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HyperbolicProfile {
    /// Mirror parameter ξ ∈ (0, 1).
    pub xi: f64,
    /// Combined focal length γ in px.
    pub gamma_px: f64,
}

impl HyperbolicProfile {
    /// Solves ξ, γ from two (radius, elevation) pairs: with β = elevation + 90°,
    /// ρ_o/ρ_i = k gives ξ = (k·sin β_i·cos β_o − sin β_o·cos β_i)/(sin β_o − k·sin β_i).
    pub fn from_annulus(p: &SimMirrorParams) -> Result<Self, SimRigError> {
        let beta_i = (p.inner_elevation_deg + 90.0).to_radians();
        let beta_o = (p.outer_elevation_deg + 90.0).to_radians();
        let k = p.outer_radius_px / p.inner_radius_px;
        let (si, ci) = beta_i.sin_cos();
        let (so, co) = beta_o.sin_cos();
        let xi = (k * si * co - so * ci) / (so - k * si);
        if !(xi > 0.0 && xi < 1.0 && p.inner_radius_px > 0.0) {
            return Err(SimRigError::NotHyperbolic { xi });
        }
        let gamma_px = p.inner_radius_px * (xi + ci) / si;
        Ok(Self { xi, gamma_px })
    }

    /// Sensor radius of a ray at `elevation_rad`.
    pub fn rho_px(&self, elevation_rad: f64) -> f64 {
        let beta = elevation_rad + std::f64::consts::FRAC_PI_2;
        self.gamma_px * beta.sin() / (self.xi + beta.cos())
    }

    /// OCam's f(ρ) = ρ·tan(elevation) of the exact profile: lifting m = ρ/γ to the unit
    /// sphere, λ = (ξ + √(1 + (1−ξ²)m²))/(1 + m²), cos β = λ − ξ, sin β = λ·m, hence
    /// f = −ρ·cos β / sin β = −γ·(λ − ξ)/λ.
    pub fn f_px(&self, rho_px: f64) -> f64 {
        let m = rho_px / self.gamma_px;
        let xi = self.xi;
        let lambda = (xi + (1.0 + (1.0 - xi * xi) * m * m).sqrt()) / (1.0 + m * m);
        -self.gamma_px * (lambda - xi) / lambda
    }
}

#[derive(Debug, Error)]
pub enum SimRigError {
    #[error("the annulus needs ξ = {xi} outside (0, 1): no hyperbolic mirror fits it")]
    NotHyperbolic { xi: f64 },
    #[error("least-squares fit failed: {0}")]
    Fit(String),
    #[error("invpol did not reach {tolerance_px} px by degree {max_degree} (worst {worst_px} px)")]
    InvpolTolerance {
        tolerance_px: f64,
        max_degree: usize,
        worst_px: f64,
    },
    #[error("fitted elevation is not monotone at ρ = {rho_px} px")]
    NotMonotone { rho_px: f64 },
    #[error(transparent)]
    Model(#[from] OcamError),
}

/// The generated calibration and how well each fit did.
#[derive(Debug, Clone)]
pub struct SimCalibration {
    pub model: OcamModel,
    pub profile: HyperbolicProfile,
    /// Worst |f_pol(ρ) − f_exact(ρ)| over the fit range, in px.
    pub pol_max_error_px: f64,
    /// Worst elevation difference between `pol` and the exact profile over the annulus.
    pub pol_max_elevation_error_deg: f64,
    /// Worst |invpol(θ(ρ)) − ρ| over the fit range, in px.
    pub invpol_max_error_px: f64,
}

/// Least squares min ‖A·x − b‖ by SVD (the Vandermonde columns are pre-scaled to [0, 1]).
fn least_squares(a: DMatrix<f64>, b: DVector<f64>) -> Result<DVector<f64>, SimRigError> {
    a.svd(true, true)
        .solve(&b, 1e-14)
        .map_err(|e| SimRigError::Fit(e.to_string()))
}

/// Fits `pol` (a1 = 0) and `invpol` to the hyperbolic profile.
pub fn sim_calibration(p: &SimMirrorParams) -> Result<SimCalibration, SimRigError> {
    let profile = HyperbolicProfile::from_annulus(p)?;
    // 0.5 px sample spacing: 481 samples for 4 unknowns.
    let n = (p.fit_max_radius_px / 0.5).round() as usize + 1;
    let rho_s = p.fit_max_radius_px;
    let rhos: Vec<f64> = (0..n).map(|i| rho_s * i as f64 / (n - 1) as f64).collect();

    // pol: powers 0, 2, 3, …, degree of t = ρ/ρ_s, then a_k = α_k / ρ_s^k.
    let powers: Vec<i32> = std::iter::once(0).chain(2..=p.pol_degree as i32).collect();
    let a = DMatrix::from_fn(n, powers.len(), |i, j| (rhos[i] / rho_s).powi(powers[j]));
    let b = DVector::from_fn(n, |i, _| profile.f_px(rhos[i]));
    let alpha = least_squares(a, b)?;
    let mut pol = vec![0.0; p.pol_degree + 1];
    for (j, &k) in powers.iter().enumerate() {
        pol[k as usize] = alpha[j] / rho_s.powi(k);
    }
    let pol_max_error_px = rhos
        .iter()
        .map(|&r| (horner(&pol, r) - profile.f_px(r)).abs())
        .fold(0.0, f64::max);

    // The fitted elevation must rise monotonically with ρ, or invpol is not a function.
    let elev = |r: f64| horner(&pol, r).atan2(r);
    let fine: Vec<f64> = (0..=(rho_s / 0.05) as usize)
        .map(|i| i as f64 * 0.05)
        .collect();
    for w in fine.windows(2) {
        if elev(w[1]) <= elev(w[0]) {
            return Err(SimRigError::NotMonotone { rho_px: w[1] });
        }
    }
    let pol_max_elevation_error_deg = fine
        .iter()
        .filter(|&&r| r >= p.inner_radius_px && r <= p.outer_radius_px)
        .map(|&r| (elev(r) - profile.f_px(r).atan2(r)).abs().to_degrees())
        .fold(0.0, f64::max);

    // invpol: ρ as a polynomial of θ, on the 0.05 px grid (4801 samples), θ scaled by π/2.
    let thetas: Vec<f64> = fine.iter().map(|&r| elev(r)).collect();
    let theta_s = std::f64::consts::FRAC_PI_2;
    let mut best = (f64::INFINITY, Vec::new());
    for degree in 2..=p.invpol_max_degree {
        let a = DMatrix::from_fn(fine.len(), degree + 1, |i, j| {
            (thetas[i] / theta_s).powi(j as i32)
        });
        let b = DVector::from_column_slice(&fine);
        let beta = least_squares(a, b)?;
        let invpol: Vec<f64> = (0..=degree)
            .map(|j| beta[j] / theta_s.powi(j as i32))
            .collect();
        let worst = fine
            .iter()
            .zip(&thetas)
            .map(|(&r, &t)| (horner(&invpol, t) - r).abs())
            .fold(0.0, f64::max);
        if worst < best.0 {
            best = (worst, invpol);
        }
        if worst < p.invpol_tolerance_px {
            break;
        }
    }
    let (invpol_max_error_px, invpol) = best;
    if !(invpol_max_error_px < p.invpol_tolerance_px) {
        return Err(SimRigError::InvpolTolerance {
            tolerance_px: p.invpol_tolerance_px,
            max_degree: p.invpol_max_degree,
            worst_px: invpol_max_error_px,
        });
    }
    let model = OcamModel::new(
        pol,
        invpol,
        (p.centre_row_px, p.centre_col_px),
        (1.0, 0.0, 0.0),
        p.height_px,
        p.width_px,
    )?;
    Ok(SimCalibration {
        model,
        profile,
        pol_max_error_px,
        pol_max_elevation_error_deg,
        invpol_max_error_px,
    })
}

fn horner(coeffs: &[f64], x: f64) -> f64 {
    coeffs.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

/// The text of `calib/sim_omni_640x480/calib_results.txt`: the toolbox layout with the
/// generator parameters in leading `#` comments.
pub fn sim_calib_results_string(p: &SimMirrorParams) -> Result<String, SimRigError> {
    let cal = sim_calibration(p)?;
    let preamble = vec![
        " Simulated omnipilot camera, generated by omnipilot::omni::simrig::sim_calib_results_string".to_string(),
        " with SimMirrorParams::default(); do not edit by hand (a test regenerates and compares it).".to_string(),
        format!(
            " Hyperbolic mirror, unified model rho = gamma*sin(beta)/(xi + cos(beta)), beta = elevation + 90 deg: xi = {:.9}, gamma = {:.6} px",
            cal.profile.xi, cal.profile.gamma_px
        ),
        format!(
            " Annulus: inner radius {} px at {} deg, outer radius {} px at {} deg; image {}x{} (width x height), centre row {} col {}",
            p.inner_radius_px,
            p.inner_elevation_deg,
            p.outer_radius_px,
            p.outer_elevation_deg,
            p.width_px,
            p.height_px,
            p.centre_row_px,
            p.centre_col_px
        ),
        format!(
            " Fit on rho in [0, {}] px: pol degree {} with a1 = 0 (max |f error| {:.3e} px, max elevation error {:.3e} deg on the annulus); invpol degree {} (max rho error {:.3e} px, tolerance {} px)",
            p.fit_max_radius_px,
            p.pol_degree,
            cal.pol_max_error_px,
            cal.pol_max_elevation_error_deg,
            cal.model.invpol().len() - 1,
            cal.invpol_max_error_px,
            p.invpol_tolerance_px
        ),
    ];
    Ok(cal.model.to_calib_results_string_with_preamble(&preamble))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_hits_the_annulus_edges() {
        let p = SimMirrorParams::default();
        let h = HyperbolicProfile::from_annulus(&p).unwrap();
        assert!((h.rho_px((-60f64).to_radians()) - 40.0).abs() < 1e-9);
        assert!((h.rho_px(15f64.to_radians()) - 235.0).abs() < 1e-9);
        // f_px is the inverse of rho_px: elevation atan(f/ρ) at ρ(e) gives back e.
        for e_deg in [-75.0, -60.0, -30.0, 0.0, 10.0, 15.0] {
            let e = f64::to_radians(e_deg);
            let r = h.rho_px(e);
            assert!((h.f_px(r).atan2(r) - e).abs() < 1e-12, "{e_deg}");
        }
    }
}
