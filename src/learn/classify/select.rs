//! Feature selection (thesis §3.4.3, §5.1.1): the mRMR filter (Peng, Long & Ding 2005) and
//! the forward-chaining wrapper.
//!
//! - mRMR ranks inputs by mutual information with the class minus the mean mutual
//!   information with the inputs already chosen ("MID"). Mutual information is estimated on
//!   10 equal-frequency bins per input (ties kept in one bin).
//! - Forward chaining starts empty and adds, one at a time, the candidate whose addition
//!   gives the lowest k-fold cross-validation error by trajectory, up to `max_inputs`; it
//!   then keeps the shortest prefix within `tolerance` of the lowest error seen. The
//!   thesis chained over the mRMR ranking; `train scenario --select forward` does the same
//!   over its top 20. The CV error that chose the inputs is the one reported, as in the
//!   thesis (optimistic by the choice; `eval --task scenario` in held-out worlds is not).

use rayon::prelude::*;

use super::{cross_validate, ClassifyError, Data, FitParams, Method, CLASSES};

/// Bins per input for the mutual information.
const BINS: usize = 10;

/// Equal-frequency bin of every row of column `j`.
fn bins_of(data: &Data, j: usize) -> Vec<usize> {
    let n = data.n();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| data.x[a * data.d + j].total_cmp(&data.x[b * data.d + j]));
    let mut bins = vec![0; n];
    let mut bin = 0;
    for (rank, &i) in order.iter().enumerate() {
        let want = rank * BINS / n.max(1);
        // Equal values stay in one bin.
        if want > bin && rank > 0 && data.x[order[rank - 1] * data.d + j] != data.x[i * data.d + j]
        {
            bin = want;
        }
        bins[i] = bin;
    }
    bins
}

/// Mutual information (nats) of two discrete variables with `ka` and `kb` values.
pub fn mutual_information(a: &[usize], ka: usize, b: &[usize], kb: usize) -> f64 {
    let n = a.len() as f64;
    let mut joint = vec![0.0; ka * kb];
    let (mut pa, mut pb) = (vec![0.0; ka], vec![0.0; kb]);
    for (&x, &y) in a.iter().zip(b) {
        joint[x * kb + y] += 1.0;
        pa[x] += 1.0;
        pb[y] += 1.0;
    }
    let mut mi = 0.0;
    for x in 0..ka {
        for y in 0..kb {
            let j = joint[x * kb + y];
            if j > 0.0 {
                mi += j / n * (j * n / (pa[x] * pb[y])).ln();
            }
        }
    }
    mi
}

/// The first `k` inputs by mRMR (MID), best first.
pub fn mrmr(data: &Data, k: usize) -> Vec<usize> {
    let bins: Vec<Vec<usize>> = (0..data.d)
        .into_par_iter()
        .map(|j| bins_of(data, j))
        .collect();
    let relevance: Vec<f64> = bins
        .iter()
        .map(|b| mutual_information(b, BINS, &data.y, CLASSES))
        .collect();
    let mut chosen: Vec<usize> = Vec::new();
    let mut redundancy = vec![0.0; data.d];
    while chosen.len() < k.min(data.d) {
        let m = chosen.len() as f64;
        // An input without information on the class (a constant one) is never chosen
        // while an informative one is left: its MID score 0 − 0 would beat every
        // informative input more redundant than relevant.
        let informative = (0..data.d).any(|j| !chosen.contains(&j) && relevance[j] > 1e-9);
        let next = (0..data.d)
            .filter(|j| !chosen.contains(j) && (!informative || relevance[*j] > 1e-9))
            .max_by(|&a, &b| {
                let sa = relevance[a] - if m > 0.0 { redundancy[a] / m } else { 0.0 };
                let sb = relevance[b] - if m > 0.0 { redundancy[b] / m } else { 0.0 };
                sa.total_cmp(&sb).then(b.cmp(&a))
            })
            .expect("fewer chosen than inputs");
        chosen.push(next);
        let bn = &bins[next];
        let add: Vec<f64> = (0..data.d)
            .into_par_iter()
            .map(|j| {
                if chosen.contains(&j) {
                    0.0
                } else {
                    mutual_information(&bins[j], BINS, bn, BINS)
                }
            })
            .collect();
        for j in 0..data.d {
            redundancy[j] += add[j];
        }
    }
    chosen
}

/// The forward-chaining result.
#[derive(Debug, Clone, PartialEq)]
pub struct Chained {
    /// The kept inputs, in the order they were added.
    pub inputs: Vec<usize>,
    /// (input added, CV error with it and all before it), for every step taken.
    pub curve: Vec<(usize, f64)>,
}

/// Forward chaining over `candidates` (see the module doc).
#[allow(clippy::too_many_arguments)]
pub fn forward_chain(
    method: Method,
    data: &Data,
    candidates: &[usize],
    max_inputs: usize,
    tolerance: f64,
    folds: usize,
    params: &FitParams,
    on_step: &mut dyn FnMut(usize, f64),
) -> Result<Chained, ClassifyError> {
    let all_rows: Vec<usize> = (0..data.n()).collect();
    forward_chain_by(candidates, max_inputs, tolerance, on_step, |cols| {
        let sub = data.subset(&all_rows, cols);
        Ok(cross_validate(method, &sub, folds, params)?.error_rate())
    })
}

/// Forward chaining over `candidates` with any cross-validated error `error(inputs)` (a
/// classifier's error rate, a regression's MSE; the candidates of a step are scored in
/// parallel): adds the best candidate one at a time up to `max_inputs`, then keeps the
/// shortest prefix within `tolerance` of the lowest error seen.
pub fn forward_chain_by<E: Send>(
    candidates: &[usize],
    max_inputs: usize,
    tolerance: f64,
    on_step: &mut dyn FnMut(usize, f64),
    error: impl Fn(&[usize]) -> Result<f64, E> + Sync,
) -> Result<Chained, E> {
    let mut chosen: Vec<usize> = Vec::new();
    let mut curve = Vec::new();
    while chosen.len() < max_inputs.min(candidates.len()) {
        let tries: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|c| !chosen.contains(c))
            .collect();
        let errors: Vec<Result<f64, E>> = tries
            .par_iter()
            .map(|&c| {
                let mut cols = chosen.clone();
                cols.push(c);
                error(&cols)
            })
            .collect();
        let mut best: Option<(usize, f64)> = None;
        for (&c, e) in tries.iter().zip(errors) {
            let e = e?;
            if best.is_none_or(|b| e < b.1) {
                best = Some((c, e));
            }
        }
        let (c, e) = best.expect("a candidate is left");
        chosen.push(c);
        curve.push((c, e));
        on_step(c, e);
    }
    let lowest = curve.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
    let keep = curve
        .iter()
        .position(|c| c.1 <= lowest + tolerance)
        .map_or(0, |i| i + 1);
    Ok(Chained {
        inputs: chosen[..keep].to_vec(),
        curve,
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_data::blobs;
    use super::*;

    /// MI against hand values: a variable with itself gives its entropy (ln 2 for a fair
    /// bit), independent ones give 0.
    #[test]
    fn mutual_information_matches_closed_forms() {
        let a = [0, 1, 0, 1, 0, 1, 0, 1];
        let b = [0, 0, 1, 1, 0, 0, 1, 1];
        assert!((mutual_information(&a, 2, &a, 2) - 2f64.ln()).abs() < 1e-12);
        assert!(mutual_information(&a, 2, &b, 2).abs() < 1e-12);
    }

    /// mRMR puts an informative input first and ranks its exact copy below another
    /// informative input (redundancy), and forward chaining keeps the informative ones.
    #[test]
    fn mrmr_penalises_copies_and_chaining_keeps_the_informative() {
        let base = blobs(4, 120, 3.0, 11); // class c shifted on axis c (0..2), axis 3 noise
                                           // Columns: x0, copy of x0, x1, x2, noise.
        let mut data = Data {
            d: 5,
            x: Vec::new(),
            y: base.y.clone(),
            group: base.group.clone(),
        };
        for i in 0..base.n() {
            let r = base.row(i);
            data.x.extend([r[0], r[0], r[1], r[2], r[3]]);
        }
        let rank = mrmr(&data, 5);
        let pos = |j: usize| rank.iter().position(|&r| r == j).unwrap();
        // The informative inputs (one of the twins, x1, x2) before the noise; the second
        // twin, fully redundant with the first, after every informative one.
        let (first_twin, second_twin) = if pos(0) < pos(1) { (0, 1) } else { (1, 0) };
        for informative in [first_twin, 2, 3] {
            assert!(pos(informative) < pos(4), "{rank:?}");
            assert!(pos(informative) < pos(second_twin), "{rank:?}");
        }
        let chained = forward_chain(
            Method::Nb,
            &data,
            &[0, 2, 3, 4],
            4,
            0.005,
            5,
            &FitParams::default(),
            &mut |_, _| {},
        )
        .unwrap();
        assert!(
            !chained.inputs.contains(&4) || chained.inputs.len() == 4,
            "{chained:?}"
        );
        assert!(
            chained.inputs.contains(&2) && chained.inputs.contains(&3),
            "{chained:?}"
        );
    }
}
