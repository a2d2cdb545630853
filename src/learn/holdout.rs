//! The number of Gaussians of SEDS by the reproduction error of held-out demonstrations
//! (issue 12: BIC on densely sampled demonstrations chose the largest K tried for 24 of the
//! 26 LASA shapes). The trajectories are split in two folds by the parity of their index;
//! for every K, EM (K Gaussians over (x, ẋ)) and SEDS learn from one fold, and the model is
//! rolled out from the first state of every trajectory of the other, for 5× that
//! trajectory's duration (estimated from its path length and speeds, the data carrying no
//! time) with as many RK4 steps per unit time as it has samples. The reproduction ends
//! where it first comes within 1 % of the trajectory's largest distance to the attractor.
//! Both paths are resampled to [`RESAMPLED_POINTS`] points equally spaced in arc length and
//! the error is the mean distance of corresponding points (data units). K is chosen by
//! the most held-out trajectories reached, then the lowest mean error over both folds.

use anyhow::{ensure, Context, Result};
use serde::Serialize;

use super::gmm::{fit, EmConfig};
use super::seds::{train, SedsConfig, SedsModel};
use crate::progress::Progress;

/// Points of the arc-length resampling of a demonstration and its reproduction.
pub const RESAMPLED_POINTS: usize = 100;

/// The held-out score of one K.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HeldOutPoint {
    pub components: usize,
    /// Held-out trajectories whose reproduction came within 1 % of the attractor scale.
    pub reached: usize,
    pub trajectories: usize,
    /// Mean over the held-out trajectories of the mean distance between the resampled
    /// demonstration and reproduction (data units).
    pub mean_error: f64,
}

/// Which K of `curve` wins: most reached, then lowest mean error, then fewest Gaussians.
pub fn best_of(curve: &[HeldOutPoint]) -> Option<HeldOutPoint> {
    curve.iter().copied().min_by(|a, b| {
        b.reached
            .cmp(&a.reached)
            .then(a.mean_error.total_cmp(&b.mean_error))
            .then(a.components.cmp(&b.components))
    })
}

/// Scores K = 1..=k_max on row-major N×D `states` (attractor at 0), `velocities` and the
/// trajectory index of every row, `groups` (rows of a trajectory in time order). Needs at
/// least two trajectories. A K whose EM or SEDS fails in a fold is left out of the curve.
pub fn held_out_curve(
    states: &[f64],
    velocities: &[f64],
    groups: &[usize],
    d: usize,
    k_max: usize,
    em_config: &EmConfig,
    seds_config: &SedsConfig,
    progress: &Progress,
) -> Result<Vec<HeldOutPoint>> {
    let n_groups = groups.iter().max().map_or(0, |g| g + 1);
    ensure!(
        n_groups >= 2,
        "held-out selection of K needs at least 2 trajectories, got {n_groups}"
    );
    let folds: Vec<(Vec<usize>, Vec<usize>)> = (0..2)
        .map(|fold| {
            let (held, kept): (Vec<usize>, Vec<usize>) =
                (0..groups.len()).partition(|&r| groups[r] % 2 == fold);
            (kept, held)
        })
        .collect();
    let stage = progress.stage("held-out K, K", k_max as u64);
    let mut curve = Vec::with_capacity(k_max);
    'k: for k in 1..=k_max {
        let mut point = HeldOutPoint {
            components: k,
            reached: 0,
            trajectories: 0,
            mean_error: 0.0,
        };
        for (kept, held) in &folds {
            let pick = |v: &[f64], rows: &[usize]| -> Vec<f64> {
                rows.iter()
                    .flat_map(|&r| v[r * d..(r + 1) * d].iter().cloned())
                    .collect()
            };
            let (xs, vs) = (pick(states, kept), pick(velocities, kept));
            let joint: Vec<f64> = xs
                .chunks_exact(d)
                .zip(vs.chunks_exact(d))
                .flat_map(|(x, v)| x.iter().chain(v).cloned())
                .collect();
            let Ok(em) = fit(&joint, 2 * d, k, em_config) else {
                continue 'k;
            };
            let Ok(trained) = train(&xs, &vs, d, &em.gmm, seds_config, &Progress::quiet()) else {
                continue 'k;
            };
            let mut start = 0;
            while start < held.len() {
                let g = groups[held[start]];
                let end = start
                    + held[start..]
                        .iter()
                        .take_while(|&&r| groups[r] == g)
                        .count();
                let rows = &held[start..end];
                let demo = pick(states, rows);
                let speeds: Vec<f64> = rows
                    .iter()
                    .map(|&r| norm(&velocities[r * d..(r + 1) * d]))
                    .collect();
                let (error, reached) = reproduction_error(&trained.model, &demo, &speeds, d)
                    .with_context(|| format!("K = {k}: rolling out trajectory {g}"))?;
                point.trajectories += 1;
                point.reached += usize::from(reached);
                point.mean_error += error;
                start = end;
            }
        }
        point.mean_error /= point.trajectories.max(1) as f64;
        stage.set_message(format_args!(
            "K = {k}: {}/{} reached, error {:.3e}",
            point.reached, point.trajectories, point.mean_error
        ));
        stage.inc(1);
        curve.push(point);
    }
    stage.finish();
    Ok(curve)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// The reproduction of one demonstration (row-major T×D `demo`, attractor at 0; `speeds`
/// its ‖ẋ‖ per row) by `model`: (mean distance of the resampled paths, whether it reached
/// 1 % of the demonstration's largest ‖x‖).
pub fn reproduction_error(
    model: &SedsModel,
    demo: &[f64],
    speeds: &[f64],
    d: usize,
) -> Result<(f64, bool)> {
    let t = demo.len() / d;
    ensure!(
        t >= 2 && speeds.len() == t,
        "a demonstration needs 2 points and a speed each"
    );
    // Duration: each segment's length over the mean of its end speeds (segments at rest
    // take no time).
    let mut duration_s = 0.0;
    for i in 1..t {
        let length = norm(
            &(0..d)
                .map(|j| demo[i * d + j] - demo[(i - 1) * d + j])
                .collect::<Vec<_>>(),
        );
        let speed = 0.5 * (speeds[i] + speeds[i - 1]);
        if speed > 0.0 {
            duration_s += length / speed;
        }
    }
    let scale = demo.chunks_exact(d).map(norm).fold(0.0, f64::max);
    let reach = 0.01 * scale;
    let steps = 5 * (t - 1);
    let dt_s = if duration_s > 0.0 {
        duration_s / (t - 1) as f64
    } else {
        1.0
    };
    let mut path = Vec::with_capacity((steps + 1) * d);
    let mut reached = false;
    // The rollout stops at the first state within reach: `Reached` ends it early.
    #[derive(Debug)]
    struct Reached;
    impl From<super::seds::SedsError> for Reached {
        fn from(_: super::seds::SedsError) -> Self {
            Reached
        }
    }
    let _ = model.rollout_each(&demo[..d], dt_s, steps, |x| {
        path.extend_from_slice(x);
        if norm(x) < reach {
            reached = true;
            return Err(Reached);
        }
        Ok(())
    });
    ensure!(!path.is_empty(), "the model refused the start state");
    let a = resample(demo, d, RESAMPLED_POINTS);
    let b = resample(&path, d, RESAMPLED_POINTS);
    let error = a
        .chunks_exact(d)
        .zip(b.chunks_exact(d))
        .map(|(p, q)| norm(&p.iter().zip(q).map(|(u, v)| u - v).collect::<Vec<_>>()))
        .sum::<f64>()
        / RESAMPLED_POINTS as f64;
    Ok((error, reached))
}

/// `count` points equally spaced in arc length along the polyline `path` (row-major ×D),
/// its ends included; a path of zero length gives its first point `count` times.
pub fn resample(path: &[f64], d: usize, count: usize) -> Vec<f64> {
    let n = path.len() / d;
    let mut cumulative = vec![0.0; n];
    for i in 1..n {
        let step: f64 = (0..d)
            .map(|j| (path[i * d + j] - path[(i - 1) * d + j]).powi(2))
            .sum::<f64>()
            .sqrt();
        cumulative[i] = cumulative[i - 1] + step;
    }
    let total = cumulative[n - 1];
    let mut out = Vec::with_capacity(count * d);
    let mut seg = 0;
    for i in 0..count {
        if total == 0.0 || n == 1 {
            out.extend_from_slice(&path[..d]);
            continue;
        }
        let s = total * i as f64 / (count - 1).max(1) as f64;
        while seg + 2 < n && cumulative[seg + 1] < s {
            seg += 1;
        }
        let length = cumulative[seg + 1] - cumulative[seg];
        let u = if length > 0.0 {
            ((s - cumulative[seg]) / length).clamp(0.0, 1.0)
        } else {
            0.0
        };
        for j in 0..d {
            out.push(path[seg * d + j] + u * (path[(seg + 1) * d + j] - path[seg * d + j]));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_spaces_points_equally_in_arc_length() {
        // An L of legs 3 and 1 (length 4), sampled unevenly: 5 points every 1.0 of length.
        let path = [0.0, 0.0, 0.5, 0.0, 3.0, 0.0, 3.0, 1.0];
        let r = resample(&path, 2, 5);
        let expected = [0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 3.0, 0.0, 3.0, 1.0];
        for (a, b) in r.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn exact_model_reproduces_its_own_trajectory() {
        // ẋ = −x from (4, 3): the straight line to 0, speed ‖x‖. Sampled every 0.05 s for
        // 3 s, the model's own trajectory reaches 1 % of 5 within 5× (ln 100 = 4.6 s < 15 s)
        // and its path is the same segment: resampling both by arc length leaves only the
        // difference of where they end (the demonstration at 5·e⁻³ ≈ 0.25 from 0, the
        // reproduction at < 0.05), at most 0.25 at the last points and proportionally
        // less before: a mean error below 0.25.
        let model = SedsModel {
            dim: 2,
            priors: vec![1.0],
            means: vec![0.0, 0.0],
            covariances: vec![1.0, 0.0, 0.0, 1.0],
            a_matrices: vec![-1.0, 0.0, 0.0, -1.0],
        };
        let mut demo = Vec::new();
        let mut speeds = Vec::new();
        for i in 0..=60 {
            let s = (-0.05 * i as f64).exp();
            demo.extend_from_slice(&[4.0 * s, 3.0 * s]);
            speeds.push(5.0 * s);
        }
        let (error, reached) = reproduction_error(&model, &demo, &speeds, 2).unwrap();
        assert!(reached);
        assert!(error < 0.25, "error {error}");
        // The same demonstration against a model that turns: ẋ = (−x − 2y, 2x − y).
        let turning = SedsModel {
            a_matrices: vec![-1.0, -2.0, 2.0, -1.0],
            ..model
        };
        let (error_turning, _) = reproduction_error(&turning, &demo, &speeds, 2).unwrap();
        assert!(error_turning > 4.0 * error, "{error_turning} vs {error}");
    }

    #[test]
    fn best_prefers_reaching_then_error_then_fewer() {
        let p = |components, reached, mean_error| HeldOutPoint {
            components,
            reached,
            trajectories: 7,
            mean_error,
        };
        let curve = [p(1, 6, 0.5), p(2, 7, 2.0), p(3, 7, 1.0), p(4, 7, 1.0)];
        assert_eq!(best_of(&curve).unwrap().components, 3);
    }
}
