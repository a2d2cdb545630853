//! Ground truth from the world geometry for the scripted teachers and the evaluator: what
//! the visual features estimate, computed exactly from the walls, boxes and markers instead
//! of from an image.
//!
//! - Corridor ([`corridor_truth`]): the corridor axis is the direction of the nearest wall
//!   segment (oriented along the robot's heading); the robot's lateral offset from the
//!   centre line (+ left) and heading relative to the axis (+ turned left) come from the free
//!   distances to both walls, measured by rays perpendicular to the axis. The conventions
//!   match the catalog's α and β (> 0 left of the axis / turned left).
//! - Homing ([`homing_truth`]): the goal of a marker pair is its midpoint, facing along
//!   u = rot(−90°)(red − green) (red on the left when facing the goal heading); αg, βg, ρg
//!   exactly as `perception::features::homing` defines them, from the true marker centres.
//! - Obstacles ([`safe_heading_truth`], [`min_range_m`]): the free lane direction θsafe and
//!   the nearest obstacle over a bearing interval, by ray casting with the catalog's
//!   definitions.

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::sim::world::{point_segment_distance, MarkerPair, World};

/// Where the robot is in a corridor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorridorTruth {
    /// Lateral offset from the centre line, + left of it (m).
    pub offset_left_m: f64,
    /// Heading relative to the axis, + turned left (rad, in (−π/2, π/2]).
    pub heading_rad: f64,
    /// Wall-to-wall width across the axis at the robot (m).
    pub width_m: f64,
    /// Direction of the axis in the world (rad).
    pub axis_rad: f64,
}

/// The corridor frame at `pose`, or `None` when a perpendicular ray finds no wall within
/// `max_width_m` (the robot is not in a corridor).
pub fn corridor_truth(world: &World, pose: &Pose2, max_width_m: f64) -> Option<CorridorTruth> {
    let p = pose.position();
    let nearest = world.walls().iter().min_by(|a, b| {
        point_segment_distance(p, a.a, a.b).total_cmp(&point_segment_distance(p, b.a, b.b))
    })?;
    let d = nearest.b - nearest.a;
    let mut axis_rad = d.y.atan2(d.x);
    if wrap_angle(pose.heading_rad - axis_rad).abs() > std::f64::consts::FRAC_PI_2 {
        axis_rad = wrap_angle(axis_rad + std::f64::consts::PI);
    }
    let left_m = world.raycast(p, axis_rad + std::f64::consts::FRAC_PI_2, max_width_m)?;
    let right_m = world.raycast(p, axis_rad - std::f64::consts::FRAC_PI_2, max_width_m)?;
    Some(CorridorTruth {
        offset_left_m: 0.5 * (right_m - left_m),
        heading_rad: wrap_angle(pose.heading_rad - axis_rad),
        width_m: left_m + right_m,
        axis_rad,
    })
}

/// The goal a marker pair defines (midpoint, heading u = rot(−90°)(red − green)).
pub fn marker_goal(pair: &MarkerPair) -> Pose2 {
    let m = (pair.red + pair.green) * 0.5;
    let d = pair.red - pair.green;
    Pose2::new(m.x, m.y, (-d.x).atan2(d.y))
}

/// The homing variables at `pose` for a marker pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingTruth {
    /// Distance robot centre → goal (m).
    pub rho_m: f64,
    /// Bearing of the goal in the robot frame (rad).
    pub alpha_g_rad: f64,
    /// Angle from the goal heading to the robot-to-goal line (rad).
    pub beta_g_rad: f64,
    /// The goal pose in the world.
    pub goal: Pose2,
}

pub fn homing_truth(pair: &MarkerPair, pose: &Pose2) -> HomingTruth {
    let goal = marker_goal(pair);
    let g = pose.inverse_transform_point(goal.position());
    let alpha = g.y.atan2(g.x);
    HomingTruth {
        rho_m: g.norm(),
        alpha_g_rad: alpha,
        beta_g_rad: wrap_angle(alpha - (goal.heading_rad - pose.heading_rad)),
        goal,
    }
}

/// The marker pair of `world` nearest to `pose` (by ρg), if the world has any.
pub fn nearest_marker_pair<'w>(world: &'w World, pose: &Pose2) -> Option<&'w MarkerPair> {
    world.markers().iter().min_by(|a, b| {
        homing_truth(a, pose)
            .rho_m
            .total_cmp(&homing_truth(b, pose).rho_m)
    })
}

/// Nearest obstacle over robot-frame bearings [lo, hi] (rad), rays every 0.5°, capped at
/// `cap_m`; measured from the robot centre.
pub fn min_range_m(
    world: &World,
    pose: &Pose2,
    lo_rad: f64,
    hi_rad: f64,
    cap_m: f64,
) -> (f64, f64) {
    let steps = (((hi_rad - lo_rad).to_degrees() / 0.5).round() as usize).max(1);
    let mut best = (cap_m, 0.0);
    for i in 0..=steps {
        let b = lo_rad + (hi_rad - lo_rad) * i as f64 / steps as f64;
        if let Some(d) = world.raycast(pose.position(), pose.heading_rad + b, cap_m) {
            if d < best.0 {
                best = (d, b);
            }
        }
    }
    best
}

/// Rays across a lane are at most this far apart, so no obstacle narrower than the lane
/// slips between them.
const LANE_RAY_SPACING_M: f64 = 0.05;

/// Lateral offsets of the rays sampling a lane of half-width `half_width_m`.
fn lane_offsets(half_width_m: f64) -> impl Iterator<Item = f64> {
    let n = (2.0 * half_width_m / LANE_RAY_SPACING_M).ceil().max(1.0) as usize;
    (0..=n).map(move |i| -half_width_m + 2.0 * half_width_m * i as f64 / n as f64)
}

/// Whether a lane of half-width `half_width_m` from the robot centre along robot bearing
/// `bearing_rad` is free for `length_m` (parallel rays ≤ 5 cm apart across it).
pub fn lane_free(
    world: &World,
    pose: &Pose2,
    bearing_rad: f64,
    half_width_m: f64,
    length_m: f64,
) -> bool {
    lane_free_length_m(world, pose, bearing_rad, half_width_m, length_m) >= length_m
}

/// Free length (capped at `cap_m`) of the lane of half-width `half_width_m` along robot
/// bearing `bearing_rad`: the nearest hit of its parallel rays.
pub fn lane_free_length_m(
    world: &World,
    pose: &Pose2,
    bearing_rad: f64,
    half_width_m: f64,
    cap_m: f64,
) -> f64 {
    let dir = pose.heading_rad + bearing_rad;
    let normal = Vec2::new(-dir.sin(), dir.cos());
    let p = pose.position();
    let mut free = cap_m;
    for o in lane_offsets(half_width_m) {
        if let Some(d) = world.raycast(p + normal * o, dir, free) {
            free = free.min(d);
        }
    }
    free
}

/// θsafe by the catalog's definition from the true geometry: the bearing in [−90°, 90°]
/// (1° steps) closest to the heading whose lane is free; ties go to `prefer_sign`'s side
/// (+1 left, −1 right). `None` when no lane is free.
pub fn safe_heading_truth(
    world: &World,
    pose: &Pose2,
    half_width_m: f64,
    length_m: f64,
    prefer_sign: f64,
) -> Option<f64> {
    let first = if prefer_sign < 0.0 { -1.0 } else { 1.0 };
    for deg in 0..=90 {
        for s in [first, -first] {
            let b = (s * deg as f64).to_radians();
            if lane_free(world, pose, b, half_width_m, length_m) {
                return Some(b);
            }
            if deg == 0 {
                break;
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corridor(width_m: f64) -> World {
        let h = width_m / 2.0;
        let text = format!(
            "name = \"c\"\n[[walls]]\npoints_m = [[0.0, {}], [20.0, {}], [20.0, {h}], [0.0, {h}]]\nclosed = true\n",
            -h, -h
        );
        World::from_toml_str(&text, "c.toml", "c").unwrap()
    }

    #[test]
    fn corridor_offset_and_heading_follow_the_conventions() {
        let w = corridor(2.4);
        let t = corridor_truth(&w, &Pose2::new(5.0, 0.3, 0.2), 5.0).unwrap();
        assert!((t.offset_left_m - 0.3).abs() < 1e-9, "{t:?}");
        assert!((t.heading_rad - 0.2).abs() < 1e-9);
        assert!((t.width_m - 2.4).abs() < 1e-9);
        // Facing west the axis flips: left is now −y.
        let t = corridor_truth(&w, &Pose2::new(5.0, 0.3, std::f64::consts::PI - 0.1), 5.0).unwrap();
        assert!((t.offset_left_m + 0.3).abs() < 1e-9, "{t:?}");
        assert!((t.heading_rad + 0.1).abs() < 1e-9, "{t:?}");
    }

    #[test]
    fn homing_variables_at_the_approach_line_and_off_it() {
        // Goal at the origin facing +x: red on the left (+y), green on the right.
        let pair = MarkerPair {
            name: "g".into(),
            red: Vec2::new(0.0, 0.5),
            green: Vec2::new(0.0, -0.5),
            radius_m: 0.1,
        };
        let g = marker_goal(&pair);
        assert!(g.x_m.abs() < 1e-12 && g.y_m.abs() < 1e-12 && g.heading_rad.abs() < 1e-12);
        // On the approach line, facing the goal: everything 0, ρ = 2.
        let t = homing_truth(&pair, &Pose2::new(-2.0, 0.0, 0.0));
        assert!(
            (t.rho_m - 2.0).abs() < 1e-12
                && t.alpha_g_rad.abs() < 1e-12
                && t.beta_g_rad.abs() < 1e-12
        );
        // 2 m left of the line at x = −2, facing +x: goal bearing −45°, and the
        // robot-to-goal line is rotated −45° from u: βg = −45°.
        let t = homing_truth(&pair, &Pose2::new(-2.0, 2.0, 0.0));
        assert!((t.alpha_g_rad + std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((t.beta_g_rad + std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        // Same place, facing the goal: α = 0, β unchanged (it does not depend on heading).
        let t = homing_truth(&pair, &Pose2::new(-2.0, 2.0, -std::f64::consts::FRAC_PI_4));
        assert!(
            t.alpha_g_rad.abs() < 1e-12
                && (t.beta_g_rad + std::f64::consts::FRAC_PI_4).abs() < 1e-12
        );
    }

    #[test]
    fn safe_heading_turns_away_from_a_wall_ahead() {
        let w = corridor(2.4);
        // Facing the east end wall 0.8 m away: straight is blocked, the lane must turn.
        let pose = Pose2::new(19.2, 0.0, 0.0);
        let b = safe_heading_truth(&w, &pose, 0.3, 1.0, 1.0);
        assert!(b.is_none_or(|b| b.abs() > 0.3), "{b:?}");
        // In the middle of the corridor facing along it: straight ahead is free.
        assert_eq!(
            safe_heading_truth(&w, &Pose2::new(5.0, 0.0, 0.0), 0.3, 1.0, 1.0),
            Some(0.0)
        );
        let (d, b) = min_range_m(&w, &Pose2::new(5.0, 0.0, 0.0), -1.6, 1.6, 5.0);
        assert!((d - 1.2).abs() < 0.01 && (b.abs() - std::f64::consts::FRAC_PI_2).abs() < 0.02);
    }
}
