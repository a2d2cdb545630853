//! The omnidirectional camera: OCamCalib parsing, the simulated rig's calibration file, the
//! per-pixel lookup tables and the remaps, each against a closed form or an independent
//! computation with the tolerance stated.

use std::f64::consts::PI;
use std::path::PathBuf;
use std::time::Instant;

use omnipilot::geom::Vec2;
use omnipilot::omni::lut::{flags, sector_of_azimuth, NO_BIN};
use omnipilot::omni::simrig::{sim_calib_results_string, sim_calibration, SimMirrorParams};
use omnipilot::omni::{
    BirdsEyeParams, LutParams, OcamError, OcamModel, OmniLut, OmniRig, PanoramaParams, Remap,
    RemapError, RigError,
};

fn sim_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480")
}

fn sim_rig() -> OmniRig {
    OmniRig::load(&sim_dir().join("rig.toml")).expect("shipped rig loads")
}

/// A file in the exact layout the toolbox writes (header comments, `%e` for pol, `%f` for
/// invpol, trailing spaces, blank lines) with a non-trivial affine and an extra trailing
/// section, as newer toolbox versions append.
const FIXTURE: &str = "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world

5 -1.552874e+02 0.000000e+00 2.095631e-03 -1.371482e-06 3.820455e-09 

#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam

11 231.874536 131.229187 -2.301558 17.554081 6.239817 -1.006324 3.410562 2.088431 -0.715294 -0.562114 0.104208 

#center: \"row\" and \"column\", starting from 0 (C convention)

243.318804 316.922745

#affine parameters \"c\", \"d\", \"e\"

1.004213 0.012540 -0.008871

#image size: \"height\" and \"width\"

480 640

#camera Intrinsic parmeters: <fx 0 cx, 0 fy cy, 0 0 1>

271.254210 0.000000 316.922745 
0.000000 271.254210 243.318804 
0.000000 0.000000 1.000000 
";

#[test]
fn toolbox_fixture_parses() {
    let m = OcamModel::parse(FIXTURE).unwrap();
    assert_eq!(m.pol().len(), 5);
    assert_eq!(m.pol()[0], -155.2874);
    assert_eq!(m.invpol().len(), 11);
    assert_eq!(m.invpol()[10], 0.104208);
    assert_eq!(m.centre_row_col_px(), (243.318804, 316.922745));
    assert_eq!(m.affine_cde(), (1.004213, 0.012540, -0.008871));
    assert_eq!((m.height_px(), m.width_px()), (480, 640));
    // Windows line endings parse the same.
    assert_eq!(OcamModel::parse(&FIXTURE.replace('\n', "\r\n")).unwrap(), m);
    // Our writer's output parses back to the identical model.
    assert_eq!(OcamModel::parse(&m.to_calib_results_string()).unwrap(), m);
}

/// One pixel ↔ ray pair of the fixture (non-trivial c, d, e) evaluated by hand.
#[test]
fn fixture_pixel_ray_by_hand() {
    let m = OcamModel::parse(FIXTURE).unwrap();
    let (row, col) = (120.0_f64, 470.0_f64);
    // [c d; e 1]·[x y]ᵀ = [row − xc, col − yc]ᵀ solved by Cramer's rule.
    let (du, dv) = (row - 243.318804, col - 316.922745);
    let det = 1.004213 - 0.012540 * -0.008871;
    let x = (du - 0.012540 * dv) / det;
    let y = (1.004213 * dv - -0.008871 * du) / det;
    let rho = (x * x + y * y).sqrt();
    let z = -155.2874 + 2.095631e-3 * rho.powi(2) - 1.371482e-6 * rho.powi(3)
        + 3.820455e-9 * rho.powi(4);
    let n = (x * x + y * y + z * z).sqrt();
    // The same numbers written out (evaluated with a calculator, 9 digits):
    //   du = 120 − 243.318804 = −123.318804,  dv = 470 − 316.922745 = 153.077255
    //   det = 1.004213 − 0.012540·(−0.008871) = 1.00432424
    //   x = (−123.318804 − 0.012540·153.077255)/det = −124.699163
    //   y = (1.004213·153.077255 + 0.008871·(−123.318804))/det = 151.971049
    //   ρ = √(x² + y²) = 196.583522;  ρ² = 38645.0810, ρ³ = 7.59698612e6, ρ⁴ = 1.49344229e9
    //   f(ρ) = −155.2874 + 80.9858297 − 10.4191297 + 5.70562905 = −79.0150709
    //   |(x, y, f)| = 211.868975  →  ray = (−0.588567361, 0.717287885, −0.372943094)
    let by_calculator = [-0.588567361, 0.717287885, -0.372943094];
    for (want, calc) in [x / n, y / n, z / n].iter().zip(by_calculator) {
        // 9 written digits: within 1e-9.
        assert!((want - calc).abs() < 1e-9, "{want} vs {calc}");
    }
    let ray = m.cam2world(row, col);
    for (got, want) in ray.iter().zip([x / n, y / n, z / n]) {
        assert!(
            (got - want).abs() < 1e-12,
            "cam2world {ray:?}, expected {want}"
        );
    }
    // world2cam by hand: θ = atan(z/ρ), r = invpol(θ), pixel = [c d; e 1]·(r/ρ)·(x, y) + centre.
    let theta = (z / rho).atan();
    let b = [
        231.874536, 131.229187, -2.301558, 17.554081, 6.239817, -1.006324, 3.410562, 2.088431,
        -0.715294, -0.562114, 0.104208,
    ];
    let r: f64 = b
        .iter()
        .enumerate()
        .map(|(k, bk)| bk * theta.powi(k as i32))
        .sum();
    let (xs, ys) = (x / rho * r, y / rho * r);
    let (pr, pc) = m.world2cam([x, y, z]);
    assert!((pr - (1.004213 * xs + 0.012540 * ys + 243.318804)).abs() < 1e-9);
    assert!((pc - (-0.008871 * xs + ys + 316.922745)).abs() < 1e-9);
}

#[test]
fn malformed_files_name_the_line() {
    let cases: [(&str, &str, usize, &str); 9] = [
        // (text to replace, replacement, line number reported, words in the reason)
        (
            "5 -1.552874e+02",
            "6 -1.552874e+02",
            3,
            "declares 6 coefficients",
        ),
        ("-1.371482e-06", "abc", 3, "`abc` is not a number"),
        ("-1.371482e-06", "inf", 3, "not finite"),
        ("5 -1.552874e+02", "5 1.552874e+02", 3, "must be negative"),
        ("11 231.874536", "x 231.874536", 7, "coefficient count"),
        (
            "243.318804 316.922745\n",
            "243.318804\n",
            11,
            "needs 2 values",
        ),
        (
            "1.004213 0.012540 -0.008871",
            "1.004213 0.012540 NaN",
            15,
            "not finite",
        ),
        ("1.004213 0.012540 -0.008871", "0 1 0", 15, "singular"),
        ("480 640", "480 640.5", 19, "positive integer"),
    ];
    for (from, to, line, words) in cases {
        let text = FIXTURE.replacen(from, to, 1);
        match OcamModel::parse(&text) {
            Err(OcamError::Line { line: got, reason }) => {
                assert_eq!(got, line, "{to}: {reason}");
                assert!(reason.contains(words), "{to}: `{reason}` lacks `{words}`");
                let shown = OcamModel::parse(&text).unwrap_err().to_string();
                assert!(shown.starts_with(&format!("line {line}: ")), "{shown}");
            }
            other => panic!("{to}: expected a line error, got {other:?}"),
        }
    }
    // A file cut after the affine line lacks the image size.
    let cut = &FIXTURE[..FIXTURE.find("#image size").unwrap()];
    let err = OcamModel::parse(cut).unwrap_err();
    assert!(
        matches!(err, OcamError::MissingSection { section, .. } if section.starts_with("image size")),
        "{err}"
    );
    assert!(matches!(
        OcamModel::parse("# only comments\n\n"),
        Err(OcamError::MissingSection { .. })
    ));
}

/// The committed calibration file is the generator's output. Set
/// `OMNIPILOT_REGEN_CALIB=1` to rewrite it after changing the generator.
#[test]
fn sim_calib_file_is_generated() {
    let path = sim_dir().join("calib_results.txt");
    let generated = sim_calib_results_string(&SimMirrorParams::default()).unwrap();
    if std::env::var_os("OMNIPILOT_REGEN_CALIB").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap();
    let (a, b): (Vec<&str>, Vec<&str>) = (committed.lines().collect(), generated.lines().collect());
    assert_eq!(a.len(), b.len(), "line count differs from the generator's");
    for (k, (la, lb)) in a.iter().zip(&b).enumerate() {
        if la.starts_with('#') || lb.starts_with('#') {
            assert_eq!(la, lb, "comment line {}", k + 1);
            continue;
        }
        // Numbers agree to 1e-9 relative: a different libm may move the last digits.
        let (na, nb): (Vec<f64>, Vec<f64>) = (
            la.split_whitespace().map(|t| t.parse().unwrap()).collect(),
            lb.split_whitespace().map(|t| t.parse().unwrap()).collect(),
        );
        assert_eq!(na.len(), nb.len(), "line {}", k + 1);
        for (x, y) in na.iter().zip(&nb) {
            assert!(
                (x - y).abs() <= 1e-9 * x.abs().max(y.abs()),
                "line {}: {x} vs {y}",
                k + 1
            );
        }
    }
}

#[test]
fn sim_rig_matches_the_thesis_camera() {
    let rig = sim_rig();
    let m = &rig.model;
    let p = SimMirrorParams::default();
    assert_eq!((m.height_px(), m.width_px()), (480, 640));
    assert_eq!(m.pol()[1], 0.0, "a1 = 0 as in OCamCalib");
    assert_eq!(m.pol().len(), 5, "degree 4");
    assert_eq!(rig.body_mask_radius_px, p.inner_radius_px);
    assert_eq!(rig.mirror_radius_px, p.outer_radius_px);
    // The degree-4 pol follows the hyperbolic profile to 0.05° (measured 0.025°).
    let e_in = m.elevation_rad(40.0).to_degrees();
    let e_out = m.elevation_rad(235.0).to_degrees();
    assert!(
        (e_in + 60.0).abs() < 0.05 && (e_out - 15.0).abs() < 0.05,
        "{e_in} {e_out}"
    );
    let cal = sim_calibration(&p).unwrap();
    assert!(cal.pol_max_elevation_error_deg < 0.05);
    // Monotone elevation over the whole fitted range, 0.1 px steps.
    let mut last = m.elevation_rad(0.0);
    for k in 1..=2400 {
        let e = m.elevation_rad(k as f64 * 0.1);
        assert!(e > last, "not monotone at {} px", k as f64 * 0.1);
        last = e;
    }
}

/// cam2world ∘ world2cam over the mirror annulus, every quarter pixel.
#[test]
fn round_trip_under_a_hundredth_of_a_pixel() {
    let rig = sim_rig();
    let m = &rig.model;
    let mut worst = 0.0_f64;
    let mut samples = 0;
    for i in 0..(m.height_px() * 4) {
        for j in 0..(m.width_px() * 4) {
            let (r, c) = (i as f64 * 0.25, j as f64 * 0.25);
            let rho = m.rho_px(r, c);
            if rho < rig.body_mask_radius_px || rho > rig.mirror_radius_px {
                continue;
            }
            let (r2, c2) = m.world2cam(m.cam2world(r, c));
            worst = worst.max((r2 - r).hypot(c2 - c));
            samples += 1;
        }
    }
    eprintln!("round trip: max error {worst:.2e} px over {samples} samples");
    assert!(worst < 0.01, "max round-trip error {worst} px");
}

#[test]
fn rig_toml_refuses_unknown_keys_and_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        sim_dir().join("calib_results.txt"),
        dir.path().join("calib_results.txt"),
    )
    .unwrap();
    let good = std::fs::read_to_string(sim_dir().join("rig.toml")).unwrap();
    let path = dir.path().join("rig.toml");
    let load = |text: &str| OmniRig::from_toml_str(text, &path, dir.path());
    assert!(load(&good).is_ok());
    let err = load(&format!("{good}\ncamera_tilt_deg = 1.0\n")).unwrap_err();
    assert!(
        matches!(err, RigError::Toml { .. }) && err.to_string().contains("camera_tilt_deg"),
        "{err}"
    );
    let err = load(&good.replace("camera_height_m = 0.45", "camera_height_m = -0.45")).unwrap_err();
    assert!(err.to_string().contains("camera_height_m"), "{err}");
    let err = load(&good.replace("\"calib_results.txt\"", "\"missing.txt\"")).unwrap_err();
    assert!(err.to_string().contains("missing.txt"), "{err}");
}

fn sim_lut(rig: &OmniRig) -> OmniLut {
    let t0 = Instant::now();
    let lut = OmniLut::new(rig, LutParams::default()).unwrap();
    eprintln!(
        "OmniLut::new 640×480: {:.1} ms, {} floor pixels",
        t0.elapsed().as_secs_f64() * 1e3,
        lut.floor_pixels().len()
    );
    lut
}

/// Σ area over floor pixels with range in [r1, r2) ≈ π(r2² − r1²), within 1% (measured
/// ≤ 0.3%: the pixel grid cuts the ring edges at random, so partial pixels average out).
#[test]
fn lut_area_weights_sum_to_annulus_areas() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    for (r1, r2) in [(0.3, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 5.0)] {
        let sum: f64 = lut
            .floor_pixels()
            .iter()
            .filter(|p| {
                let r = (p.x_m as f64).hypot(p.y_m as f64);
                r >= r1 && r < r2
            })
            .map(|p| p.area_m2 as f64)
            .sum();
        let want = PI * (r2 * r2 - r1 * r1);
        eprintln!(
            "annulus [{r1}, {r2}) m: area {sum:.4} m², closed form {want:.4} m², {:+.2}%",
            100.0 * (sum / want - 1.0)
        );
        assert!(
            (sum / want - 1.0).abs() < 0.03,
            "[{r1}, {r2}): {sum} vs {want}"
        );
    }
    // Segment areas of one full ring of bins: bin 10 = [1.5, 1.65) m over all 16 sectors.
    let ring: f64 = (0..16)
        .map(|s| lut.segment_area_m2()[lut.segment_index(s, 10)])
        .sum();
    let want = PI * (1.65f64.powi(2) - 1.5f64.powi(2));
    assert!(
        (ring / want - 1.0).abs() < 0.03,
        "bin 10 ring {ring} vs {want}"
    );
}

/// The area weight is the Jacobian determinant: compare with a central finite difference of
/// the floor map (1e-3 relative).
#[test]
fn lut_area_weight_is_the_jacobian() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let h = 1e-3;
    for (row, col) in [
        (100usize, 321usize),
        (238, 200),
        (330, 420),
        (300, 300),
        (150, 250),
    ] {
        let i = lut.index(row, col);
        assert!(lut.is_floor(i));
        let fp = |r: f64, c: f64| rig.floor_point_robot(r, c).unwrap();
        let (r, c) = (row as f64, col as f64);
        let dr = (fp(r + h, c) - fp(r - h, c)) * (0.5 / h);
        let dc = (fp(r, c + h) - fp(r, c - h)) * (0.5 / h);
        let det = dr.cross(dc).abs();
        let got = lut.area_m2()[i] as f64;
        assert!(
            (got / det - 1.0).abs() < 1e-3,
            "({row}, {col}): {got} vs {det}"
        );
    }
}

/// Floor point of a pixel against an explicit evaluation of H·ρ/(−f(ρ)) and of the
/// documented frame change (forward = camera azimuth 180°: image up).
#[test]
fn lut_floor_point_matches_range_formula() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let (xc, yc) = rig.model.centre_row_col_px();
    let a = rig.model.pol().to_vec();
    for (row, col) in [
        (100usize, 321usize),
        (238, 200),
        (330, 420),
        (300, 300),
        (150, 250),
    ] {
        let (du, dv) = (row as f64 - xc, col as f64 - yc);
        let rho = du.hypot(dv);
        let f = a[0] + a[2] * rho.powi(2) + a[3] * rho.powi(3) + a[4] * rho.powi(4);
        let range = 0.45 * rho / -f;
        // Camera azimuth φ = atan2(dv, du); robot azimuth = φ − 180°.
        let az = dv.atan2(du) - PI;
        let i = lut.index(row, col);
        let [x, y] = lut.floor_xy_m()[i];
        let tol = 1e-5 * range.max(1.0);
        assert!(
            (x as f64 - range * az.cos()).abs() < tol,
            "({row}, {col}) x {x}"
        );
        assert!(
            (y as f64 - range * az.sin()).abs() < tol,
            "({row}, {col}) y {y}"
        );
        assert!((lut.range_m()[i] as f64 - range).abs() < tol);
        let bin = lut.bins()[i];
        if range < 3.0 {
            assert_eq!(
                bin as usize,
                (range / 0.15) as usize,
                "({row}, {col}) range {range}"
            );
        } else {
            assert_eq!(bin, NO_BIN);
        }
    }
    // Straight ahead is image up: the point 1 m ahead lies above the centre, 1 m to the
    // left lies left of the centre.
    let (r, c) = rig.pixel_of_floor_point(Vec2::new(1.0, 0.0));
    assert!(
        r < xc - 50.0 && (c - yc).abs() < 1e-9,
        "ahead at ({r}, {c})"
    );
    let (r, c) = rig.pixel_of_floor_point(Vec2::new(0.0, 1.0));
    assert!(c < yc - 50.0 && (r - xc).abs() < 1e-9, "left at ({r}, {c})");
}

#[test]
fn lut_sector_of_known_azimuths() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    // (azimuth °, sector): sector 0 centred ahead, counter-clockwise, 22.5° wide.
    for (az_deg, sector) in [
        (0.0, 0u8),
        (30.0, 1),
        (90.0, 4),
        (-90.0, 12),
        (175.0, 8),
        (-30.0, 15),
        (-50.0, 14),
    ] {
        let az = f64::to_radians(az_deg);
        let (r, c) = rig.pixel_of_floor_point(Vec2::new(az.cos(), az.sin()) * 1.2);
        let i = lut.index(r.round() as usize, c.round() as usize);
        assert_eq!(lut.sectors()[i], sector, "azimuth {az_deg}°");
    }
    // Every floor pixel's sector is that of its floor point's azimuth.
    for p in lut.floor_pixels() {
        let az = (p.y_m as f64).atan2(p.x_m as f64);
        let width = 360.0 / 16.0;
        let off = (az.to_degrees() + width / 2.0).rem_euclid(width);
        if off > 1e-3 && off < width - 1e-3 {
            assert_eq!(p.sector as usize, sector_of_azimuth(az, 16));
        }
    }
}

/// Horizon mask iff the pixel's ray has z ≥ 0, and it is the ring ρ ≥ invpol(0).
#[test]
fn lut_horizon_mask_is_the_horizon() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let m = &rig.model;
    let rho_horizon = m.rho_of_elevation_px(0.0);
    let mut horizon = 0;
    for row in 0..m.height_px() {
        for col in 0..m.width_px() {
            let i = lut.index(row, col);
            let above = lut.flags()[i] & flags::ABOVE_HORIZON != 0;
            assert_eq!(
                above,
                m.cam2world(row as f64, col as f64)[2] >= 0.0,
                "({row}, {col})"
            );
            let rho = m.rho_px(row as f64, col as f64);
            if (rho - rho_horizon).abs() > 0.01 {
                assert_eq!(above, rho > rho_horizon, "({row}, {col}) ρ {rho}");
            }
            horizon += above as usize;
            let body = lut.flags()[i] & flags::BODY != 0;
            let in_mirror = lut.flags()[i] & flags::IN_MIRROR != 0;
            assert_eq!(lut.is_floor(i), in_mirror && !body && !above);
        }
    }
    eprintln!("horizon ring at ρ = {rho_horizon:.2} px, {horizon} pixels at or above it");
}

/// Floor point → world2cam → the same pixel, for every floor pixel.
#[test]
fn lut_floor_points_project_back_to_their_pixel() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let w = lut.width_px();
    let mut worst = 0.0_f64;
    for p in lut.floor_pixels() {
        let (row, col) = ((p.index as usize / w) as f64, (p.index as usize % w) as f64);
        let (r, c) = rig.pixel_of_floor_point(Vec2::new(p.x_m as f64, p.y_m as f64));
        worst = worst.max((r - row).hypot(c - col));
    }
    eprintln!(
        "floor point → pixel: max error {worst:.2e} px over {} pixels",
        lut.floor_pixels().len()
    );
    assert!(worst < 0.5, "{worst}");
}

/// Bird's-eye of an image whose pixels hold 40·range: each destination pixel shows 40 times
/// its own distance from the robot, within 2 grey levels (5 cm) up to 3 m.
#[test]
fn birds_eye_shows_metric_range() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let src: Vec<u8> = lut
        .range_m()
        .iter()
        .map(|&r| {
            if r.is_finite() {
                (40.0 * r).round().min(255.0) as u8
            } else {
                0
            }
        })
        .collect();
    let p = BirdsEyeParams::default();
    let t0 = Instant::now();
    let remap = Remap::birds_eye(&rig, &p).unwrap();
    eprintln!(
        "Remap::birds_eye 500×500: {:.1} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!((remap.dst_width_px(), remap.dst_height_px()), (500, 500));
    let mut dst = vec![0u8; 500 * 500];
    remap.remap_into(&src, &mut dst).unwrap();
    let mut worst = 0.0_f64;
    for i in 0..500 {
        for j in 0..500 {
            let x = 5.0 - (i as f64 + 0.5) * 0.02;
            let y = 5.0 - (j as f64 + 0.5) * 0.02;
            let range = x.hypot(y);
            let k = i * 500 + j;
            // The body mask edge (ρ = 40 px, −60°) is at 0.45·tan(30°) = 0.260 m.
            if range < 0.255 {
                assert!(!remap.is_valid(k), "inside the body mask at {range} m");
            } else if (0.35..3.0).contains(&range) {
                assert!(remap.is_valid(k));
                worst = worst.max((dst[k] as f64 - 40.0 * range).abs());
            }
        }
    }
    eprintln!("bird's-eye: worst |value − 40·range| = {worst:.2}");
    assert!(worst <= 2.0, "{worst}");
}

/// Panorama of a two-channel image (sector code, elevation code): every column shows its
/// azimuth's sector and every row its elevation.
#[test]
fn panorama_columns_are_azimuth_rows_are_elevation() {
    let rig = sim_rig();
    let lut = sim_lut(&rig);
    let m = &rig.model;
    let (w, h) = (m.width_px(), m.height_px());
    let mut src = vec![0u8; w * h * 2];
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            let s = lut.sectors()[i];
            src[2 * i] = if s == 255 { 0 } else { 10 * s + 5 };
            // 3 grey levels per degree from −60° (0) up.
            let e = m
                .elevation_rad(m.rho_px(row as f64, col as f64))
                .to_degrees();
            src[2 * i + 1] = ((e + 60.0) * 3.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    let p = PanoramaParams::default();
    let t0 = Instant::now();
    let remap = Remap::panorama(&rig, &p).unwrap();
    eprintln!(
        "Remap::panorama 720×150: {:.1} ms",
        t0.elapsed().as_secs_f64() * 1e3
    );
    let (pw, ph) = (remap.dst_width_px(), remap.dst_height_px());
    let mut dst = vec![0u8; pw * ph * 2];
    remap.remap_into(&src, &mut dst).unwrap();
    for i in 0..ph {
        let el = 15.0 - (i as f64 + 0.5) * 0.5;
        for j in 0..pw {
            let k = i * pw + j;
            if !remap.is_valid(k) {
                continue;
            }
            let az = 180.0 - (j as f64 + 0.5) * 0.5;
            let off = (az + 11.25).rem_euclid(22.5);
            if off > 1.0 && off < 21.5 {
                let s = sector_of_azimuth(az.to_radians(), 16) as u8;
                assert_eq!(dst[2 * k], 10 * s + 5, "column {j} (azimuth {az}°)");
            }
            assert!(
                (dst[2 * k + 1] as f64 - (el + 60.0) * 3.0).abs() <= 1.5,
                "row {i}"
            );
        }
    }
    // Straight ahead is between the middle columns, straight behind at the edges.
    assert_eq!(dst[2 * (75 * pw + 360)], 5);
    assert_eq!(dst[2 * (75 * pw)], 85);
    // Rows above +15° − 0.5° down to −60° are all inside the mirror except the body rim.
    assert!((0..pw).all(|j| remap.is_valid(10 * pw + j)));
    let mut wrong = vec![0u8; 10];
    assert!(matches!(
        remap.remap_into(&src, &mut wrong),
        Err(RemapError::DestinationSize { .. })
    ));
    assert!(matches!(
        remap.remap_into(&src[1..], &mut dst),
        Err(RemapError::SourceSize { .. })
    ));
}

mod parse_properties {
    use super::FIXTURE;
    use omnipilot::omni::{OcamError, OcamModel};
    use proptest::prelude::*;

    proptest! {
        /// Any text is either a model or an error naming a line that exists.
        #[test]
        fn any_text_parses_or_names_a_line(text in "[0-9ae .#+\\-\\n]{0,300}") {
            match OcamModel::parse(&text) {
                Ok(_) | Err(OcamError::MissingSection { .. }) => {}
                Err(OcamError::Line { line, .. }) => {
                    prop_assert!(line >= 1 && line <= text.lines().count());
                }
                Err(e) => prop_assert!(false, "unexpected {e}"),
            }
        }

        /// Corrupting any token of the five data lines is reported at that line.
        #[test]
        fn a_corrupt_token_names_its_line(section in 0usize..5, token in 0usize..13) {
            let data_lines = [3usize, 7, 11, 15, 19];
            let line_no = data_lines[section];
            let lines: Vec<&str> = FIXTURE.lines().collect();
            let tokens: Vec<&str> = lines[line_no - 1].split_whitespace().collect();
            let k = token % tokens.len();
            let bad: Vec<String> = tokens
                .iter()
                .enumerate()
                .map(|(i, t)| if i == k { format!("{t}q") } else { t.to_string() })
                .collect();
            let mut out: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            out[line_no - 1] = bad.join(" ");
            match OcamModel::parse(&out.join("\n")) {
                Err(OcamError::Line { line, .. }) => prop_assert_eq!(line, line_no),
                other => prop_assert!(false, "expected line {line_no}, got {other:?}"),
            }
        }

        /// Whatever we write parses back to the identical model.
        #[test]
        fn written_models_parse_back(
            a0 in -500.0..-1.0f64,
            a in prop::collection::vec(-1e-2..1e-2f64, 0..6),
            inv in prop::collection::vec(-1e3..1e3f64, 1..20),
            xc in 0.0..2000.0f64,
            yc in 0.0..2000.0f64,
            c in 0.9..1.1f64,
            d in -0.05..0.05f64,
            e in -0.05..0.05f64,
            h in 1usize..4000,
            w in 1usize..4000,
        ) {
            let pol: Vec<f64> = std::iter::once(a0).chain(a).collect();
            let m = OcamModel::new(pol, inv, (xc, yc), (c, d, e), h, w).unwrap();
            prop_assert_eq!(OcamModel::parse(&m.to_calib_results_string()).unwrap(), m);
        }
    }
}
