//! The whole feature pass (`FeatureExtractor::process`: visual sonar, moments, shape,
//! panoramic, homing) on a 640 × 480 floor mask of the office world with the homing
//! markers in view. Masks come from World geometry (`tests/support/synth.rs`) and are built
//! outside `b.iter`. Goal: well under 1 ms so all of perception fits in 2 ms. Measured
//! 0.47–0.50 ms median in the release profile and 0.57–0.61 ms in the dev profile (load
//! average 1.8–2.2 on the shared 2-core machine; the 4.4 ms written here before, at load
//! 4–6, was not reproduced). In a profile of the whole-frame bench the pixel pass and the shape stage's
//! grid passes (flood fill, contour, symmetry) take about equal shares of the features.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use omnipilot::geom::Pose2;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::sim::world::World;

#[path = "../tests/support/synth.rs"]
mod synth;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = OmniRig::load(&root.join("calib/sim_omni_640x480/rig.toml")).expect("rig");
    let lut = OmniLut::new(&rig, LutParams::default()).expect("lut");
    let params = FeatureParams::default();
    let mut fx = FeatureExtractor::new(&rig, &lut, &params).expect("extractor");
    let world = World::load(root.join("worlds/office.toml")).expect("office world");
    let pair = world.markers()[0].clone();
    let mut s = synth::Synth::new(&world, rig.camera_height_m, params.homing_max_range_m);
    let pose = Pose2::new(15.5, 3.2, std::f64::consts::FRAC_PI_2);
    let (mut floor, mut red, mut green) = (Vec::new(), Vec::new(), Vec::new());
    s.floor_mask(&world, &lut, &pose, &mut floor);
    s.disc_mask(&lut, &pose, pair.red, pair.radius_m, &mut red);
    s.disc_mask(&lut, &pose, pair.green, pair.radius_m, &mut green);
    let mut out = FeatureVector::default();
    let mut g = c.benchmark_group("features");
    g.throughput(Throughput::Elements(1));
    g.bench_function("pass_640x480_office_markers", |b| {
        b.iter(|| {
            fx.process(
                &FeatureInput {
                    floor_mask: black_box(&floor),
                    markers: Some((&red, &green)),
                    turn_flag: 0,
                },
                &mut out,
            )
            .expect("sizes match");
            black_box(&out);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
