//! Nonsense input is refused with the file and the value named: calibrations that cannot
//! describe a camera (centre outside the image, a 10⁹ m mast, an `invpol` of zeros, height
//! and width swapped), an OCamCalib file given where a rig file belongs, a JPEG cut in half,
//! worlds whose start is in a box, on a wall, outside the bounds or not enclosed, or that
//! have no walls or too many, and devices or oversized files in place of any user file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use omnipilot::camera::replay::ImageRecording;
use omnipilot::config::Config;
use omnipilot::omni::OmniRig;
use omnipilot::sim::world::World;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sim_calib_dir() -> PathBuf {
    root().join("calib/sim_omni_640x480")
}

fn omnipilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(args)
        .output()
        .unwrap()
}

/// A copy of the shipped rig in a temporary directory, with `from` replaced by `to` in the
/// file `name` (`rig.toml` or `calib_results.txt`).
fn edited_rig(name: &str, from: &str, to: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    for f in ["rig.toml", "calib_results.txt"] {
        let mut text = std::fs::read_to_string(sim_calib_dir().join(f)).unwrap();
        if f == name {
            assert!(text.contains(from), "{from}");
            text = text.replacen(from, to, 1);
        }
        std::fs::write(dir.path().join(f), text).unwrap();
    }
    let rig = dir.path().join("rig.toml");
    (dir, rig)
}

#[test]
fn implausible_calibrations_are_refused_naming_the_file_and_the_value() {
    let zeros = format!("13{}", " 0".repeat(13));
    let invpol_line = std::fs::read_to_string(sim_calib_dir().join("calib_results.txt"))
        .unwrap()
        .lines()
        .find(|l| l.starts_with("13 "))
        .unwrap()
        .to_string();
    let cases: [(&str, &str, &str, &[&str]); 5] = [
        (
            "calib_results.txt",
            "238.6 321.4",
            "10000 -10000",
            &[
                "calib_results.txt",
                "centre",
                "10000",
                "-10000",
                "0 ≤ row < 480",
            ],
        ),
        (
            "rig.toml",
            "camera_height_m = 0.45",
            "camera_height_m = 1e9",
            &["rig.toml", "camera_height_m = 1000000000", "0.2..=3"],
        ),
        (
            "calib_results.txt",
            &invpol_line,
            &zeros,
            &[
                "calib_results.txt",
                "invpol",
                "does not invert pol",
                "within 1 px",
            ],
        ),
        (
            "calib_results.txt",
            "\n480 640\n",
            "\n640 480\n",
            &["rig.toml", "mirror_radius_px = 235", "640×480", "swapped"],
        ),
        // A centre inside the image but too near its top edge for the rig's mirror circle:
        // the message names the calibration too (it holds the centre), not only the rig.
        (
            "calib_results.txt",
            "238.6 321.4",
            "38.6 321.4",
            &[
                "rig.toml",
                "mirror_radius_px = 235",
                "row 38.6",
                "past the edge",
                "calib_results.txt",
            ],
        ),
    ];
    for (file, from, to, words) in cases {
        let (_dir, rig) = edited_rig(file, from, to);
        let e = OmniRig::load(&rig).unwrap_err().to_string();
        for w in words {
            assert!(e.contains(w), "{to}: `{e}` lacks `{w}`");
        }
    }
    // The shipped rig passes every check.
    OmniRig::load(&sim_calib_dir().join("rig.toml")).unwrap();
}

#[test]
fn an_ocamcalib_file_given_as_the_rig_is_answered_with_a_rig_file_that_loads() {
    let calib = sim_calib_dir().join("calib_results.txt");
    let o = omnipilot(&[
        "perceive",
        "--calib",
        calib.to_str().unwrap(),
        "--world",
        "worlds/office.toml",
        "--pose",
        "1,0,0",
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        e.contains("is an OCamCalib calibration") && e.contains("rig.toml"),
        "{e}"
    );
    assert!(!e.contains("TOML parse error"), "{e}");
    // The template printed names the file; saved beside it, it loads.
    let template: String = e
        .lines()
        .skip_while(|l| !l.starts_with("calib_results = "))
        .take_while(|l| l.contains(" = "))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(
        template.starts_with("calib_results = \"calib_results.txt\"\n"),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(&calib, dir.path().join("calib_results.txt")).unwrap();
    std::fs::write(dir.path().join("rig.toml"), &template).unwrap();
    let rig = OmniRig::load(&dir.path().join("rig.toml")).unwrap();
    assert_eq!(rig.mirror_radius_px, 235.0);
}

#[test]
fn a_jpeg_cut_in_half_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (640usize, 480usize);
    let rgb: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [(x / 3) as u8, (y / 2) as u8, ((x + y) / 5) as u8]
        })
        .collect();
    let mut jpeg = Vec::new();
    omnipilot::codec::encode_jpeg_rgb(&rgb, w, h, 90, &mut jpeg).unwrap();
    let (full, cut) = (dir.path().join("full.jpg"), dir.path().join("cut.jpg"));
    std::fs::write(&full, &jpeg).unwrap();
    std::fs::write(&cut, &jpeg[..jpeg.len() / 2]).unwrap();
    let out = dir.path().join("o.png");
    let perceive = |image: &Path| {
        omnipilot(&[
            "perceive",
            "--image",
            image.to_str().unwrap(),
            "--passes",
            "1",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let o = perceive(&full);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = perceive(&cut);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("cut.jpg") && e.contains("truncated"), "{e}");
}

const ROOM_WALLS: &str =
    "[[walls]]\npoints_m = [[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0], [-3.0, 3.0]]\nclosed = true\n";

fn start(name: &str, x_m: f64, y_m: f64) -> String {
    format!("[[starts]]\nname = \"{name}\"\nx_m = {x_m:?}\ny_m = {y_m:?}\n")
}

#[test]
fn worlds_whose_start_is_blocked_outside_or_open_or_without_walls_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let a_box = "[[boxes]]\ncentre_m = [1.0, 1.0]\nsize_m = [1.0, 1.0]\n";
    let cases: Vec<(&str, String, &[&str])> = vec![
        (
            "in_box.toml",
            format!("{ROOM_WALLS}{a_box}{}", start("crate", 1.1, 0.9)),
            &["start `crate` at (1.1, 0.9) m", "footprint", "overlaps"],
        ),
        (
            "on_wall.toml",
            format!("{ROOM_WALLS}{}", start("door", 3.0, 0.0)),
            &["start `door` at (3, 0) m", "overlaps a wall or box"],
        ),
        (
            "outside.toml",
            format!(
                "[bounds]\nmin_m = [-3.0, -3.0]\nmax_m = [3.0, 3.0]\n{ROOM_WALLS}{}",
                start("far", 8.0, 0.0)
            ),
            &["start `far` at (8, 0) m", "outside the world bounds"],
        ),
        (
            "open.toml",
            format!(
                "[[walls]]\npoints_m = [[3.0, -3.0], [-3.0, -3.0], [-3.0, 3.0], [3.0, 3.0]]\n{}",
                start("field", 0.0, 0.0)
            ),
            &[
                "start `field`",
                "not enclosed: the ray at 0°",
                "meets no wall",
            ],
        ),
        (
            "no_walls.toml",
            format!("{a_box}{}", start("void", -1.0, -1.0)),
            &["walls", "at least one wall"],
        ),
    ];
    for (name, text, words) in &cases {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        let e = World::load(&path).unwrap_err().to_string();
        assert!(e.contains(path.to_str().unwrap()), "{e}");
        for w in *words {
            assert!(e.contains(w), "{name}: `{e}` lacks `{w}`");
        }
    }
    // `run` stops at the world instead of driving from inside the box.
    let out = dir.path().join("run");
    let world = dir.path().join("in_box.toml");
    let o = omnipilot(&[
        "run",
        "--world",
        world.to_str().unwrap(),
        "--duration-s",
        "2",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("in_box.toml") && e.contains("overlaps"), "{e}");
    // The same room with the start on free floor loads.
    let ok = dir.path().join("ok.toml");
    std::fs::write(
        &ok,
        format!("{ROOM_WALLS}{a_box}{}", start("free", -1.0, -1.0)),
    )
    .unwrap();
    World::load(&ok).unwrap();
}

#[test]
fn element_counts_and_file_sizes_are_bounded_and_the_refusal_names_the_count() {
    let dir = tempfile::tempdir().unwrap();
    // One polyline of 100 002 points: 100 001 wall segments.
    let mut text = String::from("[[walls]]\npoints_m = [");
    for k in 0..100_002 {
        text.push_str(&format!("[{}.0, {}.0],", k % 2, k / 2));
    }
    text.push_str("]\n");
    let many = dir.path().join("many.toml");
    std::fs::write(&many, &text).unwrap();
    let e = World::load(&many).unwrap_err().to_string();
    assert!(
        e.contains("many.toml") && e.contains("100001 walls") && e.contains("at most 100000"),
        "{e}"
    );
    let mut map = String::from("2D-Map\nLINES\n");
    for k in 0..100_001 {
        map.push_str(&format!("0 {k} 1000 {k}\n"));
    }
    let many_map = dir.path().join("many.map");
    std::fs::write(&many_map, map).unwrap();
    let e = World::load(&many_map).unwrap_err().to_string();
    assert!(e.contains("many.map") && e.contains("100001 walls"), "{e}");
    // A 17 MiB world is refused by its size before it is parsed.
    let big = dir.path().join("big.toml");
    std::fs::write(&big, vec![b'#'; 17 << 20]).unwrap();
    let e = World::load(&big).unwrap_err().to_string();
    assert!(
        e.contains("big.toml") && e.contains("17825792 bytes") && e.contains("16 MiB"),
        "{e}"
    );
}

/// Runs the binary with `args`, killing it if it has not ended after 20 s (a reader that
/// grows forever on `/dev/zero` would never end).
fn omnipilot_bounded(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            panic!("{args:?} still running after 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn devices_in_place_of_user_files_are_refused_at_once() {
    let zero = Path::new("/dev/zero");
    let said = |e: String| {
        assert!(
            e.contains("/dev/zero") && e.contains("character device"),
            "{e}"
        );
    };
    said(World::load(zero).unwrap_err().to_string());
    said(OmniRig::load(zero).unwrap_err().to_string());
    said(Config::load(zero).unwrap_err().to_string());
    said(
        ImageRecording::open(zero, None, None)
            .unwrap_err()
            .to_string(),
    );
    // A rig naming /dev/zero as its calibration.
    let dir = tempfile::tempdir().unwrap();
    let rig = std::fs::read_to_string(sim_calib_dir().join("rig.toml"))
        .unwrap()
        .replace("\"calib_results.txt\"", "\"/dev/zero\"");
    std::fs::write(dir.path().join("rig.toml"), rig).unwrap();
    said(
        OmniRig::load(&dir.path().join("rig.toml"))
            .unwrap_err()
            .to_string(),
    );
    // Through the binary: check-config and perceive --image.
    for args in [
        &["check-config", "/dev/zero"][..],
        &["perceive", "--image", "/dev/zero"][..],
        &["perceive", "--world", "/dev/zero", "--pose", "1,0,0"][..],
    ] {
        let o = omnipilot_bounded(args);
        assert!(!o.status.success(), "{args:?}");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        said(text);
    }
}
