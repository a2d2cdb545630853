//! Homing features from the red and green floor markers (thesis §6.1, Fig. 6.1(d), 6.2).
//!
//! Input: the two marker masks of `perception::pipeline` (thresholded on chromaticity). Only
//! floor pixels of the LUT nearer than `homing_max_range_m` are read; each set pixel stands
//! for its floor point in the robot frame. Clustering: connected components in the image
//! (5 × 5 neighbourhood), each summarised by its area-weighted floor centroid (the metric
//! centre of the visible disc, independent of how the mirror stretches it); components under
//! `marker_min_pixels` are dropped as noise (instead of the thesis' erosion, which would erase
//! a distant 0.2 m disc that covers only a few pixels). Pairing: among red × green cluster
//! pairs whose centres are `marker_pair_min_m`…`marker_pair_max_m` apart the closest pair
//! wins (the thesis' distance constraint).
//!
//! Goal G = midpoint of the pair. αg = atan2(G_y, G_x), ρg = |G|. The goal heading u is
//! the marker line's perpendicular on which, facing along u, red is on the left and green
//! on the right (the convention of `worlds/README.md`): u = rot(−90°)(red − green).
//! βg = wrap(atan2(G) − atan2(u)), the angle from u to the robot-to-goal line: 0 when the
//! robot approaches the goal along its heading, ±180° from the wrong side.
//! Scaled: αg·ρg/ρmax and βg·ρg/ρmax with ρmax = `homing_max_range_m` (the thesis' ρmax is
//! the image radius, the largest goal distance that can be detected; ours is its metric
//! equivalent). Without a pair every homing feature is 0.

use super::catalog::{Feature, FeatureVector};
use super::FeatureParams;
use crate::geom::wrap_angle;
use crate::omni::OmniLut;

/// At most this many clusters per colour are kept (the largest); 16 is far above what two
/// discs and some segmentation noise produce.
const MAX_CLUSTERS: usize = 16;
const NOT_CANDIDATE: u32 = u32::MAX;
/// Pixels up to this many rows/columns apart join one cluster (5 × 5 neighbourhood): beyond
/// 3 m a 0.2 m disc covers 5–10 pixels of the simulated rig, and pixel centres that fall in
/// the disc are not always 8-connected there, so plain 8-connectivity split one disc into
/// fragments below the noise floor.
const LINK_PX: i64 = 2;

#[derive(Debug, Clone, Copy, Default)]
struct Cluster {
    pixels: usize,
    area_m2: f64,
    x_m: f64,
    y_m: f64,
}

/// The detected marker pair of the last frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MarkerPairSeen {
    pub red_m: [f64; 2],
    pub green_m: [f64; 2],
}

#[derive(Debug, Clone)]
pub struct HomingStage {
    width_px: usize,
    height_px: usize,
    max_range_m: f64,
    min_pixels: usize,
    pair_min_m: f64,
    pair_max_m: f64,
    /// Candidate pixels: image index, floor point, area.
    cand_index: Vec<u32>,
    cand_xy_m: Vec<[f32; 2]>,
    cand_area_m2: Vec<f32>,
    /// Per image pixel: its candidate number or `NOT_CANDIDATE`.
    cand_of_pixel: Vec<u32>,
    /// Runs `start..end` of consecutive candidate pixel indices, increasing.
    cand_runs: Vec<(u32, u32)>,
    /// Per candidate: frame stamp of its last visit (no clearing per frame).
    visited: Vec<u32>,
    stamp: u32,
    stack: Vec<u32>,
    red: [Cluster; MAX_CLUSTERS],
    green: [Cluster; MAX_CLUSTERS],
    n_red: usize,
    n_green: usize,
    /// The pair of the last frame, if one was found.
    pub seen: Option<MarkerPairSeen>,
}

impl HomingStage {
    pub fn new(lut: &OmniLut, params: &FeatureParams) -> Self {
        let (w, h) = (lut.width_px(), lut.height_px());
        let mut cand_of_pixel = vec![NOT_CANDIDATE; w * h];
        let (mut cand_index, mut cand_xy_m, mut cand_area_m2) =
            (Vec::new(), Vec::new(), Vec::new());
        for p in lut.floor_pixels() {
            if (p.x_m as f64).hypot(p.y_m as f64) > params.homing_max_range_m {
                continue;
            }
            cand_of_pixel[p.index as usize] = cand_index.len() as u32;
            cand_index.push(p.index);
            cand_xy_m.push([p.x_m, p.y_m]);
            cand_area_m2.push(p.area_m2);
        }
        let n = cand_index.len();
        let mut cand_runs: Vec<(u32, u32)> = Vec::new();
        for &i in &cand_index {
            match cand_runs.last_mut() {
                Some((_, end)) if *end == i => *end = i + 1,
                _ => cand_runs.push((i, i + 1)),
            }
        }
        Self {
            width_px: w,
            height_px: h,
            max_range_m: params.homing_max_range_m,
            min_pixels: params.marker_min_pixels,
            pair_min_m: params.marker_pair_min_m,
            pair_max_m: params.marker_pair_max_m,
            cand_index,
            cand_xy_m,
            cand_area_m2,
            cand_of_pixel,
            cand_runs,
            visited: vec![0; n],
            stamp: 0,
            stack: Vec::with_capacity(n),
            red: [Cluster::default(); MAX_CLUSTERS],
            green: [Cluster::default(); MAX_CLUSTERS],
            n_red: 0,
            n_green: 0,
            seen: None,
        }
    }

    fn next_stamp(&mut self) -> u32 {
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.visited.fill(0);
            self.stamp = 1;
        }
        self.stamp
    }

    /// Connected components of `mask` over the candidate pixels into `clusters`; returns how
    /// many were kept.
    fn cluster(&mut self, mask: &[u8], red: bool) -> usize {
        let stamp = self.next_stamp();
        let mut kept = 0usize;
        let mut clusters = [Cluster::default(); MAX_CLUSTERS];
        let (w, h) = (self.width_px as i64, self.height_px as i64);
        // Marker pixels are rare, and only candidates can seed a cluster: the scan runs
        // over the runs of consecutive candidate pixels (about a quarter of the image; the rest of
        // the mask is never read) and skips 8 zero bytes at a time (a loop over all 200 k
        // candidates reads them twice per frame, 17 % of the feature pass in a profile; a
        // whole-mask scan 13 %). Seeds are visited in increasing pixel order either way.
        for run in 0..self.cand_runs.len() {
            let (lo, hi) = self.cand_runs[run];
            let (mut seeds, hi) = (lo as usize, hi as usize);
            while seeds < hi {
                if seeds + 8 <= hi {
                    let word =
                        u64::from_ne_bytes(mask[seeds..seeds + 8].try_into().unwrap_or([0; 8]));
                    if word == 0 {
                        seeds += 8;
                        continue;
                    }
                }
                let pixel = seeds;
                seeds += 1;
                if mask[pixel] == 0 {
                    continue;
                }
                let seed = self.cand_of_pixel[pixel];
                if seed == NOT_CANDIDATE || self.visited[seed as usize] == stamp {
                    continue;
                }
                let seed = seed as usize;
                self.visited[seed] = stamp;
                self.stack.clear();
                self.stack.push(seed as u32);
                let mut c = Cluster::default();
                while let Some(k) = self.stack.pop() {
                    let k = k as usize;
                    let a = self.cand_area_m2[k] as f64;
                    let [x, y] = self.cand_xy_m[k];
                    c.pixels += 1;
                    c.area_m2 += a;
                    c.x_m += a * x as f64;
                    c.y_m += a * y as f64;
                    let idx = self.cand_index[k] as i64;
                    let (r, col) = (idx / w, idx % w);
                    for dr in -LINK_PX..=LINK_PX {
                        for dc in -LINK_PX..=LINK_PX {
                            let (rr, cc) = (r + dr, col + dc);
                            if (dr == 0 && dc == 0) || rr < 0 || cc < 0 || rr >= h || cc >= w {
                                continue;
                            }
                            let j = (rr * w + cc) as usize;
                            let kj = self.cand_of_pixel[j];
                            if kj == NOT_CANDIDATE
                                || mask[j] == 0
                                || self.visited[kj as usize] == stamp
                            {
                                continue;
                            }
                            self.visited[kj as usize] = stamp;
                            self.stack.push(kj);
                        }
                    }
                }
                if c.pixels < self.min_pixels || c.area_m2 <= 0.0 {
                    continue;
                }
                c.x_m /= c.area_m2;
                c.y_m /= c.area_m2;
                if kept < MAX_CLUSTERS {
                    clusters[kept] = c;
                    kept += 1;
                } else if let Some(smallest) = clusters
                    .iter_mut()
                    .min_by_key(|s| s.pixels)
                    .filter(|s| s.pixels < c.pixels)
                {
                    *smallest = c;
                }
            }
        }
        if red {
            self.red = clusters;
            self.n_red = kept;
        } else {
            self.green = clusters;
            self.n_green = kept;
        }
        kept
    }

    pub fn process(&mut self, markers: Option<(&[u8], &[u8])>, out: &mut FeatureVector) {
        self.seen = None;
        if let Some((red, green)) = markers {
            if self.cluster(red, true) > 0 && self.cluster(green, false) > 0 {
                let mut best: Option<(f64, usize, usize)> = None;
                for (i, r) in self.red[..self.n_red].iter().enumerate() {
                    for (j, g) in self.green[..self.n_green].iter().enumerate() {
                        let d = (r.x_m - g.x_m).hypot(r.y_m - g.y_m);
                        if d < self.pair_min_m || d > self.pair_max_m {
                            continue;
                        }
                        if best.is_none_or(|(bd, _, _)| d < bd) {
                            best = Some((d, i, j));
                        }
                    }
                }
                if let Some((_, i, j)) = best {
                    let (r, g) = (self.red[i], self.green[j]);
                    self.seen = Some(MarkerPairSeen {
                        red_m: [r.x_m, r.y_m],
                        green_m: [g.x_m, g.y_m],
                    });
                }
            }
        }
        let Some(pair) = self.seen else {
            for f in HOMING_FEATURES {
                out.set(*f, 0.0);
            }
            return;
        };
        let (gx, gy) = (
            0.5 * (pair.red_m[0] + pair.green_m[0]),
            0.5 * (pair.red_m[1] + pair.green_m[1]),
        );
        // u = rot(−90°)(red − green): (dx, dy) → (dy, −dx).
        let (dx, dy) = (
            pair.red_m[0] - pair.green_m[0],
            pair.red_m[1] - pair.green_m[1],
        );
        let alpha = gy.atan2(gx);
        let rho = gx.hypot(gy);
        let beta = wrap_angle(alpha - (-dx).atan2(dy));
        out.set(Feature::MarkersVisible, 1.0);
        out.set(Feature::AlphaG, alpha);
        out.set(Feature::BetaG, beta);
        out.set(Feature::RhoG, rho);
        out.set(Feature::AlphaGScaled, alpha * rho / self.max_range_m);
        out.set(Feature::BetaGScaled, beta * rho / self.max_range_m);
    }
}

/// The homing features (the marker pair's), all 0 without markers.
pub const HOMING_FEATURES: &[Feature] = &[
    Feature::MarkersVisible,
    Feature::AlphaG,
    Feature::BetaG,
    Feature::RhoG,
    Feature::AlphaGScaled,
    Feature::BetaGScaled,
];
