//! `omnipilot perceive` end to end: the binary on a simulated corridor pose with --json,
//! checked against the feature catalog and against the truth computed here from the world's
//! own geometry (not from the binary's truth block); and a malformed --pose.

use std::path::PathBuf;
use std::process::Command;

use omnipilot::geom::Pose2;
use omnipilot::perception::features::Feature;
use omnipilot::sim::world::World;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Nearest wall over the front half plane [−90°, 90°], rays every 0.25°, capped at the
/// visual sonar's 3 m.
fn front_truth_m(world: &World, pose: &Pose2) -> f64 {
    (0..=720)
        .map(|k| {
            let a = (-90.0 + 0.25 * k as f64).to_radians();
            world
                .raycast(pose.position(), pose.heading_rad + a, 3.0)
                .unwrap_or(3.0)
        })
        .fold(3.0, f64::min)
}

#[test]
fn perceive_json_matches_catalog_and_world_truth() {
    let out = std::env::temp_dir().join(format!("omnipilot-perceive-{}.png", std::process::id()));
    let world_path = root().join("worlds/corridor_straight.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["perceive", "--world"])
        .arg(&world_path)
        .args(["--pose", "5.0,0.4,20", "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "perceive failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let features = v["features"].as_object().expect("features object");
    for f in Feature::all() {
        assert!(
            features.get(f.name()).is_some(),
            "feature {} missing from the JSON",
            f.name()
        );
    }
    assert_eq!(features.len(), Feature::all().len());

    let iou = v["truth"]["segmentation_iou"].as_f64().unwrap();
    assert!(iou >= 0.9, "segmentation IoU {iou:.3} < 0.9");

    let world = World::load(&world_path).unwrap();
    let pose = Pose2::new(5.0, 0.4, 20f64.to_radians());
    let truth = front_truth_m(&world, &pose);
    let got = features[Feature::DminFront.name()].as_f64().unwrap();
    let tol = (0.1f64).max(0.1 * truth);
    assert!(
        (got - truth).abs() <= tol,
        "dmin_front {got:.3} m vs world truth {truth:.3} m (tolerance {tol:.3} m)"
    );
    let printed = v["truth"]["dmin_front_m"].as_f64().unwrap();
    assert!((printed - truth).abs() < 0.01, "printed truth {printed}");

    let bytes = std::fs::read(&out).expect("overlay written");
    let (mut scratch, mut rgb) = (Vec::new(), vec![0u8; 640 * 480 * 3]);
    omnipilot::camera::decode::png_to_rgb(&bytes, 640, 480, &mut scratch, &mut rgb)
        .expect("overlay PNG readable, 640 × 480");
    let _ = std::fs::remove_file(&out);
}

#[test]
fn a_malformed_pose_names_the_expected_form() {
    let output = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args([
            "perceive",
            "--world",
            "worlds/corridor_straight.toml",
            "--pose",
            "5.0;0.4",
        ])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("x_m,y_m,heading_deg"), "stderr: {err}");
}

/// `perceive --recording` on a frame of the committed bench recording gives exactly the
/// features of the same frame written out as a PNG and perceived with `--image` (the
/// frame decoded independently here); a frame beyond the recording names how many it has.
#[test]
fn perceive_on_a_recording_frame_matches_the_same_frame_as_an_image() {
    use omnipilot::camera::replay::{ImageRecording, ReplayCamera, ReplayPacing};
    use omnipilot::camera::Frame;
    let dir = tempfile::tempdir().unwrap();
    let mcap = root().join("benches/data/frames.mcap");
    let rec = ImageRecording::open(&mcap, None, Some((640, 480))).unwrap();
    let n = rec.frames.len();
    let mut frame = Frame::new(640, 480);
    ReplayCamera::new(rec, ReplayPacing::Fast)
        .decode(4, &mut frame)
        .unwrap();
    let png = dir.path().join("frame4.png");
    omnipilot::codec::save_png(&png, &frame.rgb, 640, 480, omnipilot::codec::PngPixels::Rgb)
        .unwrap();
    let json = |args: &[&std::ffi::OsStr]| -> serde_json::Value {
        let output = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
            .current_dir(root())
            .arg("perceive")
            .args(args)
            .arg("--json")
            .arg("--out")
            .arg(dir.path().join("overlay.png"))
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        serde_json::from_slice(&output.stdout).unwrap()
    };
    let from_recording = json(&[
        "--recording".as_ref(),
        mcap.as_os_str(),
        "--frame".as_ref(),
        "4".as_ref(),
    ]);
    let from_image = json(&["--image".as_ref(), png.as_os_str()]);
    assert_eq!(from_recording["features"], from_image["features"]);
    assert!(from_recording["features"]["dmin_front_m"].as_f64().unwrap() > 0.0);

    let output = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["perceive", "--recording"])
        .arg(&mcap)
        .args(["--frame", "999"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains(&format!("has {n} frames")), "{err}");
}

/// With `--config` naming a set on principal components the features also hold its 20
/// components: finite, of squared norm at most the 400 blocks' (an orthonormal projection
/// of a centred image of values in [0, 1] cannot exceed it), every other feature the same
/// as without; without a config they are null; a set with neither a classifier nor
/// components is refused by name.
#[test]
fn perceive_with_a_set_on_components_adds_them() {
    let dir = tempfile::tempdir().unwrap();
    let json = |config: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_omnipilot"));
        cmd.args(["perceive", "--world"])
            .arg(root().join("worlds/corridor_eval.toml"))
            .args(["--pose", "2,1.5,0.2", "--json", "--out"])
            .arg(dir.path().join("overlay.png"));
        if let Some(c) = config {
            cmd.arg("--config").arg(root().join(c));
        }
        let out = cmd.output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let features = |text: &str| -> serde_json::Map<String, serde_json::Value> {
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        v["features"].as_object().unwrap().clone()
    };
    let (ok, plain, err) = json(None);
    assert!(ok, "{err}");
    let (ok, with, err) = json(Some("models/pcr.toml"));
    assert!(ok, "{err}");
    let (plain, with) = (features(&plain), features(&with));
    let mut norm2 = 0.0;
    for (name, value) in &with {
        if name.starts_with("pc_") {
            assert!(
                plain[name].is_null(),
                "{name} without a config: {}",
                plain[name]
            );
            let v = value.as_f64().unwrap_or_else(|| panic!("{name} = {value}"));
            norm2 += v * v;
        } else {
            assert_eq!(value, &plain[name], "{name}");
        }
    }
    assert!(norm2 > 0.0 && norm2 <= 400.0, "squared norm {norm2}");
    assert_eq!(with.keys().filter(|k| k.starts_with("pc_")).count(), 20);
    let (ok, _, err) = json(Some("models/learned.toml"));
    assert!(
        !ok && err.contains("no behavior on principal components"),
        "{err}"
    );
}

/// `--doors` runs the shipped door detector on the frame: 2 m before the first door of the
/// held-out `doors_eval_b.toml` (centre (1.70, 1.40), facing +y through it) a detection
/// lies within the match tolerance of straight ahead; without the flag there is no
/// "doors" key.
#[test]
fn perceive_with_the_door_detector_finds_the_door_ahead() {
    let dir = tempfile::tempdir().unwrap();
    let run = |doors: bool| -> serde_json::Value {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_omnipilot"));
        cmd.args(["perceive", "--world"])
            .arg(root().join("worlds/doors_eval_b.toml"))
            .args(["--pose", "1.70,-0.60,90", "--json", "--out"])
            .arg(dir.path().join("overlay.png"));
        if doors {
            cmd.arg("--doors").arg(root().join("models/doors_rf.json"));
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    assert!(run(false).get("doors").is_none());
    let with = run(true);
    let tolerance_deg = omnipilot::learn::doors::MATCH_TOLERANCE_RAD.to_degrees();
    let ahead = with["doors"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|d| d["azimuth_deg"].as_f64().unwrap().abs() <= tolerance_deg)
        .count();
    assert_eq!(ahead, 1, "{}", with["doors"]);
}
