//! Scenario classification end to end (issue 11): `record --task scenario` labels every row
//! with the world's scenario at the pose; `train scenario` learns a classifier from it; a
//! behavior set with `[scenario]` classifies every perceived frame in the tick, in
//! `perceive --json` and in `eval --task scenario`, whose counts are checked against the
//! episode traces (the world's labels written beside each perceived frame).

use std::path::{Path, PathBuf};
use std::process::Command;

use omnipilot::learn::csv::{read_csv_text, CsvReader};
use omnipilot::scenario::Scenario;
use omnipilot::sim::world::World;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The rows a classifier file's stored CV confusion counts.
fn cv_rows(model: &serde_json::Value) -> usize {
    let counts = &model["report"]["cv_confusion"]["counts"];
    (0..3)
        .flat_map(|t| (0..3).map(move |p| (t, p)))
        .map(|(t, p)| counts[t][p].as_u64().unwrap() as usize)
        .sum()
}

/// `omnipilot record --task scenario` in `world` into `csv`.
fn record_scenario(
    world: &Path,
    episodes: &str,
    seed: &str,
    duration_s: &str,
    csv: &Path,
    dir: &Path,
) {
    omnipilot(
        &[
            "record",
            "--task",
            "scenario",
            "--world",
            world.to_str().unwrap(),
            "--episodes",
            episodes,
            "--seed",
            seed,
            "--duration",
            duration_s,
            "--out",
            csv.to_str().unwrap(),
        ],
        dir,
    );
}

fn omnipilot(args: &[&str], dir: &Path) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .arg("--quiet")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "omnipilot {args:?} failed ({}): {}",
        dir.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// (x, y, label) of every row of a record CSV.
fn labelled_rows(csv: &Path) -> Vec<(f64, f64, String)> {
    let text = read_csv_text(csv).unwrap();
    let mut r = CsvReader::new(&text, "csv").unwrap();
    let (x, y, s) = (
        r.column("x_m").unwrap(),
        r.column("y_m").unwrap(),
        r.column("scenario").unwrap(),
    );
    let mut out = Vec::new();
    while r.next_row().unwrap() {
        out.push((
            r.finite(x).unwrap(),
            r.finite(y).unwrap(),
            r.text(s).to_string(),
        ));
    }
    out
}

/// Records 6 short episodes (two per scenario), trains naive Bayes on 8 inputs chosen by
/// mRMR, and runs the classifier through perceive and eval:
/// - every CSV row's label is the world's label at its pose (recomputed here), every class
///   has rows, the masks file has one 400-value row per CSV row;
/// - the model's stored CV confusion counts every labelled row once (stride 1);
/// - `perceive --config --json` gives a label and probabilities summing to 1 with the
///   label the most probable class;
/// - `eval --task scenario --trace`: the summary's frames per class equal the labelled rows
///   of the traces, the confusion matrix sums to them and the error rate is its off-diagonal
///   fraction.
#[test]
fn record_train_perceive_and_eval_a_scenario_classifier() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let csv = d.join("s.csv");
    let world_path = root().join("worlds/scenario_train.toml");
    record_scenario(&world_path, "6", "3", "5", &csv, d);
    let world = World::load(&world_path).unwrap();
    let rows = labelled_rows(&csv);
    assert!(rows.len() > 200, "{} rows", rows.len());
    let mut per_class = [0usize; 3];
    for (x, y, label) in &rows {
        let want = world
            .scenario_at(omnipilot::geom::Vec2::new(*x, *y))
            .map_or(String::new(), |s| s.name().to_string());
        assert_eq!(label, &want, "row at ({x}, {y})");
        if let Some(s) = Scenario::from_name(label) {
            per_class[s as usize] += 1;
        }
    }
    assert!(per_class.iter().all(|&c| c > 0), "{per_class:?}");
    let masks = std::fs::read_to_string(d.join("s.masks.csv")).unwrap();
    let mask_lines: Vec<&str> = masks.lines().collect();
    assert_eq!(mask_lines.len(), rows.len() + 1);
    assert_eq!(mask_lines[1].split(',').count(), 2 + 400);

    let model = d.join("nb.json");
    omnipilot(
        &[
            "train",
            "scenario",
            "--csv",
            csv.to_str().unwrap(),
            "--classifier",
            "nb",
            "--select",
            "mrmr",
            "--max-inputs",
            "8",
            "--folds",
            "3",
            "--stride",
            "1",
            "--out",
            model.to_str().unwrap(),
        ],
        d,
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(cv_rows(&m), per_class.iter().sum::<usize>());
    assert_eq!(m["inputs"]["names"].as_array().unwrap().len(), 8);
    for report in ["nb_confusion.svg", "nb_pca_scatter.svg"] {
        assert!(d.join(report).exists(), "{report} missing");
    }
    // Two recordings (here the same one twice) train as one set whose trajectories stay
    // apart: twice the rows and twice the trajectories, the CV counting every row once.
    let train_nb = |csvs: &[&Path], out: &Path| -> serde_json::Value {
        let mut args = vec!["train", "scenario", "--csv"];
        args.extend(csvs.iter().map(|c| c.to_str().unwrap()));
        args.extend([
            "--classifier",
            "nb",
            "--folds",
            "3",
            "--stride",
            "1",
            "--out",
        ]);
        args.push(out.to_str().unwrap());
        serde_json::from_slice(&omnipilot(&args, d).stdout).unwrap()
    };
    let once = train_nb(&[&csv], &d.join("nb1.json"));
    let twice = train_nb(&[&csv, &csv], &d.join("nb2.json"));
    let rows = per_class.iter().sum::<usize>();
    assert_eq!(once["rows"].as_u64().unwrap() as usize, rows, "{once}");
    assert_eq!(
        twice["rows"].as_u64().unwrap() as usize,
        2 * rows,
        "{twice}"
    );
    assert_eq!(
        twice["trajectories"].as_u64().unwrap(),
        2 * once["trajectories"].as_u64().unwrap()
    );
    let m2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("nb2.json")).unwrap()).unwrap();
    assert_eq!(cv_rows(&m2), 2 * rows);

    let config = d.join("scen.toml");
    let wander = std::fs::read_to_string(root().join("models/wander.toml")).unwrap();
    std::fs::write(
        &config,
        format!("{wander}\n[scenario]\nmodel = \"nb.json\"\nhysteresis_frames = 2\n"),
    )
    .unwrap();
    let out = omnipilot(
        &[
            "perceive",
            "--world",
            world_path.to_str().unwrap(),
            "--pose",
            "5,0,0",
            "--json",
            "--config",
            config.to_str().unwrap(),
            "--out",
            d.join("o.png").to_str().unwrap(),
        ],
        d,
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = v["scenario"]["p"].as_object().unwrap();
    let sum: f64 = p.values().map(|x| x.as_f64().unwrap()).sum();
    assert!((sum - 1.0).abs() < 1e-9, "{p:?}");
    let best = p
        .iter()
        .max_by(|a, b| a.1.as_f64().unwrap().total_cmp(&b.1.as_f64().unwrap()))
        .unwrap()
        .0;
    assert_eq!(v["scenario"]["label"].as_str().unwrap(), best);
    assert_eq!(v["truth"]["scenario"].as_str(), Some("corridor"));

    let eval_out = d.join("eval");
    omnipilot(
        &[
            "eval",
            "--config",
            config.to_str().unwrap(),
            "--world",
            world_path.to_str().unwrap(),
            "--task",
            "scenario",
            "--episodes",
            "3",
            "--duration",
            "4",
            "--seed",
            "5",
            "--trace",
            "--out",
            eval_out.to_str().unwrap(),
        ],
        d,
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval_out.join("summary.json")).unwrap())
            .unwrap();
    let mut traced = [0usize; 3];
    for e in 0..3 {
        for (_, _, label) in labelled_rows(&eval_out.join(format!("trace_{e:03}.csv"))) {
            if let Some(sc) = Scenario::from_name(&label) {
                traced[sc as usize] += 1;
            }
        }
    }
    let c = &s["scenario_confusion"]["counts"];
    let (mut sum, mut right) = (0u64, 0u64);
    for (t, sc) in Scenario::ALL.iter().enumerate() {
        assert_eq!(
            s["scenario_frames_per_class"][sc.name()].as_u64().unwrap() as usize,
            traced[t],
            "{sc}"
        );
        for pcol in 0..3 {
            let n = c[t][pcol].as_u64().unwrap();
            sum += n;
            if t == pcol {
                right += n;
            }
        }
    }
    assert_eq!(sum as usize, traced.iter().sum::<usize>());
    let rate = s["scenario_error_rate"].as_f64().unwrap();
    assert!(
        (rate - (1.0 - right as f64 / sum as f64)).abs() < 1e-12,
        "{rate}"
    );
}

/// A bad `[scenario]` section and a bad classifier file are refused naming the key or the
/// file and the reason, before anything runs.
#[test]
fn bad_scenario_configs_and_models_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let wander = std::fs::read_to_string(root().join("models/wander.toml")).unwrap();
    let bad = d.join("bad.toml");
    std::fs::write(
        &bad,
        format!("{wander}\n[scenario]\nmodel = \"m.json\"\nhysteresis_frames = 0\n"),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .args(["check-config"])
        .arg(&bad)
        .output()
        .unwrap();
    let err = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        !out.status.success()
            && err.contains("scenario.hysteresis_frames")
            && err.contains("1..=100"),
        "{err}"
    );
    std::fs::write(d.join("m.json"), r#"{"format_version": 1, "kind": "scenario_classifier", "classes": ["corridor", "open"], "inputs": {"kind": "features", "names": ["dmin_m"]}, "standardize": {"mean": [0.0], "std": [1.0]}, "model": {"method": "nb", "params": {"log_prior": [0.0, 0.0, 0.0], "mean": [[0.0], [0.0], [0.0]], "var": [[1.0], [1.0], [1.0]]}}, "report": null}"#).unwrap();
    let cfg = d.join("c.toml");
    std::fs::write(&cfg, format!("{wander}\n[scenario]\nmodel = \"m.json\"\n")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args([
            "perceive",
            "--world",
            "worlds/scenario_train.toml",
            "--pose",
            "5,0,0",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(d.join("o.png"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("m.json") && err.contains("classes"),
        "{err}"
    );
}

/// Records 3 short scenario episodes and runs `train context` on them (thesis §5.2): the
/// table is printed; `context_cv.json` counts every reference of `context_set.json` (which
/// loads through the library's validating loader) once per context and once in each
/// length-20 confusion; accuracies are 20 fractions; with `--scenario corridor` every
/// reference is a corridor one with β in its trace. An unknown scenario value in the CSV is
/// refused naming it, a missing column naming the column.
#[test]
fn record_then_train_context_and_load_the_reference_set() {
    use omnipilot::learn::context::{ContextSetFile, MAX_TRACE};
    use omnipilot::model_file::VersionedModel;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let csv = d.join("s.csv");
    let world_path = root().join("worlds/scenario_train.toml");
    record_scenario(&world_path, "3", "4", "20", &csv, d);
    for (scenario, dims) in [(None, 3), (Some("corridor"), 4)] {
        let out_dir = d.join(scenario.unwrap_or("all"));
        let mut args = vec![
            "train",
            "context",
            "--csv",
            csv.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ];
        if let Some(s) = scenario {
            args.extend(["--scenario", s]);
        }
        let out = omnipilot(&args, d);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains("\nall "), "{stdout}");
        let set = ContextSetFile::load(&out_dir.join("context_set.json")).unwrap();
        assert_eq!(set.dim(), dims);
        let cv: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out_dir.join("context_cv.json")).unwrap(),
        )
        .unwrap();
        let n = set.references.len();
        assert_eq!(cv["segments"].as_u64().unwrap() as usize, n);
        for (name, count) in cv["segments_per_context"].as_object().unwrap() {
            let want = set
                .references
                .iter()
                .filter(|r| r.label.name() == name)
                .count();
            assert_eq!(count.as_u64().unwrap() as usize, want, "{name}");
        }
        for method in ["dtw", "lcss"] {
            let acc = cv[method]["accuracy"].as_array().unwrap();
            assert_eq!(acc.len(), MAX_TRACE);
            assert!(acc
                .iter()
                .all(|a| (0.0..=1.0).contains(&a.as_f64().unwrap())));
            let total: u64 = cv[method]["confusion_at_20"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|r| r.as_array().unwrap().iter().map(|c| c.as_u64().unwrap()))
                .sum();
            assert_eq!(total as usize, n, "{method}");
        }
        if scenario.is_some() {
            assert!(set
                .references
                .iter()
                .all(|r| r.scenario == Some(Scenario::Corridor)));
        }
        assert!(out_dir.join("context_cv.svg").exists());
    }
    let text = std::fs::read_to_string(&csv).unwrap();
    let bad = d.join("bad.csv");
    let fail = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
            .current_dir(root())
            .arg("--quiet")
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let train_bad = [
        "train",
        "context",
        "--csv",
        bad.to_str().unwrap(),
        "--out",
        d.to_str().unwrap(),
    ];
    std::fs::write(&bad, text.replacen(",corridor", ",hallway", 1)).unwrap();
    let e = fail(&train_bad);
    assert!(
        e.contains("column `scenario`: \"hallway\" is not a scenario"),
        "{e}"
    );
    std::fs::write(&bad, text.replacen(",dc_m,", ",dc,", 1)).unwrap();
    let e = fail(&train_bad);
    assert!(e.contains("no column named \"dc_m\""), "{e}");
}
