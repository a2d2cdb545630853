//! The safety layer in the lockstep simulator: a robot commanded at full speed toward walls
//! and boxes never touches them with the layer on, and does touch them with it off (so the
//! test can fail). Ground truth is the simulator's footprint contact.

use std::path::Path;
use std::sync::Arc;

use omnipilot::config::Config;
use omnipilot::geom::Pose2;
use omnipilot::motion::Command;
use omnipilot::robot::state::RobotState;
use omnipilot::runtime::lockstep::Lockstep;
use omnipilot::sim::world::World;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A free pose (≥ 0.3 m clearance) facing the nearest obstacle, which lies within
/// `reach_m` so a straight drive at full speed reaches it.
fn pose_facing_obstacle(world: &World, rng: &mut ChaCha8Rng, reach_m: f64) -> Pose2 {
    let b = world.bounds();
    loop {
        let p = Pose2::new(
            rng.random_range(b.min.x..b.max.x),
            rng.random_range(b.min.y..b.max.y),
            0.0,
        );
        if world.footprint_clearance_m(&p) < 0.3 {
            continue;
        }
        // Nearest obstacle direction over 360 rays from the axle centre.
        let (mut best_dir, mut best_r) = (0.0, f64::INFINITY);
        for k in 0..360 {
            let dir = (k as f64).to_radians();
            if let Some(r) = world.raycast(p.position(), dir, reach_m) {
                if r < best_r {
                    (best_dir, best_r) = (dir, r);
                }
            }
        }
        let candidate = Pose2::new(p.x_m, p.y_m, best_dir + rng.random_range(-0.3..0.3));
        if best_r < reach_m && world.footprint_clearance_m(&candidate) >= 0.3 {
            return candidate;
        }
    }
}

struct Outcome {
    collisions: u32,
    min_clearance_m: f64,
}

fn drive_at(
    world: &Arc<World>,
    start: Pose2,
    config: &Config,
    cmd: Command,
    safety: bool,
    seed: u64,
) -> Outcome {
    let policy = move |_: &RobotState, _t: f64| cmd;
    let ls = Lockstep::new(config, world.clone(), start, policy, seed);
    let mut ls = if safety { ls } else { ls.without_safety() };
    let mut min_clearance_m = f64::INFINITY;
    ls.run_for(8.0, |t| {
        min_clearance_m = min_clearance_m.min(t.clearance_m)
    });
    Outcome {
        collisions: ls.robot().collisions(),
        min_clearance_m,
    }
}

fn check_worlds(config: &Config, v_m_s: f64, n_per_world: usize, w_max_rad_s: f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut n, mut touched_off) = (0, 0);
    for name in ["office.toml", "cluttered_room.toml"] {
        let world = Arc::new(World::load(root().join("worlds").join(name)).unwrap());
        for i in 0..n_per_world {
            let start = pose_facing_obstacle(&world, &mut rng, 0.9 * v_m_s * 8.0);
            let w = if w_max_rad_s > 0.0 {
                rng.random_range(-w_max_rad_s..w_max_rad_s)
            } else {
                0.0
            };
            let cmd = Command { v_m_s, w_rad_s: w };
            let on = drive_at(&world, start, config, cmd, true, i as u64);
            assert_eq!(
                on.collisions, 0,
                "{name} start {start:?} cmd {cmd:?}: touched with safety on"
            );
            assert!(
                on.min_clearance_m > 0.0,
                "{name} start {start:?}: clearance {}",
                on.min_clearance_m
            );
            let off = drive_at(&world, start, config, cmd, false, i as u64);
            n += 1;
            touched_off += (off.collisions > 0) as usize;
        }
    }
    // Without the layer (nearly) every one of these drives ends in a wall or a box.
    assert!(
        touched_off as f64 >= 0.9 * n as f64,
        "only {touched_off}/{n} touched with safety off"
    );
}

#[test]
fn full_speed_toward_obstacles_never_touches_with_safety_on() {
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    check_worlds(&config, config.limits.max_v_m_s, 100, 0.0);
}

#[test]
fn fast_arcs_toward_obstacles_never_touch_with_safety_on() {
    // 1.2 m/s on arcs: the braking bound matters (d/ts alone would ask for 0.6 m/s² at
    // 1.2 m/s, more than the configured 0.3 m/s² deceleration).
    let mut config = Config::load(&root().join("models/wander.toml")).unwrap();
    config.limits.max_v_m_s = 1.2;
    config.safety.max_v_m_s = 1.2;
    check_worlds(&config, 1.2, 25, 0.4);
}

/// Ten simulated minutes of the shipped wander (random heading perturbations on) in each
/// world, safety on: no contact, and the robot keeps moving (never 30 s within 0.3 m).
#[test]
fn the_wander_roams_for_ten_minutes_without_touching_anything() {
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    for name in ["office.toml", "cluttered_room.toml"] {
        let world = Arc::new(World::load(root().join("worlds").join(name)).unwrap());
        let start = world.starts()[0].pose;
        let controller = config.controller().expect("controller");
        let mut ls = Lockstep::new(&config, world.clone(), start, controller, 7);
        let (mut distance_m, mut last) = (0.0, start.position());
        let (mut anchor, mut anchor_t) = (start.position(), 0.0);
        let mut longest_stuck_s: f64 = 0.0;
        ls.run_for(600.0, |t| {
            distance_m += (t.pose.position() - last).norm();
            last = t.pose.position();
            if (t.pose.position() - anchor).norm() > 0.3 {
                (anchor, anchor_t) = (t.pose.position(), t.t_s);
            }
            longest_stuck_s = longest_stuck_s.max(t.t_s - anchor_t);
        });
        assert_eq!(ls.robot().collisions(), 0, "{name}");
        // Cruise is 0.3 m/s; turning and slowing take time, but most of it is driving.
        assert!(
            distance_m > 60.0,
            "{name}: only {distance_m:.1} m in 10 min"
        );
        assert!(
            longest_stuck_s < 30.0,
            "{name}: stuck for {longest_stuck_s:.1} s"
        );
    }
}
