//! Lazy learners of the monolithic behavior fusion (thesis §7.2): the instance-based
//! learner of §7.2.1 and the locally weighted regression of §7.2.2. Both keep the training
//! instances and answer a query from its neighbours.
//!
//! **Distance** (Eq. 7.2.1): the weighted Manhattan distance
//! D(x, q) = Σ_j W_j |x_j − q_j| / Σ_j W_j, with W_j = 1/(max_j − min_j)² over the training
//! instances ([`Scaling::Range`], the thesis's "scaled" model: a feature with a large range
//! does not outweigh one with a small range) or W_j = 1 ([`Scaling::Unit`], "unscaled"). An
//! input constant over the instances gets W_j = 0 (it tells no instance from another).
//!
//! **Instance-based prediction**: the k nearest instances by D (k ≤ [`MAX_NEIGHBOURS`]),
//! then optionally the clustering of their outputs against perceptual aliasing: sorted by
//! output, the neighbours split wherever two consecutive outputs differ by more than
//! `cluster_gap`; the largest cluster (ties: the one with the smaller summed distance) alone
//! answers — "passing left" and "passing right" among the neighbours are not averaged into
//! driving straight. The answer is the distance-weighted constant model: the mean of the
//! (kept) neighbours' outputs with weights 1/(D + ε). The thesis prints the weights as D
//! itself, which would let the farthest neighbour count most; its text ("locally
//! interpolating the neighbours") is the inverse-distance model written here.
//!
//! **Locally weighted regression**: the `k` nearest instances by the Euclidean distance in
//! the scaled coordinates z_j = √W_j · x_j, a Gaussian kernel w = exp(−(d/h)²) whose width h
//! is the k-th neighbour's distance, and a weighted least-squares line in z (a relative
//! ridge [`LWR_RIDGE`] on the slopes) evaluated at the query.
//!
//! The run-time behavior predicts through [`InstanceModel::predict`] with a caller-owned
//! [`Neighbours`] buffer: no allocation.

use crate::learn::linalg::cholesky_lower;

/// Most neighbours a query keeps (the thesis varied k over 1..=15).
pub const MAX_NEIGHBOURS: usize = 32;
/// Added to a distance before its inverse weighs a neighbour (an exact match counts most,
/// finitely).
pub const DISTANCE_EPSILON: f64 = 1e-9;
/// Ridge on the local slopes of the weighted least squares, relative to each slope's own
/// diagonal term of the normal equations (so it is the same whatever the neighbours' spread).
pub const LWR_RIDGE: f64 = 1e-3;
/// Most inputs of a locally weighted regression (its normal equations are on the stack).
pub const MAX_LWR_INPUTS: usize = 24;

/// How the inputs are weighted in the distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scaling {
    /// W_j = 1/(range of input j)².
    Range,
    /// W_j = 1.
    Unit,
}

/// The distance weights of `d` inputs over the row-major instances `x`.
pub fn distance_weights(x: &[f64], d: usize, scaling: Scaling) -> Vec<f64> {
    (0..d)
        .map(|j| {
            let (lo, hi) = x
                .iter()
                .skip(j)
                .step_by(d)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                });
            let range = hi - lo;
            match scaling {
                _ if !(range > 1e-12) => 0.0,
                Scaling::Range => 1.0 / (range * range),
                Scaling::Unit => 1.0,
            }
        })
        .collect()
}

/// The nearest neighbours of a query: (distance, output), nearest first.
#[derive(Debug, Clone)]
pub struct Neighbours {
    found: [(f64, f64); MAX_NEIGHBOURS],
    len: usize,
}

impl Default for Neighbours {
    fn default() -> Self {
        Self {
            found: [(0.0, 0.0); MAX_NEIGHBOURS],
            len: 0,
        }
    }
}

impl Neighbours {
    /// Forgets the last query's neighbours.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Offers an instance at `distance` with `output`; kept when among the `k` nearest so
    /// far (insertion into the sorted prefix).
    #[inline]
    pub fn offer(&mut self, k: usize, distance: f64, output: f64) {
        if self.len == k && distance >= self.found[k - 1].0 {
            return;
        }
        let mut i = if self.len < k {
            self.len += 1;
            self.len - 1
        } else {
            k - 1
        };
        while i > 0 && self.found[i - 1].0 > distance {
            self.found[i] = self.found[i - 1];
            i -= 1;
        }
        self.found[i] = (distance, output);
    }

    /// The neighbours found, nearest first.
    pub fn as_slice(&self) -> &[(f64, f64)] {
        &self.found[..self.len]
    }

    /// The distance-weighted constant model over the neighbours, after keeping only the
    /// largest cluster of their outputs when `cluster_gap` is given (see the module doc).
    /// NaN without neighbours.
    pub fn constant_model(&mut self, cluster_gap: Option<f64>) -> f64 {
        let n = self.len;
        let found = &mut self.found[..n];
        let (start, end) = match cluster_gap {
            Some(gap) if n > 1 => {
                found.sort_unstable_by(|a, b| a.1.total_cmp(&b.1));
                let mut best = (0, 0, 0usize, f64::INFINITY);
                let mut first = 0;
                for i in 1..=n {
                    if i == n || found[i].1 - found[i - 1].1 > gap {
                        let size = i - first;
                        let spread: f64 = found[first..i].iter().map(|p| p.0).sum();
                        if size > best.2 || (size == best.2 && spread < best.3) {
                            best = (first, i, size, spread);
                        }
                        first = i;
                    }
                }
                (best.0, best.1)
            }
            _ => (0, n),
        };
        let (mut num, mut den) = (0.0, 0.0);
        for &(distance, output) in &found[start..end] {
            let w = 1.0 / (distance + DISTANCE_EPSILON);
            num += w * output;
            den += w;
        }
        if den > 0.0 {
            num / den
        } else {
            f64::NAN
        }
    }
}

/// The weighted Manhattan distance of Eq. 7.2.1 without its normalisation by Σ W (a
/// common factor of every distance of a query: it changes neither the neighbours nor the
/// inverse-distance weights' ratios).
#[inline]
pub fn manhattan(x: &[f64], q: &[f64], w: &[f64]) -> f64 {
    let mut s = 0.0;
    for j in 0..q.len() {
        s += w[j] * (x[j] - q[j]).abs();
    }
    s
}

/// An instance-based model: the instances, their outputs, the distance weights, k and the
/// clustering.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceModel {
    d: usize,
    weights: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    k: usize,
    cluster_gap: Option<f64>,
}

/// An instance model that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InstanceError {
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("k = {k}: must be 1..={MAX_NEIGHBOURS} and at most the {instances} instances")]
    K { k: usize, instances: usize },
    #[error("{what} holds a value that is not finite")]
    NonFinite { what: &'static str },
    #[error("the distance weights must be ≥ 0 and not all 0")]
    Weights,
    #[error("the cluster gap must be positive, not {0}")]
    Gap(f64),
}

impl InstanceModel {
    /// A model over `d` inputs: instances `x` (row-major), outputs `y`, distance `weights`.
    pub fn new(
        d: usize,
        x: Vec<f64>,
        y: Vec<f64>,
        weights: Vec<f64>,
        k: usize,
        cluster_gap: Option<f64>,
    ) -> Result<Self, InstanceError> {
        let n = y.len();
        let dim = |what, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(InstanceError::Dimension {
                    what,
                    expected,
                    got,
                })
            }
        };
        dim("weights", d, weights.len())?;
        dim("instances", n * d, x.len())?;
        if !(1..=MAX_NEIGHBOURS.min(n)).contains(&k) {
            return Err(InstanceError::K { k, instances: n });
        }
        for (what, v) in [("instances", &x), ("outputs", &y), ("weights", &weights)] {
            if v.iter().any(|v| !v.is_finite()) {
                return Err(InstanceError::NonFinite { what });
            }
        }
        if weights.iter().any(|&w| w < 0.0) || weights.iter().all(|&w| w == 0.0) {
            return Err(InstanceError::Weights);
        }
        if let Some(g) = cluster_gap {
            if !(g > 0.0 && g.is_finite()) {
                return Err(InstanceError::Gap(g));
            }
        }
        Ok(Self {
            d,
            weights,
            x,
            y,
            k,
            cluster_gap,
        })
    }

    /// The prediction for query `q` (d values); NaN when `q` holds a NaN. No allocation.
    pub fn predict(&self, q: &[f64], neighbours: &mut Neighbours) -> f64 {
        if q.len() != self.d || q.iter().any(|v| v.is_nan()) {
            return f64::NAN;
        }
        neighbours.clear();
        for (row, &y) in self.x.chunks_exact(self.d).zip(&self.y) {
            neighbours.offer(self.k, manhattan(row, q, &self.weights), y);
        }
        neighbours.constant_model(self.cluster_gap)
    }
}

/// How a lazy learner answers a query from its neighbours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Local {
    /// Weighted Manhattan neighbours, the distance-weighted constant model, the output
    /// clustering when a gap is given (§7.2.1).
    Constant { k: usize, cluster_gap: Option<f64> },
    /// Euclidean neighbours in the scaled coordinates, a Gaussian-weighted local line
    /// (§7.2.2).
    Linear { k: usize },
}

/// Predicts every row `test` of the row-major `x` (d columns `cols` of its `d_all`) from
/// the rows `train`, with `weights` over all `d_all` columns; returns the predictions in
/// the order of `test`.
#[allow(clippy::too_many_arguments)]
pub fn predict_rows(
    x: &[f64],
    d_all: usize,
    y: &[f64],
    cols: &[usize],
    weights: &[f64],
    train: &[usize],
    test: &[usize],
    local: Local,
) -> Vec<f64> {
    let mut neighbours = Neighbours::default();
    let w: Vec<f64> = cols.iter().map(|&c| weights[c]).collect();
    let row = |i: usize, q: &mut Vec<f64>| {
        q.clear();
        q.extend(cols.iter().map(|&c| x[i * d_all + c]));
    };
    let mut q = Vec::with_capacity(cols.len());
    let mut r = Vec::with_capacity(cols.len());
    test.iter()
        .map(|&t| {
            row(t, &mut q);
            match local {
                Local::Constant { k, cluster_gap } => {
                    neighbours.clear();
                    let k = k.min(train.len()).min(MAX_NEIGHBOURS);
                    for &i in train {
                        row(i, &mut r);
                        neighbours.offer(k, manhattan(&r, &q, &w), y[i]);
                    }
                    neighbours.constant_model(cluster_gap)
                }
                Local::Linear { k } => {
                    // Neighbours by squared scaled distance; the "output" slot holds the row.
                    neighbours.clear();
                    let k = k.min(train.len()).min(MAX_NEIGHBOURS);
                    for &i in train {
                        row(i, &mut r);
                        let d2: f64 = (0..q.len()).map(|j| w[j] * (r[j] - q[j]).powi(2)).sum();
                        neighbours.offer(k, d2, i as f64);
                    }
                    local_line(x, d_all, y, cols, &w, &q, neighbours.as_slice())
                }
            }
        })
        .collect()
}

/// The Gaussian-weighted least-squares line through the neighbours (squared distance, row
/// index) in the scaled coordinates, evaluated at the query; the weighted mean when the
/// normal equations are singular or there are more inputs than [`MAX_LWR_INPUTS`].
fn local_line(
    x: &[f64],
    d_all: usize,
    y: &[f64],
    cols: &[usize],
    w: &[f64],
    q: &[f64],
    found: &[(f64, f64)],
) -> f64 {
    let Some(&(h2, _)) = found.last() else {
        return f64::NAN;
    };
    let h2 = h2.max(1e-12);
    let p = cols.len() + 1;
    let kernel = |d2: f64| (-d2 / h2).exp();
    let mean = {
        let (mut num, mut den) = (0.0, 0.0);
        for &(d2, i) in found {
            num += kernel(d2) * y[i as usize];
            den += kernel(d2);
        }
        num / den
    };
    if p > MAX_LWR_INPUTS + 1 || found.len() < p {
        return mean;
    }
    // Normal equations of [1, z − z_q] with ridge on the slopes.
    let mut a = [0.0; (MAX_LWR_INPUTS + 1) * (MAX_LWR_INPUTS + 1)];
    let mut b = [0.0; MAX_LWR_INPUTS + 1];
    let mut z = [0.0; MAX_LWR_INPUTS + 1];
    for &(d2, i) in found {
        let i = i as usize;
        let k = kernel(d2);
        z[0] = 1.0;
        for (j, &c) in cols.iter().enumerate() {
            z[j + 1] = w[j].sqrt() * (x[i * d_all + c] - q[j]);
        }
        for r in 0..p {
            b[r] += k * z[r] * y[i];
            for c in 0..=r {
                a[r * p + c] += k * z[r] * z[c];
            }
        }
    }
    let scale = a[0].max(1e-12);
    for r in 1..p {
        a[r * p + r] = a[r * p + r] * (1.0 + LWR_RIDGE) + 1e-12 * scale;
    }
    let mut l = [0.0; (MAX_LWR_INPUTS + 1) * (MAX_LWR_INPUTS + 1)];
    if !cholesky_lower(&a[..p * p], p, &mut l[..p * p]) {
        return mean;
    }
    // Solve L Lᵀ β = b; the intercept β₀ is the prediction at the query.
    let mut t = [0.0; MAX_LWR_INPUTS + 1];
    for r in 0..p {
        let s: f64 = (0..r).map(|c| l[r * p + c] * t[c]).sum();
        t[r] = (b[r] - s) / l[r * p + r];
    }
    let mut beta = [0.0; MAX_LWR_INPUTS + 1];
    for r in (0..p).rev() {
        let s: f64 = ((r + 1)..p).map(|c| l[c * p + r] * beta[c]).sum();
        beta[r] = (t[r] - s) / l[r * p + r];
    }
    beta[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The neighbour buffer against sorting all distances.
    #[test]
    fn neighbours_are_the_k_nearest_in_order() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for k in [1, 3, 15, MAX_NEIGHBOURS] {
            let d: Vec<f64> = (0..200).map(|_| rng.random_range(0.0..10.0)).collect();
            let mut n = Neighbours::default();
            for (i, &di) in d.iter().enumerate() {
                n.offer(k, di, i as f64);
            }
            let mut sorted = d.clone();
            sorted.sort_by(f64::total_cmp);
            let got: Vec<f64> = n.as_slice().iter().map(|p| p.0).collect();
            assert_eq!(got, sorted[..k].to_vec(), "k {k}");
        }
    }

    /// Eq. 7.2.1 and the inverse-distance mean by hand on three instances.
    #[test]
    fn constant_model_is_the_inverse_distance_mean_of_the_weighted_manhattan_neighbours() {
        // Two inputs: the first ranges over 0..2 (W = 1/4), the second over 0..10 (W = 1/100).
        let x = vec![0.0, 0.0, 2.0, 10.0, 1.0, 5.0];
        let y = vec![1.0, 3.0, 2.0];
        let w = distance_weights(&x, 2, Scaling::Range);
        assert!(
            (w[0] - 0.25).abs() < 1e-15 && (w[1] - 0.01).abs() < 1e-15,
            "{w:?}"
        );
        assert_eq!(distance_weights(&x, 2, Scaling::Unit), vec![1.0, 1.0]);
        let m = InstanceModel::new(2, x, y, w, 2, None).unwrap();
        let q = [0.4, 2.0];
        // D without the 1/ΣW factor: 0.25·0.4 + 0.01·2 = 0.12; 0.25·1.6 + 0.01·8 = 0.48;
        // 0.25·0.6 + 0.01·3 = 0.18. The two nearest: instance 0 and 2.
        let (d0, d2) = (0.12, 0.18);
        let expected = (1.0 / d0 * 1.0 + 1.0 / d2 * 2.0) / (1.0 / d0 + 1.0 / d2);
        let got = m.predict(&q, &mut Neighbours::default());
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
        assert!(m
            .predict(&[f64::NAN, 0.0], &mut Neighbours::default())
            .is_nan());
    }

    /// Neighbours passing left (+1) and right (−1): without clustering the mean is near
    /// straight; with it, the larger group answers.
    #[test]
    fn clustering_keeps_the_largest_group_of_outputs() {
        let mut n = Neighbours::default();
        for (d, y) in [
            (1.0, 1.0),
            (1.0, -1.0),
            (1.0, 1.1),
            (1.0, -1.05),
            (1.0, 0.9),
        ] {
            n.offer(5, d, y);
        }
        let mut plain = n.clone();
        assert!((plain.constant_model(None) - 0.19).abs() < 1e-9);
        let kept = n.constant_model(Some(0.5));
        assert!((kept - 1.0).abs() < 1e-9, "{kept}");
        // Equal sizes: the nearer group wins.
        let mut n = Neighbours::default();
        for (d, y) in [(0.5, 1.0), (2.0, -1.0), (0.5, 1.0), (2.0, -1.0)] {
            n.offer(4, d, y);
        }
        assert!((n.constant_model(Some(0.5)) - 1.0).abs() < 1e-9);
    }

    /// On an exactly linear function the local line reproduces it (up to the ridge), where
    /// the constant model is off by the neighbours' spread.
    #[test]
    fn local_line_reproduces_a_plane() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let n = 400;
        let x: Vec<f64> = (0..2 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = (0..n)
            .map(|i| 0.5 + 2.0 * x[2 * i] - x[2 * i + 1])
            .collect();
        let w = distance_weights(&x, 2, Scaling::Range);
        let train: Vec<usize> = (0..n - 20).collect();
        let test: Vec<usize> = (n - 20..n).collect();
        let predict = |local| predict_rows(&x, 2, &y, &[0, 1], &w, &train, &test, local);
        let linear = predict(Local::Linear { k: 20 });
        let constant = predict(Local::Constant {
            k: 20,
            cluster_gap: None,
        });
        let err = |p: &[f64]| {
            p.iter()
                .zip(&test)
                .map(|(p, &t)| (p - y[t]).abs())
                .fold(0.0, f64::max)
        };
        assert!(err(&linear) < 0.01, "linear {}", err(&linear));
        assert!(err(&constant) > 0.05, "constant {}", err(&constant));
    }
}
