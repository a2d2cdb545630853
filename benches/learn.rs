//! Learning-core speed (SPEC §6): a GMR query with K = 10 in 3-D (2 inputs → 1 output,
//! the control-tick path; goal ≤ 1 µs), EM with K chosen by BIC over 1..=10 on 10,000 3-D
//! points (goal ≤ 0.1 s), and SEDS training of one 2-D behavior from 5 demonstrations of
//! 200 points starting from the BIC-selected EM mixture (goal ≤ 5 s), and an ANN query with
//! 9 tanh hidden neurons on 3 inputs (the control-tick path of the ANN behaviors). Inputs are
//! built outside `b.iter`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use omnipilot::learn::ann::Ann;
use omnipilot::learn::gmm::{sample, select_by_bic, EmConfig, Gmm};
use omnipilot::learn::gmr::Gmr;
use omnipilot::learn::seds::{train, SedsConfig};
use omnipilot::progress::Progress;

/// K components in 3-D with means on a helix and deterministic SPD covariances.
fn mixture(k: usize) -> Gmm {
    let d = 3;
    let mut means = Vec::with_capacity(k * d);
    let mut covs = Vec::with_capacity(k * d * d);
    for c in 0..k {
        let t = c as f64 * 0.9;
        means.extend([3.0 * t.cos(), 3.0 * t.sin(), 0.5 * t]);
        // B Bᵀ + 0.2 I from a deterministic B.
        let b: Vec<f64> = (0..9)
            .map(|i| ((i + 3 * c) as f64 * 1.7).sin() * 0.6)
            .collect();
        for i in 0..d {
            for j in 0..d {
                let s: f64 = (0..d).map(|p| b[i * d + p] * b[j * d + p]).sum();
                covs.push(s + if i == j { 0.2 } else { 0.0 });
            }
        }
    }
    Gmm::new(d, vec![1.0 / k as f64; k], means, covs).expect("SPD by construction")
}

/// Five demonstrations of 200 points (every 0.05 s, RK4 substeps) of a stable nonlinear
/// spiral ẋ = −x + ω(‖x‖) J x, ω = 2 exp(−‖x‖²/8), from a circle of radius 5.
fn demonstrations() -> (Vec<f64>, Vec<f64>) {
    let f = |x: [f64; 2]| {
        let w = 2.0 * (-(x[0] * x[0] + x[1] * x[1]) / 8.0).exp();
        [-x[0] - w * x[1], -x[1] + w * x[0]]
    };
    let (mut xs, mut vs) = (Vec::new(), Vec::new());
    let h = 0.01;
    for demo in 0..5 {
        let a = 0.3 + demo as f64 * 2.0 * std::f64::consts::PI / 5.0;
        let mut x = [5.0 * a.cos(), 5.0 * a.sin()];
        for _ in 0..200 {
            let v = f(x);
            xs.extend(x);
            vs.extend(v);
            for _ in 0..5 {
                let add = |p: [f64; 2], k: [f64; 2], s: f64| [p[0] + s * k[0], p[1] + s * k[1]];
                let k1 = f(x);
                let k2 = f(add(x, k1, h / 2.0));
                let k3 = f(add(x, k2, h / 2.0));
                let k4 = f(add(x, k3, h));
                for d in 0..2 {
                    x[d] += h / 6.0 * (k1[d] + 2.0 * k2[d] + 2.0 * k3[d] + k4[d]);
                }
            }
        }
    }
    (xs, vs)
}

fn gmr_query(c: &mut Criterion) {
    let gmm = mixture(10);
    let mut gmr = Gmr::new(&gmm, &[0, 1], &[2]).expect("valid split");
    let queries: Vec<[f64; 2]> = (0..64)
        .map(|i| {
            let t = i as f64 * 0.37;
            [3.0 * t.cos(), 3.0 * t.sin()]
        })
        .collect();
    let mut out = [0.0];
    let mut i = 0;
    c.bench_function("gmr/query_k10_3d", |b| {
        b.iter(|| {
            i = (i + 1) % queries.len();
            gmr.query(black_box(&queries[i]), &mut out).unwrap();
            black_box(out[0])
        })
    });
}

fn em_bic(c: &mut Criterion) {
    let truth = mixture(4);
    let data = sample(&truth, 10_000, 1);
    let config = EmConfig::default();
    let mut g = c.benchmark_group("em");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(5));
    g.bench_function("bic_k1_to_10_10000x3d", |b| {
        b.iter(|| {
            let sel = select_by_bic(black_box(&data), 3, 10, &config, &Progress::quiet()).unwrap();
            black_box(sel.best.gmm.n_components())
        })
    });
    // The previous default (and `train ds`'s EM): a k-means++ start beside every warm start.
    let with_restart = EmConfig {
        warm_start_restarts: 1,
        ..EmConfig::default()
    };
    g.bench_function("bic_k1_to_10_10000x3d_kmeans_restart", |b| {
        b.iter(|| {
            let sel =
                select_by_bic(black_box(&data), 3, 10, &with_restart, &Progress::quiet()).unwrap();
            black_box(sel.best.gmm.n_components())
        })
    });
    g.finish();
}

fn seds_train(c: &mut Criterion) {
    let (xs, vs) = demonstrations();
    let joint: Vec<f64> = xs
        .chunks_exact(2)
        .zip(vs.chunks_exact(2))
        .flat_map(|(x, v)| x.iter().chain(v).cloned())
        .collect();
    // The EM settings of `train ds`.
    let em = EmConfig {
        warm_start_restarts: 1,
        ..EmConfig::default()
    };
    let init = select_by_bic(&joint, 4, 10, &em, &Progress::quiet())
        .unwrap()
        .best
        .gmm;
    let config = SedsConfig::default();
    let mut g = c.benchmark_group("seds");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(10));
    g.bench_function("train_2d_5x200", |b| {
        b.iter(|| {
            let t = train(black_box(&xs), &vs, 2, &init, &config, &Progress::quiet()).unwrap();
            black_box(t.final_mse)
        })
    });
    g.finish();
}

fn ann_predict(c: &mut Criterion) {
    // 9 hidden × (3 + 1) and 1 × (9 + 1) deterministic weights of order 1.
    let hidden: Vec<f64> = (0..36).map(|i| (i as f64 * 0.77).sin()).collect();
    let output: Vec<f64> = (0..10).map(|i| (i as f64 * 1.3).cos()).collect();
    let ann = Ann::new(
        &hidden,
        &output,
        vec![0.1, -0.2, 0.3],
        vec![1.5, 0.7, 2.0],
        vec![0.05],
        vec![0.2],
    )
    .expect("consistent sizes");
    let queries: Vec<[f64; 3]> = (0..64)
        .map(|i| {
            let t = i as f64 * 0.37;
            [t.cos(), t.sin(), 0.1 * t]
        })
        .collect();
    let mut out = [0.0];
    let mut i = 0;
    c.bench_function("ann/predict_h9_3in", |b| {
        b.iter(|| {
            i = (i + 1) % queries.len();
            ann.predict(black_box(&queries[i]), &mut out).unwrap();
            black_box(out[0])
        })
    });
}

criterion_group!(benches, gmr_query, em_bic, seds_train, ann_predict);
criterion_main!(benches);
