//! The safety layer's short memory of sonar echoes, so that an obstacle it has seen stays
//! in its way after the obstacle has left every beam cone.
//!
//! The ring of sixteen cones leaves blind spots beside the body: a partition end 3 cm
//! ahead of a front corner lies outside the ±15° cones of the −30° and −50° transducers
//! alike, and their next readings then report the wall behind it. A layer that only knew
//! each transducer's latest echo forgot such a point and drove into it (held-out partition
//! room, 2026-12). So every echo is kept as points in the odometry frame, spread along its
//! arc (the sonar reports the nearest reflector *somewhere* in its cone: every
//! [`ARC_STEP_DEG`] of the arc is a possible obstacle), and the layer checks the motion
//! against ([`EchoMemory::points_in_robot_frame`]):
//!
//! - the arc of every transducer's latest echo while it is fresh (what the layer always
//!   did), and
//! - every older point that lies outside the cones of all transducers with a fresh
//!   reading: where no beam looks now, the memory is all there is. Inside a watched cone
//!   the fresh arc already stands for the nearest reflector, and old points there would
//!   only pile up the arcs' phantom ends around a robot turning among obstacles.
//!
//! A point is forgotten when
//!
//! - a newer reading whose cone holds it reports a range clearly beyond it
//!   ([`ERASE_MARGIN_M`] + [`ERASE_FRACTION`] of the range; σ of a P3-DX sonar is about
//!   1 cm + 1 %): that beam saw free space where the point was (the arc of a transducer's
//!   own latest echo is never erased by another's);
//! - the robot has moved more than [`MAX_TRAVEL_M`] or turned more than [`MAX_TURN_DEG`]
//!   since the echo: odometry drifts about 2 % of the travel, so after 1 m a point is 2 cm
//!   off, within the layer's 3 cm smallest margin;
//! - it is older than [`MAX_AGE_S`], which bounds how long a blind spot holds the robot
//!   for an obstacle that went away unseen;
//! - it is not of a latest echo and lies more than [`MAX_RANGE_M`] from the robot, beyond
//!   the blind spots (this keeps the memory small: the layer runs every 100 ms, and the
//!   simulator runs it for every simulated tick).
//!
//! A transducer's new reading supersedes its own points heard from (nearly) the same pose
//! ([`SUPERSEDE_M`], [`SUPERSEDE_TURN_DEG`]), so a robot standing still does not fill the
//! memory. The memory holds [`CAPACITY`] points in a fixed array (nothing is allocated per
//! tick); when it is full the point farthest from the robot gives way, since the near ones
//! are those the blind spots hide. Every step is linear in the points held.

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::robot::params::{SONAR_COUNT, SONAR_MOUNTS};
use crate::robot::state::{RobotState, SonarReading};

/// Points the memory holds at most.
pub const CAPACITY: usize = 640;
/// Spacing of the points along an echo's arc (deg).
pub const ARC_STEP_DEG: f64 = 5.0;
/// A newer reading erases a point in its cone only when the point is closer than its range
/// by at least this much plus [`ERASE_FRACTION`] of the range (m).
pub const ERASE_MARGIN_M: f64 = 0.05;
pub const ERASE_FRACTION: f64 = 0.03;
/// Travel (m) and turn (deg) since an echo after which its points are dropped.
pub const MAX_TRAVEL_M: f64 = 1.0;
pub const MAX_TURN_DEG: f64 = 90.0;
/// Distance from the robot beyond which a point that is not of a latest echo is dropped
/// (m): the blind spots the memory is for lie within half a metre of the body, and a point
/// farther away comes back into some cone before the robot can reach it.
pub const MAX_RANGE_M: f64 = 1.0;
/// Age after which a point is dropped whatever else happened (s).
pub const MAX_AGE_S: f64 = 10.0;
/// A transducer's new reading supersedes its points heard from within this distance (m)
/// and turn (deg) of where it is heard from.
pub const SUPERSEDE_M: f64 = 0.02;
pub const SUPERSEDE_TURN_DEG: f64 = 1.0;
/// The ends of an arc lie on its cone's edges; a later reading from the same pose must
/// count them inside despite rounding.
const EDGE_TOLERANCE_RAD: f64 = 1e-9;
/// Most points one echo spreads along its arc (a cone up to ±40°).
const MAX_ARC_POINTS: usize = 17;

#[derive(Debug, Clone, Copy, Default)]
struct Remembered {
    /// The point, in the odometry frame.
    point: Vec2,
    /// The robot's odometry pose when the point was last seen.
    seen_from: Pose2,
    seen_s: f64,
    /// The transducer whose echo it is.
    transducer: usize,
}

/// Echo points remembered across ticks; see the module docs.
#[derive(Debug, Clone)]
pub struct EchoMemory {
    points: [Remembered; CAPACITY],
    len: usize,
    /// The last reading of each transducer taken in: a reading that differs from it in
    /// stamp, range or pose is a new one.
    last: [SonarReading; SONAR_COUNT],
}

impl Default for EchoMemory {
    fn default() -> Self {
        Self {
            points: [Remembered::default(); CAPACITY],
            len: 0,
            last: [SonarReading::default(); SONAR_COUNT],
        }
    }
}

impl EchoMemory {
    /// Points remembered now.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Takes in every reading of `state` that differs from the last one taken in from its
    /// transducer (and is not from the future), then drops the points that have expired at
    /// `now_s` for the robot's pose. `cone_half_rad` is the half-angle of a beam cone.
    pub fn update(&mut self, state: &RobotState, now_s: f64, cone_half_rad: f64) {
        for (i, (r, mount)) in state.sonar.iter().zip(&SONAR_MOUNTS).enumerate() {
            if *r == self.last[i] || !r.stamp_s.is_finite() || r.stamp_s > now_s {
                continue;
            }
            self.last[i] = *r;
            self.drop_superseded(i, &r.odom_from_robot);
            let origin = r.odom_from_robot.transform_point(mount.position());
            let axis_rad = r.odom_from_robot.heading_rad + mount.heading_rad();
            self.erase_inside(origin, axis_rad, cone_half_rad, r.range_m);
            if r.has_echo() {
                let n = arc_points(cone_half_rad);
                for k in 0..n {
                    let a = axis_rad + cone_half_rad * (2.0 * k as f64 / (n - 1) as f64 - 1.0);
                    let p = origin + Vec2::new(a.cos(), a.sin()) * r.range_m;
                    let new = Remembered {
                        point: p,
                        seen_from: r.odom_from_robot,
                        seen_s: r.stamp_s,
                        transducer: i,
                    };
                    self.remember(new, &state.odom_from_robot);
                }
            }
        }
        self.expire(&state.odom_from_robot, now_s);
    }

    /// The points the layer checks a motion against, in the frame of the robot of `state`:
    /// the arcs of the latest echoes no older than `max_age_s` at `now_s`, and the older
    /// points outside the cones (half-angle `cone_half_rad`) of every transducer with such
    /// an echo (see the module docs).
    pub fn points_in_robot_frame<'a>(
        &'a self,
        state: &'a RobotState,
        now_s: f64,
        max_age_s: f64,
        cone_half_rad: f64,
    ) -> impl Iterator<Item = Vec2> + 'a {
        let fresh: [bool; SONAR_COUNT] =
            std::array::from_fn(|i| now_s - state.sonar[i].stamp_s <= max_age_s);
        let (sin_h, cos_h) = cone_half_rad.sin_cos();
        // Each watched cone as (origin, axis direction) in the robot frame.
        let cones: [(Vec2, Vec2); SONAR_COUNT] = std::array::from_fn(|i| {
            let m = SONAR_MOUNTS[i];
            let (s, c) = m.heading_rad().sin_cos();
            (m.position(), Vec2::new(c, s))
        });
        let watched = move |p: Vec2| {
            cones.iter().zip(fresh).any(|(&(origin, axis), fresh)| {
                let d = p - origin;
                let along = d.dot(axis);
                fresh && along >= 0.0 && axis.cross(d).abs() * cos_h <= along * sin_h
            })
        };
        self.points[..self.len].iter().filter_map(move |m| {
            let p = state.odom_from_robot.inverse_transform_point(m.point);
            let latest = m.seen_s == state.sonar[m.transducer].stamp_s;
            let use_it = if latest && fresh[m.transducer] {
                true
            } else {
                !watched(p)
            };
            use_it.then_some(p)
        })
    }

    /// Drops the points a reading of `range_m` from `origin` along `axis_rad` saw through.
    fn erase_inside(&mut self, origin: Vec2, axis_rad: f64, half_rad: f64, range_m: f64) {
        let clear_to_m = range_m - ERASE_MARGIN_M - ERASE_FRACTION * range_m;
        if clear_to_m <= 0.0 {
            return;
        }
        let axis = Vec2::new(axis_rad.cos(), axis_rad.sin());
        let (sin_h, cos_h) = (half_rad + EDGE_TOLERANCE_RAD).sin_cos();
        let mut i = 0;
        while i < self.len {
            let m = &self.points[i];
            let d = m.point - origin;
            // The arc of another transducer's latest echo stays whole, as the layer always
            // checked it: a reading that misses a reflector (a real sonar does, at grazing
            // incidence) must not take away what its neighbour heard.
            let latest = m.seen_s == self.last[m.transducer].stamp_s;
            let along = d.dot(axis);
            let inside = !latest
                && along >= 0.0
                && axis.cross(d).abs() * cos_h <= along * sin_h
                && d.norm() < clear_to_m;
            if inside {
                self.len -= 1;
                self.points[i] = self.points[self.len];
            } else {
                i += 1;
            }
        }
    }

    /// Drops the points transducer `i` heard from (nearly) the pose `from`: its new reading
    /// from there supersedes them.
    fn drop_superseded(&mut self, i: usize, from: &Pose2) {
        let max_turn_rad = SUPERSEDE_TURN_DEG.to_radians();
        let mut k = 0;
        while k < self.len {
            let m = &self.points[k];
            let same_place = m.transducer == i
                && (m.seen_from.position() - from.position()).norm() <= SUPERSEDE_M
                && wrap_angle(m.seen_from.heading_rad - from.heading_rad).abs() <= max_turn_rad;
            if same_place {
                self.len -= 1;
                self.points[k] = self.points[self.len];
            } else {
                k += 1;
            }
        }
    }

    fn remember(&mut self, new: Remembered, robot_now: &Pose2) {
        if self.len < CAPACITY {
            self.points[self.len] = new;
            self.len += 1;
            return;
        }
        let here = robot_now.position();
        let (far, far_m) = self.points[..self.len]
            .iter()
            .enumerate()
            .map(|(i, m)| (i, (m.point - here).norm()))
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        if (new.point - here).norm() < far_m {
            self.points[far] = new;
        }
    }

    fn expire(&mut self, robot_now: &Pose2, now_s: f64) {
        let max_turn_rad = MAX_TURN_DEG.to_radians();
        let mut i = 0;
        while i < self.len {
            let m = &self.points[i];
            let travel_m = (robot_now.position() - m.seen_from.position()).norm();
            let turn_rad = wrap_angle(robot_now.heading_rad - m.seen_from.heading_rad).abs();
            let age_s = now_s - m.seen_s;
            let latest = m.seen_s == self.last[m.transducer].stamp_s;
            let far = !latest && (m.point - robot_now.position()).norm() > MAX_RANGE_M;
            if far || travel_m > MAX_TRAVEL_M || turn_rad > max_turn_rad || !(age_s <= MAX_AGE_S) {
                self.len -= 1;
                self.points[i] = self.points[self.len];
            } else {
                i += 1;
            }
        }
    }
}

/// Points along the arc of a cone of half-angle `half_rad`, edges included, at most
/// [`ARC_STEP_DEG`] apart.
pub fn arc_points(half_rad: f64) -> usize {
    let n = (2.0 * half_rad.to_degrees() / ARC_STEP_DEG).ceil() as usize + 1;
    n.clamp(3, MAX_ARC_POINTS)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HALF: f64 = 15.0 * std::f64::consts::PI / 180.0;

    fn at(x: f64, y: f64, heading_deg: f64) -> RobotState {
        RobotState {
            odom_from_robot: Pose2::new(x, y, heading_deg.to_radians()),
            ..RobotState::default()
        }
    }

    /// The points of transducer `i`'s echo of `range_m`, computed apart from the memory.
    fn expected_arc(state: &RobotState, i: usize, range_m: f64) -> Vec<Vec2> {
        let m = SONAR_MOUNTS[i];
        (0..7)
            .map(|k| {
                let a = m.heading_rad() + (-15.0 + 5.0 * k as f64).to_radians();
                let p = m.position() + Vec2::new(a.cos(), a.sin()) * range_m;
                state.odom_from_robot.transform_point(p)
            })
            .collect()
    }

    #[test]
    fn an_echo_becomes_its_arc_every_5_degrees() {
        assert_eq!(arc_points(HALF), 7);
        let mut mem = EchoMemory::default();
        let mut s = at(1.0, 2.0, 30.0);
        s.record_sonar(3, 0.8, 0.0);
        mem.update(&s, 0.0, HALF);
        let got: Vec<Vec2> = mem.points[..mem.len].iter().map(|m| m.point).collect();
        let want = expected_arc(&s, 3, 0.8);
        assert_eq!(got.len(), 7);
        for (g, w) in got.iter().zip(&want) {
            assert!((*g - *w).norm() < 1e-12, "{g:?} vs {w:?}");
        }
        // The same reading again (same stamp) is not taken in twice; a new one at the same
        // place refreshes the points instead of adding.
        mem.update(&s, 0.1, HALF);
        s.record_sonar(3, 0.8, 0.3);
        mem.update(&s, 0.3, HALF);
        assert_eq!(mem.len(), 7);
        assert!(mem.points[..mem.len].iter().all(|m| m.seen_s == 0.3));
    }

    #[test]
    fn a_point_outside_every_later_cone_is_kept_until_travel_turn_or_age() {
        let mut mem = EchoMemory::default();
        let mut s = at(0.0, 0.0, 0.0);
        s.record_sonar(3, 0.5, 0.0);
        mem.update(&s, 0.0, HALF);
        let n = mem.len();
        // The robot turns 60° left: transducer 3 now reads nothing in a cone that no
        // longer holds the old points, so they stay.
        s.odom_from_robot = Pose2::new(0.0, 0.0, 60f64.to_radians());
        s.record_sonar(3, 5.0, 1.0);
        mem.update(&s, 1.0, HALF);
        assert_eq!(mem.len(), n);
        // In the new frame they are where geometry puts them, and the layer checks them:
        // no fresh cone watches where they are.
        let first = mem
            .points_in_robot_frame(&s, 1.0, 1.0, HALF)
            .next()
            .unwrap();
        assert_eq!(mem.points_in_robot_frame(&s, 1.0, 1.0, HALF).count(), n);
        let seen = Pose2::new(0.0, 0.0, 0.0).transform_point(
            SONAR_MOUNTS[3].position()
                + Vec2::new(
                    (SONAR_MOUNTS[3].heading_rad() - HALF).cos(),
                    (SONAR_MOUNTS[3].heading_rad() - HALF).sin(),
                ) * 0.5,
        );
        let want = s.odom_from_robot.inverse_transform_point(seen);
        assert!((first - want).norm() < 1e-12);
        // Turning past 90° from where they were seen drops them.
        s.odom_from_robot = Pose2::new(0.0, 0.0, 91f64.to_radians());
        mem.update(&s, 1.1, HALF);
        assert!(mem.is_empty());
        // So does travelling more than 1 m…
        s.odom_from_robot = Pose2::new(0.0, 0.0, 0.0);
        s.record_sonar(3, 0.5, 2.0);
        mem.update(&s, 2.0, HALF);
        s.odom_from_robot = Pose2::new(0.99, 0.0, 0.0);
        mem.update(&s, 2.1, HALF);
        assert_eq!(mem.len(), n);
        s.odom_from_robot = Pose2::new(1.01, 0.0, 0.0);
        mem.update(&s, 2.2, HALF);
        assert!(mem.is_empty());
        // …and waiting more than 10 s.
        s.odom_from_robot = Pose2::new(0.0, 0.0, 0.0);
        s.record_sonar(3, 0.5, 3.0);
        mem.update(&s, 3.0, HALF);
        mem.update(&s, 13.0, HALF);
        assert_eq!(mem.len(), n);
        mem.update(&s, 13.01, HALF);
        assert!(mem.is_empty());
    }

    /// Whether `p` (odometry frame) lies in transducer `i`'s cone for the robot at `state`,
    /// nearer than `within_m` to its origin: computed with angles, apart from the memory.
    fn in_cone(state: &RobotState, i: usize, p: Vec2, within_m: f64) -> bool {
        let m = SONAR_MOUNTS[i];
        let o = state.odom_from_robot.transform_point(m.position());
        let d = p - o;
        let axis = state.odom_from_robot.heading_rad + m.heading_rad();
        d.norm() < within_m && wrap_angle(d.y.atan2(d.x) - axis).abs() <= HALF
    }

    fn held(mem: &EchoMemory) -> Vec<Vec2> {
        mem.points[..mem.len].iter().map(|m| m.point).collect()
    }

    fn same_points(got: &[Vec2], want: &[Vec2]) {
        for w in want {
            assert!(
                got.iter().any(|g| (*g - *w).norm() < 1e-9),
                "{w:?} missing from {got:?}"
            );
        }
        assert_eq!(got.len(), want.len(), "{got:?}");
    }

    #[test]
    fn a_longer_reading_through_a_point_erases_it_a_nearer_one_does_not() {
        let mut mem = EchoMemory::default();
        let mut s = at(0.0, 0.0, 0.0);
        // Transducer 5 (−30°) hears 0.5 m; then the robot turns 40° right and it hears
        // nothing in a cone that no longer holds its old arc: the arc stays, no longer the
        // latest echo.
        s.record_sonar(5, 0.5, 0.0);
        mem.update(&s, 0.0, HALF);
        let arc5 = expected_arc(&s, 5, 0.5);
        s.odom_from_robot = Pose2::new(0.0, 0.0, -40f64.to_radians());
        s.record_sonar(5, 5.0, 0.1);
        mem.update(&s, 0.1, HALF);
        same_points(&held(&mem), &arc5);
        // Transducer 4 (now at −50°) hears 0.4 m: nearer than the old points, which stay.
        s.record_sonar(4, 0.4, 0.2);
        mem.update(&s, 0.2, HALF);
        let arc4 = expected_arc(&s, 4, 0.4);
        same_points(&held(&mem), &[arc5.clone(), arc4].concat());
        // Then 2 m: its own old arc and the old points inside its cone are gone.
        s.record_sonar(4, 2.0, 0.3);
        mem.update(&s, 0.3, HALF);
        let clear_m = 2.0 - ERASE_MARGIN_M - ERASE_FRACTION * 2.0;
        let mut want: Vec<Vec2> = arc5
            .iter()
            .copied()
            .filter(|p| !in_cone(&s, 4, *p, clear_m))
            .collect();
        assert!(want.len() < 7, "the cone must erase some of the old arc");
        want.extend(expected_arc(&s, 4, 2.0));
        same_points(&held(&mem), &want);
    }

    #[test]
    fn far_points_stay_only_while_they_are_a_latest_echo() {
        let mut mem = EchoMemory::default();
        let mut s = at(0.0, 0.0, 0.0);
        s.record_sonar(3, 1.5, 0.0);
        mem.update(&s, 0.0, HALF);
        assert_eq!(mem.len(), 7, "a latest echo is kept at any range");
        // Turned 60° left, transducer 3 hears nothing in a cone away from the old arc: the
        // arc is no longer the latest and lies 1.5 m off: dropped. A nearer one stays.
        s.record_sonar(5, 0.6, 0.0);
        mem.update(&s, 0.0, HALF);
        s.odom_from_robot = Pose2::new(0.0, 0.0, 60f64.to_radians());
        s.record_sonar(3, 5.0, 0.1);
        s.record_sonar(5, 5.0, 0.1);
        mem.update(&s, 0.1, HALF);
        let arc5 = expected_arc(&at(0.0, 0.0, 0.0), 5, 0.6);
        same_points(&held(&mem), &arc5);
    }

    #[test]
    fn a_full_memory_lets_the_farthest_point_go() {
        let mut mem = EchoMemory::default();
        let here = Pose2::default();
        let at = |x: f64, y: f64| Remembered {
            point: Vec2::new(x, y),
            seen_from: here,
            seen_s: 0.0,
            transducer: 3,
        };
        for i in 0..CAPACITY {
            mem.remember(at(1.0 + 0.03 * i as f64, 0.0), &here);
        }
        assert_eq!(mem.len(), CAPACITY);
        mem.remember(at(0.0, 0.5), &here);
        assert_eq!(mem.len(), CAPACITY);
        let farthest = 1.0 + 0.03 * (CAPACITY - 1) as f64;
        let pts: Vec<Vec2> = mem.points[..mem.len].iter().map(|m| m.point).collect();
        assert!(pts
            .iter()
            .any(|p| (*p - Vec2::new(0.0, 0.5)).norm() < 1e-12));
        assert!(!pts.iter().any(|p| (p.x - farthest).abs() < 1e-9));
        // A point farther than all held is not taken.
        mem.remember(at(100.0, 0.0), &here);
        assert!(!mem.points[..mem.len].iter().any(|m| m.point.x > 99.0));
    }

    /// What the layer checks: the latest fresh arcs, and old points only where no fresh
    /// cone looks.
    #[test]
    fn old_points_count_only_outside_the_watched_cones() {
        let mut mem = EchoMemory::default();
        let mut s = at(0.0, 0.0, 0.0);
        // Transducer 3 (10°) hears 0.6 m, transducer 5 (−30°) 0.4 m.
        s.record_sonar(3, 0.6, 0.0);
        s.record_sonar(5, 0.4, 0.0);
        mem.update(&s, 0.0, HALF);
        let (arc3, arc5) = (expected_arc(&s, 3, 0.6), expected_arc(&s, 5, 0.4));
        let checked = |mem: &EchoMemory, s: &RobotState, now_s: f64| -> Vec<Vec2> {
            mem.points_in_robot_frame(s, now_s, 1.0, HALF)
                .map(|p| s.odom_from_robot.transform_point(p))
                .collect()
        };
        same_points(
            &checked(&mem, &s, 0.0),
            &[arc3.clone(), arc5.clone()].concat(),
        );
        // 1.5 s later both are stale and nothing is fresh: every old point lies where no
        // fresh cone looks, so all are checked.
        same_points(
            &checked(&mem, &s, 1.5),
            &[arc3.clone(), arc5.clone()].concat(),
        );
        // The robot turns 2° right; transducers 3 and 4 hear 0.65 m and 0.9 m. Their arcs are
        // the latest and fresh; the old points inside either's cone are left out (those in
        // 4's cone nearer than 0.82 m it has also erased), the others are checked.
        s.odom_from_robot = Pose2::new(0.0, 0.0, -2f64.to_radians());
        s.record_sonar(3, 0.65, 1.5);
        s.record_sonar(4, 0.9, 1.5);
        mem.update(&s, 1.5, HALF);
        let mut want = expected_arc(&s, 3, 0.65);
        want.extend(expected_arc(&s, 4, 0.9));
        let old: Vec<Vec2> = [arc3, arc5]
            .concat()
            .into_iter()
            .filter(|p| !in_cone(&s, 3, *p, f64::INFINITY) && !in_cone(&s, 4, *p, f64::INFINITY))
            .collect();
        assert!(!old.is_empty() && old.len() < 14, "{old:?}");
        want.extend(old);
        same_points(&checked(&mem, &s, 1.5), &want);
    }
}
