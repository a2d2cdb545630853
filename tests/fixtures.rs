//! Shipped files the integration tests load: the simulated rig's calibration and the worlds.

use std::path::PathBuf;

use omnipilot::omni::OmniRig;
use omnipilot::sim::world::World;

/// The simulated 640×480 omni rig shipped in `calib/`.
pub fn rig() -> OmniRig {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480");
    OmniRig::load(&dir.join("rig.toml")).expect("shipped rig loads")
}

/// A shipped world from `worlds/`.
pub fn world(name: &str) -> World {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("worlds")
        .join(name);
    World::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A simulated Pioneer at the first start of a shipped world, shared the way an emulator
/// serves it (`seed`: its sonar noise).
pub fn sim_body(
    world_file: &str,
    seed: u64,
) -> std::sync::Arc<std::sync::Mutex<omnipilot::sim::robot::SimRobot>> {
    let world = std::sync::Arc::new(world(world_file));
    let start = world.starts()[0].pose;
    std::sync::Arc::new(std::sync::Mutex::new(omnipilot::sim::robot::SimRobot::new(
        world,
        start,
        omnipilot::sim::robot::SimParams::default(),
        seed,
    )))
}

/// A run on the in-process simulator for `duration_s`: no status line, no recording, no
/// camera, no teleop, no live view, the behavior set deciding. Tests override what they
/// exercise (`RunOptions { record: true, ..run_options(dir, 5.0) }`).
pub fn run_options(out: &std::path::Path, duration_s: f64) -> omnipilot::runtime::run::RunOptions {
    omnipilot::runtime::run::RunOptions {
        out_dir: out.to_path_buf(),
        duration_s: Some(duration_s),
        robot: None,
        world: None,
        status_line: false,
        record: false,
        camera: None,
        teleop: None,
        live: None,
    }
}

/// The built binary, for CLI tests.
pub fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_omnipilot"))
}

/// The stdout of a command that must have succeeded; its exit status and both streams
/// in the panic message otherwise.
pub fn ok(out: std::process::Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}
