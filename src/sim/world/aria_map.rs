//! ARIA/MobileSim `.map` import (what is imported: `worlds/README.md`). Positions are
//! millimetres and headings degrees in the file, converted to m and rad here. `LINES` become
//! walls (zero-length lines, which Mapper3 writes for isolated points, are dropped);
//! `Sim.BoxObstacle` cairns and cairns of any `SectorType` marked `Sim.Obstacle=yes` become
//! boxes (0.5 × 0.5 m, MobileSim's stock box, without an extent); `RobotHome` cairns become
//! starts; `Goal`/`GoalWithHeading` cairns become goals, each with a red/green marker pair
//! 1 m apart across its heading, the goal at their midpoint (thesis §6.1). Laser `DATA`
//! points are not obstacles.

use std::collections::HashSet;

use super::{
    check_count, Bounds, BoxObstacle, Floor, MarkerPair, NamedPose, Wall, World, WorldError,
    DEFAULT_BOX_COLOUR, DEFAULT_BOX_HEIGHT_M, DEFAULT_BOX_SIZE_M, DEFAULT_MARKER_RADIUS_M,
    DEFAULT_WALL_COLOUR, DEFAULT_WALL_HEIGHT_M, GOAL_MARKER_SPACING_M, MAX_COORD_M,
};
use crate::geom::{Pose2, Vec2};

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

/// Parses a `.map` file; `path` is only used in error messages, `default_name` names the
/// world.
pub(super) fn parse(text: &str, path: &str, default_name: &str) -> Result<World, WorldError> {
    let err = |line: usize, message: String| WorldError::Map {
        path: path.to_string(),
        line,
        message,
    };
    let num = |line: usize, what: &str, tok: Option<&String>| -> Result<f64, WorldError> {
        let tok = tok.ok_or_else(|| err(line, format!("missing {what}")))?;
        // Millimetres (headings in degrees share the bound), within ±MAX_COORD_M.
        tok.parse::<f64>()
            .ok()
            .filter(|v| v.abs() <= MAX_COORD_M / MM)
            .ok_or_else(|| {
                err(
                    line,
                    format!(
                        "{what} is `{tok}`; allowed is a finite number within ±{}",
                        MAX_COORD_M / MM
                    ),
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
                    check_count(path, "walls (LINES entries)", walls.len() + 1)?;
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
                    "Cairn" => {
                        check_count(path, "cairns", cairns.len() + 1)?;
                        cairns.push((line_no, t));
                    }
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

    #[test]
    fn map_import_converts_units_and_builds_goal_markers() {
        let text = "2D-Map\nMinPos: -1000 -1000\nMaxPos: 5000 3000\n\
            MapInfo: SectorType \"Name=Crate\" Label=Crate Sim.Obstacle=yes\n\
            Cairn: RobotHome 500 250 90.0 \"\" ICON \"dock\"\n\
            Cairn: GoalWithHeading 3000 1000 90.0 \"\" ICON \"g1\"\n\
            Cairn: Sim.BoxObstacle 2000 0 0.0 \"\" ICON \"b1\" 1800 -300 2200 300\n\
            Cairn: Crate 0 2000 0.0 \"\" ICON \"c\"\n\
            LINES\n-1000 -1000 5000 -1000\n5000 -1000 5000 3000\n5000 3000 -1000 3000\n\
            -1000 3000 -1000 -1000\n0 0 0 0\nDATA\n10 10\n";
        let w = World::from_map_str(text, "t.map", "t").unwrap();
        assert_eq!(w.walls().len(), 4, "the zero-length line is dropped");
        assert_eq!(w.walls()[0].b, Vec2::new(5.0, -1.0));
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
