//! How much of a world a free-roaming episode (`eval --task wander|avoid`) visits, and how
//! often it goes round in a loop — the two ways a behavior that never touches anything can
//! still fail a user: it keeps to a corner, or it circles (the thesis's loop failure in
//! narrow passages, §6.3, §7.1.1).
//!
//! - **Coverage**: the fraction of the free floor the robot's centre passed within
//!   [`COVERAGE_RADIUS_M`]. The free floor is a grid of [`FLOOR_CELL_M`] cells: the cells
//!   connected to the start (4-neighbours) whose centres are at least half a cell diagonal
//!   from every wall and box edge — so no step between two of them crosses a wall (both
//!   ends that far from a segment between them would need a step of at least a diagonal) —
//!   and not inside a box. Floor nearer an edge than that is left out of both counts.
//! - **Loops**: the robot is in a *place*: a [`LOOP_CELL_M`] cell and one of
//!   [`LOOP_HEADING_BINS`] heading sectors. A loop is counted when it comes back to a place
//!   it was in at most [`LOOP_WINDOW_S`] ago after travelling at least [`LOOP_MIN_PATH_M`]
//!   since (turning on the spot or dithering across a cell border is not a loop); the places
//!   seen so far are then forgotten, so one lap counts once however many places it repeats.

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::sim::world::World;

/// A floor cell counts as passed when the robot's centre came this close (m).
pub const COVERAGE_RADIUS_M: f64 = 0.5;
/// Side of the free-floor grid's cells (m).
pub const FLOOR_CELL_M: f64 = 0.1;
/// Side of a loop place's cell (m).
pub const LOOP_CELL_M: f64 = 0.5;
/// Heading sectors of a loop place (45° each).
pub const LOOP_HEADING_BINS: usize = 8;
/// A return to a place later than this is not a loop (s).
pub const LOOP_WINDOW_S: f64 = 60.0;
/// Path travelled between leaving a place and coming back for the return to be a loop (m).
pub const LOOP_MIN_PATH_M: f64 = 1.5;

/// Coverage and loops of one episode, fed one pose per tick.
pub struct CoverageTracker {
    origin: Vec2,
    cols: usize,
    rows: usize,
    /// Per floor cell: part of the free floor.
    free: Vec<bool>,
    passed: Vec<bool>,
    free_cells: usize,
    passed_cells: usize,
    loop_cols: usize,
    /// Per place: (epoch, time, path length) when the robot was last in it.
    places: Vec<(u32, f64, f64)>,
    epoch: u32,
    current_place: Option<usize>,
    path_m: f64,
    last: Option<Vec2>,
    loops: u32,
}

impl CoverageTracker {
    /// The free floor of `world` reachable from `start`.
    pub fn new(world: &World, start: &Pose2) -> Self {
        let b = world.bounds();
        let cols = (((b.max.x - b.min.x) / FLOOR_CELL_M).ceil() as usize).max(1);
        let rows = (((b.max.y - b.min.y) / FLOOR_CELL_M).ceil() as usize).max(1);
        let centre = |c: usize, r: usize| {
            Vec2::new(
                b.min.x + (c as f64 + 0.5) * FLOOR_CELL_M,
                b.min.y + (r as f64 + 0.5) * FLOOR_CELL_M,
            )
        };
        let min_clearance_m = 0.5 * FLOOR_CELL_M * std::f64::consts::SQRT_2;
        let open: Vec<bool> = (0..rows * cols)
            .map(|i| world.distance_to_obstacle_m(centre(i % cols, i / cols)) >= min_clearance_m)
            .collect();
        let mut free = vec![false; rows * cols];
        let start_cell = cell_of(start.position(), b.min, FLOOR_CELL_M, cols, rows);
        // The start may sit in a cell whose centre is near an edge: seed from the nearest
        // open cell around it.
        let seed = start_cell.and_then(|(c, r)| {
            let mut best: Option<(usize, f64)> = None;
            for dr in -2i64..=2 {
                for dc in -2i64..=2 {
                    let (cc, rr) = (c as i64 + dc, r as i64 + dr);
                    if cc < 0 || rr < 0 || cc >= cols as i64 || rr >= rows as i64 {
                        continue;
                    }
                    let i = rr as usize * cols + cc as usize;
                    let d = (centre(cc as usize, rr as usize) - start.position()).norm();
                    if open[i] && best.is_none_or(|(_, bd)| d < bd) {
                        best = Some((i, d));
                    }
                }
            }
            best.map(|(i, _)| i)
        });
        let mut stack: Vec<usize> = seed.into_iter().collect();
        for &i in &stack {
            free[i] = true;
        }
        while let Some(i) = stack.pop() {
            let (c, r) = (i % cols, i / cols);
            let neighbours = [
                (c > 0).then(|| i - 1),
                (c + 1 < cols).then(|| i + 1),
                (r > 0).then(|| i - cols),
                (r + 1 < rows).then(|| i + cols),
            ];
            for j in neighbours.into_iter().flatten() {
                if open[j] && !free[j] {
                    free[j] = true;
                    stack.push(j);
                }
            }
        }
        let free_cells = free.iter().filter(|&&f| f).count();
        let loop_cols = (((b.max.x - b.min.x) / LOOP_CELL_M).ceil() as usize).max(1);
        let loop_rows = (((b.max.y - b.min.y) / LOOP_CELL_M).ceil() as usize).max(1);
        Self {
            origin: b.min,
            cols,
            rows,
            free,
            passed: vec![false; rows * cols],
            free_cells,
            passed_cells: 0,
            loop_cols,
            places: vec![(u32::MAX, 0.0, 0.0); loop_cols * loop_rows * LOOP_HEADING_BINS],
            epoch: 0,
            current_place: None,
            path_m: 0.0,
            last: None,
            loops: 0,
        }
    }

    /// The robot's true pose at time `t_s`.
    pub fn add(&mut self, pose: &Pose2, t_s: f64) {
        let p = pose.position();
        if let Some(q) = self.last {
            self.path_m += (p - q).norm();
        }
        self.last = Some(p);
        self.mark_passed(p);
        self.visit_place(pose, t_s);
    }

    fn mark_passed(&mut self, p: Vec2) {
        let reach = (COVERAGE_RADIUS_M / FLOOR_CELL_M).ceil() as i64 + 1;
        let Some((c, r)) = cell_of(p, self.origin, FLOOR_CELL_M, self.cols, self.rows) else {
            return;
        };
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                let (cc, rr) = (c as i64 + dc, r as i64 + dr);
                if cc < 0 || rr < 0 || cc >= self.cols as i64 || rr >= self.rows as i64 {
                    continue;
                }
                let i = rr as usize * self.cols + cc as usize;
                if !self.free[i] || self.passed[i] {
                    continue;
                }
                let centre = Vec2::new(
                    self.origin.x + (cc as f64 + 0.5) * FLOOR_CELL_M,
                    self.origin.y + (rr as f64 + 0.5) * FLOOR_CELL_M,
                );
                if (centre - p).norm() <= COVERAGE_RADIUS_M {
                    self.passed[i] = true;
                    self.passed_cells += 1;
                }
            }
        }
    }

    fn visit_place(&mut self, pose: &Pose2, t_s: f64) {
        let loop_rows = self.places.len() / (self.loop_cols * LOOP_HEADING_BINS);
        let Some((c, r)) = cell_of(
            pose.position(),
            self.origin,
            LOOP_CELL_M,
            self.loop_cols,
            loop_rows,
        ) else {
            self.current_place = None;
            return;
        };
        let sector = 2.0 * std::f64::consts::PI / LOOP_HEADING_BINS as f64;
        let heading = wrap_angle(pose.heading_rad).rem_euclid(2.0 * std::f64::consts::PI);
        let bin = ((heading / sector) as usize).min(LOOP_HEADING_BINS - 1);
        let place = (r * self.loop_cols + c) * LOOP_HEADING_BINS + bin;
        if self.current_place != Some(place) {
            let (epoch, seen_s, seen_path_m) = self.places[place];
            if epoch == self.epoch
                && t_s - seen_s <= LOOP_WINDOW_S
                && self.path_m - seen_path_m >= LOOP_MIN_PATH_M
            {
                self.loops += 1;
                self.epoch += 1;
            }
            self.current_place = Some(place);
        }
        self.places[place] = (self.epoch, t_s, self.path_m);
    }

    /// Fraction of the free floor passed so far (0 for a world without free floor).
    pub fn coverage(&self) -> f64 {
        if self.free_cells == 0 {
            return 0.0;
        }
        self.passed_cells as f64 / self.free_cells as f64
    }

    /// Loops counted so far.
    pub fn loops(&self) -> u32 {
        self.loops
    }

    /// Area of the free floor (m²).
    pub fn free_floor_m2(&self) -> f64 {
        self.free_cells as f64 * FLOOR_CELL_M * FLOOR_CELL_M
    }
}

/// The cell of `p` on a grid of `side_m` cells from `origin`, if inside.
fn cell_of(p: Vec2, origin: Vec2, side_m: f64, cols: usize, rows: usize) -> Option<(usize, usize)> {
    let (c, r) = ((p.x - origin.x) / side_m, (p.y - origin.y) / side_m);
    (c >= 0.0 && r >= 0.0 && (c as usize) < cols && (r as usize) < rows)
        .then_some((c as usize, r as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed 4.06 m × 4.06 m room centred on the origin inside 6 m × 6 m bounds (walls off
    /// the 0.1 m cell centres' ties with the 0.0707 m margin),
    /// with one 1 m box in its +x +y quarter (0.73–1.73 m on both axes) when `with_box`.
    fn room(with_box: bool) -> World {
        let boxes = if with_box {
            "[[boxes]]\ncentre_m = [1.23, 1.23]\nsize_m = [1.0, 1.0]\n"
        } else {
            ""
        };
        let text = format!(
            "name = \"room\"\n\
             [bounds]\nmin_m = [-3.0, -3.0]\nmax_m = [3.0, 3.0]\n\
             [[walls]]\npoints_m = [[-2.03, -2.03], [2.03, -2.03], [2.03, 2.03], [-2.03, 2.03]]\n\
             closed = true\n\
             {boxes}\
             [[starts]]\nname = \"a\"\nx_m = 0.0\ny_m = 0.0\nheading_deg = 0.0\n"
        );
        World::from_toml_str(&text, "room.toml", "room").unwrap()
    }

    #[test]
    fn a_straight_pass_covers_the_band_of_its_radius_over_the_free_floor() {
        let world = room(false);
        let mut t = CoverageTracker::new(&world, &Pose2::new(0.0, 0.0, 0.0));
        // Free floor: the cells whose centres (±0.05, ±0.15, … m) are ≥ 0.0707 m inside the
        // walls at ±2.03 m: ±1.95 m is 0.08 m in, ±2.05 m outside: 40 × 40 cells.
        assert!(
            (t.free_floor_m2() - 16.0).abs() < 1e-9,
            "{}",
            t.free_floor_m2()
        );
        // Along y = 0 from wall to wall: the band |y| ≤ 0.5 m, 10 rows of the 40.
        for k in 0..=400 {
            let x = -1.95 + 3.9 * k as f64 / 400.0;
            t.add(&Pose2::new(x, 0.0, 0.0), 0.1 * k as f64);
        }
        assert!(
            (t.coverage() - 10.0 / 40.0).abs() < 1e-9,
            "{}",
            t.coverage()
        );
        assert_eq!(t.loops(), 0);
    }

    #[test]
    fn a_box_is_not_floor_and_the_floor_beyond_a_wall_is_not_reachable() {
        let open = CoverageTracker::new(&room(false), &Pose2::new(0.0, 0.0, 0.0));
        let boxed = CoverageTracker::new(&room(true), &Pose2::new(0.0, 0.0, 0.0));
        // Cell centres within 0.0707 m of the box or inside it: 0.75–1.75 m on both axes
        // (0.65 is 0.08 m from the edge at 0.73, 1.75 is 0.02 m from 1.73), 11 × 11 cells.
        let lost = open.free_floor_m2() - boxed.free_floor_m2();
        assert!((lost - 1.21).abs() < 1e-9, "{lost}");
        // The floor between the walls and the bounds is not reachable from inside: a start
        // out there sees only that ring: 60 × 60 cells less the 42 × 42 whose centres are
        // inside the walls or within the margin of them.
        let outside = CoverageTracker::new(&room(false), &Pose2::new(-2.5, -2.5, 0.0));
        let ring = 6.0 * 6.0 - 4.2 * 4.2;
        assert!(
            (outside.free_floor_m2() - ring).abs() < 1e-9,
            "{}",
            outside.free_floor_m2()
        );
        // A start beyond the bounds has no free floor at all.
        let lost = CoverageTracker::new(&room(false), &Pose2::new(50.0, 50.0, 0.0));
        assert_eq!(lost.free_floor_m2(), 0.0);
        assert_eq!(lost.coverage(), 0.0);
    }

    /// Drives a circle of `radius_m` at `v_m_s` for `duration_s` in 0.1 s ticks.
    fn circle_loops(radius_m: f64, v_m_s: f64, duration_s: f64) -> u32 {
        let world = room(false);
        let mut t = CoverageTracker::new(&world, &Pose2::new(0.0, 0.0, 0.0));
        let w = v_m_s / radius_m;
        let ticks = (duration_s / 0.1).round() as usize;
        for k in 0..=ticks {
            let s = 0.1 * k as f64;
            let a = w * s;
            // Counter-clockwise round (0, 0) from (radius, 0), heading tangent.
            let pose = Pose2::new(
                radius_m * a.cos(),
                radius_m * a.sin(),
                a + std::f64::consts::FRAC_PI_2,
            );
            t.add(&pose, s);
        }
        t.loops()
    }

    #[test]
    fn each_lap_of_a_circle_is_one_loop_and_a_lap_longer_than_the_window_none() {
        // r = 1 m at 0.3 m/s: a lap every 2π/0.3 = 20.9 s; in 100 s the start place is met
        // again after laps 1–4 (the fifth ends at 104.7 s).
        assert_eq!(circle_loops(1.0, 0.3, 100.0), 4);
        // r = 1.5 m at 0.12 m/s: a lap takes 78.5 s; less the ≈ 4 s spent in a 0.5 m place,
        // the robot is back ≈ 74 s after it left one, past the 60 s window.
        assert_eq!(circle_loops(1.5, 0.12, 240.0), 0);
        // The window counts from leaving: at 0.15 m/s (a 62.8 s lap, ≈ 3.3 s in a place) the
        // return comes ≈ 59.5 s after, inside it.
        assert!(circle_loops(1.5, 0.15, 200.0) > 0);
        // Turning on the spot passes every heading sector of one cell over and over, but
        // travels nowhere: no loop.
        let world = room(false);
        let mut t = CoverageTracker::new(&world, &Pose2::new(0.0, 0.0, 0.0));
        for k in 0..600 {
            t.add(&Pose2::new(0.3, 0.3, 0.5 * k as f64), 0.1 * k as f64);
        }
        assert_eq!(t.loops(), 0);
    }
}
