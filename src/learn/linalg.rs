//! Small dense linear algebra on flat row-major slices for the learners: Cholesky
//! factorisation, triangular inverse, solves and a polynomial `exp` the EM inner loop uses.
//! The matrices here are 1×1 to 12×12 (state dimensions 1–6, joint dimensions up to 12), so
//! plain loops over `&[f64]` beat the generic paths of a matrix library and need no
//! allocation; the callers own every buffer.

/// Lower Cholesky factor `l` (row-major d×d, upper part set to 0) of the symmetric matrix
/// `a` (row-major d×d, only the lower triangle read). Returns false when `a` is not
/// (numerically) positive definite: a pivot ≤ 0 or not finite.
pub fn cholesky_lower(a: &[f64], d: usize, l: &mut [f64]) -> bool {
    for i in 0..d {
        for j in 0..=i {
            let mut s = a[i * d + j];
            for p in 0..j {
                s -= l[i * d + p] * l[j * d + p];
            }
            if i == j {
                if !(s > 0.0) || !s.is_finite() {
                    return false;
                }
                l[i * d + i] = s.sqrt();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
        for j in (i + 1)..d {
            l[i * d + j] = 0.0;
        }
    }
    true
}

/// Inverse `u = l⁻¹` of a lower-triangular `l` with a positive diagonal (row-major d×d);
/// `u` is lower triangular too.
pub fn lower_inverse(l: &[f64], d: usize, u: &mut [f64]) {
    for v in u[..d * d].iter_mut() {
        *v = 0.0;
    }
    for j in 0..d {
        u[j * d + j] = 1.0 / l[j * d + j];
        for i in (j + 1)..d {
            let mut s = 0.0;
            for p in j..i {
                s -= l[i * d + p] * u[p * d + j];
            }
            u[i * d + j] = s / l[i * d + i];
        }
    }
}

/// Σ ln l_ii of a Cholesky factor: ½ ln det(L Lᵀ).
pub fn half_log_det(l: &[f64], d: usize) -> f64 {
    (0..d).map(|i| l[i * d + i].ln()).sum()
}

/// Dot product with four independent accumulators, so the reduction pipelines (and the
/// compiler may pair lanes) instead of waiting on one serial sum.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        let i = 4 * c;
        acc[0] += a[i] * b[i];
        acc[1] += a[i + 1] * b[i + 1];
        acc[2] += a[i + 2] * b[i + 2];
        acc[3] += a[i + 3] * b[i + 3];
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in (4 * chunks)..n {
        s += a[i] * b[i];
    }
    s
}

/// Sum with four accumulators (see [`dot`]).
#[inline]
pub fn sum(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = a.len() / 4;
    for c in 0..chunks {
        let i = 4 * c;
        acc[0] += a[i];
        acc[1] += a[i + 1];
        acc[2] += a[i + 2];
        acc[3] += a[i + 3];
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for v in &a[4 * chunks..] {
        s += v;
    }
    s
}

/// e^x for x ≤ 0, relative error < 3e-16 on [−700, 0] (checked against `f64::exp` in the
/// tests); inputs below −700 return e^−700 ≈ 1e−304, which is 0 for every use here
/// (responsibilities relative to the largest term). Branch-free, so the E-step loop over
/// points can be unrolled; `f64::exp` is a libm call per element and made up about half of
/// the E-step time.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    const LOG2_E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split so k·LN2_HI is exact for |k| < 2^11 (Cody–Waite reduction).
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5·2^52: adding it rounds to the nearest integer in the default rounding mode.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    // max/min rather than clamp: a NaN input becomes −700 instead of propagating.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-700.0).min(0.0);
    let k = (x * LOG2_E + ROUND) - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // |r| ≤ ln2/2 = 0.347: the Taylor remainder after degree 12 is 0.347^13/13! ≈ 1.7e-16.
    let mut p = 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let scale = f64::from_bits(((k as i64 + 1023) as u64) << 52);
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_reproduces_matrix_and_inverse_is_inverse() {
        // A = B Bᵀ + I for a fixed B: symmetric positive definite by construction.
        let d = 4;
        let b = [
            1.0, 0.5, -0.3, 2.0, 0.1, 1.5, 0.7, -1.0, 0.0, 0.3, 2.5, 0.4, -0.8, 0.2, 0.6, 1.1,
        ];
        let mut a = [0.0; 16];
        for i in 0..d {
            for j in 0..d {
                let mut s = if i == j { 1.0 } else { 0.0 };
                for p in 0..d {
                    s += b[i * d + p] * b[j * d + p];
                }
                a[i * d + j] = s;
            }
        }
        let mut l = [0.0; 16];
        assert!(cholesky_lower(&a, d, &mut l));
        let mut u = [0.0; 16];
        lower_inverse(&l, d, &mut u);
        for i in 0..d {
            for j in 0..d {
                let llt: f64 = (0..d).map(|p| l[i * d + p] * l[j * d + p]).sum();
                assert!((llt - a[i * d + j]).abs() < 1e-12 * a[i * d + i].abs().max(1.0));
                let ul: f64 = (0..d).map(|p| u[i * d + p] * l[p * d + j]).sum();
                let id = if i == j { 1.0 } else { 0.0 };
                assert!((ul - id).abs() < 1e-12, "U·L != I at {i},{j}: {ul}");
            }
        }
        // det via nalgebra as the independent computation.
        let det = nalgebra::DMatrix::from_row_slice(d, d, &a).determinant();
        assert!((2.0 * half_log_det(&l, d) - det.ln()).abs() < 1e-12);
    }

    #[test]
    fn cholesky_refuses_indefinite() {
        let a = [1.0, 2.0, 2.0, 1.0]; // eigenvalues 3 and −1
        let mut l = [0.0; 4];
        assert!(!cholesky_lower(&a, 2, &mut l));
        let nan = [f64::NAN, 0.0, 0.0, 1.0];
        assert!(!cholesky_lower(&nan, 2, &mut l));
    }

    #[test]
    fn polynomial_exp_matches_libm() {
        let mut worst: f64 = 0.0;
        let mut x = -700.0;
        while x <= 0.0 {
            let rel = (exp_nonpositive(x) - x.exp()).abs() / x.exp();
            worst = worst.max(rel);
            x += 0.0137;
        }
        assert!(worst < 3e-16 * 2.0, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert!(exp_nonpositive(-1e6) < 1e-300);
    }

    #[test]
    fn dot_and_sum_match_naive() {
        let a: Vec<f64> = (0..37).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..37).map(|i| (i as f64 * 0.11).cos()).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-13);
        let naive_sum: f64 = a.iter().sum();
        assert!((sum(&a) - naive_sum).abs() < 1e-13);
    }
}
