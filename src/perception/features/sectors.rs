//! The visual sonar (thesis §3.2.1, Fig. 3.4–3.5): obstacle ranges from the binary floor
//! image, read through the LUT's metric segments.
//!
//! A segment (an angular wedge × a 0.15 m radial bin) is occupied when its non-floor *area*
//! fraction exceeds `occupancy_threshold` (0.3). A wedge's dmin is read from its first
//! occupied bin k: for an obstacle edge across the wedge at range d, bin k is the first
//! occupied one exactly when d ∈ [(k − f)Δ, (k + 1 − f)Δ) (f the threshold, Δ the bin
//! width), so dmin = (k + ½ − f)Δ, the centre of that interval, with an error of at most
//! Δ/2 = 0.075 m; the thesis' "radius of the first segment" (kΔ) is biased by up to Δ.
//! Ranges are from the robot centre (the mirror axis); max range if nothing is occupied.
//!
//! Two angular layouts: the thesis' 16 sectors of 22.5° (sector 0 centred ahead, from the
//! LUT), and 72 front wedges of 2.5° over [−90°, 90°] (wedge 0 at the right) so that the
//! front half plane, the ±30° critical zone and the 2/4/8 frontal partitions of Table 7.5
//! are exact unions of wedges; a partition's dmin is the min over its wedges. θsafe uses the
//! 1° polar scan of the bird's-eye grid.

use super::catalog::{Feature, FeatureVector, PART2, PART4, PART8, SECTOR_DMIN};
use super::pass::{FloorPass, PassGeometry, BEAMS, FRONT_WEDGES, FRONT_WEDGE_RAD};
use super::FeatureParams;

/// Nearest obstacle of one front wedge.
#[derive(Debug, Clone, Copy, Default)]
struct WedgeHit {
    dmin_m: f64,
    theta_rad: f64,
    /// Non-floor fraction of the first occupied segment (tie-break: fuller is nearer).
    fraction: f64,
    hit: bool,
}

#[derive(Debug, Clone)]
pub struct SectorStage {
    threshold: f64,
    safe_clearance_m: f64,
    safe_lookahead_m: f64,
    wedges: [WedgeHit; FRONT_WEDGES],
    beam_cos: [f64; BEAMS],
    beam_sin: [f64; BEAMS],
}

impl SectorStage {
    pub fn new(params: &FeatureParams) -> Self {
        let mut beam_cos = [0.0; BEAMS];
        let mut beam_sin = [0.0; BEAMS];
        for b in 0..BEAMS {
            let az = (b as f64 - 180.0 + 0.5).to_radians();
            beam_cos[b] = az.cos();
            beam_sin[b] = az.sin();
        }
        Self {
            threshold: params.occupancy_threshold,
            safe_clearance_m: params.safe_clearance_m,
            safe_lookahead_m: params.safe_lookahead_m,
            wedges: [WedgeHit::default(); FRONT_WEDGES],
            beam_cos,
            beam_sin,
        }
    }

    fn dmin_of_bin(&self, geom: &PassGeometry, k: usize) -> f64 {
        ((k as f64 + 0.5 - self.threshold) * geom.bin_width_m)
            .max(geom.body_range_m)
            .min(geom.max_range_m)
    }

    /// First occupied bin of the segments `base..base + bins`.
    fn first_occupied(&self, total: &[f64], nonfloor: &[f64]) -> Option<(usize, f64)> {
        total
            .iter()
            .zip(nonfloor)
            .enumerate()
            .find_map(|(k, (&t, &n))| (t > 0.0 && n > self.threshold * t).then(|| (k, n / t)))
    }

    pub fn process(
        &mut self,
        geom: &PassGeometry,
        pass: &FloorPass,
        turn_flag: i8,
        out: &mut FeatureVector,
    ) {
        let bins = geom.bins;
        for (s, &f) in SECTOR_DMIN.iter().enumerate().take(geom.sectors) {
            let r = s * bins..(s + 1) * bins;
            let d = match self
                .first_occupied(&geom.seg16_area_m2[r.clone()], &pass.seg16_nonfloor_m2[r])
            {
                Some((k, _)) => self.dmin_of_bin(geom, k),
                None => geom.max_range_m,
            };
            out.set(f, d);
        }
        for w in 0..FRONT_WEDGES {
            let r = w * bins..(w + 1) * bins;
            let centre = -std::f64::consts::FRAC_PI_2 + (w as f64 + 0.5) * FRONT_WEDGE_RAD;
            self.wedges[w] = match self
                .first_occupied(&geom.front_area_m2[r.clone()], &pass.front_nonfloor_m2[r])
            {
                Some((k, fraction)) => {
                    let seg = w * bins + k;
                    WedgeHit {
                        dmin_m: self.dmin_of_bin(geom, k),
                        theta_rad: pass.front_nonfloor_az[seg] / pass.front_nonfloor_m2[seg],
                        fraction,
                        hit: true,
                    }
                }
                None => WedgeHit {
                    dmin_m: geom.max_range_m,
                    theta_rad: centre,
                    fraction: 0.0,
                    hit: false,
                },
            };
        }
        let front = self.nearest(0, FRONT_WEDGES);
        let (dmin, theta_min) = (front.dmin_m, if front.hit { front.theta_rad } else { 0.0 });
        out.set(Feature::DminFront, dmin);
        out.set(Feature::InvDminFront, 1.0 / dmin);
        out.set(Feature::ThetaMinFront, theta_min);
        out.set(Feature::CosThetaMinOverDmin, theta_min.cos() / dmin);
        // ±30° = the middle third of the wedges.
        let crit = self.nearest(FRONT_WEDGES / 3, 2 * FRONT_WEDGES / 3);
        out.set(Feature::Dc, crit.dmin_m);
        out.set(Feature::InvDc, 1.0 / crit.dmin_m);
        out.set(Feature::ThetaC, if crit.hit { crit.theta_rad } else { 0.0 });
        for (parts, n) in [(&PART2[..], 2usize), (&PART4[..], 4), (&PART8[..], 8)] {
            let per = FRONT_WEDGES / n;
            for (p, &(fd, ft)) in parts.iter().enumerate() {
                let h = self.nearest(p * per, (p + 1) * per);
                out.set(fd, h.dmin_m);
                out.set(ft, h.theta_rad);
            }
        }
        let safe = self.theta_safe(geom, pass, turn_flag);
        out.set(Feature::ThetaSafe, safe);
        out.set(Feature::SinThetaSafe, safe.sin());
        out.set(Feature::TurnFlag, turn_flag.signum() as f64);
    }

    /// Nearest hit among wedges `lo..hi`; a partition without hits reports max range at its
    /// centre bearing.
    fn nearest(&self, lo: usize, hi: usize) -> WedgeHit {
        let mut best: Option<WedgeHit> = None;
        for w in &self.wedges[lo..hi] {
            if !w.hit {
                continue;
            }
            best = match best {
                Some(b)
                    if b.dmin_m < w.dmin_m
                        || (b.dmin_m == w.dmin_m && b.fraction >= w.fraction) =>
                {
                    Some(b)
                }
                _ => Some(*w),
            };
        }
        best.unwrap_or(WedgeHit {
            dmin_m: self.wedges[lo].dmin_m,
            theta_rad: 0.5 * (self.wedges[lo].theta_rad + self.wedges[hi - 1].theta_rad),
            fraction: 0.0,
            hit: false,
        })
    }

    /// Free length of the lane of half-width D along bearing θ: the smallest along-lane
    /// distance of a scanned obstacle point inside the lane (capped at the look-ahead).
    fn lane_free_m(&self, pass: &FloorPass, max_range_m: f64, theta_rad: f64) -> f64 {
        let (s, c) = theta_rad.sin_cos();
        let mut free = self.safe_lookahead_m;
        for b in 0..BEAMS {
            let r = pass.beam_range_m[b];
            if r >= max_range_m {
                continue;
            }
            let (bc, bs) = (self.beam_cos[b], self.beam_sin[b]);
            let along = r * (bc * c + bs * s);
            let cross = r * (bs * c - bc * s);
            if along > 0.0 && along < free && cross.abs() < self.safe_clearance_m {
                free = along;
            }
        }
        free
    }

    /// Candidates 0°, ±1°, …, ±90°, nearest the heading first; at equal |θ| the side of the
    /// previous turn first (left, +θ, after a left turn or none), so avoidance keeps turning
    /// the same way in corners (thesis §3.2.1).
    fn theta_safe(&self, geom: &PassGeometry, pass: &FloorPass, turn_flag: i8) -> f64 {
        let first_sign = if turn_flag > 0 { -1.0 } else { 1.0 };
        let (mut best_theta, mut best_free) = (0.0, -1.0);
        for k in 0..=90 {
            for sign in [first_sign, -first_sign] {
                if k == 0 && sign != first_sign {
                    continue;
                }
                let theta = sign * (k as f64).to_radians();
                let free = self.lane_free_m(pass, geom.max_range_m, theta);
                if free >= self.safe_lookahead_m {
                    return theta;
                }
                if free > best_free {
                    best_free = free;
                    best_theta = theta;
                }
            }
        }
        best_theta
    }
}
