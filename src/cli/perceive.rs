//! One-shot perception of a single frame (`omnipilot perceive`): a simulated view of a world
//! at a given pose, or a recorded 640×480 PNG or JPEG, through the floor segmenter and the feature
//! extractor, with an overlay image and (for a simulated pose) the truth from the world's
//! geometry to compare against.
//!
//! The segmenter adapts its appearance models frame by frame, so a single frame is fed
//! [`PerceiveOptions::passes`] times (default 8): the first pass only seeds the floor model
//! from the strip ahead and the sonar beams, later passes refine it against the non-floor
//! evidence of the previous pass. For a simulated pose the floor seed is the control tick's
//! ([`floor_seed`]) of the world's noise-free sonar echoes, the free strip capped at the
//! default config's `camera.max_free_ahead_m`; for an image it is
//! [`PerceiveOptions::free_ahead_m`] (no sonar). Homing-marker masks are thresholded here on chromaticity (the markers are the
//! saturated red and green discs of `sim::render`): red where r = R/(R+G+B) ≥ 0.55 and
//! g ≤ 0.25, green where g ≥ 0.5 and r ≤ 0.3, both with R+G+B ≥ 90, over floor pixels only.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde_json::{json, Map, Value};

use crate::camera::{Frame, FrameSource};
use crate::config::Config;
use crate::geom::{Pose2, Vec2};
use crate::omni::lut::sector_centre_rad;
use crate::omni::{LutParams, OmniLut, OmniRig};
use crate::perception::features::catalog::SECTOR_DMIN;
use crate::perception::features::{
    Feature, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use crate::perception::pipeline::{floor_seed, marker_masks_into};
use crate::perception::segment::{FloorSeed, SegmentParams, Segmentation, Segmenter, SONARS};
use crate::robot::params::SONAR_MOUNTS;
use crate::robot::state::RobotState;
use crate::sim::camera::{fixed_pose, SimCamera};
use crate::sim::sonar::{SonarParams, SonarRing};
use crate::sim::world::World;

/// The form `--pose` takes, for error messages and help.
pub const POSE_FORM: &str = "x_m,y_m,heading_deg (e.g. 2.0,0.5,30)";

/// Parses `x_m,y_m,heading_deg` into a pose (heading converted to radians).
pub fn parse_pose(text: &str) -> Result<Pose2, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let bad = || format!("--pose {text:?}: expected {POSE_FORM}");
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut v = [0.0; 3];
    for (slot, p) in v.iter_mut().zip(&parts) {
        *slot = p.parse::<f64>().map_err(|_| bad())?;
        if !slot.is_finite() {
            return Err(bad());
        }
    }
    Ok(Pose2::new(v[0], v[1], v[2].to_radians()))
}

/// What to perceive.
#[derive(Debug, Clone)]
pub enum PerceiveSource {
    /// A simulated frame of `world` at `pose`.
    Sim { world: PathBuf, pose: Pose2 },
    /// A recorded RGB PNG of the rig's size.
    Image(PathBuf),
    /// Frame `frame` (0-based) of the image topic of an MCAP recording (ours, or any with
    /// `foxglove.CompressedImage` frames of the rig's size).
    Recording { path: PathBuf, frame: usize },
}

#[derive(Debug, Clone)]
pub struct PerceiveOptions {
    pub source: PerceiveSource,
    /// The rig file (`calib/sim_omni_640x480/rig.toml`).
    pub calib: PathBuf,
    /// Overlay PNG to write.
    pub out: Option<PathBuf>,
    /// Segmentation passes over the frame (≥ 1).
    pub passes: usize,
    /// Image mode: free floor assumed ahead of the robot for the floor seed (m).
    pub free_ahead_m: f32,
    /// A door detector (`train doors`) to run on the frame.
    pub doors: Option<PathBuf>,
    /// A behavior set whose `[scenario]` classifier labels the frame.
    pub config: Option<PathBuf>,
}

/// Truth from the world's geometry for a simulated pose.
#[derive(Debug, Clone)]
pub struct Truth {
    /// Per front sector (centre within ±90°): sector index and the nearest obstacle within
    /// its 22.5° wedge (rays every 0.5°), capped at the visual sonar's max range (m).
    pub front_sectors: Vec<(usize, f64)>,
    /// Nearest obstacle over the front half plane [−90°, 90°] (rays every 0.5°, capped).
    pub dmin_front_m: f64,
    /// Distance from the robot centre to the nearest obstacle in any direction (m).
    pub nearest_obstacle_m: f64,
    /// Marker pairs: name, red and green centres in the robot frame (m).
    pub markers: Vec<(String, Vec2, Vec2)>,
    /// IoU of the segmentation against the rendered true floor mask over the floor pixels.
    pub iou: f64,
    /// The world's scenario label at the pose, if it has one there.
    pub scenario: Option<crate::scenario::Scenario>,
}

/// The outcome of [`perceive`].
#[derive(Debug, Clone)]
pub struct Perception {
    pub features: FeatureVector,
    pub truth: Option<Truth>,
    /// Marker pixel counts (red, green).
    pub marker_pixels: (usize, usize),
    /// The config's scenario classifier on this frame (with `--config` naming a set that has
    /// one).
    pub scenario: Option<crate::decide::scenario::ScenarioEstimate>,
    /// The door detector's detections on this frame (with `doors`).
    pub doors: Option<Vec<crate::learn::doors::Detection>>,
}

impl Perception {
    /// The JSON report: `features` by catalog name, and `truth` for a simulated pose.
    pub fn to_json(&self) -> Value {
        let mut features = Map::new();
        for f in Feature::all() {
            features.insert(f.name().to_string(), json_number(self.features.get(*f)));
        }
        let mut out = Map::new();
        out.insert("features".into(), Value::Object(features));
        out.insert(
            "marker_pixels".into(),
            json!({"red": self.marker_pixels.0, "green": self.marker_pixels.1}),
        );
        if let Some(e) = &self.scenario {
            let p: Map<String, Value> = crate::scenario::Scenario::ALL
                .iter()
                .map(|s| (s.name().to_string(), json_number(e.p[*s as usize])))
                .collect();
            out.insert("scenario".into(), json!({"label": e.label.name(), "p": p}));
        }
        if let Some(doors) = &self.doors {
            let d: Vec<Value> = doors
                .iter()
                .map(|d| {
                    json!({
                        "azimuth_deg": d.azimuth_rad.to_degrees(),
                        "peak": d.peak,
                        "width_deg": d.width_rad.to_degrees(),
                    })
                })
                .collect();
            out.insert("doors".into(), Value::Array(d));
        }
        if let Some(t) = &self.truth {
            let sectors: Vec<Value> = t
                .front_sectors
                .iter()
                .map(|(s, d)| {
                    json!({
                        "sector": s,
                        "feature": SECTOR_DMIN[*s].name(),
                        "centre_deg": sector_centre_rad(*s, SONARS).to_degrees(),
                        "dmin_m": d,
                    })
                })
                .collect();
            let markers: Vec<Value> = t
                .markers
                .iter()
                .map(|(n, r, g)| json!({"name": n, "red_m": [r.x, r.y], "green_m": [g.x, g.y]}))
                .collect();
            out.insert(
                "truth".into(),
                json!({
                    "front_sectors": sectors,
                    "dmin_front_m": t.dmin_front_m,
                    "nearest_obstacle_m": t.nearest_obstacle_m,
                    "markers_robot_frame": markers,
                    "segmentation_iou": t.iou,
                    "scenario": t.scenario.map(|s| s.name()),
                }),
            );
        }
        Value::Object(out)
    }
}

/// The text report: the features the behaviors read most (nearest obstacle ahead, the
/// collision distance, the safe heading) and, for a simulated pose, the truth beside them.
impl std::fmt::Display for Perception {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "dmin_front {:.3} m, dc {:.3} m, theta_safe {:.1} deg",
            self.features.get(Feature::DminFront),
            self.features.get(Feature::Dc),
            self.features.get(Feature::ThetaSafe).to_degrees()
        )?;
        if let Some(e) = &self.scenario {
            write!(
                f,
                "\nscenario: {} (p corridor {:.3}, open {:.3}, cluttered {:.3})",
                e.label, e.p[0], e.p[1], e.p[2]
            )?;
        }
        if let Some(doors) = &self.doors {
            write!(f, "\ndoors: {}", doors.len())?;
            for d in doors {
                write!(
                    f,
                    "\n  at {:+.1} deg (cumulative p {:.2}, {:.1} deg wide)",
                    d.azimuth_rad.to_degrees(),
                    d.peak,
                    d.width_rad.to_degrees()
                )?;
            }
        }
        if let Some(t) = &self.truth {
            write!(
                f,
                "\ntruth: dmin_front {:.3} m, nearest obstacle {:.3} m, segmentation IoU {:.3}",
                t.dmin_front_m, t.nearest_obstacle_m, t.iou
            )?;
        }
        Ok(())
    }
}

fn json_number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Runs segmentation and features on one frame; writes the overlay if asked.
pub fn perceive(opts: &PerceiveOptions) -> anyhow::Result<Perception> {
    anyhow::ensure!(
        opts.passes >= 1,
        "--passes {}: must be at least 1",
        opts.passes
    );
    let rig = OmniRig::load(&opts.calib)
        .with_context(|| format!("calibration {}", opts.calib.display()))?;
    let lut_params = LutParams::default();
    let max_range_m = lut_params.max_range_m;
    let lut = OmniLut::new(&rig, lut_params)?;
    let (w, h) = (lut.width_px(), lut.height_px());
    let mut frame = Frame::new(w, h);

    let (seed, world_pose) = match &opts.source {
        PerceiveSource::Sim { world, pose } => {
            let world = World::load(world)?;
            let mut cam = SimCamera::new(&rig, &world, fixed_pose(*pose), Default::default())?;
            cam.grab(&mut frame, 0.0)?;
            // The seed the control tick computes from the same readings, all fresh.
            let state = sonar_state(&world, pose);
            let max_free_ahead_m = Config::default_config().camera.max_free_ahead_m;
            let seed = floor_seed(&state, 0.0, 0.0, max_free_ahead_m);
            (seed, Some((world, *pose, cam.truth_mask().to_vec())))
        }
        PerceiveSource::Image(path) => {
            load_image(path, &mut frame)?;
            (FloorSeed::ahead_only(opts.free_ahead_m), None)
        }
        PerceiveSource::Recording { path, frame: k } => {
            use crate::camera::replay::{ImageRecording, ReplayCamera, ReplayPacing};
            let recording = ImageRecording::open(path, None, Some((w, h)))?;
            if recording.damage.any() {
                tracing::warn!("{}: {}", path.display(), recording.damage);
            }
            let n = recording.frames.len();
            anyhow::ensure!(
                *k < n,
                "--frame {k}: {} has {n} frames on {} (0..{n})",
                path.display(),
                recording.topic
            );
            ReplayCamera::new(recording, ReplayPacing::Fast).decode(*k, &mut frame)?;
            (FloorSeed::ahead_only(opts.free_ahead_m), None)
        }
    };

    let mut seg = Segmenter::new(&lut, SegmentParams::default())?;
    let mut out = Segmentation::new(w, h);
    for _ in 0..opts.passes {
        seg.process(&frame.rgb, &seed, &mut out)?;
    }
    let (red, green) = marker_masks(&lut, &frame.rgb);
    let marker_pixels = (
        red.iter().filter(|&&v| v != 0).count(),
        green.iter().filter(|&&v| v != 0).count(),
    );
    let mut fx = FeatureExtractor::new(&rig, &lut, &FeatureParams::default())?;
    let mut features = FeatureVector::default();
    fx.process(
        &FeatureInput {
            floor_mask: &out.floor_mask,
            markers: Some((&red[..], &green[..])),
            turn_flag: 0,
        },
        &mut features,
    )?;

    let truth = world_pose.map(|(world, pose, mask)| Truth {
        front_sectors: front_sector_truth(&world, &pose, max_range_m),
        dmin_front_m: min_range(&world, &pose, -90.0, 90.0, max_range_m),
        nearest_obstacle_m: world.distance_to_obstacle_m(pose.position()),
        markers: world
            .markers()
            .iter()
            .map(|m| {
                (
                    m.name.clone(),
                    pose.inverse_transform_point(m.red),
                    pose.inverse_transform_point(m.green),
                )
            })
            .collect(),
        iou: iou(&lut, &out.floor_mask, &mask),
        scenario: world.scenario_at(pose.position()),
    });
    // With a behavior set: its PCA's components into the features (as the pipeline writes
    // them) and its scenario classifier's verdict.
    let scenario = match &opts.config {
        None => None,
        Some(path) => {
            let config = Config::load(path)?;
            let mut stage = crate::runtime::tick::scenario_stage(&config)?;
            let controller = config.controller()?;
            let pca = crate::runtime::tick::perception_pca(stage.as_ref(), controller.pca())
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            anyhow::ensure!(
                stage.is_some() || pca.is_some(),
                "{}: has no [scenario] classifier and no behavior on principal components",
                path.display()
            );
            let mut projection = Vec::new();
            if let Some((pca, k)) = pca {
                let mut grid = crate::perception::pca::MaskGrid::new(&lut, pca.grid_side())?;
                let mut image = vec![0.0; grid.dim()];
                grid.downsample(&out.floor_mask, &mut image);
                let mut all = vec![0.0; pca.n_components()];
                pca.project(&image, &mut all)?;
                projection = all[..k].to_vec();
                for (&f, &p) in crate::perception::features::catalog::PC
                    .iter()
                    .zip(&projection)
                {
                    features.set(f, p);
                }
            }
            stage.as_mut().map(|s| s.classify(&features, &projection))
        }
    };

    let doors = match &opts.doors {
        None => None,
        Some(path) => {
            use crate::model_file::VersionedModel;
            let file = crate::learn::doors::DetectorFile::load(path)?;
            let mut detector = crate::learn::doors::DoorDetector::new(file, &rig)
                .with_context(|| format!("door detector {}", path.display()))?;
            let mut found = Vec::new();
            detector.process(&frame.rgb, &mut found)?;
            Some(found)
        }
    };

    if let Some(path) = &opts.out {
        let img = overlay(&rig, &frame, &out.floor_mask, &red, &green, &features);
        img.save(path)
            .with_context(|| format!("writing overlay {}", path.display()))?;
    }
    Ok(Perception {
        features,
        truth,
        marker_pixels,
        scenario,
        doors,
    })
}

/// The robot state a robot at `pose` would report from its (noise-free) sonar ring, every
/// reading taken at time 0: each beam's echo, or the ring's maximum range when it hears
/// nothing (as the robot reports no echo).
fn sonar_state(world: &World, pose: &Pose2) -> RobotState {
    let ring = SonarRing::new(SonarParams::default(), 1);
    let mut state = RobotState::default();
    for i in 0..SONAR_MOUNTS.len() {
        let range_m = ring
            .beam_range_m(world, pose, i)
            .unwrap_or(ring.params().max_range_m);
        state.record_sonar(i, range_m, 0.0);
    }
    state
}

/// Nearest obstacle over robot azimuths [lo_deg, hi_deg], rays every 0.5°, capped.
pub fn min_range(world: &World, pose: &Pose2, lo_deg: f64, hi_deg: f64, cap_m: f64) -> f64 {
    let steps = ((hi_deg - lo_deg) / 0.5).round().max(1.0) as usize;
    (0..=steps)
        .map(|k| {
            let a = (lo_deg + (hi_deg - lo_deg) * k as f64 / steps as f64).to_radians();
            world
                .raycast(pose.position(), pose.heading_rad + a, cap_m)
                .unwrap_or(cap_m)
                .min(cap_m)
        })
        .fold(cap_m, f64::min)
}

/// Truth per sector whose centre lies within ±90°.
fn front_sector_truth(world: &World, pose: &Pose2, cap_m: f64) -> Vec<(usize, f64)> {
    let half = 180.0 / SONARS as f64;
    (0..SONARS)
        .filter_map(|s| {
            let c = sector_centre_rad(s, SONARS).to_degrees();
            (c.abs() <= 90.0).then(|| (s, min_range(world, pose, c - half, c + half, cap_m)))
        })
        .collect()
}

/// IoU over the LUT's floor pixels (non-zero = floor in both).
pub fn iou(lut: &OmniLut, mask: &[u8], truth: &[u8]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for p in lut.floor_pixels() {
        let i = p.index as usize;
        let (a, b) = (mask[i] != 0, truth[i] != 0);
        inter += (a && b) as usize;
        union += (a || b) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Red and green marker masks by chromaticity (see the module docs), freshly allocated.
pub fn marker_masks(lut: &OmniLut, rgb: &[u8]) -> (Vec<u8>, Vec<u8>) {
    let n = lut.width_px() * lut.height_px();
    let (mut red, mut green) = (vec![0u8; n], vec![0u8; n]);
    marker_masks_into(lut, rgb, &mut red, &mut green);
    (red, green)
}

/// Reads a PNG or JPEG file (at most [`crate::files::IMAGE`]'s size) into `frame`; a
/// decoder error, a truncated file or another size than the calibration's is an error
/// naming the file.
fn load_image(path: &Path, frame: &mut Frame) -> anyhow::Result<()> {
    use crate::camera::decode::{png_to_rgb, JpegToRgb};
    let bytes = crate::files::read(path, crate::files::IMAGE)?;
    let (w, h) = (frame.width_px, frame.height_px);
    let decoded = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        png_to_rgb(&bytes, w, h, &mut Vec::new(), &mut frame.rgb)
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        JpegToRgb::new().decode_into(&bytes, w, h, &mut frame.rgb)
    } else {
        bail!(
            "image {}: neither PNG nor JPEG (it starts with {:02X?}); allowed are PNG and JPEG files",
            path.display(),
            &bytes[..bytes.len().min(4)]
        );
    };
    decoded.map_err(|e| {
        anyhow::anyhow!(
            "image {}: {e} (the calibration is for {w}×{h} frames)",
            path.display()
        )
    })?;
    frame.stamp_s = 0.0;
    frame.seq = 1;
    Ok(())
}

/// The frame with the floor tinted green, the 16 sector ranges as yellow rays ending in a
/// dot, and each marker cluster's pixels painted and ringed in its colour.
fn overlay(
    rig: &OmniRig,
    frame: &Frame,
    floor: &[u8],
    red: &[u8],
    green: &[u8],
    features: &FeatureVector,
) -> crate::codec::RgbImage {
    let w = frame.width_px;
    let mut img = crate::codec::RgbImage {
        width_px: w,
        height_px: frame.height_px,
        rgb: frame.rgb.clone(),
    };
    for (px, &f) in img.rgb.chunks_exact_mut(3).zip(floor) {
        if f != 0 {
            let [r, g, b] = [px[0] as u16, px[1] as u16, px[2] as u16];
            px.copy_from_slice(&[
                (r * 3 / 5) as u8,
                ((g * 3 + 255 * 2) / 5) as u8,
                (b * 3 / 5) as u8,
            ]);
        }
    }
    let put = |img: &mut crate::codec::RgbImage, row: f64, col: f64, c: [u8; 3]| {
        img.put_nearest(row, col, c)
    };
    const YELLOW: [u8; 3] = [255, 230, 0];
    for (s, f) in SECTOR_DMIN.iter().enumerate() {
        let a = sector_centre_rad(s, SONARS);
        let d = features.get(*f);
        let dir = Vec2::new(a.cos(), a.sin());
        let steps = 60;
        for k in 0..=steps {
            let r = 0.3 + (d - 0.3).max(0.0) * k as f64 / steps as f64;
            let (row, col) = rig.pixel_of_floor_point(dir * r);
            put(&mut img, row, col, YELLOW);
        }
        let (row, col) = rig.pixel_of_floor_point(dir * d);
        for dr in -2..=2 {
            for dc in -2..=2 {
                put(&mut img, row + dr as f64, col + dc as f64, YELLOW);
            }
        }
    }
    for (mask, colour) in [(red, [255, 0, 255]), (green, [0, 255, 255])] {
        let (mut n, mut sr, mut sc) = (0usize, 0.0, 0.0);
        for (i, &v) in mask.iter().enumerate() {
            if v != 0 {
                n += 1;
                sr += (i / w) as f64;
                sc += (i % w) as f64;
                put(&mut img, (i / w) as f64, (i % w) as f64, colour);
            }
        }
        if n > 0 {
            let (cr, cc) = (sr / n as f64, sc / n as f64);
            for k in 0..72 {
                let t = k as f64 * std::f64::consts::TAU / 72.0;
                put(&mut img, cr + 8.0 * t.sin(), cc + 8.0 * t.cos(), colour);
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_parse_in_degrees_and_bad_ones_name_the_form() {
        let p = parse_pose("1.5, -0.25,90").unwrap();
        assert_eq!((p.x_m, p.y_m), (1.5, -0.25));
        assert!((p.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        for bad in ["1,2", "1,2,3,4", "a,b,c", "1,2,inf", ""] {
            let e = parse_pose(bad).unwrap_err();
            assert!(e.contains("x_m,y_m,heading_deg"), "{bad}: {e}");
        }
    }
}
