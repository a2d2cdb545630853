//! A steady-state feature pass allocates nothing, nor does a steady-state frame through the
//! whole run-time perception: a counting global allocator (per test binary, hence this
//! separate `[[test]]`) counts the allocations made on the test's own thread while
//! `FeatureExtractor::process` runs on floor and marker masks of real scenes, and while
//! `Pipeline::process` (segmentation, marker masks, features, PCA projection) runs on
//! rendered frames. The same allocator records the largest single request on the thread,
//! which bounds what loading mutated user files may ask for.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;

use omnipilot::camera::Frame;
use omnipilot::geom::Pose2;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    Feature, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::perception::pca::{MaskGrid, Pca};
use omnipilot::perception::pipeline::Pipeline;
use omnipilot::perception::segment::{FloorSeed, SegmentParams};
use omnipilot::sim::render::{Illumination, OmniRenderer, RenderParams};
use omnipilot::sim::world::World;

#[path = "support/synth.rs"]
mod synth;

struct Counting;

// Both the flag and the count are per thread: the tests of this binary run in parallel and
// must not reset or count each other's allocations.
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note_size(bytes: usize) {
    LARGEST.with(|l| l.set(l.get().max(bytes)));
}

fn count_one() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

fn allocations() -> usize {
    ALLOCATIONS.with(|n| n.get())
}

fn reset_allocations() {
    ALLOCATIONS.with(|n| n.set(0));
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter only
// touches thread-local cells (const-initialised, so they never allocate).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        note_size(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        note_size(new_size);
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_feature_pass_allocates_nothing() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let rig = OmniRig::load(&root.join("calib/sim_omni_640x480/rig.toml")).unwrap();
    let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
    let params = FeatureParams::default();
    let mut fx = FeatureExtractor::new(&rig, &lut, &params).unwrap();
    let world = World::load(root.join("worlds/office.toml")).unwrap();
    let pair = world.markers()[0].clone();
    let mut s = synth::Synth::new(&world, rig.camera_height_m, params.homing_max_range_m);
    // Scenes: every start pose, plus one near the homing pair facing it (markers in view).
    let mut poses: Vec<Pose2> = world.starts().iter().map(|s| s.pose).collect();
    poses.push(Pose2::new(15.5, 3.2, std::f64::consts::FRAC_PI_2));
    let mut frames = Vec::new();
    for pose in &poses {
        let (mut f, mut r, mut g) = (Vec::new(), Vec::new(), Vec::new());
        s.floor_mask(&world, &lut, pose, &mut f);
        s.disc_mask(&lut, pose, pair.red, pair.radius_m, &mut r);
        s.disc_mask(&lut, pose, pair.green, pair.radius_m, &mut g);
        frames.push((f, r, g));
    }
    let mut out = FeatureVector::default();
    let step = |fx: &mut FeatureExtractor, out: &mut FeatureVector, k: usize, turn: i8| {
        let (f, r, g) = &frames[k % frames.len()];
        fx.process(
            &FeatureInput {
                floor_mask: f,
                markers: Some((r, g)),
                turn_flag: turn,
            },
            out,
        )
        .unwrap();
    };
    step(&mut fx, &mut out, 0, 0);
    reset_allocations();
    COUNTING.with(|c| c.set(true));
    let mut seen_markers = 0.0;
    for k in 0..3 * frames.len() {
        step(&mut fx, &mut out, k, (k % 3) as i8 - 1);
        seen_markers += out.get(Feature::MarkersVisible);
    }
    COUNTING.with(|c| c.set(false));
    let n = allocations();
    // The counter itself works: a Vec allocates once.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u64> = Vec::with_capacity(4);
    COUNTING.with(|c| c.set(false));
    drop(v);
    assert_eq!(allocations(), n + 1, "the counter missed an allocation");
    // The homing stage really ran its clustering (the last scene sees the pair).
    assert!(seen_markers >= 3.0, "markers seen in {seen_markers} frames");
    assert_eq!(
        n,
        0,
        "{n} allocations in {} steady-state passes",
        3 * frames.len()
    );
}

#[test]
fn steady_state_pipeline_frame_allocates_nothing() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let rig = OmniRig::load(&root.join("calib/sim_omni_640x480/rig.toml")).unwrap();
    let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
    let world = World::load(root.join("worlds/office.toml")).unwrap();
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let (w, h) = (lut.width_px(), lut.height_px());
    // Frames from every start pose and one facing the homing pair (markers in view).
    let mut poses: Vec<Pose2> = world.starts().iter().map(|s| s.pose).collect();
    poses.push(Pose2::new(15.5, 3.2, std::f64::consts::FRAC_PI_2));
    let mut frames = Vec::new();
    let mut truth = vec![0u8; w * h];
    let mut grid = MaskGrid::new(&lut, 32).unwrap();
    let mut images = Vec::new();
    for pose in &poses {
        let mut frame = Frame::new(w, h);
        renderer
            .render(pose, &Illumination::default(), &mut frame.rgb, &mut truth)
            .unwrap();
        let mut img = vec![0.0; grid.dim()];
        grid.downsample(&truth, &mut img);
        images.push(img);
        frames.push(frame);
    }
    let k = (images.len() - 1).min(20);
    let pca = Pca::fit(&images, 32, k).unwrap();
    assert!(pca.n_components() >= 2, "{} components", pca.n_components());
    let k = pca.n_components();
    let mut pipeline = Pipeline::new(
        &rig,
        lut,
        SegmentParams::default(),
        &FeatureParams::default(),
    )
    .unwrap();
    pipeline.set_pca(pca, k).unwrap();
    let seed = FloorSeed {
        free_ahead_m: 1.0,
        sonar_range_m: [1.5; 16],
    };
    // Warm-up: the segmenter's models initialise on the first frames.
    for f in frames.iter().take(3) {
        pipeline.process(f, &seed, 0).unwrap();
    }
    reset_allocations();
    COUNTING.with(|c| c.set(true));
    let mut seen_markers = 0.0;
    let mut projected = 0.0;
    for i in 0..2 * frames.len() {
        let f = pipeline
            .process(&frames[i % frames.len()], &seed, (i % 3) as i8 - 1)
            .unwrap();
        seen_markers += f.get(Feature::MarkersVisible);
        projected += pipeline.projection().iter().map(|y| y.abs()).sum::<f64>();
    }
    COUNTING.with(|c| c.set(false));
    let n = allocations();
    // Every stage really ran: markers were found and the projection is not all zero.
    assert!(seen_markers >= 1.0, "markers seen in {seen_markers} frames");
    assert!(projected > 0.0, "the PCA projection stayed 0");
    assert_eq!(pipeline.projection().len(), k);
    // The components are also the features pc_01…pc_k; the rest of the 20 are NaN.
    let features = *pipeline.features();
    for (i, &c) in omnipilot::perception::features::catalog::PC
        .iter()
        .enumerate()
    {
        match pipeline.projection().get(i) {
            Some(&p) => assert_eq!(features.get(c), p, "{}", c.name()),
            None => assert!(features.get(c).is_nan(), "{} beyond k = {k}", c.name()),
        }
    }
    assert_eq!(
        n,
        0,
        "{n} allocations in {} steady-state pipeline frames",
        2 * frames.len()
    );
}

#[test]
fn steady_state_control_tick_allocates_nothing() {
    // The shipped learned set: perception, the three networks, coordination, safety; the
    // same with the two Elman networks and their rings; and the monolithic sets (the
    // instance-based learner's neighbour search, the network on 20 inputs); and the set
    // on principal components (the projection onto 20 components every frame); and the
    // context matching set (the DTW match of the trace, the context networks' windows).
    for set in [
        "models/learned.toml",
        "models/pcr.toml",
        "models/scenario-context.toml",
        "models/learned_rnn.toml",
        "models/monolithic.toml",
        "models/monolithic_ann.toml",
    ] {
        control_tick_allocates_nothing(set);
    }
}

fn control_tick_allocates_nothing(set: &str) {
    use omnipilot::config::Config;
    use omnipilot::robot::state::RobotState;
    use omnipilot::runtime::tick::{camera_pipeline, ControlTick, TickInput, TickParams};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(&root.join(set)).unwrap();
    let rig = OmniRig::load(&config.camera.calib).unwrap();
    let world = World::load(root.join("worlds/course.toml")).unwrap();
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let (w, h) = (rig.model.width_px(), rig.model.height_px());
    let start = world.starts()[0].pose;
    let mut truth = vec![0u8; w * h];
    let frames: Vec<Frame> = (0..6)
        .map(|k| {
            let pose = Pose2::new(start.x_m + 0.2 * k as f64, start.y_m, start.heading_rad);
            let mut f = Frame::new(w, h);
            renderer
                .render(&pose, &Illumination::default(), &mut f.rgb, &mut truth)
                .unwrap();
            f
        })
        .collect();
    // With the scenario stage: a 100-tree forest on 15 features and a naive Bayes on the
    // PCA components would both be classifying; the forest is the run-time goal's model.
    let dir = tempfile::tempdir().unwrap();
    let stage = scenario_forest(dir.path());
    let mut tick = ControlTick::new(
        TickParams::from_config(&config),
        Some(camera_pipeline(&rig).unwrap()),
        config.controller().unwrap(),
    )
    .with_scenario(Some(stage));
    // Each tick's frame and state made ahead, so the counted loop only ticks: a new frame
    // and sonar echoes all round, fresh every tick (the safety layer reads them).
    let mut state = RobotState::default();
    let inputs: Vec<(Frame, RobotState)> = (0..40)
        .map(|k| {
            let t_s = 0.1 * k as f64;
            state.stamp_s = t_s;
            for i in 0..16 {
                state.record_sonar(i, 1.0 + 0.1 * i as f64, t_s);
            }
            let mut f = frames[k % frames.len()].clone();
            f.stamp_s = t_s;
            f.seq = k as u64 + 1;
            (f, state)
        })
        .collect();
    for (f, s) in inputs.iter().take(5) {
        tick.step(&TickInput {
            now_s: f.stamp_s,
            state: s,
            frame: Some(f),
            true_pose: None,
        });
    }
    reset_allocations();
    COUNTING.with(|c| c.set(true));
    let mut moving = 0;
    for (f, s) in inputs.iter().skip(5) {
        let out = tick.step(&TickInput {
            now_s: f.stamp_s,
            state: s,
            frame: Some(f),
            true_pose: None,
        });
        moving += usize::from(out.safe.command.v_m_s > 0.0);
    }
    COUNTING.with(|c| c.set(false));
    let n = allocations();
    assert_eq!(tick.stats().perception_errors, 0);
    assert!(
        moving > 0,
        "the learned set never drove: the tick did not decide"
    );
    assert!(
        tick.percept().scenario.is_some(),
        "the scenario stage did not classify"
    );
    assert_eq!(
        n, 0,
        "{set}: {n} allocations in 35 steady-state control ticks"
    );
}

/// A 100-tree forest on 15 catalog features (synthetic rows), saved and loaded as a run does.
fn scenario_forest(dir: &std::path::Path) -> omnipilot::decide::scenario::ScenarioStage {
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
    for i in 0..600 {
        let row: Vec<f64> = (0..15).map(|_| rng.random_range(-1.0..1.0)).collect();
        data.y.push(i % 3);
        data.x.extend(row);
        data.group.push(i / 50);
    }
    let st = Standardize::fit(&data);
    let (forest, _) = Forest::fit(&st.transform(&data), 100, 1);
    let path = dir.join("rf.json");
    ClassifierFile::new(Inputs::Features { names }, st, Model::Rf(forest), None)
        .save(&path)
        .unwrap();
    omnipilot::decide::scenario::ScenarioStage::load(&path, 3).unwrap()
}

/// One random change to a file's bytes: a flipped bit, a random byte, a cut, a repeated
/// slice, or a huge number written in.
fn mutate(original: &[u8], rng: &mut impl rand::Rng) -> Vec<u8> {
    let mut b = original.to_vec();
    let at = rng.random_range(0..b.len());
    match rng.random_range(0..5) {
        0 => b[at] ^= 1 << rng.random_range(0..8),
        1 => b[at] = rng.random(),
        2 => b.truncate(at),
        3 => {
            let n = rng.random_range(1..=64.min(b.len() - at));
            let slice = b[at..at + n].to_vec();
            let times = rng.random_range(1..=50);
            for _ in 0..times {
                b.splice(at..at, slice.iter().copied());
            }
        }
        _ => {
            let huge = [
                "1e308",
                "99999999999999999999",
                "-1e300",
                "4294967296",
                "nan",
            ];
            let h = huge[rng.random_range(0..huge.len())];
            b.splice(at..at, h.bytes());
        }
    }
    b
}

/// Mutants of every shipped world, of the rig and its calibration, and of every shipped
/// config (seeded, 40 each, about 700 in all): each loads or is refused with its file
/// named, nothing panics, and no single allocation exceeds 1 GiB (the size and count limits
/// of `files` and `sim::world` bound them; a flipped digit in a wall count or a string
/// length must not become a huge reservation).
#[test]
fn mutated_worlds_calibrations_configs_and_models_load_or_are_refused_naming_the_file() {
    use rand::SeedableRng;
    use std::panic::{catch_unwind, AssertUnwindSafe};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let (worlds, rigs, configs) = (
        dir.path().join("worlds"),
        dir.path().join("rig"),
        dir.path().join("models"),
    );
    for d in [&worlds, &rigs, &configs] {
        std::fs::create_dir(d).unwrap();
    }
    let calib = root.join("calib/sim_omni_640x480");
    let mut sources: Vec<(&str, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(root.join("worlds")).unwrap() {
        let p = e.unwrap().path();
        if matches!(p.extension().and_then(|e| e.to_str()), Some("toml" | "map")) {
            sources.push(("world", p));
        }
    }
    sources.push(("rig", calib.join("rig.toml")));
    sources.push(("rig", calib.join("calib_results.txt")));
    for e in std::fs::read_dir(root.join("models")).unwrap() {
        let p = e.unwrap().path();
        match p.extension().and_then(|e| e.to_str()) {
            Some("toml") => sources.push(("config", p)),
            // The configs name their model files beside them; the files are mutated too.
            Some("json") => {
                std::fs::copy(&p, configs.join(p.file_name().unwrap())).unwrap();
                sources.push(("model", p));
            }
            _ => {}
        }
    }
    assert!(sources.len() >= 15, "{sources:?}");

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
    let t0 = std::time::Instant::now();
    LARGEST.with(|l| l.set(0));
    let (mut loaded, mut refused) = (0, 0);
    for (kind, source) in &sources {
        let original = std::fs::read(source).unwrap();
        let name = source.file_name().unwrap();
        for k in 0..40 {
            let bytes = mutate(&original, &mut rng);
            let (path, result) = match *kind {
                "world" => {
                    let path = worlds.join(name);
                    std::fs::write(&path, &bytes).unwrap();
                    let r = catch_unwind(AssertUnwindSafe(|| {
                        World::load(&path).map(drop).map_err(|e| e.to_string())
                    }));
                    (path, r)
                }
                "rig" => {
                    for f in ["rig.toml", "calib_results.txt"] {
                        std::fs::copy(calib.join(f), rigs.join(f)).unwrap();
                    }
                    let path = rigs.join(name);
                    std::fs::write(&path, &bytes).unwrap();
                    let r = catch_unwind(AssertUnwindSafe(|| {
                        OmniRig::load(&rigs.join("rig.toml"))
                            .map(drop)
                            .map_err(|e| e.to_string())
                    }));
                    (path, r)
                }
                "model" => {
                    // A model file of every kind through the one versioned-model loader:
                    // networks and dynamical systems (AnyModel), speed laws.
                    use omnipilot::model_file::VersionedModel;
                    let path = dir.path().join(name);
                    std::fs::write(&path, &bytes).unwrap();
                    let r = catch_unwind(AssertUnwindSafe(|| {
                        if name.to_string_lossy().ends_with("_speed.json") {
                            omnipilot::learn::behavior::SpeedLaw::load(&path)
                                .map(drop)
                                .map_err(|e| e.to_string())
                        } else {
                            omnipilot::learn::model::AnyModel::load(&path)
                                .map(drop)
                                .map_err(|e| e.to_string())
                        }
                    }));
                    (path, r)
                }
                _ => {
                    let path = configs.join(name);
                    std::fs::write(&path, &bytes).unwrap();
                    let r = catch_unwind(AssertUnwindSafe(|| {
                        omnipilot::config::Config::load(&path)
                            .map(drop)
                            .map_err(|e| e.to_string())
                    }));
                    (path, r)
                }
            };
            match result {
                Err(_) => panic!(
                    "{} mutant {k} panicked; its text:\n{}",
                    path.display(),
                    String::from_utf8_lossy(&bytes)
                ),
                Ok(Ok(())) => loaded += 1,
                Ok(Err(e)) => {
                    refused += 1;
                    assert!(
                        e.contains(&*path.to_string_lossy()),
                        "{} mutant {k}: `{e}` does not name the file",
                        path.display()
                    );
                }
            }
        }
    }
    let largest = LARGEST.with(|l| l.get());
    eprintln!(
        "{loaded} mutants loaded, {refused} refused, largest allocation {largest} bytes, {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(refused > loaded / 4, "{loaded} loaded, {refused} refused");
    assert!(largest <= 1 << 30, "an allocation of {largest} bytes");
}

/// A behavior driving by context matching (a shipped context set: the open-end DTW match
/// of the trace against every reference, the context networks' windows) allocates nothing
/// from its first tick on, through a gap in the features and a change of context.
#[test]
fn context_behavior_allocates_nothing_from_its_first_tick() {
    use omnipilot::decide::learned::{LearnedBehavior, Proposal};
    use omnipilot::perception::features::{Feature, FeatureVector};
    use omnipilot::task::Task;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut b = LearnedBehavior::load(
        Task::Corridor,
        &root.join("models/context_cluttered.json"),
        None,
        0.3,
        0.4,
        0.8,
    )
    .unwrap();
    let mut f = FeatureVector::default();
    let mut last = Proposal::default();
    let mut contexts = [false; 6];
    reset_allocations();
    COUNTING.with(|c| c.set(true));
    for k in 0..80 {
        let t = k as f64 * 0.1;
        f.set(Feature::InvDc, 0.4 + 2.0 * (0.5 + 0.5 * (0.7 * t).sin()));
        f.set(
            Feature::ThetaC,
            if k == 40 {
                f64::NAN
            } else {
                0.5 * (0.3 * t).cos()
            },
        );
        last = b.propose(&f, last, 0.1);
        if let Some(c) = b.matched_context() {
            contexts[c as usize] = true;
        }
    }
    COUNTING.with(|c| c.set(false));
    let n = allocations();
    let matched = contexts.iter().filter(|&&c| c).count();
    assert!(matched >= 2, "{matched} context(s) matched: {contexts:?}");
    assert_eq!(n, 0, "{n} allocations in 80 ticks of context matching");
}
