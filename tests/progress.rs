//! Progress on stderr (`omnipilot::progress`) as the commands show it when stderr is not a
//! terminal (a pipe here, as in `make models` logs): plain lines, percentages rising within
//! each stage, no carriage returns; `--quiet` prints none; and the model files are the same
//! bytes either way, since progress only observes.

use std::path::Path;
use std::process::{Command, Output};

fn omnipilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

/// Four demonstrations of a stable spiral ẋ = −x + 0.8 J x into the origin, 100 ticks of
/// 0.05 s each, with a trajectory column.
fn write_spiral_demos(path: &Path) {
    let mut text = String::from("traj,px,py,vx,vy\n");
    for tr in 0..4 {
        let a = tr as f64 * 1.6;
        let (mut x, mut y) = (3.0 * a.cos(), 3.0 * a.sin());
        for _ in 0..100 {
            let (vx, vy) = (-x - 0.8 * y, -y + 0.8 * x);
            text.push_str(&format!("{tr},{x},{y},{vx},{vy}\n"));
            x += 0.05 * vx;
            y += 0.05 * vy;
        }
    }
    std::fs::write(path, text).unwrap();
}

/// Every stderr line is a progress line of `label` (`label: STAGE N/T (P %) …` or
/// `label: STAGE N/T, ended after …`); within a stage the positions rise strictly and end at
/// the stage's total or an `ended after` line. Returns the stages in order with their line count.
fn check_progress_lines(stderr: &str, label: &str) -> Vec<(String, usize)> {
    assert!(!stderr.contains('\r'), "a carriage return: {stderr:?}");
    let mut stages: Vec<(String, usize)> = Vec::new();
    let mut last: Option<(String, u64, u64)> = None;
    for line in stderr.lines() {
        let rest = line
            .strip_prefix(&format!("{label}: "))
            .unwrap_or_else(|| panic!("not a progress line of {label}: {line:?}"));
        // STAGE is every word before the first `N/T`.
        let words: Vec<&str> = rest.split(' ').collect();
        let at = words
            .iter()
            .position(|w| {
                let w = w.trim_end_matches(',');
                w.split_once('/')
                    .is_some_and(|(a, b)| a.parse::<u64>().is_ok() && b.parse::<u64>().is_ok())
            })
            .unwrap_or_else(|| panic!("no N/T in {line:?}"));
        let stage = words[..at].join(" ");
        let (n, t) = words[at].trim_end_matches(',').split_once('/').unwrap();
        let (n, t): (u64, u64) = (n.parse().unwrap(), t.parse().unwrap());
        assert!(n <= t, "{line}");
        match &last {
            Some((s, prev, _)) if *s == stage => assert!(n > *prev, "not rising: {line}"),
            Some((s, prev, total)) => {
                assert!(
                    prev == total,
                    "stage {s} ended at {prev}/{total} without a done line"
                )
            }
            None => {}
        }
        if line.contains(", ended after ") {
            // A stage that ended short of its total: closed, the next line opens another.
            last = Some((stage.clone(), n, n));
        } else {
            last = Some((stage.clone(), n, t));
        }
        match stages.last_mut() {
            Some((s, count)) if *s == stage => *count += 1,
            _ => stages.push((stage, 1)),
        }
    }
    if let Some((s, n, t)) = last {
        assert_eq!(n, t, "stage {s} ended at {n}/{t}");
    }
    stages
}

/// `train ds` and `train ann` on the same data, with progress and with `--quiet`: the
/// model files are the same bytes; quiet prints nothing on stderr; the progress lines are
/// the EM + BIC stage (one unit per K = 1..=4), SEDS's L-BFGS iterations, and the LM
/// hidden sizes 1..=9 (40 epochs at most each, to be quick), at most 9 lines.
#[test]
fn progress_lines_in_a_pipe_and_none_with_quiet_and_the_same_models() {
    let _timing = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("spiral.csv");
    write_spiral_demos(&csv);
    let csv = csv.to_str().unwrap();
    let train = |what: &str, quiet: bool| -> (Vec<u8>, String) {
        let model = dir.path().join(format!("{what}_{quiet}.json"));
        let model_arg = model.to_str().unwrap();
        let mut args = match what {
            "ds" => vec![
                "train",
                "ds",
                "--csv",
                csv,
                "--state",
                "px,py",
                "--velocity",
                "vx,vy",
                "--group",
                "traj",
                "--k-max",
                "4",
                "--out",
                model_arg,
            ],
            _ => vec![
                "train",
                "ann",
                "--csv",
                csv,
                "--inputs",
                "px,py",
                "--outputs",
                "vx,vy",
                "--group",
                "traj",
                "--max-epochs",
                "40",
                "--out",
                model_arg,
            ],
        };
        if quiet {
            args.insert(0, "--quiet");
        }
        let out = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
            .args(&args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap();
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert!(out.status.success(), "{what}: {stderr}");
        (std::fs::read(&model).unwrap(), stderr)
    };

    let (ds_loud, ds_stderr) = train("ds", false);
    let (ds_quiet, ds_quiet_stderr) = train("ds", true);
    assert!(ds_loud == ds_quiet, "train ds wrote different models");
    assert_eq!(ds_quiet_stderr, "", "--quiet printed on stderr");
    let stages = check_progress_lines(&ds_stderr, "train ds");
    let names: Vec<&str> = stages.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(
        names,
        ["EM + BIC, K", "SEDS, L-BFGS iterations"],
        "{ds_stderr}"
    );
    assert!(ds_stderr.contains("EM + BIC, K 4/4 (100 %)"), "{ds_stderr}");

    let (ann_loud, ann_stderr) = train("ann", false);
    let (ann_quiet, ann_quiet_stderr) = train("ann", true);
    assert!(ann_loud == ann_quiet, "train ann wrote different models");
    assert_eq!(ann_quiet_stderr, "", "--quiet printed on stderr");
    let stages = check_progress_lines(&ann_stderr, "train ann");
    assert_eq!(stages.len(), 1, "{ann_stderr}");
    assert_eq!(stages[0].0, "LM, hidden sizes");
    assert!(stages[0].1 <= 9, "{ann_stderr}");
    assert!(
        ann_stderr.contains("LM, hidden sizes 9/9 (100 %)"),
        "{ann_stderr}"
    );
}

/// `--quiet` and `--plain-progress` are global: accepted before and after the subcommand.
#[test]
fn quiet_is_a_global_flag() {
    for args in [
        ["--quiet", "features", "--list"],
        ["features", "--list", "--quiet"],
        ["--plain-progress", "features", "--list"],
    ] {
        let out = omnipilot(&args);
        assert!(out.status.success(), "{args:?}");
        assert!(out.stderr.is_empty(), "{args:?}");
    }
}
