//! Ground-truth floor and marker masks straight from World geometry, independent of
//! `World::raycast` and of the renderer: for every floor pixel of the LUT, its floor point
//! (robot frame) goes to the world frame through the pose; it is floor when it lies inside
//! the world bounds, outside every box, and the camera sees it: the sight line from the
//! camera (on the robot's vertical axis, `camera_height_m` up) to the point passes every
//! wall and box edge above that obstacle's height. Shared by the feature tests, the
//! allocation test and the feature bench (`#[path]`-included).

#![allow(dead_code)]

use omnipilot::geom::{Pose2, Vec2};
use omnipilot::omni::OmniLut;
use omnipilot::sim::world::World;

/// An obstacle edge with its height.
#[derive(Debug, Clone, Copy)]
pub struct Edge {
    pub a: Vec2,
    pub b: Vec2,
    pub height_m: f64,
}

/// Every wall segment and box side of `world`.
pub fn edges(world: &World) -> Vec<Edge> {
    let mut v: Vec<Edge> = world
        .walls()
        .iter()
        .map(|w| Edge {
            a: w.a,
            b: w.b,
            height_m: w.height_m,
        })
        .collect();
    for b in world.boxes() {
        let c = b.corners();
        for i in 0..4 {
            v.push(Edge {
                a: c[i],
                b: c[(i + 1) % 4],
                height_m: b.height_m,
            });
        }
    }
    v
}

/// Distance from `p` to segment `a`–`b`.
pub fn point_segment_m(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let l2 = ab.dot(ab);
    let t = if l2 > 0.0 {
        ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).norm()
}

/// Parameter t ∈ [0, 1] along `p`→`q` where it crosses segment `a`–`b`, if it does.
fn crossing(p: Vec2, q: Vec2, a: Vec2, b: Vec2) -> Option<f64> {
    let r = q - p;
    let s = b - a;
    let den = r.cross(s);
    if den.abs() < 1e-15 {
        return None;
    }
    let t = (a - p).cross(s) / den;
    let u = (a - p).cross(r) / den;
    ((0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Ground truth masks for one pose.
pub struct Synth {
    pub camera_height_m: f64,
    /// Pixels whose floor range exceeds this are left non-floor (features read ≤ 3 m, homing
    /// ≤ 5 m); it also bounds the edges considered per pose.
    pub max_range_m: f64,
    edges: Vec<Edge>,
    near: Vec<Edge>,
}

impl Synth {
    pub fn new(world: &World, camera_height_m: f64, max_range_m: f64) -> Self {
        Self {
            camera_height_m,
            max_range_m,
            edges: edges(world),
            near: Vec::new(),
        }
    }

    /// Whether world point `p` is visible from the camera above `origin` (only edges within
    /// `max_range_m` of the origin, selected by [`Self::select`], are considered).
    pub fn visible(&self, origin: Vec2, p: Vec2) -> bool {
        for e in &self.near {
            if let Some(t) = crossing(origin, p, e.a, e.b) {
                // Sight line height above the crossing: H at the camera, 0 at the point.
                if self.camera_height_m * (1.0 - t) < e.height_m {
                    return false;
                }
            }
        }
        true
    }

    pub fn select(&mut self, origin: Vec2) {
        self.near.clear();
        for e in &self.edges {
            if point_segment_m(origin, e.a, e.b) <= self.max_range_m {
                self.near.push(*e);
            }
        }
    }

    /// Whether world point `p` is free floor seen from `pose`.
    pub fn is_floor(&self, world: &World, pose: &Pose2, p: Vec2) -> bool {
        let b = world.bounds();
        if p.x < b.min.x || p.x > b.max.x || p.y < b.min.y || p.y > b.max.y {
            return false;
        }
        if world.boxes().iter().any(|bx| bx.contains(p)) {
            return false;
        }
        self.visible(pose.position(), p)
    }

    /// The floor mask (1 floor, 0 not) of `pose` into `mask` (resized to the image).
    pub fn floor_mask(&mut self, world: &World, lut: &OmniLut, pose: &Pose2, mask: &mut Vec<u8>) {
        mask.clear();
        mask.resize(lut.width_px() * lut.height_px(), 0);
        self.select(pose.position());
        for px in lut.floor_pixels() {
            let r = (px.x_m as f64).hypot(px.y_m as f64);
            if r > self.max_range_m {
                continue;
            }
            let p = pose.transform_point(Vec2::new(px.x_m as f64, px.y_m as f64));
            if self.is_floor(world, pose, p) {
                mask[px.index as usize] = 1;
            }
        }
    }

    /// Marker mask: 1 where the floor point lies in the disc (`centre`, `radius_m`) and is
    /// visible.
    pub fn disc_mask(
        &mut self,
        lut: &OmniLut,
        pose: &Pose2,
        centre: Vec2,
        radius_m: f64,
        mask: &mut Vec<u8>,
    ) {
        mask.clear();
        mask.resize(lut.width_px() * lut.height_px(), 0);
        self.select(pose.position());
        for px in lut.floor_pixels() {
            let r = (px.x_m as f64).hypot(px.y_m as f64);
            if r > self.max_range_m {
                continue;
            }
            let p = pose.transform_point(Vec2::new(px.x_m as f64, px.y_m as f64));
            if (p - centre).norm() <= radius_m && self.visible(pose.position(), p) {
                mask[px.index as usize] = 1;
            }
        }
    }
}

/// True distance from the robot at `pose` to the nearest obstacle point in its front half
/// plane (robot x ≥ 0): every edge is clipped to the half plane in the robot frame, then the
/// origin-to-segment distance is taken. `f64::INFINITY` if there is none.
pub fn front_nearest_obstacle_m(world: &World, pose: &Pose2) -> f64 {
    let mut best = f64::INFINITY;
    for e in edges(world) {
        let a = pose.inverse_transform_point(e.a);
        let b = pose.inverse_transform_point(e.b);
        let (a, b) = match (a.x >= 0.0, b.x >= 0.0) {
            (true, true) => (a, b),
            (false, false) => continue,
            _ => {
                let t = a.x / (a.x - b.x);
                let m = a + (b - a) * t;
                if a.x >= 0.0 {
                    (a, m)
                } else {
                    (m, b)
                }
            }
        };
        best = best.min(point_segment_m(Vec2::new(0.0, 0.0), a, b));
    }
    best
}
