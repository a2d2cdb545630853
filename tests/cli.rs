//! The command line as users and the Makefile meet it, through the built binary: every
//! subcommand's help names its flags, `--task` offers exactly the tasks its command can do
//! and refuses the others with the allowed values named, the feature catalog prints, and a
//! failure exits with 1 and the `error:` / `caused by:` chain. Nothing here needs a robot
//! or trains anything: every run ends at the parser or at the first missing file.

use std::process::{Command, Output};

use omnipilot::perception::features::catalog::catalog;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn omnipilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The help of `args`, which must succeed.
fn help(args: &[&str]) -> String {
    let mut with_help = args.to_vec();
    with_help.push("--help");
    let o = omnipilot(&with_help);
    assert!(o.status.success(), "{args:?} --help: {}", stderr(&o));
    stdout(&o)
}

/// The tasks listed under "Possible values:" in a `--help` (lines `- NAME: description`).
fn offered_tasks(help: &str) -> Vec<String> {
    const TASKS: [&str; 7] = [
        "corridor", "avoid", "homing", "wander", "course", "scenario", "escape",
    ];
    // Only the values listed under --task (--label offers "corridor" too).
    help.lines()
        .skip_while(|l| !l.trim_start().starts_with("--task"))
        .skip(1)
        .take_while(|l| !l.trim_start().starts_with("--"))
        .filter_map(|l| l.trim().strip_prefix("- "))
        .filter_map(|l| l.split(':').next())
        .map(str::trim)
        .filter(|name| TASKS.contains(name))
        .map(String::from)
        .collect()
}

#[test]
fn every_subcommand_help_lists_its_flags() {
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["run"],
            &[
                "--config",
                "--out",
                "--robot",
                "--world",
                "--duration-s",
                "--print-default-config",
                "--quiet",
                "--no-record",
                "--camera",
                "--teleop",
                "--log",
            ],
        ),
        (
            &["wheel"],
            &[
                "--device",
                "--connect",
                "--token-file",
                "--wheel-axis",
                "--wheel-range",
                "--lock-deg",
                "--pedal-axis",
                "--pedal-range",
                "--v <V>",
                "--w <W>",
            ],
        ),
        (&["bench-data"], &["--out", "--calib", "--seed"]),
        (
            &["train", "doors"],
            &[
                "--world",
                "--poses",
                "--negative-keep",
                "--trees",
                "--min-leaf",
                "--window-cells",
                "--mask-cells",
                "--no-recolour",
                "--hard-negative-rounds",
                "--hard-negative-p",
                "--rig",
                "--seed",
                "--out",
            ],
        ),
        (
            &["eval-doors"],
            &[
                "--model",
                "--world",
                "--poses",
                "--rig",
                "--seed",
                "--out",
                "--images",
                "--image-count",
            ],
        ),
        (&["sim"], &["--world", "--listen", "--start", "--seed"]),
        (
            &["train", "ds"],
            &[
                "--csv",
                "--state",
                "--velocity",
                "--group",
                "--k-max",
                "--objective",
                "--seed",
                "--out",
            ],
        ),
        (
            &["train", "behavior"],
            &[
                "--task",
                "--csv",
                "--command",
                "--representation",
                "--sequence-lengths",
                "--inputs",
                "--k-max",
                "--hidden",
                "--seed",
                "--out",
            ],
        ),
        (
            &["train", "ann"],
            &[
                "--csv",
                "--inputs",
                "--outputs",
                "--group",
                "--hidden",
                "--seed",
                "--max-epochs",
                "--out",
            ],
        ),
        (&["rollout"], &["--model", "--start", "--dt", "--steps"]),
        (&["demo-export"], &["--mcap", "--task", "--world", "--out"]),
        (&["demo-quality"], &["--csv", "--json", "--plot"]),
        (&["features"], &["--list"]),
        (
            &["perceive"],
            &[
                "--world",
                "--pose",
                "--image",
                "--recording",
                "--frame",
                "--calib",
                "--out",
                "--json",
                "--passes",
                "--free-ahead-m",
            ],
        ),
        (&["check-config"], &["<FILES>..."]),
        (
            &["eval"],
            &[
                "--config",
                "--world",
                "--task",
                "--episodes",
                "--seed",
                "--duration",
                "--no-safety",
                "--calib",
                "--threads",
                "--trace",
                "--out",
            ],
        ),
        (
            &["record"],
            &[
                "--task",
                "--world",
                "--episodes",
                "--seed",
                "--duration",
                "--config",
                "--calib",
                "--out",
            ],
        ),
    ];
    for (cmd, flags) in cases {
        let text = help(cmd);
        for flag in *flags {
            assert!(text.contains(flag), "{cmd:?} --help lacks {flag}:\n{text}");
        }
    }
    // The defaults users and the Makefile rely on are shown as before.
    let run = help(&["run"]);
    assert!(run.contains("[default: models/wander.toml]"), "{run}");
    let behavior = help(&["train", "behavior"]);
    for default in ["[default: omega]", "[default: ds]", "[default: 6]"] {
        assert!(behavior.contains(default), "lacks {default}:\n{behavior}");
    }
    // The top-level help names the commands (bench-data is hidden).
    let top = help(&[]);
    for cmd in ["run", "wheel", "sim", "train", "eval", "record", "perceive"] {
        assert!(
            top.lines().any(|l| l.trim_start().starts_with(cmd)),
            "{cmd}:\n{top}"
        );
    }
    assert!(!top.contains("bench-data"), "{top}");
}

#[test]
fn task_flags_offer_the_tasks_their_command_can_do() {
    let all = [
        "corridor", "avoid", "homing", "wander", "course", "scenario", "escape",
    ];
    let demonstrated = [
        "corridor", "avoid", "homing", "wander", "scenario", "escape",
    ];
    assert_eq!(offered_tasks(&help(&["eval"])), all);
    assert_eq!(offered_tasks(&help(&["record"])), demonstrated);
    assert_eq!(offered_tasks(&help(&["demo-export"])), demonstrated);
    assert_eq!(
        offered_tasks(&help(&["train", "behavior"])),
        ["corridor", "avoid", "homing", "escape"]
    );
    // Each offered task carries its description.
    let eval = help(&["eval"]);
    assert!(
        eval.contains("corridor: Follow the corridor's centre line"),
        "{eval}"
    );
    // The short help lists them inline.
    let short = stdout(&omnipilot(&["eval", "-h"]));
    assert!(
        short.contains(
            "[possible values: corridor, avoid, homing, wander, course, scenario, escape]"
        ),
        "{short}"
    );
    // The other typed flags of `train behavior` offer their values.
    let behavior = help(&["train", "behavior"]);
    for value in ["- omega:", "- kappa:", "- ds:", "- ann:"] {
        assert!(behavior.contains(value), "lacks {value}:\n{behavior}");
    }
}

/// A value that no command accepts is refused before anything runs: a usage error (exit 2,
/// not the 1 of a failed command), naming the bad value and every allowed one.
#[test]
fn unknown_values_are_refused_with_the_allowed_ones_named() {
    let o = omnipilot(&[
        "eval",
        "--config",
        "models/wander.toml",
        "--world",
        "worlds/office.toml",
        "--task",
        "flying",
        "--out",
        "out/never",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("invalid value 'flying' for '--task"), "{err}");
    assert!(
        err.contains(
            "[possible values: corridor, avoid, homing, wander, course, scenario, escape]"
        ),
        "{err}"
    );
    assert!(stdout(&o).is_empty());

    for (flag, bad, allowed) in [
        ("--command", "curvature", "[possible values: omega, kappa]"),
        ("--representation", "gmm", "[possible values: ds, ann, rnn]"),
    ] {
        let o = omnipilot(&[
            "train", "behavior", "--task", "corridor", "--csv", "demo.csv", flag, bad, "--out",
            "m.json",
        ]);
        assert_eq!(o.status.code(), Some(2), "{flag}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(&format!("invalid value '{bad}'")), "{err}");
        assert!(err.contains(allowed), "{flag}: {err}");
    }
}

/// Tasks that make no sense for a command are refused the same way: `train behavior` learns
/// only the behaviors (the three coordinated ones and the escape), and the course has no
/// teacher to record.
#[test]
fn commands_refuse_tasks_they_cannot_do() {
    for task in ["wander", "course"] {
        let o = omnipilot(&[
            "train", "behavior", "--task", task, "--csv", "demo.csv", "--out", "m.json",
        ]);
        assert_eq!(o.status.code(), Some(2), "{task}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(&format!("invalid value '{task}'")), "{err}");
        assert!(
            err.contains("[possible values: corridor, avoid, homing, escape]"),
            "{task}: {err}"
        );
    }
    let o = omnipilot(&[
        "record",
        "--task",
        "course",
        "--world",
        "worlds/course.toml",
        "--out",
        "out/never.csv",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("[possible values: corridor, avoid, homing, wander, scenario, escape]"),
        "{err}"
    );
}

#[test]
fn features_list_prints_the_catalog() {
    let o = omnipilot(&["features", "--list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split_whitespace().collect();
    assert_eq!(header, ["#", "name", "unit", "definition"]);
    let names: Vec<&str> = lines
        .map(|l| l.split_whitespace().nth(1).unwrap())
        .collect();
    let expected: Vec<&str> = catalog().iter().map(|f| f.name).collect();
    assert_eq!(names, expected);
    assert!(names.contains(&"dmin_front_m"), "{names:?}");
}

/// A failing command prints `error:` and the chain of causes on stderr, nothing on stdout,
/// and exits with 1.
#[test]
fn errors_exit_with_1_and_print_the_chain() {
    let o = omnipilot(&["features"]);
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(
        stderr(&o),
        "error: nothing to do: `omnipilot features --list` prints the catalog\n"
    );
    assert!(stdout(&o).is_empty());

    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("missing.csv");
    let model = dir.path().join("m.json");
    let o = omnipilot(&[
        "train",
        "behavior",
        "--task",
        "avoid",
        "--csv",
        csv.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().collect();
    assert!(
        lines[0].starts_with("error: ")
            && lines[0].contains(&csv.display().to_string())
            && lines[0].contains("No such file or directory"),
        "{err}"
    );
    // The cause is printed once: in the message, not again as a `caused by` line.
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(!model.exists());
}

/// `rollout` streams its rows (a billion steps hold no memory) and refuses a time step that
/// makes the state leave the finite numbers, instead of printing NaN rows with exit 0.
#[test]
fn rollout_streams_and_refuses_a_diverging_time_step() {
    let model = root().join("models/corridor_ds.json");
    let o = omnipilot(&[
        "rollout",
        "--model",
        model.to_str().unwrap(),
        "--start",
        "0.1,0.1,0.1",
        "--dt",
        "1e300",
        "--steps",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("left the finite numbers"),
        "{}",
        stderr(&o)
    );

    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .args(["rollout", "--model", model.to_str().unwrap()])
        .args(["--start", "0.1,0.1,0.1", "--steps", "1000000000"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let mut first = vec![0u8; 1 << 20];
    std::io::Read::read_exact(&mut stdout, &mut first).unwrap();
    let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap();
    let rss_kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    child.kill().unwrap();
    let _ = child.wait();
    // A path held in memory would be 24 GB; the streamed rollout stays a few MB.
    assert!(rss_kb < 100_000, "resident {rss_kb} kB after 1 MB of rows");
}

#[test]
fn demo_quality_groups_by_mode_and_draws_a_box_per_mode_and_measure() {
    let dir = tempfile::tempdir().unwrap();
    // Mode "joystick": two demonstrations at constant arcs; "wheel": one. Curvatures
    // κ = ω/v by hand: 0.5 and 1.0 1/m, and 2.0 1/m.
    let joystick =
        "demo,t_s,v_m_s,w_rad_s\n0,0.0,0.2,0.1\n0,0.1,0.2,0.1\n1,0.0,0.2,0.2\n1,0.1,0.2,0.2\n";
    let wheel = "demo,t_s,v_m_s,w_rad_s\n0,0.0,0.1,0.2\n0,0.1,0.1,0.2\n0,0.2,0.1,0.2\n";
    let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
    std::fs::write(&a, joystick).unwrap();
    std::fs::write(&b, wheel).unwrap();
    let svg = dir.path().join("quality.svg");
    let spec = format!("joystick={},wheel={}", a.display(), b.display());
    let o = omnipilot(&[
        "demo-quality",
        "--csv",
        &spec,
        "--json",
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows = rows.as_array().unwrap();
    let modes: Vec<&str> = rows.iter().map(|r| r["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["joystick", "joystick", "wheel"]);
    let kappa: Vec<f64> = rows
        .iter()
        .map(|r| r["mean_kappa_per_m"].as_f64().unwrap())
        .collect();
    for (k, want) in kappa.iter().zip([0.5, 1.0, 2.0]) {
        assert!((k - want).abs() < 1e-12, "{kappa:?}");
    }
    let plot = std::fs::read_to_string(&svg).unwrap();
    for label in [
        "joystick",
        "wheel",
        "duration (s)",
        "smoothness SNR",
        "mean κ (1/m)",
    ] {
        assert!(plot.contains(label), "{label} missing from the plot");
    }
    // A spec with an empty mode or file is refused by name.
    let o = omnipilot(&["demo-quality", "--csv", "=a.csv"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("MODE=FILE"), "{}", stderr(&o));
}

/// `train behavior --representation rnn` refuses sequence lengths outside 1..=32, and
/// `--hidden` without a network representation, before reading any file.
#[test]
fn rnn_training_flags_are_checked_before_any_file_is_read() {
    let o = omnipilot(&[
        "train",
        "behavior",
        "--task",
        "corridor",
        "--csv",
        "no/such.csv",
        "--representation",
        "rnn",
        "--sequence-lengths",
        "3,40",
        "--out",
        "m.json",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--sequence-lengths: 40 must be 1..=32"),
        "{}",
        stderr(&o)
    );
    let o = omnipilot(&[
        "train",
        "behavior",
        "--task",
        "corridor",
        "--csv",
        "no/such.csv",
        "--hidden",
        "3",
        "--out",
        "m.json",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--hidden 3: only with --representation ann or rnn"),
        "{}",
        stderr(&o)
    );
}
