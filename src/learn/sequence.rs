//! Trajectory matching for context classification (thesis §5.2): dynamic time warping and
//! the longest common subsequence of two multivariate series (the perceptual trace of
//! 1/rc, θc, β and the path curvature κ, at most 20 elements); the nearest labelled
//! context of a query trace is `learn::context`.
//!
//! - DTW (Sakoe & Chiba 1978, Berndt & Clifford 1994): D(i, j) = d(a_i, b_j) +
//!   min(D(i−1, j), D(i, j−1), D(i−1, j−1)), d Euclidean, D(0, 0) = 0, borders ∞; the
//!   distance is D(n, m). Two rows of m + 1 values, kept by the caller ([`Dtw`]), so a
//!   match allocates nothing (NOTES.md: `dtw_rs` allocates the full matrix). The open-end
//!   variant min_j D(n, j) matches a query against the best prefix of a reference (an
//!   unfinished context against a whole one); one pass yields it for every query prefix.
//! - LCSS (Vlachos, Kollios & Gunopulos 2002): two elements match when every coordinate
//!   differs by at most ε_k and their indices by at most δ; L(i, j) = L(i−1, j−1) + 1 on a
//!   match, else max(L(i−1, j), L(i, j−1)). The similarity is L(n, m) / min(n, m) ∈ [0, 1],
//!   so a trace that is a part of a longer reference matches it fully (the thesis: LCSS
//!   "does not require a complete match"), and outliers stay unmatched. L(i, m) for every
//!   query prefix i comes from the same single pass.
//!
//! Series are row-major: `len × dim` values.

/// DTW with reusable rows.
#[derive(Debug, Clone, Default)]
pub struct Dtw {
    prev: Vec<f64>,
    cur: Vec<f64>,
}

impl Dtw {
    /// Rows reserved for references of up to `m` elements (no allocation when matching
    /// against them).
    pub fn with_capacity(m: usize) -> Self {
        Self {
            prev: Vec::with_capacity(m + 1),
            cur: Vec::with_capacity(m + 1),
        }
    }

    /// DTW distance of `a` and `b` (`dim` values per element); ∞ if either is empty.
    pub fn distance(&mut self, a: &[f64], b: &[f64], dim: usize) -> f64 {
        let m = b.len() / dim;
        if a.len() / dim == 0 || m == 0 {
            return f64::INFINITY;
        }
        let mut last = f64::INFINITY;
        self.rows(a, b, dim, |row| {
            last = row[m];
            true
        });
        last
    }

    /// Open-end DTW of every prefix of `a` against `b`: `out[i − 1]` = min_j D(i, j), the
    /// distance of `a`'s first i elements to the best-matching prefix of `b` (the query of
    /// an unfinished context against a whole reference). One pass gives all n values,
    /// since row i of the recursion only needs row i − 1. Empty `b`: every value ∞.
    pub fn open_end_prefixes(&mut self, a: &[f64], b: &[f64], dim: usize, out: &mut Vec<f64>) {
        out.clear();
        if b.len() / dim == 0 {
            out.resize(a.len() / dim, f64::INFINITY);
            return;
        }
        self.rows(a, b, dim, |row| {
            out.push(row[1..].iter().copied().fold(f64::INFINITY, f64::min));
            true
        });
    }

    /// Open-end DTW of the whole of `a` against `b`: min_j D(n, j), the last value of
    /// [`Self::open_end_prefixes`]. Abandoned early (returning ∞) once every value of a row
    /// exceeds `abandon_above`: the costs are non-negative, so no later row can come back
    /// under it. ∞ if either series is empty. Allocates nothing once the rows have grown to
    /// `b`'s length.
    pub fn open_end_distance(
        &mut self,
        a: &[f64],
        b: &[f64],
        dim: usize,
        abandon_above: f64,
    ) -> f64 {
        if a.len() / dim == 0 || b.len() / dim == 0 {
            return f64::INFINITY;
        }
        let mut last = f64::INFINITY;
        self.rows(a, b, dim, |row| {
            last = row[1..].iter().copied().fold(f64::INFINITY, f64::min);
            if last > abandon_above {
                last = f64::INFINITY;
                return false;
            }
            true
        });
        last
    }

    /// Runs the recursion row by row (`b` not empty), giving `row_done` row i = D(i, 0..=m)
    /// after each row i of `a`; it stops when `row_done` returns false.
    fn rows(&mut self, a: &[f64], b: &[f64], dim: usize, mut row_done: impl FnMut(&[f64]) -> bool) {
        let (n, m) = (a.len() / dim, b.len() / dim);
        self.prev.clear();
        self.prev.resize(m + 1, f64::INFINITY);
        self.cur.clear();
        self.cur.resize(m + 1, f64::INFINITY);
        self.prev[0] = 0.0;
        for i in 1..=n {
            self.cur[0] = f64::INFINITY;
            let ai = &a[(i - 1) * dim..i * dim];
            for j in 1..=m {
                let bj = &b[(j - 1) * dim..j * dim];
                let d = ai
                    .iter()
                    .zip(bj)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    .sqrt();
                let best = self.prev[j].min(self.cur[j - 1]).min(self.prev[j - 1]);
                self.cur[j] = d + best;
            }
            if !row_done(&self.cur) {
                return;
            }
            std::mem::swap(&mut self.prev, &mut self.cur);
        }
    }
}

/// LCSS with reusable rows.
#[derive(Debug, Clone, Default)]
pub struct Lcss {
    prev: Vec<usize>,
    cur: Vec<usize>,
}

impl Lcss {
    /// LCSS length of `a` and `b`: elements match within `epsilon` (one per coordinate)
    /// and `delta` indices.
    pub fn length(&mut self, a: &[f64], b: &[f64], epsilon: &[f64], delta: usize) -> usize {
        let mut last = 0;
        self.rows(a, b, epsilon, delta, |l| last = l);
        last
    }

    /// LCSS length of every prefix of `a` against the whole of `b`: `out[i − 1]` = L(i, m)
    /// (one pass: row i of the recursion only needs row i − 1).
    pub fn prefix_lengths(
        &mut self,
        a: &[f64],
        b: &[f64],
        epsilon: &[f64],
        delta: usize,
        out: &mut Vec<usize>,
    ) {
        out.clear();
        self.rows(a, b, epsilon, delta, |l| out.push(l));
    }

    /// Runs the recursion row by row, giving `row_done` L(i, m) after each row i (nothing
    /// for an empty `a`; L(0, m) = 0).
    fn rows(
        &mut self,
        a: &[f64],
        b: &[f64],
        epsilon: &[f64],
        delta: usize,
        mut row_done: impl FnMut(usize),
    ) {
        let dim = epsilon.len();
        let (n, m) = (a.len() / dim, b.len() / dim);
        self.prev.clear();
        self.prev.resize(m + 1, 0);
        self.cur.clear();
        self.cur.resize(m + 1, 0);
        for i in 1..=n {
            let ai = &a[(i - 1) * dim..i * dim];
            self.cur[0] = 0;
            for j in 1..=m {
                let bj = &b[(j - 1) * dim..j * dim];
                let close = i.abs_diff(j) <= delta
                    && ai
                        .iter()
                        .zip(bj)
                        .zip(epsilon)
                        .all(|((x, y), e)| (x - y).abs() <= *e);
                self.cur[j] = if close {
                    self.prev[j - 1] + 1
                } else {
                    self.prev[j].max(self.cur[j - 1])
                };
            }
            row_done(self.cur[m]);
            std::mem::swap(&mut self.prev, &mut self.cur);
        }
    }

    /// LCSS length / min(n, m) (0 for an empty series).
    pub fn similarity(&mut self, a: &[f64], b: &[f64], epsilon: &[f64], delta: usize) -> f64 {
        let dim = epsilon.len();
        let shorter = (a.len() / dim).min(b.len() / dim);
        if shorter == 0 {
            return 0.0;
        }
        self.length(a, b, epsilon, delta) as f64 / shorter as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook recursions over the full matrix, memoised (an independent computation).
    fn dtw_full(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
        let (n, m) = (a.len(), b.len());
        let mut d = vec![vec![f64::INFINITY; m + 1]; n + 1];
        d[0][0] = 0.0;
        for i in 1..=n {
            for j in 1..=m {
                let c = ((a[i - 1][0] - b[j - 1][0]).powi(2) + (a[i - 1][1] - b[j - 1][1]).powi(2))
                    .sqrt();
                d[i][j] = c + d[i - 1][j].min(d[i][j - 1]).min(d[i - 1][j - 1]);
            }
        }
        d[n][m]
    }

    fn lcss_rec(
        a: &[[f64; 2]],
        b: &[[f64; 2]],
        i: usize,
        j: usize,
        eps: [f64; 2],
        delta: usize,
        memo: &mut Vec<Vec<Option<usize>>>,
    ) -> usize {
        if i == 0 || j == 0 {
            return 0;
        }
        if let Some(v) = memo[i][j] {
            return v;
        }
        let close = i.abs_diff(j) <= delta
            && (a[i - 1][0] - b[j - 1][0]).abs() <= eps[0]
            && (a[i - 1][1] - b[j - 1][1]).abs() <= eps[1];
        let v = if close {
            1 + lcss_rec(a, b, i - 1, j - 1, eps, delta, memo)
        } else {
            lcss_rec(a, b, i - 1, j, eps, delta, memo).max(lcss_rec(
                a,
                b,
                i,
                j - 1,
                eps,
                delta,
                memo,
            ))
        };
        memo[i][j] = Some(v);
        v
    }

    fn series(len: usize, phase: f64) -> Vec<[f64; 2]> {
        (0..len)
            .map(|k| [(k as f64 * 0.4 + phase).sin(), 0.1 * k as f64 - phase])
            .collect()
    }

    /// The (length of a, length of b, phase of b) the DTW tests compare on.
    const CASES: [(usize, usize, f64); 4] =
        [(20, 20, 0.3), (12, 20, 0.7), (20, 5, 1.1), (1, 7, 0.0)];

    /// A series' elements one after the other, as the matchers read them.
    fn flat(a: &[[f64; 2]]) -> Vec<f64> {
        a.iter().flatten().copied().collect()
    }

    /// DTW equals the full-matrix recursion within 1e-9 on fixed series of different
    /// lengths, is 0 for a series with itself, symmetric, and 0 for a time-stretched copy
    /// (each element repeated).
    #[test]
    fn dtw_equals_the_full_matrix_recursion() {
        let mut dtw = Dtw::default();
        for (la, lb, ph) in CASES {
            let (a, b) = (series(la, 0.0), series(lb, ph));
            let fa = flat(&a);
            let fb = flat(&b);
            let got = dtw.distance(&fa, &fb, 2);
            assert!((got - dtw_full(&a, &b)).abs() < 1e-9, "{la}×{lb}: {got}");
            assert!((got - dtw.distance(&fb, &fa, 2)).abs() < 1e-9);
            assert!(dtw.distance(&fa, &fa, 2).abs() < 1e-12);
        }
        let a = series(10, 0.2);
        let stretched: Vec<f64> = a.iter().flat_map(|p| [p[0], p[1], p[0], p[1]]).collect();
        let fa = flat(&a);
        assert!(dtw.distance(&fa, &stretched, 2).abs() < 1e-12);
    }

    /// Open-end DTW of every prefix equals the minimum over the last row of the full
    /// matrix of that prefix within 1e-9, and a prefix of a series has distance 0 to it.
    #[test]
    fn open_end_dtw_equals_the_full_matrix_row_minimum() {
        let mut dtw = Dtw::default();
        let mut out = Vec::new();
        for (la, lb, ph) in CASES {
            let (a, b) = (series(la, 0.0), series(lb, ph));
            let fa = flat(&a);
            let fb = flat(&b);
            dtw.open_end_prefixes(&fa, &fb, 2, &mut out);
            assert_eq!(out.len(), la);
            for i in 1..=la {
                let want = (1..=lb)
                    .map(|j| dtw_full(&a[..i], &b[..j]))
                    .fold(f64::INFINITY, f64::min);
                assert!((out[i - 1] - want).abs() < 1e-9, "{la}×{lb} prefix {i}");
            }
        }
        let a = series(20, 0.2);
        let fa = flat(&a);
        dtw.open_end_prefixes(&fa[..2 * 7], &fa, 2, &mut out);
        assert!(out.iter().all(|d| d.abs() < 1e-12), "{out:?}");
        dtw.open_end_prefixes(&fa, &[], 2, &mut out);
        assert!(out.len() == 20 && out.iter().all(|d| d.is_infinite()));
    }

    /// The whole query's open-end distance equals the full matrix's last-row minimum
    /// (1e-9); abandoned only when that distance exceeds the bound, never below it.
    #[test]
    fn open_end_distance_equals_the_full_matrix_and_abandons_only_above_the_bound() {
        let mut dtw = Dtw::default();
        for (la, lb, ph) in CASES {
            let (a, b) = (series(la, 0.0), series(lb, ph));
            let fa = flat(&a);
            let fb = flat(&b);
            let want = (1..=lb)
                .map(|j| dtw_full(&a, &b[..j]))
                .fold(f64::INFINITY, f64::min);
            let d = dtw.open_end_distance(&fa, &fb, 2, f64::INFINITY);
            assert!((d - want).abs() < 1e-9, "{la}×{lb}: {d} against {want}");
            assert!((dtw.open_end_distance(&fa, &fb, 2, want + 1e-9) - want).abs() < 1e-9);
            assert!(dtw.open_end_distance(&fa, &fb, 2, 0.5 * want).is_infinite() || want == 0.0);
        }
        assert!(dtw
            .open_end_distance(&[], &[1.0, 2.0], 2, 1.0)
            .is_infinite());
    }

    /// LCSS equals the memoised recursion on fixed series for several ε and δ, and a
    /// sub-trace of a reference has similarity 1.
    #[test]
    fn lcss_equals_the_recursion_and_matches_subtraces() {
        let mut lcss = Lcss::default();
        for (la, lb, ph, eps, delta) in [
            (20, 20, 0.1, [0.2, 0.2], 3),
            (15, 20, 0.4, [0.3, 0.5], 20),
            (20, 8, 0.0, [0.05, 0.05], 2),
            (9, 9, 2.0, [0.1, 0.1], 0),
        ] {
            let (a, b) = (series(la, 0.0), series(lb, ph));
            let fa = flat(&a);
            let fb = flat(&b);
            let mut memo = vec![vec![None; lb + 1]; la + 1];
            let want = lcss_rec(&a, &b, la, lb, eps, delta, &mut memo);
            assert_eq!(lcss.length(&fa, &fb, &eps, delta), want, "{la}×{lb}");
            let s = lcss.similarity(&fa, &fb, &eps, delta);
            assert!((s - want as f64 / la.min(lb) as f64).abs() < 1e-9);
        }
        let a = series(20, 0.0);
        let fa = flat(&a);
        // Every prefix length in one pass equals the recursion on that prefix.
        let b = series(14, 0.5);
        let fb = flat(&b);
        let mut lengths = Vec::new();
        lcss.prefix_lengths(&fa, &fb, &[0.3, 0.4], 4, &mut lengths);
        assert_eq!(lengths.len(), 20);
        for i in 1..=20 {
            let mut memo = vec![vec![None; 15]; i + 1];
            let want = lcss_rec(&a[..i], &b, i, 14, [0.3, 0.4], 4, &mut memo);
            assert_eq!(lengths[i - 1], want, "prefix {i}");
        }
        let part = &fa[2 * 5..2 * 15];
        assert!((lcss.similarity(part, &fa, &[1e-9, 1e-9], 20) - 1.0).abs() < 1e-12);
    }
}
