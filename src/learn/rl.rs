//! Reinforcement learning on the corridor-following GMM (thesis ch. 8, SPEC §6): value
//! iteration with the learned dynamical system ẋ = f(ω, α, β) as the world model, the
//! trajectories it finds refitted into a new model, until two successive models differ by a
//! Cauchy–Schwarz divergence below 1 and every start succeeds.
//!
//! One iteration (Algorithm 1, Fig. 8.5): from each start, 60 steps of dt = 0.3 s; at every
//! step each action a = ω + {0, −3, −2, −1, +3, +2, +1} °/s is scored by
//! Q(s, a) = R + γ Σ P V(s′): GMR of the model at (a, α, β) gives the Gaussian N(ξ̂, Σ̂) of
//! ẋ with Σ̂ = Σ h_k² Σ̂_k, 10 samples of it give the next states s′ = s + ẋ dt (P = 1/10
//! each, the thesis's 77 states), and V(s′) is the discounted reward of following the
//! model's own GMR dynamics from s′ for the rest of the horizon (25 steps dense, 40 sparse,
//! γ = 0.99). This is the thesis's "Q for n time steps using the current GMM": the value
//! function is not tabulated on a grid (the state is continuous) but evaluated by these
//! model rollouts where it is needed. The best action is executed in a reference corridor
//! (kinematics of the Pioneer at constant speed: β̇ = ω, ẏ = v sin β, α = atan(y / L)),
//! and the next state's ω is that state-action's GMR prediction a + ω̇ dt (step 2,
//! S′ = Ṡ dt + S): the offsets perturb the model's own rotational acceleration instead of
//! replacing it, so an action step can turn as hard as the demonstrations did;
//! a rollout is kept if it stays in the corridor and the dense reward of its final state is
//! above 0.55 (the thesis's threshold; the sparse reward is 0 or −1, so the filter reads the
//! dense scale for both). Too few successes among the 14 starts (fewer than 14) add the 10
//! starts near the centre. Successful rollouts are kept for all later refits (Algorithm 1:
//! "add trajectory … for future training"), mirrored, thinned to 2000 pairs; with none yet,
//! the iteration's failed ones stand in (§8.2).
//!
//! Beyond the thesis's description, two choices it leaves open: the look-ahead's last state
//! is valued by the previous iteration's V_k (the visited states' max_a Q on a grid, see
//! [`ValueTable`]), so the effective horizon grows by one look-ahead per iteration; and a
//! flat Q (every action within 1e-3, the sparse reward far from anything valued) keeps ω,
//! which is acting as the model does, instead of picking by rounding noise. Refits may
//! keep the demonstrations the initial model was learned from beside the rollouts
//! ([`RlInit::demonstrations`], `--demos`).
//!
//! The model of a SEDS file is the joint Gaussian per component over (x, ẋ):
//! mean (μ_k, A_k μ_k), covariance [[Σ_k, Σ_k A_kᵀ], [A_k Σ_k, A_k Σ_k A_kᵀ + R_k]], whose
//! GMR mean is exactly the SEDS field Σ h_k A_k x and whose conditional covariance is R_k,
//! the responsibility-weighted covariance of the residuals ẋ − A_k x on the data the model
//! was fitted to. The divergence is taken between these joint mixtures. Refits: "new" is EM
//! with K by BIC and SEDS, "optimized" is EM started from the previous joint mixture, then
//! SEDS (the thesis's two updates).

use anyhow::{Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use super::divergence::cauchy_schwarz;
use super::gmm::{fit_from, select_by_bic, EmConfig, Gmm};
use super::gmr::{CovarianceForm, Gmr};
use super::lbfgs::LbfgsConfig;
use super::linalg::cholesky_lower;
use super::model::ModelFile;
use super::seds::{train as seds_train, SedsConfig, SedsEvaluator, SedsModel};
use crate::progress::Progress;

/// State features RL reads, in this order (thesis §8.1.1: ω the action, α and β the
/// perceptual state). Model units: rad/s and rad.
pub const STATE_FEATURES: [&str; 3] = ["omega_rad_s", "alpha_rad", "beta_rad"];
pub const VELOCITY_FEATURES: [&str; 3] = ["d_omega_rad_s", "d_alpha_rad", "d_beta_rad"];
/// Action offsets in the thesis's order ω, ω−3, ω−2, ω−1, ω+3, ω+2, ω+1; on ties of Q the
/// first wins (keep ω).
pub const ACTION_OFFSETS_DEG_S: [f64; 7] = [0.0, -3.0, -2.0, -1.0, 3.0, 2.0, 1.0];
/// The time step of the demonstrations and of every transition.
pub const DT_S: f64 = 0.3;
pub const SAMPLES_PER_TRANSITION: usize = 10;
pub const GAMMA: f64 = 0.99;
pub const ROLLOUT_STEPS: usize = 60;
/// A rollout whose final dense reward exceeds this is kept for training.
pub const KEEP_FINAL_REWARD: f64 = 0.55;
/// Stop when D_CS between successive models is below this (and every start succeeds).
pub const DCS_STOP: f64 = 1.0;
/// Normalisation of the dense reward (§8.1).
pub const ALPHA_MAX_DEG: f64 = 90.0;
pub const BETA_MAX_DEG: f64 = 10.0;
pub const OMEGA_MAX_DEG_S: f64 = 15.0;
/// Q differences at or below this are ties (see [`rl_rollout`]): 1e-3 of one step's
/// reward.
pub const Q_TIE_TOLERANCE: f64 = 1e-3;
/// Start of the Q-value curves (Figs. 8.8 / 8.10): ω 0 °/s, α 45°, β −0.5°.
pub const Q_CURVE_START: [f64; 3] = [0.0, 45.0, -0.5];

/// The reward function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Reward {
    /// R = 0.1/(|ω̂|+1) + 0.2/(|α̂|+1) + 0.7/(|β̂|+1) on α/90°, β/10°, ω/(15 °/s).
    Dense,
    /// 0 inside |α| ≤ 5°, |β| ≤ 0.5°, |ω| ≤ 1 °/s, else −1.
    Sparse,
}

impl Reward {
    /// Look-ahead steps: 25 (7.5 s) dense, 40 (12 s) sparse.
    pub fn horizon_steps(self) -> usize {
        match self {
            Reward::Dense => 25,
            Reward::Sparse => 40,
        }
    }

    pub fn of(self, omega_deg_s: f64, alpha_deg: f64, beta_deg: f64) -> f64 {
        match self {
            Reward::Dense => dense_reward(omega_deg_s, alpha_deg, beta_deg),
            Reward::Sparse => sparse_reward(omega_deg_s, alpha_deg, beta_deg),
        }
    }

    /// The reward of a state in model units (rad/s, rad, rad).
    pub fn of_state(self, s: &[f64; 3]) -> f64 {
        self.of(s[0].to_degrees(), s[1].to_degrees(), s[2].to_degrees())
    }
}

/// Eq. 8.1.1 with K_ω = 0.1, K_α = 0.2, K_β = 0.7; at most 1, at the centre.
pub fn dense_reward(omega_deg_s: f64, alpha_deg: f64, beta_deg: f64) -> f64 {
    0.1 / ((omega_deg_s / OMEGA_MAX_DEG_S).abs() + 1.0)
        + 0.2 / ((alpha_deg / ALPHA_MAX_DEG).abs() + 1.0)
        + 0.7 / ((beta_deg / BETA_MAX_DEG).abs() + 1.0)
}

/// 0 in the goal region around the corridor centre, −1 elsewhere.
pub fn sparse_reward(omega_deg_s: f64, alpha_deg: f64, beta_deg: f64) -> f64 {
    if alpha_deg.abs() <= 5.0 && beta_deg.abs() <= 0.5 && omega_deg_s.abs() <= 1.0 {
        0.0
    } else {
        -1.0
    }
}

/// How a new model is fitted to the kept rollouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Update {
    /// EM with K by BIC from k-means++ starts, then SEDS.
    New,
    /// EM started from the previous model's joint mixture, then SEDS.
    Optimized,
}

/// The 14 start configurations (ω °/s, α °, β °) of the equation after Fig. 8.5.
pub fn standard_starts() -> Vec<[f64; 3]> {
    let alpha = [
        45., -45., 0., 45., -45., 0., 45., -45., 45., -45., 0., 45., -45., 0.,
    ];
    let beta = [-8., -8., -6., -4., -4., -4., 0., 0., 4., 4., 4., 8., 8., 8.];
    alpha
        .iter()
        .zip(&beta)
        .map(|(&a, &b)| [0.0, a, b])
        .collect()
}

/// The 10 starts near the centre (§8.1.3), tried when not every standard start succeeds.
pub fn extra_starts() -> Vec<[f64; 3]> {
    let alpha = [10., -10., 20., -20., 30., -30., 20., -20., 10., -10.];
    let beta = [-4., -4., -1., -1., 0., 0., 1., 1., 4., 4.];
    alpha
        .iter()
        .zip(&beta)
        .map(|(&a, &b)| [0.0, a, b])
        .collect()
}

/// The reference corridor the rollouts drive in: a straight corridor, the robot at constant
/// speed, α = atan(y / L) of its lateral offset y (+ left) and β its heading relative to
/// the axis (+ left), as the perception defines them (`alpha_rad`, `beta_rad`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corridor {
    /// Along-axis distance to the look-ahead point A: 2 m beyond the floor centroid, which
    /// lies ≈ 0.5 m ahead of the robot in the simulated corridors.
    pub lookahead_m: f64,
    /// A rollout fails when |y| exceeds this. 3 m holds the thesis's α = ±45° starts
    /// (y = ±2.5 m with L = 2.5 m) with half a metre to spare.
    pub half_width_m: f64,
    /// The corridor behavior's cruise speed in `models/learned_ds.toml`.
    pub v_m_s: f64,
}

impl Default for Corridor {
    fn default() -> Self {
        Self {
            lookahead_m: 2.5,
            half_width_m: 3.0,
            v_m_s: 0.3,
        }
    }
}

/// A pose in the reference corridor: along-axis x, lateral y (+ left), heading (+ left).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorridorPose {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

impl Corridor {
    /// The pose of perceptual state (α, β).
    pub fn pose_of(&self, alpha_rad: f64, beta_rad: f64) -> CorridorPose {
        CorridorPose {
            x_m: 0.0,
            y_m: self.lookahead_m * alpha_rad.tan(),
            heading_rad: beta_rad,
        }
    }

    /// (α, β) of a pose.
    pub fn features(&self, p: &CorridorPose) -> (f64, f64) {
        ((p.y_m / self.lookahead_m).atan(), p.heading_rad)
    }

    /// One step of dt at rotational velocity ω (exact-midpoint unicycle step).
    pub fn step(&self, p: &CorridorPose, omega_rad_s: f64, dt_s: f64) -> CorridorPose {
        let mid = p.heading_rad + 0.5 * omega_rad_s * dt_s;
        CorridorPose {
            x_m: p.x_m + self.v_m_s * dt_s * mid.cos(),
            y_m: p.y_m + self.v_m_s * dt_s * mid.sin(),
            heading_rad: p.heading_rad + omega_rad_s * dt_s,
        }
    }

    pub fn inside(&self, p: &CorridorPose) -> bool {
        p.y_m.abs() <= self.half_width_m
    }
}

/// A SEDS model as the world model of value iteration: its field for the mean, its joint
/// mixture's GMR for the transition Gaussian.
pub struct WorldModel {
    pub file: ModelFile,
    pub seds: SedsModel,
    /// The joint mixture over (x − attractor, ẋ), 6-D.
    pub joint: Gmm,
    attractor: [f64; 3],
    eval: SedsEvaluator,
    gmr: Gmr,
}

/// The joint mixture of a SEDS model with conditional covariances `residual` (K×3×3).
pub fn joint_mixture(seds: &SedsModel, residual: &[f64]) -> Result<Gmm> {
    let (d, k) = (seds.dim, seds.n_components());
    let j = 2 * d;
    let mut means = vec![0.0; k * j];
    let mut covs = vec![0.0; k * j * j];
    for c in 0..k {
        let mu = &seds.means[c * d..(c + 1) * d];
        let s = &seds.covariances[c * d * d..(c + 1) * d * d];
        let a = seds.a_matrix(c);
        let r = &residual[c * d * d..(c + 1) * d * d];
        let m = &mut means[c * j..(c + 1) * j];
        for i in 0..d {
            m[i] = mu[i];
            m[d + i] = (0..d).map(|q| a[i * d + q] * mu[q]).sum();
        }
        // A Σ (d×d).
        let mut as_ = vec![0.0; d * d];
        for i in 0..d {
            for q in 0..d {
                as_[i * d + q] = (0..d).map(|p| a[i * d + p] * s[p * d + q]).sum();
            }
        }
        let cv = &mut covs[c * j * j..(c + 1) * j * j];
        for i in 0..d {
            for q in 0..d {
                cv[i * j + q] = s[i * d + q];
                cv[(d + i) * j + q] = as_[i * d + q];
                cv[q * j + d + i] = as_[i * d + q];
                // A Σ Aᵀ + R
                let asa: f64 = (0..d).map(|p| as_[i * d + p] * a[q * d + p]).sum();
                cv[(d + i) * j + d + q] = asa + r[i * d + q];
            }
        }
        // Symmetrise the rounding of A Σ Aᵀ.
        for i in 0..j {
            for q in 0..i {
                let v = 0.5 * (cv[i * j + q] + cv[q * j + i]);
                cv[i * j + q] = v;
                cv[q * j + i] = v;
            }
        }
    }
    let total: f64 = seds.priors.iter().sum();
    let weights = seds.priors.iter().map(|p| p / total).collect();
    Gmm::new(j, weights, means, covs).context("the joint mixture of the model over (x, ẋ)")
}

/// R_k: the responsibility-weighted covariance of the residuals ẋ − A_k x over `states`
/// (model frame, N×3) and `velocities`, shrunk towards the pooled residual covariance by one
/// point's weight (a component with no data gets the pooled one) and floored on the
/// diagonal at 1e-3 of each velocity's variance (imitation data has a residual of exactly
/// 0 in the ω row, which would make the joint covariance singular).
pub fn residual_covariances(
    seds: &SedsModel,
    states: &[f64],
    velocities: &[f64],
) -> Result<Vec<f64>> {
    let (d, k) = (seds.dim, seds.n_components());
    let n = states.len() / d;
    anyhow::ensure!(
        n > 0 && velocities.len() == n * d,
        "no data for the residual covariances"
    );
    let identity: Vec<f64> = (0..k)
        .flat_map(|_| (0..d * d).map(move |i| if i % (d + 1) == 0 { 1.0 } else { 0.0 }))
        .collect();
    let mut gmr = Gmr::new(&joint_mixture(seds, &identity)?, &[0, 1, 2], &[3, 4, 5])?;
    let mut eval = seds.evaluator()?;
    let mut sums = vec![0.0; k * d * d];
    let mut mass = vec![0.0; k];
    let mut pooled = vec![0.0; d * d];
    let mut mean = [0.0; 3];
    let mut fx = [0.0; 3];
    let mut vmean = [0.0; 3];
    let mut vsq = [0.0; 3];
    for (x, v) in states.chunks_exact(d).zip(velocities.chunks_exact(d)) {
        gmr.query(x, &mut mean)?;
        eval.velocity(x, &mut fx);
        for c in 0..k {
            let h = gmr.weights()[c];
            let a = seds.a_matrix(c);
            let mut r = [0.0; 3];
            for i in 0..d {
                r[i] = v[i] - (0..d).map(|q| a[i * d + q] * x[q]).sum::<f64>();
            }
            mass[c] += h;
            for i in 0..d {
                for q in 0..d {
                    sums[c * d * d + i * d + q] += h * r[i] * r[q];
                }
            }
        }
        for i in 0..d {
            let r = v[i] - fx[i];
            for q in 0..d {
                pooled[i * d + q] += r * (v[q] - fx[q]) / n as f64;
            }
            vmean[i] += v[i] / n as f64;
            vsq[i] += v[i] * v[i] / n as f64;
        }
    }
    let mut out = vec![0.0; k * d * d];
    for c in 0..k {
        for i in 0..d {
            for q in 0..d {
                out[c * d * d + i * d + q] =
                    (sums[c * d * d + i * d + q] + pooled[i * d + q]) / (mass[c] + 1.0);
            }
            let var = (vsq[i] - vmean[i] * vmean[i]).max(0.0);
            out[c * d * d + i * d + i] += 1e-3 * var + 1e-12;
        }
    }
    Ok(out)
}

impl WorldModel {
    /// The world model of `file` (3-D corridor triplet) with conditional covariances from
    /// the data (data coordinates, N×3 each) it was fitted to or driven on.
    pub fn new(file: ModelFile, states: &[f64], velocities: &[f64]) -> Result<Self> {
        check_layout(&file)?;
        let seds = file.to_seds().context("the model")?;
        let attractor = [file.attractor[0], file.attractor[1], file.attractor[2]];
        let frame: Vec<f64> = states
            .chunks_exact(3)
            .flat_map(|x| (0..3).map(move |i| x[i] - attractor[i]))
            .collect();
        let residual = residual_covariances(&seds, &frame, velocities)?;
        let joint = joint_mixture(&seds, &residual)?;
        Self::from_joint(file, joint)
    }

    /// The world model of a refit: the EM mixture `joint` over (x, ẋ) of the data (GMR on
    /// it for the dynamics), `file` the SEDS behavior fitted from it (attractor 0).
    pub fn from_joint(file: ModelFile, joint: Gmm) -> Result<Self> {
        check_layout(&file)?;
        let seds = file.to_seds().context("the model")?;
        let attractor = [file.attractor[0], file.attractor[1], file.attractor[2]];
        let gmr = Gmr::new(&joint, &[0, 1, 2], &[3, 4, 5])?;
        let eval = seds.evaluator()?;
        Ok(Self {
            file,
            seds,
            joint,
            attractor,
            eval,
            gmr,
        })
    }

    /// ẋ = GMR mean at `s` (data coordinates).
    pub fn velocity(&mut self, s: &[f64; 3]) -> [f64; 3] {
        let x = [
            s[0] - self.attractor[0],
            s[1] - self.attractor[1],
            s[2] - self.attractor[2],
        ];
        let mut v = [0.0; 3];
        self.gmr
            .query(&x, &mut v)
            .expect("3 inputs and 3 outputs by construction");
        v
    }

    /// ẋ of the SEDS behavior (the file) at `s`: what the behavior integrates at run time.
    pub fn behavior_velocity(&mut self, s: &[f64; 3]) -> [f64; 3] {
        let x = [
            s[0] - self.attractor[0],
            s[1] - self.attractor[1],
            s[2] - self.attractor[2],
        ];
        let mut v = [0.0; 3];
        self.eval.velocity(&x, &mut v);
        v
    }

    /// GMR of ẋ at `s`: mean ξ̂ and Σ̂ = Σ h_k² Σ̂_k (row-major 3×3).
    pub fn velocity_gaussian(&mut self, s: &[f64; 3]) -> ([f64; 3], [f64; 9]) {
        let x = [
            s[0] - self.attractor[0],
            s[1] - self.attractor[1],
            s[2] - self.attractor[2],
        ];
        let (mut m, mut c) = ([0.0; 3], [0.0; 9]);
        self.gmr
            .query_with_covariance(&x, &mut m, &mut c, CovarianceForm::WeightedSquared)
            .expect("3 inputs and 3 outputs by construction");
        (m, c)
    }

    /// The 10 next states s + ẋ_j dt, ẋ_j = ξ̂ + L z_j with L Lᵀ = Σ̂ and z the given
    /// standard normal draws (shared by the actions of one step).
    pub fn next_states(&mut self, s: &[f64; 3], z: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let (m, c) = self.velocity_gaussian(s);
        let mut l = [0.0; 9];
        if !cholesky_lower(&c, 3, &mut l) {
            // Σ̂ is a positive combination of positive-definite blocks; only underflow of
            // every h_k² (a query far from every component) leaves it singular: no noise.
            l = [0.0; 9];
        }
        z.iter()
            .map(|zj| {
                let mut n = *s;
                for i in 0..3 {
                    let e: f64 = (0..=i).map(|q| l[i * 3 + q] * zj[q]).sum();
                    n[i] += (m[i] + e) * DT_S;
                }
                n
            })
            .collect()
    }

    /// Q(s, a) of the state-action `sa` = (a, α, β): the mean over the sampled next states
    /// of their reward plus the discounted reward of following the model's mean dynamics
    /// for the rest of `reward`'s horizon, plus γ^H V_k of the last state when `value`
    /// holds the previous iteration's values.
    pub fn q_value(
        &mut self,
        sa: &[f64; 3],
        reward: Reward,
        z: &[[f64; 3]],
        value: &ValueTable,
    ) -> f64 {
        let next = self.next_states(sa, z);
        let horizon = reward.horizon_steps();
        let mut total = 0.0;
        for s0 in &next {
            let mut s = *s0;
            let mut q = reward.of_state(&s);
            let mut discount = 1.0;
            for _ in 1..horizon {
                let v = self.velocity(&s);
                for i in 0..3 {
                    s[i] += v[i] * DT_S;
                }
                discount *= GAMMA;
                q += discount * reward.of_state(&s);
            }
            if !value.is_empty() {
                q += discount * GAMMA * value.value(&s);
            }
            total += q;
        }
        total / next.len() as f64
    }
}

/// The value function V_k of the previous iteration, for the look-ahead's last state: the
/// states the value-iteration rollouts visited, each with its max_a Q, averaged on a grid
/// over the reward's normalised coordinates (ω/15 °/s, α/90°, β/10°) with cells of
/// [`VALUE_CELL`] (1.5 °/s, 9°, 1°); a query averages its cell and the 26 around it with
/// Gaussian weights exp(−|δ|²/2) of the cell offset δ, plus the lowest value seen with
/// weight [`VALUE_PRIOR_WEIGHT`] (pessimistic where nothing was visited). With it each
/// iteration's horizon adds to the last one's: value iteration proper,
/// V_{k+1}(s) = max_a [R + γ Σ P V_k(s′)], which lets a sparse reward found near the centre
/// reach the starts 45° off. A kernel regression over all visited points gave the same
/// choices at ≈ 2× the iteration time (1440 points × 70 look-aheads a step).
#[derive(Debug, Clone, Default)]
pub struct ValueTable {
    cells: std::collections::HashMap<[i32; 3], (f64, f64)>,
    floor: f64,
}

/// Grid cell in normalised units: 0.1 is 1.5 °/s, 9° of α, 1° of β.
pub const VALUE_CELL: f64 = 0.1;
/// Weight of the pessimistic prior, against 1 per visited state in the query's own cell.
pub const VALUE_PRIOR_WEIGHT: f64 = 1e-3;

fn cell_of(s: &[f64; 3]) -> [i32; 3] {
    let n = [
        s[0].to_degrees() / OMEGA_MAX_DEG_S,
        s[1].to_degrees() / ALPHA_MAX_DEG,
        s[2].to_degrees() / BETA_MAX_DEG,
    ];
    // Clamped so a diverged state cannot overflow the index.
    n.map(|v| (v / VALUE_CELL).round().clamp(-1e6, 1e6) as i32)
}

impl ValueTable {
    /// From value-iteration rollouts: every state with the Q of its chosen action.
    pub fn from_rollouts(rollouts: &[Rollout]) -> Self {
        let mut t = Self {
            floor: f64::INFINITY,
            ..Self::default()
        };
        for r in rollouts {
            for (s, q) in r.states.iter().zip(&r.q) {
                let e = t.cells.entry(cell_of(s)).or_insert((0.0, 0.0));
                e.0 += q;
                e.1 += 1.0;
                t.floor = t.floor.min(*q);
            }
        }
        t
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// V(s); 0 for an empty table.
    pub fn value(&self, s: &[f64; 3]) -> f64 {
        if self.cells.is_empty() {
            return 0.0;
        }
        const W: [f64; 4] = [
            1.0,
            0.606_530_659_712_633,
            0.367_879_441_171_442_3,
            0.223_130_160_148_429_8,
        ];
        let c = cell_of(s);
        let (mut num, mut den) = (VALUE_PRIOR_WEIGHT * self.floor, VALUE_PRIOR_WEIGHT);
        for i in -1..=1 {
            for j in -1..=1 {
                for k in -1..=1 {
                    if let Some((sum, count)) = self.cells.get(&[c[0] + i, c[1] + j, c[2] + k]) {
                        let w = W[(i.abs() + j.abs() + k.abs()) as usize];
                        num += w * sum;
                        den += w * count;
                    }
                }
            }
        }
        num / den
    }
}

/// Refuses a model that is not over the corridor triplet.
pub fn check_layout(file: &ModelFile) -> Result<()> {
    anyhow::ensure!(
        file.state_features == STATE_FEATURES,
        "RL works on the corridor-following triplet ({}); this model reads {} state feature(s): ({})",
        STATE_FEATURES.join(", "),
        file.state_features.len(),
        file.state_features.join(", ")
    );
    Ok(())
}

/// One trajectory in the reference corridor.
#[derive(Debug, Clone, Serialize)]
pub struct Rollout {
    /// Start (ω °/s, α °, β °).
    pub start: [f64; 3],
    /// States (ω rad/s, α rad, β rad) at every step, the final state last.
    pub states: Vec<[f64; 3]>,
    /// Poses (x m, y m) at every step.
    pub path_m: Vec<[f64; 2]>,
    /// Q of the action taken at every step.
    pub q: Vec<f64>,
    pub final_dense_reward: f64,
    pub left_corridor: bool,
    pub success: bool,
}

impl Rollout {
    /// Training pairs: x_t and ẋ_t = (x_{t+1} − x_t) / dt for every step.
    pub fn pairs(&self, states: &mut Vec<f64>, velocities: &mut Vec<f64>) {
        for w in self.states.windows(2) {
            states.extend_from_slice(&w[0]);
            velocities.extend((0..3).map(|i| (w[1][i] - w[0][i]) / DT_S));
        }
    }
}

fn start_state(corridor: &Corridor, start_deg: &[f64; 3]) -> ([f64; 3], CorridorPose) {
    let s = [
        start_deg[0].to_radians(),
        start_deg[1].to_radians(),
        start_deg[2].to_radians(),
    ];
    (s, corridor.pose_of(s[1], s[2]))
}

/// One step of a rollout as its policy chooses it: the state recorded (its ω is the one
/// executed for the step), ω of the next state, and the step's Q when there is one.
struct Step {
    state: [f64; 3],
    next_omega_rad_s: f64,
    q: Option<f64>,
}

/// Drives at most [`ROLLOUT_STEPS`] steps of [`DT_S`] from `start_deg` in `corridor`,
/// `act` choosing each step from the state, and stops early when the robot leaves the
/// corridor: the states and path recorded, each step's Q, the final reward and success.
fn drive(
    corridor: &Corridor,
    start_deg: &[f64; 3],
    mut act: impl FnMut(&[f64; 3]) -> Step,
) -> Rollout {
    let (mut s, mut pose) = start_state(corridor, start_deg);
    let mut states = Vec::with_capacity(ROLLOUT_STEPS + 1);
    let mut path_m = Vec::with_capacity(ROLLOUT_STEPS + 1);
    let mut q = Vec::with_capacity(ROLLOUT_STEPS);
    let mut left = false;
    for _ in 0..ROLLOUT_STEPS {
        let step = act(&s);
        states.push(step.state);
        path_m.push([pose.x_m, pose.y_m]);
        q.extend(step.q);
        pose = corridor.step(&pose, step.state[0], DT_S);
        let (alpha, beta) = corridor.features(&pose);
        s = [step.next_omega_rad_s, alpha, beta];
        if !corridor.inside(&pose) {
            left = true;
            break;
        }
    }
    states.push(s);
    path_m.push([pose.x_m, pose.y_m]);
    let final_dense_reward = Reward::Dense.of_state(&s);
    Rollout {
        start: *start_deg,
        states,
        path_m,
        q,
        final_dense_reward,
        left_corridor: left,
        success: !left && final_dense_reward > KEEP_FINAL_REWARD,
    }
}

/// Standard normal draws for one step: SAMPLES_PER_TRANSITION × 3.
fn draws(rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    (0..SAMPLES_PER_TRANSITION)
        .map(|_| {
            [
                StandardNormal.sample(rng),
                StandardNormal.sample(rng),
                StandardNormal.sample(rng),
            ]
        })
        .collect()
}

/// The generator of one rollout: stream (iteration, start) of the seed.
pub fn rollout_rng(seed: u64, iteration: usize, start: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((iteration as u64) << 32) | start as u64);
    rng
}

/// Value iteration from `start_deg`: at every step the action of highest Q, executed in the
/// corridor. The commanded ω stays within ±[`OMEGA_MAX_DEG_S`].
pub fn rl_rollout(
    world: &mut WorldModel,
    corridor: &Corridor,
    start_deg: &[f64; 3],
    reward: Reward,
    value: &ValueTable,
    rng: &mut ChaCha8Rng,
) -> Rollout {
    let max = OMEGA_MAX_DEG_S.to_radians();
    drive(corridor, start_deg, |s| {
        let z = draws(rng);
        let mut best = (f64::NEG_INFINITY, s[0]);
        for off in ACTION_OFFSETS_DEG_S {
            let a = (s[0] + off.to_radians()).clamp(-max, max);
            let q = world.q_value(&[a, s[1], s[2]], reward, &z, value);
            // An action must beat the best so far by more than the rounding, else the
            // earlier one stays: on a flat Q (a sparse reward far from the goal and from
            // every state valued so far, every Q ≈ −33.1) the first, ω itself, is kept.
            if q > best.0 + Q_TIE_TOLERANCE {
                best = (q, a);
            }
        }
        // The chosen state-action's next ω is GMR's (step 2, S′ = Ṡ dt + S): the action
        // perturbs the model's own ω̇ by at most ±3 °/s a step instead of replacing it.
        let v = world.velocity(&[best.1, s[1], s[2]]);
        Step {
            state: [best.1, s[1], s[2]],
            next_omega_rad_s: (best.1 + v[0] * DT_S).clamp(-max, max),
            q: Some(best.0),
        }
    })
}

/// The model's own behavior from `start_deg`: ω integrated by its ω row (as the run-time
/// behavior does), the corridor's kinematics for α and β; Q of the model's action at every
/// step when `q_reward` is given.
pub fn imitation_rollout(
    world: &mut WorldModel,
    corridor: &Corridor,
    start_deg: &[f64; 3],
    q_reward: Option<(Reward, &ValueTable, &mut ChaCha8Rng)>,
) -> Rollout {
    let mut q_reward = q_reward;
    drive(corridor, start_deg, |s| {
        let q = q_reward.as_mut().map(|(reward, value, rng)| {
            let z = draws(rng);
            world.q_value(s, *reward, &z, value)
        });
        let v = world.behavior_velocity(s);
        Step {
            state: *s,
            next_omega_rad_s: s[0] + v[0] * DT_S,
            q,
        }
    })
}

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct RlConfig {
    pub reward: Reward,
    pub update: Update,
    pub max_iterations: usize,
    /// Largest K tried by BIC in a new model.
    pub k_max: usize,
    /// L-BFGS iteration cap of SEDS per refit.
    pub seds_iterations: usize,
    pub seed: u64,
    pub corridor: Corridor,
}

impl Default for RlConfig {
    fn default() -> Self {
        Self {
            reward: Reward::Sparse,
            update: Update::New,
            max_iterations: 15,
            k_max: 6,
            seds_iterations: 300,
            seed: 1,
            corridor: Corridor::default(),
        }
    }
}

/// One row of Tables 8.1–8.6.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct IterationReport {
    /// 1 for the step from the initial model (row "0-1").
    pub iteration: usize,
    /// D_CS(previous model, new model), nats.
    pub d_cs: f64,
    /// Successful value-iteration rollouts of the 14 standard starts.
    pub successes: usize,
    pub starts: usize,
    /// Of the 10 starts near the centre (0 tried when all 14 succeed).
    pub extra_successes: usize,
    pub extra_starts: usize,
    /// Rollouts the new model was fitted to (all, when none succeeded).
    pub kept: usize,
    /// Gaussians of the new model.
    pub components: usize,
    /// Wall time of the iteration (value iteration and refit).
    pub seconds: f64,
}

/// What a run produced.
pub struct RlRun {
    pub model: ModelFile,
    pub iterations: Vec<IterationReport>,
    pub converged: bool,
    /// Per iteration: the value-iteration rollouts (standard then extra starts) and the
    /// imitation rollouts of the new model from the standard starts.
    pub rl_rollouts: Vec<Vec<Rollout>>,
    pub model_rollouts: Vec<Vec<Rollout>>,
    /// Q-value curves from [`Q_CURVE_START`]: the initial model's imitation, value
    /// iteration on the initial model, the final model's imitation.
    pub q_initial: Rollout,
    pub q_rl_initial: Rollout,
    pub q_final: Rollout,
    pub seconds: f64,
}

/// The initial model and the data to estimate its conditional covariances on (data
/// coordinates; `None`: its own imitation rollouts from the standard starts).
pub struct RlInit {
    pub file: ModelFile,
    pub data: Option<(Vec<f64>, Vec<f64>)>,
    /// The EM mixture the file was fitted from, when it was fitted here.
    pub joint: Option<Gmm>,
    /// Demonstration pairs (x, ẋ, not mirrored) that stay in every refit's training set
    /// beside the kept rollouts: Algorithm 1's training data starts with the
    /// demonstrations the initial model was learned from, and the rollouts are added to
    /// them. `None`: the refits see the rollouts alone.
    pub demonstrations: Option<(Vec<f64>, Vec<f64>)>,
}

/// Fits a model (attractor at the corridor centre, 0) to pairs (x, ẋ): EM — by BIC, or
/// started from `previous` — then SEDS.
pub fn fit_model(
    states: &[f64],
    velocities: &[f64],
    previous: Option<&Gmm>,
    config: &RlConfig,
) -> Result<(ModelFile, Gmm)> {
    let joint: Vec<f64> = states
        .chunks_exact(3)
        .zip(velocities.chunks_exact(3))
        .flat_map(|(x, v)| x.iter().chain(v).cloned())
        .collect();
    // λ = 1e-3 of the mean variance (not EM's 1e-6): value-iteration rollouts hold ω, α
    // or β constant for long stretches, and near-singular components made SEDS's A_k
    // blow up (an ω row of −1.8e13 measured with 1e-6).
    let em_config = EmConfig {
        seed: config.seed,
        regularization_relative: 1e-3,
        ..EmConfig::default()
    };
    let em = match previous {
        Some(g) => {
            fit_from(&joint, g, &em_config)
                .context("EM from the previous model")?
                .gmm
        }
        None => {
            select_by_bic(&joint, 6, config.k_max, &em_config, &Progress::quiet())
                .context("EM on (state, velocity)")?
                .best
                .gmm
        }
    };
    let seds_config = SedsConfig {
        lbfgs: LbfgsConfig {
            max_iterations: config.seds_iterations,
            ..SedsConfig::default().lbfgs
        },
        ..SedsConfig::default()
    };
    let trained =
        seds_train(states, velocities, 3, &em, &seds_config, &Progress::quiet()).context("SEDS")?;
    let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    Ok((
        ModelFile::from_seds(
            &trained.model,
            &names(&STATE_FEATURES),
            &names(&VELOCITY_FEATURES),
            &[0.0; 3],
        ),
        em,
    ))
}

/// The blind demonstration of learning from scratch (§8.2): the robot drives almost
/// straight from (α 20°, β 3°) for 60 steps, its ω a seeded random walk within ±2 °/s that
/// ignores what it sees. Returns the pairs (x, ẋ).
pub fn blind_demonstration(corridor: &Corridor, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = rollout_rng(seed, usize::MAX >> 32, usize::MAX >> 32);
    let (mut s, mut pose) = start_state(corridor, &[0.0, 20.0, 3.0]);
    let mut states = vec![s];
    let step = 0.5f64.to_radians();
    let max = 2.0f64.to_radians();
    for _ in 0..ROLLOUT_STEPS {
        pose = corridor.step(&pose, s[0], DT_S);
        let (alpha, beta) = corridor.features(&pose);
        let kick: f64 = StandardNormal.sample(&mut rng);
        s = [(s[0] + kick * step).clamp(-max, max), alpha, beta];
        states.push(s);
    }
    let r = Rollout {
        start: [0.0, 20.0, 3.0],
        states,
        path_m: Vec::new(),
        q: Vec::new(),
        final_dense_reward: 0.0,
        left_corridor: false,
        success: false,
    };
    let (mut x, mut v) = (Vec::new(), Vec::new());
    r.pairs(&mut x, &mut v);
    (x, v)
}

/// Appends the mirror image of every pair (ω, α, β all odd under left–right reflection,
/// thesis §6.2.1, as every behavior training here does): the refit sees both sides of the
/// corridor alike, and a start and its mirror image (45°, 8°) / (−45°, −8°) behave alike.
pub fn mirror(states: &mut Vec<f64>, velocities: &mut Vec<f64>) {
    let n = states.len();
    for i in 0..n {
        states.push(-states[i]);
        velocities.push(-velocities[i]);
    }
}

/// At most this many pairs (after mirroring) train a refit: SEDS's cost is linear in them,
/// and 24 starts × 60 steps × 2 (mirrored) is 2880 in one iteration alone.
pub const MAX_TRAINING_PAIRS: usize = 2000;

/// Keeps at most `max` pairs by a uniform stride (the newest last).
fn thin_to(states: &mut Vec<f64>, velocities: &mut Vec<f64>, max: usize) {
    let n = states.len() / 3;
    if n <= max {
        return;
    }
    let stride = n.div_ceil(max);
    let keep: Vec<usize> = (0..n)
        .rev()
        .step_by(stride)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    let pick = |a: &Vec<f64>| {
        keep.iter()
            .flat_map(|&i| a[3 * i..3 * i + 3].to_vec())
            .collect::<Vec<_>>()
    };
    *states = pick(states);
    *velocities = pick(velocities);
}

/// Runs RL from `init` until D_CS < 1 with every standard start successful, or
/// `max_iterations`. `progress` sees one bar per iteration, one unit per start.
pub fn run(init: RlInit, config: &RlConfig, progress: &Progress) -> Result<RlRun> {
    let started = std::time::Instant::now();
    check_layout(&init.file)?;
    let corridor = config.corridor;
    let standard = standard_starts();
    let extra = extra_starts();
    let (states0, velocities0) = match init.data {
        Some(d) => d,
        None => {
            // The model's own behavior in the corridor: its ω row exactly, α and β as the
            // corridor moves them.
            let mut probe = WorldModel::new(init.file.clone(), &[0.0; 3], &[0.0; 3])?;
            let (mut x, mut v) = (Vec::new(), Vec::new());
            for s in &standard {
                imitation_rollout(&mut probe, &corridor, s, None).pairs(&mut x, &mut v);
            }
            (x, v)
        }
    };
    let demonstrations = init.demonstrations.map(|(mut x, mut v)| {
        thin_to(&mut x, &mut v, MAX_TRAINING_PAIRS / 4);
        (x, v)
    });
    let mut world = match init.joint {
        Some(j) => WorldModel::from_joint(init.file.clone(), j)?,
        None => WorldModel::new(init.file.clone(), &states0, &velocities0)?,
    };
    let mut q_rng = rollout_rng(config.seed, 0, usize::MAX >> 32);
    let no_values = ValueTable::default();
    let q_initial = imitation_rollout(
        &mut world,
        &corridor,
        &Q_CURVE_START,
        Some((config.reward, &no_values, &mut q_rng)),
    );
    let mut values = ValueTable::default();
    let mut q_rl_initial = None;
    let mut iterations = Vec::new();
    let mut rl_rollouts = Vec::new();
    let mut model_rollouts = Vec::new();
    let mut converged = false;
    let mut archive: (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    for it in 1..=config.max_iterations {
        let t0 = std::time::Instant::now();
        let stage = progress.stage(
            &format!("RL iteration {it}, starts"),
            (standard.len() + extra.len()) as u64,
        );
        let mut rollouts = Vec::new();
        for (i, s) in standard.iter().enumerate() {
            rollouts.push(rl_rollout(
                &mut world,
                &corridor,
                s,
                config.reward,
                &values,
                &mut rollout_rng(config.seed, it, i),
            ));
            stage.inc(1);
        }
        let successes = rollouts.iter().filter(|r| r.success).count();
        let mut extra_successes = 0;
        let mut extra_starts = 0;
        if successes < standard.len() {
            for (i, s) in extra.iter().enumerate() {
                let r = rl_rollout(
                    &mut world,
                    &corridor,
                    s,
                    config.reward,
                    &values,
                    &mut rollout_rng(config.seed, it, standard.len() + i),
                );
                extra_successes += r.success as usize;
                rollouts.push(r);
                stage.inc(1);
            }
            extra_starts = extra.len();
        } else {
            stage.inc(extra.len() as u64);
        }
        stage.set_message(format_args!(
            "{successes}/{} succeed, refitting",
            standard.len()
        ));
        if it == 1 {
            q_rl_initial = Some(rl_rollout(
                &mut world,
                &corridor,
                &Q_CURVE_START,
                config.reward,
                &values,
                &mut rollout_rng(config.seed, 0, usize::MAX >> 33),
            ));
        }
        values = ValueTable::from_rollouts(&rollouts);
        let kept = rollouts.iter().filter(|r| r.success).count();
        // Successful rollouts are added for all future training (Algorithm 1); with none
        // so far, the failed ones of this iteration stand in for them, once (§8.2).
        for r in rollouts.iter().filter(|r| r.success) {
            r.pairs(&mut archive.0, &mut archive.1);
        }
        let (mut x, mut v) = archive.clone();
        let kept = if x.is_empty() {
            for r in &rollouts {
                r.pairs(&mut x, &mut v);
            }
            rollouts.len()
        } else {
            kept
        };
        match &demonstrations {
            // Half the pairs from the demonstrations, half from the rollouts.
            Some((dx, dv)) => {
                thin_to(&mut x, &mut v, MAX_TRAINING_PAIRS / 4);
                x.extend_from_slice(dx);
                v.extend_from_slice(dv);
            }
            None => thin_to(&mut x, &mut v, MAX_TRAINING_PAIRS / 2),
        }
        mirror(&mut x, &mut v);
        let previous = match config.update {
            Update::New => None,
            Update::Optimized => Some(&world.joint),
        };
        let (file, em) = fit_model(&x, &v, previous, config)
            .with_context(|| format!("refitting the model in iteration {it}"))?;
        let new_world = WorldModel::from_joint(file, em)?;
        let d_cs = cauchy_schwarz(&world.joint, &new_world.joint)
            .context("D_CS between successive models")?;
        world = new_world;
        let components = world.seds.n_components();
        let imitation: Vec<Rollout> = standard
            .iter()
            .map(|s| imitation_rollout(&mut world, &corridor, s, None))
            .collect();
        stage.set_message(format_args!(
            "{successes}/{} succeed, D_CS {d_cs:.3}",
            standard.len()
        ));
        stage.finish();
        iterations.push(IterationReport {
            iteration: it,
            d_cs,
            successes,
            starts: standard.len(),
            extra_successes,
            extra_starts,
            kept,
            components,
            seconds: t0.elapsed().as_secs_f64(),
        });
        rl_rollouts.push(rollouts);
        model_rollouts.push(imitation);
        if d_cs < DCS_STOP && successes == standard.len() {
            converged = true;
            break;
        }
    }
    let mut q_rng = rollout_rng(config.seed, 0, usize::MAX >> 34);
    let q_final = imitation_rollout(
        &mut world,
        &corridor,
        &Q_CURVE_START,
        Some((config.reward, &values, &mut q_rng)),
    );
    Ok(RlRun {
        model: world.file.clone(),
        iterations,
        converged,
        rl_rollouts,
        model_rollouts,
        q_initial,
        q_rl_initial: q_rl_initial.expect("at least one iteration"),
        q_final,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-component corridor model: stable A_k (A + Aᵀ ≺ 0), distinct means.
    fn model() -> ModelFile {
        let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let seds = SedsModel {
            dim: 3,
            priors: vec![0.4, 0.6],
            means: vec![0.0, 0.1, -0.05, 0.02, -0.2, 0.1],
            covariances: vec![
                0.01, 0.0, 0.001, 0.0, 0.04, 0.0, 0.001, 0.0, 0.02, //
                0.02, 0.002, 0.0, 0.002, 0.05, 0.0, 0.0, 0.0, 0.01,
            ],
            a_matrices: vec![
                -1.0, -0.3, -0.6, 0.0, -0.2, 0.12, 1.0, 0.0, -0.1, //
                -2.0, -0.5, -1.0, 0.0, -0.3, 0.1, 1.0, 0.0, -0.2,
            ],
        };
        seds.check().unwrap();
        ModelFile::from_seds(
            &seds,
            &names(&STATE_FEATURES),
            &names(&VELOCITY_FEATURES),
            &[0.0; 3],
        )
    }

    /// Data with a known residual spread around the model's field.
    fn world() -> WorldModel {
        let file = model();
        let seds = file.to_seds().unwrap();
        let mut eval = seds.evaluator().unwrap();
        let mut rng = rollout_rng(7, 0, 0);
        let (mut x, mut v) = (Vec::new(), Vec::new());
        for _ in 0..2000 {
            let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
            let s: [f64; 3] = [0.1 * g(), 0.3 * g(), 0.1 * g()];
            let mut f = [0.0; 3];
            eval.velocity(&s, &mut f);
            x.extend_from_slice(&s);
            for fi in f {
                let e: f64 = StandardNormal.sample(&mut rng);
                v.push(fi + 0.05 * e);
            }
        }
        WorldModel::new(file, &x, &v).unwrap()
    }

    #[test]
    fn rewards_match_hand_values() {
        // Eq. 8.1.1: 0.1/(|ω/15|+1) + 0.2/(|α/90|+1) + 0.7/(|β/10|+1).
        assert!((dense_reward(0.0, 0.0, 0.0) - 1.0).abs() < 1e-12);
        assert!((dense_reward(15.0, 90.0, 10.0) - 0.5).abs() < 1e-12);
        assert!((dense_reward(-7.5, -45.0, 5.0) - 2.0 / 3.0).abs() < 1e-12);
        // ω 0, α 45°, β −0.5° (the Q-curve start): 0.1 + 0.2/1.5 + 0.7/1.05.
        let hand = 0.1 + 0.2 / 1.5 + 0.7 / 1.05;
        assert!((dense_reward(0.0, 45.0, -0.5) - hand).abs() < 1e-12);
        // Sparse: the goal box is closed.
        assert_eq!(sparse_reward(1.0, -5.0, 0.5), 0.0);
        assert_eq!(sparse_reward(0.0, 0.0, 0.0), 0.0);
        assert_eq!(sparse_reward(1.01, 0.0, 0.0), -1.0);
        assert_eq!(sparse_reward(0.0, 5.01, 0.0), -1.0);
        assert_eq!(sparse_reward(0.0, 0.0, -0.51), -1.0);
        // In model units: 1 °/s, 5°, 0.5° in radians.
        let s = [1f64.to_radians(), 5f64.to_radians(), 0.5f64.to_radians()];
        assert_eq!(Reward::Sparse.of_state(&s), 0.0);
        assert_eq!(Reward::Dense.horizon_steps(), 25);
        assert_eq!(Reward::Sparse.horizon_steps(), 40);
    }

    #[test]
    fn start_configurations_are_the_thesis_equations() {
        // The matrices after Fig. 8.5 (rows ω, α, β) and in §8.1.3.
        let omega = [0.0; 14];
        let alpha = [45, -45, 0, 45, -45, 0, 45, -45, 45, -45, 0, 45, -45, 0];
        let beta = [-8, -8, -6, -4, -4, -4, 0, 0, 4, 4, 4, 8, 8, 8];
        let s = standard_starts();
        assert_eq!(s.len(), 14);
        for i in 0..14 {
            assert_eq!(s[i], [omega[i], alpha[i] as f64, beta[i] as f64]);
        }
        let alpha = [10, -10, 20, -20, 30, -30, 20, -20, 10, -10];
        let beta = [-4, -4, -1, -1, 0, 0, 1, 1, 4, 4];
        let e = extra_starts();
        assert_eq!(e.len(), 10);
        for i in 0..10 {
            assert_eq!(e[i], [0.0, alpha[i] as f64, beta[i] as f64]);
        }
    }

    #[test]
    fn gmr_mean_is_the_seds_field() {
        // The joint mixture's GMR reproduces Σ h_k A_k x exactly (regression matrix
        // A_k Σ_k Σ_k⁻¹ = A_k); tolerance 1e-9 of rounding.
        let mut w = world();
        for s in [
            [0.0, 0.0, 0.0],
            [0.05, 0.3, -0.1],
            [-0.1, -0.6, 0.2],
            [0.2, 1.0, 0.5],
        ] {
            let g = w.velocity(&s);
            let f = w.behavior_velocity(&s);
            for i in 0..3 {
                assert!((g[i] - f[i]).abs() < 1e-9, "{s:?}: GMR {g:?} vs SEDS {f:?}");
            }
        }
    }

    #[test]
    fn transition_samples_have_gmr_mean_and_covariance() {
        // 20 000 draws of s' = s + (ξ̂ + L z) dt: the sample mean of (s' − s)/dt within 4
        // standard errors of ξ̂, the sample covariance within 5 % of Σ̂ = Σ h_k² Σ̂_k
        // (relative to its largest diagonal entry; the standard error of a variance from
        // 20 000 draws is √(2/N) ≈ 1 %).
        let mut w = world();
        let s = [0.03, 0.2, -0.05];
        let (mean, cov) = w.velocity_gaussian(&s);
        let mut rng = rollout_rng(3, 1, 2);
        let n = 20_000;
        let z: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                [
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                ]
            })
            .collect();
        let next = w.next_states(&s, &z);
        let xd: Vec<[f64; 3]> = next
            .iter()
            .map(|p| [0, 1, 2].map(|i| (p[i] - s[i]) / DT_S))
            .collect();
        let mut m = [0.0; 3];
        for x in &xd {
            for i in 0..3 {
                m[i] += x[i] / n as f64;
            }
        }
        let mut c = [0.0; 9];
        for x in &xd {
            for i in 0..3 {
                for j in 0..3 {
                    c[i * 3 + j] += (x[i] - m[i]) * (x[j] - m[j]) / (n - 1) as f64;
                }
            }
        }
        let scale = (0..3).map(|i| cov[i * 4]).fold(0.0, f64::max);
        assert!(scale > 0.0);
        for i in 0..3 {
            let se = (cov[i * 4] / n as f64).sqrt();
            assert!(
                (m[i] - mean[i]).abs() < 4.0 * se,
                "mean {i}: {} vs {}",
                m[i],
                mean[i]
            );
            for j in 0..3 {
                assert!(
                    (c[i * 3 + j] - cov[i * 3 + j]).abs() < 0.05 * scale,
                    "cov {i}{j}: {} vs {}",
                    c[i * 3 + j],
                    cov[i * 3 + j]
                );
            }
        }
        // Σ̂ is the weighted-squared form: with h from the query, Σ h_k² R_k.
        let (mut m2, mut c2) = ([0.0; 3], [0.0; 9]);
        w.gmr
            .query_with_covariance(&s, &mut m2, &mut c2, CovarianceForm::WeightedSquared)
            .unwrap();
        assert_eq!(c2, cov);
    }

    #[test]
    fn flat_sparse_q_is_the_discounted_penalty() {
        // Far from the goal every reward of the 40-step look-ahead is −1:
        // Q = −Σ_{k<40} 0.99^k = −(1 − 0.99^40)/0.01 = −33.1028 (the thesis's first
        // iteration of learning from scratch with a sparse reward, §8.2).
        let mut w = world();
        let z = vec![[0.0; 3]; SAMPLES_PER_TRANSITION];
        let far = [0.0, 80f64.to_radians(), 60f64.to_radians()];
        let q = w.q_value(&far, Reward::Sparse, &z, &ValueTable::default());
        let expected = -(1.0 - GAMMA.powi(40)) / (1.0 - GAMMA);
        assert!((q - expected).abs() < 1e-9, "{q} vs {expected}");
        assert!((expected + 33.1028).abs() < 1e-4);
    }

    #[test]
    fn a_value_iteration_step_perturbs_the_models_own_omega_rate() {
        // Each executed step: the chosen ω is the previous step's GMR next ω plus one of
        // the seven offsets, and the next ω is that action's ω + ω̇_GMR(a, α, β) dt.
        let mut w = world();
        let corridor = Corridor::default();
        let max = OMEGA_MAX_DEG_S.to_radians();
        let mut offsets_seen = std::collections::BTreeSet::new();
        for (i, start) in standard_starts().iter().enumerate().take(4) {
            let r = rl_rollout(
                &mut w,
                &corridor,
                start,
                Reward::Dense,
                &ValueTable::default(),
                &mut rollout_rng(3, 1, i),
            );
            for t in 0..r.states.len() - 2 {
                let (s, next) = (r.states[t], r.states[t + 1]);
                let gmr_next = (s[0] + w.velocity(&s)[0] * DT_S).clamp(-max, max);
                let off_deg_s = (next[0] - gmr_next).to_degrees();
                let on_grid = ACTION_OFFSETS_DEG_S
                    .iter()
                    .any(|o| (off_deg_s - o).abs() < 1e-9);
                // A clamped action sits at the limit instead.
                assert!(
                    on_grid || (next[0].abs() - max).abs() < 1e-12,
                    "start {i} step {t}: offset {off_deg_s} °/s"
                );
                if on_grid {
                    offsets_seen.insert(off_deg_s.round() as i64);
                }
            }
        }
        // Not one action throughout: value iteration chose among them.
        assert!(offsets_seen.len() > 1, "{offsets_seen:?}");
    }

    #[test]
    fn corridor_kinematics_and_features() {
        let c = Corridor::default();
        let p = c.pose_of(45f64.to_radians(), 0.1);
        assert!((p.y_m - c.lookahead_m).abs() < 1e-12);
        let (a, b) = c.features(&p);
        assert!((a - 45f64.to_radians()).abs() < 1e-12 && b == 0.1);
        // Turning left (ω > 0) raises β by ω dt; heading left moves the robot left.
        let q = c.step(&p, 0.2, DT_S);
        assert!((q.heading_rad - (0.1 + 0.2 * DT_S)).abs() < 1e-12);
        assert!(q.y_m > p.y_m && q.x_m > p.x_m);
    }

    #[test]
    fn report_rows_have_the_table_shape() {
        let row = IterationReport {
            iteration: 1,
            d_cs: 8.74,
            successes: 7,
            starts: 14,
            extra_successes: 7,
            extra_starts: 10,
            kept: 14,
            components: 5,
            seconds: 0.5,
        };
        let v = serde_json::to_value(vec![row]).unwrap();
        let obj = v.as_array().unwrap()[0].as_object().unwrap();
        for key in ["iteration", "d_cs", "successes", "starts", "seconds"] {
            assert!(obj.contains_key(key), "{key}");
        }
        assert_eq!(obj["starts"], 14);
        assert_eq!(obj["iteration"], 1);
    }

    #[test]
    fn runs_are_deterministic_and_report_every_iteration() {
        let config = RlConfig {
            reward: Reward::Dense,
            max_iterations: 2,
            k_max: 2,
            seds_iterations: 30,
            ..RlConfig::default()
        };
        let go = || {
            run(
                RlInit {
                    file: model(),
                    data: None,
                    joint: None,
                    demonstrations: None,
                },
                &config,
                &Progress::quiet(),
            )
            .unwrap()
        };
        let (a, b) = (go(), go());
        assert_eq!(a.model, b.model);
        assert!(!a.iterations.is_empty() && a.iterations.len() <= 2);
        for (i, r) in a.iterations.iter().enumerate() {
            assert_eq!(r.iteration, i + 1);
            assert_eq!(r.starts, 14);
            assert!(r.d_cs >= 0.0 && r.d_cs.is_finite());
            assert_eq!(r.d_cs, b.iterations[i].d_cs);
        }
    }

    #[test]
    fn refuses_a_model_of_other_features() {
        let mut f = model();
        f.state_features = vec!["x".into(), "y".into(), "z".into()];
        let e = check_layout(&f).unwrap_err().to_string();
        assert!(
            e.contains("omega_rad_s, alpha_rad, beta_rad") && e.contains("(x, y, z)"),
            "{e}"
        );
    }
}
