//! Limited-memory BFGS (Nocedal & Wright, Numerical Optimization, 2nd ed., Alg. 7.4 two-loop
//! recursion) with a strong-Wolfe line search (Alg. 3.5 bracketing and 3.6 zoom with
//! safeguarded cubic interpolation), for the unconstrained SEDS problem. All buffers are
//! allocated once per `minimize` call; the objective writes its gradient into a caller
//! buffer.

use super::linalg::dot;

/// Stopping and line-search settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsConfig {
    /// Correction pairs kept; 10 is the usual choice (Nocedal & Wright §7.2: 3–20 work).
    pub memory: usize,
    pub max_iterations: usize,
    /// Stop when ‖∇f‖∞ ≤ this.
    pub gradient_tolerance: f64,
    /// Stop when ‖∇f‖∞ ≤ this · ‖∇f(x0)‖∞ (0 disables).
    pub initial_relative_gradient_tolerance: f64,
    /// Stop when (f_prev − f) ≤ this · max(|f_prev|, |f|, floor·|f(x0)|) over one iteration.
    pub relative_function_tolerance: f64,
    /// The floor above, relative to the initial objective. With 0 the test is purely
    /// relative, and an objective that goes to 0 (an exact fit) never meets it: each
    /// iteration still halves f, so the run ends at `max_iterations`.
    pub objective_floor_relative: f64,
    /// Convergence over a window: stop when the last `window_iterations` iterations
    /// together lowered f by ≤ `window_relative_decrease` · |f| (0 iterations disables).
    /// A per-iteration test misses a run that creeps: a decrease of 1e-5·f per iteration
    /// passes a 1e-8 test for ever, yet 20 such iterations gain only 2e-4 of f.
    pub window_iterations: usize,
    pub window_relative_decrease: f64,
    /// Sufficient decrease (Armijo) constant c1 = 1e-4 and curvature constant c2 = 0.9, the
    /// values Nocedal & Wright recommend for quasi-Newton methods.
    pub c1: f64,
    pub c2: f64,
    /// Function evaluations allowed per line search.
    pub max_line_search_evaluations: usize,
}

impl Default for LbfgsConfig {
    fn default() -> Self {
        Self {
            memory: 10,
            max_iterations: 1000,
            gradient_tolerance: 1e-10,
            initial_relative_gradient_tolerance: 0.0,
            relative_function_tolerance: 1e-12,
            objective_floor_relative: 0.0,
            window_iterations: 0,
            window_relative_decrease: 0.0,
            c1: 1e-4,
            c2: 0.9,
            max_line_search_evaluations: 40,
        }
    }
}

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LbfgsStatus {
    GradientTolerance,
    FunctionTolerance,
    /// The window test of [`LbfgsConfig::window_iterations`].
    WindowTolerance,
    MaxIterations,
    /// No step satisfying the Wolfe conditions was found (usually: at the optimum to
    /// rounding). The best point found is returned.
    LineSearchFailed,
}

#[derive(Debug, Clone)]
pub struct LbfgsResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub status: LbfgsStatus,
}

/// Minimises `objective(x, grad) -> f` from `x0`.
pub fn minimize<F>(objective: F, x0: &[f64], config: &LbfgsConfig) -> LbfgsResult
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    minimize_observed(objective, x0, config, &mut |_, _| {})
}

/// [`minimize`], calling `on_iteration(iterations, f)` after every accepted step (for
/// progress; it sees the run, it cannot change it).
pub fn minimize_observed<F>(
    mut objective: F,
    x0: &[f64],
    config: &LbfgsConfig,
    on_iteration: &mut dyn FnMut(usize, f64),
) -> LbfgsResult
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let n = x0.len();
    let m = config.memory.max(1);
    let mut x = x0.to_vec();
    let mut g = vec![0.0; n];
    let mut f = objective(&x, &mut g);
    let mut evaluations = 1;
    let mut s_hist = vec![vec![0.0; n]; m];
    let mut y_hist = vec![vec![0.0; n]; m];
    let mut rho = vec![0.0; m];
    let mut alpha_hist = vec![0.0; m];
    let (mut stored, mut head) = (0usize, 0usize);
    let mut p = vec![0.0; n];
    let mut x_trial = vec![0.0; n];
    let mut g_trial = vec![0.0; n];
    let mut status = LbfgsStatus::MaxIterations;
    let mut iterations = 0;
    if !f.is_finite() {
        return LbfgsResult {
            x,
            f,
            iterations,
            evaluations,
            status: LbfgsStatus::LineSearchFailed,
        };
    }
    let g0 = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let g_stop = config
        .gradient_tolerance
        .max(config.initial_relative_gradient_tolerance * g0);
    let f_floor = config.objective_floor_relative * f.abs();
    // f after each of the last `window_iterations` iterations, a ring buffer indexed by
    // iteration mod window; until the window has filled, the unwritten slots hold f(x0).
    let window = config.window_iterations;
    let mut f_window = vec![f; window];
    while iterations < config.max_iterations {
        if g.iter().fold(0.0f64, |a, v| a.max(v.abs())) <= g_stop {
            status = LbfgsStatus::GradientTolerance;
            break;
        }
        // Two-loop recursion: p = −H∇f.
        p.copy_from_slice(&g);
        for i in 0..stored {
            let j = (head + m - 1 - i) % m;
            alpha_hist[j] = rho[j] * dot(&s_hist[j], &p);
            let a = alpha_hist[j];
            p.iter_mut()
                .zip(&y_hist[j])
                .for_each(|(pv, yv)| *pv -= a * yv);
        }
        let gamma = if stored > 0 {
            let j = (head + m - 1) % m;
            dot(&s_hist[j], &y_hist[j]) / dot(&y_hist[j], &y_hist[j])
        } else {
            // First step of length 1 in x: scale by 1/‖g‖.
            1.0 / dot(&g, &g).sqrt().max(f64::MIN_POSITIVE)
        };
        p.iter_mut().for_each(|v| *v *= gamma);
        for i in (0..stored).rev() {
            let j = (head + m - 1 - i) % m;
            let b = rho[j] * dot(&y_hist[j], &p);
            let a = alpha_hist[j];
            p.iter_mut()
                .zip(&s_hist[j])
                .for_each(|(pv, sv)| *pv += (a - b) * sv);
        }
        p.iter_mut().for_each(|v| *v = -*v);
        let mut slope = dot(&g, &p);
        if !(slope < 0.0) {
            // Not a descent direction (lost curvature information): restart with −∇f.
            stored = 0;
            let scale = 1.0 / dot(&g, &g).sqrt().max(f64::MIN_POSITIVE);
            p.iter_mut().zip(&g).for_each(|(pv, gv)| *pv = -gv * scale);
            slope = dot(&g, &p);
        }
        let search = line_search(
            &mut objective,
            &x,
            f,
            slope,
            &p,
            &mut x_trial,
            &mut g_trial,
            config,
        );
        evaluations += search.evaluations;
        let Some((step, f_new)) = search.accepted else {
            status = LbfgsStatus::LineSearchFailed;
            break;
        };
        iterations += 1;
        // s = x_new − x, y = g_new − g.
        let j = head;
        for i in 0..n {
            s_hist[j][i] = step * p[i];
            y_hist[j][i] = g_trial[i] - g[i];
        }
        let sy = dot(&s_hist[j], &y_hist[j]);
        // Keep the pair only with positive curvature (guaranteed by strong Wolfe up to
        // rounding), so H stays positive definite.
        if sy > 1e-12 * dot(&s_hist[j], &s_hist[j]).sqrt() * dot(&y_hist[j], &y_hist[j]).sqrt() {
            rho[j] = 1.0 / sy;
            head = (head + 1) % m;
            stored = (stored + 1).min(m);
        }
        x.copy_from_slice(&x_trial);
        g.copy_from_slice(&g_trial);
        let decrease = f - f_new;
        let scale = f.abs().max(f_new.abs()).max(f_floor).max(f64::MIN_POSITIVE);
        f = f_new;
        on_iteration(iterations, f);
        if decrease <= config.relative_function_tolerance * scale {
            status = LbfgsStatus::FunctionTolerance;
            break;
        }
        if window > 0 {
            let slot = iterations % window;
            // The slot holds f of `window` iterations ago (iteration 0 is x0).
            let window_decrease = f_window[slot] - f;
            f_window[slot] = f;
            if iterations >= window && window_decrease <= config.window_relative_decrease * f.abs()
            {
                status = LbfgsStatus::WindowTolerance;
                break;
            }
        }
    }
    LbfgsResult {
        x,
        f,
        iterations,
        evaluations,
        status,
    }
}

struct Search {
    accepted: Option<(f64, f64)>,
    evaluations: usize,
}

/// Strong-Wolfe line search along `p` from `x` (value `f0`, slope `d0` < 0). On success
/// `x_trial`/`g_trial` hold the accepted point.
#[allow(clippy::too_many_arguments)]
fn line_search<F>(
    objective: &mut F,
    x: &[f64],
    f0: f64,
    d0: f64,
    p: &[f64],
    x_trial: &mut [f64],
    g_trial: &mut [f64],
    config: &LbfgsConfig,
) -> Search
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let mut evaluations = 0;
    let mut eval = |alpha: f64, xt: &mut [f64], gt: &mut [f64], count: &mut usize| -> (f64, f64) {
        for i in 0..x.len() {
            xt[i] = x[i] + alpha * p[i];
        }
        *count += 1;
        let f = objective(xt, gt);
        let d = dot(gt, p);
        if f.is_finite() && d.is_finite() {
            (f, d)
        } else {
            (f64::INFINITY, f64::NAN)
        }
    };
    let (c1, c2) = (config.c1, config.c2);
    // Bracketing phase.
    let (mut a_prev, mut f_prev, mut d_prev) = (0.0, f0, d0);
    let mut alpha = 1.0;
    let (mut lo, mut hi);
    loop {
        let (fa, da) = eval(alpha, x_trial, g_trial, &mut evaluations);
        if fa > f0 + c1 * alpha * d0 || (a_prev > 0.0 && fa >= f_prev) || !da.is_finite() {
            lo = (a_prev, f_prev, d_prev);
            hi = (alpha, fa, da);
            break;
        }
        if da.abs() <= -c2 * d0 {
            return Search {
                accepted: Some((alpha, fa)),
                evaluations,
            };
        }
        if da >= 0.0 {
            lo = (alpha, fa, da);
            hi = (a_prev, f_prev, d_prev);
            break;
        }
        a_prev = alpha;
        f_prev = fa;
        d_prev = da;
        alpha *= 2.0;
        if evaluations >= config.max_line_search_evaluations {
            return fallback(
                a_prev,
                f_prev,
                f0,
                &mut eval,
                x_trial,
                g_trial,
                &mut evaluations,
            );
        }
    }
    // Zoom phase: lo always satisfies sufficient decrease and has the lowest value so far.
    loop {
        let (a_lo, f_lo, d_lo) = lo;
        let (a_hi, f_hi, d_hi) = hi;
        let (left, right) = if a_lo < a_hi {
            (a_lo, a_hi)
        } else {
            (a_hi, a_lo)
        };
        let width = right - left;
        let mut trial = cubic_minimizer(a_lo, f_lo, d_lo, a_hi, f_hi, d_hi);
        // Safeguard: stay 10% inside the bracket; bisect when interpolation fails.
        if !trial.is_finite() || trial < left + 0.1 * width || trial > right - 0.1 * width {
            trial = 0.5 * (left + right);
        }
        if width <= f64::EPSILON * right.abs().max(1e-300) {
            return fallback(
                a_lo,
                f_lo,
                f0,
                &mut eval,
                x_trial,
                g_trial,
                &mut evaluations,
            );
        }
        let (ft, dt) = eval(trial, x_trial, g_trial, &mut evaluations);
        if ft > f0 + c1 * trial * d0 || ft >= f_lo || !dt.is_finite() {
            hi = (trial, ft, dt);
        } else {
            if dt.abs() <= -c2 * d0 {
                return Search {
                    accepted: Some((trial, ft)),
                    evaluations,
                };
            }
            if dt * (a_hi - a_lo) >= 0.0 {
                hi = lo;
            }
            lo = (trial, ft, dt);
        }
        if evaluations >= config.max_line_search_evaluations {
            let (a_lo, f_lo, _) = lo;
            return fallback(
                a_lo,
                f_lo,
                f0,
                &mut eval,
                x_trial,
                g_trial,
                &mut evaluations,
            );
        }
    }
}

/// Accept the best sufficient-decrease point seen (re-evaluated so the buffers match it),
/// or report failure when there is none.
fn fallback<E>(
    alpha: f64,
    f_alpha: f64,
    f0: f64,
    eval: &mut E,
    x_trial: &mut [f64],
    g_trial: &mut [f64],
    evaluations: &mut usize,
) -> Search
where
    E: FnMut(f64, &mut [f64], &mut [f64], &mut usize) -> (f64, f64),
{
    if alpha > 0.0 && f_alpha < f0 {
        let (f, _) = eval(alpha, x_trial, g_trial, evaluations);
        Search {
            accepted: Some((alpha, f)),
            evaluations: *evaluations,
        }
    } else {
        Search {
            accepted: None,
            evaluations: *evaluations,
        }
    }
}

/// Minimiser of the cubic through (a, fa, da) and (b, fb, db) (Nocedal & Wright Eq. 3.59).
fn cubic_minimizer(a: f64, fa: f64, da: f64, b: f64, fb: f64, db: f64) -> f64 {
    let d1 = da + db - 3.0 * (fa - fb) / (a - b);
    let disc = d1 * d1 - da * db;
    if !(disc >= 0.0) {
        return f64::NAN;
    }
    let d2 = (b - a).signum() * disc.sqrt();
    b - (b - a) * (db + d2 - d1) / (db - da + 2.0 * d2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let n = x.len();
        g.iter_mut().for_each(|v| *v = 0.0);
        let mut f = 0.0;
        for i in 0..n - 1 {
            let a = x[i + 1] - x[i] * x[i];
            let b = 1.0 - x[i];
            f += 100.0 * a * a + b * b;
            g[i] += -400.0 * a * x[i] - 2.0 * b;
            g[i + 1] += 200.0 * a;
        }
        f
    }

    #[test]
    fn rosenbrock_2d_and_10d_reach_the_minimum() {
        for n in [2, 10] {
            let x0: Vec<f64> = (0..n)
                .map(|i| if i % 2 == 0 { -1.2 } else { 1.0 })
                .collect();
            let r = minimize(rosenbrock, &x0, &LbfgsConfig::default());
            for v in &r.x {
                assert!((v - 1.0).abs() < 1e-6, "n={n}: {:?} ({:?})", r.x, r.status);
            }
            assert!(r.f < 1e-12, "n={n}: f = {}", r.f);
            assert!(r.iterations < 200, "n={n}: {} iterations", r.iterations);
        }
    }

    #[test]
    fn objective_floor_stops_an_exact_fit_early() {
        // f = Σ (x_i − 1)⁴ / 4 goes to 0 at x = 1 but L-BFGS only shrinks it geometrically:
        // the purely relative test never triggers before the cap. The floor 1e-8·f(x0) must
        // stop it with f within 1e-6 of f(x0) (one iteration below the floor decreases f by
        // at most the floor times the tolerance ratio, so f ends near the floor or below).
        let quartic = |x: &[f64], g: &mut [f64]| {
            let mut v = 0.0;
            for i in 0..x.len() {
                let r = x[i] - 1.0;
                g[i] = r * r * r;
                v += 0.25 * r * r * r * r;
            }
            v
        };
        let x0 = [3.0, -2.0, 0.5, 4.0];
        let f0 = quartic(&x0, &mut [0.0; 4]);
        let plain = LbfgsConfig {
            max_iterations: 300,
            gradient_tolerance: 0.0,
            ..LbfgsConfig::default()
        };
        let floored = LbfgsConfig {
            objective_floor_relative: 1e-8,
            relative_function_tolerance: 1e-3,
            ..plain.clone()
        };
        let r_plain = minimize(quartic, &x0, &plain);
        let r_floor = minimize(quartic, &x0, &floored);
        assert_eq!(r_floor.status, LbfgsStatus::FunctionTolerance);
        assert!(
            r_floor.iterations < r_plain.iterations,
            "{r_floor:?} vs {r_plain:?}"
        );
        assert!(r_floor.f < 1e-6 * f0, "f {} vs f0 {f0}", r_floor.f);
    }

    #[test]
    fn window_test_stops_on_convergence_before_the_cap() {
        // f = 1 + Σ (x_i − 1)⁴ / 4: minimum f* = 1 at x = 1, approached only geometrically
        // (the Hessian vanishes there), so with the gradient and per-iteration tests off the
        // run goes on to the cap or to a failed line search at rounding. The window test
        // (10 iterations, 1e-9 of f) must end it first, with f − f* small: while f − f*
        // shrinks by a factor ρ per iteration the window's decrease is (f − f*)(ρ⁻¹⁰ − 1),
        // so stopping bounds f − f* by 1e-9·f / (ρ⁻¹⁰ − 1); ρ ≤ 0.9 gives < 2e-9, and the
        // assertion allows 1e-8.
        let quartic = |x: &[f64], g: &mut [f64]| {
            let mut v = 1.0;
            for i in 0..x.len() {
                let r = x[i] - 1.0;
                g[i] = r * r * r;
                v += 0.25 * r * r * r * r;
            }
            v
        };
        let x0 = [3.0, -2.0, 0.5, 4.0];
        let plain = LbfgsConfig {
            max_iterations: 2000,
            gradient_tolerance: 0.0,
            relative_function_tolerance: 0.0,
            ..LbfgsConfig::default()
        };
        let windowed = LbfgsConfig {
            window_iterations: 10,
            window_relative_decrease: 1e-9,
            ..plain.clone()
        };
        let r_plain = minimize(quartic, &x0, &plain);
        let r_window = minimize(quartic, &x0, &windowed);
        assert_eq!(
            r_window.status,
            LbfgsStatus::WindowTolerance,
            "{r_window:?}"
        );
        assert!(r_window.iterations >= 10 && r_window.iterations < plain.max_iterations);
        assert!(
            r_window.iterations < r_plain.iterations,
            "{r_window:?} vs {r_plain:?}"
        );
        assert!(r_window.f - 1.0 < 1e-8, "f − f* = {}", r_window.f - 1.0);
    }

    #[test]
    fn quadratic_converges_to_closed_form() {
        // f = ½ xᵀ D x − bᵀx with D = diag(1, 10, 100): minimum at x_i = b_i / D_ii.
        let d = [1.0, 10.0, 100.0];
        let b = [1.0, -2.0, 3.0];
        let f = |x: &[f64], g: &mut [f64]| {
            let mut v = 0.0;
            for i in 0..3 {
                g[i] = d[i] * x[i] - b[i];
                v += 0.5 * d[i] * x[i] * x[i] - b[i] * x[i];
            }
            v
        };
        let r = minimize(f, &[0.0; 3], &LbfgsConfig::default());
        for i in 0..3 {
            assert!((r.x[i] - b[i] / d[i]).abs() < 1e-9);
        }
    }
}
