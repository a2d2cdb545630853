//! A steady-state feature pass allocates nothing: a counting global allocator (per test
//! binary, hence this separate `[[test]]`) counts the allocations made on the test's own
//! thread while `FeatureExtractor::process` runs on floor and marker masks of real scenes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use omnipilot::geom::Pose2;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    Feature, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::sim::world::World;

#[path = "support/synth.rs"]
mod synth;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter only
// reads a thread-local flag (const-initialised, so it never allocates).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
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
    ALLOCATIONS.store(0, Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let mut seen_markers = 0.0;
    for k in 0..3 * frames.len() {
        step(&mut fx, &mut out, k, (k % 3) as i8 - 1);
        seen_markers += out.get(Feature::MarkersVisible);
    }
    COUNTING.with(|c| c.set(false));
    let n = ALLOCATIONS.load(Ordering::Relaxed);
    // The counter itself works: a Vec allocates once.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u64> = Vec::with_capacity(4);
    COUNTING.with(|c| c.set(false));
    drop(v);
    assert_eq!(
        ALLOCATIONS.load(Ordering::Relaxed),
        n + 1,
        "the counter missed an allocation"
    );
    // The homing stage really ran its clustering (the last scene sees the pair).
    assert!(seen_markers >= 3.0, "markers seen in {seen_markers} frames");
    assert_eq!(
        n,
        0,
        "{n} allocations in {} steady-state passes",
        3 * frames.len()
    );
}
