//! Free-floor segmentation against the renderer's true floor mask: IoU over random
//! collision-free poses in three worlds on their own floors, on a floor texture and a
//! lighting never used while tuning, and recovery after the floor changes under the robot.

use crate::fixtures::{rig, world};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use omnipilot::geom::{Pose2, Vec2};
use omnipilot::omni::lut::flags;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::segment::{FloorSeed, SegmentParams, Segmentation, Segmenter};
use omnipilot::robot::params::SONAR_MOUNTS;
use omnipilot::sim::render::{Illumination, OmniRenderer, RenderParams, SensorNoise};
use omnipilot::sim::sonar::{SonarParams, SonarRing};
use omnipilot::sim::world::{Floor, FloorTexture, World};

/// Frame period of the simulated camera (15 fps, the thesis' rate).
const FRAME_S: f64 = 1.0 / 15.0;
/// Driving speed while adapting: the thesis ran at 60–150 mm/s, 0.3 m/s is quicker.
const SPEED_M_S: f64 = 0.3;

/// The sonar's word on the strip ahead: the nearest noise-free echo of the four front
/// transducers (2–5, ±30°), projected on the robot's x axis.
fn free_ahead_m(sonar: &SonarRing, world: &World, pose: &Pose2) -> f32 {
    let mut free = 5.0f64;
    for (i, m) in SONAR_MOUNTS.iter().enumerate().take(6).skip(2) {
        if let Some(r) = sonar.beam_range_m(world, pose, i) {
            free = free.min(m.x_m + r * m.heading_rad().cos());
        }
    }
    free as f32
}

/// Every transducer's noise-free echo (+∞ when nothing is within its range).
fn floor_seed(sonar: &SonarRing, world: &World, pose: &Pose2) -> FloorSeed {
    let mut sonar_range_m = [f32::INFINITY; 16];
    for (i, r) in sonar_range_m.iter_mut().enumerate() {
        if let Some(d) = sonar.beam_range_m(world, pose, i) {
            *r = d as f32;
        }
    }
    FloorSeed {
        free_ahead_m: free_ahead_m(sonar, world, pose),
        sonar_range_m,
    }
}

/// IoU of `mask` against `truth` over the LUT's floor pixels (255 = floor in both).
fn iou(lut: &OmniLut, mask: &[u8], truth: &[u8]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for p in lut.floor_pixels() {
        let i = p.index as usize;
        let (a, b) = (mask[i] == 255, truth[i] == 255);
        inter += (a && b) as usize;
        union += (a || b) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Everything one simulated camera + segmenter run needs, allocated once.
struct Rig {
    lut: OmniLut,
    rgb: Vec<u8>,
    noisy: Vec<u8>,
    truth: Vec<u8>,
    out: Segmentation,
    noise: SensorNoise,
    sonar: SonarRing,
}

impl Rig {
    fn new(rig: &OmniRig, seed: u64) -> Self {
        let lut = OmniLut::new(rig, LutParams::default()).unwrap();
        let n = lut.width_px() * lut.height_px();
        Self {
            out: Segmentation::new(lut.width_px(), lut.height_px()),
            lut,
            rgb: vec![0; 3 * n],
            noisy: vec![0; 3 * n],
            truth: vec![0; n],
            // σ = 2 grey levels: a decent CCD in office light.
            noise: SensorNoise::new(2.0, seed).unwrap(),
            sonar: SonarRing::new(SonarParams::default(), seed),
        }
    }

    /// Renders, segments, and returns the IoU of this frame.
    fn frame(
        &mut self,
        world: &World,
        renderer: &mut OmniRenderer,
        seg: &mut Segmenter,
        pose: &Pose2,
        ill: &Illumination,
    ) -> f64 {
        renderer
            .render(pose, ill, &mut self.rgb, &mut self.truth)
            .unwrap();
        self.noise.apply(&self.rgb, &mut self.noisy).unwrap();
        let seed = floor_seed(&self.sonar, world, pose);
        seg.process(&self.noisy, &seed, &mut self.out).unwrap();
        iou(&self.lut, &self.out.floor_mask, &self.truth)
    }
}

/// The next pose of a simple sonar-guided drive: straight on while the path ahead is clear,
/// else turn on the spot (towards the side with more room).
fn step(world: &World, pose: &Pose2, turn_sign: f64) -> Pose2 {
    let d = SPEED_M_S * FRAME_S;
    let ahead = Pose2::new(
        pose.x_m + d * pose.heading_rad.cos(),
        pose.y_m + d * pose.heading_rad.sin(),
        pose.heading_rad,
    );
    let probe = Pose2::new(
        pose.x_m + 0.4 * pose.heading_rad.cos(),
        pose.y_m + 0.4 * pose.heading_rad.sin(),
        pose.heading_rad,
    );
    if world.footprint_clearance_m(&probe) > 0.05 {
        ahead
    } else {
        // 30°/s on the spot.
        Pose2::new(
            pose.x_m,
            pose.y_m,
            pose.heading_rad + turn_sign * 0.5 * FRAME_S,
        )
    }
}

/// A random pose with at least 0.25 m clearance, from which every one of 16 rays meets a
/// wall within 30 m (inside the world, not in a walled-off void).
fn random_pose(world: &World, rng: &mut ChaCha8Rng) -> Pose2 {
    let b = world.bounds();
    loop {
        let pose = Pose2::new(
            rng.random_range(b.min.x..b.max.x),
            rng.random_range(b.min.y..b.max.y),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        );
        if world.footprint_clearance_m(&pose) < 0.25 {
            continue;
        }
        let inside = (0..16).all(|k| {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            world.raycast(pose.position(), a, 30.0).is_some()
        });
        if inside {
            return pose;
        }
    }
}

/// What [`mean_iou`] measured.
struct Scores {
    mean_iou: f64,
    worst_iou: f64,
    per_world: Vec<(String, f64)>,
    /// Fraction of the scored frames whose front-half-plane dmin, computed by the feature
    /// extractor on the segmented mask, is within max(0.1 m, 10 %) of the world's true
    /// nearest obstacle (capped at the visual sonar's range).
    dmin_within_tolerance: f64,
}

/// Mean IoU over `poses` random poses in each world: at each pose the robot drives
/// `frames` frames from a freshly reset segmenter (which adapts as it goes, as after
/// switching on) and the last frame is scored, its IoU and the dmin the features read from
/// the segmented mask. (Carrying the models from pose to pose instead teleports the robot
/// between floors, which no driving robot sees.)
fn mean_iou(
    worlds: &[&str],
    floor: Option<&Floor>,
    ill: &Illumination,
    poses: usize,
    frames: usize,
    seed: u64,
) -> Scores {
    use crate::features::synth::front_nearest_obstacle_m;
    use omnipilot::perception::features::{
        Feature, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
    };
    let rig = rig();
    let mut sim = Rig::new(&rig, seed);
    let mut fx = FeatureExtractor::new(&rig, &sim.lut, &FeatureParams::default()).unwrap();
    let max_range_m = sim.lut.params().max_range_m;
    let mut features = FeatureVector::default();
    let mut dmin_ok = 0usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut total, mut count, mut worst) = (0.0, 0usize, 1.0f64);
    let mut per_world = Vec::new();
    for name in worlds {
        let world = world(name);
        let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
        if let Some(f) = floor {
            renderer.set_floor(f);
        }
        let mut seg = Segmenter::new(&sim.lut, SegmentParams::default()).unwrap();
        let mut world_total = 0.0;
        for _ in 0..poses {
            let mut pose = random_pose(&world, &mut rng);
            let start = pose;
            seg.reset();
            let turn = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let (mut last, mut scored) = (0.0, pose);
            for _ in 0..frames {
                last = sim.frame(&world, &mut renderer, &mut seg, &pose, ill);
                scored = pose;
                pose = step(&world, &pose, turn);
            }
            fx.process(
                &FeatureInput {
                    floor_mask: &sim.out.floor_mask,
                    markers: None,
                    turn_flag: 0,
                },
                &mut features,
            )
            .unwrap();
            let truth = front_nearest_obstacle_m(&world, &scored).min(max_range_m);
            let got = features.get(Feature::DminFront);
            if (got - truth).abs() <= (0.1f64).max(0.1 * truth) {
                dmin_ok += 1;
            } else {
                println!("{name}: dmin {got:.3} m, truth {truth:.3} m at {scored:?}");
            }
            if last < 0.8 {
                println!("{name}: IoU {last:.3} driving from {start:?}");
            }
            world_total += last;
            worst = worst.min(last);
        }
        per_world.push((name.to_string(), world_total / poses as f64));
        total += world_total;
        count += poses;
    }
    Scores {
        mean_iou: total / count as f64,
        worst_iou: worst,
        per_world,
        dmin_within_tolerance: dmin_ok as f64 / count as f64,
    }
}

const WORLDS: [&str; 3] = [
    "office.toml",
    "cluttered_room.toml",
    "corridor_straight.toml",
];
/// 70 poses × 3 worlds = 210 scored frames, each after 4 frames (0.27 s) of driving.
const POSES_PER_WORLD: usize = 70;
const FRAMES_PER_POSE: usize = 4;

/// Also the front-half-plane dmin the features read from the segmented mask on those
/// frames, against the truth within max(0.1 m, 10 %), in ≥ 95 % of the frames (measured
/// 98.1 % on the default floors, 96.7 % held out; on three other seeds each 95.7–97.1 %
/// and 96.7–97.6 %). Before the sonar free-space prior it was 91.4 % / 90.0 %: light-grey
/// office tiles next to the body and along grey walls read as wall.
#[test]
fn segmentation_matches_true_floor_on_the_worlds_own_floors() {
    let s = mean_iou(
        &WORLDS,
        None,
        &Illumination::default(),
        POSES_PER_WORLD,
        FRAMES_PER_POSE,
        11,
    );
    let (mean, per_world) = (s.mean_iou, &s.per_world);
    println!(
        "default floors: mean IoU {mean:.4}, worst {:.4}, {per_world:?}; dmin within tolerance {:.3}",
        s.worst_iou, s.dmin_within_tolerance
    );
    assert!(mean >= 0.95, "mean IoU {mean:.4} < 0.95 ({per_world:?})");
    assert_dmin_within_tolerance(&s);
}

/// The goal: dmin within max(0.1 m, 10 %) of the truth in ≥ 95 % of the frames.
fn assert_dmin_within_tolerance(s: &Scores) {
    assert!(
        s.dmin_within_tolerance >= 0.95,
        "dmin within tolerance in only {:.1} % of the frames",
        100.0 * s.dmin_within_tolerance
    );
}

/// A floor and a lighting held out: no shipped world uses terrazzo, and these parameters
/// were fixed before the segmenter was first run on them.
fn held_out_floor() -> Floor {
    Floor {
        texture: FloorTexture::Terrazzo,
        colours: vec![
            [178, 172, 160],
            [95, 92, 96],
            [150, 75, 60],
            [220, 215, 205],
        ],
        regions: vec![],
    }
}

fn held_out_illumination() -> Illumination {
    Illumination {
        gain: 0.8,
        colour_temperature: 0.4,
        gradient_per_m: Vec2::new(0.03, -0.02),
    }
}

#[test]
fn segmentation_generalises_to_a_held_out_floor_and_lighting() {
    let s = mean_iou(
        &WORLDS,
        Some(&held_out_floor()),
        &held_out_illumination(),
        POSES_PER_WORLD,
        FRAMES_PER_POSE,
        12,
    );
    let (mean, per_world) = (s.mean_iou, &s.per_world);
    println!(
        "held-out floor and light: mean IoU {mean:.4}, worst {:.4}, {per_world:?}; dmin within tolerance {:.3}",
        s.worst_iou, s.dmin_within_tolerance
    );
    assert!(mean >= 0.90, "mean IoU {mean:.4} < 0.90 ({per_world:?})");
    assert_dmin_within_tolerance(&s);
}

#[test]
fn a_new_floor_texture_is_absorbed_within_seconds_of_driving() {
    let rig = rig();
    let mut sim = Rig::new(&rig, 13);
    let world = world("corridor_straight.toml");
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let mut seg = Segmenter::new(&sim.lut, SegmentParams::default()).unwrap();
    // The same segmenter with a floor model that all but stops learning after its first
    // frame: it shows the change is real, i.e. that adaptation is what the test measures.
    let mut frozen = Segmenter::new(
        &sim.lut,
        SegmentParams {
            floor_forgetting: 1e-6,
            floor_memory_forgetting: 1e-6,
            ..SegmentParams::default()
        },
    )
    .unwrap();
    let mut frozen_out = Segmentation::new(sim.lut.width_px(), sim.lut.height_px());
    let ill = Illumination::default();
    let mut pose = Pose2::new(1.0, 0.0, 0.0);
    let mut frame =
        |sim: &mut Rig, renderer: &mut OmniRenderer, seg: &mut Segmenter, pose: &Pose2| {
            let adaptive = sim.frame(&world, renderer, seg, pose, &ill);
            let seed = floor_seed(&sim.sonar, &world, pose);
            frozen.process(&sim.noisy, &seed, &mut frozen_out).unwrap();
            (adaptive, iou(&sim.lut, &frozen_out.floor_mask, &sim.truth))
        };
    // 2 s on the corridor's own plain grey floor.
    let mut before = (0.0, 0.0);
    for _ in 0..30 {
        before = frame(&mut sim, &mut renderer, &mut seg, &pose);
        pose = step(&world, &pose, 1.0);
    }
    assert!(
        before.0 > 0.9 && before.1 > 0.9,
        "before the change: IoU {before:.3?}"
    );
    // The floor becomes brown carpet: nothing of the old floor model fits it.
    renderer.set_floor(&Floor {
        texture: FloorTexture::Carpet,
        colours: vec![[110, 70, 45], [95, 60, 40]],
        regions: vec![],
    });
    let mut trace = Vec::new();
    let mut frozen_trace = Vec::new();
    for _ in 0..45 {
        let (a, f) = frame(&mut sim, &mut renderer, &mut seg, &pose);
        trace.push(a);
        frozen_trace.push(f);
        pose = step(&world, &pose, 1.0);
    }
    println!("IoU after the change, per frame (15 fps): {trace:.3?}");
    println!("same, floor model frozen: {frozen_trace:.3?}");
    let recovered = trace.iter().position(|&v| v > 0.9);
    println!(
        "recovered above 0.9 after {:?} s",
        recovered.map(|k| k as f64 * FRAME_S)
    );
    assert!(
        frozen_trace[30..].iter().all(|&v| v < 0.5),
        "a frozen floor model copes with the new floor, the test measures nothing: {:.3?}",
        &frozen_trace[30..]
    );
    // Within 2 s (30 frames) IoU is back above 0.9 and stays there for the third second.
    // (The seed strip is read before the frame is classified, so in practice the dip lasts
    // a frame or two.)
    assert!(
        trace[30..].iter().all(|&v| v > 0.9),
        "IoU in the third second: {:.3?}",
        &trace[30..]
    );
}

#[test]
fn segmentation_marks_nothing_outside_the_floor_pixel_set() {
    let rig = rig();
    let mut sim = Rig::new(&rig, 14);
    let world = world("office.toml");
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let mut seg = Segmenter::new(&sim.lut, SegmentParams::default()).unwrap();
    let pose = world.start("corridor_west").unwrap();
    sim.frame(
        &world,
        &mut renderer,
        &mut seg,
        &pose,
        &Illumination::default(),
    );
    for (i, &fl) in sim.lut.flags().iter().enumerate() {
        if fl & flags::FLOOR == 0 {
            assert_eq!(sim.out.floor_mask[i], 0, "pixel {i} flags {fl}");
            assert_eq!(sim.out.similarity[i], 0, "pixel {i} flags {fl}");
        }
    }
}

/// The sonar prior on its own: a frame of one uniform grey, where floor and non-floor
/// models see the same colour (each expert's log ratio ≈ ln(0.99/0.8) ≈ 0.2 nat, short of
/// the 0.85 nat of P = 0.7), and every transducer echoing at 1 m. Where the prior applies
/// (within ±12° of a beam axis, ≤ 0.85 m from its mount: inside the 15° cone and 0.1 m
/// short of echo − margin, clear of the 5-px smoothing) every floor pixel is floor; farther
/// than 1.1 m from every mount (beyond the echo, where no cone and no gap can be free)
/// none is; and with the prior switched off the near pixels are not floor either.
#[test]
fn the_sonar_prior_marks_floor_exactly_where_the_sonar_is_free() {
    let rig = rig();
    let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
    let (w, h) = (lut.width_px(), lut.height_px());
    let rgb = vec![150u8; 3 * w * h];
    let seed = FloorSeed {
        free_ahead_m: 5.0,
        sonar_range_m: [1.0; 16],
    };
    let mount_polar = |x: f32, y: f32| {
        SONAR_MOUNTS.map(|m| {
            let (dx, dy) = (x as f64 - m.x_m, y as f64 - m.y_m);
            let off = omnipilot::geom::wrap_angle(dy.atan2(dx) - m.heading_rad()).abs();
            (off, dx.hypot(dy))
        })
    };
    let segment = |logit: f32| {
        let params = SegmentParams {
            sonar_free_logit: logit,
            ..SegmentParams::default()
        };
        let mut seg = Segmenter::new(&lut, params).unwrap();
        let mut out = Segmentation::new(w, h);
        for _ in 0..5 {
            seg.process(&rgb, &seed, &mut out).unwrap();
        }
        out.floor_mask
    };
    let with_prior = segment(2.0);
    let without = segment(0.0);
    let (mut near, mut far) = (0, 0);
    for p in lut.floor_pixels() {
        let i = p.index as usize;
        if lut.range_m()[i] < 0.35 {
            continue;
        }
        let [x, y] = lut.floor_xy_m()[i];
        let polar = mount_polar(x, y);
        if polar
            .iter()
            .any(|&(off, d)| off <= 12f64.to_radians() && d <= 0.85)
        {
            near += 1;
            assert_eq!(with_prior[i], 255, "pixel {i} at ({x:.2}, {y:.2}) m: free");
            assert_eq!(
                without[i], 0,
                "pixel {i} at ({x:.2}, {y:.2}) m without the prior"
            );
        } else if polar.iter().all(|&(_, d)| d > 1.1) {
            far += 1;
            assert_eq!(
                with_prior[i], 0,
                "pixel {i} at ({x:.2}, {y:.2}) m: beyond the echo"
            );
        }
    }
    assert!(
        near > 10_000 && far > 10_000,
        "{near} near, {far} far pixels"
    );
}

#[test]
fn a_bad_sonar_prior_parameter_is_refused_by_name() {
    use omnipilot::perception::segment::SegmentError;
    let lut = OmniLut::new(&rig(), LutParams::default()).unwrap();
    for (params, name) in [
        (
            SegmentParams {
                sonar_free_logit: -1.0,
                ..SegmentParams::default()
            },
            "sonar_free_logit",
        ),
        (
            SegmentParams {
                sonar_free_margin_m: f32::NAN,
                ..SegmentParams::default()
            },
            "sonar_free_margin_m",
        ),
        (
            SegmentParams {
                sonar_free_half_angle_rad: 4.0,
                ..SegmentParams::default()
            },
            "sonar_free_half_angle_rad",
        ),
    ] {
        match Segmenter::new(&lut, params) {
            Err(SegmentError::Param { name: got, .. }) => assert_eq!(got, name),
            other => panic!("{name}: {:?}", other.map(|_| ())),
        }
    }
}

#[test]
fn the_mask_alone_is_the_mask_of_the_full_output_and_a_wrong_similarity_size_is_refused() {
    let rig = rig();
    let mut sim = Rig::new(&rig, 5);
    let world = world("corridor_straight.toml");
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let mut full = Segmenter::new(&sim.lut, SegmentParams::default()).unwrap();
    let mut alone = Segmenter::new(&sim.lut, SegmentParams::default()).unwrap();
    let (w, h) = (sim.lut.width_px(), sim.lut.height_px());
    let mut mask_only = Segmentation::mask_only(w, h);
    assert!(mask_only.similarity.is_empty());
    let ill = Illumination::default();
    let mut pose = Pose2::new(1.0, 0.0, 0.0);
    for _ in 0..8 {
        sim.frame(&world, &mut renderer, &mut full, &pose, &ill);
        let seed = floor_seed(&sim.sonar, &world, &pose);
        alone.process(&sim.noisy, &seed, &mut mask_only).unwrap();
        assert_eq!(mask_only.floor_mask, sim.out.floor_mask);
        // The full output's similarity agrees with its mask: P ≥ 0.7 where floor, below
        // elsewhere, to the rounding of P·255 (0.7·255 = 178.5).
        let floor = sim.out.floor_mask.iter().filter(|&&m| m == 255).count();
        assert!(floor > 10_000, "{floor} floor pixels");
        for (&m, &s) in sim.out.floor_mask.iter().zip(&sim.out.similarity) {
            let agrees = if m == 255 { s >= 178 } else { s <= 179 };
            assert!(agrees, "mask {m}, P·255 {s}");
        }
        pose = step(&world, &pose, 1.0);
    }
    let mut bad = Segmentation::mask_only(w, h);
    bad.similarity = vec![0; 10];
    let seed = floor_seed(&sim.sonar, &world, &pose);
    let err = alone.process(&sim.noisy, &seed, &mut bad).unwrap_err();
    assert!(err.to_string().contains("out.similarity"), "{err}");
}
