//! Simulation worlds: walls, box obstacles, floor appearance, homing markers, named start
//! and goal poses, and the geometry queries the simulator runs every tick.
//!
//! Worlds come from our TOML format (schema in `worlds/README.md`) or from an ARIA/MobileSim
//! `.map` file; both are converted to SI units (m, rad) here, at the edge. Every obstacle is
//! reduced once, at construction, to line segments filed in a uniform grid
//! (`sim::edge_grid`); the queries (`raycast`, `distance_to_obstacle_m`,
//! `footprint_intersects`, `footprint_clearance_m`) visit only nearby cells and allocate
//! nothing.

use std::collections::HashSet;
use std::path::Path;

use serde::Deserialize;

use crate::geom::{Pose2, Vec2};
use crate::robot::params::footprint_corners;
use crate::sim::edge_grid::{Edge, EdgeGrid};

pub use crate::sim::edge_grid::point_segment_distance;

/// An sRGB colour, 0–255 per channel.
pub type Rgb = [u8; 3];

/// A wall segment from `a` to `b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Wall {
    pub a: Vec2,
    pub b: Vec2,
    pub height_m: f64,
    pub colour: Rgb,
}

/// A rectangular box obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxObstacle {
    pub centre: Vec2,
    pub size_x_m: f64,
    pub size_y_m: f64,
    pub heading_rad: f64,
    pub height_m: f64,
    pub colour: Rgb,
}

impl BoxObstacle {
    /// The four corners in the world frame, counter-clockwise.
    pub fn corners(&self) -> [Vec2; 4] {
        let (hx, hy) = (self.size_x_m / 2.0, self.size_y_m / 2.0);
        [
            Vec2::new(hx, hy),
            Vec2::new(-hx, hy),
            Vec2::new(-hx, -hy),
            Vec2::new(hx, -hy),
        ]
        .map(|c| self.centre + c.rotated(self.heading_rad))
    }

    /// Whether `p` lies inside the box (boundary included).
    pub fn contains(&self, p: Vec2) -> bool {
        let local = (p - self.centre).rotated(-self.heading_rad);
        local.x.abs() <= self.size_x_m / 2.0 && local.y.abs() <= self.size_y_m / 2.0
    }
}

/// Floor textures the omni renderer knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FloorTexture {
    Tiles,
    Carpet,
    Plain,
    Wood,
    /// Stone chips in a cement matrix; no shipped world uses it (the segmentation tests hold
    /// it out as an unseen floor).
    Terrazzo,
}

/// An axis-aligned floor region with its own texture (a rug, a tiled hall).
#[derive(Debug, Clone, PartialEq)]
pub struct FloorRegion {
    pub min: Vec2,
    pub max: Vec2,
    pub texture: FloorTexture,
    pub colours: Vec<Rgb>,
}

/// The floor: a base texture and optional regions; later regions win where they overlap.
#[derive(Debug, Clone, PartialEq)]
pub struct Floor {
    pub texture: FloorTexture,
    pub colours: Vec<Rgb>,
    pub regions: Vec<FloorRegion>,
}

impl Default for Floor {
    fn default() -> Self {
        Self {
            texture: FloorTexture::Plain,
            colours: vec![[160, 160, 160]],
            regions: Vec::new(),
        }
    }
}

/// A pair of homing floor discs: red and green, seen as a line by the homing behavior.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPair {
    pub name: String,
    pub red: Vec2,
    pub green: Vec2,
    pub radius_m: f64,
}

/// A named pose (start or goal).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedPose {
    pub name: String,
    pub pose: Pose2,
}

/// Axis-aligned world bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: Vec2,
    pub max: Vec2,
}

/// What a world file got wrong, naming the key or line and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("cannot read world file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("world file {path}: {message}")]
    Toml { path: String, message: String },
    #[error("world file {path}: key `{key}`: {message}")]
    Invalid {
        path: String,
        key: String,
        message: String,
    },
    #[error("map file {path}, line {line}: {message}")]
    Map {
        path: String,
        line: usize,
        message: String,
    },
    #[error("world file {path}: unknown extension; allowed are .toml and .map")]
    Extension { path: String },
}

/// A complete simulation world. Fields are read through accessors because the obstacle
/// grid is derived from them once, at construction.
#[derive(Debug, Clone)]
pub struct World {
    name: String,
    walls: Vec<Wall>,
    boxes: Vec<BoxObstacle>,
    floor: Floor,
    markers: Vec<MarkerPair>,
    starts: Vec<NamedPose>,
    goals: Vec<NamedPose>,
    bounds: Bounds,
    grid: EdgeGrid,
    /// Bounding boxes of `boxes`, same order, for the containment tests.
    box_aabbs: Vec<(Vec2, Vec2)>,
}

/// Default wall height: 1 m is taller than the P3-DX with its camera, so a wall hides
/// everything behind it in the rendered image.
pub const DEFAULT_WALL_HEIGHT_M: f64 = 1.0;
pub const DEFAULT_WALL_COLOUR: Rgb = [230, 230, 220];
/// MobileSim's stock box is 0.5 × 0.5 m; we use that when a `.map` box has no extent.
pub const DEFAULT_BOX_SIZE_M: f64 = 0.5;
pub const DEFAULT_BOX_HEIGHT_M: f64 = 0.5;
pub const DEFAULT_BOX_COLOUR: Rgb = [200, 170, 40];
/// Homing disc radius. The thesis fixes the spacing (1 m), not the disc size; 0.2 m
/// across keeps a disc several pixels wide in the omni image at the 2–3 m homing range.
pub const DEFAULT_MARKER_RADIUS_M: f64 = 0.1;
/// Distance between the red and the green disc of a pair created for a `.map` goal: the
/// thesis places its two homing markers 1 m apart, the goal at their midpoint (§6.1).
pub const GOAL_MARKER_SPACING_M: f64 = 1.0;

impl World {
    /// Walls and boxes, as the background of a trajectory plot.
    pub fn plot(&self, title: String) -> crate::plot::TrajectoryPlot {
        crate::plot::TrajectoryPlot {
            title,
            walls: self.walls().iter().map(|w| (w.a, w.b)).collect(),
            boxes: self.boxes().iter().map(|b| b.corners().to_vec()).collect(),
            ..Default::default()
        }
    }

    /// Builds a world and precomputes its obstacle edges. `bounds = None` takes the bounding
    /// box of all walls and boxes.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        name: String,
        walls: Vec<Wall>,
        boxes: Vec<BoxObstacle>,
        floor: Floor,
        markers: Vec<MarkerPair>,
        starts: Vec<NamedPose>,
        goals: Vec<NamedPose>,
        bounds: Option<Bounds>,
    ) -> Self {
        let mut edges = Vec::with_capacity(walls.len() + 4 * boxes.len());
        edges.extend(walls.iter().map(|w| Edge::new(w.a, w.b)));
        let mut box_aabbs = Vec::with_capacity(boxes.len());
        for b in &boxes {
            let c = b.corners();
            for i in 0..4 {
                edges.push(Edge::new(c[i], c[(i + 1) % 4]));
            }
            box_aabbs.push(aabb_of(&c));
        }
        let bounds = bounds.unwrap_or_else(|| {
            let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
            let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
            for e in &edges {
                lo = Vec2::new(lo.x.min(e.lo.x), lo.y.min(e.lo.y));
                hi = Vec2::new(hi.x.max(e.hi.x), hi.y.max(e.hi.y));
            }
            if edges.is_empty() {
                lo = Vec2::default();
                hi = Vec2::default();
            }
            Bounds { min: lo, max: hi }
        });
        Self {
            name,
            walls,
            boxes,
            floor,
            markers,
            starts,
            goals,
            bounds,
            grid: EdgeGrid::new(edges),
            box_aabbs,
        }
    }

    /// Loads a world by extension: `.toml` (our format) or `.map` (ARIA/MobileSim).
    pub fn load(path: impl AsRef<Path>) -> Result<World, WorldError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| WorldError::Io {
            path: shown.clone(),
            source,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => World::from_toml_str(&text, &shown, &stem),
            Some("map") => World::from_map_str(&text, &shown, &stem),
            _ => Err(WorldError::Extension { path: shown }),
        }
    }

    /// Parses our TOML world format; `path` is only used in error messages and `default_name`
    /// when the file has no `name`.
    pub fn from_toml_str(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
        let raw: RawWorld = toml::from_str(text).map_err(|e| WorldError::Toml {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        raw.resolve(path, default_name)
    }

    /// Parses an ARIA/MobileSim `.map` file (see `worlds/README.md` for what is imported).
    pub fn from_map_str(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
        parse_map(text, path, default_name)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn walls(&self) -> &[Wall] {
        &self.walls
    }
    pub fn boxes(&self) -> &[BoxObstacle] {
        &self.boxes
    }
    pub fn floor(&self) -> &Floor {
        &self.floor
    }
    /// Homing marker pairs.
    pub fn markers(&self) -> &[MarkerPair] {
        &self.markers
    }
    pub fn starts(&self) -> &[NamedPose] {
        &self.starts
    }
    pub fn goals(&self) -> &[NamedPose] {
        &self.goals
    }
    pub fn bounds(&self) -> Bounds {
        self.bounds
    }

    /// The start pose called `name`.
    pub fn start(&self, name: &str) -> Option<Pose2> {
        self.starts.iter().find(|s| s.name == name).map(|s| s.pose)
    }

    /// The goal pose called `name`.
    pub fn goal(&self, name: &str) -> Option<Pose2> {
        self.goals.iter().find(|s| s.name == name).map(|s| s.pose)
    }

    /// The start pose called `name`, or the first one when `name` is `None`; the error
    /// lists the names there are.
    pub fn start_or_first(&self, name: Option<&str>) -> Result<Pose2, String> {
        let names = || {
            self.starts
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
        };
        match name {
            Some(n) => self
                .start(n)
                .ok_or_else(|| format!("the world has no start pose {n:?}; it has {:?}", names())),
            None => self
                .starts
                .first()
                .map(|s| s.pose)
                .ok_or_else(|| "the world has no start pose".to_string()),
        }
    }

    /// Number of obstacle edges (walls plus four per box).
    pub fn edge_count(&self) -> usize {
        self.grid.len()
    }

    /// Distance along the ray from `origin` with direction `dir_rad` to the first wall or
    /// box edge within `max_range_m`, or `None`.
    pub fn raycast(&self, origin: Vec2, dir_rad: f64, max_range_m: f64) -> Option<f64> {
        let (s, c) = dir_rad.sin_cos();
        self.grid.raycast(origin, Vec2::new(c, s), max_range_m)
    }

    /// Distance from `p` to the nearest obstacle edge; 0 inside a box.
    pub fn distance_to_obstacle_m(&self, p: Vec2) -> f64 {
        if self.box_holds(p, p, p) {
            return 0.0;
        }
        self.grid
            .nearest(p, p, |e| point_segment_distance(p, e.a, e.b))
    }

    /// Whether the P3-DX footprint rectangle at `pose` touches or overlaps any obstacle.
    pub fn footprint_intersects(&self, pose: &Pose2) -> bool {
        let fp = footprint_at(pose);
        let (lo, hi) = aabb_of(&fp);
        self.polygon_intersects(&fp, lo, hi)
    }

    /// Minimum distance from the footprint polygon at `pose` to any obstacle edge; 0 when
    /// the footprint intersects an obstacle.
    pub fn footprint_clearance_m(&self, pose: &Pose2) -> f64 {
        let fp = footprint_at(pose);
        let (lo, hi) = aabb_of(&fp);
        if self.polygon_intersects(&fp, lo, hi) {
            return 0.0;
        }
        // Disjoint convex polygon and segment: the distance is reached at a vertex of one.
        self.grid.nearest(lo, hi, |e| {
            let mut best = f64::INFINITY;
            for i in 0..4 {
                let (p, q) = (fp[i], fp[(i + 1) % 4]);
                best = best.min(point_segment_distance(e.a, p, q));
                best = best.min(point_segment_distance(e.b, p, q));
                best = best.min(point_segment_distance(p, e.a, e.b));
            }
            best
        })
    }

    fn polygon_intersects(&self, poly: &[Vec2; 4], lo: Vec2, hi: Vec2) -> bool {
        let crosses = self.grid.any_near(lo, hi, |e| {
            if e.hi.x < lo.x || e.lo.x > hi.x || e.hi.y < lo.y || e.lo.y > hi.y {
                return false;
            }
            // An edge inside the polygon crosses none of its sides: test an endpoint too.
            convex_contains(poly, e.a)
                || (0..4).any(|i| segments_intersect(poly[i], poly[(i + 1) % 4], e.a, e.b))
        });
        // A polygon entirely inside a box crosses no edge.
        crosses || self.box_holds(lo, hi, poly[0])
    }

    /// Whether a box whose bounding box holds `lo`–`hi` contains the point `p` (a convex
    /// shape inside that bounding box is inside the box when one of its vertices is and no
    /// edge crosses it).
    fn box_holds(&self, lo: Vec2, hi: Vec2, p: Vec2) -> bool {
        self.boxes
            .iter()
            .zip(&self.box_aabbs)
            .any(|(b, (blo, bhi))| {
                lo.x >= blo.x && hi.x <= bhi.x && lo.y >= blo.y && hi.y <= bhi.y && b.contains(p)
            })
    }
}

/// The P3-DX body rectangle at `pose`, in the world frame.
pub fn footprint_at(pose: &Pose2) -> [Vec2; 4] {
    footprint_corners().map(|c| pose.transform_point(c))
}

fn aabb_of(pts: &[Vec2; 4]) -> (Vec2, Vec2) {
    let mut lo = pts[0];
    let mut hi = pts[0];
    for p in &pts[1..] {
        lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    (lo, hi)
}

/// Whether closed segments `p1`–`p2` and `q1`–`q2` share a point (touching counts).
pub fn segments_intersect(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    let d1 = (q2 - q1).cross(p1 - q1);
    let d2 = (q2 - q1).cross(p2 - q1);
    let d3 = (p2 - p1).cross(q1 - p1);
    let d4 = (p2 - p1).cross(q2 - p1);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    let on = |a: Vec2, b: Vec2, p: Vec2, d: f64| {
        d == 0.0
            && p.x >= a.x.min(b.x)
            && p.x <= a.x.max(b.x)
            && p.y >= a.y.min(b.y)
            && p.y <= a.y.max(b.y)
    };
    on(q1, q2, p1, d1) || on(q1, q2, p2, d2) || on(p1, p2, q1, d3) || on(p1, p2, q2, d4)
}

/// Point in a convex polygon given in either winding (boundary included).
fn convex_contains(poly: &[Vec2; 4], p: Vec2) -> bool {
    let mut pos = false;
    let mut neg = false;
    for i in 0..4 {
        let c = (poly[(i + 1) % 4] - poly[i]).cross(p - poly[i]);
        pos |= c > 0.0;
        neg |= c < 0.0;
    }
    !(pos && neg)
}

// ---------------------------------------------------------------------------------------
// TOML format
// ---------------------------------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorld {
    name: Option<String>,
    bounds: Option<RawBounds>,
    #[serde(default)]
    defaults: RawDefaults,
    floor: Option<RawFloor>,
    #[serde(default)]
    walls: Vec<RawWall>,
    #[serde(default)]
    boxes: Vec<RawBox>,
    #[serde(default)]
    markers: Vec<RawMarker>,
    #[serde(default)]
    starts: Vec<RawPose>,
    #[serde(default)]
    goals: Vec<RawPose>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBounds {
    min_m: [f64; 2],
    max_m: [f64; 2],
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDefaults {
    wall_height_m: Option<f64>,
    wall_colour: Option<Rgb>,
    box_height_m: Option<f64>,
    box_colour: Option<Rgb>,
    marker_radius_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFloor {
    texture: FloorTexture,
    colours: Vec<Rgb>,
    #[serde(default)]
    regions: Vec<RawRegion>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRegion {
    min_m: [f64; 2],
    max_m: [f64; 2],
    texture: FloorTexture,
    colours: Vec<Rgb>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWall {
    points_m: Vec<[f64; 2]>,
    #[serde(default)]
    closed: bool,
    height_m: Option<f64>,
    colour: Option<Rgb>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    centre_m: [f64; 2],
    size_m: [f64; 2],
    #[serde(default)]
    heading_deg: f64,
    height_m: Option<f64>,
    colour: Option<Rgb>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMarker {
    name: String,
    red_m: [f64; 2],
    green_m: [f64; 2],
    radius_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPose {
    name: String,
    x_m: f64,
    y_m: f64,
    #[serde(default)]
    heading_deg: f64,
}

/// Validation context: the file path for error messages.
struct Check<'a> {
    path: &'a str,
}

impl Check<'_> {
    fn err(&self, key: String, message: impl Into<String>) -> WorldError {
        WorldError::Invalid {
            path: self.path.to_string(),
            key,
            message: message.into(),
        }
    }
    fn finite(&self, key: impl Fn() -> String, vals: &[f64]) -> Result<(), WorldError> {
        if vals.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(self.err(key(), "must be finite numbers"))
        }
    }
    fn positive(&self, key: impl Fn() -> String, v: f64) -> Result<f64, WorldError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key(), format!("is {v}; allowed is a finite number > 0")))
        }
    }
    fn colours(&self, key: impl Fn() -> String, c: &[Rgb]) -> Result<(), WorldError> {
        if (1..=4).contains(&c.len()) {
            Ok(())
        } else {
            Err(self.err(
                key(),
                format!(
                    "has {} colours; allowed are 1 to 4 [r, g, b] triples",
                    c.len()
                ),
            ))
        }
    }
    fn region(
        &self,
        key: impl Fn() -> String,
        min: [f64; 2],
        max: [f64; 2],
    ) -> Result<(), WorldError> {
        self.finite(&key, &[min[0], min[1], max[0], max[1]])?;
        if min[0] < max[0] && min[1] < max[1] {
            Ok(())
        } else {
            Err(self.err(key(), "min_m must be below max_m in both x and y"))
        }
    }
}

fn v2(p: [f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

impl RawWorld {
    fn resolve(self, path: &str, default_name: &str) -> Result<World, WorldError> {
        let ck = Check { path };
        let d = &self.defaults;
        let wall_height_m = match d.wall_height_m {
            Some(h) => ck.positive(|| "defaults.wall_height_m".into(), h)?,
            None => DEFAULT_WALL_HEIGHT_M,
        };
        let box_height_m = match d.box_height_m {
            Some(h) => ck.positive(|| "defaults.box_height_m".into(), h)?,
            None => DEFAULT_BOX_HEIGHT_M,
        };
        let marker_radius_m = match d.marker_radius_m {
            Some(r) => ck.positive(|| "defaults.marker_radius_m".into(), r)?,
            None => DEFAULT_MARKER_RADIUS_M,
        };
        let wall_colour = d.wall_colour.unwrap_or(DEFAULT_WALL_COLOUR);
        let box_colour = d.box_colour.unwrap_or(DEFAULT_BOX_COLOUR);

        let bounds = match &self.bounds {
            Some(b) => {
                ck.region(|| "bounds".into(), b.min_m, b.max_m)?;
                Some(Bounds {
                    min: v2(b.min_m),
                    max: v2(b.max_m),
                })
            }
            None => None,
        };

        let floor = match self.floor {
            None => Floor::default(),
            Some(f) => {
                ck.colours(|| "floor.colours".into(), &f.colours)?;
                let mut regions = Vec::with_capacity(f.regions.len());
                for (i, r) in f.regions.into_iter().enumerate() {
                    ck.region(|| format!("floor.regions[{i}]"), r.min_m, r.max_m)?;
                    ck.colours(|| format!("floor.regions[{i}].colours"), &r.colours)?;
                    regions.push(FloorRegion {
                        min: v2(r.min_m),
                        max: v2(r.max_m),
                        texture: r.texture,
                        colours: r.colours,
                    });
                }
                Floor {
                    texture: f.texture,
                    colours: f.colours,
                    regions,
                }
            }
        };

        let mut walls = Vec::new();
        for (i, w) in self.walls.iter().enumerate() {
            let key = || format!("walls[{i}].points_m");
            if w.points_m.len() < 2 {
                return Err(ck.err(
                    key(),
                    format!(
                        "has {} points; allowed is a polyline of 2 or more",
                        w.points_m.len()
                    ),
                ));
            }
            for p in &w.points_m {
                ck.finite(key, p)?;
            }
            let height_m = match w.height_m {
                Some(h) => ck.positive(|| format!("walls[{i}].height_m"), h)?,
                None => wall_height_m,
            };
            let colour = w.colour.unwrap_or(wall_colour);
            let n = w.points_m.len();
            let seg_count = if w.closed { n } else { n - 1 };
            for k in 0..seg_count {
                let (a, b) = (v2(w.points_m[k]), v2(w.points_m[(k + 1) % n]));
                if (b - a).norm() < 1e-9 {
                    return Err(ck.err(
                        key(),
                        format!(
                            "points {k} and {} coincide; segments need a length",
                            (k + 1) % n
                        ),
                    ));
                }
                walls.push(Wall {
                    a,
                    b,
                    height_m,
                    colour,
                });
            }
        }

        let mut boxes = Vec::with_capacity(self.boxes.len());
        for (i, b) in self.boxes.iter().enumerate() {
            ck.finite(|| format!("boxes[{i}].centre_m"), &b.centre_m)?;
            ck.finite(|| format!("boxes[{i}].heading_deg"), &[b.heading_deg])?;
            let size_x_m = ck.positive(|| format!("boxes[{i}].size_m[0]"), b.size_m[0])?;
            let size_y_m = ck.positive(|| format!("boxes[{i}].size_m[1]"), b.size_m[1])?;
            let height_m = match b.height_m {
                Some(h) => ck.positive(|| format!("boxes[{i}].height_m"), h)?,
                None => box_height_m,
            };
            boxes.push(BoxObstacle {
                centre: v2(b.centre_m),
                size_x_m,
                size_y_m,
                heading_rad: b.heading_deg.to_radians(),
                height_m,
                colour: b.colour.unwrap_or(box_colour),
            });
        }

        let mut names = HashSet::new();
        let mut markers = Vec::with_capacity(self.markers.len());
        for (i, m) in self.markers.into_iter().enumerate() {
            ck.finite(|| format!("markers[{i}].red_m"), &m.red_m)?;
            ck.finite(|| format!("markers[{i}].green_m"), &m.green_m)?;
            if !names.insert(m.name.clone()) {
                return Err(ck.err(
                    format!("markers[{i}].name"),
                    format!("`{}` is used twice; names must be unique", m.name),
                ));
            }
            let radius_m = match m.radius_m {
                Some(r) => ck.positive(|| format!("markers[{i}].radius_m"), r)?,
                None => marker_radius_m,
            };
            if (v2(m.red_m) - v2(m.green_m)).norm() < 2.0 * radius_m {
                return Err(ck.err(
                    format!("markers[{i}]"),
                    "red and green discs overlap; allowed is a spacing ≥ 2·radius_m",
                ));
            }
            markers.push(MarkerPair {
                name: m.name,
                red: v2(m.red_m),
                green: v2(m.green_m),
                radius_m,
            });
        }

        let starts = resolve_poses(&ck, "starts", self.starts)?;
        let goals = resolve_poses(&ck, "goals", self.goals)?;
        let name = self.name.unwrap_or_else(|| default_name.to_string());
        Ok(World::new(
            name, walls, boxes, floor, markers, starts, goals, bounds,
        ))
    }
}

fn resolve_poses(ck: &Check, table: &str, raw: Vec<RawPose>) -> Result<Vec<NamedPose>, WorldError> {
    let mut names = HashSet::new();
    let mut out = Vec::with_capacity(raw.len());
    for (i, p) in raw.into_iter().enumerate() {
        ck.finite(|| format!("{table}[{i}]"), &[p.x_m, p.y_m, p.heading_deg])?;
        if !names.insert(p.name.clone()) {
            return Err(ck.err(
                format!("{table}[{i}].name"),
                format!("`{}` is used twice; names must be unique", p.name),
            ));
        }
        out.push(NamedPose {
            name: p.name,
            pose: Pose2::new(p.x_m, p.y_m, p.heading_deg.to_radians()),
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// ARIA / MobileSim .map import
// ---------------------------------------------------------------------------------------

/// Splits a `.map` line into tokens; double-quoted strings are one token (quotes removed).
fn map_tokens(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut in_quotes = false;
    let mut had_token = false;
    for ch in line.chars() {
        match ch {
            '"' => {
                in_quotes = !in_quotes;
                had_token = true;
            }
            c if c.is_whitespace() && !in_quotes => {
                if had_token {
                    out.push(std::mem::take(&mut cur));
                    had_token = false;
                }
            }
            c => {
                cur.push(c);
                had_token = true;
            }
        }
    }
    if had_token {
        out.push(cur);
    }
    out
}

fn parse_map(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
    let err = |line: usize, message: String| WorldError::Map {
        path: path.to_string(),
        line,
        message,
    };
    let num = |line: usize, what: &str, tok: Option<&String>| -> Result<f64, WorldError> {
        let tok = tok.ok_or_else(|| err(line, format!("missing {what}")))?;
        tok.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                err(
                    line,
                    format!("{what} is `{tok}`; allowed is a finite number"),
                )
            })
    };
    const MM: f64 = 1e-3;

    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, first)) if first.trim_start().starts_with("2D-Map") => {}
        _ => return Err(err(1, "the first line must be the `2D-Map` header".into())),
    }

    #[derive(PartialEq)]
    enum Section {
        Header,
        Lines,
        Data,
    }
    let mut section = Section::Header;
    let mut box_types: HashSet<String> = HashSet::from(["Sim.BoxObstacle".to_string()]);
    // Cairn lines are kept until the header is read: MapInfo may define box types after them.
    let mut cairns: Vec<(usize, Vec<String>)> = Vec::new();
    let mut walls = Vec::new();
    let (mut min_pos, mut max_pos) = (None, None);

    for (i, raw_line) in lines {
        let line_no = i + 1;
        let line = raw_line.trim();
        if line.is_empty() || line.starts_with(';') {
            continue;
        }
        match line {
            "LINES" => {
                section = Section::Lines;
                continue;
            }
            "DATA" => {
                section = Section::Data;
                continue;
            }
            _ => {}
        }
        match section {
            Section::Lines => {
                let t = map_tokens(line);
                if t.len() != 4 {
                    return Err(err(
                        line_no,
                        format!(
                            "a LINES entry has {} numbers; allowed are 4: x1 y1 x2 y2 (mm)",
                            t.len()
                        ),
                    ));
                }
                let a = Vec2::new(
                    num(line_no, "x1", t.first())? * MM,
                    num(line_no, "y1", t.get(1))? * MM,
                );
                let b = Vec2::new(
                    num(line_no, "x2", t.get(2))? * MM,
                    num(line_no, "y2", t.get(3))? * MM,
                );
                // Mapper3 writes zero-length lines for isolated points; they are no obstacle.
                if (b - a).norm() > 1e-9 {
                    walls.push(Wall {
                        a,
                        b,
                        height_m: DEFAULT_WALL_HEIGHT_M,
                        colour: DEFAULT_WALL_COLOUR,
                    });
                }
            }
            // Laser scan points are not obstacles for us: walls come from LINES only.
            Section::Data => {}
            Section::Header => {
                let Some((key, rest)) = line.split_once(':') else {
                    continue;
                };
                let t = map_tokens(rest);
                match key.trim() {
                    "MinPos" | "LineMinPos" if min_pos.is_none() || key == "MinPos" => {
                        min_pos = Some(Vec2::new(
                            num(line_no, "MinPos x", t.first())? * MM,
                            num(line_no, "MinPos y", t.get(1))? * MM,
                        ));
                    }
                    "MaxPos" | "LineMaxPos" if max_pos.is_none() || key == "MaxPos" => {
                        max_pos = Some(Vec2::new(
                            num(line_no, "MaxPos x", t.first())? * MM,
                            num(line_no, "MaxPos y", t.get(1))? * MM,
                        ));
                    }
                    "MapInfo" if t.first().map(String::as_str) == Some("SectorType") => {
                        let mut name = None;
                        let mut obstacle = false;
                        for kv in &t[1..] {
                            if let Some(v) = kv.strip_prefix("Name=") {
                                name = Some(v.to_string());
                            }
                            obstacle |= kv == "Sim.Obstacle=yes";
                        }
                        if let (Some(n), true) = (name, obstacle) {
                            box_types.insert(n);
                        }
                    }
                    "Cairn" => cairns.push((line_no, t)),
                    _ => {}
                }
            }
        }
    }

    let mut boxes = Vec::new();
    let mut starts = Vec::new();
    let mut goals = Vec::new();
    let mut markers = Vec::new();
    for (line_no, t) in cairns {
        // Cairn: <type> <x mm> <y mm> <th deg> "<desc>" <icon> "<name>" [x1 y1 x2 y2 mm]
        let Some(kind) = t.first() else {
            return Err(err(line_no, "empty Cairn line".into()));
        };
        let x = num(line_no, "cairn x", t.get(1))? * MM;
        let y = num(line_no, "cairn y", t.get(2))? * MM;
        let th_rad = num(line_no, "cairn heading", t.get(3))?.to_radians();
        let name = t.get(6).cloned().unwrap_or_default();
        let pose = Pose2::new(x, y, th_rad);
        if box_types.contains(kind) {
            let b = if t.len() >= 11 {
                let x1 = num(line_no, "sector x1", t.get(7))? * MM;
                let y1 = num(line_no, "sector y1", t.get(8))? * MM;
                let x2 = num(line_no, "sector x2", t.get(9))? * MM;
                let y2 = num(line_no, "sector y2", t.get(10))? * MM;
                let (sx, sy) = ((x2 - x1).abs(), (y2 - y1).abs());
                if sx <= 0.0 || sy <= 0.0 {
                    return Err(err(
                        line_no,
                        format!(
                            "box `{name}` has an empty extent; x1 ≠ x2 and y1 ≠ y2 are required"
                        ),
                    ));
                }
                // ARIA gives a rotated sector's corners in the frame rotated by th about the
                // map origin, so the centre of the unrotated rectangle is rotated likewise.
                let c = Vec2::new((x1 + x2) / 2.0, (y1 + y2) / 2.0).rotated(th_rad);
                BoxObstacle {
                    centre: c,
                    size_x_m: sx,
                    size_y_m: sy,
                    heading_rad: th_rad,
                    height_m: DEFAULT_BOX_HEIGHT_M,
                    colour: DEFAULT_BOX_COLOUR,
                }
            } else {
                BoxObstacle {
                    centre: Vec2::new(x, y),
                    size_x_m: DEFAULT_BOX_SIZE_M,
                    size_y_m: DEFAULT_BOX_SIZE_M,
                    heading_rad: th_rad,
                    height_m: DEFAULT_BOX_HEIGHT_M,
                    colour: DEFAULT_BOX_COLOUR,
                }
            };
            boxes.push(b);
            continue;
        }
        match kind.as_str() {
            "RobotHome" => {
                let name = if name.is_empty() {
                    format!("home{}", starts.len())
                } else {
                    name
                };
                starts.push(NamedPose { name, pose });
            }
            "Goal" | "GoalWithHeading" => {
                let name = if name.is_empty() {
                    format!("goal{}", goals.len())
                } else {
                    name
                };
                // Seen from a robot facing the goal heading, red is on the left, green on the right.
                let left = Vec2::new(-th_rad.sin(), th_rad.cos()) * (GOAL_MARKER_SPACING_M / 2.0);
                let at = Vec2::new(x, y);
                markers.push(MarkerPair {
                    name: name.clone(),
                    red: at + left,
                    green: at - left,
                    radius_m: DEFAULT_MARKER_RADIUS_M,
                });
                goals.push(NamedPose { name, pose });
            }
            _ => {}
        }
    }

    let bounds = match (min_pos, max_pos) {
        (Some(min), Some(max)) if min.x < max.x && min.y < max.y => Some(Bounds { min, max }),
        _ => None,
    };
    Ok(World::new(
        default_name.to_string(),
        walls,
        boxes,
        Floor::default(),
        markers,
        starts,
        goals,
        bounds,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::params::{FRONT_FROM_AXLE_M, REAR_FROM_AXLE_M, WIDTH_M};

    fn square_room(half_m: f64, boxes: Vec<BoxObstacle>) -> World {
        let c = [
            Vec2::new(-half_m, -half_m),
            Vec2::new(half_m, -half_m),
            Vec2::new(half_m, half_m),
            Vec2::new(-half_m, half_m),
        ];
        let walls = (0..4)
            .map(|i| Wall {
                a: c[i],
                b: c[(i + 1) % 4],
                height_m: 1.0,
                colour: DEFAULT_WALL_COLOUR,
            })
            .collect();
        World::new(
            "room".into(),
            walls,
            boxes,
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        )
    }

    fn unit_box(at: Vec2, heading_rad: f64) -> BoxObstacle {
        BoxObstacle {
            centre: at,
            size_x_m: 1.0,
            size_y_m: 0.5,
            heading_rad,
            height_m: 0.5,
            colour: [0, 0, 0],
        }
    }

    #[test]
    fn raycast_hits_walls_at_closed_form_range() {
        let w = square_room(2.0, vec![]);
        // From (0.5, 0) along angle a, the wall x = 2 is at 1.5/cos a for |a| < atan(2.5/1.5).
        for k in -5..=5 {
            let a = k as f64 * 0.1;
            let r = w.raycast(Vec2::new(0.5, 0.0), a, 10.0).unwrap();
            assert!((r - 1.5 / a.cos()).abs() < 1e-12, "{a}: {r}");
        }
        assert_eq!(w.raycast(Vec2::new(0.5, 0.0), 0.0, 1.0), None);
    }

    #[test]
    fn raycast_hits_rotated_box_face() {
        // Box 1 × 0.5 m rotated 90°: its face toward −x is at x = 3 − 0.25.
        let w = square_room(
            10.0,
            vec![unit_box(Vec2::new(3.0, 0.0), std::f64::consts::FRAC_PI_2)],
        );
        let r = w.raycast(Vec2::new(0.0, 0.1), 0.0, 5.0).unwrap();
        assert!((r - 2.75).abs() < 1e-12, "{r}");
    }

    #[test]
    fn point_distance_matches_closed_form() {
        let w = square_room(2.0, vec![unit_box(Vec2::new(1.0, 1.0), 0.0)]);
        // (0,0): nearest is the box corner (0.5, 0.75) at hypot(0.5, 0.75).
        assert!((w.distance_to_obstacle_m(Vec2::new(0.0, 0.0)) - 0.5f64.hypot(0.75)).abs() < 1e-12);
        assert_eq!(w.distance_to_obstacle_m(Vec2::new(1.0, 1.0)), 0.0);
        assert!((w.distance_to_obstacle_m(Vec2::new(-1.5, -1.0)) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn footprint_clearance_and_intersection_against_a_wall() {
        let w = square_room(2.0, vec![]);
        // Facing +x with the axle at x: the front edge is at x + 0.210, the wall at 2.
        for x in [0.5, 1.0, 1.5, 1.7] {
            let p = Pose2::new(x, 0.0, 0.0);
            let expect = 2.0 - (x + FRONT_FROM_AXLE_M);
            assert!((w.footprint_clearance_m(&p) - expect).abs() < 1e-12, "{x}");
            assert!(!w.footprint_intersects(&p));
        }
        let p = Pose2::new(1.8, 0.0, 0.0);
        assert!(w.footprint_intersects(&p));
        assert_eq!(w.footprint_clearance_m(&p), 0.0);
        // Facing −y: the rear is toward +y, at y + 0.301.
        let p = Pose2::new(0.0, 1.0, -std::f64::consts::FRAC_PI_2);
        assert!((w.footprint_clearance_m(&p) - (1.0 - REAR_FROM_AXLE_M)).abs() < 1e-12);
    }

    #[test]
    fn footprint_inside_a_box_and_box_inside_footprint_intersect() {
        let big = BoxObstacle {
            centre: Vec2::new(0.0, 0.0),
            size_x_m: 3.0,
            size_y_m: 3.0,
            heading_rad: 0.3,
            height_m: 1.0,
            colour: [0; 3],
        };
        let w = square_room(5.0, vec![big]);
        assert!(w.footprint_intersects(&Pose2::new(0.1, 0.0, 0.5)));
        let tiny = BoxObstacle {
            centre: Vec2::new(2.0, 0.0),
            size_x_m: 0.05,
            size_y_m: 0.05,
            heading_rad: 0.0,
            height_m: 1.0,
            colour: [0; 3],
        };
        let w = square_room(5.0, vec![tiny]);
        assert!(w.footprint_intersects(&Pose2::new(2.0, 0.0, 0.0)));
        // Beside it, the clearance is the lateral gap: 0.5 − 0.025 − WIDTH/2.
        let c = w.footprint_clearance_m(&Pose2::new(2.0, 0.5, 0.0));
        assert!((c - (0.5 - 0.025 - WIDTH_M / 2.0)).abs() < 1e-12, "{c}");
    }

    #[test]
    fn footprint_queries_agree_with_an_exhaustive_scan() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let boxes: Vec<BoxObstacle> = (0..25)
            .map(|_| BoxObstacle {
                centre: Vec2::new(rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0)),
                size_x_m: rng.random_range(0.05..1.2),
                size_y_m: rng.random_range(0.05..1.2),
                heading_rad: rng.random_range(-3.0..3.0),
                height_m: 0.5,
                colour: [0; 3],
            })
            .collect();
        let w = square_room(5.0, boxes);
        // All obstacle edges, independently of the grid.
        let mut edges: Vec<(Vec2, Vec2)> = w.walls().iter().map(|x| (x.a, x.b)).collect();
        for b in w.boxes() {
            let c = b.corners();
            edges.extend((0..4).map(|i| (c[i], c[(i + 1) % 4])));
        }
        let (mut hits, mut free) = (0, 0);
        for _ in 0..2000 {
            let pose = Pose2::new(
                rng.random_range(-5.5..5.5),
                rng.random_range(-5.5..5.5),
                rng.random_range(-3.2..3.2),
            );
            let fp = footprint_at(&pose);
            let crosses = edges.iter().any(|&(a, b)| {
                convex_contains(&fp, a)
                    || (0..4).any(|i| segments_intersect(fp[i], fp[(i + 1) % 4], a, b))
            });
            let inside = w.boxes().iter().any(|b| fp.iter().all(|&p| b.contains(p)));
            assert_eq!(w.footprint_intersects(&pose), crosses || inside, "{pose:?}");
            if crosses || inside {
                hits += 1;
                assert_eq!(w.footprint_clearance_m(&pose), 0.0);
                continue;
            }
            free += 1;
            let brute = edges
                .iter()
                .map(|&(a, b)| {
                    (0..4)
                        .map(|i| {
                            let (p, q) = (fp[i], fp[(i + 1) % 4]);
                            point_segment_distance(a, p, q)
                                .min(point_segment_distance(b, p, q))
                                .min(point_segment_distance(p, a, b))
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .fold(f64::INFINITY, f64::min);
            assert_eq!(w.footprint_clearance_m(&pose), brute, "{pose:?}");
        }
        // Both branches were exercised.
        assert!(hits > 100 && free > 100, "{hits} {free}");
    }

    #[test]
    fn toml_errors_name_the_key() {
        let e = World::from_toml_str("[[walls]]\npoints_m = [[0.0, 0.0]]\n", "x.toml", "x")
            .unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("walls[0].points_m") && s.contains("2 or more"),
            "{s}"
        );
        let e = World::from_toml_str(
            "[[boxes]]\ncentre_m = [0.0, 0.0]\nsize_m = [0.0, 1.0]\n",
            "x.toml",
            "x",
        )
        .unwrap_err();
        assert!(e.to_string().contains("boxes[0].size_m[0]"), "{e}");
        let e = World::from_toml_str("wals = 3\n", "x.toml", "x").unwrap_err();
        assert!(e.to_string().contains("wals"), "{e}");
        let e = World::from_toml_str(
            "[floor]\ntexture = \"marble\"\ncolours = [[1, 2, 3]]\n",
            "x.toml",
            "x",
        )
        .unwrap_err();
        assert!(e.to_string().contains("tiles"), "{e}");
    }

    #[test]
    fn map_import_converts_units_and_builds_goal_markers() {
        let text = "2D-Map\nMinPos: -1000 -1000\nMaxPos: 5000 3000\n\
            MapInfo: SectorType \"Name=Crate\" Label=Crate Sim.Obstacle=yes\n\
            Cairn: RobotHome 500 250 90.0 \"\" ICON \"dock\"\n\
            Cairn: GoalWithHeading 3000 1000 90.0 \"\" ICON \"g1\"\n\
            Cairn: Sim.BoxObstacle 2000 0 0.0 \"\" ICON \"b1\" 1800 -300 2200 300\n\
            Cairn: Crate 0 2000 0.0 \"\" ICON \"c\"\n\
            LINES\n0 0 4000 0\n0 0 0 0\nDATA\n10 10\n";
        let w = World::from_map_str(text, "t.map", "t").unwrap();
        assert_eq!(w.walls().len(), 1);
        assert_eq!(w.walls()[0].b, Vec2::new(4.0, 0.0));
        assert_eq!(w.boxes().len(), 2);
        assert!(
            (w.boxes()[0].size_x_m - 0.4).abs() < 1e-12
                && (w.boxes()[0].size_y_m - 0.6).abs() < 1e-12
        );
        assert_eq!(w.boxes()[1].size_x_m, DEFAULT_BOX_SIZE_M);
        let home = w.start("dock").unwrap();
        assert!(
            (home.x_m - 0.5).abs() < 1e-12
                && (home.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
        // Goal facing +y: left is −x, so red at x = 3 − 0.5, green at x = 3 + 0.5.
        let m = &w.markers()[0];
        assert!((m.red - Vec2::new(2.5, 1.0)).norm() < 1e-12, "{:?}", m.red);
        assert!(
            (m.green - Vec2::new(3.5, 1.0)).norm() < 1e-12,
            "{:?}",
            m.green
        );
        assert_eq!(w.bounds().max, Vec2::new(5.0, 3.0));
        let e = World::from_map_str("2D-Map\nLINES\n0 0 x 1\n", "t.map", "t").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
    }
}
