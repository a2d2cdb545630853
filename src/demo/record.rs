//! Recording demonstrations: lockstep episodes of a scripted teacher with the simulated
//! camera and the run-time perception, one CSV row per control tick.
//!
//! Columns: `demo` (episode id), `task`, `t_s`, the true pose (`x_m`, `y_m`,
//! `heading_rad`), the command sent after the safety layer (`v_m_s`, `w_rad_s`), the truth
//! variables (`truth_offset_m`, `truth_heading_rad` in corridors; `truth_rho_g_m`,
//! `truth_alpha_g_rad`, `truth_beta_g_rad` near a marker pair; empty where undefined),
//! then every catalog feature by name. Rows where the frame could not be perceived are
//! skipped. The file is flushed after every episode, so an interrupted recording keeps
//! every finished episode. A corridor demonstration ends early where the corridor ends or
//! bends out of the teacher's view (no corridor truth any more).
//!
//! Beside the CSV (`X.csv` → `X.mcap`) the same ticks go into an MCAP recording:
//! `/perception/features`, `/command` (the sent command and the safety verdict),
//! `/sim/truth` (the true pose) and a `/demo/episode` marker at each demonstration's start,
//! episodes 10 s apart on its clock, the calibration attached. `omnipilot demo-export`
//! turns it back into exactly this CSV (tested), and Foxglove opens it.
//!
//! A `scenario` column holds the world's scenario label at the pose (`[[scenarios]]`
//! regions or `--label`; empty outside every region). `--task scenario` drives the sonar
//! wander with a heading perturbation every [`SCENARIO_PERTURB_INTERVAL_S`] on average,
//! starting each episode in a region of the next label in turn, and also writes the
//! frames' floor masks downsampled to 20 × 20 into `X.masks.csv` (not in the MCAP file, so
//! `demo-export` does not reproduce them); `--masks` writes them for any task.
//!
//! Each episode renders with its own illumination (gain 0.85–1.15, colour temperature
//! ±0.3) and sensor noise σ = 2 grey levels, so the data covers some lighting variation.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::Config;
use crate::decide::wander::SonarWander;
use crate::decide::Policy;
use crate::demo::starts::sample_start;
use crate::demo::teacher::{
    AvoidTeacher, CorridorTeacher, EscapeTeacher, HomingTeacher, CORRIDOR_TEACHER_LOOKAHEAD_M,
};
use crate::geom::Pose2;
use crate::motion::Command;
use crate::omni::OmniRig;
use crate::perception::features::catalog;
use crate::perception::pca::MaskGrid;
use crate::progress::Progress;
use crate::runtime::lockstep::{CameraKit, Lockstep};
use crate::runtime::recorder::{calibration_attachments, Recorder};
use crate::scenario::Scenario;
use crate::sim::camera::SimCameraOptions;
use crate::sim::render::Illumination;
use crate::sim::truth::{corridor_truth, homing_truth, nearest_marker_pair};
use crate::sim::world::World;
use crate::task::Task;

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub task: Task,
    pub world: PathBuf,
    pub rig: PathBuf,
    pub episodes: usize,
    pub seed: u64,
    /// Per episode; `None`: the task's recording default (corridor 30 s, avoid 90 s,
    /// homing 40 s, wander 120 s).
    pub duration_s: Option<f64>,
    pub out_csv: PathBuf,
    /// Limits, safety and control rate come from this behavior set.
    pub config: Config,
    /// Label the whole world with this scenario (`--label`), replacing its regions.
    pub label: Option<Scenario>,
    /// Also write the floor masks (`X.masks.csv`) for a task other than scenario, e.g.
    /// behavior demonstrations for the learned arbitration's principal components.
    pub masks: bool,
}

/// Mean time between the wander's heading perturbations when recording scenarios (s).
pub const SCENARIO_PERTURB_INTERVAL_S: f64 = 4.0;
/// Side of the downsampled floor masks of a scenario recording (`X.masks.csv`): the thesis's
/// 20 × 20 SOM images (§5.1.2), also the PCA images of the scenario classifier.
pub const SCENARIO_MASK_SIDE: usize = 20;

/// What a recording produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordSummary {
    pub task: String,
    pub world: String,
    pub episodes: usize,
    pub rows: usize,
    pub unperceived_ticks: usize,
    /// Corridor demonstrations that ended early at the corridor's end or bend.
    pub corridor_ends: usize,
    pub collisions: u32,
    pub csv: String,
}

fn record_duration_s(task: Task) -> f64 {
    match task {
        Task::Corridor => 30.0,
        Task::Avoid => 90.0,
        Task::Homing => 40.0,
        Task::Wander => 120.0,
        Task::Course => 180.0,
        Task::Scenario => 40.0,
        Task::Escape => 90.0,
    }
}

/// A teacher for `task`, as a boxed policy.
pub fn teacher_for(
    task: Task,
    world: &Arc<World>,
    start: &Pose2,
    dt_s: f64,
    episode: usize,
    config: &Config,
) -> anyhow::Result<Box<dyn Policy + Send>> {
    Ok(match task {
        Task::Corridor => Box::new(CorridorTeacher::new(world.clone(), dt_s)),
        Task::Avoid => Box::new(AvoidTeacher::new(world.clone(), dt_s, episode % 2 == 0)),
        Task::Escape => Box::new(EscapeTeacher::new(world.clone(), dt_s)),
        Task::Homing => {
            let pair = nearest_marker_pair(world, start)
                .cloned()
                .with_context(|| format!("world {} has no homing markers", world.name()))?;
            Box::new(HomingTeacher::new(pair, dt_s))
        }
        Task::Wander | Task::Scenario => {
            let mut p = match &config.behavior {
                crate::decide::BehaviorConfig::SonarWander(p) => *p,
                _ => Default::default(),
            };
            if task == Task::Scenario {
                // Frequent turns so the frames are not dominated by aligned headings
                // (thesis §7.2): a new heading every 4 s on average.
                p.perturb_mean_interval_s = SCENARIO_PERTURB_INTERVAL_S;
            } else if p.perturb_mean_interval_s == 0.0 {
                p.perturb_mean_interval_s = 15.0;
            }
            let mut w = SonarWander::new(p, config.control.seed.wrapping_add(episode as u64));
            Box::new(move |s: &crate::robot::state::RobotState, t: f64| -> Command { w.step(s, t) })
        }
        Task::Course => {
            anyhow::bail!("there is no scripted teacher for the course (it is an evaluation task)")
        }
    })
}

/// Camera options of episode `episode` (see the module docs).
pub fn episode_camera(rng: &mut impl Rng) -> SimCameraOptions {
    SimCameraOptions {
        illumination: Illumination {
            gain: rng.random_range(0.85..1.15),
            colour_temperature: rng.random_range(-0.3..0.3),
            ..Illumination::default()
        },
        noise_sigma: Some(2.0),
        seed: rng.random(),
        ..SimCameraOptions::default()
    }
}

/// Records `opts.episodes` demonstrations into the CSV; `progress` sees one unit per
/// episode recorded.
pub fn record(opts: &RecordOptions, progress: &Progress) -> anyhow::Result<RecordSummary> {
    let mut world =
        World::load(&opts.world).with_context(|| format!("world {}", opts.world.display()))?;
    if let Some(l) = opts.label {
        world = world.with_label(l);
    }
    let world = Arc::new(world);
    let rig =
        OmniRig::load(&opts.rig).with_context(|| format!("calibration {}", opts.rig.display()))?;
    // The renderer's and the perception's tables, built once for every episode.
    let kit = CameraKit::new(&rig, &world, &SimCameraOptions::default().render)
        .with_context(|| format!("the camera of {}", opts.rig.display()))?;
    // Scenario recordings (and others with `masks`) also keep each frame's floor mask,
    // downsampled, for the PCA and SOM classifiers.
    let mask_grid = if opts.task == Task::Scenario || opts.masks {
        let lut = crate::omni::OmniLut::new(&rig, crate::omni::LutParams::default())?;
        Some(MaskGrid::new(&lut, SCENARIO_MASK_SIDE)?)
    } else {
        None
    };
    let dt_s = opts.config.control_period_s();
    let duration_s = opts
        .duration_s
        .unwrap_or_else(|| record_duration_s(opts.task));
    if let Some(dir) = opts.out_csv.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let file = std::fs::File::create(&opts.out_csv)
        .with_context(|| format!("creating {}", opts.out_csv.display()))?;
    let mut out = std::io::BufWriter::new(file);
    write_header(&mut out)?;
    let mcap_path = opts.out_csv.with_extension("mcap");
    let mut recording = Recorder::create(
        &mcap_path,
        &opts.config.source,
        &opts.config.text,
        &[
            ("task".to_string(), opts.task.to_string()),
            ("world".to_string(), opts.world.display().to_string()),
            ("seed".to_string(), opts.seed.to_string()),
        ]
        .into_iter()
        .collect(),
    )?;
    recording.add_camera(&calibration_attachments(&opts.rig)?)?;
    let summary = RecordSummary {
        task: opts.task.to_string(),
        world: world.name().to_string(),
        episodes: opts.episodes,
        rows: 0,
        unperceived_ticks: 0,
        corridor_ends: 0,
        collisions: 0,
        csv: opts.out_csv.display().to_string(),
    };
    // Every random draw in episode order first, as a serial recording makes them, so the
    // data does not depend on how many threads record.
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut plans = Vec::with_capacity(opts.episodes);
    // Scenario episodes take the world's labels in turn, so every class gets as many.
    let mut labels: Vec<Scenario> = world.scenarios().iter().map(|r| r.label).collect();
    labels.sort();
    labels.dedup();
    for episode in 0..opts.episodes {
        let start = if opts.task == Task::Scenario {
            let label = labels.get(episode % labels.len().max(1)).copied();
            crate::demo::starts::scenario_start(&world, label, &mut rng)
        } else {
            sample_start(opts.task, &world, &mut rng)
        }
        .map_err(anyhow::Error::msg)?;
        let sim_seed: u64 = rng.random();
        plans.push((episode, start, sim_seed, episode_camera(&mut rng)));
    }
    let ticks = (duration_s / dt_s).round() as usize;
    let masks = match &mask_grid {
        Some(g) => {
            let path = masks_path(&opts.out_csv);
            let f = std::fs::File::create(&path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(f);
            write!(w, "demo,t_s")?;
            for i in 0..g.dim() {
                write!(w, ",m{i:03}")?;
            }
            writeln!(w)?;
            Some(w)
        }
        None => None,
    };
    let sink = std::sync::Mutex::new(EpisodeSink {
        masks,
        csv: out,
        recording,
        summary,
        done: std::collections::BTreeMap::new(),
        next: 0,
        duration_s,
        world: world.clone(),
        task: opts.task,
    });
    let stage = progress.stage("episodes", opts.episodes as u64);
    plans.into_par_iter().try_for_each(
        |(episode, start, sim_seed, camera)| -> anyhow::Result<()> {
            let teacher = teacher_for(opts.task, &world, &start, dt_s, episode, &opts.config)?;
            let ls = Lockstep::new(&opts.config, world.clone(), start, teacher, sim_seed)
                .with_camera_kit(&kit, camera)?;
            let recorded = record_episode(ls, opts.task, &world, ticks, mask_grid.clone());
            let rows = recorded.ticks.len();
            sink.lock()
                .map_err(|_| anyhow::anyhow!("a recording thread panicked"))?
                .add(episode, recorded)?;
            stage.set_message(format_args!("episode {episode}: {rows} rows"));
            stage.inc(1);
            Ok(())
        },
    )?;
    stage.finish();
    let mut sink = sink
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a recording thread panicked"))?;
    sink.csv.flush()?;
    if let Some(m) = sink.masks.as_mut() {
        m.flush()?;
    }
    sink.recording.finish()?;
    Ok(sink.summary)
}

/// One tick of a demonstration: the pose before it moved, its features and command.
struct DemoTick {
    t_s: f64,
    pose: Pose2,
    sent: Command,
    verdict: crate::act::Verdict,
    features: crate::perception::features::FeatureVector,
    /// The floor mask downsampled (scenario recordings only; else empty).
    mask: Vec<f32>,
}

/// What one episode recorded.
struct EpisodeTicks {
    ticks: Vec<DemoTick>,
    unperceived: usize,
    corridor_end: bool,
    collisions: u32,
}

/// Runs one episode of up to `ticks` control periods.
fn record_episode<P: crate::decide::Policy>(
    mut ls: Lockstep<P>,
    task: Task,
    world: &World,
    ticks: usize,
    mut mask_grid: Option<MaskGrid>,
) -> EpisodeTicks {
    let mut image = vec![0.0; mask_grid.as_ref().map_or(0, |g| g.dim())];
    let mut out = EpisodeTicks {
        ticks: Vec::with_capacity(ticks),
        unperceived: 0,
        corridor_end: false,
        collisions: 0,
    };
    for _ in 0..ticks {
        // The features and the command of a tick belong to the pose before it moves.
        let (pose, t_s) = (ls.robot().pose(), ls.time_s());
        if task == Task::Corridor
            && corridor_truth(world, &pose, CORRIDOR_TEACHER_LOOKAHEAD_M).is_none()
        {
            // The corridor ends (or bends) here: so does the demonstration, as a teacher
            // stops recording there; what follows would pair the end wall's features
            // with a command that no longer follows anything.
            out.corridor_end = true;
            break;
        }
        let tick = ls.tick();
        match ls.percept().features {
            Some(features) => {
                let mut mask = Vec::new();
                if let (Some(g), Some(p)) = (mask_grid.as_mut(), ls.control_tick().pipeline()) {
                    g.downsample(&p.segmentation().floor_mask, &mut image);
                    mask = image.iter().map(|&v| v as f32).collect();
                }
                out.ticks.push(DemoTick {
                    t_s,
                    pose,
                    sent: tick.sent,
                    verdict: tick.verdict,
                    features,
                    mask,
                })
            }
            None => out.unperceived += 1,
        }
    }
    out.collisions = ls.robot().collisions();
    out
}

/// Writes finished episodes in episode order (CSV and MCAP), flushing after each, so an
/// interrupted recording keeps every episode before the first unfinished one.
struct EpisodeSink {
    masks: Option<std::io::BufWriter<std::fs::File>>,
    csv: std::io::BufWriter<std::fs::File>,
    recording: Recorder,
    summary: RecordSummary,
    done: std::collections::BTreeMap<usize, EpisodeTicks>,
    next: usize,
    duration_s: f64,
    world: Arc<World>,
    task: Task,
}

impl EpisodeSink {
    fn add(&mut self, episode: usize, ticks: EpisodeTicks) -> anyhow::Result<()> {
        self.done.insert(episode, ticks);
        while let Some(e) = self.done.remove(&self.next) {
            let episode = self.next;
            // Episodes follow each other on the recording's clock, 10 s apart.
            let offset_s = episode as f64 * (self.duration_s + 10.0);
            self.recording.record_demo_start(episode, offset_s)?;
            for d in &e.ticks {
                let t = offset_s + d.t_s;
                self.recording.record_features(&d.features, t)?;
                self.recording.record_command(d.sent, d.verdict, t)?;
                self.recording.record_truth(&d.pose, t)?;
                write_row(
                    &mut self.csv,
                    Some(&self.world),
                    episode,
                    self.task,
                    d.t_s,
                    &d.pose,
                    &d.sent,
                    &d.features.0,
                )?;
                if let Some(m) = self.masks.as_mut() {
                    write!(m, "{episode},{:.3}", d.t_s)?;
                    for v in &d.mask {
                        write!(m, ",{v:.3}")?;
                    }
                    writeln!(m)?;
                }
            }
            self.summary.rows += e.ticks.len();
            self.summary.unperceived_ticks += e.unperceived;
            self.summary.corridor_ends += usize::from(e.corridor_end);
            self.summary.collisions += e.collisions;
            self.csv.flush()?;
            if let Some(m) = self.masks.as_mut() {
                m.flush()?;
            }
            self.recording.maybe_flush(f64::INFINITY)?;
            self.next += 1;
        }
        Ok(())
    }
}

pub(crate) fn write_header(out: &mut impl Write) -> std::io::Result<()> {
    write!(
        out,
        "demo,task,t_s,x_m,y_m,heading_rad,v_m_s,w_rad_s,truth_offset_m,truth_heading_rad,truth_rho_g_m,truth_alpha_g_rad,truth_beta_g_rad,scenario"
    )?;
    for f in catalog() {
        write!(out, ",{}", f.name)?;
    }
    writeln!(out)
}

/// Writes one tick's row.
#[allow(clippy::too_many_arguments)]
pub(crate) fn write_row(
    out: &mut impl Write,
    world: Option<&World>,
    demo: usize,
    task: Task,
    t_s: f64,
    pose: &Pose2,
    sent: &Command,
    features: &[f64],
) -> std::io::Result<()> {
    let p = *pose;
    write!(
        out,
        "{demo},{task},{t_s:.3},{:.4},{:.4},{:.5},{:.4},{:.5}",
        p.x_m, p.y_m, p.heading_rad, sent.v_m_s, sent.w_rad_s
    )?;
    match world.and_then(|w| corridor_truth(w, &p, 4.0)) {
        Some(c) => write!(out, ",{:.4},{:.5}", c.offset_left_m, c.heading_rad)?,
        None => write!(out, ",,")?,
    }
    match world.and_then(|w| nearest_marker_pair(w, &p)) {
        Some(m) => {
            let h = homing_truth(m, &p);
            write!(
                out,
                ",{:.4},{:.5},{:.5}",
                h.rho_m, h.alpha_g_rad, h.beta_g_rad
            )?
        }
        None => write!(out, ",,,")?,
    }
    match world.and_then(|w| w.scenario_at(p.position())) {
        Some(s) => write!(out, ",{s}")?,
        None => write!(out, ",")?,
    }
    for v in features {
        write!(out, ",{v:.6}")?;
    }
    writeln!(out)
}

/// The side file of a scenario recording's downsampled floor masks: `X.csv` → `X.masks.csv`
/// (columns `demo`, `t_s`, then `m000`… row-major, one row per row of `X.csv`).
pub fn masks_path(csv: &Path) -> PathBuf {
    csv.with_extension("masks.csv")
}

/// The default calibration of the simulated rig, relative to the crate root.
pub fn default_rig_path(root: &Path) -> PathBuf {
    root.join("calib/sim_omni_640x480/rig.toml")
}
