//! Door detection in the panorama (thesis App. E): HOG with 8 px cells over fixed-size
//! windows of the unwrapped omni image, a random forest saying "door" or "not door" per
//! window, and the thesis's sliding window: each window's probability is added up over the
//! panorama columns, the columns whose cumulative probability exceeds 0.7 are door regions,
//! one detection (with an azimuth) per region.
//!
//! - **Panorama**: the existing unwrap (`omni::Remap::panorama`), 720 × 112 px at 0.5° a
//!   pixel in both directions, elevations −41°…+15°: from the floor 0.52 m away (closer
//!   floor shows no door) to the mirror's rim; converted to grey (BT.601 weights).
//! - **Windows**: [`WINDOW_CELLS`] = 8 cells (64 px, 32°) wide over the full height,
//!   starting at every cell column (a 4° step, 90 windows round the circle, wrapping): a
//!   0.9 m door spans 32° at 1.6 m. HOG blocks are computed once per panorama and each
//!   window reads its 7 × 13 blocks: 3276 values.
//! - **Labels** ([`window_label`]): a window is a *door* when the centre of a door's
//!   opening lies within its azimuth span and that door is *detectable* from the pose: its
//!   centre 1.0–4.0 m away, in line of sight, seen at most 60° off the door's axis (the
//!   opening then looks at least half its width); *not a door* when no door seen from the
//!   pose (no wall between the robot and its centre or a post) has its centre in the span;
//!   the rest (a far, oblique or close door in the span) is *left out* of training and of
//!   the scores.
//! - **Cumulative probability** ([`cumulate`]): the thesis adds the windows' probabilities
//!   up and thresholds at 0.7 without saying how the sum is scaled; here every window adds
//!   its probability to the [`MASK_CELLS`] = 4 cells (16°) at its centre and a cell's sum
//!   is divided by the 4 windows adding to it, so 0.7 stays a probability. Over the centre
//!   cells only, because a window whose door lies at its edge sees half the door and is
//!   the least sure (on the development split, adding over all 8 cells found 0.70 of the
//!   doors, over the 4 centre cells 0.78). A region with two peaks that dip [`SPLIT_DIP`]
//!   between them is split there (doors down a corridor lie close in azimuth). A
//!   detection's azimuth is the cumulative-weighted circular mean of its cells' centres.
//! - **Scores** ([`score`]): a detection matches a detectable door when its azimuth lies
//!   between the door's posts or within [`MATCH_TOLERANCE_RAD`] (8°, two cells) of the
//!   door's, each door at most once, nearest first; unmatched detections on a seen but
//!   undetectable door (between its posts, widened by the tolerance: a door 0.7 m away
//!   spans 70°) count neither way; the other unmatched detections (a second detection of
//!   one door among them) are false positives, the unmatched detectable doors false
//!   negatives.

use serde::{Deserialize, Serialize};

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::learn::classify::forest::Forest;
use crate::learn::classify::{Classifier, ClassifyError, CLASSES};
use crate::model_file::VersionedModel;
use crate::omni::{OmniRig, PanoramaParams, Remap, RemapError};
use crate::perception::hog::{Hog, HogError, HogParams};
use crate::sim::world::{segments_intersect, World};

/// Window width in HOG cells (see the module doc).
pub const WINDOW_CELLS: usize = 8;
/// Centre cells of a window that its probability is added to.
pub const MASK_CELLS: usize = 4;
/// The thesis's threshold on the cumulative door probability.
pub const THRESHOLD: f64 = 0.7;
/// Class indices of the forest (its third class is unused).
pub const NOT_DOOR: usize = 0;
pub const DOOR: usize = 1;
/// Largest azimuth difference of a detection from the door it finds.
pub const MATCH_TOLERANCE_RAD: f64 = 8.0 * std::f64::consts::PI / 180.0;

/// Which doors are detectable from a pose (the labels and the scores).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelRule {
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Largest angle between the line of sight and the door's axis.
    pub max_off_axis_deg: f64,
    /// Doors farther than this are not "seen" at all (they cannot excuse a detection);
    /// 20 m is beyond every shipped world.
    pub seen_range_m: f64,
}

impl Default for LabelRule {
    fn default() -> Self {
        Self {
            min_range_m: 1.0,
            max_range_m: 4.0,
            max_off_axis_deg: 60.0,
            seen_range_m: 20.0,
        }
    }
}

/// A door as seen from a pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DoorView {
    /// Index into `World::doors()`.
    pub door: usize,
    /// Robot-frame azimuth of the opening's centre (counter-clockwise from ahead).
    pub azimuth_rad: f64,
    pub range_m: f64,
    /// Half the azimuth the door spans: the larger angle between its centre and a post's.
    pub half_extent_rad: f64,
    /// Within the [`LabelRule`]: the detector should find it.
    pub detectable: bool,
}

/// Every door seen from `pose`, with its azimuth and whether it is detectable. *Seen*: within
/// `rule.seen_range_m` with no wall between the robot and the opening's centre or one of
/// the posts (boxes lower than the 1 m walls do not hide the posts above them, and the 2-D
/// ray cast cannot tell heights). *Detectable*: the centre in line of sight of the full ray
/// cast (walls and boxes), the range and off-axis limits of `rule`.
pub fn doors_in_view(world: &World, pose: &Pose2, rule: &LabelRule) -> Vec<DoorView> {
    let origin = pose.position();
    let no_wall_between = |p: Vec2| {
        !world
            .walls()
            .iter()
            .any(|w| segments_intersect(origin, p, w.a, w.b))
    };
    let mut out = Vec::new();
    for (i, door) in world.doors().iter().enumerate() {
        let d = door.centre - origin;
        let range_m = d.norm();
        if range_m > rule.seen_range_m || range_m < 1e-6 {
            continue;
        }
        let seen =
            no_wall_between(door.centre) || door.post_centres().iter().any(|&p| no_wall_between(p));
        if !seen {
            continue;
        }
        let centre_in_sight = world
            .raycast(origin, d.y.atan2(d.x), range_m)
            .is_none_or(|hit| hit >= range_m - 1e-3);
        let (hs, hc) = door.heading_rad.sin_cos();
        let cos_off = (d.x * hc + d.y * hs).abs() / range_m;
        let detectable = centre_in_sight
            && range_m >= rule.min_range_m
            && range_m <= rule.max_range_m
            && cos_off >= rule.max_off_axis_deg.to_radians().cos();
        let centre_rad = d.y.atan2(d.x);
        let half_extent_rad = door
            .post_centres()
            .iter()
            .map(|p| {
                let q = *p - origin;
                wrap_angle(q.y.atan2(q.x) - centre_rad).abs()
            })
            .fold(0.0, f64::max);
        out.push(DoorView {
            door: i,
            azimuth_rad: wrap_angle(centre_rad - pose.heading_rad),
            range_m,
            half_extent_rad,
            detectable,
        });
    }
    out
}

impl DoorView {
    /// How far a detection may lie from the door's azimuth to find it: between its posts
    /// (a door 1.5 m away spans ±17°), at least [`MATCH_TOLERANCE_RAD`].
    pub fn match_tolerance_rad(&self) -> f64 {
        self.half_extent_rad.max(MATCH_TOLERANCE_RAD)
    }
}

/// A window's training label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowLabel {
    Door,
    NotDoor,
    LeftOut,
}

/// The label of the window centred at robot azimuth `centre_rad`, `half_width_rad` either
/// side (the rule of the module doc).
pub fn window_label(centre_rad: f64, half_width_rad: f64, views: &[DoorView]) -> WindowLabel {
    let inside: Vec<&DoorView> = views
        .iter()
        .filter(|v| wrap_angle(v.azimuth_rad - centre_rad).abs() <= half_width_rad)
        .collect();
    if inside.is_empty() {
        WindowLabel::NotDoor
    } else if inside.iter().any(|v| v.detectable) {
        WindowLabel::Door
    } else {
        WindowLabel::LeftOut
    }
}

/// The panorama of the detector (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PanoramaSpec {
    pub width_px: usize,
    pub height_px: usize,
    pub elevation_min_deg: f64,
    pub elevation_max_deg: f64,
}

impl Default for PanoramaSpec {
    fn default() -> Self {
        Self {
            width_px: 720,
            height_px: 112,
            elevation_min_deg: -41.0,
            elevation_max_deg: 15.0,
        }
    }
}

impl PanoramaSpec {
    fn params(&self) -> PanoramaParams {
        PanoramaParams {
            width_px: self.width_px,
            height_px: self.height_px,
            elevation_min_rad: self.elevation_min_deg.to_radians(),
            elevation_max_rad: self.elevation_max_deg.to_radians(),
        }
    }
}

pub const FORMAT_VERSION: u32 = 1;
pub const KIND: &str = "door_detector";

/// The door detector model file: the panorama, the HOG, the window and the forest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorFile {
    pub format_version: u32,
    pub kind: String,
    pub panorama: PanoramaSpec,
    pub cell_px: usize,
    pub bins: usize,
    pub block_cells: usize,
    pub clip: f32,
    pub window_cells: usize,
    /// Cells of the centre of a window its probability is added to (see [`cumulate`]).
    pub mask_cells: usize,
    pub threshold: f64,
    pub label_rule: LabelRule,
    pub forest: Forest,
}

impl DetectorFile {
    /// A file of the default geometry around `forest`.
    pub fn new(forest: Forest) -> Self {
        let hog = HogParams::default();
        Self {
            format_version: FORMAT_VERSION,
            kind: KIND.into(),
            panorama: PanoramaSpec::default(),
            cell_px: hog.cell_px,
            bins: hog.bins,
            block_cells: hog.block_cells,
            clip: hog.clip,
            window_cells: WINDOW_CELLS,
            mask_cells: MASK_CELLS,
            threshold: THRESHOLD,
            label_rule: LabelRule::default(),
            forest,
        }
    }

    pub fn hog_params(&self) -> HogParams {
        HogParams {
            cell_px: self.cell_px,
            bins: self.bins,
            block_cells: self.block_cells,
            clip: self.clip,
            wrap_x: true,
        }
    }

    /// Length of a window's descriptor.
    pub fn descriptor_len(&self) -> Result<usize, DoorError> {
        let hog = Hog::new(
            self.hog_params(),
            self.panorama.width_px,
            self.panorama.height_px,
        )?;
        Ok(hog.window_len(self.window_cells))
    }
}

impl VersionedModel for DetectorFile {
    const KIND: &'static str = KIND;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = DoorError;
    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }
    fn validate(&self) -> Result<(), DoorError> {
        let p = &self.panorama;
        if !(p.width_px > 0 && p.height_px > 0 && p.width_px <= 8192 && p.height_px <= 4096) {
            return Err(DoorError::Invalid(format!(
                "panorama: {}×{} px; allowed are 1–8192 × 1–4096",
                p.width_px, p.height_px
            )));
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(DoorError::Invalid(format!(
                "threshold: {}; allowed is 0 < threshold < 1",
                self.threshold
            )));
        }
        if !(self.mask_cells >= 1
            && self.mask_cells <= self.window_cells
            && (self.window_cells - self.mask_cells) % 2 == 0)
        {
            return Err(DoorError::Invalid(format!(
                "mask_cells: {} of a {}-cell window; allowed is 1..=window_cells, centred \
                 (window_cells − mask_cells even)",
                self.mask_cells, self.window_cells
            )));
        }
        let d = self.descriptor_len()?;
        if self.window_cells * self.cell_px > p.width_px || d == 0 {
            return Err(DoorError::Invalid(format!(
                "window_cells: {} cells of {} px do not fit the {} px panorama",
                self.window_cells, self.cell_px, p.width_px
            )));
        }
        self.forest.validate(d).map_err(DoorError::Forest)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DoorError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Hog(#[from] HogError),
    #[error(transparent)]
    Remap(#[from] RemapError),
    #[error(transparent)]
    Forest(ClassifyError),
}

/// One door found in a panorama.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    /// Robot-frame azimuth (counter-clockwise from ahead).
    pub azimuth_rad: f64,
    /// Highest cumulative probability of the region.
    pub peak: f64,
    /// The region's width in azimuth.
    pub width_rad: f64,
}

/// The panorama and its HOG windows of one frame (the detector's input, and the training
/// rows): `new` allocates, `prepare` computes.
#[derive(Debug, Clone)]
pub struct WindowFeatures {
    panorama: PanoramaSpec,
    cell_px: usize,
    window_cells: usize,
    remap: Remap,
    hog: Hog,
    panorama_rgb: Vec<u8>,
    panorama_grey: Vec<u8>,
    descriptor: Vec<f32>,
}

impl WindowFeatures {
    /// The geometry of `file` (its forest is not read).
    pub fn new(file: &DetectorFile, rig: &OmniRig) -> Result<Self, DoorError> {
        let remap = Remap::panorama(rig, &file.panorama.params())?;
        let (w, h) = (file.panorama.width_px, file.panorama.height_px);
        let hog = Hog::new(file.hog_params(), w, h)?;
        let d = hog.window_len(file.window_cells);
        Ok(Self {
            panorama: file.panorama,
            cell_px: file.cell_px,
            window_cells: file.window_cells,
            remap,
            hog,
            panorama_rgb: vec![0; 3 * w * h],
            panorama_grey: vec![0; w * h],
            descriptor: vec![0.0; d],
        })
    }

    /// Windows (= cell columns) round the panorama.
    pub fn windows(&self) -> usize {
        self.hog.cells().0
    }
    pub fn descriptor_len(&self) -> usize {
        self.descriptor.len()
    }
    pub fn panorama(&self) -> &PanoramaSpec {
        &self.panorama
    }
    /// The grey panorama of the last frame.
    pub fn panorama_grey(&self) -> &[u8] {
        &self.panorama_grey
    }

    /// Robot azimuth of the centre of the window starting at cell column `k`.
    pub fn window_centre_rad(&self, k: usize) -> f64 {
        let px = (k * self.cell_px) as f64 + (self.window_cells * self.cell_px) as f64 / 2.0;
        self.column_azimuth_rad(px)
    }
    /// Robot azimuth of the centre of cell column `c`.
    pub fn cell_centre_rad(&self, c: usize) -> f64 {
        self.column_azimuth_rad((c as f64 + 0.5) * self.cell_px as f64)
    }
    /// Half the window's azimuth span.
    pub fn window_half_width_rad(&self) -> f64 {
        std::f64::consts::PI * (self.window_cells * self.cell_px) as f64
            / self.panorama.width_px as f64
    }
    /// Robot azimuth at panorama column position `px` (0 = the left edge of column 0):
    /// θ = π − px·360°/width (the remap's convention).
    pub fn column_azimuth_rad(&self, px: f64) -> f64 {
        wrap_angle(
            std::f64::consts::PI - px * std::f64::consts::TAU / self.panorama.width_px as f64,
        )
    }
    /// The panorama column position (0 = left edge) of robot azimuth `azimuth_rad`.
    pub fn azimuth_column(&self, azimuth_rad: f64) -> f64 {
        let u = (std::f64::consts::PI - azimuth_rad).rem_euclid(std::f64::consts::TAU);
        u / std::f64::consts::TAU * self.panorama.width_px as f64
    }

    /// Unwraps `omni_rgb`, converts it to grey (BT.601) and computes its HOG blocks.
    pub fn prepare(&mut self, omni_rgb: &[u8]) -> Result<(), DoorError> {
        self.remap.remap_into(omni_rgb, &mut self.panorama_rgb)?;
        for (g, p) in self
            .panorama_grey
            .iter_mut()
            .zip(self.panorama_rgb.chunks_exact(3))
        {
            *g = ((299 * u32::from(p[0]) + 587 * u32::from(p[1]) + 114 * u32::from(p[2]) + 500)
                / 1000) as u8;
        }
        self.hog.process(&self.panorama_grey)?;
        Ok(())
    }

    /// The descriptor of window `k` of the prepared frame.
    pub fn descriptor(&mut self, k: usize) -> Result<&[f32], DoorError> {
        self.hog
            .window(k, self.window_cells, &mut self.descriptor)?;
        Ok(&self.descriptor)
    }
}

/// The detector stage: `new` allocates the panorama, HOG and window buffers; `process`
/// turns an omni RGB frame into detections.
#[derive(Debug, Clone)]
pub struct DoorDetector {
    file: DetectorFile,
    features: WindowFeatures,
    row: Vec<f64>,
    /// Door probability of the window starting at each cell column.
    window_p: Vec<f64>,
    /// Cumulative probability of each cell column.
    cumulative: Vec<f64>,
}

impl DoorDetector {
    pub fn new(file: DetectorFile, rig: &OmniRig) -> Result<Self, DoorError> {
        file.validate()?;
        let features = WindowFeatures::new(&file, rig)?;
        let (d, n) = (features.descriptor_len(), features.windows());
        Ok(Self {
            file,
            features,
            row: vec![0.0; d],
            window_p: vec![0.0; n],
            cumulative: vec![0.0; n],
        })
    }

    pub fn file(&self) -> &DetectorFile {
        &self.file
    }
    pub fn features(&self) -> &WindowFeatures {
        &self.features
    }
    pub fn window_probabilities(&self) -> &[f64] {
        &self.window_p
    }
    pub fn cumulative(&self) -> &[f64] {
        &self.cumulative
    }

    /// Detects the doors of `omni_rgb` into `out` (cleared first); allocates nothing once
    /// `out` has room for the detections.
    pub fn process(&mut self, omni_rgb: &[u8], out: &mut Vec<Detection>) -> Result<(), DoorError> {
        self.features.prepare(omni_rgb)?;
        let n = self.features.windows();
        let mut p = [0.0; CLASSES];
        for k in 0..n {
            let desc = self.features.descriptor(k)?;
            for (r, d) in self.row.iter_mut().zip(desc) {
                *r = f64::from(*d);
            }
            self.file.forest.predict_proba(&self.row, &mut p);
            self.window_p[k] = p[DOOR];
        }
        cumulate(
            &self.window_p,
            self.file.window_cells,
            self.file.mask_cells,
            &mut self.cumulative,
        );
        let features = &self.features;
        regions(
            &self.cumulative,
            self.file.threshold,
            |c| features.cell_centre_rad(c),
            out,
        );
        Ok(())
    }
}

/// The cumulative probability of each cell column: every window adds its probability to
/// the `mask_cells` cells at its centre (window k spans cells k..k + window_cells), and a
/// cell's sum is divided by the number of windows adding to it (`mask_cells`), round the
/// circle.
pub fn cumulate(window_p: &[f64], window_cells: usize, mask_cells: usize, cumulative: &mut [f64]) {
    let n = window_p.len();
    let first = (window_cells - mask_cells) / 2;
    for (c, out) in cumulative.iter_mut().enumerate() {
        // Windows k with k + first ≤ c < k + first + mask_cells.
        let sum: f64 = (0..mask_cells)
            .map(|j| window_p[(c + 2 * n - first - j) % n])
            .sum();
        *out = sum / mask_cells as f64;
    }
}

/// Least dip of the cumulative probability between two peaks of one region for them to be
/// two doors: just under one window's share (1/8) at full confidence, so a single window
/// saying "not door" between two doors splits them while the noise of a plateau does not.
pub const SPLIT_DIP: f64 = 0.1;

/// The circular runs of cells whose cumulative probability exceeds `threshold` (the
/// thesis's door regions), each split at its deepest inner minimum while both sides rise
/// [`SPLIT_DIP`] above it (two doors seen close together down a corridor), one detection
/// per part (`out` cleared first): its azimuth the cumulative-weighted circular mean of
/// its cells' centres (`cell_centre_rad`).
pub fn regions(
    cumulative: &[f64],
    threshold: f64,
    cell_centre_rad: impl Fn(usize) -> f64 + Copy,
    out: &mut Vec<Detection>,
) {
    out.clear();
    let n = cumulative.len();
    let above = |c: usize| cumulative[c % n] > threshold;
    // Start the scan after a cell below the threshold, so no run is split by the seam; with
    // every cell above there is no region to give an azimuth to: none is reported.
    let Some(start) = (0..n).find(|&c| !above(c)) else {
        return;
    };
    let mut c = start + 1;
    let end = start + n;
    while c < end {
        if !above(c) {
            c += 1;
            continue;
        }
        let first = c;
        while c < end && above(c) {
            c += 1;
        }
        split_run(cumulative, first, c - 1, cell_centre_rad, out);
    }
}

/// Cells `lo..=hi` (indices taken modulo the length) as one detection or, split at the
/// deepest minimum with both sides [`SPLIT_DIP`] above it, as the detections of the parts.
fn split_run(
    cumulative: &[f64],
    lo: usize,
    hi: usize,
    cell_centre_rad: impl Fn(usize) -> f64 + Copy,
    out: &mut Vec<Detection>,
) {
    let n = cumulative.len();
    let v = |c: usize| cumulative[c % n];
    let mut best: Option<(f64, usize)> = None;
    for m in lo + 1..hi {
        let left = (lo..m).map(v).fold(f64::MIN, f64::max);
        let right = (m + 1..=hi).map(v).fold(f64::MIN, f64::max);
        if left - v(m) >= SPLIT_DIP
            && right - v(m) >= SPLIT_DIP
            && best.is_none_or(|(b, _)| v(m) < b)
        {
            best = Some((v(m), m));
        }
    }
    if let Some((_, m)) = best {
        split_run(cumulative, lo, m - 1, cell_centre_rad, out);
        split_run(cumulative, m + 1, hi, cell_centre_rad, out);
        return;
    }
    let (mut sx, mut sy, mut peak) = (0.0, 0.0, 0.0f64);
    for c in lo..=hi {
        let az = cell_centre_rad(c % n);
        sx += v(c) * az.cos();
        sy += v(c) * az.sin();
        peak = peak.max(v(c));
    }
    out.push(Detection {
        azimuth_rad: sy.atan2(sx),
        peak,
        width_rad: (hi + 1 - lo) as f64 * std::f64::consts::TAU / n as f64,
    });
}

/// Detection counts of one or more panoramas.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Score {
    pub true_positives: usize,
    pub false_positives: usize,
    pub false_negatives: usize,
    /// Unmatched detections at a seen but undetectable door (counted neither way).
    pub excused: usize,
}

impl Score {
    pub fn add(&mut self, o: &Score) {
        self.true_positives += o.true_positives;
        self.false_positives += o.false_positives;
        self.false_negatives += o.false_negatives;
        self.excused += o.excused;
    }
    /// TP / (TP + FP); 1 with no detection at all.
    pub fn precision(&self) -> f64 {
        let d = self.true_positives + self.false_positives;
        if d == 0 {
            1.0
        } else {
            self.true_positives as f64 / d as f64
        }
    }
    /// TP / (TP + FN); 1 with no detectable door.
    pub fn recall(&self) -> f64 {
        let d = self.true_positives + self.false_negatives;
        if d == 0 {
            1.0
        } else {
            self.true_positives as f64 / d as f64
        }
    }
}

/// The matching of [`score`]: per view, the detection that found it and its azimuth error
/// (nearest pairs first, each detection and door at most once).
pub fn match_views(detections: &[Detection], views: &[DoorView]) -> Vec<Option<(usize, f64)>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, d) in detections.iter().enumerate() {
        for (j, v) in views.iter().enumerate() {
            let diff = wrap_angle(d.azimuth_rad - v.azimuth_rad).abs();
            if v.detectable && diff <= v.match_tolerance_rad() {
                pairs.push((diff, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut det_used = vec![false; detections.len()];
    let mut found = vec![None; views.len()];
    for (diff, i, j) in pairs {
        if !det_used[i] && found[j].is_none() {
            det_used[i] = true;
            found[j] = Some((i, diff));
        }
    }
    found
}

/// Scores `detections` against the doors `views` of the same pose (the rule of the module
/// doc).
pub fn score(detections: &[Detection], views: &[DoorView]) -> Score {
    let found = match_views(detections, views);
    let mut det_used = vec![false; detections.len()];
    for (i, _) in found.iter().flatten() {
        det_used[*i] = true;
    }
    let mut s = Score {
        true_positives: found.iter().flatten().count(),
        ..Score::default()
    };
    for (i, d) in detections.iter().enumerate() {
        if det_used[i] {
            continue;
        }
        let near_seen = views.iter().any(|v| {
            !v.detectable
                && wrap_angle(d.azimuth_rad - v.azimuth_rad).abs()
                    <= v.half_extent_rad + MATCH_TOLERANCE_RAD
        });
        if near_seen {
            s.excused += 1;
        } else {
            s.false_positives += 1;
        }
    }
    s.false_negatives = views
        .iter()
        .zip(&found)
        .filter(|(v, f)| v.detectable && f.is_none())
        .count();
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corridor_with_door() -> World {
        World::from_toml_str(
            "[[walls]]\npoints_m = [[0.0, -1.0], [10.0, -1.0], [10.0, 1.0], [0.0, 1.0]]\n\
             closed = true\n[[walls]]\npoints_m = [[0.0, 1.0], [0.0, 4.0], [10.0, 4.0], \
             [10.0, 1.0]]\n[[doors]]\ncentre_m = [5.0, 1.0]\nheading_deg = 90.0\n\
             width_m = 0.9\n",
            "t.toml",
            "t",
        )
        .unwrap()
    }

    /// Azimuth and range against the closed form; the rule's range, off-axis and sight
    /// limits decide detectability.
    #[test]
    fn doors_in_view_follow_the_label_rule() {
        let w = corridor_with_door();
        let rule = LabelRule::default();
        // From (3, 0) facing +x the door centre (5, 1) is at atan2(1, 2), √5 m; the nearer
        // post (4.51, 1), at atan2(1, 1.51), is the farther from it in azimuth.
        let v = doors_in_view(&w, &Pose2::new(3.0, 0.0, 0.0), &rule);
        assert_eq!(v.len(), 1);
        assert!((v[0].azimuth_rad - 1f64.atan2(2.0)).abs() < 1e-12);
        let near_post = 1f64.atan2(2.0 - 0.49);
        assert!((v[0].half_extent_rad - (near_post - 1f64.atan2(2.0))).abs() < 1e-12);
        assert!((v[0].range_m - 5f64.sqrt()).abs() < 1e-12);
        // Off axis: cos = 1/√5 = 0.447 < cos 60° = 0.5: seen, not detectable.
        assert!(!v[0].detectable);
        // From (4.5, 0), facing north: off-axis cos = 1/√1.25 = 0.894: detectable at 1.118 m.
        let v = doors_in_view(
            &w,
            &Pose2::new(4.5, 0.0, std::f64::consts::FRAC_PI_2),
            &rule,
        );
        assert!(v[0].detectable);
        assert!(
            (v[0].azimuth_rad - (-0.5f64).atan2(1.0)).abs() < 1e-12,
            "{v:?}"
        );
        // Inside the room, 2.5 m north of the door: detectable from the other side.
        let v = doors_in_view(&w, &Pose2::new(5.0, 3.5, 0.0), &rule);
        assert!(v[0].detectable && (v[0].azimuth_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // From the corridor's west end the door is 4.88 m away: not seen within 4 m.
        let near = LabelRule {
            seen_range_m: 4.0,
            ..rule
        };
        assert!(doors_in_view(&w, &Pose2::new(0.5, -0.9, 0.0), &near).is_empty());
        assert_eq!(
            doors_in_view(&w, &Pose2::new(0.5, -0.9, 0.0), &rule).len(),
            1
        );
        // A box between the robot and the opening hides its centre (not detectable), but
        // no wall does: the door is still seen (its posts stand above the box).
        let boxed = World::from_toml_str(
            "[[walls]]\npoints_m = [[0.0, -1.0], [10.0, -1.0], [10.0, 1.0], [0.0, 1.0]]\n\
             closed = true\n[[walls]]\npoints_m = [[0.0, 1.0], [0.0, 4.0], [10.0, 4.0], \
             [10.0, 1.0]]\n[[doors]]\ncentre_m = [5.0, 1.0]\nheading_deg = 90.0\n\
             width_m = 0.9\n[[boxes]]\ncentre_m = [5.0, 0.3]\nsize_m = [0.4, 0.4]\n",
            "t.toml",
            "t",
        )
        .unwrap();
        let v = doors_in_view(&boxed, &Pose2::new(5.0, -0.8, 0.0), &rule);
        assert_eq!(v.len(), 1);
        assert!(!v[0].detectable);
        // From inside the room but 0.8 m from the door: too close.
        let v = doors_in_view(&w, &Pose2::new(5.0, 1.8, 0.0), &rule);
        assert!(!v[0].detectable);
    }

    #[test]
    fn window_labels_follow_the_door_centres() {
        let views = [
            DoorView {
                door: 0,
                azimuth_rad: 0.5,
                range_m: 2.0,
                half_extent_rad: 0.2,
                detectable: true,
            },
            DoorView {
                door: 1,
                azimuth_rad: -2.0,
                range_m: 6.0,
                half_extent_rad: 0.1,
                detectable: false,
            },
        ];
        let half = 16f64.to_radians();
        assert_eq!(window_label(0.5 + 0.27, half, &views), WindowLabel::Door);
        assert_eq!(window_label(0.5 + 0.29, half, &views), WindowLabel::NotDoor);
        assert_eq!(window_label(-2.0 - 0.2, half, &views), WindowLabel::LeftOut);
        // Across the ±π seam.
        let seam = [DoorView {
            azimuth_rad: 3.1,
            ..views[0]
        }];
        assert_eq!(window_label(-3.1, half, &seam), WindowLabel::Door);
    }

    /// Windows 8..=14 (8 cells each) at probability 1, the rest 0: a cell's cumulative
    /// probability is (door windows covering it)/8, above 0.7 on cells 13..=16 (6, 7, 7, 6
    /// of 8), one region whose azimuth is its centre 14.5 by symmetry. A run across the
    /// seam is one region.
    #[test]
    fn cumulative_probability_and_regions_match_the_closed_form() {
        let n = 90;
        let mut p = vec![0.0; n];
        for k in 8..=14 {
            p[k] = 1.0;
        }
        let mut cum = vec![0.0; n];
        cumulate(&p, 8, 8, &mut cum);
        for c in 0..n {
            // Windows covering c: k in c-7..=c; door windows among them: 8..=14.
            let lo = c.saturating_sub(7).max(8);
            let hi = c.min(14);
            let count = if hi >= lo { hi - lo + 1 } else { 0 };
            assert!((cum[c] - count as f64 / 8.0).abs() < 1e-12, "cell {c}");
        }
        // Above 0.7 (≥ 6 of 8): cells 13..=16; centre 14.5.
        let centre = |c: usize| -(c as f64) * 0.1;
        let mut out = Vec::new();
        regions(&cum, THRESHOLD, centre, &mut out);
        assert_eq!(out.len(), 1);
        assert!(
            (out[0].azimuth_rad - centre(0) + 1.45).abs() < 1e-9,
            "{out:?}"
        );
        assert!((out[0].peak - 7.0 / 8.0).abs() < 1e-12);
        assert!((out[0].width_rad - 4.0 * std::f64::consts::TAU / n as f64).abs() < 1e-12);
        // Across the seam: cells 88, 89, 0, 1 high.
        let mut cum = vec![0.0; n];
        for c in [88, 89, 0, 1] {
            cum[c] = 0.9;
        }
        let a = |c: usize| std::f64::consts::TAU * (c as f64 + 0.5) / n as f64;
        regions(&cum, THRESHOLD, a, &mut out);
        assert_eq!(out.len(), 1, "{out:?}");
        assert!(
            wrap_angle(out[0].azimuth_rad - a(89) - std::f64::consts::PI / n as f64).abs() < 1e-9
        );
    }

    /// Matching: nearest first within the larger of 8° and the door's half extent (10°
    /// here), one door per detection; detections at an undetectable door are excused.
    #[test]
    fn scores_count_matches_misses_and_false_alarms() {
        let det = |a: f64| Detection {
            azimuth_rad: a.to_radians(),
            peak: 0.9,
            width_rad: 0.3,
        };
        let view = |a: f64, detectable| DoorView {
            door: 0,
            azimuth_rad: a.to_radians(),
            range_m: 2.0,
            half_extent_rad: 10f64.to_radians(),
            detectable,
        };
        let views = [
            view(10.0, true),
            view(14.0, true),
            view(-90.0, true),
            view(100.0, false),
        ];
        let s = score(
            &[
                det(12.0),
                det(13.5),
                det(50.0),
                det(117.0),
                det(179.0),
                det(-80.5),
            ],
            &views,
        );
        // 13.5 takes 14 (0.5°), 12 takes 10 (2°); −80.5 takes −90 (9.5° < 10°); 50 and 179
        // are false alarms; 117 is on the undetectable door (within its 10° + 8°).
        assert_eq!(
            s,
            Score {
                true_positives: 3,
                false_positives: 2,
                false_negatives: 0,
                excused: 1
            }
        );
        assert!((s.precision() - 0.6).abs() < 1e-12);
        assert!((s.recall() - 1.0).abs() < 1e-12);
        // Without the detection at −80.5 the door at −90 is missed.
        let s = score(&[det(12.0), det(13.5)], &views);
        assert_eq!((s.true_positives, s.false_negatives), (2, 1));
    }
}
