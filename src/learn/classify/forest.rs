//! The random forest (Breiman 2001; thesis §5.1.1, Fig. 5.7): [`DEFAULT_TREES`] CART trees,
//! each on a bootstrap sample of the rows (n draws with replacement; the ≈ 37 % left out
//! are its out-of-bag rows), trying ⌊√d⌋ random inputs at every split, grown until pure.
//! The forest's probabilities are the mean of the trees' leaf fractions.
//!
//! The fit also reports the out-of-bag (OOB) error after 1, 2, … trees (each row voted on
//! only by the trees that did not see it) and the permutation importance of each input:
//! the increase of the OOB error when that input's values are shuffled among the rows
//! (Breiman's measure, the thesis's "increase in the error by omitting the feature").
//! Trees fit in parallel (rayon), each from its own seed, so the forest does not depend on
//! the thread count.
//!
//! At run time a prediction walks 100 flat node arrays (≈ 15 nodes each) and allocates
//! nothing: `classify/forest_100_trees` in `benches/classify.rs`.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::tree::{Tree, TreeParams};
use super::{argmax, Classifier, ClassifyError, Data, CLASSES};

/// Trees of a forest (the thesis's 100).
pub const DEFAULT_TREES: usize = 100;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Forest {
    pub trees: Vec<Tree>,
}

/// What the fit measured on the out-of-bag rows.
#[derive(Debug, Clone, PartialEq)]
pub struct OobReport {
    /// OOB error after the first t trees, t = 1..=trees (rows not yet out of bag of any
    /// tree are not counted).
    pub error_by_trees: Vec<f64>,
    /// Permutation importance per input: OOB error with the input shuffled − OOB error
    /// (empty when [`ForestOptions::importance`] is off).
    pub importance: Vec<f64>,
    /// Per row, the summed class fractions of the trees that did not see it (all zero for
    /// a row every tree saw): the OOB prediction is its argmax.
    pub oob_votes: Vec<[f64; CLASSES]>,
}

/// How [`Forest::fit_with`] grows the trees and what it measures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForestOptions {
    pub max_depth: usize,
    /// Fewest training rows a leaf may hold (1: grown until pure).
    pub min_leaf: usize,
    /// Whether to compute the permutation importance: d × n × trees tree walks, 5 minutes
    /// for a 3000-input HOG descriptor, so the door detector leaves it out.
    pub importance: bool,
}

impl Default for ForestOptions {
    /// Breiman's: grown until pure (depth capped at 40), importance measured.
    fn default() -> Self {
        Self {
            max_depth: 40,
            min_leaf: 1,
            importance: true,
        }
    }
}

impl Forest {
    /// Fits `trees` trees on `data`; deterministic by `seed`.
    pub fn fit(data: &Data, trees: usize, seed: u64) -> (Self, OobReport) {
        Self::fit_with(data, trees, seed, &ForestOptions::default())
    }

    /// [`Forest::fit`] with the trees' depth and leaf size and the importance chosen.
    pub fn fit_with(
        data: &Data,
        trees: usize,
        seed: u64,
        options: &ForestOptions,
    ) -> (Self, OobReport) {
        let n = data.n();
        let mtry = ((data.d as f64).sqrt().floor() as usize).max(1);
        let params = TreeParams {
            max_depth: options.max_depth,
            min_leaf: options.min_leaf,
            mtry: Some(mtry),
        };
        let fitted: Vec<(Tree, Vec<bool>)> = (0..trees)
            .into_par_iter()
            .map(|t| {
                let mut rng = ChaCha8Rng::seed_from_u64(
                    seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                let mut in_bag = vec![false; n];
                let mut rows: Vec<usize> = (0..n)
                    .map(|_| {
                        let r = rng.random_range(0..n);
                        in_bag[r] = true;
                        r
                    })
                    .collect();
                let tree = Tree::fit_rows(data, &mut rows, &params, rng.random());
                (tree, in_bag)
            })
            .collect();
        // OOB votes, tree by tree.
        let mut votes = vec![[0.0f64; CLASSES]; n];
        let mut error_by_trees = Vec::with_capacity(trees);
        for (tree, in_bag) in &fitted {
            for i in 0..n {
                if !in_bag[i] {
                    let p = tree.leaf(data.row(i)).p;
                    for c in 0..CLASSES {
                        votes[i][c] += p[c];
                    }
                }
            }
            error_by_trees.push(oob_error(&votes, &data.y));
        }
        let base = error_by_trees.last().copied().unwrap_or(0.0);
        // Permutation importance: shuffle one column among all rows, re-vote out of bag.
        let features = if options.importance { data.d } else { 0 };
        let importance: Vec<f64> = (0..features)
            .into_par_iter()
            .map(|j| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1 + j as u64));
                let mut perm: Vec<usize> = (0..n).collect();
                perm.shuffle(&mut rng);
                let mut row = vec![0.0; data.d];
                let mut votes = vec![[0.0f64; CLASSES]; n];
                for i in 0..n {
                    row.copy_from_slice(data.row(i));
                    row[j] = data.x[perm[i] * data.d + j];
                    for (tree, in_bag) in &fitted {
                        if !in_bag[i] {
                            let p = tree.leaf(&row).p;
                            for c in 0..CLASSES {
                                votes[i][c] += p[c];
                            }
                        }
                    }
                }
                oob_error(&votes, &data.y) - base
            })
            .collect();
        (
            Forest {
                trees: fitted.into_iter().map(|(t, _)| t).collect(),
            },
            OobReport {
                error_by_trees,
                importance,
                oob_votes: votes,
            },
        )
    }

    pub fn validate(&self, d: usize) -> Result<(), ClassifyError> {
        if self.trees.is_empty() {
            return Err(ClassifyError::Invalid("forest: no trees".into()));
        }
        for (i, t) in self.trees.iter().enumerate() {
            t.validate(d)
                .map_err(|e| ClassifyError::Invalid(format!("forest tree {i}: {e}")))?;
        }
        Ok(())
    }
}

fn oob_error(votes: &[[f64; CLASSES]], y: &[usize]) -> f64 {
    let (mut wrong, mut counted) = (0usize, 0usize);
    for (v, &t) in votes.iter().zip(y) {
        if v.iter().any(|&x| x > 0.0) {
            counted += 1;
            wrong += usize::from(argmax(v) != t);
        }
    }
    if counted == 0 {
        0.0
    } else {
        wrong as f64 / counted as f64
    }
}

impl Classifier for Forest {
    fn predict_proba(&self, x: &[f64], p: &mut [f64; CLASSES]) {
        *p = [0.0; CLASSES];
        for t in &self.trees {
            let leaf = t.leaf(x);
            for c in 0..CLASSES {
                p[c] += leaf.p[c];
            }
        }
        let k = self.trees.len() as f64;
        for v in p.iter_mut() {
            *v /= k;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_data::blobs;
    use super::*;

    /// On blobs where only input 0 and 1 carry the class (inputs 2–5 are noise), the OOB
    /// error falls to the Bayes level and the informative inputs are the most important;
    /// the same seed gives the same forest.
    #[test]
    fn oob_error_and_importance_find_the_informative_inputs() {
        // Class 0 at +4 on x0, class 1 at +4 on x1, class 2 at the origin (blobs puts class
        // 2's centre on axis 2 % 2 = 0 for d = 2; here d = 6 so axis 2 — make it noise-free
        // by dropping that column).
        let mut data = blobs(6, 200, 4.0, 5);
        for i in 0..data.n() {
            if data.y[i] == 2 {
                data.x[i * 6 + 2] -= 4.0;
            }
        }
        let (f, report) = Forest::fit(&data, 60, 9);
        let last = *report.error_by_trees.last().unwrap();
        assert!(last < 0.05, "OOB error {last}");
        assert!(report.error_by_trees[0] >= last - 0.02);
        let imp = &report.importance;
        for noise in 2..6 {
            assert!(imp[0] > imp[noise] && imp[1] > imp[noise], "{imp:?}");
        }
        let (g, _) = Forest::fit(&data, 60, 9);
        assert_eq!(f, g);
        f.validate(6).unwrap();
    }
}
