//! `omnipilot train doors` and `omnipilot eval-doors` (thesis App. E, README "Doors"): the
//! door detector's training data rendered in the simulator, its random forest, and its
//! precision and recall on rendered panoramas of other worlds.
//!
//! Frames: per world, `poses` seeded random poses — uniform over the world's bounds, any
//! heading, the robot's footprint ≥ 0.2 m from every wall and box and enclosed (8 rays hit
//! something) — each rendered by the omni renderer with a random illumination (gain
//! 0.8–1.2, colour temperature ±0.3, brightness gradient ±2 %/m) and sensor noise
//! (σ = 3 grey levels), then unwrapped and cut into the detector's 90 windows
//! (`learn::doors`). Training gives the world a random appearance every
//! [`FRAMES_PER_APPEARANCE`] frames ([`recoloured`]), keeps every door window, each
//! not-door window with probability `negative_keep` (a pose has ~80 of them), and leaves
//! out the windows the label rule leaves out; then, `hard_negative_rounds` times, renders
//! the same frames again, adds the not-door windows an earlier forest calls doors with
//! p ≥ `hard_negative_p` and fits again (on the development split one round took the
//! precision from 0.62 to 0.88). The forest (√d inputs a split, leaves of at least
//! `min_leaf` rows, which with the tree count sets the file's size) reports its
//! out-of-bag error and confusion. Evaluation runs the sliding-window detector on every
//! frame and scores the detections against the doors the world file places
//! (`learn::doors::score`); with `pass_starts` it then drives door-passing episodes with
//! `decide::door_pass` ([`PassReport`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::geom::{Pose2, Vec2};
use crate::learn::classify::forest::{Forest, ForestOptions};
use crate::learn::classify::{argmax, Data};
use crate::learn::doors::{
    doors_in_view, match_views, score, window_label, Detection, DetectorFile, DoorDetector,
    DoorView, LabelRule, Score, WindowFeatures, WindowLabel, DOOR, MATCH_TOLERANCE_RAD, NOT_DOOR,
};
use crate::model_file::VersionedModel;
use crate::omni::OmniRig;
use crate::progress::Progress;
use crate::sim::render::{Illumination, OmniRenderer, RenderParams, SensorNoise};
use crate::sim::world::World;

/// Width of the range bins of the evaluation's recall (m).
const RANGE_BIN_M: f64 = 1.0;
/// Smallest footprint clearance of a sampled pose (m).
const POSE_CLEARANCE_M: f64 = 0.2;
/// Sensor noise of the rendered frames (grey levels).
const NOISE_SIGMA: f32 = 3.0;

/// What `train doors` does.
#[derive(Debug, Clone)]
pub struct DoorTrainJob {
    pub worlds: Vec<PathBuf>,
    pub rig: PathBuf,
    pub poses_per_world: usize,
    pub negative_keep: f64,
    pub trees: usize,
    pub min_leaf: usize,
    /// Window width in HOG cells.
    pub window_cells: usize,
    /// Centre cells of a window its probability is added to.
    pub mask_cells: usize,
    /// Give every few frames a random appearance ([`recoloured`]).
    pub recolour: bool,
    /// Retrainings with the hard negatives of the previous forest.
    pub hard_negative_rounds: usize,
    /// A not-door window an earlier round's forest gives at least this door probability is
    /// a hard negative, kept whatever `negative_keep` drew (Dalal & Triggs's retraining).
    pub hard_negative_p: f64,
    pub seed: u64,
    pub out: PathBuf,
}

/// What `eval-doors` does.
#[derive(Debug, Clone)]
pub struct DoorEvalJob {
    pub model: PathBuf,
    pub worlds: Vec<PathBuf>,
    pub rig: PathBuf,
    pub poses_per_world: usize,
    pub seed: u64,
    pub out: Option<PathBuf>,
    /// Write the first N panoramas with their cumulative probability as PNGs here.
    pub images: Option<(PathBuf, usize)>,
    /// Door-passing episodes after the detection scores (0: none).
    pub pass_starts: usize,
}

/// Renders a world's seeded random frames.
struct Frames {
    world: World,
    /// The world as loaded (training re-colours copies of it).
    original: World,
    renderer: OmniRenderer,
    noise: SensorNoise,
    rng: ChaCha8Rng,
    clean: Vec<u8>,
    rgb: Vec<u8>,
    mask: Vec<u8>,
}

impl Frames {
    fn new(path: &Path, rig: &OmniRig, seed: u64) -> anyhow::Result<Self> {
        let world = World::load(path)?;
        anyhow::ensure!(
            !world.doors().is_empty(),
            "world {}: has no [[doors]]; the door detector needs worlds with doors",
            path.display()
        );
        let renderer = OmniRenderer::new(rig, &world, RenderParams::default())?;
        let n = renderer.width_px() * renderer.height_px();
        Ok(Self {
            original: world.clone(),
            world,
            renderer,
            noise: SensorNoise::new(NOISE_SIGMA, seed ^ 0x5EED)?,
            rng: ChaCha8Rng::seed_from_u64(seed),
            clean: vec![0; 3 * n],
            rgb: vec![0; 3 * n],
            mask: vec![0; n],
        })
    }

    /// Gives the world a random appearance (see [`recoloured`]) and a renderer for it.
    fn recolour(&mut self, rig: &OmniRig) -> anyhow::Result<()> {
        self.world = recoloured(&self.original, &mut self.rng);
        self.renderer = OmniRenderer::new(rig, &self.world, RenderParams::default())?;
        Ok(())
    }

    /// A random free, enclosed pose (see the module doc).
    fn pose(&mut self) -> anyhow::Result<Pose2> {
        let b = self.world.bounds();
        let reach_m = (b.max - b.min).norm() + 1.0;
        for _ in 0..10_000 {
            let p = Pose2::new(
                self.rng.random_range(b.min.x..b.max.x),
                self.rng.random_range(b.min.y..b.max.y),
                self.rng
                    .random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let enclosed = (0..8).all(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                self.world.raycast(p.position(), a, reach_m).is_some()
            });
            if enclosed && self.world.footprint_clearance_m(&p) >= POSE_CLEARANCE_M {
                return Ok(p);
            }
        }
        anyhow::bail!(
            "world {}: no free pose found in 10 000 tries",
            self.world.name()
        )
    }

    /// Renders a random frame into `self.rgb`; returns its pose.
    fn next(&mut self) -> anyhow::Result<Pose2> {
        let pose = self.pose()?;
        self.render_at(&pose)?;
        Ok(pose)
    }

    /// Renders the frame at `pose` (random illumination, noise) into `self.rgb`.
    fn render_at(&mut self, pose: &Pose2) -> anyhow::Result<()> {
        let light = Illumination {
            gain: self.rng.random_range(0.8..1.2),
            colour_temperature: self.rng.random_range(-0.3..0.3),
            gradient_per_m: Vec2::new(
                self.rng.random_range(-0.02..0.02),
                self.rng.random_range(-0.02..0.02),
            ),
        };
        self.renderer
            .render(pose, &light, &mut self.clean, &mut self.mask)?;
        self.noise.apply(&self.clean, &mut self.rgb)?;
        Ok(())
    }
}

/// Training frames between two appearances of a world: a renderer's tables take ~0.1 s
/// to build, five frames ~10 ms.
const FRAMES_PER_APPEARANCE: usize = 5;

/// `world` with a random appearance, the same geometry: walls one light colour (each
/// channel 140–250), door frames one colour anywhere in 20–230 at least 40 grey levels from
/// the walls (a frame the colour of its wall has no edge to find), leaves and other boxes
/// each their own colour in 20–230, and the floor one of tiles, carpet, plain, wood with
/// random colours (terrazzo is left to the held-out worlds).
pub fn recoloured(world: &World, rng: &mut ChaCha8Rng) -> World {
    use crate::sim::world::{BoxObstacle, Floor, FloorTexture, Wall};
    let grey =
        |c: [u8; 3]| 0.299 * f64::from(c[0]) + 0.587 * f64::from(c[1]) + 0.114 * f64::from(c[2]);
    let colour = |rng: &mut ChaCha8Rng, lo: u8, hi: u8| -> [u8; 3] {
        [
            rng.random_range(lo..=hi),
            rng.random_range(lo..=hi),
            rng.random_range(lo..=hi),
        ]
    };
    let wall_rgb = colour(rng, 140, 250);
    let frame_rgb = loop {
        let c = colour(rng, 20, 230);
        if (grey(c) - grey(wall_rgb)).abs() >= 40.0 {
            break c;
        }
    };
    let walls: Vec<Wall> = world
        .walls()
        .iter()
        .map(|w| Wall {
            colour: wall_rgb,
            ..w.clone()
        })
        .collect();
    let posts: Vec<Vec2> = world
        .doors()
        .iter()
        .flat_map(|d| d.post_centres())
        .collect();
    let boxes: Vec<BoxObstacle> = world
        .boxes()
        .iter()
        .map(|b| {
            let is_post = posts.iter().any(|p| (*p - b.centre).norm() < 1e-9);
            BoxObstacle {
                colour: if is_post {
                    frame_rgb
                } else {
                    colour(rng, 20, 230)
                },
                ..b.clone()
            }
        })
        .collect();
    let textures = [
        FloorTexture::Tiles,
        FloorTexture::Carpet,
        FloorTexture::Plain,
        FloorTexture::Wood,
    ];
    let floor_look = |rng: &mut ChaCha8Rng| {
        let t = textures[rng.random_range(0..textures.len())];
        let base = colour(rng, 60, 220);
        let second = base.map(|v| v.saturating_sub(rng.random_range(10..40)));
        (t, vec![base, second])
    };
    let (texture, colours) = floor_look(rng);
    let regions = world
        .floor()
        .regions
        .iter()
        .map(|r| {
            let (texture, colours) = floor_look(rng);
            crate::sim::world::FloorRegion {
                texture,
                colours,
                ..r.clone()
            }
        })
        .collect();
    let floor = Floor {
        texture,
        colours,
        regions,
    };
    World::new(
        world.name().to_string(),
        walls,
        boxes,
        floor,
        world.markers().to_vec(),
        world.starts().to_vec(),
        world.goals().to_vec(),
        Some(world.bounds()),
    )
    .with_doors(world.doors().to_vec())
}

/// Default of [`DoorTrainJob::hard_negative_p`].
pub const HARD_NEGATIVE_P: f64 = 0.3;

/// Training rows of one pass over the frames.
struct Rows {
    data: Data,
    skipped: usize,
    left_out: usize,
    hard: usize,
}

/// Renders the training frames (the same ones every pass: the seeds restart) and keeps
/// their windows by the label rule, `negative_keep` and the hard negatives of every
/// forest in `earlier` (so a round keeps the hard negatives of all rounds before it).
fn collect_rows(
    job: &DoorTrainJob,
    rig: &OmniRig,
    file: &DetectorFile,
    features: &mut WindowFeatures,
    earlier: &[Forest],
    progress: &Progress,
) -> anyhow::Result<Rows> {
    use crate::learn::classify::{Classifier, CLASSES};
    let d = features.descriptor_len();
    let half = features.window_half_width_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed.wrapping_mul(31).wrapping_add(7));
    let (mut x, mut y, mut group) = (Vec::new(), Vec::new(), Vec::new());
    let (mut skipped, mut left_out, mut hard) = (0usize, 0usize, 0usize);
    let mut row = vec![0.0; d];
    let mut p = [0.0; CLASSES];
    let what = if earlier.is_empty() {
        "render"
    } else {
        "render (hard negatives)"
    };
    let stage = progress.stage(what, (job.worlds.len() * job.poses_per_world) as u64);
    for (wi, path) in job.worlds.iter().enumerate() {
        let mut frames = Frames::new(path, rig, job.seed.wrapping_add(1000 * wi as u64))?;
        for pi in 0..job.poses_per_world {
            if job.recolour && pi % FRAMES_PER_APPEARANCE == 0 {
                frames.recolour(rig)?;
            }
            let pose = frames.next()?;
            features.prepare(&frames.rgb)?;
            let views = doors_in_view(&frames.world, &pose, &file.label_rule);
            for k in 0..features.windows() {
                let label = window_label(features.window_centre_rad(k), half, &views);
                // Drawn for every not-door window, so each pass draws the same.
                let drawn = label == WindowLabel::NotDoor && rng.random_bool(job.negative_keep);
                let class = match label {
                    WindowLabel::Door => DOOR,
                    WindowLabel::NotDoor if drawn => NOT_DOOR,
                    WindowLabel::NotDoor => {
                        if !earlier.is_empty() {
                            for (r, v) in row.iter_mut().zip(features.descriptor(k)?) {
                                *r = f64::from(*v);
                            }
                        }
                        let is_hard = earlier.iter().any(|f| {
                            f.predict_proba(&row, &mut p);
                            p[DOOR] >= job.hard_negative_p
                        });
                        if !is_hard {
                            skipped += 1;
                            continue;
                        }
                        hard += 1;
                        NOT_DOOR
                    }
                    WindowLabel::LeftOut => {
                        left_out += 1;
                        continue;
                    }
                };
                x.extend(features.descriptor(k)?.iter().map(|&v| f64::from(v)));
                y.push(class);
                group.push(wi * job.poses_per_world + pi);
            }
            stage.inc(1);
        }
    }
    stage.finish();
    let data = Data { d, x, y, group };
    let doors = data.y.iter().filter(|&&c| c == DOOR).count();
    anyhow::ensure!(
        doors > 0 && doors < data.n(),
        "the frames gave {doors} door and {} not-door windows; both are needed (more \
         --poses, or worlds whose doors the poses see)",
        data.n() - doors
    );
    Ok(Rows {
        data,
        skipped,
        left_out,
        hard,
    })
}

fn fit_forest(
    job: &DoorTrainJob,
    data: &Data,
    options: &ForestOptions,
    progress: &Progress,
) -> anyhow::Result<(Forest, crate::learn::classify::forest::OobReport)> {
    let fit = progress.stage("forest", 1);
    let r = Forest::fit_with(data, job.trees, job.seed, options);
    fit.inc(1);
    fit.finish();
    Ok(r)
}

/// The training report (`OUT.report.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DoorTrainReport {
    pub worlds: Vec<String>,
    pub poses_per_world: usize,
    pub recolour: bool,
    pub seed: u64,
    pub label_rule: LabelRule,
    pub window_deg: f64,
    pub descriptor_len: usize,
    pub door_rows: usize,
    pub not_door_rows: usize,
    pub hard_negative_rounds: usize,
    pub hard_negative_p: f64,
    /// Not-door windows kept (in the last round) because an earlier forest called them
    /// doors with probability ≥ `hard_negative_p`.
    pub hard_negative_rows: usize,
    /// Not-door windows not drawn (by `negative_keep`) and windows left out by the rule.
    pub not_door_windows_skipped: usize,
    pub left_out_windows: usize,
    pub trees: usize,
    pub min_leaf: usize,
    /// OOB error after 1, 10, 20, … trees and at the end.
    pub oob_error_by_trees: Vec<(usize, f64)>,
    pub oob_error: f64,
    /// Rows: true not-door, door; columns: predicted not-door, door (out of bag).
    pub oob_confusion: [[usize; 2]; 2],
    pub oob_precision: f64,
    pub oob_recall: f64,
    pub model_bytes: u64,
    pub seconds: f64,
}

/// `train doors`: renders, trains, writes the model and `OUT.report.json`.
pub fn train_doors(job: &DoorTrainJob, progress: &Progress) -> anyhow::Result<DoorTrainReport> {
    anyhow::ensure!(!job.worlds.is_empty(), "--world: give at least one world");
    anyhow::ensure!(
        job.poses_per_world > 0,
        "--poses: must be at least 1 a world"
    );
    anyhow::ensure!(
        job.negative_keep > 0.0 && job.negative_keep <= 1.0,
        "--negative-keep {}: allowed is 0 < p ≤ 1",
        job.negative_keep
    );
    anyhow::ensure!(
        (1..=1000).contains(&job.trees),
        "--trees {}: allowed is 1–1000",
        job.trees
    );
    anyhow::ensure!(job.min_leaf >= 1, "--min-leaf: must be at least 1");
    anyhow::ensure!(
        job.hard_negative_p > 0.0 && job.hard_negative_p < 1.0,
        "--hard-negative-p {}: allowed is 0 < p < 1",
        job.hard_negative_p
    );
    if let Some(dir) = job.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let started = Instant::now();
    let rig =
        OmniRig::load(&job.rig).with_context(|| format!("calibration {}", job.rig.display()))?;
    // The geometry of the file to be written; its forest is filled in below.
    let mut file = DetectorFile::new(Forest { trees: Vec::new() });
    anyhow::ensure!(
        (2..=30).contains(&job.window_cells),
        "--window-cells {}: allowed is 2–30 cells of {} px",
        job.window_cells,
        file.cell_px
    );
    file.window_cells = job.window_cells;
    file.mask_cells = job.mask_cells;
    let mut features = WindowFeatures::new(&file, &rig)?;
    let d = features.descriptor_len();
    let half = features.window_half_width_rad();
    let options = ForestOptions {
        min_leaf: job.min_leaf,
        importance: false,
        ..ForestOptions::default()
    };
    let mut rows = collect_rows(job, &rig, &file, &mut features, &[], progress)?;
    let (mut forest, mut oob) = fit_forest(job, &rows.data, &options, progress)?;
    let mut earlier = Vec::new();
    for _ in 0..job.hard_negative_rounds {
        earlier.push(forest);
        rows = collect_rows(job, &rig, &file, &mut features, &earlier, progress)?;
        (forest, oob) = fit_forest(job, &rows.data, &options, progress)?;
    }
    let data = &rows.data;
    let door_rows = data.y.iter().filter(|&&c| c == DOOR).count();
    let not_door_rows = data.n() - door_rows;
    let mut confusion = [[0usize; 2]; 2];
    for (v, &t) in oob.oob_votes.iter().zip(&data.y) {
        if v.iter().any(|&p| p > 0.0) {
            let pred = usize::from(argmax(v) == DOOR);
            confusion[usize::from(t == DOOR)][pred] += 1;
        }
    }
    let ratio = |a: usize, b: usize| {
        if a + b == 0 {
            1.0
        } else {
            a as f64 / (a + b) as f64
        }
    };
    file.forest = forest;
    // Compact JSON: the pretty form of `VersionedModel::save` puts every leaf's three
    // class fractions on lines of their own, 3× the bytes of a forest; the loader reads both.
    file.check(&job.out.display().to_string())?;
    std::fs::write(&job.out, serde_json::to_string(&file)? + "\n")
        .with_context(|| format!("writing {}", job.out.display()))?;
    let model_bytes = std::fs::metadata(&job.out)?.len();
    let errs = &oob.error_by_trees;
    let mut by_trees: Vec<(usize, f64)> = (0..errs.len())
        .filter(|t| t % 10 == 9 || *t == 0)
        .map(|t| (t + 1, errs[t]))
        .collect();
    if by_trees.last().map(|p| p.0) != Some(errs.len()) {
        by_trees.push((errs.len(), *errs.last().unwrap_or(&0.0)));
    }
    let report = DoorTrainReport {
        worlds: job.worlds.iter().map(|p| p.display().to_string()).collect(),
        poses_per_world: job.poses_per_world,
        recolour: job.recolour,
        seed: job.seed,
        label_rule: file.label_rule,
        window_deg: (2.0 * half).to_degrees(),
        descriptor_len: d,
        door_rows,
        not_door_rows,
        hard_negative_rounds: job.hard_negative_rounds,
        hard_negative_p: job.hard_negative_p,
        hard_negative_rows: rows.hard,
        not_door_windows_skipped: rows.skipped,
        left_out_windows: rows.left_out,
        trees: job.trees,
        min_leaf: job.min_leaf,
        oob_error_by_trees: by_trees,
        oob_error: *errs.last().unwrap_or(&0.0),
        oob_confusion: confusion,
        oob_precision: ratio(confusion[1][1], confusion[0][1]),
        oob_recall: ratio(confusion[1][1], confusion[1][0]),
        model_bytes,
        seconds: started.elapsed().as_secs_f64(),
    };
    let report_path = job.out.with_extension("report.json");
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", report_path.display()))?;
    Ok(report)
}

/// One world's detection figures.
#[derive(Debug, Clone, Serialize)]
pub struct WorldScore {
    pub world: String,
    pub poses: usize,
    pub detectable_doors: usize,
    pub score: Score,
    pub precision: f64,
    pub recall: f64,
}

/// The evaluation report.
#[derive(Debug, Clone, Serialize)]
pub struct DoorEvalReport {
    pub model: String,
    pub seed: u64,
    pub threshold: f64,
    pub match_tolerance_deg: f64,
    pub label_rule: LabelRule,
    pub worlds: Vec<WorldScore>,
    pub total: Score,
    pub precision: f64,
    pub recall: f64,
    /// Recall by the door's range: (from m, to m, found, detectable).
    pub recall_by_range: Vec<(f64, f64, usize, usize)>,
    /// Mean |azimuth error| of the true positives.
    pub mean_abs_azimuth_error_deg: f64,
    /// Detection time a frame (unwrap, HOG, 90 windows through the forest), mean.
    pub detect_ms_per_frame: f64,
    /// The door-passing episodes, when asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub passing: Option<PassReport>,
    pub seconds: f64,
}

/// Door passing (`decide::door_pass`) from seeded starts before the doors of the worlds.
#[derive(Debug, Clone, Serialize)]
pub struct PassReport {
    pub starts: usize,
    pub passed: usize,
    pub contacts: usize,
    pub timeouts: usize,
    pub max_time_s: f64,
    pub episodes: Vec<PassEpisode>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PassEpisode {
    pub world: String,
    pub door: usize,
    /// Start pose (x m, y m, heading deg).
    pub start: (f64, f64, f64),
    pub outcome: &'static str,
    pub time_s: f64,
}

/// Control period of the door-passing episodes (the thesis's 10 Hz).
const PASS_DT_S: f64 = 0.1;
/// Longest episode: 2.2 m at 0.15 m/s is 15 s; turning in place adds a few.
const PASS_MAX_S: f64 = 40.0;
/// Past the wall by this much the door is passed.
const PASSED_M: f64 = 0.6;

/// Runs `starts` door-passing episodes, the worlds in turn: a random door, a random side;
/// the start 1.6–2.2 m from the wall on the door's normal, up to 0.8 m to either side of
/// it, facing the door's centre ± 20°, its footprint ≥ 0.2 m clear and the door's centre in
/// line of sight. Each 0.1 s tick renders the frame (random illumination, noise σ 3), runs
/// the detector and the behavior, and moves the robot kinematically by the command. An
/// episode fails on a contact (the footprint touches a wall or box) or after 40 s; it
/// succeeds when the robot crossed the wall line between the posts and is 0.6 m past it.
fn pass_doors(
    job: &DoorEvalJob,
    rig: &OmniRig,
    detector: &mut DoorDetector,
    progress: &Progress,
) -> anyhow::Result<PassReport> {
    use crate::decide::door_pass::DoorPass;
    use crate::sim::kinematics::integrate_twist;
    let mut worlds = Vec::new();
    for (wi, path) in job.worlds.iter().enumerate() {
        worlds.push(Frames::new(
            path,
            rig,
            job.seed.wrapping_add(77 + 1000 * wi as u64),
        )?);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed.wrapping_add(4242));
    let mut detections = Vec::with_capacity(16);
    let mut episodes = Vec::new();
    let stage = progress.stage("door passing", job.pass_starts as u64);
    for s in 0..job.pass_starts {
        let frames = &mut worlds[s % job.worlds.len()];
        let doors = frames.world.doors().to_vec();
        let (door_index, side, start) = 'found: {
            for _ in 0..10_000 {
                let di = rng.random_range(0..doors.len());
                let d = &doors[di];
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let n = Vec2::new(d.heading_rad.cos(), d.heading_rad.sin()) * side;
                let p = d.centre - n * rng.random_range(1.6..2.2)
                    + d.along() * rng.random_range(-0.8..0.8);
                let to = d.centre - p;
                let heading = to.y.atan2(to.x) + rng.random_range(-20f64..20.0).to_radians();
                let pose = Pose2::new(p.x, p.y, heading);
                let in_sight = frames
                    .world
                    .raycast(p, to.y.atan2(to.x), to.norm())
                    .is_none_or(|hit| hit >= to.norm() - 1e-3);
                if in_sight && frames.world.footprint_clearance_m(&pose) >= POSE_CLEARANCE_M {
                    break 'found (di, side, pose);
                }
            }
            anyhow::bail!("world {}: no door-passing start found", frames.world.name());
        };
        let d = &doors[door_index];
        let n = Vec2::new(d.heading_rad.cos(), d.heading_rad.sin()) * side;
        let along = |p: &Pose2| (p.position() - d.centre).dot(n);
        let mut pose = start;
        let mut behavior = DoorPass::new();
        let (mut crossed, mut outcome, mut t) = (false, "timeout", 0.0);
        while t < PASS_MAX_S {
            frames.render_at(&pose)?;
            detector.process(&frames.rgb, &mut detections)?;
            let (v, w) = behavior.step(&detections);
            let next = integrate_twist(&pose, v, w, PASS_DT_S);
            t += PASS_DT_S;
            if frames.world.footprint_intersects(&next) {
                outcome = "contact";
                break;
            }
            if along(&pose) < 0.0 && along(&next) >= 0.0 {
                let lateral = (next.position() - d.centre).dot(d.along());
                crossed = lateral.abs() <= d.width_m / 2.0;
            }
            pose = next;
            if crossed && along(&pose) >= PASSED_M {
                outcome = "passed";
                break;
            }
        }
        episodes.push(PassEpisode {
            world: frames.world.name().to_string(),
            door: door_index,
            start: (start.x_m, start.y_m, start.heading_rad.to_degrees()),
            outcome,
            time_s: t,
        });
        stage.inc(1);
    }
    stage.finish();
    let count = |o: &str| episodes.iter().filter(|e| e.outcome == o).count();
    Ok(PassReport {
        starts: job.pass_starts,
        passed: count("passed"),
        contacts: count("contact"),
        timeouts: count("timeout"),
        max_time_s: PASS_MAX_S,
        episodes,
    })
}

/// `eval-doors`: the detector on rendered frames of `worlds`, scored against their doors.
pub fn eval_doors(job: &DoorEvalJob, progress: &Progress) -> anyhow::Result<DoorEvalReport> {
    anyhow::ensure!(!job.worlds.is_empty(), "--world: give at least one world");
    anyhow::ensure!(
        job.poses_per_world > 0,
        "--poses: must be at least 1 a world"
    );
    let started = Instant::now();
    let rig =
        OmniRig::load(&job.rig).with_context(|| format!("calibration {}", job.rig.display()))?;
    let file = DetectorFile::load(&job.model)?;
    let rule = file.label_rule;
    let threshold = file.threshold;
    let mut detector = DoorDetector::new(file, &rig)?;
    if let Some((dir, _)) = &job.images {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut detections: Vec<Detection> = Vec::with_capacity(16);
    let mut worlds = Vec::new();
    let mut total = Score::default();
    let (mut err_sum, mut detect_s) = (0.0, 0.0);
    // (found, detectable) per RANGE_BIN_M of range from the rule's minimum.
    let bins = ((rule.max_range_m - rule.min_range_m) / RANGE_BIN_M)
        .ceil()
        .max(1.0) as usize;
    let mut by_range = vec![(0usize, 0usize); bins];
    let mut images_written = 0usize;
    let stage = progress.stage("detect", (job.worlds.len() * job.poses_per_world) as u64);
    for (wi, path) in job.worlds.iter().enumerate() {
        let mut frames = Frames::new(path, &rig, job.seed.wrapping_add(1000 * wi as u64))?;
        let mut s = Score::default();
        let mut detectable = 0;
        for _ in 0..job.poses_per_world {
            let pose = frames.next()?;
            let t = Instant::now();
            detector.process(&frames.rgb, &mut detections)?;
            detect_s += t.elapsed().as_secs_f64();
            let views = doors_in_view(&frames.world, &pose, &rule);
            detectable += views.iter().filter(|v| v.detectable).count();
            let one = score(&detections, &views);
            for (v, f) in views.iter().zip(match_views(&detections, &views)) {
                if !v.detectable {
                    continue;
                }
                let bin = (((v.range_m - rule.min_range_m) / RANGE_BIN_M) as usize)
                    .min(by_range.len() - 1);
                by_range[bin].1 += 1;
                if let Some((_, e)) = f {
                    by_range[bin].0 += 1;
                    err_sum += e;
                }
            }
            if let Some((dir, max)) = &job.images {
                if images_written < *max {
                    let name = format!("{}_{images_written:03}.png", frames.world.name());
                    write_panorama_png(&dir.join(name), &detector, &detections, &views)?;
                    images_written += 1;
                }
            }
            s.add(&one);
            stage.inc(1);
        }
        total.add(&s);
        worlds.push(WorldScore {
            world: path.display().to_string(),
            poses: job.poses_per_world,
            detectable_doors: detectable,
            precision: s.precision(),
            recall: s.recall(),
            score: s,
        });
    }
    stage.finish();
    let frames = (job.worlds.len() * job.poses_per_world) as f64;
    let detect_ms_per_frame = 1000.0 * detect_s / frames;
    let passing = if job.pass_starts > 0 {
        Some(pass_doors(job, &rig, &mut detector, progress)?)
    } else {
        None
    };
    let report = DoorEvalReport {
        model: job.model.display().to_string(),
        seed: job.seed,
        threshold,
        match_tolerance_deg: MATCH_TOLERANCE_RAD.to_degrees(),
        label_rule: rule,
        worlds,
        precision: total.precision(),
        recall: total.recall(),
        mean_abs_azimuth_error_deg: if total.true_positives == 0 {
            0.0
        } else {
            (err_sum / total.true_positives as f64).to_degrees()
        },
        total,
        recall_by_range: by_range
            .iter()
            .enumerate()
            .map(|(i, &(found, all))| {
                let from = rule.min_range_m + i as f64 * RANGE_BIN_M;
                (from, (from + RANGE_BIN_M).min(rule.max_range_m), found, all)
            })
            .collect(),
        detect_ms_per_frame,
        passing,
        seconds: started.elapsed().as_secs_f64(),
    };
    if let Some(out) = &job.out {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(out, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(report)
}

/// The grey panorama with, below it, a 48 px strip of the cumulative probability (white),
/// the threshold (grey), detectable doors' azimuths (green ticks), seen undetectable ones
/// (yellow) and detections (red).
fn write_panorama_png(
    path: &Path,
    detector: &DoorDetector,
    detections: &[Detection],
    views: &[DoorView],
) -> anyhow::Result<()> {
    let f = detector.features();
    let (w, h) = (f.panorama().width_px, f.panorama().height_px);
    let strip = 48;
    let mut rgb = vec![0u8; 3 * w * (h + strip)];
    for (i, g) in f.panorama_grey().iter().enumerate() {
        rgb[3 * i..3 * i + 3].fill(*g);
    }
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < w && y < h + strip {
            rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
        }
    };
    let cell = w / detector.cumulative().len();
    let level = |p: f64| h + strip - 1 - ((p.clamp(0.0, 1.0) * (strip - 1) as f64) as usize);
    for x in 0..w {
        put(x, level(detector.file().threshold), [110, 110, 110]);
        put(x, level(detector.cumulative()[x / cell]), [255, 255, 255]);
    }
    for v in views {
        let c = if v.detectable {
            [40, 220, 60]
        } else {
            [230, 210, 40]
        };
        let x = f.azimuth_column(v.azimuth_rad) as usize;
        for y in 0..12 {
            put(x, y, c);
            put(x + 1, y, c);
        }
    }
    for d in detections {
        let x = f.azimuth_column(d.azimuth_rad) as usize;
        for y in h - 12..h {
            put(x, y, [230, 40, 40]);
            put(x + 1, y, [230, 40, 40]);
        }
    }
    crate::codec::save_png(path, &rgb, w, h + strip, crate::codec::PngPixels::Rgb)?;
    Ok(())
}
