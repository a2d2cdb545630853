//! Free-floor segmentation (SPEC §3, thesis §3.1): a floor similarity P ∈ [0, 1] per pixel of
//! the mirror annulus and the binary floor image P ≥ 0.7.
//!
//! Three appearance experts, each a pair of fixed-size floor / non-floor histograms, are fused
//! by naive Bayes into the log-odds of "floor": chromaticity (r, g) = (R, G)/(R+G+B) (invariant
//! to exposure and shading), intensity R+G+B, and texture, the local gradient magnitude (carpet
//! speckle, grout and grain against flat paint). The log-odds are averaged over a small window
//! (the experts are per pixel, surfaces are not) and squashed into P.
//!
//! There is no depth camera, so the sonar seeds the models: the floor model learns from the
//! strip ahead that the sonar reports free ([`FloorSeed::free_ahead_m`]) and from every beam's
//! axis up to its echo ([`FloorSeed::sonar_range_m`]); the non-floor model from the pixels above
//! the horizon and those the previous frame called confidently not floor. Both forget
//! exponentially (the thesis' floor model "requires an update on a regular basis", §6.5.3), so
//! a new floor texture is absorbed within a few seconds of driving over it.
//!
//! The sonar is also a prior: a pixel the ring says is free (inside a beam cone nearer than its
//! echo, or between two cones both free that far) gets +2 nats of log-odds
//! ([`SegmentParams::sonar_free_logit`]). Appearance alone cannot tell the office's light-grey
//! tiles from its light-grey walls (their log-odds sit near 0); a confidently non-floor
//! appearance (a few nats per expert: a box of another colour, a low obstacle the sonar misses)
//! stays non-floor. On `tests/segment.rs` the prior takes the front dmin read from the segmented
//! masks within max(0.1 m, 10 %) of the truth from 91.4 % to 98.1 % of the frames (held-out
//! floors 90.0 → 96.7 %) and the mean IoU from 0.970 to 0.978 (0.908 → 0.917), at no measurable
//! cost in time.
//!
//! The experts classify a grid of nodes every [`GRID_STEP_PX`] = 2 px, a quarter of the pixels:
//! the histograms are estimated as well from a quarter of the samples and the log-odds are
//! window-averaged anyway. Each floor pixel interpolates its window sum bilinearly from its four
//! nodes (integer arithmetic), so the boundary is not blocky. The grid is ≈ 3× faster than
//! per-pixel experts, for a mean IoU of 0.9699 instead of 0.9721 (held out 0.9078 instead of
//! 0.9114; both without the prior). Only nodes whose result is read get log-odds: of the
//! shipped rig's 42 116 nodes, the 20 277 below the horizon and the 991 above it within
//! smoothing reach of a floor pixel; the other 20 848 only feed the non-floor histograms, one
//! in four (`HORIZON_STEP_NODES`). A frame takes 0.48–0.57 ms (release, `benches/perception.rs`
//! on 30 recorded frames), bound as much by reading the 0.9 MB frame as by the table lookups;
//! software prefetching gains nothing.
//!
//! [`Segmenter::new`] allocates every table and buffer; [`Segmenter::process`] allocates
//! nothing.

use thiserror::Error;

use crate::omni::lut::flags;
use crate::omni::OmniLut;
use crate::robot::params::SONAR_MOUNTS;

/// Transducers on the P3-DX ring.
pub const SONARS: usize = 16;

/// Chromaticity bins per axis: 1/32 = 0.031 in r or g. The darkest/most similar pair the
/// shipped worlds hold (a brown box on wood, r = 0.50 vs 0.45) lands two bins apart.
pub const CHROMA_BINS: usize = 32;
/// Intensity bins over R+G+B ∈ 0..=765: 6 sum levels (2 grey levels) each.
pub const INTENSITY_BINS: usize = 128;
/// Texture bins, logarithmic in the gradient magnitude (see [`texture_bin`]).
pub const TEXTURE_BINS: usize = 8;

const N_CHROMA: usize = CHROMA_BINS * CHROMA_BINS;

/// Fixed point of the log-odds: 1/32 nat.
const LOGIT_ONE: f32 = 32.0;
/// Sigmoid table over the averaged log-odds: ±12 nats in 1/32 nat steps.
const SIGMOID_HALF: i32 = 12 * 32;

#[derive(Debug, Clone, PartialEq)]
pub struct SegmentParams {
    /// Floor threshold on P (the thesis' 0.7).
    pub floor_threshold: f32,
    /// Seed strip in the robot frame: x from `seed_min_x_m` to
    /// min(`free_ahead_m` − `seed_margin_m`, `seed_max_x_m`), |y| ≤ `seed_half_width_m`.
    pub seed_min_x_m: f32,
    pub seed_max_x_m: f32,
    pub seed_half_width_m: f32,
    pub seed_margin_m: f32,
    /// Every sonar beam seeds too: pixels within ±`sonar_seed_half_angle_rad` of the beam
    /// axis nearer to the transducer than its echo − `seed_margin_m`, and nearer than
    /// `sonar_seed_max_m` (the beam is 30° wide, so its axis ±10° is free up to the echo
    /// whatever part of the cone returned it).
    pub sonar_seed_half_angle_rad: f32,
    pub sonar_seed_max_m: f32,
    /// The sonar's free space as a prior: a floor pixel within ±`sonar_free_half_angle_rad`
    /// of a beam axis (the cone is 30° wide and its echo is the nearest surface in it),
    /// nearer to the transducer than its echo − `sonar_free_margin_m` and than
    /// `sonar_free_max_m`, gets `sonar_free_logit` nats added to its log-odds of floor.
    /// Appearance alone cannot tell a light-grey tile from a light-grey wall; where the
    /// sonar says nothing stands, only a confidently non-floor appearance stays non-floor.
    /// The cones leave gaps (between the ±50° and ±90° beams, and between the mounts near
    /// the body): a floor pixel within `sonar_free_max_m` of the robot centre in no cone
    /// is free when both cones flanking it are free to beyond its distance from their
    /// mounts (an obstacle hiding in the gap would have to be narrower than the gap).
    /// The margin only has to cover the range noise (nothing nearer than the echo is in
    /// the cone), not the seed's safety margin: the prior is evidence, not training data.
    pub sonar_free_half_angle_rad: f32,
    pub sonar_free_margin_m: f32,
    pub sonar_free_max_m: f32,
    pub sonar_free_logit: f32,
    /// Per-frame forgetting factors: model ← (1 − α)·model + α·frame histogram.
    pub floor_forgetting: f32,
    pub non_floor_forgetting: f32,
    /// Forgetting of the long-term floor memory (the floors driven over in the last
    /// minute or so), and its share of the floor likelihood.
    pub floor_memory_forgetting: f32,
    pub floor_memory_share: f32,
    /// Pixels with P below this feed the non-floor model of the next frame.
    pub obstacle_confidence: f32,
    /// Share of the non-floor likelihood given to "anything" (a uniform histogram), so a
    /// colour seen in neither model counts as an obstacle.
    pub non_floor_uniform: f32,
    /// Same for the floor model (keeps every log ratio finite).
    pub floor_uniform: f32,
    /// Per-expert bound on |log likelihood ratio|, nats.
    pub max_expert_logit: f32,
    /// Weights of the chroma, intensity and texture experts in the naive-Bayes sum.
    pub expert_weights: [f32; 3],
    /// Half-size of the square window the log-odds are averaged over, pixels; on the node
    /// grid the radius is ⌈this/2⌉ nodes (2 → 3×3 nodes spanning 5×5 pixels).
    pub smoothing_radius_px: usize,
    /// Prior log-odds of floor added to the averaged sum, nats.
    pub prior_logit: f32,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            floor_threshold: 0.7,
            // The body mask ends at 0.26 m range; the front bumper at 0.21 m.
            seed_min_x_m: 0.3,
            seed_max_x_m: 1.2,
            // The robot is 0.425 m wide: the strip it is about to drive over.
            seed_half_width_m: 0.3,
            seed_margin_m: 0.15,
            sonar_seed_half_angle_rad: 10f32.to_radians(),
            sonar_seed_max_m: 2.0,
            sonar_free_half_angle_rad: 15f32.to_radians(),
            sonar_free_margin_m: 0.05,
            sonar_free_max_m: 3.0,
            sonar_free_logit: 2.0,
            // 1/0.1 = 10 frames, 0.7 s at 15 fps: a new floor is absorbed within a second.
            floor_forgetting: 0.1,
            non_floor_forgetting: 0.2,
            // 1/0.002 = 500 frames, 33 s at 15 fps: the carpet of the room just left is
            // still floor when seen through its door from the corridor.
            floor_memory_forgetting: 0.002,
            floor_memory_share: 0.3,
            obstacle_confidence: 0.1,
            non_floor_uniform: 0.2,
            floor_uniform: 0.01,
            max_expert_logit: 4.0,
            expert_weights: [1.0, 1.0, 1.0],
            smoothing_radius_px: 2,
            prior_logit: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SegmentError {
    #[error("{name} = {value}: {allowed}")]
    Param {
        name: &'static str,
        value: f32,
        allowed: &'static str,
    },
    #[error("{name} holds {got} bytes; the {width}×{height} LUT needs {expected}")]
    BufferSize {
        name: &'static str,
        expected: usize,
        got: usize,
        width: usize,
        height: usize,
    },
}

/// What the sonar says about the strip in front of the robot this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorSeed {
    /// Distance from the robot origin along +x that is free of obstacles (m); 0 when the
    /// front is blocked (then the floor model is not updated this frame).
    pub free_ahead_m: f32,
    /// Echo range of each transducer, from its mount (m); +∞ when it heard nothing.
    pub sonar_range_m: [f32; SONARS],
}

impl FloorSeed {
    /// A seed from the front strip only (the other beams heard nothing usable).
    pub fn ahead_only(free_ahead_m: f32) -> Self {
        Self {
            free_ahead_m,
            sonar_range_m: [0.0; SONARS],
        }
    }
}

/// The output: the binary floor image (255 floor, 0 not) and, when asked for, the
/// similarity P·255; full frame size, row-major; pixels outside the LUT's floor set are 0.
#[derive(Debug, Clone)]
pub struct Segmentation {
    pub width_px: usize,
    pub height_px: usize,
    pub similarity: Vec<u8>,
    pub floor_mask: Vec<u8>,
}

impl Segmentation {
    /// Both images.
    pub fn new(width_px: usize, height_px: usize) -> Self {
        Self {
            similarity: vec![0; width_px * height_px],
            ..Self::mask_only(width_px, height_px)
        }
    }

    /// The floor mask alone (`similarity` empty): what the run-time pipeline needs, one
    /// table lookup and one store a floor pixel less.
    pub fn mask_only(width_px: usize, height_px: usize) -> Self {
        Self {
            width_px,
            height_px,
            similarity: Vec::new(),
            floor_mask: vec![0; width_px * height_px],
        }
    }
}

/// Feature codes of one pixel.
#[derive(Debug, Clone, Copy, Default)]
struct Code {
    chroma: u16,
    intensity: u8,
    texture: u8,
}

/// One appearance expert: floor and non-floor histograms (normalised, sum 1), the frame
/// accumulators and the log-ratio table.
#[derive(Debug, Clone)]
struct Expert {
    floor: Vec<f32>,
    floor_memory: Vec<f32>,
    non_floor: Vec<f32>,
    frame_floor: Vec<u32>,
    frame_horizon: Vec<u32>,
    frame_obstacle: Vec<u32>,
    /// Log likelihood ratio per bin, 1/32 nat.
    logit: Vec<i16>,
    /// Bins the floor holds now or in memory (≥ 1/4 of a uniform share) or this frame's
    /// seed holds: never fed to the non-floor model as "confident obstacle", so a floor
    /// that is momentarily misread (no seed while blocked, a sudden change) cannot teach
    /// the non-floor model its own colours.
    floorish: Vec<bool>,
    scratch_floor: Vec<f32>,
    scratch_non_floor: Vec<f32>,
    initialised_floor: bool,
    initialised_non_floor: bool,
}

impl Expert {
    fn new(bins: usize) -> Self {
        Self {
            floor: vec![0.0; bins],
            floor_memory: vec![0.0; bins],
            non_floor: vec![0.0; bins],
            frame_floor: vec![0; bins],
            frame_horizon: vec![0; bins],
            frame_obstacle: vec![0; bins],
            logit: vec![0; bins],
            floorish: vec![false; bins],
            scratch_floor: vec![0.0; bins],
            scratch_non_floor: vec![0.0; bins],
            initialised_floor: false,
            initialised_non_floor: false,
        }
    }

    fn clear_frame(&mut self) {
        self.frame_floor.fill(0);
        self.frame_horizon.fill(0);
    }

    /// Blends this frame's counts into the models and rebuilds the log-ratio table.
    /// `blur` smooths a histogram into the scratch buffer (the bins' neighbourhood).
    fn update(&mut self, p: &SegmentParams, blur: impl Fn(&[f32], &mut [f32])) {
        let floor_total: u32 = self.frame_floor.iter().sum();
        if floor_total > 0 {
            let a = if self.initialised_floor {
                p.floor_forgetting
            } else {
                1.0
            };
            let am = if self.initialised_floor {
                p.floor_memory_forgetting
            } else {
                1.0
            };
            let k = 1.0 / floor_total as f32;
            for ((m, l), &c) in self
                .floor
                .iter_mut()
                .zip(self.floor_memory.iter_mut())
                .zip(&self.frame_floor)
            {
                *m = (1.0 - a) * *m + a * k * c as f32;
                *l = (1.0 - am) * *l + am * k * c as f32;
            }
            self.initialised_floor = true;
        }
        let horizon_total: u32 = self.frame_horizon.iter().sum();
        let obstacle_total: u32 = self.frame_obstacle.iter().sum();
        if horizon_total + obstacle_total > 0 {
            let a = if self.initialised_non_floor {
                p.non_floor_forgetting
            } else {
                1.0
            };
            // Horizon and obstacle pixels share the frame's weight equally when both exist:
            // the horizon ring alone is ~90k pixels and would drown a small box.
            let (wh, wo) = match (horizon_total > 0, obstacle_total > 0) {
                (true, true) => (0.5 / horizon_total as f32, 0.5 / obstacle_total as f32),
                (true, false) => (1.0 / horizon_total as f32, 0.0),
                _ => (0.0, 1.0 / obstacle_total as f32),
            };
            for ((m, &h), &o) in self
                .non_floor
                .iter_mut()
                .zip(&self.frame_horizon)
                .zip(&self.frame_obstacle)
            {
                *m = (1.0 - a) * *m + a * (wh * h as f32 + wo * o as f32);
            }
            self.initialised_non_floor = true;
        }
        self.frame_obstacle.fill(0);

        let n = self.floor.len() as f32;
        let share = p.floor_memory_share;
        for ((d, &f), &l) in self
            .scratch_non_floor
            .iter_mut()
            .zip(&self.floor)
            .zip(&self.floor_memory)
        {
            *d = (1.0 - share) * f + share * l;
        }
        blur(&self.scratch_non_floor, &mut self.scratch_floor);
        blur(&self.non_floor, &mut self.scratch_non_floor);
        let (uf, un) = (p.floor_uniform / n, p.non_floor_uniform / n);
        let max = p.max_expert_logit;
        for ((l, &f), &nf) in self
            .logit
            .iter_mut()
            .zip(&self.scratch_floor)
            .zip(&self.scratch_non_floor)
        {
            let pf = (1.0 - p.floor_uniform) * f + uf;
            let pn = (1.0 - p.non_floor_uniform) * nf + un;
            *l = ((pf / pn).ln().clamp(-max, max) * LOGIT_ONE).round() as i16;
        }
        let quarter = 0.25 / n;
        for (((fl, &f), &m), &c) in self
            .floorish
            .iter_mut()
            .zip(&self.floor)
            .zip(&self.floor_memory)
            .zip(&self.frame_floor)
        {
            *fl = c > 0 || f > quarter || m > quarter;
        }
    }
}

/// 1-D [1 2 1]/4 smoothing with reflected ends.
fn blur_1d(src: &[f32], dst: &mut [f32]) {
    let n = src.len();
    for i in 0..n {
        let a = src[i.saturating_sub(1)];
        let c = src[(i + 1).min(n - 1)];
        dst[i] = 0.25 * a + 0.5 * src[i] + 0.25 * c;
    }
}

/// 2-D [1 2 1]ᵀ[1 2 1]/16 smoothing of a CHROMA_BINS² histogram (clamped edges).
fn blur_chroma(src: &[f32], dst: &mut [f32]) {
    let b = CHROMA_BINS;
    let at = |r: usize, g: usize| src[r * b + g];
    for r in 0..b {
        let (r0, r2) = (r.saturating_sub(1), (r + 1).min(b - 1));
        for g in 0..b {
            let (g0, g2) = (g.saturating_sub(1), (g + 1).min(b - 1));
            let row = |rr| 0.25 * at(rr, g0) + 0.5 * at(rr, g) + 0.25 * at(rr, g2);
            dst[r * b + g] = 0.25 * row(r0) + 0.5 * row(r) + 0.25 * row(r2);
        }
    }
}

/// Texture bin of a gradient magnitude |∂x S| + |∂y S| of the channel sum S (central
/// differences): bin 0 below 8 (flat paint under σ = 2 sensor noise measures ≈ 8), then one
/// bin per octave, 7 from 512 up.
pub fn texture_bin(gradient: u32) -> u8 {
    if gradient < 8 {
        0
    } else {
        ((32 - (gradient >> 3).leading_zeros()) as u8).min(TEXTURE_BINS as u8 - 1)
    }
}

/// Per channel sum R+G+B (0..=765, padded to a power of two so that a masked index needs
/// no bounds check): the chromaticity reciprocal `CHROMA_BINS · 2¹⁶ / (sum + 1)` rounded up
/// and the intensity bin.
#[derive(Debug, Clone, Copy, Default)]
struct SumCode {
    reciprocal: u32,
    intensity: u8,
}
const SUM_TABLE: usize = 1024;
/// Texture bin per gradient |∂x S| + |∂y S| ≤ 2·765, padded to a power of two.
const GRADIENT_TABLE: usize = 2048;

/// The lookup tables of [`CodeTables::code`], borrowed for one frame.
struct CodeTables<'a> {
    sum: &'a [SumCode; SUM_TABLE],
    texture: &'a [u8; GRADIENT_TABLE],
    /// Bytes per image row.
    stride: usize,
}

impl CodeTables<'_> {
    /// Codes of the pixel at row-major index `pixel`, which has all four neighbours
    /// (the node set holds no border pixel). The three rows are taken as fixed-size
    /// arrays, so one bounds check each covers every byte read, and the table indices are
    /// masked to the tables' power-of-two sizes (a no-op on their ranges) so that the
    /// lookups need none: this loop runs for every node, ≈ 42 000 a frame.
    #[inline(always)]
    fn code(&self, rgb: &[u8], pixel: usize) -> Code {
        let o = 3 * pixel;
        let up: &[u8; 3] = rgb[o - self.stride..o - self.stride + 3]
            .try_into()
            .expect("3 bytes");
        let mid: &[u8; 9] = rgb[o - 3..o + 6].try_into().expect("9 bytes");
        let down: &[u8; 3] = rgb[o + self.stride..o + self.stride + 3]
            .try_into()
            .expect("3 bytes");
        let s3 = |p: &[u8]| p[0] as i32 + p[1] as i32 + p[2] as i32;
        let (r, g, b) = (mid[3] as u32, mid[4] as u32, mid[5] as u32);
        let sc = self.sum[(r + g + b) as usize & (SUM_TABLE - 1)];
        let rb = ((r * sc.reciprocal) >> 16).min(CHROMA_BINS as u32 - 1);
        let gb = ((g * sc.reciprocal) >> 16).min(CHROMA_BINS as u32 - 1);
        let gx = (s3(&mid[6..9]) - s3(&mid[0..3])).unsigned_abs();
        let gy = (s3(down) - s3(up)).unsigned_abs();
        Code {
            chroma: (rb as usize * CHROMA_BINS + gb as usize) as u16,
            intensity: sc.intensity,
            texture: self.texture[(gx + gy) as usize & (GRADIENT_TABLE - 1)],
        }
    }
}

/// A histogram as the fixed-size array its expert sized it to.
fn histogram<const N: usize>(bins: &mut [u32]) -> &mut [u32; N] {
    bins.try_into().expect("histogram sized in Expert::new")
}

/// Adds one code to the three histograms of a kind (horizon, seed or obstacle counts),
/// indices masked to the histograms' sizes (no-ops on the codes' ranges).
#[inline(always)]
fn count(
    c: Code,
    chroma: &mut [u32; N_CHROMA],
    intensity: &mut [u32; INTENSITY_BINS],
    texture: &mut [u32; TEXTURE_BINS],
) {
    chroma[c.chroma as usize & (N_CHROMA - 1)] += 1;
    intensity[c.intensity as usize & (INTENSITY_BINS - 1)] += 1;
    texture[c.texture as usize & (TEXTURE_BINS - 1)] += 1;
}

/// Spacing of the classification grid, px: node (gr, gc) samples pixel (2·gr, 2·gc).
pub const GRID_STEP_PX: usize = 2;
/// Above the horizon and away from the floor, where a node only feeds the non-floor
/// histograms, every `HORIZON_STEP_NODES`-th node in each direction (a 4-px grid) is
/// counted: ≈ 5 200 samples still fill the 1 024 + 128 + 8 bins; on `tests/segment.rs` the
/// mean IoU is the same to 4 digits as with every node counted, and the stage ≈ 100 µs
/// faster.
const HORIZON_STEP_NODES: usize = 2;

/// A node of the classification grid whose sample pixel the segmenter looks at: in the
/// mirror, outside the body mask, not on the image border.
#[derive(Debug, Clone, Copy)]
struct Node {
    /// Row-major index of the sample pixel in the image.
    pixel: u32,
    /// Row-major index in the node grid.
    node: u32,
}

/// A floor node in none of the sonar cones, free when both flanking cones are.
#[derive(Debug, Clone, Copy)]
struct GapNode {
    /// Position in `Segmenter::nodes`.
    pos: u32,
    sonars: [u8; 2],
    mount_distance_m: [f32; 2],
}

/// Columns `lo..=hi` of one node-grid row.
#[derive(Debug, Clone, Copy)]
struct NodeRun {
    row: u32,
    lo: u32,
    hi: u32,
}

/// A run of floor pixels on one image row, `col_lo..=col_hi`.
#[derive(Debug, Clone, Copy)]
struct Span {
    row: u16,
    col_lo: u16,
    col_hi: u16,
}

/// The segmentation stage; see the module docs.
#[derive(Debug, Clone)]
pub struct Segmenter {
    params: SegmentParams,
    width_px: usize,
    height_px: usize,
    /// Node grid size: `width_px/2 + 1` × `height_px/2 + 1`, so the bilinear upsampling of
    /// the last pixel row/column reads a node (of log-odds 0) without a bounds branch.
    grid_w: usize,
    grid_h: usize,
    /// The nodes whose log-odds are needed: first the `floor_nodes` below the horizon
    /// (seeds and confident obstacles come from these), then the horizon nodes within the
    /// smoothing reach of a floor pixel. Raster order within each part.
    nodes: Vec<Node>,
    floor_nodes: usize,
    /// Sample pixels of the other horizon nodes: they only feed the non-floor histograms.
    horizon_pixels: Vec<u32>,
    /// The floor pixels (LUT floor set, off the image border) as row runs.
    floor_spans: Vec<Span>,
    floor_pixel_count: usize,
    /// Positions in `nodes` of the seed strip's candidates, sorted by floor x.
    seed_order: Vec<(u32, f32)>,
    /// Per transducer: positions in `nodes` inside its seed wedge, sorted by distance
    /// from the mount.
    sonar_order: Vec<Vec<(u32, f32)>>,
    /// Per transducer: positions in `nodes` inside its free-space prior wedge, sorted by
    /// distance from the mount; `sonar_free` marks this frame's free nodes (floor nodes
    /// only) and `sonar_free_bonus` is the prior in 1/32 nat.
    free_order: Vec<Vec<(u32, f32)>>,
    gap_nodes: Vec<GapNode>,
    sonar_free: Vec<bool>,
    sonar_free_bonus: i32,
    codes: Vec<Code>,
    chroma: Expert,
    intensity: Expert,
    texture: Expert,
    /// Chroma reciprocal and intensity bin per R+G+B, texture bin per gradient.
    sum_codes: Box<[SumCode; SUM_TABLE]>,
    texture_of_gradient: Box<[u8; GRADIENT_TABLE]>,
    /// Per-node log-odds (1/32 nat), node grid; 0 outside the node set.
    logit: Vec<i16>,
    /// Horizontal window sums of `logit`, then the full window sums.
    row_sums: Vec<i32>,
    window_sums: Vec<i32>,
    /// Where the full window sums are read (the four nodes around each floor pixel) and
    /// where the row sums they add up are needed.
    window_runs: Vec<NodeRun>,
    row_sum_runs: Vec<NodeRun>,
    /// Window radius in nodes: ⌈`smoothing_radius_px` / 2⌉, and the node count of a window.
    radius_nodes: usize,
    window_nodes: i32,
    /// Per image row: the vertical node-pair sums of the window sums, then the
    /// interpolated sum of every pixel (step 7 scratch).
    column_sums: Vec<i32>,
    pixel_sums: Vec<i32>,
    /// Smallest 4 × window sum whose P reaches the floor threshold.
    floor_sum: i32,
    /// P·255 indexed by 4 × the window *sum* of log-odds plus `window_sum_limit` (4 × a
    /// window sum is what the bilinear upsampling at half-node offsets produces without a
    /// division): the mean, prior and clamp folded in.
    sigmoid_of_sum: Vec<u8>,
    window_sum_limit: i32,
    obstacle_u8: u8,
}

impl Segmenter {
    /// Builds the node set, the tables and every buffer from the LUT; the only allocating
    /// step.
    pub fn new(lut: &OmniLut, params: SegmentParams) -> Result<Self, SegmentError> {
        let check = |name, value: f32, ok: bool, allowed| {
            if ok {
                Ok(())
            } else {
                Err(SegmentError::Param {
                    name,
                    value,
                    allowed,
                })
            }
        };
        let unit = |v: f32| v.is_finite() && v > 0.0 && v <= 1.0;
        check(
            "floor_threshold",
            params.floor_threshold,
            params.floor_threshold > 0.0 && params.floor_threshold < 1.0,
            "must lie in (0, 1)",
        )?;
        check(
            "floor_forgetting",
            params.floor_forgetting,
            unit(params.floor_forgetting),
            "must lie in (0, 1]",
        )?;
        check(
            "non_floor_forgetting",
            params.non_floor_forgetting,
            unit(params.non_floor_forgetting),
            "must lie in (0, 1]",
        )?;
        check(
            "non_floor_uniform",
            params.non_floor_uniform,
            unit(params.non_floor_uniform),
            "must lie in (0, 1]",
        )?;
        check(
            "floor_uniform",
            params.floor_uniform,
            unit(params.floor_uniform),
            "must lie in (0, 1]",
        )?;
        check(
            "max_expert_logit",
            params.max_expert_logit,
            params.max_expert_logit.is_finite() && params.max_expert_logit > 0.0,
            "must be a positive number of nats",
        )?;
        check(
            "seed_half_width_m",
            params.seed_half_width_m,
            params.seed_half_width_m.is_finite() && params.seed_half_width_m > 0.0,
            "must be a positive number of metres",
        )?;
        let non_negative = |v: f32| v.is_finite() && v >= 0.0;
        check(
            "sonar_free_logit",
            params.sonar_free_logit,
            non_negative(params.sonar_free_logit),
            "must be a non-negative number of nats (0 switches the sonar prior off)",
        )?;
        check(
            "sonar_free_margin_m",
            params.sonar_free_margin_m,
            non_negative(params.sonar_free_margin_m),
            "must be a non-negative number of metres",
        )?;
        check(
            "sonar_free_max_m",
            params.sonar_free_max_m,
            non_negative(params.sonar_free_max_m),
            "must be a non-negative number of metres",
        )?;
        check(
            "sonar_free_half_angle_rad",
            params.sonar_free_half_angle_rad,
            non_negative(params.sonar_free_half_angle_rad)
                && params.sonar_free_half_angle_rad <= std::f32::consts::PI,
            "must lie in [0, π]",
        )?;
        check(
            "smoothing_radius_px",
            params.smoothing_radius_px as f32,
            params.smoothing_radius_px <= 8,
            "must be 0..=8",
        )?;

        let (w, h) = (lut.width_px(), lut.height_px());
        // A pixel the segmenter can code: in the mirror, not body, and with both
        // neighbours in each direction (central differences).
        let codable = |row: usize, col: usize| {
            let fl = lut.flags()[row * w + col];
            fl & flags::IN_MIRROR != 0
                && fl & flags::BODY == 0
                && row > 0
                && col > 0
                && row + 1 < h
                && col + 1 < w
        };
        let (grid_w, grid_h) = (w / GRID_STEP_PX + 1, h / GRID_STEP_PX + 1);
        let mut floor_spans = Vec::new();
        let mut floor_pixel_count = 0;
        for row in 0..h {
            let mut col = 0;
            while col < w {
                let is_floor =
                    |c: usize| codable(row, c) && lut.flags()[row * w + c] & flags::FLOOR != 0;
                if !is_floor(col) {
                    col += 1;
                    continue;
                }
                let lo = col;
                while col + 1 < w && is_floor(col + 1) {
                    col += 1;
                }
                floor_spans.push(Span {
                    row: row as u16,
                    col_lo: lo as u16,
                    col_hi: col as u16,
                });
                floor_pixel_count += col + 1 - lo;
                col += 1;
            }
        }
        // Where the log-odds are needed: the full window sums at the four nodes around
        // every floor pixel (step 7; the nodes below the horizon are floor pixels, so step
        // 6 reads a subset), the row sums within the window radius of those rows, and the
        // log-odds within the radius of those row sums' columns. The other ≈ 50 % of the
        // nodes (20 848 of 42 116 on the shipped rig), above the horizon and farther than
        // that from any floor pixel, only feed the non-floor histograms (a quarter of them,
        // see HORIZON_STEP_NODES); their log-odds would never be read.
        let radius_nodes = params.smoothing_radius_px.div_ceil(GRID_STEP_PX);
        let mut window_range: Vec<Option<(usize, usize)>> = vec![None; grid_h];
        let widen = |r: &mut Option<(usize, usize)>, lo: usize, hi: usize| {
            *r = Some(r.map_or((lo, hi), |(a, b)| (a.min(lo), b.max(hi))));
        };
        for span in &floor_spans {
            let row = span.row as usize;
            let (lo, hi) = (span.col_lo as usize >> 1, (span.col_hi as usize + 1) >> 1);
            widen(&mut window_range[row >> 1], lo, hi);
            widen(&mut window_range[(row + 1) >> 1], lo, hi);
        }
        let mut row_sum_range: Vec<Option<(usize, usize)>> = vec![None; grid_h];
        for (gr, range) in window_range.iter().enumerate() {
            if let Some((lo, hi)) = *range {
                let rows = gr.saturating_sub(radius_nodes)..=(gr + radius_nodes).min(grid_h - 1);
                for rr in rows {
                    widen(&mut row_sum_range[rr], lo, hi);
                }
            }
        }
        let runs = |ranges: &[Option<(usize, usize)>]| -> Vec<NodeRun> {
            ranges
                .iter()
                .enumerate()
                .filter_map(|(row, r)| {
                    r.map(|(lo, hi)| NodeRun {
                        row: row as u32,
                        lo: lo as u32,
                        hi: hi as u32,
                    })
                })
                .collect()
        };
        let window_runs = runs(&window_range);
        let row_sum_runs = runs(&row_sum_range);
        let logit_needed = |gr: usize, gc: usize| {
            row_sum_range[gr]
                .is_some_and(|(lo, hi)| gc + radius_nodes >= lo && gc <= hi + radius_nodes)
        };

        let mut floor_nodes = Vec::new();
        let mut edge_nodes = Vec::new();
        let mut horizon_pixels = Vec::new();
        let mut seed_order = Vec::new();
        let mut sonar_order: Vec<Vec<(u32, f32)>> = vec![Vec::new(); SONARS];
        let mut free_order: Vec<Vec<(u32, f32)>> = vec![Vec::new(); SONARS];
        let mut gap_nodes = Vec::new();
        for gr in 0..grid_h {
            for gc in 0..grid_w {
                let (row, col) = (GRID_STEP_PX * gr, GRID_STEP_PX * gc);
                if row >= h || col >= w || !codable(row, col) {
                    continue;
                }
                let i = row * w + col;
                let node = Node {
                    pixel: i as u32,
                    node: (gr * grid_w + gc) as u32,
                };
                if lut.flags()[i] & flags::FLOOR == 0 {
                    if logit_needed(gr, gc) {
                        edge_nodes.push(node);
                    } else if gr % HORIZON_STEP_NODES == 0 && gc % HORIZON_STEP_NODES == 0 {
                        horizon_pixels.push(i as u32);
                    }
                    continue;
                }
                let [x, y] = lut.floor_xy_m()[i];
                if x >= params.seed_min_x_m && y.abs() <= params.seed_half_width_m {
                    seed_order.push((floor_nodes.len() as u32, x));
                }
                let seedable = lut.range_m()[i] >= params.seed_min_x_m;
                // Per transducer: angle off its axis and distance from its mount.
                let mut cone = [(0f32, 0f32); SONARS];
                let mut in_any_cone = false;
                for (k, m) in SONAR_MOUNTS.iter().enumerate() {
                    let (dx, dy) = (x - m.x_m as f32, y - m.y_m as f32);
                    let d = dx.hypot(dy);
                    let off =
                        crate::geom::wrap_angle(dy.atan2(dx) as f64 - m.heading_rad()).abs() as f32;
                    let pos = floor_nodes.len() as u32;
                    if seedable
                        && off <= params.sonar_seed_half_angle_rad
                        && d <= params.sonar_seed_max_m
                    {
                        sonar_order[k].push((pos, d));
                    }
                    let in_cone =
                        off <= params.sonar_free_half_angle_rad && d <= params.sonar_free_max_m;
                    if in_cone {
                        free_order[k].push((pos, d));
                    }
                    cone[k] = (off, d);
                    in_any_cone |= in_cone;
                }
                if !in_any_cone && lut.range_m()[i] <= params.sonar_free_max_m {
                    // The nearest cone and the nearer of its two ring neighbours.
                    let by_off = |k: &usize| cone[*k].0;
                    let a = (0..SONARS).min_by(|x, y| by_off(x).total_cmp(&by_off(y)));
                    let a = a.expect("16 transducers");
                    let (l, r) = ((a + SONARS - 1) % SONARS, (a + 1) % SONARS);
                    let b = if cone[l].0 <= cone[r].0 { l } else { r };
                    gap_nodes.push(GapNode {
                        pos: floor_nodes.len() as u32,
                        sonars: [a as u8, b as u8],
                        mount_distance_m: [cone[a].1, cone[b].1],
                    });
                }
                floor_nodes.push(node);
            }
        }
        seed_order.sort_by(|a, b| a.1.total_cmp(&b.1));
        for list in sonar_order.iter_mut().chain(&mut free_order) {
            list.sort_by(|a, b| a.1.total_cmp(&b.1));
        }
        let n_floor_nodes = floor_nodes.len();
        let mut nodes = floor_nodes;
        nodes.extend_from_slice(&edge_nodes);
        let mut sum_codes = Box::new([SumCode::default(); SUM_TABLE]);
        for (s, c) in sum_codes.iter_mut().enumerate().take(766) {
            *c = SumCode {
                reciprocal: ((CHROMA_BINS as u64) << 16).div_ceil(s as u64 + 1) as u32,
                intensity: (s * INTENSITY_BINS / 766) as u8,
            };
        }
        let mut texture_of_gradient = Box::new([0u8; GRADIENT_TABLE]);
        for (g, t) in texture_of_gradient.iter_mut().enumerate() {
            *t = texture_bin(g as u32);
        }
        // Beyond ±limit the mean is past the sigmoid table's clamp whatever the prior, so
        // clamping the sum there changes nothing.
        let window_nodes = ((2 * radius_nodes + 1) * (2 * radius_nodes + 1)) as i32;
        let window = 4 * window_nodes;
        let prior = (params.prior_logit * LOGIT_ONE).round() as i32;
        let window_sum_limit = (2 * SIGMOID_HALF + prior.abs() + 1) * window;
        let sigmoid_of_sum: Vec<u8> = (-window_sum_limit..=window_sum_limit)
            .map(|acc| {
                let mean = acc / window + prior;
                let l = mean.clamp(-SIGMOID_HALF, SIGMOID_HALF) as f32 / LOGIT_ONE;
                (255.0 / (1.0 + (-l).exp())).round() as u8
            })
            .collect();
        let floor_threshold_u8 = (params.floor_threshold * 255.0).ceil() as u8;
        let floor_sum = (-window_sum_limit..=window_sum_limit)
            .zip(&sigmoid_of_sum)
            .find(|&(_, &p)| p >= floor_threshold_u8)
            .map_or(window_sum_limit + 1, |(v, _)| v);
        let obstacle_u8 = (params.obstacle_confidence * 255.0).floor() as u8;
        let n_nodes = nodes.len();
        Ok(Self {
            width_px: w,
            height_px: h,
            grid_w,
            grid_h,
            nodes,
            floor_nodes: n_floor_nodes,
            horizon_pixels,
            floor_spans,
            floor_pixel_count,
            seed_order,
            sonar_order,
            free_order,
            gap_nodes,
            sonar_free: vec![false; n_floor_nodes],
            sonar_free_bonus: (params.sonar_free_logit * LOGIT_ONE).round() as i32,
            codes: vec![Code::default(); n_nodes],
            chroma: Expert::new(N_CHROMA),
            intensity: Expert::new(INTENSITY_BINS),
            texture: Expert::new(TEXTURE_BINS),
            sum_codes,
            texture_of_gradient,
            logit: vec![0; grid_w * grid_h],
            row_sums: vec![0; grid_w * grid_h],
            window_sums: vec![0; grid_w * grid_h],
            window_runs,
            row_sum_runs,
            radius_nodes,
            window_nodes,
            column_sums: vec![0; grid_w],
            pixel_sums: vec![0; 2 * grid_w],
            floor_sum,
            sigmoid_of_sum,
            window_sum_limit,
            obstacle_u8,
            params,
        })
    }

    pub fn params(&self) -> &SegmentParams {
        &self.params
    }

    /// Number of grid nodes classified per frame (the mirror annulus without the body,
    /// sampled every [`GRID_STEP_PX`] pixels in each direction).
    pub fn node_count(&self) -> usize {
        self.nodes.len() + self.horizon_pixels.len()
    }

    /// Number of floor pixels whose similarity is written per frame.
    pub fn floor_pixel_count(&self) -> usize {
        self.floor_pixel_count
    }

    /// Forgets every appearance model, the floor memory included.
    pub fn reset(&mut self) {
        for e in [&mut self.chroma, &mut self.intensity, &mut self.texture] {
            e.initialised_floor = false;
            e.initialised_non_floor = false;
            e.frame_obstacle.fill(0);
        }
    }

    /// Segments one RGB8 frame (row-major, 3·width·height bytes) into `out`. Allocates
    /// nothing.
    /// Marks in `read` (one flag per pixel) every pixel [`Self::process`] reads: each
    /// node's and horizon sample's pixel and its four neighbours (the texture gradient).
    pub fn mark_pixels_read(&self, read: &mut [bool]) {
        let w = self.width_px;
        let samples = self
            .nodes
            .iter()
            .map(|n| n.pixel as usize)
            .chain(self.horizon_pixels.iter().map(|&p| p as usize));
        for p in samples {
            for q in [p - w, p - 1, p, p + 1, p + w] {
                read[q] = true;
            }
        }
    }

    pub fn process(
        &mut self,
        rgb: &[u8],
        seed: &FloorSeed,
        out: &mut Segmentation,
    ) -> Result<(), SegmentError> {
        let (w, h) = (self.width_px, self.height_px);
        let n = w * h;
        let size_error = |name, expected, got| SegmentError::BufferSize {
            name,
            expected,
            got,
            width: w,
            height: h,
        };
        if rgb.len() != 3 * n {
            return Err(size_error("rgb", 3 * n, rgb.len()));
        }
        if out.floor_mask.len() != n {
            return Err(size_error("out.floor_mask", n, out.floor_mask.len()));
        }
        let with_similarity = !out.similarity.is_empty();
        if with_similarity && out.similarity.len() != n {
            return Err(size_error("out.similarity", n, out.similarity.len()));
        }

        // 1. Feature codes of the nodes, and the horizon nodes into the non-floor frame
        //    histograms.
        self.chroma.clear_frame();
        self.intensity.clear_frame();
        self.texture.clear_frame();
        let tables = CodeTables {
            sum: &self.sum_codes,
            texture: &self.texture_of_gradient,
            stride: 3 * w,
        };
        let (floor_nodes, edge_nodes) = self.nodes.split_at(self.floor_nodes);
        let (floor_codes, edge_codes) = self.codes.split_at_mut(self.floor_nodes);
        for (p, code) in floor_nodes.iter().zip(floor_codes.iter_mut()) {
            *code = tables.code(rgb, p.pixel as usize);
        }
        let (hc, hi, ht) = (
            histogram(&mut self.chroma.frame_horizon),
            histogram(&mut self.intensity.frame_horizon),
            histogram(&mut self.texture.frame_horizon),
        );
        for (p, code) in edge_nodes.iter().zip(edge_codes.iter_mut()) {
            let c = tables.code(rgb, p.pixel as usize);
            *code = c;
            count(c, hc, hi, ht);
        }
        for &pixel in &self.horizon_pixels {
            count(tables.code(rgb, pixel as usize), hc, hi, ht);
        }

        // 2. The sonar-verified seed strip into the floor frame histograms.
        let limit_m = (seed.free_ahead_m - self.params.seed_margin_m).min(self.params.seed_max_x_m);
        for &(pos, x) in &self.seed_order {
            if x > limit_m {
                break;
            }
            let c = self.codes[pos as usize];
            self.chroma.frame_floor[c.chroma as usize] += 1;
            self.intensity.frame_floor[c.intensity as usize] += 1;
            self.texture.frame_floor[c.texture as usize] += 1;
        }
        for (list, &range_m) in self.sonar_order.iter().zip(&seed.sonar_range_m) {
            let limit_m = range_m - self.params.seed_margin_m;
            for &(pos, d) in list {
                if d > limit_m {
                    break;
                }
                let c = self.codes[pos as usize];
                self.chroma.frame_floor[c.chroma as usize] += 1;
                self.intensity.frame_floor[c.intensity as usize] += 1;
                self.texture.frame_floor[c.texture as usize] += 1;
            }
        }

        // 3. Models and log-ratio tables.
        let p = &self.params;
        self.chroma.update(p, blur_chroma);
        self.intensity.update(p, blur_1d);
        self.texture.update(p, |s, d| d.copy_from_slice(s));

        // 4. Naive-Bayes fusion per node.
        let [wc, wi, wt] = p.expert_weights;
        // Weights in 1/16 so the sum stays integer.
        let (wc, wi, wt) = (
            (wc * 16.0).round() as i32,
            (wi * 16.0).round() as i32,
            (wt * 16.0).round() as i32,
        );
        // Node log-odds clamped so that 4 × any window sum stays inside the sigmoid table
        // (a mean beyond ±(2·SIGMOID_HALF + |prior|) is past its clamp anyway); with the
        // default weights |l| ≤ 3·4 nats = 384 never reaches it.
        let node_limit = self.window_sum_limit / (4 * self.window_nodes);
        let (lc, li, lt) = (
            &self.chroma.logit[..],
            &self.intensity.logit[..],
            &self.texture.logit[..],
        );
        self.sonar_free.fill(false);
        let margin_m = self.params.sonar_free_margin_m;
        for (list, &range_m) in self.free_order.iter().zip(&seed.sonar_range_m) {
            let limit_m = range_m - margin_m;
            for &(pos, d) in list {
                if d > limit_m {
                    break;
                }
                self.sonar_free[pos as usize] = true;
            }
        }
        for g in &self.gap_nodes {
            let free = |j: usize| {
                g.mount_distance_m[j] <= seed.sonar_range_m[g.sonars[j] as usize] - margin_m
            };
            if free(0) && free(1) {
                self.sonar_free[g.pos as usize] = true;
            }
        }
        let logit = &mut self.logit[..];
        let free = self
            .sonar_free
            .iter()
            .copied()
            .chain(std::iter::repeat(false));
        let bonus = self.sonar_free_bonus;
        for ((node, c), free) in self.nodes.iter().zip(&self.codes).zip(free) {
            let l = wc * lc[c.chroma as usize] as i32
                + wi * li[c.intensity as usize] as i32
                + wt * lt[c.texture as usize] as i32;
            let l = (l >> 4) + if free { bonus } else { 0 };
            logit[node.node as usize] = l.clamp(-node_limit, node_limit) as i16;
        }

        // 5. Window sums (separable box sums, clipped at the grid edge) where step 6 and 7
        //    read them: row sums, then column sums of those.
        let gw = self.grid_w;
        let r = self.radius_nodes;
        for run in &self.row_sum_runs {
            let (row, lo, hi) = (run.row as usize, run.lo as usize, run.hi as usize);
            let line = &self.logit[row * gw..(row + 1) * gw];
            let sums = &mut self.row_sums[row * gw..(row + 1) * gw];
            let mut acc: i32 = line[lo.saturating_sub(r)..=(lo + r).min(gw - 1)]
                .iter()
                .map(|&v| v as i32)
                .sum();
            sums[lo] = acc;
            for col in lo + 1..=hi {
                if col + r < gw {
                    acc += line[col + r] as i32;
                }
                if col > r {
                    acc -= line[col - r - 1] as i32;
                }
                sums[col] = acc;
            }
        }
        for run in &self.window_runs {
            let (row, lo, hi) = (run.row as usize, run.lo as usize, run.hi as usize);
            let dst = &mut self.window_sums[row * gw + lo..=row * gw + hi];
            let first = row.saturating_sub(r);
            dst.copy_from_slice(&self.row_sums[first * gw + lo..=first * gw + hi]);
            for rr in first + 1..=(row + r).min(self.grid_h - 1) {
                let src = &self.row_sums[rr * gw + lo..=rr * gw + hi];
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d += s;
                }
            }
        }

        // 6. Confident obstacles at the nodes below the horizon feed the next frame's
        //    non-floor model.
        let limit = self.window_sum_limit;
        for (node, c) in self.nodes[..self.floor_nodes].iter().zip(&self.codes) {
            let v = 4 * self.window_sums[node.node as usize];
            let s = self.sigmoid_of_sum[(v + limit) as usize];
            if s <= self.obstacle_u8 && !self.chroma.floorish[c.chroma as usize] {
                self.chroma.frame_obstacle[c.chroma as usize] += 1;
                self.intensity.frame_obstacle[c.intensity as usize] += 1;
                self.texture.frame_obstacle[c.texture as usize] += 1;
            }
        }

        // 7. Every floor pixel: the window sum interpolated bilinearly from the four
        //    surrounding nodes (pixel (row, col) lies at node (row/2, col/2); at odd rows
        //    or columns halfway between two), squashed into P. The vertical pair sums of a
        //    row go to `column_sums` first; an even column is then twice its node's pair
        //    sum, an odd one the sum of its two neighbours', both written into `pixel_sums`
        //    so that the mask (a compare of the sum itself against the smallest floor sum:
        //    the table is monotone, so this equals P ≥ threshold) vectorises and only the
        //    sigmoid lookup is per pixel. The pixels between spans (the spans are in
        //    row-major order) are zeroed as the loop passes them, so every output byte is
        //    written once.
        let floor_sum = self.floor_sum;
        let sigmoid = &self.sigmoid_of_sum[..];
        let mut written = 0;
        for span in &self.floor_spans {
            let row = span.row as usize;
            let start = row * w + span.col_lo as usize;
            if with_similarity {
                out.similarity[written..start].fill(0);
            }
            out.floor_mask[written..start].fill(0);
            written = row * w + span.col_hi as usize + 1;
            let top = &self.window_sums[(row >> 1) * gw..][..gw];
            let bottom = &self.window_sums[((row + 1) >> 1) * gw..][..gw];
            let (lo, hi) = (span.col_lo as usize, span.col_hi as usize);
            let (a0, a1) = (lo >> 1, (hi + 1) >> 1);
            let pairs = &mut self.column_sums[..=a1 - a0];
            for ((d, &t), &b) in pairs.iter_mut().zip(&top[a0..=a1]).zip(&bottom[a0..=a1]) {
                *d = t + b;
            }
            // Pixel sums from the even column at or below `lo` (index 0 = column 2·a0).
            let sums = &mut self.pixel_sums[..2 * (a1 - a0) + 1];
            for (k, pair) in sums.chunks_mut(2).enumerate() {
                pair[0] = 2 * self.column_sums[k];
                if let Some(odd) = pair.get_mut(1) {
                    *odd = self.column_sums[k] + self.column_sums[k + 1];
                }
            }
            let sums = &sums[lo - 2 * a0..=hi - 2 * a0];
            if with_similarity {
                let sim = &mut out.similarity[row * w + lo..=row * w + hi];
                for (s_out, &v) in sim.iter_mut().zip(sums) {
                    // In range by the node clamp of step 4: |v| ≤ window_sum_limit.
                    *s_out = sigmoid[(v + limit) as usize];
                }
            }
            let mask = &mut out.floor_mask[row * w + lo..=row * w + hi];
            for (m_out, &v) in mask.iter_mut().zip(sums) {
                *m_out = if v >= floor_sum { 255 } else { 0 };
            }
        }
        if with_similarity {
            out.similarity[written..].fill(0);
        }
        out.floor_mask[written..].fill(0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_bins_are_octaves() {
        assert_eq!(texture_bin(0), 0);
        assert_eq!(texture_bin(7), 0);
        assert_eq!(texture_bin(8), 1);
        assert_eq!(texture_bin(15), 1);
        assert_eq!(texture_bin(16), 2);
        assert_eq!(texture_bin(255), 5);
        assert_eq!(texture_bin(256), 6);
        assert_eq!(texture_bin(511), 6);
        assert_eq!(texture_bin(512), 7);
        assert_eq!(texture_bin(100_000), 7);
    }

    #[test]
    fn blurs_preserve_mass() {
        let mut h = vec![0.0f32; N_CHROMA];
        h[5 * CHROMA_BINS + 7] = 1.0;
        let mut d = vec![0.0f32; N_CHROMA];
        blur_chroma(&h, &mut d);
        let total: f32 = d.iter().sum();
        assert!((total - 1.0).abs() < 1e-6, "{total}");
        assert!((d[5 * CHROMA_BINS + 7] - 0.25).abs() < 1e-6);
        let h1 = [0.0, 0.0, 1.0, 0.0, 0.0];
        let mut d1 = [0.0; 5];
        blur_1d(&h1, &mut d1);
        assert_eq!(d1, [0.0, 0.25, 0.5, 0.25, 0.0]);
    }
}
