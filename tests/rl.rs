//! `omnipilot train rl` end to end through the binary on a small setting (dense reward, at
//! most 2 iterations, short SEDS fits) from the shipped corridor model: the report beside the
//! model is a JSON array with one object per iteration in the shape of Tables 8.1–8.6, the
//! plots are written, the model loads as a SEDS file and a behavior-set config driving
//! corridor following with it passes `check-config`; bad input is refused naming the problem.

use std::path::{Path, PathBuf};
use std::process::Output;

use omnipilot::learn::model::ModelFile;
use omnipilot::model_file::VersionedModel;

use crate::fixtures::{bin, ok};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn train(init: &Path, out: &Path, extra: &[&str]) -> Output {
    bin()
        .args(["--quiet", "train", "rl", "--init"])
        .arg(init)
        .args([
            "--reward",
            "dense",
            "--max-iterations",
            "2",
            "--seds-iterations",
            "40",
            "--k-max",
            "3",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn train_rl_writes_report_plots_and_a_loadable_model() {
    let _cpu = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("corridor_rl.json");
    let stdout = ok(train(&repo("models/corridor_ds.json"), &out, &[]));
    assert!(stdout.contains("D_CS(old,new)"), "{stdout}");

    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("corridor_rl.report.json")).unwrap(),
    )
    .unwrap();
    let rows = report.as_array().expect("a JSON array");
    assert!(!rows.is_empty() && rows.len() <= 2);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["iteration"], (i + 1) as u64);
        assert_eq!(r["starts"], 14);
        let s = r["successes"].as_u64().unwrap();
        assert!(s <= 14);
        assert!(r["d_cs"].as_f64().unwrap() >= 0.0);
        assert!(r["seconds"].as_f64().unwrap() >= 0.0);
    }
    for i in 1..=rows.len() {
        assert!(dir
            .path()
            .join(format!("corridor_rl.iter{i}.rl.svg"))
            .exists());
        assert!(dir
            .path()
            .join(format!("corridor_rl.iter{i}.model.svg"))
            .exists());
    }
    assert!(dir.path().join("corridor_rl.q.svg").exists());

    let model = ModelFile::load(&out).unwrap();
    assert_eq!(
        model.state_features,
        ["omega_rad_s", "alpha_rad", "beta_rad"]
    );

    // A behavior set drives corridor following with it.
    let config = std::fs::read_to_string(repo("models/corridor.toml"))
        .unwrap()
        .replace(
            "\"corridor_ann.json\"",
            &format!("{:?}", out.display().to_string()),
        )
        .replace("\"../worlds/", &format!("\"{}/", repo("worlds").display()));
    // The camera section is left to its default, a path relative to the config's folder.
    let config = format!(
        "{config}\n[camera]\ncalib = {:?}\n",
        repo("calib/sim_omni_640x480/rig.toml")
            .display()
            .to_string()
    );
    let cfg = dir.path().join("corridor_rl.toml");
    std::fs::write(&cfg, config).unwrap();
    let checked = ok(bin().arg("check-config").arg(&cfg).output().unwrap());
    assert!(checked.contains(": ok"), "{checked}");

    // Deterministic by seed: the same run writes the same model.
    let again = dir.path().join("again.json");
    ok(train(&repo("models/corridor_ds.json"), &again, &[]));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
}

#[test]
fn train_rl_refuses_bad_input_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json");
    // A missing file.
    let o = train(&dir.path().join("nope.json"), &out, &[]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("nope.json"), "{e}");
    // A model of the wrong features (obstacle avoidance).
    let o = train(&repo("models/avoid_ds.json"), &out, &[]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains("avoid_ds.json")
            && e.contains("omega_rad_s, alpha_rad, beta_rad"),
        "{e}"
    );
    // --from-scratch and --one-shot exclude each other.
    let o = train(
        &repo("models/corridor_ds.json"),
        &out,
        &["--from-scratch", "--one-shot", "x.csv"],
    );
    assert_eq!(o.status.code(), Some(2));
    // A missing one-shot demonstration.
    let o = train(
        &repo("models/corridor_ds.json"),
        &out,
        &["--one-shot", "/nonexistent/demo.csv"],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("demo.csv"), "{e}");
    // Missing demonstrations to keep, and a CSV without the corridor features.
    let o = train(
        &repo("models/corridor_ds.json"),
        &out,
        &["--demos", "/nonexistent/kept.csv"],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("kept.csv"), "{e}");
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "demo,t_s,w_rad_s\n1,0.0,0.1\n").unwrap();
    let o = bin()
        .args(["--quiet", "train", "rl", "--reward", "dense", "--init"])
        .arg(repo("models/corridor_ds.json"))
        .arg("--demos")
        .arg(&bad)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("bad.csv"), "{e}");
}

/// Must-show of issue 12: from scratch with the sparse reward and a new model each
/// iteration (the thesis's Table 8.6), every one of the 14 starts succeeds within 10
/// iterations and D_CS < 1 (the optimised update does not, see README "Reinforcement
/// learning"). Times are measured and reported there, not here.
#[test]
fn from_scratch_sparse_new_converges_within_ten_iterations() {
    let _cpu = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scratch.json");
    ok(bin()
        .args(["--quiet", "train", "rl", "--init"])
        .arg(repo("models/corridor_ds.json"))
        .args([
            "--reward",
            "sparse",
            "--update",
            "new",
            "--from-scratch",
            "--max-iterations",
            "10",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("scratch.report.json")).unwrap(),
    )
    .unwrap();
    let rows = report.as_array().unwrap();
    assert!(rows.len() <= 10, "{} iterations", rows.len());
    let last = rows.last().unwrap();
    assert_eq!(last["successes"], 14, "{last}");
    assert!(last["d_cs"].as_f64().unwrap() < 1.0, "{last}");
}
