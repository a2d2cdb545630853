//! `omnipilot sim`: a simulated Pioneer served over ARCOS/TCP, as MobileSim and AMRISim do
//! on port 8101, so ARIA-style clients and `omnipilot run --robot tcp:…` can drive it.
//! One client at a time; a client that goes away leaves the robot standing.

use std::net::TcpListener;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;

use crate::sim::emulator::{Emulator, EmulatorOptions};
use crate::sim::robot::{SimParams, SimRobot};
use crate::sim::world::World;

/// Serves the world at `listen` until Ctrl-C or SIGTERM.
pub fn serve_tcp(
    world_path: &Path,
    listen: &str,
    start: Option<&str>,
    seed: u64,
) -> anyhow::Result<()> {
    let world = Arc::new(
        World::load(world_path)
            .with_context(|| format!("loading world {}", world_path.display()))?,
    );
    let start_pose = world
        .start_or_first(start)
        .map_err(|e| anyhow::anyhow!("--start: {e}"))?;
    let body = Arc::new(Mutex::new(SimRobot::new(
        world.clone(),
        start_pose,
        SimParams::default(),
        seed,
    )));
    let emulator = Emulator::new(body, EmulatorOptions::default());
    let listener = TcpListener::bind(listen).with_context(|| format!("listening on {listen}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let _signals = crate::signals::StopSignals::install(&stop)?;
    let handle = emulator.handle();
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
        }
        handle.stop();
    });
    eprintln!(
        "omnipilot sim: world {:?} ({}), ARCOS over TCP at {} — connect with `omnipilot run --robot tcp:{}` or an ARIA client (-rh HOST -rrtp PORT); Ctrl-C stops",
        world.name(),
        world_path.display(),
        listener.local_addr()?,
        listener.local_addr()?
    );
    emulator
        .serve_tcp(listener)
        .context("serving ARCOS over TCP")?;
    Ok(())
}
