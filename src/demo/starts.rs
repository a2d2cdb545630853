//! Random start poses per task, by rejection sampling on the world geometry; deterministic
//! by the caller's RNG. Recording and evaluation use the same samplers (on different
//! worlds).
//!
//! - Corridor: a point where the corridor truth exists with a width in 1.7–3.1 m, moved
//!   across the axis to a lateral offset uniform within ±80 % of the free half width
//!   (half width − the P3-DX's 0.26 m turning radius), heading within ±60° of the axis,
//!   footprint clearance ≥ 5 cm, ≥ 6 m of corridor ahead along the axis, the same two
//!   walls 1.5 m behind and ahead (inside a corridor, not in the gap between the end of one
//!   and the side of another) and ≥ 0.8 m free along the heading (a start the robot can
//!   still turn out of at its turn-rate limit).
//! - Avoid / wander: anywhere with ≥ 0.3 m footprint clearance, any heading.
//! - Homing: 2–4 m in front of a marker pair's goal (bearing from the goal within ±60° of
//!   the reverse goal heading), heading at the goal ±45°, both markers in line of sight,
//!   footprint clearance ≥ 0.1 m.
//! - Course: the world's first start pose ± 0.2 m and ± 15°.

use rand::Rng;

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::sim::truth::{corridor_truth, marker_goal};
use crate::sim::world::{MarkerPair, World};
use crate::task::Task;

/// The P3-DX's swept radius about its centre (m), for the corridor offset range.
const ROBOT_RADIUS_M: f64 = 0.26;
const TRIES: usize = 20_000;

/// A start for `task` in `world`, or an error saying why none was found.
pub fn sample_start(task: Task, world: &World, rng: &mut impl Rng) -> Result<Pose2, String> {
    let found = match task {
        Task::Corridor => (0..TRIES).find_map(|_| corridor_start(world, rng)),
        Task::Scenario => return scenario_start(world, None, rng),
        Task::Avoid | Task::Wander | Task::Escape => (0..TRIES).find_map(|_| {
            let p = uniform_point(world, rng);
            let pose = Pose2::new(
                p.x,
                p.y,
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            (world.footprint_clearance_m(&pose) >= 0.3).then_some(pose)
        }),
        Task::Homing => {
            if world.markers().is_empty() {
                return Err(format!("world {} has no homing markers", world.name()));
            }
            (0..TRIES).find_map(|_| {
                let i = rng.random_range(0..world.markers().len());
                homing_start(world, &world.markers()[i], rng)
            })
        }
        Task::Course => {
            let s = world.start_or_first(None)?;
            (0..TRIES).find_map(|_| {
                let pose = Pose2::new(
                    s.x_m + rng.random_range(-0.2..0.2),
                    s.y_m + rng.random_range(-0.2..0.2),
                    s.heading_rad + rng.random_range(-15f64..15.0).to_radians(),
                );
                (world.footprint_clearance_m(&pose) >= 0.05).then_some(pose)
            })
        }
    };
    found.ok_or_else(|| {
        format!(
            "no {task} start found in world {} after {TRIES} tries",
            world.name()
        )
    })
}

/// A scenario start: a point of a `[[scenarios]]` region (of one with `label`, when given;
/// else of any region, each region equally likely) with ≥ 0.3 m footprint clearance, any
/// heading, enclosed (rays in 16 directions all hit an obstacle within 100 m).
pub fn scenario_start(
    world: &World,
    label: Option<crate::scenario::Scenario>,
    rng: &mut impl Rng,
) -> Result<Pose2, String> {
    let regions: Vec<_> = world
        .scenarios()
        .iter()
        .filter(|r| label.is_none_or(|l| r.label == l))
        .collect();
    if regions.is_empty() {
        return Err(match label {
            Some(l) => format!("world {} has no scenario region labelled {l}", world.name()),
            None => format!(
                "world {} has no [[scenarios]] regions (label a one-scenario world with --label)",
                world.name()
            ),
        });
    }
    (0..TRIES)
        .find_map(|_| {
            let r = regions[rng.random_range(0..regions.len())];
            let pose = Pose2::new(
                rng.random_range(r.min.x..=r.max.x),
                rng.random_range(r.min.y..=r.max.y),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            // The point's own label: a later region may cover it with another one.
            let labelled = world.scenario_at(pose.position()) == Some(r.label);
            let enclosed = (0..16).all(|k| {
                let dir = k as f64 * std::f64::consts::TAU / 16.0;
                world.raycast(pose.position(), dir, 100.0).is_some()
            });
            (labelled && enclosed && world.footprint_clearance_m(&pose) >= 0.3).then_some(pose)
        })
        .ok_or_else(|| {
            format!(
                "no scenario start found in world {} after {TRIES} tries",
                world.name()
            )
        })
}

fn uniform_point(world: &World, rng: &mut impl Rng) -> Vec2 {
    let b = world.bounds();
    Vec2::new(
        rng.random_range(b.min.x..b.max.x),
        rng.random_range(b.min.y..b.max.y),
    )
}

/// How far the walls of a corridor start must continue on both sides along the axis (m).
const CORRIDOR_START_WALLS_M: f64 = 1.5;

fn corridor_start(world: &World, rng: &mut impl Rng) -> Option<Pose2> {
    let p = uniform_point(world, rng);
    let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let c = corridor_truth(world, &Pose2::new(p.x, p.y, heading), 4.0)?;
    if !(1.7..=3.1).contains(&c.width_m) {
        return None;
    }
    let free_half = c.width_m / 2.0 - ROBOT_RADIUS_M;
    let target = rng.random_range(-0.8..=0.8) * free_half;
    let left = Vec2::new(-c.axis_rad.sin(), c.axis_rad.cos());
    let q = p + left * (target - c.offset_left_m);
    let pose = Pose2::new(
        q.x,
        q.y,
        wrap_angle(c.axis_rad + rng.random_range(-60f64..=60.0).to_radians()),
    );
    let check = corridor_truth(world, &pose, 4.0)?;
    let ahead = world.raycast(q, c.axis_rad, 6.0);
    // Inside a corridor, not in a gap between two: the same two walls continue at least
    // CORRIDOR_START_WALLS_M behind and ahead along the axis.
    let axis = Vec2::new(c.axis_rad.cos(), c.axis_rad.sin());
    let walls_continue = [-CORRIDOR_START_WALLS_M, CORRIDOR_START_WALLS_M]
        .iter()
        .all(|&s| {
            let p = q + axis * s;
            corridor_truth(world, &Pose2::new(p.x, p.y, c.axis_rad), 4.0)
                .is_some_and(|o| (o.width_m - c.width_m).abs() < 0.05)
        });
    (walls_continue
        && (check.width_m - c.width_m).abs() < 0.05
        && (check.offset_left_m - target).abs() < 0.05
        && ahead.is_none()
        && world.raycast(q, pose.heading_rad, 0.8).is_none()
        && world.footprint_clearance_m(&pose) >= 0.05)
        .then_some(pose)
}

fn homing_start(world: &World, pair: &MarkerPair, rng: &mut impl Rng) -> Option<Pose2> {
    let goal = marker_goal(pair);
    let rho = rng.random_range(2.0..=4.0);
    let dir =
        goal.heading_rad + std::f64::consts::PI + rng.random_range(-60f64..=60.0).to_radians();
    let p = goal.position() + Vec2::new(dir.cos(), dir.sin()) * rho;
    let to_goal = (goal.position() - p).y.atan2((goal.position() - p).x);
    let pose = Pose2::new(
        p.x,
        p.y,
        wrap_angle(to_goal + rng.random_range(-45f64..=45.0).to_radians()),
    );
    let seen = |m: Vec2| {
        let d = m - p;
        world.raycast(p, d.y.atan2(d.x), d.norm()).is_none()
    };
    (seen(pair.red) && seen(pair.green) && world.footprint_clearance_m(&pose) >= 0.1)
        .then_some(pose)
}
