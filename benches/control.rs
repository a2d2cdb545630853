//! Criterion bench of one whole control tick without perception (the learning issue's
//! ≤ 20 µs goal): the bytes of one SIP (16 sonar readings, as the simulated P3-DX sends it)
//! through the packet reader and the SIP parser, folded into the robot state and odometry,
//! the learned behavior set of `models/learned.toml` (corridor, avoid and homing with their
//! coordination) deciding on one feature vector, the safety layer, and the VEL + RVEL
//! frames encoded for the wire. The feature vector is the perception's output and is held
//! fixed: perception is benched in `benches/perception.rs`.
//!
//! `control/tick_learned_set_with_scenario_no_perception` adds the scenario stage (a
//! 100-tree random forest on 15 features, as `train scenario --classifier rf` fits it) to
//! the same tick (the issue's ≤ 50 µs goal); `classify/forest_100_trees` is the stage alone
//! (≤ 20 µs). The forest is fitted here on synthetic data: 3000 rows of 15 inputs whose
//! class is a noisy function of three of them, so its trees grow as deep as on recorded
//! frames.
//!
//! `control/decide_monolithic_instances` and `control/decide_monolithic_network` are the
//! decision alone of `models/monolithic.toml` (the instance-based learner's query over its
//! 5449 instances) and `models/monolithic_ann.toml` (an 18-input network), on a feature
//! vector with every catalog feature set and no markers in view (so the monolithic
//! behavior is the one that drives).
//!
//! `control/propose_context_cluttered` is one proposal of a behavior driving by context
//! matching (`models/context_cluttered.json`: the open-end DTW match of the last 5 trace
//! elements against its 420 references, then the matched context's Elman network), the
//! features changing every tick so the trace does. Measured 2026-12-25 (load 1.1–1.4):
//! 259 µs, then 207 µs with the early-abandoned DTW rows (`Dtw::open_end_distance`); the
//! recursion's cells are a chain of dependent min-plus steps, ≈ 5 ns each over 420
//! references × 20 × 5 cells. A 10 Hz tick has 100 ms.
//!
//! `cargo bench --bench control`.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use omnipilot::act::safety::SafetyLayer;
use omnipilot::config::Config;
use omnipilot::decide::Percept;
use omnipilot::perception::features::{Feature, FeatureVector};
use omnipilot::robot::command::{twist_to_wire, Command as Wire};
use omnipilot::robot::odometry::Odometry;
use omnipilot::robot::packet::PacketReader;
use omnipilot::robot::sip::{Sip, SonarReading, SonarReadings};
use omnipilot::robot::state::RobotState;
use omnipilot::runtime::robot_io::apply_sip;

/// One SIP frame of a robot driving at 0.3 m/s with every sonar reporting 2–3.5 m.
fn sip_frame() -> Vec<u8> {
    let mut sonar = SonarReadings::new();
    for n in 0..16u8 {
        sonar.push(SonarReading {
            number: n,
            range_mm: 2000 + 100 * u16::from(n),
        });
    }
    let sip = Sip {
        moving: true,
        x_raw: 1200,
        y_raw: 340,
        th_raw: 120,
        left_vel_mm_s: 290,
        right_vel_mm_s: 310,
        battery_dv: 130,
        sonar,
        ..Sip::default()
    };
    sip.to_packet().to_frame()
}

/// Features of a robot in a corridor with an obstacle ahead-left and both markers in view,
/// so all three behaviors are applicable and weighted.
fn features() -> FeatureVector {
    let mut f = FeatureVector::default();
    for (feature, value) in [
        (Feature::Alpha, 0.12),
        (Feature::Beta, -0.08),
        (Feature::SinThetaSafe, 0.3),
        (Feature::CosThetaMinOverDmin, 0.9),
        (Feature::Dc, 0.9),
        (Feature::MarkersVisible, 1.0),
        (Feature::AlphaG, 0.2),
        (Feature::BetaG, -0.1),
        (Feature::RhoG, 3.0),
        (Feature::AlphaGScaled, 0.12),
        (Feature::BetaGScaled, -0.06),
    ] {
        f.set(feature, value);
    }
    f
}

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(&root.join("models/learned.toml")).expect("models/learned.toml");
    let mut controller = config.controller().expect("the learned set loads");
    let mut layer = SafetyLayer::new(config.safety);
    let mut reader = PacketReader::new();
    let mut odometry = Odometry::new();
    let mut state = RobotState::default();
    let frame = sip_frame();
    let features = features();
    let mut wire = Vec::with_capacity(64);
    let mut t_s = 0.0;
    c.bench_function("control/tick_learned_set_no_perception", |b| {
        b.iter(|| {
            t_s += 0.1;
            reader.push(black_box(&frame));
            let packet = reader.pop().expect("a whole SIP frame");
            let sip = Sip::from_packet(&packet).expect("a valid SIP");
            apply_sip(&mut state, &mut odometry, &sip, t_s);
            let percept = Percept {
                frame_stamp_s: Some(t_s - 0.03),
                features: Some(black_box(features)),
                scenario: None,
            };
            let cmd = controller.step(&percept, &state, t_s, 0.0, f64::INFINITY);
            let safe = layer.filter(cmd, t_s, &state, t_s);
            let (v_mm_s, w_deg_s) = twist_to_wire(safe.command.v_m_s, safe.command.w_rad_s);
            wire.clear();
            Wire::Vel(v_mm_s).encode_into(&mut wire).expect("VEL");
            Wire::RVel(w_deg_s).encode_into(&mut wire).expect("RVEL");
            black_box(&wire);
        })
    });
}

/// A 100-tree forest on 15 catalog features, saved and loaded as the run time does.
fn scenario_stage(dir: &Path) -> omnipilot::decide::scenario::ScenarioStage {
    use omnipilot::learn::classify::{
        forest::Forest, ClassifierFile, Data, Inputs, Model, Standardize,
    };
    use omnipilot::model_file::VersionedModel;
    use rand::{Rng, SeedableRng};
    let names: Vec<String> = omnipilot::perception::features::catalog()[20..35]
        .iter()
        .map(|f| f.name.to_string())
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let mut data = Data {
        d: 15,
        x: Vec::new(),
        y: Vec::new(),
        group: Vec::new(),
    };
    for i in 0..3000 {
        let row: Vec<f64> = (0..15).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = row[0] + 0.5 * row[3] - 0.3 * row[7] + rng.random_range(-0.3..0.3);
        data.y.push(if s < -0.4 {
            0
        } else if s < 0.4 {
            1
        } else {
            2
        });
        data.x.extend(row);
        data.group.push(i / 100);
    }
    let st = Standardize::fit(&data);
    let (forest, _) = Forest::fit(&st.transform(&data), 100, 1);
    let path = dir.join("rf.json");
    ClassifierFile::new(Inputs::Features { names }, st, Model::Rf(forest), None)
        .save(&path)
        .expect("save");
    omnipilot::decide::scenario::ScenarioStage::load(&path, 3).expect("load")
}

fn bench_scenario(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().expect("tempdir");
    let mut stage = scenario_stage(dir.path());
    let config = Config::load(&root.join("models/learned.toml")).expect("models/learned.toml");
    let mut controller = config.controller().expect("the learned set loads");
    let mut layer = SafetyLayer::new(config.safety);
    let mut reader = PacketReader::new();
    let mut odometry = Odometry::new();
    let mut state = RobotState::default();
    let frame = sip_frame();
    let mut features = features();
    let mut wire = Vec::with_capacity(64);
    let mut k = 0u32;
    c.bench_function("classify/forest_100_trees", |b| {
        b.iter(|| {
            // A different input every call, so the walk is not one cached path.
            k = k.wrapping_add(1);
            features.0[20 + (k % 15) as usize] = f64::from(k % 17) / 8.0 - 1.0;
            black_box(stage.classify(black_box(&features), &[]))
        })
    });
    let mut t_s = 0.0;
    c.bench_function(
        "control/tick_learned_set_with_scenario_no_perception",
        |b| {
            b.iter(|| {
                t_s += 0.1;
                k = k.wrapping_add(1);
                features.0[20 + (k % 15) as usize] = f64::from(k % 17) / 8.0 - 1.0;
                reader.push(black_box(&frame));
                let packet = reader.pop().expect("a whole SIP frame");
                let sip = Sip::from_packet(&packet).expect("a valid SIP");
                apply_sip(&mut state, &mut odometry, &sip, t_s);
                let scenario = Some(stage.classify(black_box(&features), &[]));
                let percept = Percept {
                    frame_stamp_s: Some(t_s - 0.03),
                    features: Some(black_box(features)),
                    scenario,
                };
                let cmd = controller.step(&percept, &state, t_s, 0.0, f64::INFINITY);
                let safe = layer.filter(cmd, t_s, &state, t_s);
                let (v_mm_s, w_deg_s) = twist_to_wire(safe.command.v_m_s, safe.command.w_rad_s);
                wire.clear();
                Wire::Vel(v_mm_s).encode_into(&mut wire).expect("VEL");
                Wire::RVel(w_deg_s).encode_into(&mut wire).expect("RVEL");
                black_box(&wire);
            })
        },
    );
}

fn bench_monolithic(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut f = features();
    for info in omnipilot::perception::features::catalog() {
        if f.get(info.feature).is_nan() {
            f.set(info.feature, 0.5);
        }
    }
    f.set(Feature::TurnFlag, 1.0);
    // No markers: the monolithic behavior drives (homing would subsume it).
    f.set(Feature::MarkersVisible, 0.0);
    let state = RobotState::default();
    for (name, set) in [
        (
            "control/decide_monolithic_instances",
            "models/monolithic.toml",
        ),
        (
            "control/decide_monolithic_network",
            "models/monolithic_ann.toml",
        ),
    ] {
        let config = Config::load(&root.join(set)).expect(set);
        let mut controller = config.controller().expect("the monolithic set loads");
        let mut t_s = 0.0;
        c.bench_function(name, |b| {
            b.iter(|| {
                t_s += 0.1;
                let percept = Percept {
                    frame_stamp_s: Some(t_s - 0.03),
                    features: Some(black_box(f)),
                    scenario: None,
                };
                black_box(controller.step(&percept, &state, t_s, 0.0, f64::INFINITY))
            })
        });
    }
}

fn bench_context(c: &mut Criterion) {
    use omnipilot::decide::learned::{LearnedBehavior, Proposal};
    use omnipilot::task::Task;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut b = LearnedBehavior::load(
        Task::Corridor,
        &root.join("models/context_cluttered.json"),
        None,
        0.3,
        0.4,
        0.8,
    )
    .expect("the context set loads");
    let mut f = FeatureVector::default();
    let (mut k, mut last) = (0u64, Proposal::default());
    c.bench_function("control/propose_context_cluttered", |bench| {
        bench.iter(|| {
            k += 1;
            let t = k as f64 * 0.1;
            f.set(Feature::InvDc, 0.4 + (0.5 + 0.5 * (0.7 * t).sin()) * 2.0);
            f.set(Feature::ThetaC, 0.5 * (0.3 * t).cos());
            last = b.propose(black_box(&f), last, 0.1);
            black_box(last)
        })
    });
}

criterion_group!(
    benches,
    bench,
    bench_scenario,
    bench_monolithic,
    bench_context
);
criterion_main!(benches);
