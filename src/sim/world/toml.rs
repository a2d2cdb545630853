//! Our TOML world format (schema in `worlds/README.md`): raw serde structs with
//! `deny_unknown_fields`, so a misspelt key is an error rather than a silent default, resolved
//! into a [`World`] with every value checked. Each error names the key path
//! (`walls[0].points_m`, `boxes[2].size_m[1]`) and what is allowed.

use std::collections::HashSet;

use serde::Deserialize;

use super::doors::DoorSpec;
use super::{
    check_count, Bounds, BoxObstacle, Floor, FloorRegion, FloorTexture, MarkerPair, NamedPose, Rgb,
    ScenarioRegion, Wall, World, WorldError, DEFAULT_BOX_COLOUR, DEFAULT_BOX_HEIGHT_M,
    DEFAULT_MARKER_RADIUS_M, DEFAULT_WALL_COLOUR, DEFAULT_WALL_HEIGHT_M, MAX_COORD_M,
};
use crate::geom::{Pose2, Vec2};

/// Parses a TOML world; `path` is only used in error messages and `default_name` when the
/// file has no `name`.
pub(super) fn parse(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
    let raw: RawWorld = ::toml::from_str(text).map_err(|e| WorldError::Toml {
        path: path.to_string(),
        message: e.to_string(),
    })?;
    raw.resolve(path, default_name)
}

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
    #[serde(default)]
    scenarios: Vec<RawScenario>,
    #[serde(default)]
    doors: Vec<RawDoor>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDoor {
    centre_m: [f64; 2],
    heading_deg: f64,
    width_m: f64,
    post_width_m: Option<f64>,
    post_depth_m: Option<f64>,
    height_m: Option<f64>,
    frame_colour: Option<Rgb>,
    leaf: Option<RawLeaf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLeaf {
    hinge: String,
    open_deg: f64,
    colour: Option<Rgb>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    min_m: [f64; 2],
    max_m: [f64; 2],
    label: String,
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
    /// Coordinates and angles: finite and within ±[`MAX_COORD_M`] (checked before the
    /// obstacle grid is built, which needs a finite extent).
    fn finite(&self, key: impl Fn() -> String, vals: &[f64]) -> Result<(), WorldError> {
        match vals.iter().find(|v| !(v.abs() <= MAX_COORD_M)) {
            None => Ok(()),
            Some(v) => Err(self.err(
                key(),
                format!("holds {v}; allowed are finite numbers within ±{MAX_COORD_M}"),
            )),
        }
    }
    fn positive(&self, key: impl Fn() -> String, v: f64) -> Result<f64, WorldError> {
        if v > 0.0 && v <= MAX_COORD_M {
            Ok(v)
        } else {
            Err(self.err(
                key(),
                format!("is {v}; allowed is a number > 0 and ≤ {MAX_COORD_M}"),
            ))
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
        // Counted before anything is built from them.
        let segments = self.walls.iter().fold(0usize, |n, w| {
            n.saturating_add(w.points_m.len().saturating_sub(usize::from(!w.closed)))
        });
        check_count(path, "walls (segments)", segments)?;
        check_count(path, "boxes", self.boxes.len())?;
        check_count(path, "markers", self.markers.len())?;
        check_count(path, "starts", self.starts.len())?;
        check_count(path, "goals", self.goals.len())?;
        let regions = self.floor.as_ref().map_or(0, |f| f.regions.len());
        check_count(path, "floor regions", regions)?;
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

        check_count(path, "scenarios", self.scenarios.len())?;
        let mut scenarios = Vec::with_capacity(self.scenarios.len());
        for (i, r) in self.scenarios.iter().enumerate() {
            ck.region(|| format!("scenarios[{i}]"), r.min_m, r.max_m)?;
            let label = crate::scenario::Scenario::from_name(&r.label).ok_or_else(|| {
                ck.err(
                    format!("scenarios[{i}].label"),
                    format!(
                        "is {:?}; allowed are \"corridor\", \"open\", \"cluttered\"",
                        r.label
                    ),
                )
            })?;
            scenarios.push(ScenarioRegion {
                min: v2(r.min_m),
                max: v2(r.max_m),
                label,
            });
        }
        check_count(path, "doors", self.doors.len())?;
        let specs = resolve_doors(&ck, &self.doors)?;
        let expanded = super::doors::expand(walls, &specs)
            .map_err(|e| ck.err(format!("doors[{}].{}", e.index, e.key), e.message))?;
        let walls = expanded.walls;
        boxes.extend(expanded.boxes);
        let doors = expanded.doors;
        let starts = resolve_poses(&ck, "starts", self.starts)?;
        let goals = resolve_poses(&ck, "goals", self.goals)?;
        let name = self.name.unwrap_or_else(|| default_name.to_string());
        Ok(
            World::new(name, walls, boxes, floor, markers, starts, goals, bounds)
                .with_scenarios(scenarios)
                .with_doors(doors),
        )
    }
}

fn resolve_doors(ck: &Check, raw: &[RawDoor]) -> Result<Vec<DoorSpec>, WorldError> {
    use super::doors::{
        Hinge, LeafSpec, DEFAULT_FRAME_COLOUR, DEFAULT_LEAF_COLOUR, DEFAULT_POST_DEPTH_M,
        DEFAULT_POST_WIDTH_M, LEAF_OPEN_RANGE_DEG, WIDTH_RANGE_M,
    };
    let mut out = Vec::with_capacity(raw.len());
    for (i, d) in raw.iter().enumerate() {
        ck.finite(|| format!("doors[{i}].centre_m"), &d.centre_m)?;
        ck.finite(|| format!("doors[{i}].heading_deg"), &[d.heading_deg])?;
        let (lo, hi) = WIDTH_RANGE_M;
        if !(d.width_m >= lo && d.width_m <= hi) {
            return Err(ck.err(
                format!("doors[{i}].width_m"),
                format!("is {}; allowed is a clear width of {lo}–{hi} m", d.width_m),
            ));
        }
        let within = |key: &str, v: Option<f64>, default: f64, max: f64| match v {
            None => Ok(default),
            Some(v) if v > 0.0 && v <= max => Ok(v),
            Some(v) => Err(ck.err(
                format!("doors[{i}].{key}"),
                format!("is {v}; allowed is a number > 0 and ≤ {max}"),
            )),
        };
        let post_width_m = within("post_width_m", d.post_width_m, DEFAULT_POST_WIDTH_M, 0.5)?;
        let post_depth_m = within("post_depth_m", d.post_depth_m, DEFAULT_POST_DEPTH_M, 1.0)?;
        let height_m = match d.height_m {
            Some(h) => Some(ck.positive(|| format!("doors[{i}].height_m"), h)?),
            None => None,
        };
        let leaf = match &d.leaf {
            None => None,
            Some(l) => {
                let hinge = match l.hinge.as_str() {
                    "left" => Hinge::Left,
                    "right" => Hinge::Right,
                    other => {
                        return Err(ck.err(
                            format!("doors[{i}].leaf.hinge"),
                            format!("is {other:?}; allowed are \"left\" and \"right\""),
                        ))
                    }
                };
                let (lo, hi) = LEAF_OPEN_RANGE_DEG;
                if !(l.open_deg >= lo && l.open_deg <= hi) {
                    return Err(ck.err(
                        format!("doors[{i}].leaf.open_deg"),
                        format!("is {}; allowed is {lo}–{hi}°", l.open_deg),
                    ));
                }
                Some(LeafSpec {
                    hinge,
                    open_rad: l.open_deg.to_radians(),
                    colour: l.colour.unwrap_or(DEFAULT_LEAF_COLOUR),
                })
            }
        };
        out.push(DoorSpec {
            centre: v2(d.centre_m),
            heading_rad: d.heading_deg.to_radians(),
            width_m: d.width_m,
            post_width_m,
            post_depth_m,
            height_m,
            frame_colour: d.frame_colour.unwrap_or(DEFAULT_FRAME_COLOUR),
            leaf,
        });
    }
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let e = World::from_toml_str(
            "[[scenarios]]\nmin_m = [0.0, 0.0]\nmax_m = [1.0, 1.0]\nlabel = \"hall\"\n",
            "x.toml",
            "x",
        )
        .unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("scenarios[0].label") && s.contains("\"cluttered\""),
            "{s}"
        );
    }

    /// A door parses into the world's doors, cut into its wall; bad values name the key.
    #[test]
    fn doors_parse_and_bad_ones_name_the_key() {
        let room = "[[walls]]\npoints_m = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]\n\
                    closed = true\n[[walls]]\npoints_m = [[3.0, 0.0], [3.0, 4.0]]\n";
        let door = "[[doors]]\ncentre_m = [3.0, 2.0]\nheading_deg = 0.0\nwidth_m = 0.9\n";
        let w = World::from_toml_str(&format!("{room}{door}"), "x.toml", "x").unwrap();
        assert_eq!(w.doors().len(), 1);
        assert_eq!(w.walls().len(), 6);
        assert_eq!(w.boxes().len(), 2);
        let leaf = "[doors.leaf]\nhinge = \"left\"\nopen_deg = 90.0\n";
        let w = World::from_toml_str(&format!("{room}{door}{leaf}"), "x.toml", "x").unwrap();
        assert_eq!(w.boxes().len(), 3);
        for (bad, key) in [
            (door.replace("0.9", "0.3"), "doors[0].width_m"),
            (
                door.replace("[3.0, 2.0]", "[2.0, 2.0]"),
                "doors[0].centre_m",
            ),
            (
                door.replace("heading_deg = 0.0", "heading_deg = 90.0"),
                "doors[0].centre_m",
            ),
            (
                format!("{door}post_width_m = -1.0\n"),
                "doors[0].post_width_m",
            ),
            (
                format!("{door}{}", leaf.replace("left", "up")),
                "doors[0].leaf.hinge",
            ),
            (
                format!("{door}{}", leaf.replace("90.0", "10.0")),
                "doors[0].leaf.open_deg",
            ),
        ] {
            let e = World::from_toml_str(&format!("{room}{bad}"), "x.toml", "x").unwrap_err();
            assert!(e.to_string().contains(key), "{key}: {e}");
        }
    }

    /// The label of a point is the last region holding it; outside every region none.
    #[test]
    fn scenario_regions_label_points_later_regions_winning() {
        let w = World::from_toml_str(
            "[[walls]]\npoints_m = [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]]\nclosed = true\n\
             [[scenarios]]\nmin_m = [0.0, 0.0]\nmax_m = [6.0, 4.0]\nlabel = \"corridor\"\n\
             [[scenarios]]\nmin_m = [5.0, 0.0]\nmax_m = [10.0, 4.0]\nlabel = \"open\"\n",
            "x.toml",
            "x",
        )
        .unwrap();
        use crate::scenario::Scenario;
        assert_eq!(w.scenario_at(Vec2::new(1.0, 1.0)), Some(Scenario::Corridor));
        assert_eq!(w.scenario_at(Vec2::new(5.5, 1.0)), Some(Scenario::Open));
        assert_eq!(w.scenario_at(Vec2::new(9.0, 3.0)), Some(Scenario::Open));
        assert_eq!(w.scenario_at(Vec2::new(11.0, 3.0)), None);
        let all = w.with_label(Scenario::Cluttered);
        assert_eq!(
            all.scenario_at(Vec2::new(1.0, 1.0)),
            Some(Scenario::Cluttered)
        );
    }
}
