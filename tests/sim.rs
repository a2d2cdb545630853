//! Simulator end to end: the shipped worlds, the `.map` importer, a robot driven into a
//! wall, sonar against independent ray casts, and determinism by seed.

use std::path::PathBuf;
use std::sync::Arc;

use omnipilot::geom::{Pose2, Vec2};
use omnipilot::robot::params::{FRONT_FROM_AXLE_M, SONAR_MAX_RANGE_M, SONAR_MOUNTS};
use omnipilot::sim::body::{BodyMotion, RobotBody, SonarEcho};
use omnipilot::sim::robot::{SimParams, SimRobot};
use omnipilot::sim::world::World;

fn worlds_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("worlds")
}

fn load(name: &str) -> Arc<World> {
    Arc::new(World::load(worlds_dir().join(name)).unwrap_or_else(|e| panic!("{name}: {e}")))
}

#[test]
fn every_shipped_world_loads_is_closed_and_has_free_starts() {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(worlds_dir()).unwrap() {
        let path = entry.unwrap().path();
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext != "toml" && ext != "map" {
            continue;
        }
        let world = World::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            !world.starts().is_empty(),
            "{}: no start pose",
            path.display()
        );
        for s in world.starts() {
            let c = world.footprint_clearance_m(&s.pose);
            assert!(
                c >= 0.3,
                "{} start {}: clearance {c} m < 0.3 m",
                path.display(),
                s.name
            );
            // Closed: from the start every one of 720 rays (0.5° apart) meets an obstacle
            // within 1 km, so there is no gap wider than the ray spacing in sight.
            for k in 0..720 {
                let a = k as f64 * std::f64::consts::TAU / 720.0;
                assert!(
                    world.raycast(s.pose.position(), a, 1000.0).is_some(),
                    "{} start {}: ray at {:.1}° escapes",
                    path.display(),
                    s.name,
                    a.to_degrees()
                );
            }
        }
        names.push(path.file_name().unwrap().to_string_lossy().into_owned());
    }
    names.sort();
    assert_eq!(
        names,
        [
            "clutter_dev_dense.toml",
            "clutter_dev_partitions.toml",
            "clutter_dev_partitions2.toml",
            "clutter_eval_dense.toml",
            "clutter_eval_mixed.toml",
            "clutter_eval_partitions.toml",
            "cluttered_eval.toml",
            "cluttered_room.toml",
            "corridor_dev.toml",
            "corridor_eval.toml",
            "corridor_straight.toml",
            "corridor_train.toml",
            "course.toml",
            "doors_eval_a.toml",
            "doors_eval_b.toml",
            "doors_train_a.toml",
            "doors_train_b.toml",
            "doors_train_c.toml",
            "homing_eval.toml",
            "homing_train.toml",
            "office.map",
            "office.toml",
            "scenario_eval_cluttered.toml",
            "scenario_eval_corridor.toml",
            "scenario_eval_open.toml",
            "scenario_train.toml"
        ]
    );
}

#[test]
fn shipped_toml_worlds_have_the_described_layout() {
    let office = load("office.toml");
    // Corridor 2 m wide: 1 m to each side from its centre line.
    let o = Vec2::new(1.5, 0.0);
    for dir in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
        assert!((office.raycast(o, dir, 5.0).unwrap() - 1.0).abs() < 1e-12);
    }
    // 20 m long: 1.5 m to the west end, 18.5 m to the east end (box at x 12.8 is off-axis).
    assert!((office.raycast(Vec2::new(1.5, 0.5), 0.0, 50.0).unwrap() - 18.5).abs() < 1e-12);
    assert_eq!(office.boxes().len(), 7);
    assert_eq!(office.floor().regions.len(), 3);
    let room = load("cluttered_room.toml");
    assert_eq!(room.boxes().len(), 9);
    // Box 1 (centre x 2.5, 0.6 m wide) shows its west face at x = 2.2.
    assert!((room.raycast(Vec2::new(0.5, 2.0), 0.0, 50.0).unwrap() - 1.7).abs() < 1e-12);
    let corridor = load("corridor_straight.toml");
    let up = corridor
        .raycast(Vec2::new(5.0, 0.0), std::f64::consts::FRAC_PI_2, 5.0)
        .unwrap();
    let down = corridor
        .raycast(Vec2::new(5.0, 0.0), -std::f64::consts::FRAC_PI_2, 5.0)
        .unwrap();
    assert!((up + down - 2.4).abs() < 1e-12);
}

#[test]
fn office_map_import_yields_its_walls_boxes_goals_and_markers() {
    let w = load("office.map");
    assert_eq!(w.walls().len(), 6);
    assert_eq!(w.boxes().len(), 2);
    assert_eq!(w.goals().len(), 2);
    assert_eq!(w.markers().len(), 2);
    let home = w.start("home").unwrap();
    assert!((home.x_m - 1.5).abs() < 1e-12 && (home.y_m - 3.0).abs() < 1e-12);
    let b = &w.boxes()[0];
    assert!((b.centre - Vec2::new(3.0, 1.5)).norm() < 1e-12);
    assert!((b.size_x_m - 0.6).abs() < 1e-12 && (b.size_y_m - 0.6).abs() < 1e-12);
    // Goal "dock" at (8.5, 1.5) facing +x: red 0.5 m to its left (+y), green to its right.
    let dock = w.markers().iter().find(|m| m.name == "dock").unwrap();
    assert!(
        (dock.red - Vec2::new(8.5, 2.0)).norm() < 1e-12
            && (dock.green - Vec2::new(8.5, 1.0)).norm() < 1e-12
    );
    // GoalWithHeading "window" at (7.5, 3.0) facing −x: its left is −y.
    let win = w.goal("window").unwrap();
    assert!((win.heading_rad.abs() - std::f64::consts::PI).abs() < 1e-12);
    let m = w.markers().iter().find(|m| m.name == "window").unwrap();
    assert!(
        (m.red - Vec2::new(7.5, 2.5)).norm() < 1e-9
            && (m.green - Vec2::new(7.5, 3.5)).norm() < 1e-9
    );
    assert_eq!(w.bounds().max, Vec2::new(10.0, 6.0));
}

#[test]
fn marker_pairs_of_goals_are_centred_and_red_is_on_the_left() {
    for name in ["office.toml", "cluttered_room.toml", "office.map"] {
        let w = load(name);
        let mut paired = 0;
        for m in w.markers() {
            let Some(goal) = w.goal(&m.name) else {
                continue;
            };
            paired += 1;
            let mid = (m.red + m.green) * 0.5;
            // Positions are written with 1 mm resolution in the TOML files.
            assert!(
                (mid - goal.position()).norm() < 2e-3,
                "{name} {}: midpoint {mid:?}",
                m.name
            );
            assert!(
                ((m.red - m.green).norm() - 1.0).abs() < 2e-3,
                "{name} {}: spacing",
                m.name
            );
            let left = Vec2::new(-goal.heading_rad.sin(), goal.heading_rad.cos());
            let forward = Vec2::new(goal.heading_rad.cos(), goal.heading_rad.sin());
            let red_dir = (m.red - m.green) * (1.0 / (m.red - m.green).norm());
            // Red lies to the left, the pair across the heading within 0.2°.
            assert!(
                red_dir.dot(left) > 0.99999,
                "{name} {}: red not on the left",
                m.name
            );
            assert!(red_dir.dot(forward).abs() < 0.2f64.to_radians().sin());
        }
        assert!(paired >= 1, "{name}: no goal with a marker pair");
    }
}

#[test]
fn bad_world_files_name_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(
        &p,
        "[[starts]]\nname = \"a\"\nx_m = 0.0\ny_m = 0.0\nheding_deg = 3.0\n",
    )
    .unwrap();
    let e = World::load(&p).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("heding_deg"), "{e}");
    let p = dir.path().join("bad.map");
    std::fs::write(&p, "2D-Map\nCairn: RobotHome 0 zero 0 \"\" ICON \"h\"\n").unwrap();
    let e = World::load(&p).unwrap_err().to_string();
    assert!(e.contains("line 2") && e.contains("zero"), "{e}");
    let e = World::load(dir.path().join("w.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot read") || e.contains(".toml"), "{e}");
}

#[test]
fn driving_into_a_wall_stalls_counts_one_collision_and_backs_away() {
    let world = load("corridor_straight.toml");
    // Facing the east end wall (x = 15 m) from 2 m: the front is 1.79 m from it.
    let mut r = SimRobot::new(world, Pose2::new(13.0, 0.0, 0.0), SimParams::default(), 5);
    r.command(BodyMotion::Twist {
        v_m_s: 0.4,
        w_rad_s: 0.0,
    });
    r.advance(8.0);
    let x_contact = r.pose().x_m;
    assert!(
        (x_contact + FRONT_FROM_AXLE_M - 15.0).abs() < 1e-6,
        "{:?}",
        r.pose()
    );
    assert!(r.clearance_m() < 1e-6);
    assert_eq!(r.stalled(), (true, true));
    assert_eq!(r.wheel_velocities_m_s(), (0.0, 0.0));
    assert_eq!(r.collisions(), 1);
    // Keep pushing: still one contact, still stalled, not an inch further.
    for _ in 0..20 {
        r.advance(0.1);
        assert_eq!(r.stalled(), (true, true));
    }
    assert_eq!(r.collisions(), 1);
    assert!(r.pose().x_m <= x_contact + 1e-6);
    // Back away: from rest, 1 s ramp to 0.3 m/s (0.15 m) then 1 s at 0.3 m/s: 0.45 m.
    r.command(BodyMotion::Twist {
        v_m_s: -0.3,
        w_rad_s: 0.0,
    });
    r.advance(2.0);
    assert_eq!(r.stalled(), (false, false));
    assert!(
        (x_contact - r.pose().x_m - 0.45).abs() < 1e-6,
        "{:?}",
        r.pose()
    );
    assert!((r.clearance_m() - 0.45).abs() < 1e-5, "{}", r.clearance_m());
    assert_eq!(r.collisions(), 1);
    let (l, rr) = r.wheel_velocities_m_s();
    assert!((l + 0.3).abs() < 1e-9 && (rr + 0.3).abs() < 1e-9);
    // Odometry is the truth relative to the start: x only, heading 0.
    let odo = r.odometry();
    assert!((odo.x_m - (r.pose().x_m - 13.0)).abs() < 1e-9 && odo.y_m.abs() < 1e-12);
}

/// Independent expected echo: the nearest obstacle anywhere in the 30° default cone, or
/// 5 m — the minimum over 3001 ray casts across the cone (0.01° apart: under 1 mm short at
/// 5 m) and over every wall end and box corner inside the cone, which rays can only approach.
fn expected_echo(world: &World, pose: &Pose2, index: usize) -> f64 {
    let m = SONAR_MOUNTS[index];
    let origin = pose.transform_point(Vec2::new(m.x_m, m.y_m));
    let axis = pose.heading_rad + m.heading_deg.to_radians();
    let half = 15f64.to_radians();
    let rays = (0..=3000)
        .filter_map(|k| {
            let off = (k as f64 / 3000.0 * 2.0 - 1.0) * half;
            world.raycast(origin, axis + off, SONAR_MAX_RANGE_M)
        })
        .fold(SONAR_MAX_RANGE_M, f64::min);
    let corners = world
        .walls()
        .iter()
        .flat_map(|w| [w.a, w.b])
        .chain(world.boxes().iter().flat_map(|b| b.corners()))
        .filter(|p| {
            let d = *p - origin;
            omnipilot::geom::wrap_angle(d.y.atan2(d.x) - axis).abs() <= half
        })
        .map(|p| (p - origin).norm())
        .fold(SONAR_MAX_RANGE_M, f64::min);
    rays.min(corners)
}

#[test]
fn sonar_in_the_office_hears_the_nearest_obstacle_in_each_cone_within_the_noise() {
    let world = load("office.toml");
    let mut poses: Vec<Pose2> = world.starts().iter().map(|s| s.pose).collect();
    poses.extend([
        Pose2::new(12.0, 0.3, 0.2),
        Pose2::new(4.5, 0.0, 1.4),
        Pose2::new(16.0, 3.0, -2.5),
    ]);
    for (n, pose) in poses.iter().enumerate() {
        assert!(world.footprint_clearance_m(pose) > 0.1, "pose {n}");
        let mut r = SimRobot::new(world.clone(), *pose, SimParams::default(), n as u64);
        // Eight firings of 40 ms cover every transducer once; the body stays at rest.
        r.advance(0.32);
        for (i, reading) in r.sonar_latest().iter().enumerate() {
            let got = reading.expect("every transducer fired").range_m;
            let expect = expected_echo(&world, pose, i);
            if expect >= SONAR_MAX_RANGE_M {
                assert_eq!(got, SONAR_MAX_RANGE_M, "pose {n} sonar {i}");
            } else {
                // 3σ with σ = 1 cm + 1 % of range (the default noise model).
                let tol = 3.0 * (0.01 + 0.01 * expect);
                assert!(
                    (got - expect).abs() <= tol,
                    "pose {n} sonar {i}: {got} vs {expect}"
                );
            }
        }
    }
}

fn scripted_run(seed: u64) -> (Vec<Pose2>, Vec<SonarEcho>, u32) {
    let world = load("office.toml");
    let start = world.start("room_a").unwrap();
    let mut r = SimRobot::new(
        world,
        start,
        SimParams {
            encoder_noise_frac: 0.01,
            ..Default::default()
        },
        seed,
    );
    let mut poses = Vec::new();
    let mut echoes = Vec::new();
    for k in 0..300 {
        // Wander: forward with a slowly alternating turn; it will meet walls and boxes.
        let w = if (k / 40) % 2 == 0 { 0.6 } else { -0.4 };
        r.command(BodyMotion::Twist {
            v_m_s: 0.5,
            w_rad_s: w,
        });
        r.advance(0.1);
        poses.push(r.pose());
        poses.push(r.odometry());
        r.drain_sonar(&mut echoes);
    }
    (poses, echoes, r.collisions())
}

#[test]
fn runs_are_deterministic_by_seed() {
    let a = scripted_run(42);
    let b = scripted_run(42);
    assert_eq!(a, b);
    assert_eq!(a.1.len(), 2 * 750, "30 s of firings, two per 40 ms");
    let c = scripted_run(43);
    assert_ne!(a.1, c.1, "a different seed draws different sonar noise");
}
