//! The omni renderer against independent computations: its true floor mask against a
//! geometric ray cast through the camera model and the world's own queries, homing markers
//! at the pixel `world2cam` predicts, determinism by seed, and the floor textures and
//! illumination it offers.

use crate::fixtures::{rig, world};

use omnipilot::geom::{Pose2, Vec2};
use omnipilot::omni::lut::flags;
use omnipilot::omni::{LutParams, OmniLut};
use omnipilot::sim::render::{
    Illumination, JpegRoundTrip, OmniRenderer, RenderParams, SensorNoise,
};
use omnipilot::sim::world::{point_segment_distance, Floor, FloorTexture, MarkerPair, Wall, World};

/// Height of the obstacle whose edge passes through `q` (the highest if several meet there).
fn obstacle_height_at(world: &World, q: Vec2) -> Option<f64> {
    let mut best: Option<f64> = None;
    let mut consider = |h: f64| best = Some(best.map_or(h, |b: f64| b.max(h)));
    for w in world.walls() {
        if point_segment_distance(q, w.a, w.b) < 1e-6 {
            consider(w.height_m);
        }
    }
    for b in world.boxes() {
        let c = b.corners();
        if (0..4).any(|i| point_segment_distance(q, c[i], c[(i + 1) % 4]) < 1e-6) {
            consider(b.height_m);
        }
    }
    best
}

/// The independent verdict for a floor-candidate pixel whose floor point is `p_world` at
/// horizontal range `range_m` from the camera: Some(true) floor, Some(false) an obstacle
/// hides it, None too close to call (an edge within `tol_rad` of the ray, a range within
/// 3 %, or a box top the ray might come down onto).
fn expected_floor(
    world: &World,
    pose: &Pose2,
    p_world: Vec2,
    camera_height_m: f64,
    tol_rad: f64,
) -> Option<bool> {
    let o = pose.position();
    let d = p_world - o;
    let range_m = d.norm();
    let az = d.y.atan2(d.x);
    let verdict = |az: f64| -> Option<bool> {
        match world.raycast(o, az, range_m) {
            None => Some(true),
            Some(hit_m) => {
                if hit_m > 0.97 * range_m {
                    return None;
                }
                let q = o + Vec2::new(az.cos(), az.sin()) * hit_m;
                let h = obstacle_height_at(world, q)?;
                // Height of the ray above the floor where it crosses the edge.
                let z = camera_height_m * (1.0 - hit_m / range_m);
                if h >= z + 0.01 {
                    Some(false)
                } else {
                    None
                }
            }
        }
    };
    let centre = verdict(az)?;
    for side in [-tol_rad, tol_rad] {
        if verdict(az + side)? != centre {
            return None;
        }
    }
    Some(centre)
}

#[test]
fn true_floor_mask_agrees_with_an_independent_ray_cast() {
    let rig = rig();
    let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
    let (w, h) = (lut.width_px(), lut.height_px());
    let mut rgb = vec![0u8; 3 * w * h];
    let mut mask = vec![0u8; w * h];
    // 0.3° covers the renderer's 0.125° bucket quantisation plus a pixel's width at the rim.
    let tol_rad = 0.3f64.to_radians();
    let cases = [
        ("office.toml", Pose2::new(1.5, 0.0, 0.0)),
        ("office.toml", Pose2::new(5.0, 3.5, 2.0)),
        ("office.toml", Pose2::new(15.0, 3.0, -0.7)),
        ("office.toml", Pose2::new(10.0, -3.0, 1.2)),
        ("cluttered_room.toml", Pose2::new(1.0, 1.0, 0.3)),
        ("cluttered_room.toml", Pose2::new(4.0, 3.2, -2.5)),
        ("corridor_straight.toml", Pose2::new(3.0, 0.4, 0.1)),
    ];
    for (name, pose) in cases {
        let world = world(name);
        assert!(world.footprint_clearance_m(&pose) > 0.05, "{name} {pose:?}");
        let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
        renderer
            .render(&pose, &Illumination::default(), &mut rgb, &mut mask)
            .unwrap();
        let (mut checked, mut floor, mut wrong) = (0usize, 0usize, 0usize);
        for (i, &fl) in lut.flags().iter().enumerate() {
            if fl & flags::FLOOR == 0 {
                assert_eq!(
                    mask[i], 0,
                    "{name}: non-floor pixel {i} (flags {fl}) in the mask"
                );
                continue;
            }
            if i % 5 != 0 {
                continue;
            }
            let [x, y] = lut.floor_xy_m()[i];
            let p_world = pose.transform_point(Vec2::new(x as f64, y as f64));
            let Some(expect) = expected_floor(&world, &pose, p_world, rig.camera_height_m, tol_rad)
            else {
                continue;
            };
            checked += 1;
            floor += expect as usize;
            if expect != (mask[i] == 255) {
                wrong += 1;
            }
        }
        assert!(
            checked > 10_000 && floor > 2_000 && checked - floor > 2_000,
            "{name} {pose:?}: {checked} checked, {floor} floor"
        );
        // Exclusions leave only pixels whose verdict is unambiguous: no disagreement at all.
        assert_eq!(
            wrong, 0,
            "{name} {pose:?}: {wrong} of {checked} pixels disagree"
        );
    }
}

/// An open floor (one far wall so the world has bounds) with one homing pair.
fn marker_world(red: Vec2, green: Vec2, radius_m: f64) -> World {
    World::new(
        "markers".into(),
        vec![Wall {
            a: Vec2::new(-20.0, -20.0),
            b: Vec2::new(20.0, 20.0 + 1e-3),
            height_m: 0.1,
            colour: [200, 200, 200],
        }],
        vec![],
        Floor {
            texture: FloorTexture::Plain,
            colours: vec![[150, 150, 150]],
            regions: vec![],
        },
        vec![MarkerPair {
            name: "m".into(),
            red,
            green,
            radius_m,
        }],
        vec![],
        vec![],
        None,
    )
}

#[test]
fn markers_appear_where_world2cam_predicts() {
    let rig = rig();
    let pose = Pose2::new(2.0, -1.0, 0.4);
    // Robot-frame marker positions at 0.6–2 m in different directions.
    let cases = [
        (Vec2::new(1.0, 0.3), Vec2::new(0.8, -0.5)),
        (Vec2::new(-0.6, 1.2), Vec2::new(0.2, 2.0)),
        (Vec2::new(-1.5, -0.4), Vec2::new(0.0, -0.9)),
    ];
    let mut rgb = vec![0u8; 3 * 640 * 480];
    let mut mask = vec![0u8; 640 * 480];
    for (red_r, green_r) in cases {
        let world = marker_world(
            pose.transform_point(red_r),
            pose.transform_point(green_r),
            0.04,
        );
        let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
        renderer
            .render(&pose, &Illumination::default(), &mut rgb, &mut mask)
            .unwrap();
        for (p_robot, is_red) in [(red_r, true), (green_r, false)] {
            let (mut sr, mut sc, mut count) = (0.0, 0.0, 0usize);
            for row in 0..480 {
                for col in 0..640 {
                    let o = 3 * (row * 640 + col);
                    let (r, g, b) = (rgb[o] as i32, rgb[o + 1] as i32, rgb[o + 2] as i32);
                    let hit = if is_red {
                        r > 150 && g < 80 && b < 80
                    } else {
                        g > 120 && r < 80 && b < 100
                    };
                    if hit {
                        assert_eq!(mask[row * 640 + col], 255, "markers count as floor");
                        sr += row as f64;
                        sc += col as f64;
                        count += 1;
                    }
                }
            }
            assert!(count >= 4, "{p_robot:?}: only {count} marker pixels");
            let (er, ec) = rig.pixel_of_floor_point(p_robot);
            let err = (sr / count as f64 - er).hypot(sc / count as f64 - ec);
            // Pixel centres sample the disc: its centroid is within a pixel of the projected
            // centre (the projection's curvature over 4 cm shifts it < 0.1 px).
            assert!(
                err <= 1.5,
                "{p_robot:?}: centroid {:.2},{:.2} vs world2cam {er:.2},{ec:.2} ({err:.2} px, {count} px)",
                sr / count as f64,
                sc / count as f64
            );
        }
    }
}

#[test]
fn frames_are_deterministic_for_a_seed() {
    let rig = rig();
    let world = world("office.toml");
    let pose = Pose2::new(4.5, 0.2, 1.3);
    let n = 640 * 480;
    let frame = |seed: u64| {
        let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
        let mut noise = SensorNoise::new(3.0, seed).unwrap();
        let mut jpeg = JpegRoundTrip::new(640, 480, 85).unwrap();
        let (mut clean, mut mask) = (vec![0u8; 3 * n], vec![0u8; n]);
        let (mut noisy, mut out) = (vec![0u8; 3 * n], vec![0u8; 3 * n]);
        let ill = Illumination {
            gain: 0.9,
            colour_temperature: 0.3,
            gradient_per_m: Vec2::new(0.02, -0.01),
        };
        renderer.render(&pose, &ill, &mut clean, &mut mask).unwrap();
        noise.apply(&clean, &mut noisy).unwrap();
        jpeg.apply(&noisy, &mut out).unwrap();
        (clean, mask, out)
    };
    let a = frame(7);
    let b = frame(7);
    let c = frame(8);
    assert!(
        a == b,
        "same seed, same frame, mask and post-processed image"
    );
    assert_eq!(
        a.0, c.0,
        "the clean render does not depend on the noise seed"
    );
    assert_ne!(a.2, c.2, "another seed gives other noise");
}

/// Floor pixel statistics of one render: mean RGB and the mean absolute difference of
/// horizontally adjacent floor pixels (a texture measure).
fn floor_stats(rgb: &[u8], mask: &[u8]) -> ([f64; 3], f64) {
    let (mut sum, mut count, mut tex, mut pairs) = ([0.0; 3], 0.0, 0.0, 0.0);
    for i in 0..mask.len() - 1 {
        if mask[i] != 255 {
            continue;
        }
        for c in 0..3 {
            sum[c] += rgb[3 * i + c] as f64;
        }
        count += 1.0;
        if mask[i + 1] == 255 {
            tex += (rgb[3 * i + 1] as f64 - rgb[3 * i + 4] as f64).abs();
            pairs += 1.0;
        }
    }
    (sum.map(|s| s / count), tex / pairs)
}

#[test]
fn textures_and_illumination_change_the_floor() {
    let rig = rig();
    let corridor = world("corridor_straight.toml");
    let pose = Pose2::new(5.0, 0.0, 0.0);
    let n = 640 * 480;
    let (mut rgb, mut mask) = (vec![0u8; 3 * n], vec![0u8; n]);
    let mut renderer = OmniRenderer::new(&rig, &corridor, RenderParams::default()).unwrap();
    let mut textures = Vec::new();
    for texture in [
        FloorTexture::Plain,
        FloorTexture::Tiles,
        FloorTexture::Carpet,
        FloorTexture::Wood,
        FloorTexture::Terrazzo,
    ] {
        let floor = Floor {
            texture,
            colours: vec![[170, 150, 120], [120, 110, 100]],
            regions: vec![],
        };
        renderer.set_floor(&floor);
        renderer
            .render(&pose, &Illumination::default(), &mut rgb, &mut mask)
            .unwrap();
        textures.push((texture, floor_stats(&rgb, &mask)));
    }
    let plain = textures[0].1;
    // Plain is flat (rounding only); every textured floor varies from pixel to pixel.
    assert!(plain.1 < 0.5, "plain: {plain:?}");
    for (t, (_, tex)) in &textures[1..] {
        assert!(*tex > 2.0, "{t:?}: texture measure {tex}");
    }
    // Illumination: gain scales, colour temperature tilts red against blue.
    renderer.set_floor(&Floor {
        texture: FloorTexture::Plain,
        colours: vec![[150, 150, 150]],
        regions: vec![],
    });
    let mut stats = |ill: Illumination| {
        renderer.render(&pose, &ill, &mut rgb, &mut mask).unwrap();
        floor_stats(&rgb, &mask).0
    };
    let base = stats(Illumination::default());
    let dim = stats(Illumination {
        gain: 0.5,
        ..Illumination::default()
    });
    let warm = stats(Illumination {
        colour_temperature: -1.0,
        ..Illumination::default()
    });
    let graded = stats(Illumination {
        gradient_per_m: Vec2::new(0.05, 0.0),
        ..Illumination::default()
    });
    // Tolerance 1 grey level: the render rounds to u8.
    for c in 0..3 {
        assert!((dim[c] - 0.5 * base[c]).abs() < 1.0, "{dim:?} vs {base:?}");
    }
    assert!(
        warm[0] > base[0] + 15.0 && warm[2] < base[2] - 15.0,
        "{warm:?}"
    );
    // The corridor's centre is x = 7.5: at x = 5 the floor around the robot is darker.
    assert!(graded[1] < base[1] - 3.0, "{graded:?} vs {base:?}");
}

#[test]
fn rendering_only_wanted_pixels_gives_the_full_render_there_and_the_background_elsewhere() {
    let rig = rig();
    let world = world("office.toml");
    let n = 640 * 480;
    let ill = Illumination::default();
    let mut full = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let mut part = full.clone();
    // The background: nothing wanted.
    let (mut bg_rgb, mut bg_mask) = (vec![7u8; 3 * n], vec![7u8; n]);
    part.render_only(Some(&vec![false; n]));
    part.render(&Pose2::new(4.5, 0.2, 1.3), &ill, &mut bg_rgb, &mut bg_mask)
        .unwrap();
    // Wanted: bands of rows and a scatter of single pixels.
    let wanted: Vec<bool> = (0..n).map(|i| (i / 640) % 7 < 3 || i % 101 == 0).collect();
    part.render_only(Some(&wanted));
    // The same buffers over several poses: what one frame wrote must not leak into the next.
    let (mut rgb, mut mask) = (vec![0u8; 3 * n], vec![0u8; n]);
    let (mut want_rgb, mut want_mask) = (vec![0u8; 3 * n], vec![0u8; n]);
    for pose in [
        Pose2::new(4.5, 0.2, 1.3),
        Pose2::new(6.0, 0.4, -0.4),
        Pose2::new(2.0, -0.1, 3.0),
    ] {
        part.render(&pose, &ill, &mut rgb, &mut mask).unwrap();
        full.render(&pose, &ill, &mut want_rgb, &mut want_mask)
            .unwrap();
        let mut floor_changes = 0;
        for i in 0..n {
            let (r, m) = if wanted[i] {
                (&want_rgb[3 * i..3 * i + 3], want_mask[i])
            } else {
                (&bg_rgb[3 * i..3 * i + 3], bg_mask[i])
            };
            assert_eq!(&rgb[3 * i..3 * i + 3], r, "{pose:?} pixel {i}");
            assert_eq!(mask[i], m, "{pose:?} mask {i}");
            floor_changes += usize::from(wanted[i] && want_mask[i] == 255);
        }
        assert!(
            floor_changes > 10_000,
            "{floor_changes} wanted floor pixels"
        );
    }
}
