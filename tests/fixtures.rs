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
