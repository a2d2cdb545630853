//! The CART classification tree (Breiman et al. 1984; the thesis's "regression trees"
//! classify, §5.1.1): binary splits `x_j ≤ t` chosen by the largest decrease of the Gini
//! impurity, thresholds halfway between neighbouring values, grown until a node is pure,
//! holds fewer than `2·min_leaf` rows or reaches `max_depth`. A leaf stores the class
//! fractions of its training rows, so a tree (and a forest, by averaging) gives
//! probabilities.
//!
//! Stored flat: one array of nodes, children by index, so prediction is a loop without
//! allocation or recursion. The forest reuses the fit with a random subset of `mtry`
//! inputs tried at every node.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Classifier, ClassifyError, Data, CLASSES};

/// `feature` of a leaf.
pub const LEAF: u32 = u32::MAX;

/// One node: a split (`feature`, `threshold`, children) or a leaf (`feature == LEAF`,
/// class fractions in `p`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Node {
    pub feature: u32,
    pub threshold: f64,
    pub left: u32,
    pub right: u32,
    pub p: [f64; CLASSES],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tree {
    /// Node 0 is the root.
    pub nodes: Vec<Node>,
}

/// How a tree grows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreeParams {
    pub max_depth: usize,
    pub min_leaf: usize,
    /// Inputs tried at each node (`None`: all).
    pub mtry: Option<usize>,
}

impl TreeParams {
    /// The single tree: leaves of at least 5 rows (unpruned trees on 10 Hz data memorise
    /// single ticks), depth ≤ 20.
    pub fn cart() -> Self {
        Self {
            max_depth: 20,
            min_leaf: 5,
            mtry: None,
        }
    }
}

impl Tree {
    /// Fits on every row of `data`.
    pub fn fit(data: &Data, params: &TreeParams, seed: u64) -> Self {
        let mut rows: Vec<usize> = (0..data.n()).collect();
        Self::fit_rows(data, &mut rows, params, seed)
    }

    /// Fits on `rows` (repeats allowed: a bootstrap sample); reorders them.
    pub fn fit_rows(data: &Data, rows: &mut [usize], params: &TreeParams, seed: u64) -> Self {
        let mut g = Grower {
            data,
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            nodes: Vec::new(),
            features: (0..data.d).collect(),
            pairs: Vec::with_capacity(rows.len()),
        };
        g.grow(rows, 0);
        Tree { nodes: g.nodes }
    }

    /// The leaf `x` falls into.
    #[inline]
    pub fn leaf(&self, x: &[f64]) -> &Node {
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            if n.feature == LEAF {
                return n;
            }
            i = if x[n.feature as usize] <= n.threshold {
                n.left
            } else {
                n.right
            } as usize;
        }
    }

    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        if self.nodes.is_empty() {
            return Err(ClassifyError::Invalid("tree: no nodes".into()));
        }
        let n = self.nodes.len() as u32;
        for (i, node) in self.nodes.iter().enumerate() {
            if node.feature == LEAF {
                if node.p.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(ClassifyError::Invalid(format!(
                        "tree node {i}: leaf fractions must be finite and ≥ 0"
                    )));
                }
                continue;
            }
            // Children after their parent: the walk always ends at a leaf.
            if node.feature as usize >= d
                || !node.threshold.is_finite()
                || node.left <= i as u32
                || node.right <= i as u32
                || node.left >= n
                || node.right >= n
            {
                return Err(ClassifyError::Invalid(format!(
                    "tree node {i}: feature {} of {d}, children {} and {} of {n} nodes (must follow the node)",
                    node.feature, node.left, node.right
                )));
            }
        }
        Ok(())
    }
}

impl Classifier for Tree {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        *p = self.leaf(x).p;
    }
}

fn gini(counts: &[usize; CLASSES], n: usize) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let n = n as f64;
    1.0 - counts.iter().map(|&c| (c as f64 / n).powi(2)).sum::<f64>()
}

struct Grower<'a> {
    data: &'a Data,
    params: &'a TreeParams,
    rng: ChaCha8Rng,
    nodes: Vec<Node>,
    features: Vec<usize>,
    pairs: Vec<(f64, usize)>,
}

impl Grower<'_> {
    fn leaf(&mut self, counts: &[usize; CLASSES], n: usize) -> u32 {
        let i = self.nodes.len() as u32;
        self.nodes.push(Node {
            feature: LEAF,
            threshold: 0.0,
            left: 0,
            right: 0,
            p: std::array::from_fn(|c| counts[c] as f64 / n.max(1) as f64),
        });
        i
    }

    fn grow(&mut self, rows: &mut [usize], depth: usize) -> u32 {
        let n = rows.len();
        let mut counts = [0usize; CLASSES];
        for &r in rows.iter() {
            counts[self.data.y[r]] += 1;
        }
        let min_leaf = self.params.min_leaf.max(1);
        if depth >= self.params.max_depth
            || n < 2 * min_leaf
            || counts.iter().filter(|&&c| c > 0).count() <= 1
        {
            return self.leaf(&counts, n);
        }
        let parent = gini(&counts, n);
        let tried = match self.params.mtry {
            Some(m) if m < self.features.len() => {
                self.features.partial_shuffle(&mut self.rng, m);
                m
            }
            _ => self.features.len(),
        };
        // (impurity, feature, threshold)
        let mut best: Option<(f64, usize, f64)> = None;
        for k in 0..tried {
            let f = self.features[k];
            self.pairs.clear();
            self.pairs.extend(
                rows.iter()
                    .map(|&r| (self.data.x[r * self.data.d + f], self.data.y[r])),
            );
            self.pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            let mut left = [0usize; CLASSES];
            for i in 0..n - 1 {
                left[self.pairs[i].1] += 1;
                let nl = i + 1;
                if nl < min_leaf || n - nl < min_leaf || self.pairs[i].0 == self.pairs[i + 1].0 {
                    continue;
                }
                let right: [usize; CLASSES] = std::array::from_fn(|c| counts[c] - left[c]);
                let imp = (nl as f64 * gini(&left, nl) + (n - nl) as f64 * gini(&right, n - nl))
                    / n as f64;
                if best.is_none_or(|b| imp < b.0) {
                    let t = 0.5 * (self.pairs[i].0 + self.pairs[i + 1].0);
                    best = Some((imp, f, t));
                }
            }
        }
        let Some((_, f, t)) = best.filter(|b| b.0 < parent - 1e-12) else {
            return self.leaf(&counts, n);
        };
        // Partition: rows with x_f ≤ t first.
        let d = self.data.d;
        let mut split = 0;
        for i in 0..n {
            if self.data.x[rows[i] * d + f] <= t {
                rows.swap(i, split);
                split += 1;
            }
        }
        let me = self.nodes.len();
        self.nodes.push(Node {
            feature: f as u32,
            threshold: t,
            left: 0,
            right: 0,
            p: [0.0; CLASSES],
        });
        let (l, r) = rows.split_at_mut(split);
        let left = self.grow(l, depth + 1);
        let right = self.grow(r, depth + 1);
        self.nodes[me].left = left;
        self.nodes[me].right = right;
        me as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Classes separated by thresholds on one input: the tree finds the halfway points and
    /// classifies every training row right.
    #[test]
    fn finds_the_separating_thresholds() {
        let mut data = Data {
            d: 2,
            x: Vec::new(),
            y: Vec::new(),
            group: Vec::new(),
        };
        for i in 0..30 {
            let v = i as f64; // classes 0: 0..9, 1: 10..19, 2: 20..29
            data.x.extend([((i * 7) % 5) as f64, v]);
            data.y.push(i / 10);
            data.group.push(0);
        }
        let t = Tree::fit(
            &data,
            &TreeParams {
                max_depth: 10,
                min_leaf: 1,
                mtry: None,
            },
            1,
        );
        assert_eq!(t.nodes.len(), 5, "{t:?}");
        assert_eq!(t.nodes[0].feature, 1);
        let mut thresholds: Vec<f64> = t
            .nodes
            .iter()
            .filter(|n| n.feature != LEAF)
            .map(|n| n.threshold)
            .collect();
        thresholds.sort_by(f64::total_cmp);
        assert_eq!(thresholds, vec![9.5, 19.5]);
        for i in 0..30 {
            assert_eq!(t.predict(data.row(i)), data.y[i]);
        }
        t.validate(2).unwrap();
        let mut bad = t.clone();
        bad.nodes[0].left = 0;
        assert!(bad.validate(2).is_err());
    }
}
