//! Camera frames through the recording and back: frames recorded as JPEG replay in order,
//! with their timestamps, equal to the rendered frames within JPEG tolerance; a recording
//! without images, of the wrong size, or not MCAP at all is refused with the reason; the
//! committed bench recording is what `omnipilot bench-data` documents.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use omnipilot::camera::replay::{ImageRecording, ReplayCamera, ReplayError, ReplayPacing};
use omnipilot::camera::{Frame, FrameSource, Grab};
use omnipilot::clock::{Clock, SimClock};
use omnipilot::geom::Pose2;
use omnipilot::omni::OmniRig;
use omnipilot::runtime::recorder::{calibration_attachments, Recorder};
use omnipilot::sim::camera::{fixed_pose, SimCamera};
use omnipilot::sim::world::World;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn rig_path() -> std::path::PathBuf {
    root().join("calib/sim_omni_640x480/rig.toml")
}

/// PSNR (dB) of `a` against `b`, over all bytes.
pub fn psnr_db(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

/// Renders `n` frames along a short drive in the office and records them at 0.2 s steps;
/// returns the rendered frames and their times.
fn record_drive(path: &Path, n: usize) -> (Vec<Vec<u8>>, Vec<f64>) {
    let rig = OmniRig::load(&rig_path()).unwrap();
    let world = World::load(root().join("worlds/office.toml")).unwrap();
    let start = world.starts()[0].pose;
    let mut rec = Recorder::create(path, "c.toml", "", &BTreeMap::new()).unwrap();
    rec.add_camera(&calibration_attachments(&rig_path()).unwrap())
        .unwrap();
    let (mut frames, mut times) = (Vec::new(), Vec::new());
    for k in 0..n {
        let pose = start.compose(&Pose2::new(0.1 * k as f64, 0.0, 0.05 * k as f64));
        let mut cam = SimCamera::new(&rig, &world, fixed_pose(pose), Default::default()).unwrap();
        let (w, h) = cam.size_px();
        let mut f = Frame::new(w, h);
        let t = 0.2 * k as f64 + 0.013;
        cam.grab(&mut f, t).unwrap();
        rec.record_image(&f.rgb, w, h, 85, t).unwrap();
        frames.push(f.rgb);
        times.push(t);
    }
    rec.finish().unwrap();
    (frames, times)
}

#[test]
fn recorded_frames_replay_in_order_with_their_times_within_jpeg_tolerance() {
    // Rendering is CPU-heavy: never beside the wall-clock run tests.
    let _timing = crate::timing();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let (frames, times) = record_drive(&path, 6);
    let rec = ImageRecording::open(&path, None, Some((640, 480))).unwrap();
    assert_eq!(rec.topic, "/camera/image");
    assert!(!rec.damage.any(), "{:?}", rec.damage);
    let mut cam = ReplayCamera::new(rec, ReplayPacing::Fast);
    assert_eq!(cam.size_px(), (640, 480));
    let mut f = Frame::new(640, 480);
    for (k, (want, t)) in frames.iter().zip(&times).enumerate() {
        assert_eq!(cam.grab(&mut f, -1.0).unwrap(), Grab::Frame);
        // The recorded time comes back to the nanosecond the recorder rounds to.
        assert!(
            (f.stamp_s - t).abs() < 2e-9,
            "frame {k}: {} vs {t}",
            f.stamp_s
        );
        let p = psnr_db(&f.rgb, want);
        assert!(p > 30.0, "frame {k}: PSNR {p:.1} dB");
        // In order: the frame is nearer its own rendering than its neighbour's.
        if k + 1 < frames.len() {
            assert!(
                p > psnr_db(&f.rgb, &frames[k + 1]),
                "frame {k} out of order"
            );
        }
    }
    assert_eq!(cam.grab(&mut f, 0.0).unwrap(), Grab::Ended);
}

#[test]
fn paced_replay_keeps_the_recorded_spacing_on_the_clock() {
    // Rendering is CPU-heavy: never beside the wall-clock run tests.
    let _timing = crate::timing();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let (_, times) = record_drive(&path, 3);
    let rec = ImageRecording::open(&path, None, None).unwrap();
    let clock = Arc::new(SimClock::new());
    clock.set(100.0);
    let mut cam = ReplayCamera::new(
        rec,
        ReplayPacing::Recorded {
            clock: clock.clone(),
        },
    );
    let mut f = Frame::new(640, 480);
    cam.grab(&mut f, 0.0).unwrap();
    assert_eq!(f.stamp_s, 100.0);
    // The next frame is due 0.2 s later: with the clock already past it, no wait, and the
    // stamp is the clock's time.
    clock.set(100.0 + (times[1] - times[0]) + 0.05);
    cam.grab(&mut f, 0.0).unwrap();
    assert_eq!(f.stamp_s, clock.now_s());
    // A waiting grab returns once the clock reaches the due time (another thread moves it).
    let c2 = clock.clone();
    let due = 100.0 + (times[2] - times[0]);
    let mover = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(30));
        c2.set(due + 0.001);
    });
    cam.grab(&mut f, 0.0).unwrap();
    mover.join().unwrap();
    assert!(f.stamp_s >= due, "{} released before {due}", f.stamp_s);
}

#[test]
fn recordings_without_images_of_the_wrong_size_or_corrupt_are_refused_with_the_reason() {
    // Rendering is CPU-heavy: never beside the wall-clock run tests.
    let _timing = crate::timing();
    let dir = tempfile::tempdir().unwrap();
    // No image channel: the topics it has are named.
    let plain = dir.path().join("plain.mcap");
    let mut rec = Recorder::create(&plain, "c.toml", "", &BTreeMap::new()).unwrap();
    rec.record_truth(&Pose2::new(1.0, 2.0, 0.0), 0.0).unwrap();
    rec.finish().unwrap();
    let e = ImageRecording::open(&plain, None, None).unwrap_err();
    assert!(matches!(e, ReplayError::NoImages { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("foxglove.CompressedImage") && msg.contains("/sim/truth"),
        "{msg}"
    );
    // Wrong size: both sizes named.
    let path = dir.path().join("r.mcap");
    record_drive(&path, 1);
    let e = ImageRecording::open(&path, None, Some((320, 240)))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("640×480") && e.contains("320×240") && e.contains("calibration"),
        "{e}"
    );
    // A topic that is not there.
    let e = ImageRecording::open(&path, Some("/front/image"), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/front/image") && e.contains("/camera/image"),
        "{e}"
    );
    // Not MCAP at all.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an MCAP file at all").unwrap();
    let e = ImageRecording::open(&junk, None, None).unwrap_err();
    assert!(matches!(e, ReplayError::NotMcap { .. }), "{e}");
    // A file cut in the middle of its data: read up to the cut, and the cut is reported.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    match ImageRecording::open(&cut, None, None) {
        Ok(r) => assert!(r.damage.truncated.is_some()),
        Err(e) => assert!(
            matches!(
                e,
                ReplayError::NotMcap { .. } | ReplayError::NoImages { .. }
            ),
            "{e}"
        ),
    }
    // Missing file: the path is named.
    let e = ImageRecording::open(&dir.path().join("nope.mcap"), None, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope.mcap"), "{e}");
}

#[test]
fn the_committed_bench_recording_has_thirty_frames_with_sonar_and_truth_masks() {
    // Rendering is CPU-heavy: never beside the wall-clock run tests.
    let _timing = crate::timing();
    let path = root().join("benches/data/frames.mcap");
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(
        size < 4_000_000,
        "bench recording is {size} bytes: keep it a few MB"
    );
    let rec = ImageRecording::open(&path, None, Some((640, 480))).unwrap();
    assert_eq!(
        rec.frames.len(),
        omnipilot::cli::bench_data::FRAMES_PER_WORLD * omnipilot::cli::bench_data::WORLDS.len()
    );
    let masks = ImageRecording::open(&path, Some("/perception/floor_mask"), None).unwrap();
    assert_eq!(masks.frames.len(), rec.frames.len());
    let bytes = std::fs::read(&path).unwrap();
    let states = mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|m| m.channel.topic == "/robot/state")
        .count();
    assert_eq!(states, rec.frames.len());
    // Regenerating with the documented command gives the same frames (timestamps differ).
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("again.mcap");
    let n = omnipilot::cli::bench_data::write_bench_recording(
        root(),
        &rig_path(),
        &again,
        1,
        &omnipilot::progress::Progress::quiet(),
    )
    .unwrap();
    assert_eq!(n, rec.frames.len());
    let fresh = ImageRecording::open(&again, None, None).unwrap();
    for (a, b) in fresh.frames.iter().zip(&rec.frames) {
        assert!(a.bytes == b.bytes, "bench frames are reproducible");
    }
}
