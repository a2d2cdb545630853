//! Omni camera stages on one core: rendering a 640×480 frame of the office (goal ≤ 5 ms)
//! and segmenting it into the floor image (goal well under 1 ms), and the whole perception of
//! a frame (segmentation + feature pass, goal ≤ 2 ms). Throughput is in frames.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::perception::segment::{FloorSeed, SegmentParams, Segmentation, Segmenter};
use omnipilot::sim::render::{Illumination, OmniRenderer, RenderParams, SensorNoise};
use omnipilot::sim::world::World;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = OmniRig::load(&root.join("calib/sim_omni_640x480/rig.toml")).expect("rig");
    let world = World::load(root.join("worlds/office.toml")).expect("office world");
    // In the corridor, looking down it and into room A's door: the busiest view.
    let pose = world.start("corridor_west").expect("start pose");
    let mut renderer = OmniRenderer::new(&rig, &world, RenderParams::default()).unwrap();
    let (w, h) = (renderer.width_px(), renderer.height_px());
    let mut rgb = vec![0u8; 3 * w * h];
    let mut mask = vec![0u8; w * h];
    let ill = Illumination::default();

    let mut g = c.benchmark_group("camera");
    g.throughput(Throughput::Elements(1));
    g.bench_function("render_office_640x480", |b| {
        b.iter(|| {
            renderer
                .render(black_box(&pose), &ill, &mut rgb, &mut mask)
                .unwrap();
            black_box(&rgb);
        })
    });

    let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
    let mut noisy = vec![0u8; 3 * w * h];
    SensorNoise::new(2.0, 1)
        .unwrap()
        .apply(&rgb, &mut noisy)
        .unwrap();
    let mut seg = Segmenter::new(&lut, SegmentParams::default()).unwrap();
    let mut out = Segmentation::new(w, h);
    let seed = FloorSeed {
        free_ahead_m: 2.0,
        sonar_range_m: [1.5; 16],
    };
    // Warm the models up as a driving robot would have.
    for _ in 0..10 {
        seg.process(&noisy, &seed, &mut out).unwrap();
    }
    g.bench_function("segment_office_640x480", |b| {
        b.iter(|| {
            seg.process(black_box(&noisy), &seed, &mut out).unwrap();
            black_box(&out.floor_mask);
        })
    });
    g.finish();

    // Segmentation then the whole feature pass on the same frame (no markers: the feature
    // pass reads the segmenter's floor mask only). PCA projection is not included.
    let mut fx = FeatureExtractor::new(&rig, &lut, &FeatureParams::default()).unwrap();
    let mut features = FeatureVector::default();
    let mut g = c.benchmark_group("perception");
    g.throughput(Throughput::Elements(1));
    g.bench_function("whole_frame", |b| {
        b.iter(|| {
            seg.process(black_box(&noisy), &seed, &mut out).unwrap();
            fx.process(
                &FeatureInput {
                    floor_mask: &out.floor_mask,
                    markers: None,
                    turn_flag: 0,
                },
                &mut features,
            )
            .unwrap();
            black_box(&features);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
