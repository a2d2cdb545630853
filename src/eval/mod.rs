//! `omnipilot eval`: lockstep episodes of a behavior set from random starts, scored against
//! the simulator's ground truth: success rate, contacts, stuck episodes and the final pose
//! errors per task.
//!
//! Every episode runs in `runtime::lockstep`: the omni camera rendered at the true pose each
//! control period and the same control tick as on the robot (perception pipeline,
//! controller, safety layer; optionally without the safety layer, to measure a behavior on
//! its own). Episodes run in parallel on the
//! available cores, each deterministic by its own seed derived from `--seed`, so the
//! summary does not depend on the thread count.
//!
//! Success per task:
//! - corridor: |offset| < 0.10 m and |heading| < 5° (truth, relative to the corridor axis)
//!   reached before the end and before any contact; the episode ends there.
//! - avoid / wander: no contact, and never stuck (< 0.05 m progress) for more than 20 s.
//! - homing and course: at the end, within 0.15 m and 5° of the goal pose of the nearest
//!   marker pair (course: the world's goal pose), no contact.
//!
//! - scenario: the sonar wander (with the recording's heading perturbations) drives while
//!   the config's scenario classifier labels every perceived frame; each labelled frame is
//!   scored against the world's label at the true pose (`[[scenarios]]` or `--label`):
//!   `scenario_error_rate` (the label after hysteresis, what behaviors are chosen by),
//!   `scenario_frame_error_rate` (each frame's most probable class), the confusion matrix
//!   and the frames per class. Frames outside every labelled region are not scored.
//!
//! avoid / wander episodes also report their coverage of the free floor and their loop count
//! ([`coverage`]).
//!
//! Starts come from `demo::starts` (the same samplers as the demonstrations, on other
//! worlds). Outputs: `OUT/summary.json` (see [`EvalSummary`]) and `OUT/trajectories.svg`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::config::Config;
use crate::demo::record::episode_camera;
use crate::demo::starts::sample_start;
use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::learn::classify::Confusion;
use crate::learn::context::Context as TraceContext;
use crate::omni::OmniRig;
use crate::progress::Progress;
use crate::runtime::lockstep::{CameraKit, Lockstep};
use crate::scenario::Scenario;
use crate::sim::camera::SimCameraOptions;
use crate::sim::truth::{corridor_truth, homing_truth, marker_goal, nearest_marker_pair};
use crate::sim::world::World;
use crate::task::Task;

pub mod coverage;

use coverage::CoverageTracker;

/// Corridor success thresholds.
pub const CORRIDOR_OFFSET_M: f64 = 0.10;
pub const CORRIDOR_HEADING_DEG: f64 = 5.0;
/// Homing / course success thresholds.
pub const GOAL_POSITION_M: f64 = 0.15;
pub const GOAL_HEADING_DEG: f64 = 5.0;
/// Stuck: less than this progress …
pub const STUCK_PROGRESS_M: f64 = 0.05;
/// … for longer than this.
pub const STUCK_TIME_S: f64 = 20.0;

#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub config: Config,
    pub world: PathBuf,
    pub rig: PathBuf,
    pub task: Task,
    pub episodes: usize,
    pub seed: u64,
    pub duration_s: Option<f64>,
    pub safety: bool,
    pub out: PathBuf,
    /// Worker threads (≥ 1).
    pub threads: usize,
    /// Also write every episode's ticks as `OUT/trace_EEE.csv`, in the demonstration
    /// format of `omnipilot record` (pose, command, truth, every feature).
    pub trace: bool,
    /// Label the whole world with this scenario (`--label`), replacing its regions.
    pub label: Option<crate::scenario::Scenario>,
}

/// One episode's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeResult {
    pub episode: usize,
    pub start: [f64; 3],
    pub end: [f64; 3],
    pub success: bool,
    pub collisions: u32,
    pub stuck: bool,
    pub longest_stall_s: f64,
    pub duration_s: f64,
    pub distance_m: f64,
    /// Corridor: at the end.
    pub final_offset_m: Option<f64>,
    pub final_heading_deg: Option<f64>,
    /// Homing / course: at the end.
    pub final_pos_err_m: Option<f64>,
    pub final_goal_heading_err_deg: Option<f64>,
    pub final_alpha_g_deg: Option<f64>,
    pub final_beta_g_deg: Option<f64>,
    /// avoid / wander: fraction of the free floor passed within 0.5 m ([`coverage`]).
    pub coverage: Option<f64>,
    /// avoid / wander: returns to a place and heading within 60 s ([`coverage`]).
    pub loops: Option<u32>,
    /// Scenario task: the classifier's labels against the world's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<ScenarioScore>,
    /// A set driving by context matching: the ticks each context drove (by name; absent
    /// for other sets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub context_ticks: Option<BTreeMap<String, u64>>,
    #[serde(skip)]
    pub path: Vec<Vec2>,
}

/// Ticks by matched context, by name; `None` when no tick matched one.
fn context_ticks(counts: &[u64; TraceContext::COUNT]) -> Option<BTreeMap<String, u64>> {
    (counts.iter().sum::<u64>() > 0).then(|| {
        TraceContext::ALL
            .iter()
            .map(|c| (c.name().to_string(), counts[*c as usize]))
            .collect()
    })
}

/// The scenario classifier's frames scored against the world's labels.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ScenarioScore {
    /// The label after hysteresis.
    pub confusion: Confusion,
    /// Each frame's most probable class.
    pub frame_confusion: Confusion,
}

impl ScenarioScore {
    fn new() -> Self {
        Self {
            confusion: Confusion::new(),
            frame_confusion: Confusion::new(),
        }
    }
}

/// Mean and max of |x| over the episodes that have it.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct MeanMax {
    pub mean: f64,
    pub max: f64,
}

fn mean_max(values: impl Iterator<Item = f64>) -> Option<MeanMax> {
    let v: Vec<f64> = values.map(f64::abs).collect();
    (!v.is_empty()).then(|| MeanMax {
        mean: v.iter().sum::<f64>() / v.len() as f64,
        max: v.iter().cloned().fold(0.0, f64::max),
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalSummary {
    pub task: String,
    pub world: String,
    pub config: String,
    pub safety: bool,
    pub episodes: usize,
    pub success_rate: f64,
    pub collisions: u32,
    pub stuck_episodes: usize,
    /// The longest time any episode made < 0.05 m of progress (s).
    pub longest_stall_s: f64,
    /// avoid / wander: mean and smallest coverage of the free floor over the episodes.
    pub coverage_mean: Option<f64>,
    pub coverage_min: Option<f64>,
    /// avoid / wander: loops over all episodes.
    pub loops: Option<u32>,
    pub simulated_s: f64,
    /// CPU time of the evaluation, all threads (s; absent where the OS does not say).
    pub cpu_s: Option<f64>,
    /// Simulated seconds per CPU second: how many times faster than real time one core
    /// simulates, camera rendering and perception included.
    pub simulated_s_per_cpu_s: Option<f64>,
    pub final_offset_m: Option<MeanMax>,
    pub final_heading_deg: Option<MeanMax>,
    pub final_pos_err_m: Option<MeanMax>,
    pub final_goal_heading_err_deg: Option<MeanMax>,
    pub final_alpha_g_deg: Option<MeanMax>,
    pub final_beta_g_deg: Option<MeanMax>,
    /// Scenario task: misclassified fraction of the scored frames (label after hysteresis).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_error_rate: Option<f64>,
    /// Scenario task: the same for each frame's most probable class.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_frame_error_rate: Option<f64>,
    /// Scenario task: `counts[true][predicted]` over every episode, classes in
    /// `scenario_classes` order.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_confusion: Option<Confusion>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_classes: Option<Vec<String>>,
    /// Scenario task: scored frames per true class.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_frames_per_class: Option<std::collections::BTreeMap<String, usize>>,
    /// A set driving by context matching: the ticks each context drove, over every episode.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub context_ticks: Option<BTreeMap<String, u64>>,
    pub results: Vec<EpisodeResult>,
}

/// Runs the evaluation and writes the outputs; `progress` sees one unit per episode run.
pub fn eval(opts: &EvalOptions, progress: &Progress) -> anyhow::Result<EvalSummary> {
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
    // Fail on a bad model before spawning anything.
    let controller = opts.config.controller()?;
    let scenario_stage = crate::runtime::tick::scenario_stage(&opts.config)
        .context("loading the scenario classifier")?;
    crate::runtime::tick::perception_pca(scenario_stage.as_ref(), controller.pca())
        .map_err(|e| anyhow::anyhow!("{}: {e}", opts.config.source))?;
    if opts.task == Task::Scenario {
        anyhow::ensure!(
            scenario_stage.is_some(),
            "--task scenario needs a behavior set with a [scenario] classifier ({} has none)",
            opts.config.source
        );
        anyhow::ensure!(
            !world.scenarios().is_empty(),
            "--task scenario needs a labelled world: [[scenarios]] regions or --label"
        );
    }
    let duration_s = opts
        .duration_s
        .unwrap_or_else(|| opts.task.default_duration_s());
    anyhow::ensure!(duration_s > 0.0, "--duration must be positive");
    // Starts and seeds first, in order, so results do not depend on the threads.
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut plans = Vec::new();
    for _ in 0..opts.episodes {
        let start = sample_start(opts.task, &world, &mut rng).map_err(anyhow::Error::msg)?;
        plans.push((start, rng.random::<u64>()));
    }
    let stage = progress.stage("episodes", plans.len() as u64);
    let cpu_start_s = crate::clock::process_cpu_s();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.max(1))
        .build()
        .context("starting the evaluation threads")?;
    // Collected in episode order; each episode depends only on its own seed.
    let results: Vec<anyhow::Result<EpisodeResult>> = pool.install(|| {
        plans
            .par_iter()
            .enumerate()
            .map(|(i, &(start, seed))| {
                let r = run_episode(
                    opts,
                    &world,
                    &kit,
                    &scenario_stage,
                    i,
                    start,
                    seed,
                    duration_s,
                );
                if let Ok(e) = &r {
                    let verdict = if e.success { "success" } else { "failure" };
                    stage.set_message(format_args!("episode {i}: {verdict}"));
                }
                stage.inc(1);
                r
            })
            .collect()
    });
    let results: Vec<EpisodeResult> = results.into_iter().collect::<anyhow::Result<_>>()?;
    let n = results.len().max(1) as f64;
    let simulated_s: f64 = results.iter().map(|r| r.duration_s).sum();
    let cpu_s = cpu_start_s
        .zip(crate::clock::process_cpu_s())
        .map(|(a, b)| b - a);
    let (mut confusion, mut frame_confusion) = (Confusion::new(), Confusion::new());
    for s in results.iter().filter_map(|r| r.scenario.as_ref()) {
        for t in 0..Scenario::COUNT {
            for p in 0..Scenario::COUNT {
                confusion.counts[t][p] += s.confusion.counts[t][p];
                frame_confusion.counts[t][p] += s.frame_confusion.counts[t][p];
            }
        }
    }
    let scored = opts.task == Task::Scenario;
    let summary = EvalSummary {
        scenario_error_rate: scored.then(|| confusion.error_rate()),
        scenario_frame_error_rate: scored.then(|| frame_confusion.error_rate()),
        scenario_classes: scored
            .then(|| Scenario::ALL.iter().map(|s| s.name().to_string()).collect()),
        scenario_frames_per_class: scored.then(|| {
            Scenario::ALL
                .iter()
                .map(|s| {
                    (
                        s.name().to_string(),
                        confusion.counts[*s as usize].iter().sum(),
                    )
                })
                .collect()
        }),
        scenario_confusion: scored.then_some(confusion),
        task: opts.task.to_string(),
        world: world.name().to_string(),
        config: opts.config.source.clone(),
        safety: opts.safety,
        episodes: results.len(),
        success_rate: results.iter().filter(|r| r.success).count() as f64 / n,
        collisions: results.iter().map(|r| r.collisions).sum(),
        stuck_episodes: results.iter().filter(|r| r.stuck).count(),
        longest_stall_s: results
            .iter()
            .map(|r| r.longest_stall_s)
            .fold(0.0, f64::max),
        coverage_mean: results
            .iter()
            .map(|r| r.coverage)
            .sum::<Option<f64>>()
            .map(|c| c / n),
        coverage_min: results
            .iter()
            .map(|r| r.coverage)
            .collect::<Option<Vec<f64>>>()
            .and_then(|c| c.into_iter().reduce(f64::min)),
        loops: results.iter().map(|r| r.loops).sum(),
        simulated_s,
        cpu_s,
        simulated_s_per_cpu_s: cpu_s.filter(|&c| c > 0.0).map(|c| simulated_s / c),
        final_offset_m: mean_max(results.iter().filter_map(|r| r.final_offset_m)),
        final_heading_deg: mean_max(results.iter().filter_map(|r| r.final_heading_deg)),
        final_pos_err_m: mean_max(results.iter().filter_map(|r| r.final_pos_err_m)),
        final_goal_heading_err_deg: mean_max(
            results.iter().filter_map(|r| r.final_goal_heading_err_deg),
        ),
        final_alpha_g_deg: mean_max(results.iter().filter_map(|r| r.final_alpha_g_deg)),
        final_beta_g_deg: mean_max(results.iter().filter_map(|r| r.final_beta_g_deg)),
        context_ticks: {
            let mut counts = [0u64; TraceContext::COUNT];
            for r in &results {
                for (name, n) in r.context_ticks.iter().flatten() {
                    if let Some(c) = TraceContext::ALL.iter().find(|c| c.name() == name) {
                        counts[*c as usize] += n;
                    }
                }
            }
            context_ticks(&counts)
        },
        results,
    };
    write_outputs(&summary, &world, &opts.out)?;
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn run_episode(
    opts: &EvalOptions,
    world: &Arc<World>,
    kit: &CameraKit,
    scenario_stage: &Option<crate::decide::scenario::ScenarioStage>,
    episode: usize,
    start: Pose2,
    seed: u64,
    duration_s: f64,
) -> anyhow::Result<EpisodeResult> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dt_s = opts.config.control_period_s();
    // The scenario task drives the recording's wander; every other the behavior set.
    let policy: Box<dyn crate::decide::Policy + Send> = if opts.task == Task::Scenario {
        crate::demo::record::teacher_for(
            Task::Scenario,
            world,
            &start,
            dt_s,
            episode,
            &opts.config,
        )?
    } else {
        Box::new(opts.config.controller()?)
    };
    let ls = Lockstep::new(&opts.config, world.clone(), start, policy, rng.random());
    let mut ls = if opts.safety { ls } else { ls.without_safety() }
        .with_camera_kit(kit, episode_camera(&mut rng))?
        .with_scenario(scenario_stage.clone());
    let mut score = (opts.task == Task::Scenario).then(ScenarioScore::new);
    let goal = match opts.task {
        Task::Homing => nearest_marker_pair(world, &start).map(marker_goal),
        Task::Course => world.goals().first().map(|g| g.pose),
        _ => None,
    };
    let pair = (opts.task == Task::Homing)
        .then(|| nearest_marker_pair(world, &start))
        .flatten();
    let ticks = (duration_s / dt_s).round() as usize;
    let mut trace = if opts.trace {
        std::fs::create_dir_all(&opts.out)
            .with_context(|| format!("creating {}", opts.out.display()))?;
        let file = opts.out.join(format!("trace_{episode:03}.csv"));
        let f =
            std::fs::File::create(&file).with_context(|| format!("creating {}", file.display()))?;
        let mut w = std::io::BufWriter::new(f);
        crate::demo::record::write_header(&mut w)?;
        Some(w)
    } else {
        None
    };
    let mut path = vec![start.position()];
    let mut coverage = matches!(opts.task, Task::Avoid | Task::Wander | Task::Escape)
        .then(|| CoverageTracker::new(world, &start));
    if let Some(c) = coverage.as_mut() {
        c.add(&start, 0.0);
    }
    let mut distance_m = 0.0;
    let (mut anchor, mut anchor_t) = (start.position(), 0.0);
    let mut longest_stall_s: f64 = 0.0;
    let mut success = false;
    let mut t_end = 0.0;
    let mut contexts = [0u64; TraceContext::COUNT];
    for k in 0..ticks {
        let before = ls.robot().pose();
        let t_before_s = ls.time_s();
        let tick = ls.tick();
        if let Some(c) = ls.policy().matched_context() {
            contexts[c as usize] += 1;
        }
        if let (Some(s), Some(e)) = (score.as_mut(), ls.percept().scenario) {
            // Scored only on the frame perceived this tick, at the pose it was taken from.
            if ls.percept().frame_stamp_s == Some(t_before_s) {
                if let Some(truth) = world.scenario_at(before.position()) {
                    s.confusion.add(truth as usize, e.label as usize);
                    s.frame_confusion
                        .add(truth as usize, e.frame_label as usize);
                }
            }
        }
        if let (Some(w), Some(f)) = (trace.as_mut(), ls.percept().features) {
            crate::demo::record::write_row(
                w,
                Some(world),
                episode,
                opts.task,
                t_before_s,
                &before,
                &tick.sent,
                &f.0,
            )?;
        }
        t_end = tick.t_s;
        let p = tick.pose.position();
        distance_m += (p - before.position()).norm();
        if let Some(c) = coverage.as_mut() {
            c.add(&tick.pose, tick.t_s);
        }
        if k % 5 == 4 {
            path.push(p);
        }
        // A robot resting at its goal has arrived, it is not stuck.
        let at_goal = goal.is_some_and(|g| (p - g.position()).norm() <= GOAL_POSITION_M);
        if at_goal || (p - anchor).norm() > STUCK_PROGRESS_M {
            anchor = p;
            anchor_t = tick.t_s;
        }
        longest_stall_s = longest_stall_s.max(tick.t_s - anchor_t);
        if opts.task == Task::Corridor && ls.robot().collisions() == 0 {
            if let Some(c) = corridor_truth(world, &tick.pose, 4.0) {
                if c.offset_left_m.abs() < CORRIDOR_OFFSET_M
                    && c.heading_rad.to_degrees().abs() < CORRIDOR_HEADING_DEG
                {
                    success = true;
                    break;
                }
            }
        }
    }
    path.push(ls.robot().pose().position());
    let end = ls.robot().pose();
    let collisions = ls.robot().collisions();
    let stuck = longest_stall_s > STUCK_TIME_S;
    let mut r = EpisodeResult {
        episode,
        start: [start.x_m, start.y_m, start.heading_rad.to_degrees()],
        end: [end.x_m, end.y_m, end.heading_rad.to_degrees()],
        success,
        collisions,
        stuck,
        longest_stall_s,
        duration_s: t_end,
        distance_m,
        final_offset_m: None,
        final_heading_deg: None,
        final_pos_err_m: None,
        final_goal_heading_err_deg: None,
        final_alpha_g_deg: None,
        final_beta_g_deg: None,
        coverage: coverage.as_ref().map(CoverageTracker::coverage),
        loops: coverage.as_ref().map(CoverageTracker::loops),
        scenario: score,
        context_ticks: context_ticks(&contexts),
        path,
    };
    match opts.task {
        Task::Corridor => {
            if let Some(c) = corridor_truth(world, &end, 4.0) {
                r.final_offset_m = Some(c.offset_left_m);
                r.final_heading_deg = Some(c.heading_rad.to_degrees());
            }
            r.success = success && collisions == 0;
        }
        Task::Avoid | Task::Wander | Task::Scenario | Task::Escape => {
            r.success = collisions == 0 && !stuck
        }
        Task::Homing | Task::Course => {
            if let Some(g) = goal {
                let err = (end.position() - g.position()).norm();
                let head = wrap_angle(end.heading_rad - g.heading_rad).to_degrees();
                r.final_pos_err_m = Some(err);
                r.final_goal_heading_err_deg = Some(head);
                r.success =
                    collisions == 0 && err <= GOAL_POSITION_M && head.abs() <= GOAL_HEADING_DEG;
            }
            if let Some(p) = &pair {
                let h = homing_truth(p, &end);
                r.final_alpha_g_deg = Some(h.alpha_g_rad.to_degrees());
                r.final_beta_g_deg = Some(h.beta_g_rad.to_degrees());
            }
        }
    }
    Ok(r)
}

fn write_outputs(summary: &EvalSummary, world: &World, out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let title = format!(
        "{} in {} — {} episodes, success {:.0} %, {} collisions, {} stuck{}",
        summary.task,
        summary.world,
        summary.episodes,
        100.0 * summary.success_rate,
        summary.collisions,
        summary.stuck_episodes,
        if summary.safety {
            ""
        } else {
            " (no safety layer)"
        }
    );
    let mut plot = world.plot(title);
    for r in &summary.results {
        plot.paths.push(r.path.clone());
        plot.marks.push(Vec2::new(r.start[0], r.start[1]));
        if !r.success {
            plot.events
                .push((Vec2::new(r.end[0], r.end[1]), format!("#{}", r.episode)));
        }
    }
    let svg = out.join("trajectories.svg");
    plot.write_svg(&svg)
        .with_context(|| format!("writing {}", svg.display()))?;
    let json = out.join("summary.json");
    std::fs::write(&json, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(())
}

/// The one-line report `omnipilot eval` prints: success, contacts, stuck episodes and the
/// final errors that the task defines (mean and max of their magnitudes).
impl std::fmt::Display for EvalSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} in {}: {} episodes, success {:.1} %, {} collisions, {} stuck",
            self.task,
            self.world,
            self.episodes,
            100.0 * self.success_rate,
            self.collisions,
            self.stuck_episodes
        )?;
        for (name, m) in [
            ("final_offset_m", self.final_offset_m),
            ("final_heading_deg", self.final_heading_deg),
            ("final_pos_err_m", self.final_pos_err_m),
            (
                "final_goal_heading_err_deg",
                self.final_goal_heading_err_deg,
            ),
            ("final_alpha_g_deg", self.final_alpha_g_deg),
            ("final_beta_g_deg", self.final_beta_g_deg),
        ] {
            if let Some(m) = m {
                write!(f, ", {name} mean {:.3} max {:.3}", m.mean, m.max)?;
            }
        }
        if let (Some(mean), Some(min), Some(loops)) =
            (self.coverage_mean, self.coverage_min, self.loops)
        {
            write!(
                f,
                ", longest stall {:.0} s, coverage mean {:.0} % (least {:.0} %), {loops} loops",
                self.longest_stall_s,
                100.0 * mean,
                100.0 * min
            )?;
        }
        if let (Some(e), Some(fe)) = (self.scenario_error_rate, self.scenario_frame_error_rate) {
            write!(f, ", scenario_error_rate {e:.4} (frames {fe:.4})")?;
            if let Some(c) = &self.scenario_confusion {
                write!(f, ", confusion {:?}", c.counts)?;
            }
        }
        if let (Some(speed), Some(cpu_s)) = (self.simulated_s_per_cpu_s, self.cpu_s) {
            write!(
                f,
                "; {:.0} s simulated in {cpu_s:.1} s of CPU ({speed:.1}× real time a core)",
                self.simulated_s
            )?;
        }
        Ok(())
    }
}
