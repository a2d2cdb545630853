//! `omnipilot doctor` as a user runs it: the binary against the ARCOS emulator on a
//! pseudo-terminal (the pty slave standing in for /dev/pioneer). It passes on a good setup,
//! and for each broken one fails the right check with the right fix: a missing port, a
//! port the user may not open (run as `nobody`), a calibration for another resolution, a
//! damaged model file. Each case breaks one thing; the other checks still pass.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use omnipilot::omni::simrig::{sim_calib_results_string, SimMirrorParams};
use omnipilot::sim::emulator::{Emulator, EmulatorOptions, PtyEmulator};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The simulated Pioneer in the office world, served on a pty.
fn emulator() -> PtyEmulator {
    let body = crate::fixtures::sim_body("office.toml", 1);
    Emulator::new(body, EmulatorOptions::default())
        .spawn_pty()
        .expect("pty emulator")
}

/// A folder anyone may read (and its `out` anyone may write), so `nobody` can run there.
fn open_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o777)).unwrap();
    dir
}

/// `models/learned.toml` with every path absolute (into the repository) unless `models`
/// names another folder for the model files, and `camera` appended (a `[camera]` section;
/// empty: the shipped calibration).
fn learned_config(dir: &Path, models: &Path, camera: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("models/learned.toml")).unwrap();
    let text = text
        .replace(
            "world = \"../worlds/",
            &format!("world = \"{}/worlds/", root().display()),
        )
        .replace("model = \"", &format!("model = \"{}/", models.display()));
    let camera = if camera.is_empty() {
        format!(
            "[camera]\ncalib = \"{}/calib/sim_omni_640x480/rig.toml\"\n",
            root().display()
        )
    } else {
        camera.to_string()
    };
    let path = dir.join("behavior.toml");
    std::fs::write(&path, format!("{text}\n{camera}")).unwrap();
    path
}

/// `dir/models` with copies of the shipped model files `files`.
fn copied_models(dir: &Path, files: &[&str]) -> PathBuf {
    let models = dir.join("models");
    std::fs::create_dir(&models).unwrap();
    for f in files {
        std::fs::copy(root().join("models").join(f), models.join(f)).unwrap();
    }
    models
}

fn doctor(config: &Path, robot: &str, extra: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .arg("doctor")
        .arg("--config")
        .arg(config)
        .args(["--robot", robot])
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The line of check `name` (and its fix line, if any).
fn check_lines(report: &str, name: &str) -> Vec<String> {
    let lines: Vec<&str> = report.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.get(8..).is_some_and(|r| r.starts_with(name)) {
            out.push(l.to_string());
            if let Some(fix) = lines.get(i + 1).filter(|f| f.contains("fix: ")) {
                out.push(fix.to_string());
            }
        }
    }
    out
}

fn status_of(report: &str, name: &str) -> Vec<String> {
    check_lines(report, name)
        .iter()
        .filter(|l| !l.contains("fix: "))
        .map(|l| l[2..7].trim().to_string())
        .collect()
}

#[test]
fn doctor_passes_against_the_emulator_over_a_pty() {
    let emu = emulator();
    let dir = open_dir();
    let config = learned_config(dir.path(), &root().join("models"), "");
    let world = format!("sim:{}/worlds/course.toml", root().display());
    let o = doctor(
        &config,
        &format!("serial:{}", emu.slave_path),
        &["--camera", &world],
        &dir.path().join("out/run"),
    );
    let report = stdout(&o);
    assert!(
        o.status.success(),
        "{report}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for name in [
        "config",
        "serial port",
        "robot",
        "camera",
        "calibration",
        "output folder",
    ] {
        assert_eq!(status_of(&report, name), ["ok"], "{name}:\n{report}");
    }
    // The three coordinated behaviors and the escape.
    assert_eq!(
        status_of(&report, "model"),
        ["ok", "ok", "ok", "ok"],
        "{report}"
    );
    let robot = check_lines(&report, "robot").join("\n");
    assert!(
        robot.contains("Pioneer p3dx-sh \"omnipilot-sim\"") && robot.contains("battery"),
        "{robot}"
    );
    assert!(report.ends_with("all 10 checks passed\n"), "{report}");
    emu.handle.stop();
    // The doctor never enabled the motors.
    let log = emu.handle.command_log();
    assert!(
        !log.contains(&omnipilot::robot::command::Command::Enable(true)),
        "{log:?}"
    );
}

#[test]
fn doctor_fails_a_missing_port_with_the_plug_in_and_udev_fix() {
    let dir = open_dir();
    let config = dir.path().join("wander.toml");
    std::fs::copy(root().join("models/wander.toml"), &config).unwrap();
    let o = doctor(
        &config,
        "serial:/dev/pioneer-not-plugged-in",
        &[],
        &dir.path().join("out/run"),
    );
    let report = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{report}");
    let port = check_lines(&report, "serial port").join("\n");
    assert!(port.starts_with("  FAIL"), "{report}");
    assert!(
        port.contains("/dev/pioneer-not-plugged-in does not exist"),
        "{port}"
    );
    // Either the cable is not in, or another node is there and could be named /dev/pioneer.
    assert!(
        port.contains("plug the robot's cable in") || port.contains("udevadm info"),
        "{port}"
    );
    assert_eq!(status_of(&report, "robot"), ["skip"], "{report}");
    assert!(report.ends_with("1 of 7 checks failed\n"), "{report}");
}

/// `setpriv` drops to `nobody` without supplementary groups, as a user who was never put
/// in the port's group.
fn as_nobody(bin: &Path) -> Command {
    let mut c = Command::new("setpriv");
    c.args([
        "--reuid=65534",
        "--regid=65534",
        "--clear-groups",
        "--inh-caps=-all",
    ]);
    c.arg(bin);
    c
}

#[test]
fn doctor_fails_a_port_the_user_may_not_open_with_the_group_fix() {
    let emu = emulator();
    let dir = open_dir();
    let config = dir.path().join("wander.toml");
    std::fs::copy(root().join("models/wander.toml"), &config).unwrap();
    std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o644)).unwrap();
    let slave = PathBuf::from(&emu.slave_path);
    // SAFETY: geteuid has no preconditions.
    let root_user = unsafe { libc::geteuid() } == 0;
    let o = if root_user {
        // As a USB-serial adapter is: crw-rw---- root:dialout, and the user not in dialout.
        let dialout = 20;
        std::os::unix::fs::chown(&slave, Some(0), Some(dialout)).unwrap();
        std::fs::set_permissions(&slave, std::fs::Permissions::from_mode(0o660)).unwrap();
        // The binary where nobody may run it (the checkout may sit in a private folder).
        let bin = dir.path().join("omnipilot");
        std::fs::copy(env!("CARGO_BIN_EXE_omnipilot"), &bin).unwrap();
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
        as_nobody(&bin)
            .arg("doctor")
            .arg("--config")
            .arg(&config)
            .arg("--robot")
            .arg(format!("serial:{}", slave.display()))
            .arg("--out")
            .arg(dir.path().join("out/run"))
            .output()
            .unwrap()
    } else {
        // Without root the pty is ours: a mode without read and write refuses us too.
        std::fs::set_permissions(&slave, std::fs::Permissions::from_mode(0o000)).unwrap();
        doctor(
            &config,
            &format!("serial:{}", slave.display()),
            &[],
            &dir.path().join("out/run"),
        )
    };
    let report = stdout(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{report}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let port = check_lines(&report, "serial port").join("\n");
    assert!(port.starts_with("  FAIL"), "{report}");
    assert!(
        port.contains("does not open read-write") && port.contains("Permission denied"),
        "{port}"
    );
    if root_user {
        assert!(port.contains("rw-rw---- root:dialout"), "{port}");
        assert!(
            port.contains(
                "you (nobody) are not in group dialout: `sudo usermod -aG dialout nobody`"
            ),
            "{port}"
        );
    } else {
        assert!(port.contains("may not read and write it"), "{port}");
    }
    assert_eq!(status_of(&report, "robot"), ["skip"], "{report}");
    // Everything else this user can do passes: only the port failed.
    assert!(report.ends_with("1 of 7 checks failed\n"), "{report}");
    emu.handle.stop();
}

#[test]
fn doctor_fails_a_calibration_for_another_resolution_with_the_recalibrate_fix() {
    let emu = emulator();
    let dir = open_dir();
    // The simulated mirror at half the size: a valid calibration, for 320x240 frames.
    let half = SimMirrorParams {
        height_px: 240,
        width_px: 320,
        centre_row_px: 119.3,
        centre_col_px: 160.7,
        inner_radius_px: 20.0,
        outer_radius_px: 117.5,
        fit_max_radius_px: 120.0,
        ..SimMirrorParams::default()
    };
    let rig_dir = dir.path().join("rig320");
    std::fs::create_dir(&rig_dir).unwrap();
    std::fs::write(
        rig_dir.join("calib_results.txt"),
        sim_calib_results_string(&half).unwrap(),
    )
    .unwrap();
    std::fs::write(
        rig_dir.join("rig.toml"),
        "calib_results = \"calib_results.txt\"\ncamera_height_m = 0.45\n\
         forward_azimuth_deg = 180.0\nbody_mask_radius_px = 20.0\nmirror_radius_px = 117.0\n",
    )
    .unwrap();
    // The camera: the 640x480 frames of the bench recording.
    let camera = format!(
        "[camera]\nsource = \"replay:{}/benches/data/frames.mcap\"\ncalib = \"rig320/rig.toml\"\n",
        root().display()
    );
    let config = learned_config(dir.path(), &root().join("models"), &camera);
    let o = doctor(
        &config,
        &format!("serial:{}", emu.slave_path),
        &[],
        &dir.path().join("out/run"),
    );
    let report = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{report}");
    assert_eq!(status_of(&report, "camera"), ["ok"], "{report}");
    let calib = check_lines(&report, "calibration").join("\n");
    assert!(calib.starts_with("  FAIL"), "{report}");
    assert!(
        calib.contains("is for 320x240 frames, and the camera delivers 640x480"),
        "{calib}"
    );
    assert!(calib.contains("calibrate the camera at 640x480"), "{calib}");
    assert!(report.ends_with("1 of 10 checks failed\n"), "{report}");
    emu.handle.stop();
}

#[test]
fn doctor_fails_a_damaged_model_file_naming_it_with_the_reinstall_fix() {
    let emu = emulator();
    let dir = open_dir();
    let models = copied_models(
        dir.path(),
        &[
            "corridor_ann.json",
            "avoid_ann.json",
            "avoid_ann_speed.json",
            "homing_ann.json",
            "homing_ann_speed.json",
            "escape_ann.json",
            "escape_ann_speed.json",
        ],
    );
    // Cut in half, as a failed copy or a full disk leaves it.
    let damaged = models.join("avoid_ann.json");
    let bytes = std::fs::read(&damaged).unwrap();
    std::fs::write(&damaged, &bytes[..bytes.len() / 2]).unwrap();
    let config = learned_config(dir.path(), &models, "");
    let world = format!("sim:{}/worlds/course.toml", root().display());
    let o = doctor(
        &config,
        &format!("serial:{}", emu.slave_path),
        &["--camera", &world],
        &dir.path().join("out/run"),
    );
    let report = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{report}");
    assert_eq!(
        status_of(&report, "model"),
        ["ok", "FAIL", "ok", "ok"],
        "{report}"
    );
    let model = check_lines(&report, "model").join("\n");
    assert!(model.contains(&damaged.display().to_string()), "{model}");
    assert!(
        model.contains("the file is damaged") && model.contains("--reinstall omnipilot"),
        "{model}"
    );
    assert!(report.ends_with("1 of 10 checks failed\n"), "{report}");
    emu.handle.stop();
}

/// The scenario set: every scenario behavior's model and the classifier are checked; a
/// classifier cut in half fails naming the file, the others pass.
#[test]
fn doctor_checks_the_scenario_behaviors_and_the_classifier() {
    let emu = emulator();
    let dir = open_dir();
    let models = copied_models(
        dir.path(),
        &[
            "scenario_corridor_ann.json",
            "scenario_open_ann.json",
            "scenario_cluttered_ann.json",
            "avoid_ann.json",
            "avoid_ann_speed.json",
            "escape_ann.json",
            "escape_ann_speed.json",
        ],
    );
    let rf = std::fs::read(root().join("models/scenario_rf.json")).unwrap();
    std::fs::write(models.join("scenario_rf.json"), &rf[..rf.len() / 2]).unwrap();
    let text = std::fs::read_to_string(root().join("models/scenario.toml"))
        .unwrap()
        .replace(
            "world = \"../worlds/",
            &format!("world = \"{}/worlds/", root().display()),
        );
    let config = models.join("scenario.toml");
    std::fs::write(
        &config,
        format!(
            "{text}\n[camera]\ncalib = \"{}/calib/sim_omni_640x480/rig.toml\"\n",
            root().display()
        ),
    )
    .unwrap();
    let world = format!("sim:{}/worlds/course.toml", root().display());
    let o = doctor(
        &config,
        &format!("serial:{}", emu.slave_path),
        &["--camera", &world],
        &dir.path().join("out/run"),
    );
    let report = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{report}");
    // Avoid, the three scenario behaviors, the escape, then the classifier.
    assert_eq!(
        status_of(&report, "model"),
        ["ok", "ok", "ok", "ok", "ok", "FAIL"],
        "{report}"
    );
    let lines = check_lines(&report, "model").join("\n");
    assert!(
        lines.contains("scenario classifier") && lines.contains("scenario_rf.json"),
        "{lines}"
    );
    assert!(lines.contains("train scenario"), "{lines}");
    emu.handle.stop();
}
