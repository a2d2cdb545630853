//! The run-time perception stage: one camera frame and the robot's sonar in, the feature vector
//! out — the homing-marker masks, segmentation (SPEC §3), every catalog feature (SPEC §4) and,
//! when a PCA model is set, the projection of the floor mask onto its first k components (SPEC
//! §4 "PCA"), which it also writes into the feature vector as `pc_01`…`pc_k` (the rest of
//! the 20 `pc_` features NaN) for the behaviors that read components (thesis §6.5). The control tick on the robot and the lockstep evaluator both call
//! [`Pipeline::process`] once per frame; `new` allocates every buffer and `process` allocates
//! nothing. A whole frame takes 1.10–1.24 ms (release, `perception/whole_frame` on the 30 bench
//! frames).
//!
//! The floor seed comes from the sonar ([`floor_seed`]): each transducer's freshest echo, and as
//! the strip known to be free ahead the nearest forward projection of the four front
//! transducers (±30°), capped at `max_free_ahead_m`.
//!
//! The marker masks ([`MarkerMasks`], thresholds at [`marker_masks_into`]) are computed in u16
//! lanes (the largest product is 11·765), twice the pixels per vector register of u32, and
//! report only whether each colour was seen, an OR of the written bytes that vectorises (pixel
//! counts made the pass 30 % slower). Without a pixel of either colour the homing stage gets no
//! masks, which gives the same all-zero homing features without scanning them (18 of the 30
//! bench frames). The marker pass runs before the segmenter: its front-to-back read of the
//! floor rows brings the frame into the cache for the segmenter's node loop.

use crate::camera::Frame;
use crate::omni::{OmniLut, OmniRig};
use crate::perception::features::{
    catalog::PC, FeatureError, FeatureExtractor, FeatureInput, FeatureParams, FeatureVector,
};
use crate::perception::pca::{MaskGrid, Pca, PcaError, Projector};
use crate::perception::segment::{
    FloorSeed, SegmentError, SegmentParams, Segmentation, Segmenter, SONARS,
};
use crate::robot::params::SONAR_MOUNTS;
use crate::robot::state::RobotState;

/// Marker chromaticity thresholds (the saturated red and green floor discs): red where
/// r = R/(R+G+B) ≥ 0.55 and g ≤ 0.25, green where g ≥ 0.5 and r ≤ 0.3, both with
/// R+G+B ≥ 90, over floor-plane pixels only.
const MARKER_MIN_SUM: u32 = 90;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("segmentation: {0}")]
    Segment(#[from] SegmentError),
    #[error("features: {0}")]
    Features(#[from] FeatureError),
    #[error("PCA: {0}")]
    Pca(#[from] PcaError),
    #[error("frame is {got_w}×{got_h}, the calibration is for {want_w}×{want_h}")]
    FrameSize {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}

/// Segmenter, marker masks and feature extractor with their buffers. A clone of a
/// pipeline that has not perceived yet is a new one, without rebuilding its tables.
#[derive(Clone)]
pub struct Pipeline {
    lut: OmniLut,
    segmenter: Segmenter,
    segmentation: Segmentation,
    markers: MarkerMasks,
    /// Written only by `markers` (which leaves pixels off the floor set 0 from here on).
    red: Vec<u8>,
    green: Vec<u8>,
    extractor: FeatureExtractor,
    features: FeatureVector,
    pca: Option<PcaStage>,
}

/// The optional PCA projection with its buffers.
#[derive(Clone)]
struct PcaStage {
    projector: Projector,
    grid: MaskGrid,
    image: Vec<f64>,
    projection: Vec<f64>,
}

impl Pipeline {
    pub fn new(
        rig: &OmniRig,
        lut: OmniLut,
        segment: SegmentParams,
        features: &FeatureParams,
    ) -> Result<Self, PipelineError> {
        let (w, h) = (lut.width_px(), lut.height_px());
        Ok(Self {
            segmenter: Segmenter::new(&lut, segment)?,
            segmentation: Segmentation::mask_only(w, h),
            markers: MarkerMasks::new(&lut),
            red: vec![0; w * h],
            green: vec![0; w * h],
            extractor: FeatureExtractor::new(rig, &lut, features)?,
            features: FeatureVector::default(),
            pca: None,
            lut,
        })
    }

    /// Projects every following frame's floor mask onto the first `k` components of
    /// `pca` (its images are block averages over the model's grid, [`MaskGrid`], built
    /// here from this pipeline's LUT). Allocates; call it before the control loop.
    pub fn set_pca(&mut self, pca: Pca, k: usize) -> Result<(), PipelineError> {
        let projector = pca.projector(k)?;
        let grid = MaskGrid::new(&self.lut, pca.grid_side())?;
        self.pca = Some(PcaStage {
            image: vec![0.0; grid.dim()],
            projection: vec![0.0; k],
            grid,
            projector,
        });
        Ok(())
    }

    /// The last frame's PCA projection (k values; empty without a PCA model).
    pub fn projection(&self) -> &[f64] {
        self.pca.as_ref().map_or(&[], |s| &s.projection)
    }

    pub fn lut(&self) -> &OmniLut {
        &self.lut
    }

    /// The last frame's segmentation (similarity and floor mask).
    pub fn segmentation(&self) -> &Segmentation {
        &self.segmentation
    }

    /// The last frame's red and green marker masks.
    pub fn marker_masks(&self) -> (&[u8], &[u8]) {
        (&self.red, &self.green)
    }

    /// The last frame's features.
    pub fn features(&self) -> &FeatureVector {
        &self.features
    }

    /// One flag per pixel: whether [`Self::process`] reads it (the floor pixels for the
    /// marker masks, the segmenter's sample pixels and their neighbours). A simulated camera
    /// in lockstep renders only these; the features read the masks, not the frame.
    pub fn pixels_read(&self) -> Vec<bool> {
        let mut read = vec![false; self.lut.width_px() * self.lut.height_px()];
        for p in self.lut.floor_pixels() {
            read[p.index as usize] = true;
        }
        self.segmenter.mark_pixels_read(&mut read);
        read
    }

    /// Forgets the adapted appearance models (a new episode, another floor).
    pub fn reset(&mut self) {
        self.segmenter.reset();
    }

    /// Perceives one frame; allocates nothing.
    pub fn process(
        &mut self,
        frame: &Frame,
        seed: &FloorSeed,
        turn_flag: i8,
    ) -> Result<&FeatureVector, PipelineError> {
        let (w, h) = (self.lut.width_px(), self.lut.height_px());
        if (frame.width_px, frame.height_px) != (w, h) {
            return Err(PipelineError::FrameSize {
                got_w: frame.width_px,
                got_h: frame.height_px,
                want_w: w,
                want_h: h,
            });
        }
        // The marker masks first: their pass reads the frame's floor rows front to back,
        // which streams the frame into the cache for the segmenter's node loop.
        let markers_seen =
            self.markers
                .write_floor_pixels(&frame.rgb, &mut self.red, &mut self.green);
        self.segmenter
            .process(&frame.rgb, seed, &mut self.segmentation)?;
        // Without a pixel of either colour no marker pair can be found, and the homing
        // stage gives the same features as without marker masks (all 0), without scanning
        // them.
        let markers = markers_seen
            .both_seen()
            .then_some((&self.red[..], &self.green[..]));
        self.extractor.process(
            &FeatureInput {
                floor_mask: &self.segmentation.floor_mask,
                markers,
                turn_flag,
            },
            &mut self.features,
        )?;
        if let Some(s) = &mut self.pca {
            s.grid
                .downsample(&self.segmentation.floor_mask, &mut s.image);
            s.projector.project(&s.image, &mut s.projection)?;
            // The rest stay NaN (the extractor's "not projected").
            for (&f, &p) in PC.iter().zip(&s.projection) {
                self.features.set(f, p);
            }
        }
        Ok(&self.features)
    }
}

/// Red and green marker masks by chromaticity (thresholds above) into `red` and `green`
/// (frame size, 255 = marker colour); pixels off the floor plane are left 0.
/// [`MarkerMasks`] computes the same masks faster; this form needs no state.
pub fn marker_masks_into(lut: &OmniLut, rgb: &[u8], red: &mut [u8], green: &mut [u8]) {
    red.fill(0);
    green.fill(0);
    for p in lut.floor_pixels() {
        let i = p.index as usize;
        let (r, g, b) = (
            rgb[3 * i] as u32,
            rgb[3 * i + 1] as u32,
            rgb[3 * i + 2] as u32,
        );
        let sum = r + g + b;
        if sum < MARKER_MIN_SUM {
            continue;
        }
        // r/sum ≥ 0.55 ⇔ 20 r ≥ 11 sum, and so on: integer tests, no division.
        if 20 * r >= 11 * sum && 4 * g <= sum {
            red[i] = 255;
        } else if 2 * g >= sum && 10 * r <= 3 * sum {
            green[i] = 255;
        }
    }
}

/// The marker masks of [`marker_masks_into`] over the LUT's floor pixels kept as runs of
/// consecutive pixels, so a frame reads neither the LUT's per-pixel table (20 bytes a
/// pixel) nor branches per pixel: every floor pixel's two mask bytes are computed and
/// written, which lets the loop vectorise.
#[derive(Debug, Clone)]
pub struct MarkerMasks {
    width_px: usize,
    height_px: usize,
    /// (first pixel index, pixel count) of each run.
    runs: Vec<(u32, u32)>,
    /// The CPU has AVX2 (detected once, at construction): [`write_runs_avx2`] runs.
    avx2: bool,
}

impl MarkerMasks {
    pub fn new(lut: &OmniLut) -> Self {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for p in lut.floor_pixels() {
            match runs.last_mut() {
                Some((start, len)) if *start + *len == p.index => *len += 1,
                _ => runs.push((p.index, 1)),
            }
        }
        Self {
            width_px: lut.width_px(),
            height_px: lut.height_px(),
            runs,
            #[cfg(target_arch = "x86_64")]
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            avx2: false,
        }
    }

    /// Writes both masks at every floor pixel and leaves the other pixels as they are:
    /// buffers that only this writes (zero-initialised) then equal those of
    /// [`marker_masks_into`]. Returns which colours have at least one pixel. Allocates
    /// nothing.
    pub fn write_floor_pixels(&self, rgb: &[u8], red: &mut [u8], green: &mut [u8]) -> MarkersSeen {
        let n = self.width_px * self.height_px;
        assert!(
            rgb.len() == 3 * n && red.len() == n && green.len() == n,
            "frame size"
        );
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is true only when the CPU reported AVX2 (`new`); the function
            // is the portable loop compiled with AVX2 enabled, and touches only the slices
            // it is given.
            return unsafe { write_runs_avx2(&self.runs, rgb, red, green) };
        }
        write_runs(&self.runs, rgb, red, green)
    }

    /// Both masks in full: zeroes the buffers, then [`Self::write_floor_pixels`].
    pub fn compute(&self, rgb: &[u8], red: &mut [u8], green: &mut [u8]) {
        red.fill(0);
        green.fill(0);
        self.write_floor_pixels(rgb, red, green);
    }
}

/// [`write_runs`] compiled for AVX2 (twice SSE2's lanes for the 16-bit tests): the
/// binary stays portable to any x86-64 and uses the wider registers where the CPU has them
/// (`perception/marker_masks`: README "The camera", the perception benches).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn write_runs_avx2(
    runs: &[(u32, u32)],
    rgb: &[u8],
    red: &mut [u8],
    green: &mut [u8],
) -> MarkersSeen {
    write_runs(runs, rgb, red, green)
}

/// The marker tests at every pixel of `runs` (see [`MarkerMasks`]).
#[inline(always)]
fn write_runs(runs: &[(u32, u32)], rgb: &[u8], red: &mut [u8], green: &mut [u8]) -> MarkersSeen {
    let (mut any_red, mut any_green) = (0u8, 0u8);
    for &(start, len) in runs {
        let (i, len) = (start as usize, len as usize);
        let (px, red, green) = (
            &rgb[3 * i..3 * (i + len)],
            &mut red[i..i + len],
            &mut green[i..i + len],
        );
        // A plain index loop: at the dev profile's opt-level 1 a zip of chunk
        // iterators is not flattened and runs 1.6× slower than a per-pixel loop.
        for j in 0..len {
            // u16 arithmetic (11·765 = 8415 is the largest product): twice the lanes
            // of u32 per vector register.
            let (r, g, b) = (px[3 * j] as u16, px[3 * j + 1] as u16, px[3 * j + 2] as u16);
            let sum = r + g + b;
            // `&` rather than `&&`: no branch per pixel (the tests are cheaper than a
            // mispredicted jump, and the loop can vectorise).
            let bright = sum >= MARKER_MIN_SUM as u16;
            let is_red = bright & (20 * r >= 11 * sum) & (4 * g <= sum);
            let is_green = bright & !is_red & (2 * g >= sum) & (10 * r <= 3 * sum);
            let (red_byte, green_byte) = (255 * is_red as u8, 255 * is_green as u8);
            red[j] = red_byte;
            green[j] = green_byte;
            // OR of the bytes rather than a count: a byte-wide reduction vectorises
            // with the loop (u32 counts made the pass 30 % slower).
            any_red |= red_byte;
            any_green |= green_byte;
        }
    }
    MarkersSeen {
        red: any_red != 0,
        green: any_green != 0,
    }
}

/// Which masks [`MarkerMasks::write_floor_pixels`] set at least one pixel of.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MarkersSeen {
    pub red: bool,
    pub green: bool,
}

impl MarkersSeen {
    /// Both colours have at least one pixel (a marker pair is possible).
    pub fn both_seen(&self) -> bool {
        self.red && self.green
    }
}

/// The floor seed from the robot's sonar: every transducer's reading younger than
/// `max_age_s` (a beam without echo reads the sonar's maximum range; a stale or missing
/// reading seeds nothing, range 0) and the free strip ahead, the nearest forward projection
/// x_mount + d·cos(heading) of the front transducers 2–5, capped at `max_free_ahead_m`.
pub fn floor_seed(
    state: &RobotState,
    now_s: f64,
    max_age_s: f64,
    max_free_ahead_m: f64,
) -> FloorSeed {
    let mut sonar_range_m = [0.0f32; SONARS];
    let mut free = max_free_ahead_m;
    for (i, r) in sonar_range_m
        .iter_mut()
        .enumerate()
        .take(SONAR_MOUNTS.len())
    {
        if let Some(d) = state.sonar_range_m(i, now_s, max_age_s) {
            *r = d as f32;
            if (2..6).contains(&i) {
                let m = SONAR_MOUNTS[i];
                free = free.min(m.x_m + d * m.heading_rad().cos());
            }
        }
    }
    FloorSeed {
        free_ahead_m: free.max(0.0) as f32,
        sonar_range_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::omni::LutParams;

    /// A frame of pseudo-random colours with many near the thresholds: dark, grey, reddish,
    /// greenish and saturated pixels, so every branch of the tests is taken.
    fn frame(n: usize) -> Vec<u8> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        (0..n)
            .flat_map(|_| {
                let base: u8 = rng.random();
                match rng.random_range(0..4) {
                    0 => [base, base / 4, base / 5],
                    1 => [base / 4, base, base / 3],
                    2 => [base, base, base],
                    _ => rng.random(),
                }
            })
            .collect()
    }

    /// The run-based masks (on this CPU AVX2 when it has it), the portable loop and the
    /// per-pixel reference agree pixel for pixel, and report the colours they found.
    #[test]
    fn marker_masks_paths_agree_with_the_reference() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480");
        let rig = OmniRig::load(&dir.join("rig.toml")).unwrap();
        let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
        let n = lut.width_px() * lut.height_px();
        let rgb = frame(n);
        let (mut red_ref, mut green_ref) = (vec![0u8; n], vec![0u8; n]);
        marker_masks_into(&lut, &rgb, &mut red_ref, &mut green_ref);
        let masks = MarkerMasks::new(&lut);
        let (mut red, mut green) = (vec![0u8; n], vec![0u8; n]);
        let seen = masks.write_floor_pixels(&rgb, &mut red, &mut green);
        let (mut red_p, mut green_p) = (vec![0u8; n], vec![0u8; n]);
        let seen_p = write_runs(&masks.runs, &rgb, &mut red_p, &mut green_p);
        assert!(
            red == red_ref && green == green_ref,
            "dispatched masks differ"
        );
        assert!(
            red_p == red_ref && green_p == green_ref,
            "portable masks differ"
        );
        let count = |m: &[u8]| m.iter().filter(|&&v| v == 255).count();
        assert!(count(&red_ref) > 1000 && count(&green_ref) > 1000);
        assert_eq!(seen, seen_p);
        assert!(seen.both_seen());
    }
}
