//! Doors end to end (thesis App. E): a doorway of a shipped world seen through the omni
//! renderer (the floor continues through the gap, not beside it), and the shipped door
//! detector finding a door ahead at the azimuth the world file puts it.

use crate::fixtures::{rig, world};

use omnipilot::geom::{Pose2, Vec2};
use omnipilot::learn::doors::{doors_in_view, DetectorFile, DoorDetector, MATCH_TOLERANCE_RAD};
use omnipilot::model_file::VersionedModel;
use omnipilot::sim::render::{Illumination, OmniRenderer, RenderParams};

/// 2 m in front of the first door of `doors_eval_b.toml`, facing through it.
fn before_the_door() -> (omnipilot::sim::world::World, Pose2, f64) {
    let w = world("doors_eval_b.toml");
    let d = w.doors()[0].clone();
    let n = Vec2::new(d.heading_rad.cos(), d.heading_rad.sin());
    let p = d.centre - n * 2.0;
    (w, Pose2::new(p.x, p.y, d.heading_rad), d.width_m)
}

/// The true floor mask at robot-frame floor points 3 m ahead (past the wall at 2 m): on
/// the door's axis the ray passes the opening and sees the room's floor; 0.9 m to the
/// side it crosses the wall line 0.6 m from the axis, beside the opening (half width
/// ≤ 0.5 m plus an 8 cm post), and sees the wall.
#[test]
fn the_renderer_sees_the_floor_through_the_opening_and_the_wall_beside_it() {
    let (w, pose, width_m) = before_the_door();
    assert!(width_m / 2.0 + 0.08 < 0.6);
    let rig = rig();
    let mut r = OmniRenderer::new(&rig, &w, RenderParams::default()).unwrap();
    let (wpx, hpx) = (r.width_px(), r.height_px());
    let (mut rgb, mut mask) = (vec![0; 3 * wpx * hpx], vec![0; wpx * hpx]);
    r.render(&pose, &Illumination::default(), &mut rgb, &mut mask)
        .unwrap();
    let at = |p: Vec2| {
        let (row, col) = rig.pixel_of_floor_point(p);
        mask[row.round() as usize * wpx + col.round() as usize]
    };
    for y in [-0.1, 0.0, 0.1] {
        assert_eq!(at(Vec2::new(3.0, y)), 255, "through the opening at y {y}");
    }
    for y in [-0.9, 0.9] {
        assert_eq!(at(Vec2::new(3.0, y)), 0, "beside the opening at y {y}");
    }
}

/// The shipped detector (`make doors`) finds the door straight ahead within the match
/// tolerance of its true azimuth (0), from a noise-free frame of a held-out world.
#[test]
fn the_shipped_detector_finds_the_door_ahead() {
    let (w, pose, _) = before_the_door();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/doors_rf.json");
    let file = DetectorFile::load(&path).unwrap();
    let views = doors_in_view(&w, &pose, &file.label_rule);
    let ahead = views.iter().find(|v| v.door == 0).unwrap();
    assert!(
        ahead.detectable && ahead.azimuth_rad.abs() < 1e-9,
        "{ahead:?}"
    );
    let rig = rig();
    let mut detector = DoorDetector::new(file, &rig).unwrap();
    let mut r = OmniRenderer::new(&rig, &w, RenderParams::default()).unwrap();
    let (wpx, hpx) = (r.width_px(), r.height_px());
    let (mut rgb, mut mask) = (vec![0; 3 * wpx * hpx], vec![0; wpx * hpx]);
    r.render(&pose, &Illumination::default(), &mut rgb, &mut mask)
        .unwrap();
    let mut found = Vec::new();
    detector.process(&rgb, &mut found).unwrap();
    assert!(
        found
            .iter()
            .any(|d| d.azimuth_rad.abs() <= MATCH_TOLERANCE_RAD),
        "detections {found:?}"
    );
}
