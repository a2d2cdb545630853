//! Omni camera stages on one core: rendering a 640×480 frame of the office (goal ≤ 5 ms)
//! and segmenting it into the floor image (goal ≈ 1 ms), and the whole perception of a frame
//! through the run-time `Pipeline` (segmentation, marker masks, every feature and the
//! projection onto 20 PCA components; goal ≤ 2 ms; `benches/perception.rs` has the same on
//! recorded frames). Throughput is in frames. Measured at load average 1.9–2.5 on the shared
//! 2-core machine, medians: render 1.55 ms (release profile; 2.12 ms with the floor rasters, alternated
//! with 2.16 ms before them, at load 0.4–1.5 in a later session) and 1.66–1.68 ms (dev profile),
//! within the 5 ms goal; segment_office 0.37–0.38 ms (release; 0.77–0.80 ms before the speed
//! work of the perception issue); whole_frame_office 0.94–0.95 ms (release; 1.34–1.36 ms
//! before) and 1.40 ms (dev). These repeat one frame, which stays in cache: the recorded
//! frames of `benches/perception.rs` are the slower, harder measure.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use omnipilot::camera::Frame;
use omnipilot::geom::Pose2;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::FeatureParams;
use omnipilot::perception::pca::{MaskGrid, Pca, DEFAULT_GRID_SIDE};
use omnipilot::perception::pipeline::Pipeline;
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

    // The whole run-time perception: segmentation, marker masks, every feature and the
    // projection onto 20 PCA components. The PCA is fitted on the true floor masks of 40
    // frames along the corridor (its training images; built outside `b.iter`).
    let mut grid = MaskGrid::new(&lut, DEFAULT_GRID_SIDE).unwrap();
    let mut images = Vec::new();
    let (mut scratch_rgb, mut truth) = (vec![0u8; 3 * w * h], vec![0u8; w * h]);
    for k in 0..40 {
        let d = 0.15 * k as f64;
        let heading = pose.heading_rad + 0.05 * (k % 7) as f64 - 0.15;
        let p = Pose2::new(
            pose.x_m + d * pose.heading_rad.cos(),
            pose.y_m + d * pose.heading_rad.sin(),
            heading,
        );
        renderer
            .render(&p, &ill, &mut scratch_rgb, &mut truth)
            .unwrap();
        let mut img = vec![0.0; grid.dim()];
        grid.downsample(&truth, &mut img);
        images.push(img);
    }
    let pca = Pca::fit(&images, DEFAULT_GRID_SIDE, 20).unwrap();
    let mut pipeline = Pipeline::new(
        &rig,
        lut.clone(),
        SegmentParams::default(),
        &FeatureParams::default(),
    )
    .unwrap();
    pipeline.set_pca(pca, 20).unwrap();
    let mut frame = Frame::new(w, h);
    frame.rgb.copy_from_slice(&noisy);
    for _ in 0..10 {
        pipeline.process(&frame, &seed, 0).unwrap();
    }
    let mut g = c.benchmark_group("perception");
    g.throughput(Throughput::Elements(1));
    g.bench_function("whole_frame_office", |b| {
        b.iter(|| {
            pipeline.process(black_box(&frame), &seed, 0).unwrap();
            black_box(pipeline.projection());
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
