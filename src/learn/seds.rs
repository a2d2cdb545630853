//! SEDS, Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard, IEEE T-RO 2011),
//! as SPEC §6 states it: the behavior ẋ = Σ_k h_k(x) A_k x with the attractor at the origin
//! (b_k = 0 built in, μ_ẋ,k = A_k μ_x,k) and h_k(x) the responsibilities of the state
//! marginal Σ π_k N(x; μ_k, Σ_k).
//!
//! Parametrisation (unconstrained, for L-BFGS): priors by logits, input covariances by
//! Cholesky factors with log-diagonals, and A_k = −(M_k M_kᵀ + εI) + W_k with W_k
//! skew-symmetric. Then A_k + A_kᵀ = −2(M_k M_kᵀ + εI) ≺ 0 for every parameter value and every
//! such A_k is reachable, so V(x) = xᵀx decreases along every trajectory at a rate of at
//! least 2ε: global asymptotic stability at the origin is a property of the representation,
//! not of the optimiser's luck. The objective is the mean squared error of ẋ over the
//! demonstration points, with the analytic gradient derived in `objective`, or
//! ([`SedsObjective::Likelihood`]) the paper's other one, the negative log-likelihood of
//! (x, ẋ) under the constrained joint mixture, its gradient in `likelihood_point`.
//!
//! Training runs in isotropically scaled units (x / s_x, ẋ / s_v with s the RMS over all
//! coordinates) so the same tolerances and ε fit any data units; an isotropic scale keeps
//! A_k + A_kᵀ ≺ 0, and the model is mapped back at the end.

use super::gmm::Gmm;
use super::lbfgs::{minimize_observed, LbfgsConfig, LbfgsStatus};
use super::linalg::{cholesky_lower, lower_inverse};
use crate::progress::Progress;

/// Errors of SEDS training and of model checks.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SedsError {
    #[error("states and velocities must both be N×{dim} (got {states} and {velocities} values)")]
    Shape {
        dim: usize,
        states: usize,
        velocities: usize,
    },
    #[error("the initial mixture must be over (state, velocity): dimension {expected}, got {got}")]
    InitDimension { expected: usize, got: usize },
    #[error("no demonstration points")]
    Empty,
    #[error("non-finite value in the demonstrations")]
    NonFinite,
    #[error("component {component}: state covariance is not positive definite")]
    NotPositiveDefinite { component: usize },
    #[error(
        "component {component}: A + Aᵀ is not negative definite (the system would not be stable)"
    )]
    Unstable { component: usize },
    #[error("start state has {got} values, the model has {expected} dimensions")]
    StartDimension { expected: usize, got: usize },
    #[error("the time step must be positive and finite (got {0})")]
    TimeStep(f64),
    #[error(
        "the state left the finite numbers at step {step} (a time step of {dt_s} s is too \
         large for this system)"
    )]
    Diverged { step: usize, dt_s: f64 },
}

/// A learned stable dynamical system ẋ = Σ h_k(x) A_k x (attractor at 0). Flat storage:
/// means K×D, covariances and A matrices K×D×D row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct SedsModel {
    pub dim: usize,
    pub priors: Vec<f64>,
    pub means: Vec<f64>,
    pub covariances: Vec<f64>,
    pub a_matrices: Vec<f64>,
}

impl SedsModel {
    pub fn n_components(&self) -> usize {
        self.priors.len()
    }

    pub fn a_matrix(&self, k: usize) -> &[f64] {
        let dd = self.dim * self.dim;
        &self.a_matrices[k * dd..(k + 1) * dd]
    }

    /// Positive-definite state covariances and A_k + A_kᵀ ≺ 0 for every component.
    pub fn check(&self) -> Result<(), SedsError> {
        let d = self.dim;
        let mut l = vec![0.0; d * d];
        let mut sym = vec![0.0; d * d];
        for k in 0..self.n_components() {
            if !cholesky_lower(&self.covariances[k * d * d..(k + 1) * d * d], d, &mut l) {
                return Err(SedsError::NotPositiveDefinite { component: k });
            }
            let a = self.a_matrix(k);
            for i in 0..d {
                for j in 0..d {
                    sym[i * d + j] = -(a[i * d + j] + a[j * d + i]);
                }
            }
            if !cholesky_lower(&sym, d, &mut l) {
                return Err(SedsError::Unstable { component: k });
            }
        }
        Ok(())
    }

    /// A reusable, allocation-free evaluator of ẋ(x).
    pub fn evaluator(&self) -> Result<SedsEvaluator, SedsError> {
        self.check()?;
        let (d, k) = (self.dim, self.n_components());
        let mut inv_chol = vec![0.0; k * d * d];
        let mut log_norm = vec![0.0; k];
        let mut l = vec![0.0; d * d];
        for c in 0..k {
            cholesky_lower(&self.covariances[c * d * d..(c + 1) * d * d], d, &mut l);
            lower_inverse(&l, d, &mut inv_chol[c * d * d..(c + 1) * d * d]);
            log_norm[c] = self.priors[c].ln() - (0..d).map(|i| l[i * d + i].ln()).sum::<f64>();
        }
        Ok(SedsEvaluator {
            d,
            k,
            means: self.means.clone(),
            inv_chol,
            log_norm,
            a: self.a_matrices.clone(),
            weights: vec![0.0; k],
            centered: vec![0.0; d],
        })
    }

    /// Integrates ẋ = f(x) from `start` (in the model's frame, attractor at 0) with
    /// classical 4th-order Runge–Kutta steps of `dt_s`; returns (steps + 1)×D row-major
    /// states, the start first.
    pub fn rollout(&self, start: &[f64], dt_s: f64, steps: usize) -> Result<Vec<f64>, SedsError> {
        let mut out = Vec::with_capacity((steps.min(1 << 20) + 1) * self.dim);
        self.rollout_each(start, dt_s, steps, |x| {
            out.extend_from_slice(x);
            Ok::<(), SedsError>(())
        })?;
        Ok(out)
    }

    /// [`Self::rollout`] handing each state to `on_state` as it is computed (the start
    /// first), so a long rollout needs no memory for its path. A state that is no longer
    /// finite ends it with [`SedsError::Diverged`].
    pub fn rollout_each<E: From<SedsError>>(
        &self,
        start: &[f64],
        dt_s: f64,
        steps: usize,
        mut on_state: impl FnMut(&[f64]) -> Result<(), E>,
    ) -> Result<(), E> {
        let d = self.dim;
        if start.len() != d {
            return Err(SedsError::StartDimension {
                expected: d,
                got: start.len(),
            }
            .into());
        }
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(SedsError::TimeStep(dt_s).into());
        }
        let mut eval = self.evaluator()?;
        on_state(start)?;
        let mut x = start.to_vec();
        let (mut k1, mut k2, mut k3, mut k4, mut tmp) = (
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
        );
        for step in 1..=steps {
            eval.velocity(&x, &mut k1);
            for i in 0..d {
                tmp[i] = x[i] + 0.5 * dt_s * k1[i];
            }
            eval.velocity(&tmp, &mut k2);
            for i in 0..d {
                tmp[i] = x[i] + 0.5 * dt_s * k2[i];
            }
            eval.velocity(&tmp, &mut k3);
            for i in 0..d {
                tmp[i] = x[i] + dt_s * k3[i];
            }
            eval.velocity(&tmp, &mut k4);
            for i in 0..d {
                x[i] += dt_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            if !x.iter().all(|v| v.is_finite()) {
                return Err(SedsError::Diverged { step, dt_s }.into());
            }
            on_state(&x)?;
        }
        Ok(())
    }
}

/// Evaluates ẋ = Σ h_k(x) A_k x with preallocated scratch.
#[derive(Debug, Clone)]
pub struct SedsEvaluator {
    d: usize,
    k: usize,
    means: Vec<f64>,
    inv_chol: Vec<f64>,
    log_norm: Vec<f64>,
    a: Vec<f64>,
    weights: Vec<f64>,
    centered: Vec<f64>,
}

impl SedsEvaluator {
    /// ẋ at `x` into `velocity` (both length D; shorter slices are a programming error).
    pub fn velocity(&mut self, x: &[f64], velocity: &mut [f64]) {
        let d = self.d;
        let mut max = f64::NEG_INFINITY;
        for c in 0..self.k {
            for i in 0..d {
                self.centered[i] = x[i] - self.means[c * d + i];
            }
            let u = &self.inv_chol[c * d * d..(c + 1) * d * d];
            let mut q = 0.0;
            for i in 0..d {
                let z: f64 = (0..=i).map(|j| u[i * d + j] * self.centered[j]).sum();
                q += z * z;
            }
            self.weights[c] = self.log_norm[c] - 0.5 * q;
            max = max.max(self.weights[c]);
        }
        let mut total = 0.0;
        for w in self.weights.iter_mut() {
            *w = (*w - max).exp();
            total += *w;
        }
        velocity[..d].fill(0.0);
        for c in 0..self.k {
            let h = self.weights[c] / total;
            let a = &self.a[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                let ax: f64 = (0..d).map(|j| a[i * d + j] * x[j]).sum();
                velocity[i] += h * ax;
            }
        }
    }
}

/// What SEDS minimises (Khansari-Zadeh & Billard 2011 §IV offer both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SedsObjective {
    /// ½ mean ‖ŷ − ẋ‖² over the points (scaled units).
    Mse,
    /// Mean negative log-likelihood of (x, ẋ) under the joint mixture whose component k is
    /// N(x; μ_k, Σ_k) N(ẋ; A_k x, R_k): the joint Gaussian with μ_ẋ = A_k μ_k and
    /// Σ_ẋx = A_k Σ_k, factored into its state marginal and its conditional. R_k (the
    /// velocity noise, a Cholesky factor with log-diagonal) is trained and then dropped:
    /// the field Σ h_k A_k x does not use it.
    Likelihood,
}

/// SEDS settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SedsConfig {
    pub objective: SedsObjective,
    pub lbfgs: LbfgsConfig,
    /// ε of A = −(MMᵀ + εI) + W in scaled units (rate relative to s_v/s_x): the slowest
    /// guaranteed contraction. 1e-3 bounds the worst time constant at 1000 data time
    /// scales while leaving the fit free (learned rates are O(1) in these units).
    pub min_contraction: f64,
    /// Floor of −a_ii in the diagonal initial A_k, scaled units. 0.1 keeps M_ii away from
    /// the M = 0 stationary point of the reparametrisation (∂J/∂M = −(G+Gᵀ)M vanishes there).
    pub initial_rate_floor: f64,
}

impl Default for SedsConfig {
    fn default() -> Self {
        Self {
            objective: SedsObjective::Mse,
            lbfgs: LbfgsConfig {
                max_iterations: 2000,
                // Stop when one iteration lowers the MSE by < 1e-8 of the initial MSE. The
                // old test (1e-9 of the current MSE) never triggered on a near-exact fit:
                // on the bench set (5 × 200 points, K = 10) the MSE went 0.30 → 3.7e-4
                // (200 it.) → 8.1e-6 (800) → 6.3e-6 (1200), i.e. ≈ 1.5e-8·f0 per
                // iteration after 800, and every run used all 2000 iterations.
                relative_function_tolerance: 1e-8,
                objective_floor_relative: 1.0,
                gradient_tolerance: 1e-9,
                // Stop when 20 iterations together lowered the objective by < 0.1 %. The
                // per-iteration test above still let 24 of the 26 LASA shapes (`make lasa`,
                // 1000 points, K = 10) run to the 2000-iteration cap; with this one they stop
                // after 100–1250 (MSE objective), training 0.93 → 0.25 s a shape, mean swept
                // error area 409 → 403 mm², velocity RMS error 6.7 → 6.4 mm/s (README
                // "LASA"). 1e-4 ran longer (0.56 s) and ended worse (SEA 416 mm²).
                window_iterations: 20,
                window_relative_decrease: 1e-3,
                ..LbfgsConfig::default()
            },
            min_contraction: 1e-3,
            initial_rate_floor: 0.1,
        }
    }
}

/// Result of a SEDS training.
#[derive(Debug, Clone)]
pub struct SedsTraining {
    pub model: SedsModel,
    /// MSE of ẋ (mean over points and dimensions, data units) of the initial feasible model
    /// (whatever the objective).
    pub initial_mse: f64,
    pub final_mse: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub status: LbfgsStatus,
}

/// Trains SEDS on row-major N×D `states` (attractor at 0) and `velocities`, starting from
/// `init`, a mixture over (state, velocity) of dimension 2D (e.g. EM with K by BIC).
/// `progress` sees one unit per L-BFGS iteration, out of the iteration cap.
pub fn train(
    states: &[f64],
    velocities: &[f64],
    dim: usize,
    init: &Gmm,
    config: &SedsConfig,
    progress: &Progress,
) -> Result<SedsTraining, SedsError> {
    let mut problem = Problem::new(states, velocities, dim, init, config)?;
    let theta0 = problem.initial_theta(init, config)?;
    let initial_mse = problem.mse(&theta0);
    let stage = progress.stage(
        "SEDS, L-BFGS iterations",
        config.lbfgs.max_iterations as u64,
    );
    let mse_scale = 2.0 * problem.scale_v * problem.scale_v / dim as f64;
    let objective = config.objective;
    let result = minimize_observed(
        |t, g| problem.objective(t, g),
        &theta0,
        &config.lbfgs,
        &mut |_, f| {
            match objective {
                SedsObjective::Mse => stage.set_message(format_args!("MSE {:.3e}", f * mse_scale)),
                SedsObjective::Likelihood => stage.set_message(format_args!("NLL {f:.4}")),
            }
            stage.inc(1);
        },
    );
    stage.finish();
    let final_mse = problem.mse(&result.x);
    let model = problem.model(&result.x);
    model.check()?;
    Ok(SedsTraining {
        model,
        initial_mse,
        final_mse,
        iterations: result.iterations,
        evaluations: result.evaluations,
        status: result.status,
    })
}

/// Parameter vector layout per component (P = 1 + D + 2D² values, + D(D+1)/2 for the
/// likelihood): logit | μ (D) | Cholesky factor, lower triangle row by row, diagonal as ln
/// (D(D+1)/2) | M (D×D) | W strict lower triangle (D(D−1)/2) | likelihood only: the
/// Cholesky factor of R, laid out as Σ's.
fn params_per_component(d: usize, objective: SedsObjective) -> usize {
    1 + d
        + 2 * d * d
        + match objective {
            SedsObjective::Mse => 0,
            SedsObjective::Likelihood => d * (d + 1) / 2,
        }
}

/// Offset of R's factor in a component's block.
fn r_offset(d: usize) -> usize {
    1 + d + 2 * d * d
}

/// A lower-triangular factor L (row-major d × d) into its d(d+1)/2 parameters `t`, row by
/// row, the diagonal as ln L_ii (so every θ maps to a positive definite L Lᵀ). Σ_k's factor
/// and, for the likelihood, R_k's are laid out alike.
fn pack_cholesky(l: &[f64], d: usize, t: &mut [f64]) {
    for i in 0..d {
        for j in 0..i {
            t[tri(i, j)] = l[i * d + j];
        }
        t[tri(i, i)] = l[i * d + i].ln();
    }
}

/// The inverse of [`pack_cholesky`]: L into `l`, L⁻¹ into `inv`; returns ln |L| = Σ ln L_ii.
fn unpack_cholesky(t: &[f64], d: usize, l: &mut [f64], inv: &mut [f64]) -> f64 {
    l.fill(0.0);
    let mut log_det = 0.0;
    for i in 0..d {
        for j in 0..i {
            l[i * d + j] = t[tri(i, j)];
        }
        let ld = t[tri(i, i)];
        l[i * d + i] = ld.exp();
        log_det += ld;
    }
    lower_inverse(l, d, inv);
    log_det
}

/// The gradient in a factor's parameters ([`pack_cholesky`]) from `acc` = Σ ∂J/∂L
/// (lower triangle, row-major) and `delta_sum` = Σ δ_k of the points, each scaled by
/// `inv_n`: θ_ij = L_ij below the diagonal; θ_ii = ln L_ii, so ∂J/∂θ_ii = L_ii·acc_ii − Σδ
/// (the −Σδ from the normaliser's ln |L|).
fn cholesky_gradient(acc: &[f64], l: &[f64], d: usize, delta_sum: f64, inv_n: f64, g: &mut [f64]) {
    for i in 0..d {
        for j in 0..i {
            g[tri(i, j)] = acc[i * d + j] * inv_n;
        }
        g[tri(i, i)] = (acc[i * d + i] * l[i * d + i] - delta_sum) * inv_n;
    }
}

fn tri(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

struct Problem {
    n: usize,
    d: usize,
    k: usize,
    eps: f64,
    objective: SedsObjective,
    scale_x: f64,
    scale_v: f64,
    /// Scaled states and velocities, N×D row-major.
    x: Vec<f64>,
    y: Vec<f64>,
    // Decoded parameters (scaled units).
    priors: Vec<f64>,
    means: Vec<f64>,
    chol: Vec<f64>,
    inv_chol: Vec<f64>,
    log_norm: Vec<f64>,
    m: Vec<f64>,
    a: Vec<f64>,
    /// Likelihood only: Cholesky factors Q_k of R_k, their inverses, Σ_i ln Q_ii.
    r_chol: Vec<f64>,
    r_inv_chol: Vec<f64>,
    r_log_det_half: Vec<f64>,
    // Per-point scratch.
    ell: Vec<f64>,
    /// ln Σ_k exp ℓ_k of the last `responsibilities` call.
    log_total: f64,
    v: Vec<f64>,
    z: Vec<f64>,
    /// Likelihood only: Q_k⁻¹ (ẋ − A_k x).
    zr: Vec<f64>,
    e: Vec<f64>,
    w: Vec<f64>,
    // Gradient accumulators.
    acc_a: Vec<f64>,
    acc_l: Vec<f64>,
    acc_mu: Vec<f64>,
    acc_logit: Vec<f64>,
    acc_r: Vec<f64>,
}

fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

impl Problem {
    fn new(
        states: &[f64],
        velocities: &[f64],
        d: usize,
        init: &Gmm,
        config: &SedsConfig,
    ) -> Result<Self, SedsError> {
        if d == 0 || states.len() % d != 0 || states.len() != velocities.len() {
            return Err(SedsError::Shape {
                dim: d,
                states: states.len(),
                velocities: velocities.len(),
            });
        }
        if init.dim != 2 * d {
            return Err(SedsError::InitDimension {
                expected: 2 * d,
                got: init.dim,
            });
        }
        let n = states.len() / d;
        if n == 0 {
            return Err(SedsError::Empty);
        }
        if states.iter().chain(velocities).any(|v| !v.is_finite()) {
            return Err(SedsError::NonFinite);
        }
        // A data set already at the attractor has RMS 0; scale 1 keeps the units.
        let positive_or_one = |s: f64| if s > 0.0 { s } else { 1.0 };
        let scale_x = positive_or_one(rms(states));
        let scale_v = positive_or_one(rms(velocities));
        let k = init.n_components();
        Ok(Self {
            n,
            d,
            k,
            eps: config.min_contraction,
            objective: config.objective,
            scale_x,
            scale_v,
            x: states.iter().map(|v| v / scale_x).collect(),
            y: velocities.iter().map(|v| v / scale_v).collect(),
            priors: vec![0.0; k],
            means: vec![0.0; k * d],
            chol: vec![0.0; k * d * d],
            inv_chol: vec![0.0; k * d * d],
            log_norm: vec![0.0; k],
            m: vec![0.0; k * d * d],
            a: vec![0.0; k * d * d],
            r_chol: vec![0.0; k * d * d],
            r_inv_chol: vec![0.0; k * d * d],
            r_log_det_half: vec![0.0; k],
            ell: vec![0.0; k],
            log_total: 0.0,
            v: vec![0.0; k * d],
            z: vec![0.0; k * d],
            zr: vec![0.0; k * d],
            e: vec![0.0; d],
            w: vec![0.0; d],
            acc_a: vec![0.0; k * d * d],
            acc_l: vec![0.0; k * d * d],
            acc_mu: vec![0.0; k * d],
            acc_logit: vec![0.0; k],
            acc_r: vec![0.0; k * d * d],
        })
    }

    /// Feasible start: priors, state means and covariances of `init`, A_k diagonal with
    /// a_ii the h-weighted least-squares slope of ẋ_i on x_i, capped at −floor.
    fn initial_theta(&mut self, init: &Gmm, config: &SedsConfig) -> Result<Vec<f64>, SedsError> {
        let (d, k) = (self.d, self.k);
        let dj = 2 * d;
        let p = params_per_component(d, self.objective);
        let mut theta = vec![0.0; k * p];
        let mut block = vec![0.0; d * d];
        let mut l = vec![0.0; d * d];
        for c in 0..k {
            let t = &mut theta[c * p..(c + 1) * p];
            t[0] = init.weights[c].ln();
            for i in 0..d {
                t[1 + i] = init.mean(c)[i] / self.scale_x;
                for j in 0..d {
                    block[i * d + j] =
                        init.covariance(c)[i * dj + j] / (self.scale_x * self.scale_x);
                }
            }
            if !cholesky_lower(&block, d, &mut l) {
                return Err(SedsError::NotPositiveDefinite { component: c });
            }
            pack_cholesky(&l, d, &mut t[1 + d..]);
        }
        // Responsibilities of the start, then the weighted diagonal slopes.
        self.decode(&theta);
        let mut num = vec![0.0; k * d];
        let mut den = vec![0.0; k * d];
        for n in 0..self.n {
            self.responsibilities(n, false);
            let x = &self.x[n * d..(n + 1) * d];
            let y = &self.y[n * d..(n + 1) * d];
            for c in 0..k {
                let h = self.ell[c];
                for i in 0..d {
                    num[c * d + i] += h * x[i] * y[i];
                    den[c * d + i] += h * x[i] * x[i];
                }
            }
        }
        let floor = config.initial_rate_floor.max(2.0 * self.eps);
        for c in 0..k {
            let t = &mut theta[c * p..(c + 1) * p];
            for i in 0..d {
                let slope = if den[c * d + i] > 0.0 {
                    num[c * d + i] / den[c * d + i]
                } else {
                    -floor
                };
                let a_ii = slope.min(-floor);
                t[1 + d + d * (d + 1) / 2 + i * d + i] = (-a_ii - self.eps).sqrt();
            }
        }
        if self.objective == SedsObjective::Likelihood {
            self.initial_noise(&mut theta)?;
        }
        Ok(theta)
    }

    /// R_k of the start: the h-weighted covariance of the residuals ẋ − A_k x under the
    /// start's A_k, plus R_FLOOR·I (scaled units, where the velocities have RMS 1).
    fn initial_noise(&mut self, theta: &mut [f64]) -> Result<(), SedsError> {
        const R_FLOOR: f64 = 1e-4;
        let (d, k) = (self.d, self.k);
        let p = params_per_component(d, self.objective);
        self.decode(theta);
        let mut cov = vec![0.0; k * d * d];
        let mut weight = vec![0.0; k];
        for n in 0..self.n {
            self.responsibilities(n, false);
            let y = &self.y[n * d..(n + 1) * d];
            for c in 0..k {
                let h = self.ell[c];
                weight[c] += h;
                for i in 0..d {
                    let ei = y[i] - self.v[c * d + i];
                    for j in 0..d {
                        cov[c * d * d + i * d + j] += h * ei * (y[j] - self.v[c * d + j]);
                    }
                }
            }
        }
        let mut l = vec![0.0; d * d];
        for c in 0..k {
            let block = &mut cov[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                for j in 0..d {
                    block[i * d + j] /= weight[c].max(f64::MIN_POSITIVE);
                }
                block[i * d + i] += R_FLOOR;
            }
            if !cholesky_lower(block, d, &mut l) {
                return Err(SedsError::NotPositiveDefinite { component: c });
            }
            pack_cholesky(&l, d, &mut theta[c * p + r_offset(d)..(c + 1) * p]);
        }
        Ok(())
    }

    /// θ → priors, means, Cholesky factors and inverses, log normalisers, M and A.
    fn decode(&mut self, theta: &[f64]) {
        let (d, k) = (self.d, self.k);
        let p = params_per_component(d, self.objective);
        let max_logit = (0..k)
            .map(|c| theta[c * p])
            .fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = (0..k).map(|c| (theta[c * p] - max_logit).exp()).sum();
        for c in 0..k {
            let t = &theta[c * p..(c + 1) * p];
            self.priors[c] = (t[0] - max_logit).exp() / total;
            let log_prior = t[0] - max_logit - total.ln();
            self.means[c * d..(c + 1) * d].copy_from_slice(&t[1..1 + d]);
            let log_det_half = unpack_cholesky(
                &t[1 + d..],
                d,
                &mut self.chol[c * d * d..(c + 1) * d * d],
                &mut self.inv_chol[c * d * d..(c + 1) * d * d],
            );
            self.log_norm[c] = log_prior - log_det_half;
            let m_off = 1 + d + d * (d + 1) / 2;
            let w_off = m_off + d * d;
            let m = &t[m_off..m_off + d * d];
            self.m[c * d * d..(c + 1) * d * d].copy_from_slice(m);
            let a = &mut self.a[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                for j in 0..d {
                    let mmt: f64 = (0..d).map(|q| m[i * d + q] * m[j * d + q]).sum();
                    let skew = match i.cmp(&j) {
                        std::cmp::Ordering::Greater => t[w_off + i * (i - 1) / 2 + j],
                        std::cmp::Ordering::Less => -t[w_off + j * (j - 1) / 2 + i],
                        std::cmp::Ordering::Equal => 0.0,
                    };
                    a[i * d + j] = -mmt - if i == j { self.eps } else { 0.0 } + skew;
                }
            }
            if self.objective == SedsObjective::Likelihood {
                self.r_log_det_half[c] = unpack_cholesky(
                    &t[r_offset(d)..],
                    d,
                    &mut self.r_chol[c * d * d..(c + 1) * d * d],
                    &mut self.r_inv_chol[c * d * d..(c + 1) * d * d],
                );
            }
        }
    }

    /// For point n: z_k = U_k (x − μ_k) into `z`, A_k x into `v`, and the normalised
    /// responsibilities h_k into `ell` (ℓ_k = ln π_k N(x; μ_k, Σ_k) + const), their
    /// log-normaliser into `log_total`. With `joint`, ℓ_k also has the velocity term
    /// ln N(ẋ; A_k x, R_k) + const, and Q_k⁻¹ (ẋ − A_k x) goes into `zr` (likelihood only).
    fn responsibilities(&mut self, n: usize, joint: bool) {
        let (d, k) = (self.d, self.k);
        let x = &self.x[n * d..(n + 1) * d];
        let y = &self.y[n * d..(n + 1) * d];
        let mut max = f64::NEG_INFINITY;
        for c in 0..k {
            let u = &self.inv_chol[c * d * d..(c + 1) * d * d];
            let mu = &self.means[c * d..(c + 1) * d];
            let mut q = 0.0;
            for i in 0..d {
                let mut zi = 0.0;
                for j in 0..=i {
                    zi += u[i * d + j] * (x[j] - mu[j]);
                }
                self.z[c * d + i] = zi;
                q += zi * zi;
            }
            let a = &self.a[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                self.v[c * d + i] = (0..d).map(|j| a[i * d + j] * x[j]).sum();
            }
            self.ell[c] = self.log_norm[c] - 0.5 * q;
            if joint {
                let u = &self.r_inv_chol[c * d * d..(c + 1) * d * d];
                let mut qr = 0.0;
                for i in 0..d {
                    let zi: f64 = (0..=i)
                        .map(|j| u[i * d + j] * (y[j] - self.v[c * d + j]))
                        .sum();
                    self.zr[c * d + i] = zi;
                    qr += zi * zi;
                }
                self.ell[c] += -0.5 * qr - self.r_log_det_half[c];
            }
            max = max.max(self.ell[c]);
        }
        let mut total = 0.0;
        for l in self.ell.iter_mut() {
            *l = (*l - max).exp();
            total += *l;
        }
        self.log_total = max + total.ln();
        for l in self.ell.iter_mut() {
            *l /= total;
        }
    }

    /// J(θ) = 1/(2N) Σ_n ‖ŷ_n − y_n‖² and ∇J into `grad`.
    ///
    /// With e = ŷ − y, v_k = A_k x, g_k = eᵀv_k and δ_k = h_k (g_k − Σ_j h_j g_j) = ∂J/∂ℓ_k
    /// (ℓ_k = ln π_k N(x; μ_k, Σ_k), h = softmax ℓ):
    /// ∂J/∂A_k = h_k e xᵀ; ∂J/∂logit_j = δ_j − π_j Σ_k δ_k; ∂J/∂μ_k = δ_k Σ_k⁻¹ r;
    /// ∂J/∂L_k = δ_k (w zᵀ − diag(1/L_ii)) on the lower triangle, with z = L⁻¹ r, w = L⁻ᵀ z;
    /// ∂J/∂M_k = −(G + Gᵀ) M_k and ∂J/∂w_ij = G_ij − G_ji for G = ∂J/∂A_k.
    fn objective(&mut self, theta: &[f64], grad: &mut [f64]) -> f64 {
        self.decode(theta);
        let (d, k, n_pts) = (self.d, self.k, self.n);
        self.acc_a.fill(0.0);
        self.acc_l.fill(0.0);
        self.acc_mu.fill(0.0);
        self.acc_logit.fill(0.0);
        self.acc_r.fill(0.0);
        let mut j_total = 0.0;
        for n in 0..n_pts {
            if self.objective == SedsObjective::Likelihood {
                j_total += self.likelihood_point(n);
                continue;
            }
            self.responsibilities(n, false);
            for i in 0..d {
                let yhat: f64 = (0..k).map(|c| self.ell[c] * self.v[c * d + i]).sum();
                self.e[i] = yhat - self.y[n * d + i];
            }
            j_total += 0.5 * self.e.iter().map(|v| v * v).sum::<f64>();
            let mut g_mean = 0.0;
            for c in 0..k {
                let g: f64 = (0..d).map(|i| self.e[i] * self.v[c * d + i]).sum();
                // g_k is recomputed in the next loop: D ≤ 6 products, cheaper than
                // another scratch array.
                g_mean += self.ell[c] * g;
            }
            for c in 0..k {
                let h = self.ell[c];
                let g: f64 = (0..d).map(|i| self.e[i] * self.v[c * d + i]).sum();
                let delta = h * (g - g_mean);
                let x = &self.x[n * d..(n + 1) * d];
                let acc_a = &mut self.acc_a[c * d * d..(c + 1) * d * d];
                for i in 0..d {
                    let he = h * self.e[i];
                    for jj in 0..d {
                        acc_a[i * d + jj] += he * x[jj];
                    }
                }
                self.add_state_gradient(c, delta);
            }
        }
        let inv_n = 1.0 / n_pts as f64;
        let p = params_per_component(d, self.objective);
        let delta_total: f64 = self.acc_logit.iter().sum();
        for c in 0..k {
            let g = &mut grad[c * p..(c + 1) * p];
            g[0] = (self.acc_logit[c] - self.priors[c] * delta_total) * inv_n;
            for i in 0..d {
                g[1 + i] = self.acc_mu[c * d + i] * inv_n;
            }
            cholesky_gradient(
                &self.acc_l[c * d * d..(c + 1) * d * d],
                &self.chol[c * d * d..(c + 1) * d * d],
                d,
                self.acc_logit[c],
                inv_n,
                &mut g[1 + d..],
            );
            let m_off = 1 + d + d * (d + 1) / 2;
            let w_off = m_off + d * d;
            let ga = &self.acc_a[c * d * d..(c + 1) * d * d];
            let m = &self.m[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                for jj in 0..d {
                    let s: f64 = (0..d)
                        .map(|q| (ga[i * d + q] + ga[q * d + i]) * m[q * d + jj])
                        .sum();
                    g[m_off + i * d + jj] = -s * inv_n;
                }
                for jj in 0..i {
                    g[w_off + i * (i - 1) / 2 + jj] = (ga[i * d + jj] - ga[jj * d + i]) * inv_n;
                }
            }
            if self.objective == SedsObjective::Likelihood {
                cholesky_gradient(
                    &self.acc_r[c * d * d..(c + 1) * d * d],
                    &self.r_chol[c * d * d..(c + 1) * d * d],
                    d,
                    self.acc_logit[c],
                    inv_n,
                    &mut g[r_offset(d)..],
                );
            }
        }
        j_total * inv_n
    }

    /// The likelihood objective's term of point n, −ln Σ_k π_k N(x; μ_k, Σ_k) N(ẋ; A_k x, R_k),
    /// with its gradient added to the accumulators. With γ = softmax ℓ (the joint
    /// responsibilities), δ_k = ∂J/∂ℓ_k = −γ_k enters the logits, μ_k and L_k as in
    /// `objective`; e = ẋ − A_k x, z_r = Q_k⁻¹ e, w_r = Q_k⁻ᵀ z_r = R_k⁻¹ e give
    /// ∂J/∂A_k = δ_k w_r xᵀ and ∂J/∂Q_k = δ_k (w_r z_rᵀ − diag(1/Q_ii)) (lower triangle).
    fn likelihood_point(&mut self, n: usize) -> f64 {
        let (d, k) = (self.d, self.k);
        self.responsibilities(n, true);
        for c in 0..k {
            let delta = -self.ell[c];
            self.add_state_gradient(c, delta);
            let ur = &self.r_inv_chol[c * d * d..(c + 1) * d * d];
            let zr = &self.zr[c * d..(c + 1) * d];
            // `e` holds w_r here.
            for i in 0..d {
                self.e[i] = (i..d).map(|q| ur[q * d + i] * zr[q]).sum();
            }
            let x = &self.x[n * d..(n + 1) * d];
            let acc_a = &mut self.acc_a[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                for jj in 0..d {
                    acc_a[i * d + jj] += delta * self.e[i] * x[jj];
                }
                for jj in 0..=i {
                    self.acc_r[c * d * d + i * d + jj] += delta * self.e[i] * zr[jj];
                }
            }
        }
        // Both Gaussians' (2π)^(−D/2).
        -self.log_total + d as f64 * (2.0 * std::f64::consts::PI).ln()
    }

    /// Adds δ_k to component c's logit accumulator and δ_k times the gradient of
    /// ln N(x; μ_k, Σ_k) in μ_k and L_k (Σ_k = L_k L_kᵀ) to its accumulators, from the last
    /// `responsibilities` call's z = U(x − μ_k) (U = L_k⁻¹): w = Uᵀz = Σ_k⁻¹(x − μ_k) into
    /// `w`, δ·w into `acc_mu`, δ·w zᵀ into the lower triangle of `acc_l`. Both objectives'
    /// state terms, whose δ_k differ.
    fn add_state_gradient(&mut self, c: usize, delta: f64) {
        let d = self.d;
        self.acc_logit[c] += delta;
        let u = &self.inv_chol[c * d * d..(c + 1) * d * d];
        let z = &self.z[c * d..(c + 1) * d];
        for i in 0..d {
            self.w[i] = (i..d).map(|q| u[q * d + i] * z[q]).sum();
        }
        for i in 0..d {
            self.acc_mu[c * d + i] += delta * self.w[i];
            for jj in 0..=i {
                self.acc_l[c * d * d + i * d + jj] += delta * self.w[i] * z[jj];
            }
        }
    }

    /// MSE of ẋ of θ (mean over points and dimensions, data units), whatever the objective.
    fn mse(&mut self, theta: &[f64]) -> f64 {
        self.decode(theta);
        let (d, k) = (self.d, self.k);
        let mut sse = 0.0;
        for n in 0..self.n {
            self.responsibilities(n, false);
            for i in 0..d {
                let yhat: f64 = (0..k).map(|c| self.ell[c] * self.v[c * d + i]).sum();
                sse += (yhat - self.y[n * d + i]).powi(2);
            }
        }
        sse * self.scale_v * self.scale_v / (self.n * d) as f64
    }

    /// The model of θ in data units: μ = s_x μ', Σ = s_x² L'L'ᵀ, A = (s_v / s_x) A'.
    fn model(&mut self, theta: &[f64]) -> SedsModel {
        self.decode(theta);
        let (d, k) = (self.d, self.k);
        let mut covariances = vec![0.0; k * d * d];
        for c in 0..k {
            let l = &self.chol[c * d * d..(c + 1) * d * d];
            for i in 0..d {
                for j in 0..d {
                    let s: f64 = (0..d).map(|q| l[i * d + q] * l[j * d + q]).sum();
                    covariances[c * d * d + i * d + j] = s * self.scale_x * self.scale_x;
                }
            }
        }
        let rate = self.scale_v / self.scale_x;
        SedsModel {
            dim: d,
            priors: self.priors.clone(),
            means: self.means.iter().map(|m| m * self.scale_x).collect(),
            covariances,
            a_matrices: self.a.iter().map(|a| a * rate).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::gmm::{select_by_bic, EmConfig};

    /// ẋ = −D x + ω(‖x‖) a×x (2-D: a×x is the rotation Jx). xᵀẋ = −xᵀDx < 0, so the origin
    /// is globally stable; ω(r) = 2 exp(−r²/8) makes trajectories curve more near the goal.
    fn true_field(x: &[f64], out: &mut [f64]) {
        let r2: f64 = x.iter().map(|v| v * v).sum();
        let omega = 2.0 * (-r2 / 8.0).exp();
        if x.len() == 2 {
            out[0] = -x[0] - omega * x[1];
            out[1] = -x[1] + omega * x[0];
        } else {
            // a = e_z; D = diag(1, 1.5, 0.7).
            out[0] = -x[0] - omega * x[1];
            out[1] = -1.5 * x[1] + omega * x[0];
            out[2] = -0.7 * x[2];
        }
    }

    /// `starts` demonstrations of `samples` points every 0.05 s (RK4 at 0.01 s), states and
    /// exact velocities, row-major.
    fn demonstrations(starts: &[Vec<f64>], samples: usize) -> (Vec<f64>, Vec<f64>) {
        let d = starts[0].len();
        let (mut xs, mut vs) = (Vec::new(), Vec::new());
        let mut v = vec![0.0; d];
        let (mut k1, mut k2, mut k3, mut k4, mut t) = (
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
            vec![0.0; d],
        );
        let h = 0.01;
        for s in starts {
            let mut x = s.clone();
            for _ in 0..samples {
                true_field(&x, &mut v);
                xs.extend_from_slice(&x);
                vs.extend_from_slice(&v);
                for _ in 0..5 {
                    true_field(&x, &mut k1);
                    (0..d).for_each(|i| t[i] = x[i] + 0.5 * h * k1[i]);
                    true_field(&t, &mut k2);
                    (0..d).for_each(|i| t[i] = x[i] + 0.5 * h * k2[i]);
                    true_field(&t, &mut k3);
                    (0..d).for_each(|i| t[i] = x[i] + h * k3[i]);
                    true_field(&t, &mut k4);
                    (0..d).for_each(|i| {
                        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                    });
                }
            }
        }
        (xs, vs)
    }

    fn joint(xs: &[f64], vs: &[f64], d: usize) -> Vec<f64> {
        xs.chunks_exact(d)
            .zip(vs.chunks_exact(d))
            .flat_map(|(x, v)| x.iter().chain(v).cloned())
            .collect()
    }

    fn circle_starts(count: usize, radius: f64) -> Vec<Vec<f64>> {
        (0..count)
            .map(|i| {
                let a = i as f64 * 2.0 * std::f64::consts::PI / count as f64 + 0.3;
                vec![radius * a.cos(), radius * a.sin()]
            })
            .collect()
    }

    fn max_eigen_of_symmetric_part(a: &[f64], d: usize) -> f64 {
        let m = nalgebra::DMatrix::from_row_slice(d, d, a);
        let s = &m + m.transpose();
        s.symmetric_eigen()
            .eigenvalues
            .iter()
            .cloned()
            .fold(f64::NEG_INFINITY, f64::max)
    }

    #[test]
    fn analytic_gradient_matches_finite_differences() {
        gradient_matches_finite_differences(SedsObjective::Mse);
    }

    #[test]
    fn likelihood_gradient_matches_finite_differences() {
        gradient_matches_finite_differences(SedsObjective::Likelihood);
    }

    fn gradient_matches_finite_differences(objective: SedsObjective) {
        let (xs, vs) = demonstrations(&circle_starts(3, 4.0), 60);
        let init = crate::learn::gmm::fit(
            &joint(&xs, &vs, 2),
            4,
            3,
            &EmConfig {
                seed: 3,
                ..Default::default()
            },
        )
        .unwrap();
        let config = SedsConfig {
            objective,
            ..SedsConfig::default()
        };
        let mut problem = Problem::new(&xs, &vs, 2, &init.gmm, &config).unwrap();
        let mut theta = problem.initial_theta(&init.gmm, &config).unwrap();
        assert_eq!(
            theta.len(),
            init.gmm.n_components() * params_per_component(2, objective)
        );
        // Move off the diagonal start so M's off-diagonals, W and (likelihood) R's
        // off-diagonal enter: deterministic ±0.3.
        for (i, t) in theta.iter_mut().enumerate() {
            *t += 0.3 * ((i as f64 * 1.618).sin());
        }
        let mut grad = vec![0.0; theta.len()];
        problem.objective(&theta, &mut grad);
        let mut scratch = vec![0.0; theta.len()];
        let g_max = grad.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        // Central differences, step 1e-5: truncation ~h²·f‴ ≈ 1e-10, rounding ~1e-16/h ≈
        // 1e-11, both far below the 1e-6 relative bound.
        for i in 0..theta.len() {
            let h = 1e-5 * theta[i].abs().max(1.0);
            let mut tp = theta.clone();
            tp[i] += h;
            let fp = problem.objective(&tp, &mut scratch);
            tp[i] -= 2.0 * h;
            let fm = problem.objective(&tp, &mut scratch);
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (fd - grad[i]).abs() <= 1e-6 * g_max,
                "{objective:?} θ[{i}]: analytic {} vs FD {fd} (max |g| {g_max})",
                grad[i]
            );
        }
        assert!(g_max > 1e-3, "the check needs a non-trivial gradient");
    }

    fn check_training(xs: &[f64], vs: &[f64], d: usize, starts: &[Vec<f64>], nmse_bound: f64) {
        let sel = select_by_bic(
            &joint(xs, vs, d),
            2 * d,
            6,
            // As `train::train_ds` does: the k-means++ restart beside the warm start.
            &EmConfig {
                seed: 1,
                warm_start_restarts: 1,
                ..Default::default()
            },
            &Progress::quiet(),
        )
        .unwrap();
        let trained = train(
            xs,
            vs,
            d,
            &sel.best.gmm,
            &SedsConfig::default(),
            &Progress::quiet(),
        )
        .unwrap();
        let model = &trained.model;
        for k in 0..model.n_components() {
            let e = max_eigen_of_symmetric_part(model.a_matrix(k), d);
            assert!(e < 0.0, "component {k}: λ_max(A + Aᵀ) = {e}");
        }
        assert!(
            trained.final_mse < trained.initial_mse,
            "{} !< {}",
            trained.final_mse,
            trained.initial_mse
        );
        let var: f64 = (0..d)
            .map(|i| {
                let col: Vec<f64> = vs.iter().skip(i).step_by(d).cloned().collect();
                let m = col.iter().sum::<f64>() / col.len() as f64;
                col.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / col.len() as f64
            })
            .sum::<f64>()
            / d as f64;
        let nmse = trained.final_mse / var;
        assert!(
            nmse < nmse_bound,
            "NMSE {nmse} (K = {})",
            model.n_components()
        );
        let scale = xs
            .chunks_exact(d)
            .map(|x| x.iter().map(|v| v * v).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        for s in starts {
            let path = model.rollout(s, 0.02, 3000).unwrap();
            let end = &path[path.len() - d..];
            let r = end.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(r < 1e-3 * scale, "start {s:?} ends at {end:?}");
        }
    }

    #[test]
    fn two_dimensional_behavior_is_stable_and_fits() {
        let (xs, vs) = demonstrations(&circle_starts(8, 5.0), 120);
        // Grid of starts over ±12 (the data reaches radius 5), corners far outside.
        let mut starts = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                starts.push(vec![-12.0 + 6.0 * i as f64, -12.0 + 6.0 * j as f64]);
            }
        }
        // NMSE 1e-3: the field is smooth and noise-free; 6 linear maps reach ≈ 1e-6 (3-D ≈ 1e-4).
        check_training(&xs, &vs, 2, &starts, 1e-3);
    }

    #[test]
    fn three_dimensional_behavior_is_stable_and_fits() {
        let starts: Vec<Vec<f64>> = (0..6)
            .map(|i| {
                let a = i as f64 * std::f64::consts::PI / 3.0;
                vec![
                    4.0 * a.cos(),
                    4.0 * a.sin(),
                    if i % 2 == 0 { 3.0 } else { -3.0 },
                ]
            })
            .collect();
        let (xs, vs) = demonstrations(&starts, 100);
        let grid: Vec<Vec<f64>> = [-10.0, 0.5, 10.0]
            .iter()
            .flat_map(|&a| {
                [-10.0, 0.5, 10.0]
                    .into_iter()
                    .flat_map(move |b| [-10.0, 10.0].into_iter().map(move |c| vec![a, b, c]))
            })
            .collect();
        check_training(&xs, &vs, 3, &grid, 1e-3);
    }

    #[test]
    fn check_refuses_unstable_and_non_pd() {
        let good = SedsModel {
            dim: 2,
            priors: vec![1.0],
            means: vec![0.0, 0.0],
            covariances: vec![1.0, 0.0, 0.0, 1.0],
            // A + Aᵀ = diag(−2, −2) with a rotation part: stable.
            a_matrices: vec![-1.0, 3.0, -3.0, -1.0],
        };
        assert_eq!(good.check(), Ok(()));
        // Stable eigenvalues (−0.1 ± ...) but A + Aᵀ indefinite: refused, V = xᵀx would grow.
        let mut shear = good.clone();
        shear.a_matrices = vec![-0.1, 5.0, 0.0, -0.1];
        assert_eq!(shear.check(), Err(SedsError::Unstable { component: 0 }));
        let mut flat = good.clone();
        flat.covariances = vec![1.0, 1.0, 1.0, 1.0];
        assert_eq!(
            flat.check(),
            Err(SedsError::NotPositiveDefinite { component: 0 })
        );
    }
}
