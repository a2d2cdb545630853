//! The committed bench recording (`benches/data/frames.mcap`) and how it is made:
//! `omnipilot bench-data` (or `make bench-data`) renders [`FRAMES_PER_WORLD`] frames in each
//! of three worlds (office, straight corridor, cluttered room) at poses drawn by a seeded
//! generator (footprint clearance ≥ 0.3 m), with σ = 2 sensor noise, and writes them in the
//! same format as a run: `/camera/image` (JPEG), `/perception/floor_mask` (the renderer's
//! true floor mask, PNG), `/robot/state` (the 16 sonar ranges ray-cast from the mounts in
//! the world, so a bench can seed the floor model as the robot would) and `/sim/truth` (the
//! pose), with the calibration attached. Same seed, same bytes of the rendered frames; the
//! file differs between runs only in its wall-clock timestamps.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use rand::{Rng, SeedableRng};

use crate::camera::{Frame, FrameSource};
use crate::geom::Pose2;
use crate::omni::OmniRig;
use crate::progress::Progress;
use crate::robot::params::SONAR_MOUNTS;
use crate::robot::state::RobotState;
use crate::runtime::recorder::{calibration_attachments, Recorder};
use crate::sim::camera::{fixed_pose, SimCamera, SimCameraOptions};
use crate::sim::world::World;

/// Frames rendered in each world.
pub const FRAMES_PER_WORLD: usize = 10;
/// Worlds of the bench recording, relative to the crate root.
pub const WORLDS: [&str; 3] = [
    "worlds/office.toml",
    "worlds/corridor_straight.toml",
    "worlds/cluttered_room.toml",
];
/// Sonar range cap (m): a beam without echo reads this.
const SONAR_MAX_M: f64 = 5.0;
/// JPEG quality of the recorded frames (q80: ≈ 50 KB a frame keeps the file small).
pub const JPEG_QUALITY: u8 = 80;
/// Frame spacing on the recording's clock (s): a 15 fps camera.
const FRAME_PERIOD_S: f64 = 1.0 / 15.0;

/// Renders the bench frames of the worlds under `root` through the rig `rig_path` into
/// `out`; returns the number of frames. `progress` sees one unit per frame.
pub fn write_bench_recording(
    root: &Path,
    rig_path: &Path,
    out: &Path,
    seed: u64,
    progress: &Progress,
) -> anyhow::Result<usize> {
    let rig = OmniRig::load(rig_path)
        .with_context(|| format!("loading the calibration {}", rig_path.display()))?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let meta = BTreeMap::from([
        ("generator".to_string(), "omnipilot bench-data".to_string()),
        ("seed".to_string(), seed.to_string()),
        ("worlds".to_string(), WORLDS.join(",")),
    ]);
    let mut rec = Recorder::create(out, "bench-data", "", &meta)?;
    rec.add_camera(&calibration_attachments(rig_path)?)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut t_s = 0.0;
    let mut frames = 0;
    let stage = progress.stage("frames", (WORLDS.len() * FRAMES_PER_WORLD) as u64);
    for world_file in WORLDS {
        let world =
            World::load(root.join(world_file)).with_context(|| format!("loading {world_file}"))?;
        for _ in 0..FRAMES_PER_WORLD {
            let pose = free_pose(&world, &mut rng)
                .with_context(|| format!("{world_file}: no free pose found"))?;
            let options = SimCameraOptions {
                noise_sigma: Some(2.0),
                seed: seed.wrapping_add(frames as u64),
                ..SimCameraOptions::default()
            };
            let mut cam = SimCamera::new(&rig, &world, fixed_pose(pose), options)?;
            let (w, h) = cam.size_px();
            let mut frame = Frame::new(w, h);
            cam.grab(&mut frame, t_s)?;
            rec.record_state(&sonar_state(&world, &pose, t_s), t_s)?;
            rec.record_truth(&pose, t_s)?;
            rec.record_image(&frame.rgb, w, h, JPEG_QUALITY, t_s)?;
            rec.record_floor_mask(cam.truth_mask(), w, h, t_s)?;
            frames += 1;
            t_s += FRAME_PERIOD_S;
            stage.set_message(world_file);
            stage.inc(1);
        }
    }
    rec.finish()?;
    Ok(frames)
}

/// A pose inside the world's bounds whose footprint clears every obstacle by 0.3 m.
fn free_pose(world: &World, rng: &mut impl Rng) -> Option<Pose2> {
    let b = world.bounds();
    for _ in 0..10_000 {
        let pose = Pose2::new(
            rng.random_range(b.min.x..b.max.x),
            rng.random_range(b.min.y..b.max.y),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        );
        if world.footprint_clearance_m(&pose) >= 0.3 && !world.footprint_intersects(&pose) {
            return Some(pose);
        }
    }
    None
}

/// The robot state a perfect sonar ring would report at `pose`: each transducer's range
/// ray-cast from its mount along its heading, capped at 5 m.
pub fn sonar_state(world: &World, pose: &Pose2, t_s: f64) -> RobotState {
    let mut state = RobotState {
        stamp_s: t_s,
        odom_from_robot: *pose,
        ..RobotState::default()
    };
    for (i, m) in SONAR_MOUNTS.iter().enumerate() {
        let origin = pose.transform_point(m.position());
        let range = world
            .raycast(
                origin,
                pose.heading_rad + m.heading_deg.to_radians(),
                SONAR_MAX_M,
            )
            .unwrap_or(SONAR_MAX_M)
            .min(SONAR_MAX_M);
        state.record_sonar(i, range, t_s);
    }
    state
}
