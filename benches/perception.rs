//! Perception on recorded frames, one bench per stage and one for the whole frame:
//! `jpeg_decode` (zune-jpeg into the reused frame buffer), `segmentation`
//! (`Segmenter::process`), `marker_masks`, `features` (`FeatureExtractor::process` on the
//! segmenter's floor mask) and `whole_frame` (`Pipeline::process`: segmentation, markers,
//! every feature and the projection onto 20 PCA components fitted on the recording's own
//! floor masks — the whole perception of the perception issue's speed goal). Each iteration takes the next recorded frame, cycling through them, so the
//! figures are means over the recording's views, not one lucky frame.
//!
//! Frames: `benches/data/frames.mcap` (30 simulated frames from three worlds, made by
//! `make bench-data`, i.e. `omnipilot bench-data`), or any recording with
//! `foxglove.CompressedImage` frames of the calibration's size:
//! `OMNIPILOT_FRAMES=out/run/run.mcap make bench` (or `cargo bench --bench perception`).
//! The floor model is seeded from the recording's `/robot/state` sonar (the state at or
//! before each frame) when it has one, else with 0.8 m of free floor ahead; all inputs are
//! decoded and the segmenter warmed up outside `b.iter`.
//!
//! Measured on the shared 2-core development machine at load average 2.0–3.1 (another
//! engineer's builds running), alternating runs of the code before and after the speed work
//! of the perception issue, `--warm-up-time 1 --measurement-time 3`; medians, release
//! profile (`cargo bench`) then dev profile (`--profile dev`, omnipilot at opt-level 1):
//! segmentation 0.81–1.18 → 0.48–0.57 ms and 1.09–1.31 → 0.75–0.88 ms; marker_masks
//! 0.12–0.22 → 0.10–0.15 ms and 0.16–0.26 → 0.19 ms; features 0.60–0.67 → 0.60–0.85 ms and
//! 0.73–0.93 → 0.64–0.80 ms (unchanged within the noise); whole_frame 1.67–1.78 (one run
//! 2.60) → 1.24–1.51 ms (one run 1.97) and 2.12–2.73 → 1.65–1.72 ms (one run 2.40);
//! jpeg_decode (not part of the goal, not touched) 0.8–1.6 ms. The ≤ 2 ms whole-frame goal
//! is met in every release run, with little margin when the machine is busy; ≤ 1 ms is not.
//! The first figures written here (dev profile at load 5–7: whole frame 23.4 ms) were not
//! reproduced.
//! The stages are partly memory-bound: each iteration takes another of the 30 frames, so
//! the frame and the per-pixel tables come from L3, not L2.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use omnipilot::camera::decode::JpegToRgb;
use omnipilot::camera::replay::{ImageFormat, ImageRecording, ReplayCamera, ReplayPacing};
use omnipilot::camera::Frame;
use omnipilot::omni::{LutParams, OmniLut, OmniRig};
use omnipilot::perception::features::{
    FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use omnipilot::perception::pca::{MaskGrid, Pca, DEFAULT_GRID_SIDE};
use omnipilot::perception::pipeline::{floor_seed, MarkerMasks, Pipeline};
use omnipilot::perception::segment::{FloorSeed, SegmentParams, Segmentation, Segmenter, SONARS};
use omnipilot::robot::state::RobotState;

/// The sonar seed of every frame: from the newest `/robot/state` at or before it.
fn seeds(path: &Path, rec: &ImageRecording) -> Vec<FloorSeed> {
    let bytes = std::fs::read(path).expect("recording readable");
    let mut states: Vec<(u64, [f64; 16])> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("MCAP").flatten() {
        if m.channel.topic == "/robot/state" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON state");
            let mut r = [5.0; 16];
            for (i, x) in r.iter_mut().enumerate() {
                *x = v["sonar_range_m"][i].as_f64().unwrap_or(5.0);
            }
            states.push((m.log_time, r));
        }
    }
    states.sort_by_key(|s| s.0);
    rec.frames
        .iter()
        .map(
            |f| match states.iter().rev().find(|s| s.0 <= f.log_time_ns) {
                Some((_, ranges)) => {
                    let mut st = RobotState::default();
                    for (i, &r) in ranges.iter().enumerate() {
                        st.record_sonar(i, r, 0.0);
                    }
                    floor_seed(&st, 0.0, 1.0, 1.5)
                }
                None => FloorSeed {
                    free_ahead_m: 0.8,
                    sonar_range_m: [f32::INFINITY; SONARS],
                },
            },
        )
        .collect()
}

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = std::env::var_os("OMNIPILOT_FRAMES")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("benches/data/frames.mcap"));
    let rig = OmniRig::load(&root.join("calib/sim_omni_640x480/rig.toml")).expect("rig");
    let lut = OmniLut::new(&rig, LutParams::default()).expect("lut");
    let (w, h) = (lut.width_px(), lut.height_px());
    let rec = ImageRecording::open(&path, None, Some((w, h)))
        .unwrap_or_else(|e| panic!("{e} (set OMNIPILOT_FRAMES to a recording)"));
    let seeds = seeds(&path, &rec);
    let n = rec.frames.len();
    eprintln!(
        "perception bench: {n} frames of {} ({w}×{h})",
        path.display()
    );
    let jpegs: Vec<Vec<u8>> = rec
        .frames
        .iter()
        .filter(|f| f.format == ImageFormat::Jpeg)
        .map(|f| f.bytes.clone())
        .collect();
    let mut replay = ReplayCamera::new(rec, ReplayPacing::Fast);
    let frames: Vec<Frame> = (0..n)
        .map(|k| {
            let mut f = Frame::new(w, h);
            replay.decode(k, &mut f).expect("recorded frame decodes");
            f
        })
        .collect();

    // Floor masks for the marker and feature benches: the segmenter's, after warming up.
    let mut segmenter = Segmenter::new(&lut, SegmentParams::default()).expect("segmenter");
    let mut seg = Segmentation::mask_only(w, h);
    let mut masks = Vec::with_capacity(n);
    for pass in 0..3 {
        for (f, s) in frames.iter().zip(&seeds) {
            segmenter.process(&f.rgb, s, &mut seg).expect("segments");
            if pass == 2 {
                masks.push(seg.floor_mask.clone());
            }
        }
    }
    let (mut red, mut green) = (vec![0u8; w * h], vec![0u8; w * h]);
    let marker_masks = MarkerMasks::new(&lut);
    let markers: Vec<(Vec<u8>, Vec<u8>)> = frames
        .iter()
        .map(|f| {
            marker_masks.compute(&f.rgb, &mut red, &mut green);
            (red.clone(), green.clone())
        })
        .collect();

    let mut g = c.benchmark_group("perception");
    g.throughput(Throughput::Elements(1));
    if !jpegs.is_empty() {
        let mut dec = JpegToRgb::new();
        let mut out = Frame::new(w, h);
        let mut k = 0;
        g.bench_function("jpeg_decode_640x480", |b| {
            b.iter(|| {
                dec.decode_into(black_box(&jpegs[k % jpegs.len()]), w, h, &mut out.rgb)
                    .expect("decodes");
                k += 1;
                black_box(&out.rgb);
            })
        });
    }
    let mut k = 0;
    g.bench_function("segmentation", |b| {
        b.iter(|| {
            let i = k % n;
            segmenter
                .process(black_box(&frames[i].rgb), &seeds[i], &mut seg)
                .expect("segments");
            k += 1;
            black_box(&seg.floor_mask);
        })
    });
    let mut k = 0;
    g.bench_function("marker_masks", |b| {
        b.iter(|| {
            marker_masks.write_floor_pixels(black_box(&frames[k % n].rgb), &mut red, &mut green);
            k += 1;
            black_box((&red, &green));
        })
    });
    let params = FeatureParams::default();
    let mut fx = FeatureExtractor::new(&rig, &lut, &params).expect("extractor");
    let mut features = FeatureVector::default();
    let mut k = 0;
    g.bench_function("features", |b| {
        b.iter(|| {
            let i = k % n;
            fx.process(
                &FeatureInput {
                    floor_mask: black_box(&masks[i]),
                    markers: Some((&markers[i].0, &markers[i].1)),
                    turn_flag: 0,
                },
                &mut features,
            )
            .expect("sizes match");
            k += 1;
            black_box(&features);
        })
    });
    // The PCA of the whole-frame bench: 20 components fitted on the recording's own
    // segmented floor masks (at least 21 frames are needed for 20 components).
    let mut grid = MaskGrid::new(&lut, DEFAULT_GRID_SIDE).expect("mask grid");
    let images: Vec<Vec<f64>> = masks
        .iter()
        .map(|m| {
            let mut img = vec![0.0; grid.dim()];
            grid.downsample(m, &mut img);
            img
        })
        .collect();
    let pca = Pca::fit(&images, DEFAULT_GRID_SIDE, 20).expect("PCA of the recorded masks");
    let k_pca = pca.n_components().min(20);
    eprintln!("perception bench: whole_frame projects onto {k_pca} PCA components");
    let mut pipeline =
        Pipeline::new(&rig, lut.clone(), SegmentParams::default(), &params).expect("pipeline");
    pipeline.set_pca(pca, k_pca).expect("PCA fits the LUT");
    for (f, s) in frames.iter().zip(&seeds) {
        pipeline.process(f, s, 0).expect("perceives");
    }
    let mut k = 0;
    g.bench_function("whole_frame", |b| {
        b.iter(|| {
            let i = k % n;
            let out = pipeline
                .process(black_box(&frames[i]), &seeds[i], 0)
                .expect("perceives");
            black_box(out);
            black_box(pipeline.projection());
            k += 1;
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
