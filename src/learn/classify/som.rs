//! The unsupervised 1-D self-organising map of thesis §5.1.2 (Kohonen): `k` (3–5) neurons on
//! a line, each a prototype image; for each input x the best-matching neuron c (nearest in
//! Euclidean distance) and its neighbours move towards x: m_i += α(t)·h_ci(t)·(x − m_i) with
//! h_ci = exp(−(i − c)²/2σ(t)²). α falls linearly from 0.5 to 0.01 and σ from k/2 to 0.5
//! over the training; the inputs are visited in a seeded random order each epoch. The
//! neurons start evenly spaced on the data's first principal axis (mean ± 2 standard
//! deviations along it, found by power iteration), as the thesis describes, so the map is
//! deterministic by seed. The inputs are the 20 × 20 downsampled floor masks of a scenario
//! recording; the map's weights are written as images and its neurons' class counts show
//! whether the scenarios discover themselves.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A trained map: `weights[i]` is neuron i's prototype.
#[derive(Debug, Clone, PartialEq)]
pub struct Som {
    pub weights: Vec<Vec<f64>>,
}

impl Som {
    /// Trains `k` neurons on `rows` for `epochs` passes.
    pub fn train(rows: &[Vec<f64>], k: usize, epochs: usize, seed: u64) -> Som {
        let d = rows.first().map_or(0, |r| r.len());
        let n = rows.len().max(1) as f64;
        let mut mean = vec![0.0; d];
        for r in rows {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += v / n;
            }
        }
        // First principal axis by power iteration on the centred rows.
        let mut axis: Vec<f64> = (0..d).map(|j| 1.0 + (j % 7) as f64 * 0.1).collect();
        let mut sd = 0.0;
        for _ in 0..50 {
            let mut next = vec![0.0; d];
            for r in rows {
                let proj: f64 = r
                    .iter()
                    .zip(&mean)
                    .zip(&axis)
                    .map(|((v, m), a)| (v - m) * a)
                    .sum();
                for ((o, v), m) in next.iter_mut().zip(r).zip(&mean) {
                    *o += proj * (v - m);
                }
            }
            let norm = next.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm == 0.0 {
                break;
            }
            sd = (norm / n).sqrt();
            axis = next.into_iter().map(|v| v / norm).collect();
        }
        let mut weights: Vec<Vec<f64>> = (0..k)
            .map(|i| {
                let t = if k > 1 {
                    -2.0 + 4.0 * i as f64 / (k - 1) as f64
                } else {
                    0.0
                };
                mean.iter()
                    .zip(&axis)
                    .map(|(m, a)| m + t * sd * a)
                    .collect()
            })
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut order: Vec<usize> = (0..rows.len()).collect();
        let total = (epochs * rows.len()).max(1) as f64;
        let mut step = 0usize;
        for _ in 0..epochs {
            order.shuffle(&mut rng);
            for &r in &order {
                let frac = step as f64 / total;
                let alpha = 0.5 + (0.01 - 0.5) * frac;
                let sigma = (k as f64 / 2.0) * (1.0 - frac) + 0.5 * frac;
                let x = &rows[r];
                let c = best_matching(&weights, x);
                for (i, w) in weights.iter_mut().enumerate() {
                    let h = (-((i as f64 - c as f64).powi(2)) / (2.0 * sigma * sigma)).exp();
                    for (wj, xj) in w.iter_mut().zip(x) {
                        *wj += alpha * h * (xj - *wj);
                    }
                }
                step += 1;
            }
        }
        Som { weights }
    }

    /// The neuron nearest to `x`.
    pub fn classify(&self, x: &[f64]) -> usize {
        best_matching(&self.weights, x)
    }
}

fn best_matching(weights: &[Vec<f64>], x: &[f64]) -> usize {
    let mut best = (0, f64::INFINITY);
    for (i, w) in weights.iter().enumerate() {
        let d: f64 = w.iter().zip(x).map(|(a, b)| (a - b) * (a - b)).sum();
        if d < best.1 {
            best = (i, d);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three clusters of 16-pixel images (one lit quarter each, with noise): a 3-neuron map
    /// gives each cluster its own neuron, each weight nearer its own cluster's image than
    /// any other's and within 0.3 of it in every pixel (the final neighbourhood σ = 0.5
    /// still pulls a neuron 13 % towards each neighbour's inputs: 27 % for the middle one).
    #[test]
    fn three_neurons_find_three_clusters() {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let proto = |c: usize| -> Vec<f64> { (0..16).map(|j| f64::from(j / 4 == c)).collect() };
        let mut rows = Vec::new();
        for i in 0..150 {
            let c = i % 3;
            rows.push(
                proto(c)
                    .iter()
                    .map(|v| v + rng.random_range(-0.05..0.05))
                    .collect(),
            );
        }
        let som = Som::train(&rows, 3, 20, 1);
        let neurons: Vec<usize> = (0..3).map(|c| som.classify(&proto(c))).collect();
        let mut distinct = neurons.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), 3, "{neurons:?}");
        for c in 0..3 {
            let w = &som.weights[neurons[c]];
            let err = w
                .iter()
                .zip(proto(c))
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 0.3, "cluster {c}: {err}");
            let dist = |k: usize| {
                w.iter()
                    .zip(proto(k))
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f64>()
            };
            assert!((0..3).all(|k| k == c || dist(c) < dist(k)), "cluster {c}");
        }
    }
}
