//! Gaussian mixture models with full covariances: EM fitting (k-means++ seeding, several
//! restarts, warm starts across K by splitting a component), the log-likelihood by
//! log-sum-exp, and model selection by BIC over K = 1..k_max (SPEC §6, thesis §7.1 Eq. 7.1.4).
//!
//! Layout for speed: the data is copied once into structure-of-arrays columns, each E-step
//! factors every covariance once (Cholesky, inverse factor, log-determinant) and then makes
//! vectorisable passes over the points per component; responsibilities are stored K×N and
//! reused in place. BIC counts p = K·D(D+1)/2 + K·D + K − 1 parameters, as scikit-learn does.
//!
//! Parallel where independent (rayon): the k-means++ starts — every restart of [`fit`],
//! and in a BIC sweep the k-means++ starts of every K, which do not depend on the K − 1
//! fit — are seeded, screened (or run to convergence when a K has no other start) side by
//! side, each from its own ChaCha8 stream (K, restart), never from one generator drawn in
//! order, so the fits are the same for any number of threads. The split warm starts form
//! the sequential chain K − 1 → K, which runs on the calling thread as the starts of each
//! K arrive, beside the pool computing the starts of larger K.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::par::for_each_ordered;
use crate::progress::Progress;

use super::linalg::{cholesky_lower, exp_nonpositive, half_log_det, lower_inverse, sum};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Errors of mixture fitting and evaluation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GmmError {
    #[error("data length {len} is not a multiple of the dimension {dim}")]
    Shape { len: usize, dim: usize },
    #[error("dimension must be at least 1")]
    ZeroDimension,
    #[error("{points} points cannot support {components} components (need at least one point per component)")]
    TooFewPoints { points: usize, components: usize },
    #[error("data contains a non-finite value at point {point}, dimension {dim}")]
    NonFinite { point: usize, dim: usize },
    #[error("dimension {dim} exceeds the supported {MAX_DIM}")]
    TooManyDimensions { dim: usize },
    #[error("the number of components must be at least 1")]
    ZeroComponents,
    #[error("covariance of component {component} is not positive definite")]
    NotPositiveDefinite { component: usize },
    #[error("the mixture weights must be positive and sum to 1 (sum {sum})")]
    Weights { sum: f64 },
}

/// A Gaussian mixture in `dim` dimensions, stored flat: `means` is K×D row-major and
/// `covariances` K×D×D (each D×D block row-major, symmetric).
#[derive(Debug, Clone, PartialEq)]
pub struct Gmm {
    pub dim: usize,
    pub weights: Vec<f64>,
    pub means: Vec<f64>,
    pub covariances: Vec<f64>,
}

impl Gmm {
    /// Checks shapes, weights (positive, sum 1 within 1e-9) and positive-definite covariances.
    pub fn new(
        dim: usize,
        weights: Vec<f64>,
        means: Vec<f64>,
        covariances: Vec<f64>,
    ) -> Result<Self, GmmError> {
        if dim == 0 {
            return Err(GmmError::ZeroDimension);
        }
        let k = weights.len();
        if k == 0 {
            return Err(GmmError::ZeroComponents);
        }
        if means.len() != k * dim {
            return Err(GmmError::Shape {
                len: means.len(),
                dim,
            });
        }
        if covariances.len() != k * dim * dim {
            return Err(GmmError::Shape {
                len: covariances.len(),
                dim: dim * dim,
            });
        }
        let total: f64 = weights.iter().sum();
        if weights.iter().any(|w| !(*w > 0.0)) || (total - 1.0).abs() > 1e-9 {
            return Err(GmmError::Weights { sum: total });
        }
        let mut l = vec![0.0; dim * dim];
        for c in 0..k {
            if !cholesky_lower(
                &covariances[c * dim * dim..(c + 1) * dim * dim],
                dim,
                &mut l,
            ) {
                return Err(GmmError::NotPositiveDefinite { component: c });
            }
        }
        Ok(Self {
            dim,
            weights,
            means,
            covariances,
        })
    }

    pub fn n_components(&self) -> usize {
        self.weights.len()
    }

    pub fn mean(&self, k: usize) -> &[f64] {
        &self.means[k * self.dim..(k + 1) * self.dim]
    }

    pub fn covariance(&self, k: usize) -> &[f64] {
        let dd = self.dim * self.dim;
        &self.covariances[k * dd..(k + 1) * dd]
    }

    /// Free parameters of a full-covariance mixture: K·D(D+1)/2 + K·D + K − 1.
    pub fn parameter_count(components: usize, dim: usize) -> usize {
        components * dim * (dim + 1) / 2 + components * dim + components - 1
    }

    /// BIC = −2L + ln(N)·p (lower is better).
    pub fn bic(log_likelihood: f64, points: usize, components: usize, dim: usize) -> f64 {
        -2.0 * log_likelihood + (points as f64).ln() * Self::parameter_count(components, dim) as f64
    }

    /// Total log-likelihood of row-major N×D `data` (log-sum-exp over components).
    pub fn log_likelihood(&self, data: &[f64]) -> Result<f64, GmmError> {
        let d = self.dim;
        if data.len() % d != 0 {
            return Err(GmmError::Shape {
                len: data.len(),
                dim: d,
            });
        }
        let k = self.n_components();
        let (consts, inv_factors) = self.factor()?;
        let mut terms = vec![0.0; k];
        let mut z = vec![0.0; d];
        let mut total = 0.0;
        for x in data.chunks_exact(d) {
            for c in 0..k {
                terms[c] = consts[c]
                    - 0.5 * mahalanobis_sq(x, self.mean(c), &inv_factors[c * d * d..], d, &mut z);
            }
            total += log_sum_exp(&terms);
        }
        Ok(total)
    }

    /// Per component: ln π_k − ½D ln 2π − ½ ln|Σ_k| and the inverse Cholesky factor.
    fn factor(&self) -> Result<(Vec<f64>, Vec<f64>), GmmError> {
        let d = self.dim;
        let k = self.n_components();
        let mut consts = vec![0.0; k];
        let mut inv = vec![0.0; k * d * d];
        let mut l = vec![0.0; d * d];
        for c in 0..k {
            if !cholesky_lower(self.covariance(c), d, &mut l) {
                return Err(GmmError::NotPositiveDefinite { component: c });
            }
            lower_inverse(&l, d, &mut inv[c * d * d..(c + 1) * d * d]);
            consts[c] = self.weights[c].ln() - 0.5 * d as f64 * LN_2PI - half_log_det(&l, d);
        }
        Ok((consts, inv))
    }
}

/// (x − μ)ᵀ Σ⁻¹ (x − μ) = ‖U (x − μ)‖² with U = L⁻¹ (lower, row-major).
fn mahalanobis_sq(x: &[f64], mu: &[f64], u: &[f64], d: usize, z: &mut [f64]) -> f64 {
    for i in 0..d {
        z[i] = x[i] - mu[i];
    }
    let mut s = 0.0;
    for i in 0..d {
        let mut zi = 0.0;
        for j in 0..=i {
            zi += u[i * d + j] * z[j];
        }
        s += zi * zi;
    }
    s
}

/// ln Σ exp(t_i), stable for any range of t.
pub fn log_sum_exp(terms: &[f64]) -> f64 {
    let m = terms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + terms.iter().map(|t| (t - m).exp()).sum::<f64>().ln()
}

/// EM settings. The stopping rule is scikit-learn's: the change of the mean log-likelihood
/// per point below 1e-3 nats. The previous rule (relative 1e-6 of the total, ≈ 5e-6 nats per
/// point on 3-D data) made every K beyond the true one creep to the 200-iteration cap while
/// moving BIC by less than a nat; 200 iterations now only bound pathological runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EmConfig {
    /// Iteration cap per EM run.
    pub max_iterations: usize,
    /// Stop when |L_t − L_{t−1}| / N ≤ this (nats per point, scikit-learn's `tol`).
    pub tolerance: f64,
    /// k-means++ initialised runs per K without a warm start (the best log-likelihood is
    /// kept; at least 1).
    pub restarts: usize,
    /// In a K sweep, start K from the best (K−1) fit with its widest component split along
    /// its principal axis.
    pub warm_start: bool,
    /// k-means++ runs per K besides the warm start. 0: on the bench data (10,000 3-D
    /// points, K = 1..10) the split start converged in 3–7 iterations and a k-means++
    /// start only added its 10 screening iterations and its seeding (≈ 3/4 of the sweep's
    /// time) for a BIC curve within a few nats.
    pub warm_start_restarts: usize,
    /// λ added to every covariance diagonal, relative to the mean per-dimension variance of
    /// the data: λ = reg · mean_d var_d. 1e-6 (scikit-learn's absolute default, made
    /// scale-free) keeps a component on a few collinear points invertible while moving the
    /// log-likelihood by ≈ 1e-6 nats per point.
    pub regularization_relative: f64,
    /// Lloyd iterations after k-means++ seeding, before the first M-step.
    pub kmeans_iterations: usize,
    /// With several starting points for one K, each runs this many iterations and only
    /// the best continues; 0 runs every start to convergence.
    pub screening_iterations: usize,
    pub seed: u64,
}

impl Default for EmConfig {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            tolerance: 1e-3,
            restarts: 1,
            warm_start: true,
            warm_start_restarts: 0,
            regularization_relative: 1e-6,
            kmeans_iterations: 5,
            screening_iterations: 10,
            seed: 0,
        }
    }
}

/// One EM result: the mixture, its log-likelihood (evaluated at the returned parameters),
/// the log-likelihood after every iteration, and whether the tolerance was met.
#[derive(Debug, Clone)]
pub struct EmFit {
    pub gmm: Gmm,
    pub log_likelihood: f64,
    pub log_likelihood_trace: Vec<f64>,
    pub iterations: usize,
    pub converged: bool,
}

/// One point of the BIC curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BicPoint {
    pub components: usize,
    pub log_likelihood: f64,
    pub bic: f64,
}

/// Result of a K sweep: the fit with the lowest BIC and the whole curve.
#[derive(Debug, Clone)]
pub struct BicSelection {
    pub best: EmFit,
    pub curve: Vec<BicPoint>,
}

/// The generator of k-means++ start `restart` for `components` components: stream
/// (K, restart) of the seed, so a start depends on nothing but its own index.
fn start_rng(seed: u64, components: usize, restart: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((components as u64) << 32) | restart as u64);
    rng
}

/// A start after its first run: the parameters to continue from, and the run.
type Screened = (Params, EmFit);

/// k-means++ start `restart` for K = `components`, run `iterations` EM iterations.
fn kmeans_start(
    points: &Points,
    components: usize,
    restart: usize,
    iterations: usize,
    config: &EmConfig,
) -> Screened {
    let mut em = Em::new(points);
    em.init_kmeans_pp(
        components,
        config,
        &mut start_rng(config.seed, components, restart),
    );
    em.screen(iterations, config)
}

/// Iterations of a start's first run: the short screening run when it is one of several
/// starts, else the whole run.
fn first_run_iterations(starts: usize, config: &EmConfig) -> usize {
    let screen = config.screening_iterations.min(config.max_iterations);
    if starts > 1 && screen > 0 {
        screen
    } else {
        config.max_iterations
    }
}

/// Fits a K-component mixture to row-major N×D `data`: `restarts` k-means++ starts (in
/// parallel), each screened by a short run, the best continued to convergence.
pub fn fit(
    data: &[f64],
    dim: usize,
    components: usize,
    config: &EmConfig,
) -> Result<EmFit, GmmError> {
    let points = Points::new(data, dim, components)?;
    let starts = config.restarts.max(1);
    let iterations = first_run_iterations(starts, config);
    let screened: Vec<Screened> = (0..starts)
        .into_par_iter()
        .map(|r| kmeans_start(&points, components, r, iterations, config))
        .collect();
    Ok(Em::new(&points).best_of(screened, config))
}

/// EM started from `init` (same dimension as the data) instead of a k-means++ seeding: the
/// "optimised model" update of thesis §8.1.2, which keeps the previous mixture's components
/// and moves them to the new data. λ of `config` is added to every covariance each M-step.
pub fn fit_from(data: &[f64], init: &Gmm, config: &EmConfig) -> Result<EmFit, GmmError> {
    let points = Points::new(data, init.dim, init.n_components())?;
    let mut em = Em::new(&points);
    em.lambda_from(config);
    em.load(Params {
        weights: init.weights.clone(),
        means: init.means.clone(),
        covs: init.covariances.clone(),
    });
    Ok(em.run(config.max_iterations, config.tolerance))
}

/// Fits K = 1..=k_max and returns the lowest-BIC fit with the curve. K is capped at the
/// number of points. K = 1 starts from k-means++ (`restarts` runs); every further K from the
/// split of the K − 1 fit plus `warm_start_restarts` k-means++ runs. The k-means++ starts
/// of all K are seeded and screened in parallel; the chain over K runs on the calling
/// thread as they arrive: it screens K's split start, keeps the best start of K (the split
/// first on ties) and continues it, while the starts of larger K are still running.
/// `progress` sees one unit per K fitted.
pub fn select_by_bic(
    data: &[f64],
    dim: usize,
    k_max: usize,
    config: &EmConfig,
    progress: &Progress,
) -> Result<BicSelection, GmmError> {
    if k_max == 0 {
        return Err(GmmError::ZeroComponents);
    }
    let points = Points::new(data, dim, 1)?;
    let n = points.n;
    let k_top = k_max.min(n);
    let warm = |k: usize| config.warm_start && k > 1;
    let restarts = |k: usize| {
        if warm(k) {
            config.warm_start_restarts
        } else {
            config.restarts.max(1)
        }
    };
    let starts_of = |k: usize| restarts(k) + usize::from(warm(k));
    let jobs: Vec<(usize, usize)> = (1..=k_top)
        .flat_map(|k| (0..restarts(k)).map(move |r| (k, r)))
        .collect();
    let mut em = Em::new(&points);
    let mut curve = Vec::with_capacity(k_top);
    let mut best: Option<(f64, EmFit)> = None;
    let mut previous: Option<Gmm> = None;
    // The k-means++ starts of the next K of the chain, as they arrive.
    let mut arrived: Vec<Screened> = Vec::new();
    let mut next_k = 1;
    let stage = progress.stage("EM + BIC, K", k_top as u64);
    let mut advance = |arrived: &mut Vec<Screened>| {
        while next_k <= k_top && arrived.len() >= restarts(next_k) {
            let k = next_k;
            let mut candidates = Vec::with_capacity(starts_of(k));
            if let (true, Some(prev)) = (warm(k), &previous) {
                em.init_split(prev, config);
                candidates.push(em.screen(first_run_iterations(starts_of(k), config), config));
            }
            candidates.extend(arrived.drain(..restarts(k)));
            let fit_k = em.best_of(candidates, config);
            let bic = Gmm::bic(fit_k.log_likelihood, n, k, dim);
            curve.push(BicPoint {
                components: k,
                log_likelihood: fit_k.log_likelihood,
                bic,
            });
            previous = Some(fit_k.gmm.clone());
            if best.as_ref().is_none_or(|(b, _)| bic < *b) {
                best = Some((bic, fit_k));
            }
            stage.set_message(format_args!("K = {k}: BIC {bic:.1}"));
            stage.inc(1);
            next_k += 1;
        }
    };
    for_each_ordered(
        &jobs,
        |_, &(k, r)| {
            kmeans_start(
                &points,
                k,
                r,
                first_run_iterations(starts_of(k), config),
                config,
            )
        },
        &mut |_, screened| {
            arrived.push(screened);
            advance(&mut arrived);
        },
    );
    advance(&mut arrived);
    Ok(BicSelection {
        best: best.expect("K = 1 always runs").1,
        curve,
    })
}

/// Largest dimension with a specialised (unrolled) EM pass: SEDS joint spaces of 6-D
/// states are 12-D.
pub const MAX_DIM: usize = 12;

/// Parameters of a run in progress.
#[derive(Debug, Clone)]
struct Params {
    weights: Vec<f64>,
    means: Vec<f64>,
    covs: Vec<f64>,
}

/// The data of a fit, checked, in the two layouts the passes read; shared by the runs.
struct Points {
    n: usize,
    d: usize,
    /// N×D row-major copy of the data (the fused pass reads one point at a time).
    rows: Vec<f64>,
    /// D×N columns for the k-means passes, which vectorise over points.
    cols: Vec<f64>,
    mean_variance: f64,
}

/// The state of one EM run over shared [`Points`], reused across its starts and K.
struct Em<'p> {
    n: usize,
    d: usize,
    rows: &'p [f64],
    cols: &'p [f64],
    mean_variance: f64,
    lambda: f64,
    k: usize,
    params: Params,
    // Factors of the current parameters: packed lower-triangular L⁻¹ and ln π − ½ ln|Σ| − ½D ln 2π.
    inv_packed: Vec<f64>,
    log_norm: Vec<f64>,
    /// K × (1 + D + D(D+1)/2) sufficient statistics about the current means.
    stats: Vec<f64>,
    // Per-point scratch of the fused pass: K log-terms and K×D residuals.
    terms: Vec<f64>,
    residuals: Vec<f64>,
    // k-means scratch (N each).
    nearest: Vec<f64>,
    dist: Vec<f64>,
    labels: Vec<usize>,
}

fn tri_len(d: usize) -> usize {
    d * (d + 1) / 2
}

impl Points {
    fn new(data: &[f64], d: usize, k_min: usize) -> Result<Self, GmmError> {
        if d == 0 {
            return Err(GmmError::ZeroDimension);
        }
        if d > MAX_DIM {
            return Err(GmmError::TooManyDimensions { dim: d });
        }
        if k_min == 0 {
            return Err(GmmError::ZeroComponents);
        }
        if data.len() % d != 0 {
            return Err(GmmError::Shape {
                len: data.len(),
                dim: d,
            });
        }
        let n = data.len() / d;
        if n < k_min {
            return Err(GmmError::TooFewPoints {
                points: n,
                components: k_min,
            });
        }
        let mut cols = vec![0.0; d * n];
        for (p, x) in data.chunks_exact(d).enumerate() {
            for i in 0..d {
                if !x[i].is_finite() {
                    return Err(GmmError::NonFinite { point: p, dim: i });
                }
                cols[i * n + p] = x[i];
            }
        }
        let mut mean_var = 0.0;
        for i in 0..d {
            let c = &cols[i * n..(i + 1) * n];
            let m = sum(c) / n as f64;
            mean_var += c.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n as f64;
        }
        mean_var /= d as f64;
        Ok(Self {
            n,
            d,
            rows: data.to_vec(),
            cols,
            mean_variance: mean_var,
        })
    }
}

impl<'p> Em<'p> {
    fn new(points: &'p Points) -> Self {
        let n = points.n;
        Self {
            n,
            d: points.d,
            rows: &points.rows,
            cols: &points.cols,
            mean_variance: points.mean_variance,
            lambda: 0.0,
            k: 0,
            params: Params {
                weights: Vec::new(),
                means: Vec::new(),
                covs: Vec::new(),
            },
            inv_packed: Vec::new(),
            log_norm: Vec::new(),
            stats: Vec::new(),
            terms: Vec::new(),
            residuals: Vec::new(),
            nearest: vec![0.0; n],
            dist: vec![0.0; n],
            labels: vec![0; n],
        }
    }

    fn lambda_from(&mut self, config: &EmConfig) {
        // A constant data set (variance 0) still gets a positive λ so Cholesky succeeds.
        let scale = if self.mean_variance > 0.0 {
            self.mean_variance
        } else {
            1.0
        };
        self.lambda = config.regularization_relative * scale;
    }

    /// Sizes the per-K buffers.
    fn set_k(&mut self, k: usize) {
        let d = self.d;
        self.k = k;
        self.params.weights.resize(k, 0.0);
        self.params.means.resize(k * d, 0.0);
        self.params.covs.resize(k * d * d, 0.0);
        self.inv_packed.resize(k * tri_len(d), 0.0);
        self.log_norm.resize(k, 0.0);
        self.stats.resize(k * (1 + d + tri_len(d)), 0.0);
        self.terms.resize(k, 0.0);
        self.residuals.resize(k * d, 0.0);
    }

    fn save(&self) -> Params {
        self.params.clone()
    }

    fn load(&mut self, p: Params) {
        self.set_k(p.weights.len());
        self.params = p;
    }

    /// The first run of the current start, `iterations` long: the parameters to continue
    /// from (`save` after `run` holds those of the next M-step) and the run.
    fn screen(&mut self, iterations: usize, config: &EmConfig) -> Screened {
        let run = self.run(iterations, config.tolerance);
        (self.save(), run)
    }

    /// Of the screened starts (Biernacki, Celeux & Govaert 2003, "small EM": short runs
    /// when there are several) the one with the highest log-likelihood, the first on ties,
    /// continues to convergence. A single start was run to convergence by its screening.
    fn best_of(&mut self, candidates: Vec<Screened>, config: &EmConfig) -> EmFit {
        let screen = config.screening_iterations.min(config.max_iterations);
        let many = candidates.len() > 1 && screen > 0;
        let mut best: Option<Screened> = None;
        for c in candidates {
            if best
                .as_ref()
                .is_none_or(|(_, b)| c.1.log_likelihood > b.log_likelihood)
            {
                best = Some(c);
            }
        }
        let (params, mut run) = best.expect("at least one candidate");
        if many && !run.converged {
            self.lambda_from(config);
            self.load(params);
            let more = self.run(config.max_iterations - run.iterations, config.tolerance);
            run.log_likelihood_trace
                .extend_from_slice(&more.log_likelihood_trace);
            run = EmFit {
                iterations: run.iterations + more.iterations,
                log_likelihood_trace: run.log_likelihood_trace,
                ..more
            };
        }
        run
    }

    /// k-means++ seeding and Lloyd iterations; the first parameters are the clusters'
    /// proportions, means and covariances (+λI).
    fn init_kmeans_pp(&mut self, k: usize, config: &EmConfig, rng: &mut ChaCha8Rng) {
        let (n, d) = (self.n, self.d);
        self.lambda_from(config);
        self.set_k(k);
        let mut centres = vec![0.0; k * d];
        let first = rng.random_range(0..n);
        for i in 0..d {
            centres[i] = self.cols[i * n + first];
        }
        self.nearest.iter_mut().for_each(|v| *v = f64::INFINITY);
        for c in 0..k {
            if c > 0 {
                // Next centre with probability ∝ squared distance to the nearest chosen one.
                let total = sum(&self.nearest);
                let chosen = if total > 0.0 {
                    let mut target = rng.random::<f64>() * total;
                    let mut idx = n - 1;
                    for (p, w) in self.nearest.iter().enumerate() {
                        target -= w;
                        if target <= 0.0 {
                            idx = p;
                            break;
                        }
                    }
                    idx
                } else {
                    rng.random_range(0..n)
                };
                for i in 0..d {
                    centres[c * d + i] = self.cols[i * n + chosen];
                }
            }
            self.squared_distances(&centres[c * d..(c + 1) * d]);
            for (m, a) in self.nearest.iter_mut().zip(&self.dist) {
                *m = m.min(*a);
            }
        }
        let mut counts = vec![0usize; k];
        for iter in 0..=config.kmeans_iterations {
            self.nearest.iter_mut().for_each(|v| *v = f64::INFINITY);
            for c in 0..k {
                self.squared_distances(&centres[c * d..(c + 1) * d]);
                for p in 0..n {
                    if self.dist[p] < self.nearest[p] {
                        self.nearest[p] = self.dist[p];
                        self.labels[p] = c;
                    }
                }
            }
            if iter == config.kmeans_iterations {
                break;
            }
            centres.iter_mut().for_each(|v| *v = 0.0);
            counts.iter_mut().for_each(|v| *v = 0);
            for (p, x) in self.rows.chunks_exact(d).enumerate() {
                let c = self.labels[p];
                counts[c] += 1;
                for i in 0..d {
                    centres[c * d + i] += x[i];
                }
            }
            for c in 0..k {
                if counts[c] == 0 {
                    // An empty cluster restarts at a random point.
                    let p = rng.random_range(0..n);
                    centres[c * d..(c + 1) * d].copy_from_slice(&self.rows[p * d..(p + 1) * d]);
                } else {
                    for i in 0..d {
                        centres[c * d + i] /= counts[c] as f64;
                    }
                }
            }
        }
        // Hard-assignment statistics about the centres, then the usual M-step.
        self.params.means.copy_from_slice(&centres);
        let stride = 1 + d + tri_len(d);
        self.stats.iter_mut().for_each(|v| *v = 0.0);
        for (p, x) in self.rows.chunks_exact(d).enumerate() {
            let c = self.labels[p];
            let s = &mut self.stats[c * stride..(c + 1) * stride];
            s[0] += 1.0;
            let mut t = 1 + d;
            for i in 0..d {
                let ri = x[i] - centres[c * d + i];
                s[1 + i] += ri;
                for j in 0..=i {
                    s[t] += ri * (x[j] - centres[c * d + j]);
                    t += 1;
                }
            }
        }
        self.m_step();
    }

    fn squared_distances(&mut self, centre: &[f64]) {
        let n = self.n;
        self.dist.iter_mut().for_each(|v| *v = 0.0);
        for (i, &ci) in centre.iter().enumerate() {
            for (a, x) in self.dist.iter_mut().zip(&self.cols[i * n..(i + 1) * n]) {
                *a += (x - ci) * (x - ci);
            }
        }
    }

    /// Starts K+1 components from `prev` (K components) by splitting the component with the
    /// largest π·λ_max along its principal axis: means μ ± √λ_max·v, that variance quartered.
    fn init_split(&mut self, prev: &Gmm, config: &EmConfig) {
        let d = self.d;
        self.lambda_from(config);
        let k = prev.n_components() + 1;
        self.set_k(k);
        let mut widest = (0, f64::NEG_INFINITY, 0.0, vec![0.0; d]);
        for c in 0..prev.n_components() {
            let m = nalgebra::DMatrix::from_row_slice(d, d, prev.covariance(c));
            let eig = nalgebra::SymmetricEigen::new(m);
            let (imax, lmax) =
                eig.eigenvalues
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::NEG_INFINITY),
                        |a, (i, &v)| if v > a.1 { (i, v) } else { a },
                    );
            let score = prev.weights[c] * lmax;
            if score > widest.1 {
                widest = (
                    c,
                    score,
                    lmax,
                    eig.eigenvectors.column(imax).iter().cloned().collect(),
                );
            }
        }
        let (split, _, lmax, v) = widest;
        let p = &mut self.params;
        p.weights[..k - 1].copy_from_slice(&prev.weights);
        p.means[..(k - 1) * d].copy_from_slice(&prev.means);
        p.covs[..(k - 1) * d * d].copy_from_slice(&prev.covariances);
        let half = prev.weights[split] / 2.0;
        p.weights[split] = half;
        p.weights[k - 1] = half;
        let s = lmax.max(0.0).sqrt();
        let mut cov = prev.covariance(split).to_vec();
        for i in 0..d {
            for j in 0..d {
                cov[i * d + j] -= 0.75 * lmax * v[i] * v[j];
            }
            cov[i * d + i] += self.lambda;
        }
        for i in 0..d {
            let m = prev.mean(split)[i];
            p.means[split * d + i] = m - s * v[i];
            p.means[(k - 1) * d + i] = m + s * v[i];
        }
        p.covs[split * d * d..(split + 1) * d * d].copy_from_slice(&cov);
        p.covs[(k - 1) * d * d..k * d * d].copy_from_slice(&cov);
    }

    /// Factors of the current parameters. A covariance that is not positive definite (only
    /// possible with λ = 0 after a collapse) makes its component absent (ln-weight −∞).
    fn factor(&mut self) {
        let d = self.d;
        let t = tri_len(d);
        let mut l = [0.0; MAX_DIM * MAX_DIM];
        let mut u = [0.0; MAX_DIM * MAX_DIM];
        for c in 0..self.k {
            let cov = &self.params.covs[c * d * d..(c + 1) * d * d];
            if !cholesky_lower(cov, d, &mut l[..d * d]) {
                self.log_norm[c] = f64::NEG_INFINITY;
                self.inv_packed[c * t..(c + 1) * t]
                    .iter_mut()
                    .for_each(|v| *v = 0.0);
                continue;
            }
            lower_inverse(&l[..d * d], d, &mut u[..d * d]);
            let packed = &mut self.inv_packed[c * t..(c + 1) * t];
            let mut q = 0;
            for i in 0..d {
                for j in 0..=i {
                    packed[q] = u[i * d + j];
                    q += 1;
                }
            }
            self.log_norm[c] = self.params.weights[c].ln()
                - 0.5 * d as f64 * LN_2PI
                - half_log_det(&l[..d * d], d);
        }
    }

    /// One fused E/M pass over the data at the current parameters: returns their
    /// log-likelihood and leaves the sufficient statistics of the next M-step in `stats`.
    fn pass(&mut self) -> f64 {
        self.factor();
        match self.d {
            1 => self.pass_d::<1>(),
            2 => self.pass_d::<2>(),
            3 => self.pass_d::<3>(),
            4 => self.pass_d::<4>(),
            5 => self.pass_d::<5>(),
            6 => self.pass_d::<6>(),
            7 => self.pass_d::<7>(),
            8 => self.pass_d::<8>(),
            9 => self.pass_d::<9>(),
            10 => self.pass_d::<10>(),
            11 => self.pass_d::<11>(),
            12 => self.pass_d::<12>(),
            d => unreachable!("Em::new refuses D = {d} > MAX_DIM"),
        }
    }

    /// The pass for a compile-time D, so the per-point loops over dimensions unroll. Per
    /// point: residuals r_k = x − μ_k, ln π_k N(x | k) through the packed L_k⁻¹,
    /// responsibilities by log-sum-exp, then the statistics Σw, Σw r, Σw r rᵀ about μ_k
    /// (shifting by the current mean keeps the one-pass covariance free of cancellation).
    fn pass_d<const D: usize>(&mut self) -> f64 {
        let k = self.k;
        let t = tri_len(D);
        let stride = 1 + D + t;
        self.stats.iter_mut().for_each(|v| *v = 0.0);
        let means = &self.params.means[..k * D];
        let inv = &self.inv_packed[..k * t];
        let log_norm = &self.log_norm[..k];
        let terms = &mut self.terms[..k];
        let residuals = &mut self.residuals[..k * D];
        let stats = &mut self.stats[..k * stride];
        let mut total = 0.0;
        for x in self.rows.chunks_exact(D) {
            let x: &[f64; D] = x.try_into().expect("chunks_exact(D)");
            let mut max = f64::NEG_INFINITY;
            for c in 0..k {
                let mu = &means[c * D..(c + 1) * D];
                let u = &inv[c * t..(c + 1) * t];
                let r = &mut residuals[c * D..(c + 1) * D];
                let mut q = 0.0;
                let mut p = 0;
                for i in 0..D {
                    r[i] = x[i] - mu[i];
                    let mut z = 0.0;
                    for j in 0..=i {
                        z += u[p + j] * r[j];
                    }
                    p += i + 1;
                    q += z * z;
                }
                let lt = log_norm[c] - 0.5 * q;
                terms[c] = lt;
                max = max.max(lt);
            }
            let mut s = 0.0;
            for lt in terms.iter_mut() {
                let e = exp_nonpositive(*lt - max);
                *lt = e;
                s += e;
            }
            total += max + s.ln();
            let inv_s = 1.0 / s;
            for c in 0..k {
                let w = terms[c] * inv_s;
                // Weights below 1e-18 change no statistic beyond rounding (relative 1e-18
                // per point against sums of O(1)); skipping them saves the D(D+3)/2 + 1
                // accumulations for components far from the point.
                if w < 1e-18 {
                    continue;
                }
                let r = &residuals[c * D..(c + 1) * D];
                let st = &mut stats[c * stride..(c + 1) * stride];
                st[0] += w;
                let mut q = 1 + D;
                for i in 0..D {
                    let wr = w * r[i];
                    st[1 + i] += wr;
                    for j in 0..=i {
                        st[q + j] += wr * r[j];
                    }
                    q += i + 1;
                }
            }
        }
        total
    }

    /// M-step from `stats` (about the current means): weights, means, covariances + λI.
    fn m_step(&mut self) {
        let (d, k) = (self.d, self.k);
        let stride = 1 + d + tri_len(d);
        let p = &mut self.params;
        let mut total = 0.0;
        for c in 0..k {
            let s = &self.stats[c * stride..(c + 1) * stride];
            // 10·ε floor as in scikit-learn: an emptied component keeps finite parameters
            // (its weight ≈ 1e-15/N makes it irrelevant) instead of dividing by zero.
            let nk = s[0] + 10.0 * f64::EPSILON;
            total += nk;
            p.weights[c] = nk;
            let mut shift = [0.0; MAX_DIM];
            for i in 0..d {
                shift[i] = s[1 + i] / nk;
                p.means[c * d + i] += shift[i];
            }
            let cov = &mut p.covs[c * d * d..(c + 1) * d * d];
            let mut q = 1 + d;
            for i in 0..d {
                for j in 0..=i {
                    let v = s[q + j] / nk - shift[i] * shift[j];
                    cov[i * d + j] = v;
                    cov[j * d + i] = v;
                }
                q += i + 1;
                cov[i * d + i] += self.lambda;
            }
        }
        p.weights.iter_mut().for_each(|w| *w /= total);
    }

    /// EM from the current parameters until |ΔL| ≤ tol·N or `max_iterations` M-steps.
    /// The returned mixture is the one the final log-likelihood was evaluated at; the
    /// current parameters are left one M-step further (to continue a screened run).
    fn run(&mut self, max_iterations: usize, tolerance: f64) -> EmFit {
        let mut trace = Vec::with_capacity(max_iterations + 1);
        let mut previous = f64::NAN;
        let mut iterations = 0;
        loop {
            let ll = self.pass();
            trace.push(ll);
            let converged = iterations > 0 && (ll - previous).abs() <= tolerance * self.n as f64;
            if converged || iterations == max_iterations {
                let fit = EmFit {
                    gmm: Gmm {
                        dim: self.d,
                        weights: self.params.weights.clone(),
                        means: self.params.means.clone(),
                        covariances: self.params.covs.clone(),
                    },
                    log_likelihood: ll,
                    log_likelihood_trace: trace,
                    iterations,
                    converged,
                };
                self.m_step();
                return fit;
            }
            self.m_step();
            previous = ll;
            iterations += 1;
        }
    }
}

/// Draws `n` points (row-major) from a mixture, seeded; used by tests and benches.
pub fn sample(gmm: &Gmm, n: usize, seed: u64) -> Vec<f64> {
    use rand_distr::{Distribution, StandardNormal};
    let d = gmm.dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut chols = vec![0.0; gmm.n_components() * d * d];
    for c in 0..gmm.n_components() {
        let ok = cholesky_lower(gmm.covariance(c), d, &mut chols[c * d * d..(c + 1) * d * d]);
        assert!(ok, "sample: Gmm invariant (PD covariances) violated");
    }
    let mut out = Vec::with_capacity(n * d);
    let mut z = vec![0.0; d];
    for _ in 0..n {
        let mut u: f64 = rng.random();
        let mut c = 0;
        while c + 1 < gmm.n_components() && u >= gmm.weights[c] {
            u -= gmm.weights[c];
            c += 1;
        }
        for v in z.iter_mut() {
            *v = StandardNormal.sample(&mut rng);
        }
        let l = &chols[c * d * d..(c + 1) * d * d];
        for i in 0..d {
            let mut x = gmm.mean(c)[i];
            for j in 0..=i {
                x += l[i * d + j] * z[j];
            }
            out.push(x);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// Three well-separated 3-D components (means 10 apart, unit-scale covariances).
    fn three_component_truth() -> Gmm {
        Gmm::new(
            3,
            vec![0.5, 0.3, 0.2],
            vec![0.0, 0.0, 0.0, 10.0, 0.0, 5.0, -5.0, 10.0, 0.0],
            vec![
                1.0, 0.3, 0.0, 0.3, 0.5, 0.1, 0.0, 0.1, 0.8, //
                0.6, -0.2, 0.0, -0.2, 1.2, 0.0, 0.0, 0.0, 0.4, //
                1.5, 0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0, 0.9,
            ],
        )
        .unwrap()
    }

    /// Independent density: π N(x; μ, Σ) with nalgebra's inverse and determinant.
    fn naive_log_likelihood(g: &Gmm, data: &[f64]) -> f64 {
        let d = g.dim;
        let mut total = 0.0;
        for x in data.chunks_exact(d) {
            let x = DVector::from_row_slice(x);
            let mut p = 0.0;
            for c in 0..g.n_components() {
                let s = DMatrix::from_row_slice(d, d, g.covariance(c));
                let r = &x - DVector::from_row_slice(g.mean(c));
                let q = (r.transpose() * s.clone().try_inverse().unwrap() * &r)[(0, 0)];
                let norm = ((2.0 * std::f64::consts::PI).powi(d as i32) * s.determinant()).sqrt();
                p += g.weights[c] * (-0.5 * q).exp() / norm;
            }
            total += p.ln();
        }
        total
    }

    #[test]
    fn em_log_likelihood_never_decreases() {
        // Overlapping components (means 2.5 apart at unit scale), so EM needs many
        // iterations; on the separated mixture it converges in one.
        let mut overlapping = three_component_truth();
        overlapping.means.iter_mut().for_each(|m| *m *= 0.25);
        let data = sample(&overlapping, 2000, 1);
        // Without regularisation EM is an exact ascent method: allow only rounding, 1e-12
        // relative. With λ = 1e-6·var the M-step is off the exact maximiser by O(λ), so
        // allow 1e-9 relative.
        for (reg, tol) in [(0.0, 1e-12), (1e-6, 1e-9)] {
            for k in [2, 3, 5] {
                let config = EmConfig {
                    regularization_relative: reg,
                    tolerance: 1e-12,
                    seed: k as u64,
                    ..Default::default()
                };
                let run = fit(&data, 3, k, &config).unwrap();
                assert!(
                    run.log_likelihood_trace.len() > 10,
                    "K={k}: {} iterations",
                    run.iterations
                );
                for w in run.log_likelihood_trace.windows(2) {
                    assert!(
                        w[1] >= w[0] - tol * w[0].abs(),
                        "K={k} reg={reg}: {} -> {}",
                        w[0],
                        w[1]
                    );
                }
            }
        }
    }

    #[test]
    fn reported_log_likelihood_matches_direct_density() {
        let data = sample(&three_component_truth(), 1500, 2);
        for k in [1, 3, 4] {
            let run = fit(
                &data,
                3,
                k,
                &EmConfig {
                    seed: 7,
                    ..Default::default()
                },
            )
            .unwrap();
            let direct = naive_log_likelihood(&run.gmm, &data);
            let rel = (run.log_likelihood - direct).abs() / direct.abs();
            assert!(
                rel < 1e-9,
                "K={k}: EM {} vs direct {direct} (rel {rel:e})",
                run.log_likelihood
            );
            let method = run.gmm.log_likelihood(&data).unwrap();
            assert!((method - direct).abs() / direct.abs() < 1e-9);
        }
    }

    #[test]
    fn fit_from_keeps_the_components_in_order_and_converges() {
        // Started from the truth shifted by 0.5 in every mean, EM moves each component back
        // to its own truth (same index: no relabelling), within the tolerances of
        // `em_recovers_well_separated_mixture` (≈ 4 standard errors), and never lowers the
        // log-likelihood.
        let truth = three_component_truth();
        let data = sample(&truth, 6000, 5);
        let mut init = truth.clone();
        init.means.iter_mut().for_each(|m| *m += 0.5);
        let run = fit_from(&data, &init, &EmConfig::default()).unwrap();
        assert!(run.converged);
        assert!(run
            .log_likelihood_trace
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-9));
        for c in 0..3 {
            assert!((run.gmm.weights[c] - truth.weights[c]).abs() < 0.03);
            for i in 0..3 {
                assert!(
                    (run.gmm.mean(c)[i] - truth.mean(c)[i]).abs() < 0.15,
                    "mean {c},{i}"
                );
            }
        }
        // Data that are not rows of the start's dimension are refused.
        let flat: Vec<f64> = data.iter().take(601).cloned().collect();
        assert!(fit_from(
            &flat,
            &Gmm::new(2, vec![1.0], vec![0.0; 2], vec![1.0, 0.0, 0.0, 1.0]).unwrap(),
            &EmConfig::default()
        )
        .is_err());
    }

    #[test]
    fn em_recovers_well_separated_mixture() {
        let truth = three_component_truth();
        let n = 6000;
        let data = sample(&truth, n, 3);
        let run = fit(
            &data,
            3,
            3,
            &EmConfig {
                restarts: 3,
                seed: 11,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(run.converged);
        // Tolerances ≈ 4 standard errors with ≥ 1200 points per component: weights
        // √(0.25/6000) ≈ 0.0065 → 0.03; means σ/√1200 ≤ 0.035 → 0.15; covariance entries
        // ≈ σ²√(2/1200) ≤ 0.06 → 0.25.
        for c in 0..3 {
            let m = truth.mean(c);
            let e = (0..3)
                .min_by(|&a, &b| {
                    let da: f64 = (0..3).map(|i| (run.gmm.mean(a)[i] - m[i]).powi(2)).sum();
                    let db: f64 = (0..3).map(|i| (run.gmm.mean(b)[i] - m[i]).powi(2)).sum();
                    da.total_cmp(&db)
                })
                .unwrap();
            assert!((run.gmm.weights[e] - truth.weights[c]).abs() < 0.03);
            for i in 0..3 {
                assert!((run.gmm.mean(e)[i] - m[i]).abs() < 0.15, "mean {c},{i}");
            }
            for (a, b) in run.gmm.covariance(e).iter().zip(truth.covariance(c)) {
                assert!((a - b).abs() < 0.25, "cov of {c}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn bic_selects_true_component_count() {
        let data = sample(&three_component_truth(), 3000, 4);
        let sel = select_by_bic(
            &data,
            3,
            8,
            &EmConfig {
                seed: 5,
                ..Default::default()
            },
            &Progress::quiet(),
        )
        .unwrap();
        assert_eq!(sel.best.gmm.n_components(), 3, "curve {:?}", sel.curve);
        assert_eq!(sel.curve.len(), 8);
        for p in &sel.curve {
            let expected = -2.0 * p.log_likelihood
                + (3000f64).ln() * Gmm::parameter_count(p.components, 3) as f64;
            assert!((p.bic - expected).abs() < 1e-9 * expected.abs());
        }
        // 2-D, 5 components on a ring, radius 8, unit variances.
        let mut means = Vec::new();
        let mut covs = Vec::new();
        for c in 0..5 {
            let a = c as f64 * 2.0 * std::f64::consts::PI / 5.0;
            means.extend([8.0 * a.cos(), 8.0 * a.sin()]);
            covs.extend([1.0, 0.0, 0.0, 1.0]);
        }
        let ring = Gmm::new(2, vec![0.2; 5], means, covs).unwrap();
        let data = sample(&ring, 2500, 6);
        let sel = select_by_bic(
            &data,
            2,
            10,
            &EmConfig {
                seed: 8,
                ..Default::default()
            },
            &Progress::quiet(),
        )
        .unwrap();
        assert_eq!(sel.best.gmm.n_components(), 5, "curve {:?}", sel.curve);
    }

    /// The k-means++ starts run in parallel, each from its own stream: a BIC sweep with a
    /// k-means++ start beside every warm start, and a fit with 4 restarts, give the same
    /// mixtures bit for bit on a 1-thread and a 2-thread pool.
    #[test]
    fn fits_are_bit_identical_for_any_thread_count() {
        let mut overlapping = three_component_truth();
        overlapping.means.iter_mut().for_each(|m| *m *= 0.3);
        let data = sample(&overlapping, 1500, 9);
        let config = EmConfig {
            seed: 21,
            restarts: 3,
            warm_start_restarts: 1,
            ..Default::default()
        };
        let bits = |g: &Gmm| {
            [&g.weights, &g.means, &g.covariances]
                .iter()
                .flat_map(|v| v.iter().map(|x| x.to_bits()))
                .collect::<Vec<_>>()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let sel = select_by_bic(&data, 3, 6, &config, &Progress::quiet()).unwrap();
                let one = fit(
                    &data,
                    3,
                    4,
                    &EmConfig {
                        restarts: 4,
                        ..config.clone()
                    },
                )
                .unwrap();
                let curve: Vec<_> = sel
                    .curve
                    .iter()
                    .map(|p| (p.components, p.log_likelihood.to_bits(), p.bic.to_bits()))
                    .collect();
                (curve, bits(&sel.best.gmm), bits(&one.gmm), one.iterations)
            })
        };
        let serial = run(1);
        assert_eq!(serial.0.len(), 6);
        assert_eq!(serial, run(2));
    }

    #[test]
    fn parameter_count_matches_scikit_learn() {
        // scikit-learn `_n_parameters` for 'full': K·D(D+1)/2 + K·D + K − 1; K=4, D=3: 24+12+3.
        assert_eq!(Gmm::parameter_count(4, 3), 39);
        assert_eq!(Gmm::parameter_count(1, 2), 5);
    }

    #[test]
    fn refuses_bad_input() {
        assert_eq!(
            fit(&[1.0, 2.0, 3.0], 2, 1, &EmConfig::default()).unwrap_err(),
            GmmError::Shape { len: 3, dim: 2 }
        );
        assert_eq!(
            fit(&[1.0, f64::NAN], 2, 1, &EmConfig::default()).unwrap_err(),
            GmmError::NonFinite { point: 0, dim: 1 }
        );
        assert_eq!(
            fit(&[1.0, 2.0], 2, 2, &EmConfig::default()).unwrap_err(),
            GmmError::TooFewPoints {
                points: 1,
                components: 2
            }
        );
        assert!(matches!(
            Gmm::new(1, vec![1.0], vec![0.0], vec![-1.0]),
            Err(GmmError::NotPositiveDefinite { component: 0 })
        ));
    }
}
