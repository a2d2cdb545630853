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

/// The end of a thin partition passing a front corner (the contact found in a held-out
/// partition room, 2026-12): an end 3 cm ahead of a corner lies outside every beam cone,
/// and the transducers that saw it a moment earlier then report the wall behind it. The
/// layer must keep the end in the way until it is past. Starts put the end 0.45–0.9 m
/// ahead of the axle, level with a front corner (0.12–0.26 m to the side), and the robot
/// drives arcs of |κ| ≤ 1.5 /m at 0.1–0.4 m/s, turning toward the partition's side or not:
/// with the layer no start touches; without it most do.
#[test]
fn partition_ends_passing_a_front_corner_are_never_touched() {
    let text = r#"
name = "partition_end"
[bounds]
min_m = [-0.5, -0.5]
max_m = [10.5, 8.5]
[[walls]]
points_m = [[0.0, 0.0], [10.0, 0.0], [10.0, 8.0], [0.0, 8.0]]
closed = true
[[walls]]
points_m = [[5.0, 0.0], [5.0, 4.0]]
"#;
    let world = Arc::new(World::from_toml_str(text, "partition_end.toml", "end").unwrap());
    let end = omnipilot::geom::Vec2::new(5.0, 4.0);
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (mut n, mut touched_off) = (0, 0);
    while n < 60 {
        let ahead_m = rng.random_range(0.45..0.9);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let lateral_m = side * rng.random_range(0.12..0.26);
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        // The robot's pose that puts the end at (ahead, lateral) in its frame.
        let (s, c) = heading.sin_cos();
        let start = Pose2::new(
            end.x - c * ahead_m + s * lateral_m,
            end.y - s * ahead_m - c * lateral_m,
            heading,
        );
        if world.footprint_clearance_m(&start) < 0.2 {
            continue;
        }
        let v_m_s = rng.random_range(0.1..0.4);
        let kappa = rng.random_range(-1.5..1.5);
        let cmd = Command {
            v_m_s,
            w_rad_s: v_m_s * kappa,
        };
        let on = drive_at(&world, start, &config, cmd, true, n as u64);
        assert_eq!(
            on.collisions, 0,
            "start {start:?} cmd {cmd:?}: touched the end with safety on"
        );
        let off = drive_at(&world, start, &config, cmd, false, n as u64);
        touched_off += (off.collisions > 0) as usize;
        n += 1;
    }
    assert!(
        touched_off >= n / 2,
        "only {touched_off}/{n} touched with safety off: the starts do not test the corner"
    );
}
