//! Every shipped behavior set parses; mistakes are named.

use std::path::Path;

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
