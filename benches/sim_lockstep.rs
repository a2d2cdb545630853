//! Lockstep simulator speed: kinematics, collisions, sonar, the sonar wander and the safety
//! layer, 60 simulated seconds per iteration in the office world. Criterion's throughput is
//! in simulated seconds per wall second, i.e. the real-time factor (goal ≥ 1000× on one core).

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use omnipilot::config::Config;
use omnipilot::motion::Command;
use omnipilot::runtime::lockstep::Lockstep;
use omnipilot::sim::world::World;

const SIM_SECONDS: f64 = 60.0;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(&root.join("models/wander.toml")).expect("shipped config");
    let world = Arc::new(World::load(root.join("worlds/office.toml")).expect("office world"));
    let start = world.starts()[0].pose;
    let mut g = c.benchmark_group("lockstep");
    g.throughput(Throughput::Elements(SIM_SECONDS as u64));
    g.sample_size(20);
    g.bench_function("wander_office_60s_with_safety", |b| {
        b.iter(|| {
            let mut ls = Lockstep::new(
                &config,
                world.clone(),
                start,
                config.controller().expect("controller"),
                1,
            );
            ls.run_for(SIM_SECONDS, |t| {
                black_box(t);
            });
            black_box(ls.robot().pose())
        })
    });
    g.bench_function("physics_and_sonar_only_60s", |b| {
        b.iter(|| {
            let policy = |_: &omnipilot::robot::state::RobotState, _t: f64| Command {
                v_m_s: 0.0,
                w_rad_s: 0.3,
            };
            let mut ls = Lockstep::new(&config, world.clone(), start, policy, 1).without_safety();
            ls.run_for(SIM_SECONDS, |t| {
                black_box(t);
            });
            black_box(ls.robot().pose())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
