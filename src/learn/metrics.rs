//! Regression error metrics and cross-validation splits by trajectory (SPEC §6, thesis §3.5).
//!
//! NMSE = MSE / var(target) with the population variance (divide by N), so predicting the
//! target mean scores 1; NRMSE = RMSE / std(target) = √NMSE. Splits never cut a trajectory:
//! samples carry a group id, whole groups are shuffled (seeded ChaCha8) and dealt to folds,
//! because neighbouring samples of one trajectory are nearly identical and a per-sample split
//! would leak them into the test set.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    #[error("prediction has {predicted} values, target {target}")]
    Length { predicted: usize, target: usize },
    #[error("no values")]
    Empty,
    #[error("the target has zero variance, so the normalised error is undefined")]
    ZeroVariance,
    #[error("{groups} trajectories cannot be split {into} ways by trajectory")]
    TooFewGroups { groups: usize, into: usize },
    #[error("fractions must be in (0, 1) and sum to less than 1 (got {0:?})")]
    Fraction(Vec<f64>),
    #[error("at least 2 folds are needed (got {0})")]
    Folds(usize),
}

fn check(predicted: &[f64], target: &[f64]) -> Result<(), MetricsError> {
    if predicted.len() != target.len() {
        return Err(MetricsError::Length {
            predicted: predicted.len(),
            target: target.len(),
        });
    }
    if target.is_empty() {
        return Err(MetricsError::Empty);
    }
    Ok(())
}

/// Mean squared error.
pub fn mse(predicted: &[f64], target: &[f64]) -> Result<f64, MetricsError> {
    check(predicted, target)?;
    Ok(predicted
        .iter()
        .zip(target)
        .map(|(p, t)| (p - t) * (p - t))
        .sum::<f64>()
        / target.len() as f64)
}

/// Population variance (divide by N).
pub fn variance(values: &[f64]) -> Result<f64, MetricsError> {
    if values.is_empty() {
        return Err(MetricsError::Empty);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    Ok(values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n)
}

/// MSE / var(target).
pub fn nmse(predicted: &[f64], target: &[f64]) -> Result<f64, MetricsError> {
    let m = mse(predicted, target)?;
    let v = variance(target)?;
    if v <= 0.0 {
        return Err(MetricsError::ZeroVariance);
    }
    Ok(m / v)
}

pub fn rmse(predicted: &[f64], target: &[f64]) -> Result<f64, MetricsError> {
    Ok(mse(predicted, target)?.sqrt())
}

/// Pearson's correlation coefficient of two series of the same length (0 when either is
/// constant).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    if sxx > 0.0 && syy > 0.0 {
        sxy / (sxx * syy).sqrt()
    } else {
        0.0
    }
}

/// RMSE / std(target) = √NMSE.
pub fn nrmse(predicted: &[f64], target: &[f64]) -> Result<f64, MetricsError> {
    Ok(nmse(predicted, target)?.sqrt())
}

/// Sample indices of a train/test split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

/// Sample indices of a train/validation/test split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreeWaySplit {
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    pub test: Vec<usize>,
}

/// Distinct group ids in a seeded random order.
fn shuffled_groups(groups: &[usize], seed: u64) -> Vec<usize> {
    let mut ids: Vec<usize> = groups.to_vec();
    ids.sort_unstable();
    ids.dedup();
    ids.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    ids
}

/// Sample indices whose group is in `chosen` (a sorted list).
fn samples_of(groups: &[usize], chosen: &[usize]) -> Vec<usize> {
    (0..groups.len())
        .filter(|&i| chosen.binary_search(&groups[i]).is_ok())
        .collect()
}

fn sorted(mut v: Vec<usize>) -> Vec<usize> {
    v.sort_unstable();
    v
}

/// k-fold cross-validation by trajectory: shuffled groups are dealt round-robin to `folds`
/// test sets; fold f trains on the other groups.
pub fn k_fold_by_group(
    groups: &[usize],
    folds: usize,
    seed: u64,
) -> Result<Vec<Split>, MetricsError> {
    if folds < 2 {
        return Err(MetricsError::Folds(folds));
    }
    let ids = shuffled_groups(groups, seed);
    if ids.len() < folds {
        return Err(MetricsError::TooFewGroups {
            groups: ids.len(),
            into: folds,
        });
    }
    Ok((0..folds)
        .map(|f| {
            let test_groups = sorted(
                ids.iter()
                    .enumerate()
                    .filter(|(i, _)| i % folds == f)
                    .map(|(_, g)| *g)
                    .collect(),
            );
            let train_groups = sorted(
                ids.iter()
                    .enumerate()
                    .filter(|(i, _)| i % folds != f)
                    .map(|(_, g)| *g)
                    .collect(),
            );
            Split {
                train: samples_of(groups, &train_groups),
                test: samples_of(groups, &test_groups),
            }
        })
        .collect())
}

/// Hold-out by trajectory: round(fraction·G) groups train (at least 1, at most G − 1), the
/// rest test. 60/40 is `train_fraction = 0.6`.
pub fn holdout_by_group(
    groups: &[usize],
    train_fraction: f64,
    seed: u64,
) -> Result<Split, MetricsError> {
    if !(train_fraction > 0.0 && train_fraction < 1.0) {
        return Err(MetricsError::Fraction(vec![train_fraction]));
    }
    let ids = shuffled_groups(groups, seed);
    let g = ids.len();
    if g < 2 {
        return Err(MetricsError::TooFewGroups { groups: g, into: 2 });
    }
    let n_train = ((train_fraction * g as f64).round() as usize).clamp(1, g - 1);
    Ok(Split {
        train: samples_of(groups, &sorted(ids[..n_train].to_vec())),
        test: samples_of(groups, &sorted(ids[n_train..].to_vec())),
    })
}

/// Train/validation/test by trajectory with round(f·G) groups each for the first two (at
/// least 1 each, at least 1 left for test). 60/20/20 is `(0.6, 0.2)`.
pub fn train_validation_test_by_group(
    groups: &[usize],
    train_fraction: f64,
    validation_fraction: f64,
    seed: u64,
) -> Result<ThreeWaySplit, MetricsError> {
    let ok = |f: f64| f > 0.0 && f < 1.0;
    if !ok(train_fraction)
        || !ok(validation_fraction)
        || train_fraction + validation_fraction >= 1.0
    {
        return Err(MetricsError::Fraction(vec![
            train_fraction,
            validation_fraction,
        ]));
    }
    let ids = shuffled_groups(groups, seed);
    let g = ids.len();
    if g < 3 {
        return Err(MetricsError::TooFewGroups { groups: g, into: 3 });
    }
    let n_train = ((train_fraction * g as f64).round() as usize).clamp(1, g - 2);
    let n_val = ((validation_fraction * g as f64).round() as usize).clamp(1, g - 1 - n_train);
    Ok(ThreeWaySplit {
        train: samples_of(groups, &sorted(ids[..n_train].to_vec())),
        validation: samples_of(groups, &sorted(ids[n_train..n_train + n_val].to_vec())),
        test: samples_of(groups, &sorted(ids[n_train + n_val..].to_vec())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn metrics_match_hand_computation() {
        // Errors 0, −1, 1, −2: SSE 6, MSE 1.5. Target mean 3, deviations −2, 0, −1, 3:
        // variance 14/4 = 3.5.
        let p = [1.0, 2.0, 3.0, 4.0];
        let t = [1.0, 3.0, 2.0, 6.0];
        assert_eq!(mse(&p, &t).unwrap(), 1.5);
        assert_eq!(variance(&t).unwrap(), 3.5);
        assert!((nmse(&p, &t).unwrap() - 1.5 / 3.5).abs() < 1e-15);
        assert!((rmse(&p, &t).unwrap() - 1.5f64.sqrt()).abs() < 1e-15);
        assert!((nrmse(&p, &t).unwrap() - (1.5f64 / 3.5).sqrt()).abs() < 1e-15);
        // Predicting the mean scores NMSE 1.
        assert!((nmse(&[3.0; 4], &t).unwrap() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn metrics_refuse_bad_input() {
        assert_eq!(
            mse(&[1.0], &[1.0, 2.0]),
            Err(MetricsError::Length {
                predicted: 1,
                target: 2
            })
        );
        assert_eq!(mse(&[], &[]), Err(MetricsError::Empty));
        assert_eq!(
            nmse(&[1.0, 2.0], &[2.0, 2.0]),
            Err(MetricsError::ZeroVariance)
        );
        assert_eq!(
            k_fold_by_group(&[0, 0, 1], 3, 0),
            Err(MetricsError::TooFewGroups { groups: 2, into: 3 })
        );
        assert_eq!(
            holdout_by_group(&[0, 0, 0], 0.6, 0),
            Err(MetricsError::TooFewGroups { groups: 1, into: 2 })
        );
        assert!(holdout_by_group(&[0, 1], 1.0, 0).is_err());
    }

    #[test]
    fn holdout_sizes_follow_group_counts() {
        // 10 trajectories of 3 samples: 60/40 → 6 and 4 trajectories; 60/20/20 → 6/2/2.
        let groups: Vec<usize> = (0..30).map(|i| i / 3).collect();
        let s = holdout_by_group(&groups, 0.6, 9).unwrap();
        assert_eq!((s.train.len(), s.test.len()), (18, 12));
        let t = train_validation_test_by_group(&groups, 0.6, 0.2, 9).unwrap();
        assert_eq!(
            (t.train.len(), t.validation.len(), t.test.len()),
            (18, 6, 6)
        );
        assert_eq!(
            t,
            train_validation_test_by_group(&groups, 0.6, 0.2, 9).unwrap(),
            "seeded"
        );
    }

    fn group_of(groups: &[usize], part: &[usize]) -> std::collections::BTreeSet<usize> {
        part.iter().map(|&i| groups[i]).collect()
    }

    proptest! {
        #[test]
        fn folds_never_split_a_group(groups in proptest::collection::vec(0usize..12, 1..200), folds in 2usize..6, seed in any::<u64>()) {
            let distinct = group_of(&groups, &(0..groups.len()).collect::<Vec<_>>()).len();
            match k_fold_by_group(&groups, folds, seed) {
                Err(e) => prop_assert_eq!(e, MetricsError::TooFewGroups { groups: distinct, into: folds }),
                Ok(splits) => {
                    let mut seen = vec![0usize; groups.len()];
                    for s in &splits {
                        prop_assert!(group_of(&groups, &s.train).is_disjoint(&group_of(&groups, &s.test)));
                        prop_assert_eq!(s.train.len() + s.test.len(), groups.len());
                        prop_assert!(!s.test.is_empty());
                        s.test.iter().for_each(|&i| seen[i] += 1);
                    }
                    // Every sample is tested exactly once over the folds.
                    prop_assert!(seen.iter().all(|&c| c == 1));
                }
            }
            if distinct >= 3 {
                let t = train_validation_test_by_group(&groups, 0.6, 0.2, seed).unwrap();
                let (a, b, c) = (group_of(&groups, &t.train), group_of(&groups, &t.validation), group_of(&groups, &t.test));
                prop_assert!(a.is_disjoint(&b) && a.is_disjoint(&c) && b.is_disjoint(&c));
                prop_assert_eq!(t.train.len() + t.validation.len() + t.test.len(), groups.len());
                let h = holdout_by_group(&groups, 0.6, seed).unwrap();
                prop_assert!(group_of(&groups, &h.train).is_disjoint(&group_of(&groups, &h.test)));
            }
        }
    }
}
