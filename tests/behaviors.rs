//! Learning from demonstration end to end: the scripted teachers do their tasks on the
//! ground truth, the shipped behavior models are stable and converge, small evaluations of
//! the shipped learned behaviors from camera features alone, and the behavior-set config.
//! (`make eval` runs the full evaluations; these are the CI-sized versions.)

use std::path::{Path, PathBuf};
use std::sync::Arc;

use omnipilot::config::Config;
use omnipilot::decide::BehaviorConfig;
use omnipilot::decide::Policy;
use omnipilot::demo::starts::sample_start;
use omnipilot::demo::teacher::{AvoidTeacher, CorridorTeacher, EscapeTeacher, HomingTeacher};
use omnipilot::eval::{eval, EvalOptions};
use omnipilot::learn::model::ModelFile;
use omnipilot::model_file::VersionedModel;
use omnipilot::runtime::lockstep::Lockstep;
use omnipilot::sim::truth::{corridor_truth, homing_truth};
use omnipilot::task::Task;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::fixtures::world;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run<P: Policy>(
    w: &Arc<omnipilot::sim::world::World>,
    start: omnipilot::geom::Pose2,
    p: P,
    secs: f64,
) -> Lockstep<P> {
    let mut ls = Lockstep::new(&Config::default_config(), w.clone(), start, p, 7).without_safety();
    ls.run_for(secs, |_| {});
    ls
}

/// The corridor teacher (ground truth, no safety layer) ends within 0.10 m and 5° of the
/// centre line from 12 random starts in the evaluation corridors, without contact.
#[test]
fn corridor_teacher_centres_from_misaligned_starts() {
    let w = Arc::new(world("corridor_eval.toml"));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for i in 0..12 {
        let start = sample_start(Task::Corridor, &w, &mut rng).unwrap();
        // The evaluator's criterion: reached within 25 s, no contact before.
        let mut ls = Lockstep::new(
            &Config::default_config(),
            w.clone(),
            start,
            CorridorTeacher::new(w.clone(), 0.1),
            7,
        )
        .without_safety();
        let mut reached = None;
        for _ in 0..250 {
            let t = ls.tick();
            let c = corridor_truth(&w, &t.pose, 4.0);
            if c.is_some_and(|c| {
                c.offset_left_m.abs() < 0.10 && c.heading_rad.to_degrees().abs() < 5.0
            }) {
                reached = Some(t.t_s);
                break;
            }
        }
        assert_eq!(ls.robot().collisions(), 0, "start {i} {start:?}");
        assert!(
            reached.is_some(),
            "start {i} {start:?}: not centred in 25 s, at {:?}",
            ls.robot().pose()
        );
    }
}

/// The homing teacher reaches the goal within 0.15 m and 5° from 12 starts 2–4 m away.
#[test]
fn homing_teacher_reaches_the_goal_pose() {
    let w = Arc::new(world("homing_eval.toml"));
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for i in 0..12 {
        let start = sample_start(Task::Homing, &w, &mut rng).unwrap();
        let pair = omnipilot::sim::truth::nearest_marker_pair(&w, &start)
            .unwrap()
            .clone();
        let ls = run(&w, start, HomingTeacher::new(pair.clone(), 0.1), 60.0);
        let h = homing_truth(&pair, &ls.robot().pose());
        let heading_err =
            omnipilot::geom::wrap_angle(ls.robot().pose().heading_rad - h.goal.heading_rad);
        assert_eq!(ls.robot().collisions(), 0, "start {i}");
        assert!(
            h.rho_m < 0.15 && heading_err.to_degrees().abs() < 5.0,
            "start {i} {start:?}: rho {:.3} m, heading error {:.1} deg",
            h.rho_m,
            heading_err.to_degrees()
        );
    }
}

/// The avoidance teacher drives 3 simulated minutes through the evaluation clutter without
/// contact and keeps moving.
#[test]
fn avoid_teacher_wanders_clutter_without_contact() {
    let w = Arc::new(world("cluttered_eval.toml"));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for i in 0..2 {
        let start = sample_start(Task::Avoid, &w, &mut rng).unwrap();
        let mut ls = Lockstep::new(
            &Config::default_config(),
            w.clone(),
            start,
            AvoidTeacher::new(w.clone(), 0.1, i == 0),
            9,
        )
        .without_safety();
        let mut distance = 0.0;
        let mut last = start.position();
        ls.run_for(180.0, |t| {
            distance += (t.pose.position() - last).norm();
            last = t.pose.position();
        });
        assert_eq!(ls.robot().collisions(), 0, "episode {i}");
        assert!(
            distance > 15.0,
            "episode {i}: only {distance:.1} m in 180 s"
        );
    }
}

/// Every shipped behavior model loads (the loader refuses unstable A_k), and RK4 rollouts
/// from a grid of starts over the demonstrated range reach 5 % of their start distance
/// from the attractor within 3000 s.
#[test]
fn shipped_behavior_models_are_stable_and_converge() {
    for name in [
        "corridor_ds.json",
        "corridor_ds_rl.json",
        "avoid_ds.json",
        "homing_ds.json",
    ] {
        let file = ModelFile::load(&root().join("models").join(name)).unwrap();
        let seds = file.to_seds().unwrap();
        for k in 0..seds.n_components() {
            let a = seds.a_matrix(k);
            // A + Aᵀ negative definite ⇔ Cholesky of −(A + Aᵀ) exists (3 × 3 by hand).
            let s = |i: usize, j: usize| -(a[i * 3 + j] + a[j * 3 + i]);
            let l00 = s(0, 0).sqrt();
            let l10 = s(1, 0) / l00;
            let l11 = (s(1, 1) - l10 * l10).sqrt();
            let l20 = s(2, 0) / l00;
            let l21 = (s(2, 1) - l20 * l10) / l11;
            let l22sq = s(2, 2) - l20 * l20 - l21 * l21;
            assert!(
                l00 > 0.0 && l11 > 0.0 && l22sq > 0.0,
                "{name}: component {k} not negative definite"
            );
        }
        for u in [-0.5f64, 0.0, 0.5] {
            for f1 in [-0.5, 0.0, 0.5] {
                for f2 in [-0.5, 0.0, 0.5] {
                    // Contraction near the attractor is slow (the corridor model from
                    // (-0.5, -0.5, 0.5) is at 0.35 after 100 s and 0.067 after 1000 s), so
                    // the bound is 5 % of the start distance after 3000 s.
                    let start = (u * u + f1 * f1 + f2 * f2).sqrt();
                    let path = seds.rollout(&[u, f1, f2], 0.05, 60_000).unwrap();
                    let end = &path[path.len() - 3..];
                    let norm = end.iter().map(|v| v * v).sum::<f64>().sqrt();
                    assert!(
                        norm <= 0.05 * start.max(0.1),
                        "{name}: from ({u}, {f1}, {f2}) ends at {end:?}"
                    );
                }
            }
        }
    }
}

fn eval_shipped(
    config: &str,
    world: &str,
    task: Task,
    episodes: usize,
    duration: Option<f64>,
    safety: bool,
    out: &Path,
) -> omnipilot::eval::EvalSummary {
    let config = Config::load(&root().join("models").join(config)).unwrap();
    eval_config(config, world, task, episodes, 21, duration, safety, out)
}

/// `eval_shipped` of a config in hand, from starts drawn with `seed`.
#[allow(clippy::too_many_arguments)]
fn eval_config(
    config: Config,
    world: &str,
    task: Task,
    episodes: usize,
    seed: u64,
    duration: Option<f64>,
    safety: bool,
    out: &Path,
) -> omnipilot::eval::EvalSummary {
    eval(
        &EvalOptions {
            config,
            world: root().join("worlds").join(world),
            rig: root().join("calib/sim_omni_640x480/rig.toml"),
            task,
            episodes,
            seed,
            duration_s: duration,
            safety,
            out: out.to_path_buf(),
            threads: 2,
            trace: false,
            label: None,
        },
        &omnipilot::progress::Progress::quiet(),
    )
    .unwrap()
}

/// `config` from 6 random starts in the evaluation corridors (`make eval` runs 100),
/// without the safety layer: no contact and at least 5 centred; the summary and its
/// `summary.json`.
fn centres_in_the_eval_corridors(
    config: &str,
    dir: &Path,
) -> (omnipilot::eval::EvalSummary, serde_json::Value) {
    let s = eval_shipped(
        config,
        "corridor_eval.toml",
        Task::Corridor,
        6,
        None,
        false,
        dir,
    );
    assert_eq!(s.collisions, 0, "{config}: {:#?}", s.results);
    assert!(s.success_rate >= 5.0 / 6.0, "{config}: {:#?}", s.results);
    let json =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    (s, json)
}

/// The context-matching set (`models/scenario-context.toml`) centres the robot in the
/// evaluation corridors, and its summary counts the ticks each matched context drove: most
/// ticks, none beyond them.
#[test]
fn the_context_matching_set_centres_and_counts_its_contexts() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let (s, json) = centres_in_the_eval_corridors("scenario-context.toml", dir.path());
    let ticks: f64 = s.results.iter().map(|r| r.duration_s / 0.1).sum();
    let counts = s
        .context_ticks
        .as_ref()
        .expect("context ticks in the summary");
    let matched: u64 = counts.values().sum();
    assert!(
        matched as f64 <= ticks + 6.0 && matched as f64 >= 0.5 * ticks,
        "{counts:?} over {ticks} ticks"
    );
    assert_eq!(json["context_ticks"]["S"], counts["S"]);
}

/// The corridor dynamical system improved by reinforcement learning
/// (`models/corridor_ds_rl.json`, `make models`) centres the robot in the evaluation
/// corridors, though its value iteration only drove the straight reference corridor.
#[test]
fn the_rl_improved_corridor_model_centres_in_the_eval_corridors() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    centres_in_the_eval_corridors("corridor_ds_rl.toml", dir.path());
}

/// The shipped corridor behavior, on camera features only, centres the robot in the
/// evaluation corridors.
#[test]
fn learned_corridor_following_reaches_the_centre_line() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let (s, json) = centres_in_the_eval_corridors("corridor.toml", dir.path());
    assert!(s.context_ticks.is_none(), "a network matches no context");
    assert!(dir.path().join("trajectories.svg").exists());
    for key in [
        "episodes",
        "success_rate",
        "collisions",
        "stuck_episodes",
        "final_offset_m",
        "final_heading_deg",
    ] {
        assert!(json.get(key).is_some(), "summary.json lacks {key}");
    }
}

/// `config`'s homing from 6 random starts 2–4 m away in the held-out room (`make eval` runs
/// 50): at least 5 end within 0.15 m and 5° of the goal pose, and those end with final
/// |αg| and |βg| (truth) within `max_angle_deg`.
fn homes_in_the_eval_room(config: &str, max_angle_deg: f64) {
    let dir = tempfile::tempdir().unwrap();
    let s = eval_shipped(
        config,
        "homing_eval.toml",
        Task::Homing,
        6,
        None,
        false,
        dir.path(),
    );
    assert!(s.success_rate >= 5.0 / 6.0, "{config}: {:#?}", s.results);
    for r in s.results.iter().filter(|r| r.success) {
        assert!(
            r.final_alpha_g_deg.unwrap().abs() <= max_angle_deg,
            "{config}: {r:#?}"
        );
        assert!(
            r.final_beta_g_deg.unwrap().abs() <= max_angle_deg,
            "{config}: {r:#?}"
        );
    }
}

/// The shipped homing network reaches the goal pose, |αg| and |βg| within 3°.
#[test]
fn learned_homing_reaches_the_goal_pose() {
    let _t = crate::alone();
    homes_in_the_eval_room("homing.toml", 3.0);
}

/// The shipped homing dynamical system, trained without the ticks its demonstrations stood
/// still (`drop_standing`), reaches the goal pose with |αg| and |βg| within 1.5° (over
/// `make eval`'s 49 arrivals of 50: mean 0.71° and 0.39°; it kept ±2° of βg when trained
/// on them).
#[test]
fn the_homing_dynamical_system_reaches_the_goal_pose_within_a_degree_and_a_half() {
    let _t = crate::alone();
    homes_in_the_eval_room("homing_ds.toml", 1.5);
}

/// The shipped obstacle avoidance wanders the held-out cluttered room for 2 × 60 s without
/// contact or a stall (`make eval` runs 30 minutes), covering ground.
#[test]
fn learned_avoidance_wanders_without_contact() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let s = eval_shipped(
        "avoid.toml",
        "cluttered_eval.toml",
        Task::Avoid,
        2,
        Some(60.0),
        false,
        dir.path(),
    );
    assert_eq!(s.collisions, 0, "{:#?}", s.results);
    assert_eq!(s.stuck_episodes, 0, "{:#?}", s.results);
    for r in &s.results {
        assert!(r.distance_m > 8.0, "only {:.1} m in 60 s", r.distance_m);
    }
}

/// The coordinated learned set with the safety layer drives the course (corridor with
/// boxes, marked door, goal in the room) to the goal pose from 2 starts (`make eval` runs
/// 20).
#[test]
fn learned_set_drives_the_course_to_the_goal() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let s = eval_shipped(
        "learned.toml",
        "course.toml",
        Task::Course,
        2,
        None,
        true,
        dir.path(),
    );
    assert_eq!(s.collisions, 0, "{:#?}", s.results);
    assert_eq!(s.success_rate, 1.0, "{:#?}", s.results);
}

/// A learned behavior set parses; a model whose input is not a catalog feature is refused at
/// load naming the file and the feature.
#[test]
fn learned_set_config_and_a_bad_model_are_reported() {
    let c = Config::load(&root().join("models/learned.toml")).unwrap();
    let BehaviorConfig::Learned(set) = &c.behavior else {
        panic!("learned.toml is not a learned set")
    };
    assert_eq!(set.behaviors.len(), 3);
    c.controller().unwrap();

    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("models/corridor_ds.json")).unwrap();
    std::fs::write(
        dir.path().join("bad.json"),
        text.replace("\"alpha_rad\"", "\"alpha_degrees\""),
    )
    .unwrap();
    let cfg =
        "name = \"t\"\n[[behaviors]]\nkind = \"corridor\"\nmodel = \"bad.json\"\n".to_string();
    std::fs::write(dir.path().join("set.toml"), cfg).unwrap();
    let c = Config::load(&dir.path().join("set.toml")).unwrap();
    let err = format!("{:#}", c.controller().unwrap_err());
    assert!(
        err.contains("bad.json") && err.contains("alpha_degrees"),
        "{err}"
    );

    let err = Config::from_toml_str(
        "name = \"t\"\n[coordination]\nmode = \"vote\"\n[[behaviors]]\nkind = \"corridor\"\nmodel = \"m.json\"\n",
        "t.toml",
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("coordination.mode") && err.contains("arbitration"),
        "{err}"
    );
}

/// The shipped learned set never lets the safety layer hold it: in the tuning room of
/// 0.5 m boxes 1.1–1.3 m apart (worlds/clutter_dev_dense.toml) it wanders 2 × 120 s with
/// the safety layer, without contact and without standing still (< 0.05 m progress) for
/// more than 20 s; the same set without its escape behavior freezes for over 60 s in front
/// of an obstacle (the failure of issue 13), so the handover is what makes the difference.
#[test]
fn learned_set_escapes_where_it_froze_without_its_escape() {
    let _t = crate::alone();
    let dir = tempfile::tempdir().unwrap();
    let run = |config: Config, out: &str| {
        let out = dir.path().join(out);
        eval_config(
            config,
            "clutter_dev_dense.toml",
            Task::Wander,
            2,
            1,
            Some(120.0),
            true,
            &out,
        )
    };
    let shipped = Config::load(&root().join("models/learned.toml")).unwrap();
    let mut without = shipped.clone();
    match &mut without.behavior {
        BehaviorConfig::Learned(set) => {
            assert!(set.escape.is_some(), "the shipped set has an escape");
            set.escape = None;
        }
        other => panic!("learned.toml is not a learned set: {other:?}"),
    }
    let with_escape = run(shipped, "with");
    assert_eq!(with_escape.collisions, 0, "{:#?}", with_escape.results);
    assert!(
        with_escape.longest_stall_s <= 20.0,
        "stalled {:.0} s: {:#?}",
        with_escape.longest_stall_s,
        with_escape.results
    );
    let frozen = run(without, "without");
    assert!(
        frozen.longest_stall_s > 60.0,
        "without the escape the set did not freeze (longest stall {:.0} s): the test no longer shows the handover's effect",
        frozen.longest_stall_s
    );
}

/// The Elman set (`models/learned_rnn.toml`: corridor following and avoidance as recurrent
/// networks over their last L ticks, homing and the escape as in `learned.toml`) loads with
/// its windows as the files say, centres the robot from 6 random starts in the evaluation
/// corridors (README "Memory" runs 100: 100 %), and wanders the dense tuning room 2 × 120 s
/// with the safety layer without contact or a stall over 20 s.
#[test]
fn learned_rnn_set_follows_corridors_and_wanders_clutter() {
    let _t = crate::alone();
    let config = Config::load(&root().join("models/learned_rnn.toml")).unwrap();
    let BehaviorConfig::Learned(set) = &config.behavior else {
        panic!("learned_rnn.toml is not a learned set")
    };
    for b in &set.behaviors {
        let file = omnipilot::learn::model::AnyModel::load(&b.model).unwrap();
        let recurrent = matches!(file, omnipilot::learn::model::AnyModel::Elman(_));
        assert_eq!(
            recurrent,
            matches!(b.kind, Task::Corridor | Task::Avoid),
            "{}",
            b.model.display()
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let corridor = eval_config(
        config.clone(),
        "corridor_eval.toml",
        Task::Corridor,
        6,
        21,
        None,
        false,
        &dir.path().join("corridor"),
    );
    assert_eq!(corridor.collisions, 0, "{:#?}", corridor.results);
    assert!(
        corridor.success_rate >= 5.0 / 6.0,
        "{:#?}",
        corridor.results
    );
    let wander = eval_config(
        config,
        "clutter_dev_dense.toml",
        Task::Wander,
        2,
        1,
        Some(120.0),
        true,
        &dir.path().join("wander"),
    );
    assert_eq!(wander.collisions, 0, "{:#?}", wander.results);
    assert!(
        wander.longest_stall_s <= 20.0,
        "stalled {:.0} s: {:#?}",
        wander.longest_stall_s,
        wander.results
    );
}

/// The escape teacher drives 2 × 120 s through the evaluation clutter without contact,
/// with the safety layer as `record` runs it, keeps moving, and demonstrates what it is
/// for: turns in place (v = 0, |ω| ≥ 0.3 rad/s) that end in driving on, at least two an
/// episode. (Without the safety layer its corners can touch a box beside it while it
/// turns: it checks only the lane ahead.)
#[test]
fn escape_teacher_turns_in_place_when_blocked_and_drives_on() {
    let w = Arc::new(world("cluttered_eval.toml"));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for i in 0..2 {
        let start = sample_start(Task::Escape, &w, &mut rng).unwrap();
        let mut ls = Lockstep::new(
            &Config::default_config(),
            w.clone(),
            start,
            EscapeTeacher::new(w.clone(), 0.1),
            9,
        );
        let (mut distance, mut last, mut turning, mut escapes) = (0.0, start.position(), false, 0);
        ls.run_for(120.0, |t| {
            distance += (t.pose.position() - last).norm();
            last = t.pose.position();
            let now_turning = t.sent.v_m_s == 0.0 && t.sent.w_rad_s.abs() >= 0.3;
            if turning && t.sent.v_m_s > 0.0 {
                escapes += 1;
            }
            if now_turning || t.sent.v_m_s > 0.0 {
                turning = now_turning;
            }
        });
        assert_eq!(ls.robot().collisions(), 0, "episode {i}");
        assert!(
            distance > 10.0,
            "episode {i}: only {distance:.1} m in 120 s"
        );
        assert!(escapes >= 2, "episode {i}: {escapes} escapes in 120 s");
    }
}
