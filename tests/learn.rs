//! `omnipilot train ds` and `omnipilot rollout` end to end through the binary: demonstrations
//! of a known stable linear system ẋ = A x are learned, the rollouts must reach the origin
//! and the learned field must match A x at the demonstration points; damaged model files
//! must be refused at load with their reason. `omnipilot train ann` learns a known smooth
//! function of two inputs, and the written network must reproduce it on fresh points.

use std::path::{Path, PathBuf};
use std::process::Output;

use omnipilot::learn::model::{AnnFile, ModelFile};
use omnipilot::model_file::VersionedModel;

use crate::fixtures::{bin, ok};

/// The true system. A + Aᵀ = [[−1.2, 0.2], [0.2, −1.4]] is negative definite, so it lies in
/// SEDS's model class (one component reproduces it exactly); eigenvalues −0.65 ± 1.09i.
const A: [[f64; 2]; 2] = [[-0.6, 1.2], [-1.0, -0.7]];

fn field(x: [f64; 2]) -> [f64; 2] {
    [
        A[0][0] * x[0] + A[0][1] * x[1],
        A[1][0] * x[0] + A[1][1] * x[1],
    ]
}

/// Five demonstrations from a circle of radius 3, 300 samples every 0.05 s (15 s, so the
/// last states are within 3·e^(−0.65·15) ≈ 2e-4 of the origin), integrated by RK4 with 10
/// substeps; the velocity column is the exact A x at each sample.
/// (state, true velocity) at every demonstration sample.
type Samples = Vec<([f64; 2], [f64; 2])>;

fn write_demos(path: &Path) -> Samples {
    let mut text = String::from("t,demo,x,y,vx,vy\n");
    let mut points = Vec::new();
    let h = 0.005;
    for demo in 0..5 {
        let a = 0.4 + demo as f64 * 2.0 * std::f64::consts::PI / 5.0;
        let mut x = [3.0 * a.cos(), 3.0 * a.sin()];
        for i in 0..300 {
            let v = field(x);
            text.push_str(&format!(
                "{},{demo},{},{},{},{}\n",
                i as f64 * 0.05,
                x[0],
                x[1],
                v[0],
                v[1]
            ));
            points.push((x, v));
            for _ in 0..10 {
                let add = |p: [f64; 2], k: [f64; 2], s: f64| [p[0] + s * k[0], p[1] + s * k[1]];
                let k1 = field(x);
                let k2 = field(add(x, k1, h / 2.0));
                let k3 = field(add(x, k2, h / 2.0));
                let k4 = field(add(x, k3, h));
                for d in 0..2 {
                    x[d] += h / 6.0 * (k1[d] + 2.0 * k2[d] + 2.0 * k3[d] + k4[d]);
                }
            }
        }
    }
    std::fs::write(path, text).unwrap();
    points
}

fn train(dir: &Path) -> (PathBuf, Samples, String) {
    let csv = dir.join("demos.csv");
    let model = dir.join("linear.json");
    let points = write_demos(&csv);
    let stdout = ok(bin()
        .args(["train", "ds", "--csv"])
        .arg(&csv)
        .args([
            "--state",
            "x,y",
            "--velocity",
            "vx,vy",
            "--group",
            "demo",
            "--k-max",
            "4",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&model)
        .output()
        .unwrap());
    (model, points, stdout)
}

fn rollout(model: &Path, start: &str, dt: &str, steps: &str) -> Output {
    bin()
        .args(["rollout", "--model"])
        .arg(model)
        .args(["--start", start, "--dt", dt, "--steps", steps])
        .output()
        .unwrap()
}

#[test]
fn train_ds_then_rollout_recovers_a_stable_linear_system() {
    let _timing = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let (model, points, stdout) = train(dir.path());
    // The report: BIC for every K, the choice, the training error, the plot.
    for k in 1..=4 {
        assert!(
            stdout.lines().any(|l| l.starts_with(&format!("{k} "))),
            "no BIC line for K = {k}:\n{stdout}"
        );
    }
    assert!(stdout.contains("chosen K = "), "{stdout}");
    assert!(stdout.contains("training MSE"), "{stdout}");
    let svg = std::fs::read_to_string(dir.path().join("linear.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("K = "));

    // The file names its columns; the learned field matches A x at the demonstration points.
    let file = ModelFile::load(&model).unwrap();
    assert_eq!(file.state_features, ["x", "y"]);
    assert_eq!(file.velocity_features, ["vx", "vy"]);
    let mut eval = file.to_seds().unwrap().evaluator().unwrap();
    let (mut sse, mut sum, mut sum_sq) = (0.0, [0.0; 2], [0.0; 2]);
    let mut v = [0.0; 2];
    for (x, truth) in &points {
        let shifted = [x[0] - file.attractor[0], x[1] - file.attractor[1]];
        eval.velocity(&shifted, &mut v);
        for d in 0..2 {
            sse += (v[d] - truth[d]).powi(2);
            sum[d] += truth[d];
            sum_sq[d] += truth[d] * truth[d];
        }
    }
    let n = points.len() as f64;
    let var: f64 = (0..2).map(|d| sum_sq[d] / n - (sum[d] / n).powi(2)).sum();
    let nmse = sse / n / var;
    // The system is inside the model class and the data noise-free: only the attractor
    // estimate (≈ 2e-4 off) and the optimiser's tolerance separate the fit from exact.
    // NMSE 1e-4 is ~100× what a good fit reaches and ~1000× below a merely plausible one.
    assert!(nmse < 1e-4, "NMSE {nmse:e}");

    // Rollouts from a grid of starts (inside and 2× outside the demonstrated region) reach
    // the origin: 20 s at rate 0.65 shrinks the state by e^-13 ≈ 2e-6.
    for start in [
        [-6.0, 6.0],
        [6.0, -2.0],
        [0.5, 0.5],
        [0.0, -6.0],
        [-3.0, -3.0],
    ] {
        let arg = format!("{},{}", start[0], start[1]);
        let text = ok(rollout(&model, &arg, "0.05", "400"));
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "x,y");
        assert_eq!(lines.len(), 1 + 401);
        let first: Vec<f64> = lines[1].split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(first, start);
        let last: Vec<f64> = lines[401].split(',').map(|v| v.parse().unwrap()).collect();
        let scale = start[0].hypot(start[1]);
        let r = last[0].hypot(last[1]);
        assert!(r < 1e-3 * scale, "from {start:?} ends at {last:?}");
    }
}

#[test]
fn damaged_model_files_are_refused_with_their_reason() {
    let _timing = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let (model, _, _) = train(dir.path());
    let good = std::fs::read_to_string(&model).unwrap();
    let json: serde_json::Value = serde_json::from_str(&good).unwrap();
    let edited = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut j = json.clone();
        edit(&mut j);
        serde_json::to_string_pretty(&j).unwrap()
    };
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "corrupt",
            // Cut inside the component list: the error names the file and where.
            good[..good.len() / 2].to_string(),
            "corrupt.json: components",
        ),
        (
            "version",
            edited(&|j| j["format_version"] = 99.into()),
            "format_version: 99 is not supported",
        ),
        (
            // NaN is written as null by serde_json; the parser names where it is.
            "nan",
            edited(&|j| j["components"][0]["a"][0][0] = serde_json::Value::Null),
            "components[0].a[0][0]",
        ),
        (
            // A literal too large for f64.
            "overflow",
            edited(&|j| j["components"][0]["a"][0][0] = "BIG".into()).replace("\"BIG\"", "1e999"),
            "components[0].a[0][0]",
        ),
        (
            // x₁ grows: ẋ₁ = 0.1 x₁.
            "unstable",
            edited(&|j| j["components"][0]["a"] = serde_json::json!([[0.1, 0.0], [0.0, -1.0]])),
            "A + Aᵀ is not negative definite",
        ),
    ];
    for (name, text, reason) in cases {
        let path = dir.path().join(format!("{name}.json"));
        std::fs::write(&path, &text).unwrap();
        let out = rollout(&path, "1,1", "0.05", "10");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: accepted");
        assert!(out.stdout.is_empty(), "{name}: wrote output");
        assert!(
            stderr.contains("loading model") && stderr.contains(reason),
            "{name}: stderr lacks {reason:?}:\n{stderr}"
        );
    }
    // The untouched file still loads.
    ok(rollout(&model, "1,1", "0.05", "10"));
}

/// y = sin(x₁) + ½x₂² on [−2, 2]²: 24 trajectories of 30 points, each a seeded random walk
/// (steps ≤ 0.3, reflected at the box) so neighbouring samples are correlated as in a
/// demonstration.
fn write_function_samples(path: &Path) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let mut text = String::from("demo,x1,x2,y\n");
    let reflect = |v: f64| {
        if v > 2.0 {
            4.0 - v
        } else if v < -2.0 {
            -4.0 - v
        } else {
            v
        }
    };
    for demo in 0..24 {
        let (mut a, mut b): (f64, f64) = (rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
        for _ in 0..30 {
            text.push_str(&format!("{demo},{a},{b},{}\n", a.sin() + 0.5 * b * b));
            a = reflect(a + rng.random_range(-0.3..0.3));
            b = reflect(b + rng.random_range(-0.3..0.3));
        }
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn train_ann_learns_a_smooth_function_through_the_binary() {
    let _timing = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("samples.csv");
    let model = dir.path().join("ann.json");
    write_function_samples(&csv);
    let out = bin()
        .args(["train", "ann", "--csv"])
        .arg(&csv)
        .args([
            "--inputs",
            "x1,x2",
            "--outputs",
            "y",
            "--group",
            "demo",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&model)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let stdout = ok(out);
    // One NMSE line per hidden size 1..=9, the choice, progress on stderr.
    for h in 1..=9 {
        assert!(
            stdout.lines().any(|l| l.starts_with(&format!("{h} "))),
            "no line for hidden = {h}:\n{stdout}"
        );
    }
    assert!(stdout.contains("chosen hidden = "), "{stdout}");
    // Not a terminal: plain progress lines, the last when all nine sizes are trained.
    assert!(
        stderr.contains("train ann: LM, hidden sizes 9/9 (100 %)"),
        "{stderr}"
    );
    assert!(
        stdout.contains("train/validation/test rows 420/150/150"),
        "{stdout}"
    );

    // The file names its columns; the network reproduces the function on a fresh grid
    // inside the sampled box (NMSE < 1e-2: a 1-neuron net scores ≈ 0.5, a good one < 1e-3).
    let file = AnnFile::load(&model).unwrap();
    assert_eq!(file.input_features, ["x1", "x2"]);
    assert_eq!(file.output_features, ["y"]);
    let ann = file.to_ann().unwrap();
    assert!(ann.n_hidden() >= 2);
    let (mut sse, mut sum, mut sum_sq, mut n) = (0.0, 0.0, 0.0, 0.0);
    let mut y = [0.0];
    for i in 0..21 {
        for j in 0..21 {
            let x = [-1.8 + 0.18 * i as f64, -1.8 + 0.18 * j as f64];
            let truth = x[0].sin() + 0.5 * x[1] * x[1];
            ann.predict(&x, &mut y).unwrap();
            sse += (y[0] - truth).powi(2);
            sum += truth;
            sum_sq += truth * truth;
            n += 1.0;
        }
    }
    let nmse = sse / n / (sum_sq / n - (sum / n).powi(2));
    assert!(nmse < 1e-2, "grid NMSE {nmse:e}");

    // A fixed size trains only that size; a missing column is refused naming it.
    let fixed = dir.path().join("fixed.json");
    let stdout = ok(bin()
        .args(["train", "ann", "--csv"])
        .arg(&csv)
        .args([
            "--inputs",
            "x1,x2",
            "--outputs",
            "y",
            "--group",
            "demo",
            "--hidden",
            "4",
            "--out",
        ])
        .arg(&fixed)
        .output()
        .unwrap());
    assert!(stdout.contains("chosen hidden = 4"), "{stdout}");
    assert_eq!(AnnFile::load(&fixed).unwrap().hidden_layer.len(), 4);
    let out = bin()
        .args(["train", "ann", "--csv"])
        .arg(&csv)
        .args(["--inputs", "x1,x3", "--outputs", "y", "--out"])
        .arg(dir.path().join("none.json"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no column named \"x3\""), "{stderr}");
}
