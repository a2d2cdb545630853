//! Visual features of the free floor (SPEC §4, thesis §3.2 and §6.1): one fixed-size
//! [`FeatureVector`] per frame, indexed by the stable [`catalog`](mod@catalog).
//!
//! Input: the binary floor mask (one byte per image pixel over the LUT's pixels, non-zero =
//! floor) and optionally the red and green homing-marker masks of the same size. Stages, in
//! the order [`FeatureExtractor::process`] runs them:
//! - `pass`: one walk over the floor pixels nearer than max range that fills every area sum
//!   (segments, wedges, columns, moments) and the 0.05 m bird's-eye floor grid;
//! - `sectors`: the 16 × 20 visual sonar, front half plane (1/dmin, θmin), critical zone
//!   (1/dc, θc), θsafe, the turn flag and the 2/4/8 frontal partitions;
//! - `shape`: boundary, curvature, distance statistics, complexity descriptors, entropies,
//!   bilateral symmetry, landmark norms and multiscale statistics on the grid;
//! - `moments`: metric image moments, the equivalent ellipse, the look-ahead point and the
//!   corridor angles α, β;
//! - `panoramic`: the 8 panoramic columns and the global floor areas and widths;
//! - `homing`: the marker pair, αg, βg, ρg and the two scaled homing features.
//!
//! `new` allocates every buffer; `process` allocates nothing (an integration test counts).
//!
//! Outside this catalog, and so not listed in it: PCA projections and reconstruction (SPEC §4
//! "PCA", a separate stage); the thesis' HSV thresholding of the markers (`perception::pipeline`
//! delivers the marker masks, thresholded on chromaticity) and its marker erosion (a minimum
//! cluster size instead, see `homing`); the thesis' pixel-domain variants of the features
//! (everything here is metric, on the floor plane: moments, areas and widths in m, not px).

pub mod catalog;
pub mod homing;
pub mod moments;
pub mod panoramic;
pub mod pass;
pub mod sectors;
pub mod shape;

pub use catalog::{catalog, catalog_table, Feature, FeatureInfo, FeatureVector, FEATURE_COUNT};

use thiserror::Error;

use crate::omni::{OmniLut, OmniRig};

/// Tunables of the feature stages; the defaults are the values the catalog definitions name.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureParams {
    /// A visual-sonar segment is occupied when more than this fraction of its floor area is
    /// non-floor. 0.3: a wall edge crossing a segment marks it once it covers 30 % of it.
    pub occupancy_threshold: f64,
    /// Half-width D of the lane θsafe must keep free: the P3-DX's 0.26 m swept radius plus
    /// a 0.19 m margin, so a robot steering along θsafe keeps away from the walls it passes
    /// (the obstacle-avoidance teacher steers along the true lane of this width).
    pub safe_clearance_m: f64,
    /// How far the θsafe lane must be free (1.2 m: four seconds at the 0.3 m/s cruise).
    pub safe_lookahead_m: f64,
    /// Distance of the look-ahead point A from the centroid along the major axis (thesis
    /// §3.2.2: 2 m).
    pub lookahead_m: f64,
    /// ρmax of the scaled homing features, and the range beyond which marker pixels are
    /// ignored: 5 m is the floor range at −5° elevation on the simulated rig, beyond which a
    /// 0.2 m marker disc covers only a few pixels.
    pub homing_max_range_m: f64,
    /// Smallest marker cluster kept, in pixels (noise rejection).
    pub marker_min_pixels: usize,
    /// Accepted distance between the red and green cluster centres: a pair is kept only
    /// within [min, max]; among the accepted pairs the closest is used (thesis §6.1).
    pub marker_pair_min_m: f64,
    pub marker_pair_max_m: f64,
}

impl Default for FeatureParams {
    fn default() -> Self {
        Self {
            occupancy_threshold: 0.3,
            safe_clearance_m: 0.45,
            safe_lookahead_m: 1.2,
            lookahead_m: 2.0,
            homing_max_range_m: 5.0,
            marker_min_pixels: 3,
            marker_pair_min_m: 0.3,
            marker_pair_max_m: 3.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum FeatureError {
    #[error("{which} mask has {len} bytes, expected {expected} ({width}×{height})")]
    MaskSize {
        which: &'static str,
        len: usize,
        expected: usize,
        width: usize,
        height: usize,
    },
    #[error("invalid feature parameter {name} = {value}: {allowed}")]
    Param {
        name: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// One frame's inputs.
#[derive(Debug, Clone, Copy)]
pub struct FeatureInput<'a> {
    /// Non-zero = floor, one byte per image pixel (row-major, the LUT's size).
    pub floor_mask: &'a [u8],
    /// Red and green marker masks (non-zero = marker colour), or `None` without markers.
    pub markers: Option<(&'a [u8], &'a [u8])>,
    /// Previous turn direction from the controller: −1 left, 0 none, +1 right.
    pub turn_flag: i8,
}

/// All feature stages with their preallocated buffers.
#[derive(Debug, Clone)]
pub struct FeatureExtractor {
    geom: pass::PassGeometry,
    pass: pass::FloorPass,
    sectors: sectors::SectorStage,
    shape: shape::ShapeStage,
    moments: moments::MomentStage,
    panoramic: panoramic::PanoramicStage,
    homing: homing::HomingStage,
}

impl FeatureExtractor {
    /// Builds the pixel tables and every buffer (the only allocating step).
    pub fn new(rig: &OmniRig, lut: &OmniLut, params: &FeatureParams) -> Result<Self, FeatureError> {
        let check = |name, value: f64, ok: bool, allowed| {
            if ok {
                Ok(())
            } else {
                Err(FeatureError::Param {
                    name,
                    value,
                    allowed,
                })
            }
        };
        let p = params;
        check(
            "occupancy_threshold",
            p.occupancy_threshold,
            p.occupancy_threshold > 0.0 && p.occupancy_threshold < 1.0,
            "a fraction in (0, 1)",
        )?;
        for (name, v) in [
            ("safe_clearance_m", p.safe_clearance_m),
            ("safe_lookahead_m", p.safe_lookahead_m),
            ("lookahead_m", p.lookahead_m),
            ("homing_max_range_m", p.homing_max_range_m),
            ("marker_pair_max_m", p.marker_pair_max_m),
        ] {
            check(
                name,
                v,
                v.is_finite() && v > 0.0,
                "a positive number of metres",
            )?;
        }
        check(
            "marker_pair_min_m",
            p.marker_pair_min_m,
            p.marker_pair_min_m >= 0.0 && p.marker_pair_min_m < p.marker_pair_max_m,
            "0 <= marker_pair_min_m < marker_pair_max_m",
        )?;
        let geom = pass::PassGeometry::new(rig, lut);
        let pass = pass::FloorPass::new(&geom);
        Ok(Self {
            sectors: sectors::SectorStage::new(params),
            shape: shape::ShapeStage::new(&geom),
            moments: moments::MomentStage::new(params),
            panoramic: panoramic::PanoramicStage::new(),
            homing: homing::HomingStage::new(lut, params),
            geom,
            pass,
        })
    }

    /// The frame-independent tables (for tests and visualisation).
    pub fn geometry(&self) -> &pass::PassGeometry {
        &self.geom
    }

    /// The last frame's sums and bird's-eye floor grid.
    pub fn floor_pass(&self) -> &pass::FloorPass {
        &self.pass
    }

    /// Computes every feature of one frame into `out` (the `pc_` components NaN: the
    /// pipeline projects them); allocates nothing.
    pub fn process(
        &mut self,
        input: &FeatureInput,
        out: &mut FeatureVector,
    ) -> Result<(), FeatureError> {
        let (w, h) = (self.geom.width_px, self.geom.height_px);
        let expected = w * h;
        let check = |which, len| {
            if len == expected {
                Ok(())
            } else {
                Err(FeatureError::MaskSize {
                    which,
                    len,
                    expected,
                    width: w,
                    height: h,
                })
            }
        };
        check("floor", input.floor_mask.len())?;
        if let Some((red, green)) = input.markers {
            check("red marker", red.len())?;
            check("green marker", green.len())?;
        }
        self.pass.process(&self.geom, input.floor_mask);
        self.sectors
            .process(&self.geom, &self.pass, input.turn_flag, out);
        self.shape.process(&self.geom, &self.pass, out);
        self.moments
            .process(&self.pass, self.shape.summary.perimeter_m, out);
        self.panoramic.process(&self.geom, &self.pass, out);
        self.homing.process(input.markers, out);
        // The principal components are the pipeline's (after the projection, when the set
        // has a PCA); the extractor leaves them "not projected".
        for &f in &catalog::PC {
            out.set(f, f64::NAN);
        }
        Ok(())
    }
}
