//! Simulation worlds: walls, box obstacles, doorways (`world/doors.rs`: cut into the walls
//! and boxes when loaded), floor appearance, homing markers, named start and goal poses,
//! and the geometry queries the simulator runs every tick.
//!
//! Worlds come from our TOML format (`world/toml.rs`, schema in `worlds/README.md`) or from
//! an ARIA/MobileSim `.map` file (`world/aria_map.rs`); both are converted to SI units (m, rad)
//! at that edge, so everything here is in metres and radians. Every obstacle is reduced once, at
//! construction, to line segments filed in a uniform grid (`sim::edge_grid`); the queries
//! (`raycast`, `distance_to_obstacle_m`, `footprint_intersects`, `footprint_clearance_m`)
//! visit only nearby cells and allocate nothing.
//!
//! A loaded world is checked for what would make a run meaningless: at least one wall, at
//! most [`MAX_ELEMENTS`] of each element (a world of 10⁶ walls took 3.3 GB), coordinates
//! within ±[`MAX_COORD_M`], and every start pose inside the bounds, with the robot's
//! footprint clear of walls and boxes, and enclosed (rays every degree from it hit an
//! obstacle), so the robot cannot drive off the map.

mod aria_map;
pub mod doors;
mod toml;

use std::path::Path;

use serde::Deserialize;

use crate::geom::{Pose2, Vec2};
use crate::robot::params::{footprint_corners, LENGTH_M, WIDTH_M};
use crate::sim::edge_grid::{Edge, EdgeGrid};

pub use crate::sim::edge_grid::{cone_segment_distance, point_segment_distance};
pub use doors::Door;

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

/// An axis-aligned rectangle of the world labelled with its scenario (`[[scenarios]]`;
/// the labelling rule is in `worlds/README.md`).
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioRegion {
    pub min: Vec2,
    pub max: Vec2,
    pub label: crate::scenario::Scenario,
}

impl ScenarioRegion {
    /// Whether `p` lies inside (boundary included).
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }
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
    #[error("world file {path}: {count} {what}; allowed are at most {MAX_ELEMENTS}")]
    TooMany {
        path: String,
        what: &'static str,
        count: usize,
    },
    #[error("world file {path}: {what}: {message}")]
    Implausible {
        path: String,
        what: String,
        message: String,
    },
}

/// Most walls (segments), boxes, markers, starts, goals or floor regions a world may have:
/// the largest shipped world has 40 walls, a building-sized MobileSim map a few thousand
/// lines; 100 000 keeps the obstacle grid under a few hundred MB.
pub const MAX_ELEMENTS: usize = 100_000;
/// Largest coordinate magnitude accepted (m): a 20 km square holds any building.
pub const MAX_COORD_M: f64 = 10_000.0;
/// Rays cast from each start to check that it is enclosed, evenly over the full turn.
const ENCLOSURE_RAYS: usize = 360;

/// Refuses an element count above [`MAX_ELEMENTS`].
pub(crate) fn check_count(path: &str, what: &'static str, count: usize) -> Result<(), WorldError> {
    if count > MAX_ELEMENTS {
        return Err(WorldError::TooMany {
            path: path.to_string(),
            what,
            count,
        });
    }
    Ok(())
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
    /// Scenario labels; later regions win where they overlap.
    scenarios: Vec<ScenarioRegion>,
    /// Bounding boxes of `boxes`, same order, for the containment tests.
    box_aabbs: Vec<(Vec2, Vec2)>,
    /// Doorways (already cut into `walls`, their posts and leaves in `boxes`).
    doors: Vec<Door>,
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
            scenarios: Vec::new(),
            box_aabbs,
            doors: Vec::new(),
        }
    }

    /// The same world with these doors recorded (their geometry must already be in the
    /// walls and boxes: [`doors::expand`]).
    pub fn with_doors(mut self, doors: Vec<Door>) -> Self {
        self.doors = doors;
        self
    }

    /// The doorways, in file order.
    pub fn doors(&self) -> &[Door] {
        &self.doors
    }

    /// The same world with these scenario regions (later ones win where they overlap).
    pub fn with_scenarios(mut self, scenarios: Vec<ScenarioRegion>) -> Self {
        self.scenarios = scenarios;
        self
    }

    /// The same world labelled `label` throughout (`--label`: an ARIA `.map` or any world
    /// that is one scenario), replacing its regions by one over its bounds.
    pub fn with_label(self, label: crate::scenario::Scenario) -> Self {
        let b = self.bounds;
        self.with_scenarios(vec![ScenarioRegion {
            min: b.min,
            max: b.max,
            label,
        }])
    }

    /// The scenario regions, in file order.
    pub fn scenarios(&self) -> &[ScenarioRegion] {
        &self.scenarios
    }

    /// The scenario label at `p`: the last region holding it, `None` outside every region.
    pub fn scenario_at(&self, p: Vec2) -> Option<crate::scenario::Scenario> {
        self.scenarios
            .iter()
            .rev()
            .find(|r| r.contains(p))
            .map(|r| r.label)
    }

    /// Loads a world by extension: `.toml` (our format) or `.map` (ARIA/MobileSim), at
    /// most [`crate::files::WORLD`]'s size.
    pub fn load(path: impl AsRef<Path>) -> Result<World, WorldError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let text = crate::files::read_to_string(path, crate::files::WORLD).map_err(|source| {
            WorldError::Io {
                path: shown.clone(),
                source,
            }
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

    /// Parses our TOML world format and checks it ([`World::check_plausible`]); `path` is
    /// only used in error messages and `default_name` when the file has no `name`.
    pub fn from_toml_str(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
        let world = toml::parse(text, path, default_name)?;
        world.check_plausible(path)?;
        Ok(world)
    }

    /// Parses an ARIA/MobileSim `.map` file (see `worlds/README.md` for what is imported) and
    /// checks it ([`World::check_plausible`]).
    pub fn from_map_str(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
        let world = aria_map::parse(text, path, default_name)?;
        world.check_plausible(path)?;
        Ok(world)
    }

    /// The checks of the module docs; `path` names the file in the error.
    pub fn check_plausible(&self, path: &str) -> Result<(), WorldError> {
        let bad = |what: String, message: String| WorldError::Implausible {
            path: path.to_string(),
            what,
            message,
        };
        if self.walls.is_empty() {
            return Err(bad(
                "walls".into(),
                "the world has none; allowed is a world with at least one wall around the robot"
                    .into(),
            ));
        }
        for (what, count) in [
            ("walls", self.walls.len()),
            ("boxes", self.boxes.len()),
            ("markers", self.markers.len()),
            ("starts", self.starts.len()),
            ("goals", self.goals.len()),
            ("floor regions", self.floor.regions.len()),
        ] {
            check_count(path, what, count)?;
        }
        let far = |p: Vec2| !(p.x.abs() <= MAX_COORD_M && p.y.abs() <= MAX_COORD_M);
        let points = self
            .walls
            .iter()
            .flat_map(|w| [w.a, w.b])
            .chain(self.boxes.iter().flat_map(|b| b.corners()))
            .chain([self.bounds.min, self.bounds.max]);
        if let Some(p) = points.into_iter().find(|p| far(*p)) {
            return Err(bad(
                "extent".into(),
                format!(
                    "a point at ({}, {}) m; allowed are coordinates within ±{MAX_COORD_M} m",
                    p.x, p.y
                ),
            ));
        }
        let Bounds { min, max } = self.bounds;
        // The longest ray inside the bounds, plus a margin for starts on their edge.
        let reach_m = (max - min).norm() + 1.0;
        for s in &self.starts {
            let p = s.pose;
            let what = || {
                format!(
                    "start `{}` at ({}, {}) m, heading {:.1}°",
                    s.name,
                    p.x_m,
                    p.y_m,
                    p.heading_rad.to_degrees()
                )
            };
            if !(p.x_m >= min.x && p.x_m <= max.x && p.y_m >= min.y && p.y_m <= max.y) {
                return Err(bad(
                    what(),
                    format!(
                        "lies outside the world bounds ({}, {})..({}, {}) m; allowed is a start \
                         inside them",
                        min.x, min.y, max.x, max.y
                    ),
                ));
            }
            if self.footprint_intersects(&p) {
                return Err(bad(
                    what(),
                    format!(
                        "the robot's footprint ({LENGTH_M} × {WIDTH_M} m) overlaps a wall or \
                         box; allowed is a start with the whole robot on free floor"
                    ),
                ));
            }
            for k in 0..ENCLOSURE_RAYS {
                let dir_rad = k as f64 * std::f64::consts::TAU / ENCLOSURE_RAYS as f64;
                if self.raycast(p.position(), dir_rad, reach_m).is_none() {
                    return Err(bad(
                        what(),
                        format!(
                            "is not enclosed: the ray at {:.0}° meets no wall or box; allowed is \
                             a start the walls close in, so the robot cannot leave the map",
                            dir_rad.to_degrees()
                        ),
                    ));
                }
            }
        }
        Ok(())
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

    /// Distance from `origin` to the nearest wall or box edge inside the cone of half-angle
    /// `half_rad` (< 90°) about the direction `axis_rad`, if one lies within `max_range_m`
    /// (what a sonar beam reports: the nearest reflector anywhere in its cone).
    pub fn cone_range_m(
        &self,
        origin: Vec2,
        axis_rad: f64,
        half_rad: f64,
        max_range_m: f64,
    ) -> Option<f64> {
        let (s, c) = axis_rad.sin_cos();
        let axis = Vec2::new(c, s);
        let d = self.grid.nearest_within(origin, origin, max_range_m, |e| {
            cone_segment_distance(origin, axis, half_rad, e.a, e.b)
        });
        d.is_finite().then_some(d)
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
}
