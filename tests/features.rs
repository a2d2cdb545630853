//! Visual features against ground truth computed from World geometry (no renderer): the
//! floor and marker masks come from `support/synth.rs`, the truth from the world's edges and
//! marker positions. Tolerances are the ones SPEC §4 work asks for and are stated per test.

use std::f64::consts::PI;
use std::path::PathBuf;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use omnipilot::geom::{wrap_angle, Pose2, Vec2};
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    catalog, Feature, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::sim::world::World;

#[path = "support/synth.rs"]
pub(crate) mod synth;
use synth::{front_nearest_obstacle_m, Synth};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Setup {
    rig: OmniRig,
    lut: OmniLut,
    fx: FeatureExtractor,
}

fn setup() -> Setup {
    let rig = OmniRig::load(&root().join("calib/sim_omni_640x480/rig.toml")).expect("rig");
    let lut = OmniLut::new(&rig, LutParams::default()).expect("lut");
    let fx = FeatureExtractor::new(&rig, &lut, &FeatureParams::default()).expect("extractor");
    Setup { rig, lut, fx }
}

fn world(name: &str) -> World {
    World::load(root().join("worlds").join(name)).expect("world loads")
}

/// A pose the robot could stand at: footprint ≥ 5 cm from every obstacle and enclosed (rays
/// in 16 directions all hit something within 50 m, so it is not outside the building).
fn valid_pose(w: &World, pose: &Pose2) -> bool {
    w.footprint_clearance_m(pose) >= 0.05
        && (0..16).all(|k| {
            w.raycast(pose.position(), k as f64 * PI / 8.0, 50.0)
                .is_some()
        })
}

fn random_pose(w: &World, rng: &mut ChaCha8Rng) -> Pose2 {
    let b = w.bounds();
    loop {
        let pose = Pose2::new(
            rng.random_range(b.min.x..b.max.x),
            rng.random_range(b.min.y..b.max.y),
            rng.random_range(-PI..PI),
        );
        if valid_pose(w, &pose) {
            return pose;
        }
    }
}

fn run(fx: &mut FeatureExtractor, mask: &[u8], markers: Option<(&[u8], &[u8])>) -> FeatureVector {
    let mut out = FeatureVector::default();
    fx.process(
        &FeatureInput {
            floor_mask: mask,
            markers,
            turn_flag: 0,
        },
        &mut out,
    )
    .expect("mask sizes match");
    out
}

/// Front-half-plane dmin within max(0.1 m, 10 %) of the true nearest obstacle (capped at the
/// 3 m sonar range) in ≥ 95 % of 210 random poses over three worlds.
#[test]
fn front_dmin_matches_world_geometry() {
    let mut s = setup();
    let max_range_m = s.lut.params().max_range_m;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut mask = Vec::new();
    let (mut total, mut ok) = (0usize, 0usize);
    let mut errors = Vec::new();
    for name in [
        "office.toml",
        "cluttered_room.toml",
        "corridor_straight.toml",
    ] {
        let w = world(name);
        let mut synth = Synth::new(&w, s.rig.camera_height_m, max_range_m);
        for _ in 0..70 {
            let pose = random_pose(&w, &mut rng);
            synth.floor_mask(&w, &s.lut, &pose, &mut mask);
            let f = run(&mut s.fx, &mask, None);
            let truth = front_nearest_obstacle_m(&w, &pose).min(max_range_m);
            let got = f.get(Feature::DminFront);
            let err = (got - truth).abs();
            total += 1;
            if err <= (0.1f64).max(0.1 * truth) {
                ok += 1;
            } else {
                eprintln!("{name} pose {pose:?}: dmin {got:.3} m, truth {truth:.3} m");
            }
            errors.push(err);
            assert!((f.get(Feature::InvDminFront) - 1.0 / got).abs() < 1e-12);
        }
    }
    errors.sort_by(f64::total_cmp);
    let frac = ok as f64 / total as f64;
    eprintln!(
        "front dmin: {ok}/{total} = {:.1} % within tolerance; |error| median {:.3} m, 95th pct {:.3} m, max {:.3} m",
        100.0 * frac,
        errors[total / 2],
        errors[total * 95 / 100],
        errors[total - 1]
    );
    assert!(total >= 200);
    assert!(frac >= 0.95, "only {:.1} % within tolerance", 100.0 * frac);
}

fn corridor(width_m: f64) -> World {
    let h = width_m / 2.0;
    let text = format!(
        "name = \"corridor_{width_m}\"\n\
         [[walls]]\n\
         points_m = [[-20.0, {m}], [20.0, {m}], [20.0, {h}], [-20.0, {h}]]\n\
         closed = true\n\
         [[starts]]\nname = \"centre\"\nx_m = 0.0\ny_m = 0.0\n",
        m = -h
    );
    World::from_toml_str(&text, "test corridor", "corridor").expect("corridor world")
}

/// Straight corridors 1.8–3.0 m wide along +x: β within 3° of the heading relative to the
/// corridor axis for headings within ±45°; α has the sign of the lateral offset (left > 0)
/// and grows strictly with it.
#[test]
fn corridor_alpha_beta_follow_the_pose() {
    let mut s = setup();
    let mut mask = Vec::new();
    let mut worst_beta_deg: f64 = 0.0;
    for width_m in [1.8, 2.4, 3.0] {
        let w = corridor(width_m);
        let mut synth = Synth::new(&w, s.rig.camera_height_m, s.lut.params().max_range_m);
        // The footprint turned by 45° reaches 0.34 m sideways: keep 0.1 m more clear.
        let max_offset_m = width_m / 2.0 - 0.45;
        for heading_deg in [-45.0, -30.0, -15.0, -5.0, 0.0, 5.0, 15.0, 30.0, 45.0] {
            let heading = f64::to_radians(heading_deg);
            let mut last_alpha = f64::NEG_INFINITY;
            for k in -4..=4 {
                let offset_m = max_offset_m * k as f64 / 4.0;
                let pose = Pose2::new(0.3, offset_m, heading);
                assert!(w.footprint_clearance_m(&pose) > 0.05);
                synth.floor_mask(&w, &s.lut, &pose, &mut mask);
                let f = run(&mut s.fx, &mask, None);
                let beta = f.get(Feature::Beta);
                let alpha = f.get(Feature::Alpha);
                let beta_err_deg = wrap_angle(beta - heading).to_degrees().abs();
                worst_beta_deg = worst_beta_deg.max(beta_err_deg);
                assert!(
                    beta_err_deg <= 3.0,
                    "width {width_m}, heading {heading_deg}°, offset {offset_m:.2}: β = {:.2}°",
                    beta.to_degrees()
                );
                if k != 0 {
                    assert_eq!(
                        alpha.signum(),
                        offset_m.signum(),
                        "width {width_m}, heading {heading_deg}°, offset {offset_m:.2}: α = {:.2}°",
                        alpha.to_degrees()
                    );
                }
                assert!(
                    alpha > last_alpha,
                    "width {width_m}, heading {heading_deg}°: α {:.3}° at offset {offset_m:.2} not above {:.3}°",
                    alpha.to_degrees(),
                    last_alpha.to_degrees()
                );
                last_alpha = alpha;
            }
        }
    }
    eprintln!("corridor: worst |β − heading| = {worst_beta_deg:.2}°");
}

/// Marker pair geometry in the robot frame: (αg, βg, ρg) by the catalog definitions.
fn homing_truth(red: Vec2, green: Vec2) -> (f64, f64, f64) {
    let g = (red + green) * 0.5;
    let d = red - green;
    let alpha = g.y.atan2(g.x);
    (alpha, wrap_angle(alpha - (-d.x).atan2(d.y)), g.norm())
}

/// Whether the whole disc is in view: its centre and 24 rim points are visible from the
/// camera, nearer than the homing range, and seen by floor pixels of the LUT.
fn disc_in_view(s: &Setup, synth: &Synth, pose: &Pose2, c: Vec2, r: f64, range_m: f64) -> bool {
    (0..=24).all(|k| {
        let p = if k == 24 {
            c
        } else {
            let a = k as f64 * PI / 12.0;
            c + Vec2::new(a.cos(), a.sin()) * r
        };
        let q = pose.inverse_transform_point(p);
        if q.norm() > range_m || !synth.visible(pose.position(), p) {
            return false;
        }
        let (row, col) = s.rig.pixel_of_floor_point(q);
        let (row, col) = (row.round(), col.round());
        row >= 0.0
            && col >= 0.0
            && (row as usize) < s.lut.height_px()
            && (col as usize) < s.lut.width_px()
            && s.lut.is_floor(s.lut.index(row as usize, col as usize))
    })
}

/// Homing: whenever both markers are wholly in view, αg within 2° and ρg within 5 % of the
/// truth from the known marker positions (βg checked within 3°).
#[test]
fn homing_matches_marker_positions() {
    let mut s = setup();
    let params = FeatureParams::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut floor, mut red_m, mut green_m) = (Vec::new(), Vec::new(), Vec::new());
    let (mut in_view, mut worst_a, mut worst_b, mut worst_rho) = (0usize, 0.0f64, 0.0f64, 0.0f64);
    for name in ["office.toml", "cluttered_room.toml"] {
        let w = world(name);
        let pair = w.markers()[0].clone();
        let goal = (pair.red + pair.green) * 0.5;
        let mut synth = Synth::new(&w, s.rig.camera_height_m, params.homing_max_range_m);
        let mut tried = 0;
        while tried < 60 {
            let pose = Pose2::new(
                goal.x + rng.random_range(-4.0..4.0),
                goal.y + rng.random_range(-4.0..4.0),
                rng.random_range(-PI..PI),
            );
            if !valid_pose(&w, &pose) {
                continue;
            }
            tried += 1;
            synth.floor_mask(&w, &s.lut, &pose, &mut floor);
            synth.disc_mask(&s.lut, &pose, pair.red, pair.radius_m, &mut red_m);
            synth.disc_mask(&s.lut, &pose, pair.green, pair.radius_m, &mut green_m);
            synth.select(pose.position());
            let seen = [pair.red, pair.green].iter().all(|&c| {
                disc_in_view(
                    &s,
                    &synth,
                    &pose,
                    c,
                    pair.radius_m,
                    params.homing_max_range_m,
                )
            });
            let f = run(&mut s.fx, &floor, Some((&red_m, &green_m)));
            if !seen {
                continue;
            }
            in_view += 1;
            let (a, b, rho) = homing_truth(
                pose.inverse_transform_point(pair.red),
                pose.inverse_transform_point(pair.green),
            );
            assert_eq!(f.get(Feature::MarkersVisible), 1.0, "{name} {pose:?}");
            let ea = wrap_angle(f.get(Feature::AlphaG) - a).to_degrees().abs();
            let eb = wrap_angle(f.get(Feature::BetaG) - b).to_degrees().abs();
            let er = (f.get(Feature::RhoG) - rho).abs() / rho;
            worst_a = worst_a.max(ea);
            worst_b = worst_b.max(eb);
            worst_rho = worst_rho.max(er);
            assert!(ea <= 2.0, "{name} {pose:?}: αg error {ea:.2}°");
            assert!(er <= 0.05, "{name} {pose:?}: ρg error {:.2} %", 100.0 * er);
            assert!(eb <= 3.0, "{name} {pose:?}: βg error {eb:.2}°");
            let scale = f.get(Feature::RhoG) / params.homing_max_range_m;
            assert!((f.get(Feature::AlphaGScaled) - f.get(Feature::AlphaG) * scale).abs() < 1e-12);
            assert!((f.get(Feature::BetaGScaled) - f.get(Feature::BetaG) * scale).abs() < 1e-12);
        }
    }
    eprintln!(
        "homing: {in_view} poses with both markers in view; worst αg {worst_a:.2}°, βg {worst_b:.2}°, ρg {:.2} %",
        100.0 * worst_rho
    );
    assert!(in_view >= 30, "only {in_view} poses saw both markers");
}

/// Without marker masks (or with empty ones) every homing feature is 0.
#[test]
fn homing_is_zero_without_markers() {
    let mut s = setup();
    let w = world("corridor_straight.toml");
    let pose = w.starts()[0].pose;
    let mut synth = Synth::new(&w, s.rig.camera_height_m, 3.0);
    let mut mask = Vec::new();
    synth.floor_mask(&w, &s.lut, &pose, &mut mask);
    let empty = vec![0u8; mask.len()];
    for markers in [None, Some((&empty[..], &empty[..]))] {
        let f = run(&mut s.fx, &mask, markers);
        for feat in [
            Feature::MarkersVisible,
            Feature::AlphaG,
            Feature::BetaG,
            Feature::RhoG,
        ] {
            assert_eq!(f.get(feat), 0.0);
        }
    }
}

/// Every catalog value is finite on real scenes (the principal components, which the
/// pipeline writes, NaN), and a wrong mask size is an error.
#[test]
fn features_are_finite_and_sizes_checked() {
    let mut s = setup();
    let w = world("office.toml");
    let mut synth = Synth::new(&w, s.rig.camera_height_m, 3.0);
    let mut mask = Vec::new();
    for st in w.starts() {
        synth.floor_mask(&w, &s.lut, &st.pose, &mut mask);
        let f = run(&mut s.fx, &mask, None);
        for info in catalog() {
            // The principal components are the pipeline's: NaN from the extractor.
            let ok = if info.feature.is_component() {
                f.get(info.feature).is_nan()
            } else {
                f.get(info.feature).is_finite()
            };
            assert!(ok, "{} = {}", info.name, f.get(info.feature));
        }
    }
    let mut out = FeatureVector::default();
    let short = vec![1u8; 10];
    assert!(s
        .fx
        .process(
            &FeatureInput {
                floor_mask: &short,
                markers: None,
                turn_flag: 0
            },
            &mut out
        )
        .is_err());
}

/// `omnipilot features --list` prints the catalog: a header and one line per feature, each
/// with its index, name and unit.
#[test]
fn cli_lists_the_catalog() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .args(["features", "--list"])
        .output()
        .expect("binary runs");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), catalog().len() + 1);
    for (info, line) in catalog().iter().zip(&lines[1..]) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cols[0], info.index().to_string());
        assert_eq!(cols[1], info.name);
        assert_eq!(cols[2], info.unit);
    }
}

/// θsafe against the geometry: facing a box across the corridor, θsafe turns away from the
/// heading and the lane of half-width D along it is free of obstacles for the look-ahead
/// (checked on the world's edges); in the empty corridor θsafe is the heading.
#[test]
fn theta_safe_keeps_a_free_lane() {
    let mut s = setup();
    let params = FeatureParams::default();
    let text = "[[walls]]\npoints_m = [[-20.0, -1.5], [20.0, -1.5], [20.0, 1.5], [-20.0, 1.5]]\nclosed = true\n\
                [[boxes]]\ncentre_m = [1.0, 0.2]\nsize_m = [0.4, 0.8]\n";
    let w = World::from_toml_str(text, "box world", "box").unwrap();
    let empty = corridor(3.0);
    let mut mask = Vec::new();
    let pose = Pose2::new(0.0, 0.0, 0.0);
    let mut synth = Synth::new(&empty, s.rig.camera_height_m, 3.0);
    synth.floor_mask(&empty, &s.lut, &pose, &mut mask);
    let f = run(&mut s.fx, &mask, None);
    assert_eq!(f.get(Feature::ThetaSafe), 0.0);
    let mut synth = Synth::new(&w, s.rig.camera_height_m, 3.0);
    synth.floor_mask(&w, &s.lut, &pose, &mut mask);
    let f = run(&mut s.fx, &mask, None);
    let theta = f.get(Feature::ThetaSafe);
    // The box blocks [−0.2, 0.6] m across at 0.8 m (inside the 1 m look-ahead): the free side is the right (θ < 0).
    assert!(
        theta < -5f64.to_radians(),
        "θsafe = {:.1}°",
        theta.to_degrees()
    );
    // Lane check on the true edges, sampled every 2 cm along the look-ahead; the grid's
    // 0.05 m cells allow that much slack on the clearance.
    let dir = Vec2::new(theta.cos(), theta.sin());
    for k in 0..=((params.safe_lookahead_m / 0.02) as usize) {
        let p = dir * (k as f64 * 0.02);
        let clear = synth::edges(&w)
            .iter()
            .map(|e| synth::point_segment_m(p, e.a, e.b))
            .fold(f64::INFINITY, f64::min);
        assert!(
            clear >= params.safe_clearance_m - 0.05,
            "θsafe {:.1}°: obstacle {clear:.3} m from the lane centre at {:.2} m",
            theta.to_degrees(),
            k as f64 * 0.02
        );
    }
    // Nearest front obstacle: the box face at 0.8 m, ahead.
    assert!((f.get(Feature::DminFront) - 0.8).abs() <= 0.1);
    assert!(f.get(Feature::ThetaMinFront).abs() < 20f64.to_radians());
    assert!((f.get(Feature::Dc) - 0.8).abs() <= 0.1);
}
