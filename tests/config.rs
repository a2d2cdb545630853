//! Every shipped behavior set parses; mistakes are named.

use std::path::{Path, PathBuf};

use omnipilot::config::{Config, DEFAULT_CONFIG_TOML};

fn shipped_configs() -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .expect("models/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_shipped_config_parses_and_its_world_exists() {
    let configs = shipped_configs();
    assert!(!configs.is_empty(), "models/*.toml");
    for path in configs {
        let c = Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            c.sim.world.exists(),
            "{}: sim.world {} does not exist",
            path.display(),
            c.sim.world.display()
        );
        omnipilot::sim::world::World::load(&c.sim.world)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

#[test]
fn a_misspelt_key_in_a_shipped_config_is_named() {
    let text = DEFAULT_CONFIG_TOML.replace("stop_time_s", "stop_tme_s");
    let err = Config::from_toml_str(&text, "wander.toml", Path::new("models"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("wander.toml") && err.contains("safety") && err.contains("stop_tme_s"),
        "{err}"
    );
}

/// A corridor behavior set in `dir` whose model, world, robot and camera are given.
fn write_config(dir: &Path, model: &str, world: &str, connection: &str, camera: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = format!(
        "name = \"probe\"\n[robot]\nconnection = {connection:?}\n[sim]\nworld = {world:?}\n\
         [camera]\nsource = {camera:?}\ncalib = {calib:?}\n\
         [[behaviors]]\nkind = \"corridor\"\nmodel = {model:?}\n",
        calib = root.join("calib/sim_omni_640x480/rig.toml"),
    );
    let path = dir.join(format!(
        "probe{}.toml",
        std::fs::read_dir(dir).unwrap().count()
    ));
    std::fs::write(&path, text).unwrap();
    path
}

/// The probe: configs whose file is fine but which `run` refuses — a missing, a
/// directory or a wrong-kind model, a missing world, `v4l:/dev/null` — fail the checks of
/// `runtime::preflight` naming the config, the key and the cause; `tcp:` is refused as
/// the config loads; the shipped configs pass. `check-config` runs the same checks.
#[test]
fn check_config_makes_the_checks_run_makes() {
    use omnipilot::runtime::preflight::{check, Overrides};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let model = root.join("models/corridor_ann.json");
    let world = root.join("worlds/corridor_eval.toml");
    let (model, world) = (model.to_str().unwrap(), world.to_str().unwrap());
    let speed_model = root.join("models/avoid_ann_speed.json");
    let missing = dir.path().join("nope.json");
    let good = write_config(dir.path(), model, world, "sim", "auto");
    let c = Config::load(&good).unwrap();
    let p = check(&c, &Overrides::default()).unwrap();
    assert_eq!(p.camera, omnipilot::camera::spec::CameraSpec::Sim);
    for (model, world, camera, key, says) in [
        (
            missing.to_str().unwrap(),
            world,
            "auto",
            "behaviors",
            "nope.json",
        ),
        (
            dir.path().to_str().unwrap(),
            world,
            "auto",
            "behaviors",
            "model",
        ),
        (
            speed_model.to_str().unwrap(),
            world,
            "auto",
            "behaviors",
            "avoid_ann_speed.json",
        ),
        (
            model,
            "/nonexistent/world.toml",
            "auto",
            "sim.world",
            "/nonexistent/world.toml",
        ),
        (
            model,
            world,
            "v4l:/dev/null",
            "camera.source",
            "not a V4L2 device",
        ),
        (
            model,
            world,
            "v4l:/dev/video99",
            "camera.source",
            "/dev/video99",
        ),
        (
            model,
            world,
            "replay:/nonexistent.mcap",
            "camera.source",
            "/nonexistent.mcap",
        ),
    ] {
        let path = write_config(dir.path(), model, world, "sim", camera);
        let c = Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let err = check(&c, &Overrides::default()).unwrap_err().to_string();
        assert!(
            err.starts_with(&format!("{}: {key}: ", path.display())) && err.contains(says),
            "{model} {world} {camera}: {err}"
        );
    }
    // A robot at an endpoint: the camera `sim` needs the in-process simulator, the world
    // is not needed; a bad `--robot` override is named as such.
    let robot = write_config(
        dir.path(),
        model,
        "/nonexistent/world.toml",
        "tcp:localhost:8101",
        "sim",
    );
    let c = Config::load(&robot).unwrap();
    let err = check(&c, &Overrides::default()).unwrap_err().to_string();
    assert!(
        err.contains("camera.source") && err.contains("sim:WORLD"),
        "{err}"
    );
    let over = Overrides {
        robot: Some("tcp:"),
        camera: Some("none"),
        ..Overrides::default()
    };
    let err = check(&c, &over).unwrap_err().to_string();
    assert!(
        err.contains("--robot") && err.contains("HOST:PORT"),
        "{err}"
    );
    let err = Config::load(&write_config(dir.path(), model, world, "tcp:", "auto"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("robot.connection = \"tcp:\""), "{err}");
    // Teleoperating needs no models.
    let no_model = write_config(dir.path(), missing.to_str().unwrap(), world, "sim", "auto");
    let c = Config::load(&no_model).unwrap();
    check(
        &c,
        &Overrides {
            teleop: true,
            ..Overrides::default()
        },
    )
    .unwrap();

    for path in shipped_configs() {
        let c = Config::load(&path).unwrap();
        check(&c, &Overrides::default()).unwrap_or_else(|e| panic!("{e}"));
    }
    // The command: ok for a good file, the error for a bad one, exit status 1.
    let bad = write_config(dir.path(), model, world, "sim", "v4l:/dev/null");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .arg("check-config")
        .args([&good, &bad])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains(&format!("{}: ok (probe)", good.display())),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("{}: camera.source: v4l:/dev/null", bad.display())),
        "{stdout}"
    );
}
