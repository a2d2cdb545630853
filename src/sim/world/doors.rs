//! Doorways (`[[doors]]` in a world TOML, thesis App. E): a gap in a wall with a frame post
//! on each side and optionally an open door leaf, expanded once into the existing geometry —
//! the wall segment split at the gap, the posts and the leaf as thin boxes of their colour —
//! so the sonar, the collisions and the omni renderer see a door with no special case.
//!
//! A door is given by its opening's centre, the direction of passage `heading` (the normal
//! of the wall it sits in) and the clear width between the posts. It must sit on exactly one
//! wall segment: the centre within [`ON_WALL_TOLERANCE_M`] of the segment's line and the
//! segment perpendicular to the heading within [`PERPENDICULAR_TOLERANCE_DEG`]; the opening
//! and both posts must fit on that segment. The wall is cut over the opening plus the posts
//! (the wall's pieces end against the posts' outer faces); a post is `post_width_m` along
//! the wall and `post_depth_m` across it (centred on the wall line, so it stands out of both
//! faces), as tall as the wall unless given. No lintel: the renderer's surfaces rise from
//! the floor, and the simulated mirror sees at most 15° above the horizon from 0.45 m, so a
//! lintel at 2 m would enter the image only from 5.8 m away.
//!
//! Frames: `u` is the heading rotated by −90° (the right-hand side seen walking through
//! along `heading`), `n` the heading. The left post is at centre − (w/2 + pw/2)·u, the right
//! one at centre + (w/2 + pw/2)·u. A leaf hinges on the inner edge of one post's face on
//! the heading side and is opened by `open_deg` from closed (across the opening) towards
//! `n`: 90° stands it perpendicular to the wall, 180° folds it back flat onto the wall.

use crate::geom::Vec2;

use super::{BoxObstacle, Rgb, Wall};

/// How far the door's centre may lie from its wall segment's line (m).
pub const ON_WALL_TOLERANCE_M: f64 = 0.02;
/// How far from perpendicular to the heading the wall segment may run (degrees).
pub const PERPENDICULAR_TOLERANCE_DEG: f64 = 1.0;
/// Clear widths accepted (m): a 0.5 m gap still passes the 0.38 m wide P3-DX; 2 m is a
/// double door.
pub const WIDTH_RANGE_M: (f64, f64) = (0.5, 2.0);
/// Default frame post: 8 cm along the wall (a wooden frame's face), 15 cm across (a frame
/// embracing a 10–12 cm partition), the colour of dark-stained wood.
pub const DEFAULT_POST_WIDTH_M: f64 = 0.08;
pub const DEFAULT_POST_DEPTH_M: f64 = 0.15;
pub const DEFAULT_FRAME_COLOUR: Rgb = [90, 60, 40];
/// Door leaf thickness (m) and default colour.
pub const LEAF_THICKNESS_M: f64 = 0.04;
pub const DEFAULT_LEAF_COLOUR: Rgb = [170, 130, 90];
/// Leaf opening angles accepted (degrees): below 45° the leaf closes more than ~30 % of the
/// opening (1 − cos 45°), which is a half-closed door, not a doorway.
pub const LEAF_OPEN_RANGE_DEG: (f64, f64) = (45.0, 180.0);

/// Which post a leaf hangs on, seen walking through along the heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hinge {
    Left,
    Right,
}

/// An open door leaf.
#[derive(Debug, Clone, PartialEq)]
pub struct LeafSpec {
    pub hinge: Hinge,
    pub open_rad: f64,
    pub colour: Rgb,
}

/// A door as the world file gives it (already checked for ranges by the parser).
#[derive(Debug, Clone, PartialEq)]
pub struct DoorSpec {
    pub centre: Vec2,
    pub heading_rad: f64,
    pub width_m: f64,
    pub post_width_m: f64,
    pub post_depth_m: f64,
    /// `None`: the height of the wall it sits in.
    pub height_m: Option<f64>,
    pub frame_colour: Rgb,
    pub leaf: Option<LeafSpec>,
}

/// A door of a loaded world: where it is, for ground truth (door detection) and plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Door {
    /// Centre of the opening, on the wall line.
    pub centre: Vec2,
    /// Direction of passage (the wall's normal); the door is the same from both sides.
    pub heading_rad: f64,
    /// Clear width between the posts.
    pub width_m: f64,
    pub post_width_m: f64,
    pub post_depth_m: f64,
    pub height_m: f64,
}

impl Door {
    /// The unit vector along the wall, to the right seen along the heading.
    pub fn along(&self) -> Vec2 {
        let (s, c) = self.heading_rad.sin_cos();
        Vec2::new(s, -c)
    }
    /// Centres of the left and right posts.
    pub fn post_centres(&self) -> [Vec2; 2] {
        let off = self.along() * (self.width_m / 2.0 + self.post_width_m / 2.0);
        [self.centre - off, self.centre + off]
    }
}

/// What is wrong with a door, for the parser to report under `doors[index].key`.
#[derive(Debug, Clone, PartialEq)]
pub struct DoorError {
    pub index: usize,
    pub key: &'static str,
    pub message: String,
}

/// What [`expand`] makes of a world's walls and doors.
#[derive(Debug, Clone, PartialEq)]
pub struct Expanded {
    /// The walls with the doors cut out.
    pub walls: Vec<Wall>,
    /// Posts and leaves, to append to the world's boxes.
    pub boxes: Vec<BoxObstacle>,
    pub doors: Vec<Door>,
}

/// Cuts every door into `walls`. Doors are placed in order, so two doors may share one
/// original wall segment.
pub fn expand(mut walls: Vec<Wall>, specs: &[DoorSpec]) -> Result<Expanded, DoorError> {
    let mut boxes = Vec::with_capacity(3 * specs.len());
    let mut doors = Vec::with_capacity(specs.len());
    for (index, d) in specs.iter().enumerate() {
        let err = |key: &'static str, message: String| DoorError {
            index,
            key,
            message,
        };
        let n = Vec2::new(d.heading_rad.cos(), d.heading_rad.sin());
        let max_cos = (90.0 - PERPENDICULAR_TOLERANCE_DEG).to_radians().cos();
        let half_cut_m = d.width_m / 2.0 + d.post_width_m;
        // Candidate segments: the centre on the line, the segment across the heading.
        let candidates: Vec<usize> = walls
            .iter()
            .enumerate()
            .filter(|(_, w)| {
                let seg = w.b - w.a;
                let len = seg.norm();
                let t = (d.centre - w.a).dot(seg) / len;
                let off = (d.centre - w.a).cross(seg).abs() / len;
                off <= ON_WALL_TOLERANCE_M
                    && (seg.dot(n) / len).abs() <= max_cos
                    && t > -ON_WALL_TOLERANCE_M
                    && t < len + ON_WALL_TOLERANCE_M
            })
            .map(|(i, _)| i)
            .collect();
        let wi = match candidates.as_slice() {
            [one] => *one,
            [] => {
                return Err(err(
                    "centre_m",
                    format!(
                        "({}, {}) m lies on no wall segment running across heading_deg {:.1}; \
                         allowed is a centre within {ON_WALL_TOLERANCE_M} m of a wall segment \
                         perpendicular to the heading (within {PERPENDICULAR_TOLERANCE_DEG}°)",
                        d.centre.x,
                        d.centre.y,
                        d.heading_rad.to_degrees()
                    ),
                ))
            }
            _ => {
                return Err(err(
                    "centre_m",
                    format!(
                        "({}, {}) m lies on {} wall segments; allowed is a door on exactly one \
                         (e.g. not at a corner or on two overlapping walls)",
                        d.centre.x,
                        d.centre.y,
                        candidates.len()
                    ),
                ))
            }
        };
        let wall = walls[wi].clone();
        let seg = wall.b - wall.a;
        let len = seg.norm();
        let dir = seg * (1.0 / len);
        let t_c = (d.centre - wall.a).dot(dir);
        if t_c - half_cut_m < 0.0 || t_c + half_cut_m > len {
            return Err(err(
                "width_m",
                format!(
                    "the opening with its posts ({:.3} m) does not fit on its wall segment \
                     ({}, {})–({}, {}), which extends {:.3} m and {:.3} m either side of the \
                     centre; allowed is a door whose opening and posts lie on one segment",
                    2.0 * half_cut_m,
                    wall.a.x,
                    wall.a.y,
                    wall.b.x,
                    wall.b.y,
                    t_c,
                    len - t_c
                ),
            ));
        }
        // The centre snapped onto the wall line.
        let centre = wall.a + dir * t_c;
        let height_m = d.height_m.unwrap_or(wall.height_m);
        let mut pieces = Vec::with_capacity(2);
        for (from, to) in [(0.0, t_c - half_cut_m), (t_c + half_cut_m, len)] {
            // A piece shorter than 1 mm is the door ending exactly at the segment's end.
            if to - from > 1e-3 {
                pieces.push(Wall {
                    a: wall.a + dir * from,
                    b: wall.a + dir * to,
                    ..wall.clone()
                });
            }
        }
        walls.splice(wi..=wi, pieces);

        let door = Door {
            centre,
            heading_rad: d.heading_rad,
            width_m: d.width_m,
            post_width_m: d.post_width_m,
            post_depth_m: d.post_depth_m,
            height_m,
        };
        let u = door.along();
        let along_rad = u.y.atan2(u.x);
        for p in door.post_centres() {
            boxes.push(BoxObstacle {
                centre: p,
                size_x_m: d.post_width_m,
                size_y_m: d.post_depth_m,
                heading_rad: along_rad,
                height_m,
                colour: d.frame_colour,
            });
        }
        if let Some(leaf) = &d.leaf {
            let s = match leaf.hinge {
                Hinge::Left => -1.0,
                Hinge::Right => 1.0,
            };
            let hinge = centre
                + u * (s * (d.width_m / 2.0 + LEAF_THICKNESS_M / 2.0))
                + n * (d.post_depth_m / 2.0);
            let (so, co) = leaf.open_rad.sin_cos();
            let leaf_dir = u * (-s * co) + n * so;
            boxes.push(BoxObstacle {
                centre: hinge + leaf_dir * (d.width_m / 2.0),
                size_x_m: d.width_m,
                size_y_m: LEAF_THICKNESS_M,
                heading_rad: leaf_dir.y.atan2(leaf_dir.x),
                height_m,
                colour: leaf.colour,
            });
        }
        doors.push(door);
    }
    Ok(Expanded {
        walls,
        boxes,
        doors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::{Floor, World, DEFAULT_WALL_COLOUR};

    fn wall(a: [f64; 2], b: [f64; 2]) -> Wall {
        Wall {
            a: Vec2::new(a[0], a[1]),
            b: Vec2::new(b[0], b[1]),
            height_m: 1.0,
            colour: DEFAULT_WALL_COLOUR,
        }
    }

    fn spec(x: f64, y: f64, heading_deg: f64, width_m: f64) -> DoorSpec {
        DoorSpec {
            centre: Vec2::new(x, y),
            heading_rad: heading_deg.to_radians(),
            width_m,
            post_width_m: DEFAULT_POST_WIDTH_M,
            post_depth_m: DEFAULT_POST_DEPTH_M,
            height_m: None,
            frame_colour: DEFAULT_FRAME_COLOUR,
            leaf: None,
        }
    }

    /// A 10 m × 4 m room split by a wall at x = 5 with one door in it.
    fn world_with(door: DoorSpec) -> (World, Vec<Door>) {
        let walls = vec![
            wall([0.0, 0.0], [10.0, 0.0]),
            wall([10.0, 0.0], [10.0, 4.0]),
            wall([10.0, 4.0], [0.0, 4.0]),
            wall([0.0, 4.0], [0.0, 0.0]),
            wall([5.0, 0.0], [5.0, 4.0]),
        ];
        let Expanded {
            walls,
            boxes,
            doors,
        } = expand(walls, &[door]).unwrap();
        let w = World::new(
            "t".into(),
            walls,
            boxes,
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        );
        (w, doors)
    }

    /// The gap is free: a ray along the heading through the opening's centre crosses the
    /// partition and stops at the far wall (5 m on), while rays 0.1 m beside the opening
    /// stop at the partition; the posts stand where the closed form puts them.
    #[test]
    fn the_opening_is_free_and_the_posts_are_where_specified() {
        let (w, doors) = world_with(spec(5.0, 1.5, 0.0, 0.9));
        let d = &doors[0];
        // From x = 2 along +x through (5, 1.5): the far wall at x = 10.
        let r = w.raycast(Vec2::new(2.0, 1.5), 0.0, 20.0).unwrap();
        assert!((r - 8.0).abs() < 1e-9, "{r}");
        // Just inside the opening, 1 cm from the post's inner face: free.
        for y in [1.5 - 0.45 + 0.01, 1.5 + 0.45 - 0.01] {
            let r = w.raycast(Vec2::new(2.0, y), 0.0, 20.0).unwrap();
            assert!((r - 8.0).abs() < 1e-9, "y {y}: {r}");
        }
        // Through a post (its front face at x = 5 − depth/2) and beside it, on the wall.
        for (y, expect) in [
            (1.5 + 0.45 + 0.04, 3.0 - DEFAULT_POST_DEPTH_M / 2.0),
            (1.5 - 0.45 - 0.04, 3.0 - DEFAULT_POST_DEPTH_M / 2.0),
            (1.5 + 0.45 + 0.2, 3.0),
            (1.5 - 0.45 - 0.2, 3.0),
        ] {
            let r = w.raycast(Vec2::new(2.0, y), 0.0, 20.0).unwrap();
            assert!((r - expect).abs() < 1e-9, "y {y}: {r} (expected {expect})");
        }
        // Heading +x: the right-hand side is −y, so the left post is at +y.
        let [left, right] = d.post_centres();
        let off = 0.45 + DEFAULT_POST_WIDTH_M / 2.0;
        assert!(
            (left - Vec2::new(5.0, 1.5 + off)).norm() < 1e-12,
            "{left:?}"
        );
        assert!(
            (right - Vec2::new(5.0, 1.5 - off)).norm() < 1e-12,
            "{right:?}"
        );
        for b in w.boxes() {
            assert!(b.contains(left) || b.contains(right));
            assert!((b.size_x_m - DEFAULT_POST_WIDTH_M).abs() < 1e-12);
            assert_eq!(b.colour, DEFAULT_FRAME_COLOUR);
            assert_eq!(b.height_m, 1.0);
        }
        // The partition is two pieces ending at the posts' outer faces.
        let pieces: Vec<&Wall> = w
            .walls()
            .iter()
            .filter(|x| x.a.x == 5.0 && x.b.x == 5.0)
            .collect();
        assert_eq!(pieces.len(), 2);
        let cut = 0.45 + DEFAULT_POST_WIDTH_M;
        assert!((pieces[0].b.y - (1.5 - cut)).abs() < 1e-12);
        assert!((pieces[1].a.y - (1.5 + cut)).abs() < 1e-12);
        // The robot fits through: its footprint centred in the opening is clear.
        let p = crate::geom::Pose2::new(5.0, 1.5, 0.0);
        assert!(!w.footprint_intersects(&p));
    }

    /// A leaf opened 90° hinged right stands perpendicular to the wall on the heading side,
    /// its inner face flush with the opening's edge, and leaves the opening free.
    #[test]
    fn an_open_leaf_stands_beside_the_opening() {
        let mut s = spec(5.0, 2.0, 0.0, 1.0);
        s.leaf = Some(LeafSpec {
            hinge: Hinge::Right,
            open_rad: std::f64::consts::FRAC_PI_2,
            colour: DEFAULT_LEAF_COLOUR,
        });
        let (w, _) = world_with(s);
        assert_eq!(w.boxes().len(), 3);
        let leaf = &w.boxes()[2];
        // Right of heading +x is −y: the leaf spans y ∈ [1.5 − t, 1.5] and
        // x ∈ [5 + depth/2, 5 + depth/2 + 1].
        let c = leaf.centre;
        assert!(
            (c.x - (5.0 + DEFAULT_POST_DEPTH_M / 2.0 + 0.5)).abs() < 1e-12,
            "{c:?}"
        );
        assert!(
            (c.y - (1.5 - LEAF_THICKNESS_M / 2.0)).abs() < 1e-12,
            "{c:?}"
        );
        let r = w.raycast(Vec2::new(2.0, 2.0), 0.0, 20.0).unwrap();
        assert!((r - 8.0).abs() < 1e-9, "{r}");
        // A ray along −y at x = 5.6 from the door's axis meets the leaf's face at y = 1.5.
        let r = w
            .raycast(Vec2::new(5.6, 2.0), -std::f64::consts::FRAC_PI_2, 20.0)
            .unwrap();
        assert!((r - 0.5).abs() < 1e-9, "{r}");
    }

    #[test]
    fn doors_off_a_wall_or_too_wide_are_refused_naming_the_key() {
        let walls = vec![wall([0.0, 0.0], [3.0, 0.0])];
        let e = expand(walls.clone(), &[spec(1.5, 0.1, 90.0, 0.9)]).unwrap_err();
        assert_eq!(e.key, "centre_m");
        assert!(e.message.contains("no wall segment"), "{}", e.message);
        // On the wall but heading along it.
        let e = expand(walls.clone(), &[spec(1.5, 0.0, 0.0, 0.9)]).unwrap_err();
        assert_eq!(e.key, "centre_m");
        let e = expand(walls.clone(), &[spec(0.4, 0.0, 90.0, 0.9)]).unwrap_err();
        assert_eq!(e.key, "width_m");
        assert!(e.message.contains("does not fit"), "{}", e.message);
        // Two doors on one segment: both cut.
        let e = expand(
            walls,
            &[spec(0.8, 0.0, 90.0, 0.8), spec(2.2, 0.0, -90.0, 0.8)],
        )
        .unwrap();
        assert_eq!((e.walls.len(), e.boxes.len(), e.doors.len()), (3, 4, 2));
    }
}
