//! Shape descriptors of the free floor (thesis §3.2.3), on the bird's-eye grid in metres.
//!
//! The region is the 8-connected floor component of the grid that contains the robot (the
//! robot's body disc counts as floor). Its outer boundary is traced with the Moore /
//! chain-code inner-boundary follower (Sonka, Hlavac & Boyle, Alg. 6.6) through the cell
//! centres. Without smoothing the 8-connected staircase adds ≈ 5 % to the perimeter of a
//! disc and its curvature is a train of ±1/res spikes, but smoothing cuts corners, so two
//! scales are used: the perimeter is the length of the contour smoothed with a circular
//! Gaussian of σ = 1 sample (0.05 m; within 3 % on a disc and on a 30°-rotated rectangle),
//! curvature and the boundary statistics use σ = 3 samples (0.15 m). Curvature is the
//! turning angle between successive chords over their mean length, the discrete form of
//! κ = (x′y″ − y′x″)/(x′² + y′²)^{3/2}, signed so that convex parts are positive.
//!
//! Grid statistics (entropy, multiscale) use every valid cell, not only the region; the
//! landmark norms use the 16 visual-sonar sector ranges (so `SectorStage` runs first).
//! What does not depend on the frame is computed once in `new`: the valid-cell counts, the
//! mask of valid cells ahead of the robot (the entropy counts are then a branch-free sum),
//! and the mean and histogram bin of every (floor, valid) count pair of a block
//! (`BlockMeanTable`: the same expressions evaluated in advance, so the same bits without a
//! division and a libm `round` per block).

use std::f64::consts::PI;

use super::catalog::{Feature, FeatureVector, SECTOR_DMIN};
use super::pass::{FloorPass, PassGeometry};
use crate::geom::Vec2;

const SMOOTH_SIGMA: f64 = 3.0;
const SMOOTH_RADIUS: usize = 9;
/// The perimeter's lighter smoothing (see the module doc).
const PERIM_SIGMA: f64 = 1.0;
const PERIM_RADIUS: usize = 3;
/// Hysteresis for counting inflections: ±0.2 1/m (a 5 m radius) is above the residual
/// curvature noise of smoothed straight grid edges (≈ 0.05 1/m) and below any real bend.
const INFLECTION_HYSTERESIS_PER_M: f64 = 0.2;

/// Anticlockwise neighbour offsets (drow, dcol), 0 = east, 2 = north (row − 1).
const DIRS: [(i32, i32); 8] = [
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
];

/// Entropy in bits of a two-valued histogram with fraction `p` of ones.
pub fn entropy2_bits(p: f64) -> f64 {
    let h = |q: f64| if q > 0.0 { -q * q.log2() } else { 0.0 };
    h(p) + h(1.0 - p)
}

/// Region facts the moments stage and tests read after `process`.
#[derive(Debug, Clone, Copy, Default)]
pub struct RegionSummary {
    pub area_m2: f64,
    pub centroid: Vec2,
    pub axis_angle_rad: f64,
    pub perimeter_m: f64,
    pub hull_perimeter_m: f64,
    pub contour_len: usize,
}

#[derive(Debug, Clone)]
pub struct ShapeStage {
    n: usize,
    member: Vec<u8>,
    /// The flood fill's frontier test on a grid padded by one cell on every side: 1 for a
    /// floor cell not yet reached, 0 for the rest and the border (so a neighbour needs no
    /// bounds test).
    open: Vec<u8>,
    queue: Vec<u32>,
    contour: Vec<(u16, u16)>,
    pts: Vec<[f64; 2]>,
    smooth: Vec<[f64; 2]>,
    kappa: Vec<f64>,
    ds: Vec<f64>,
    scratch: Vec<f64>,
    hull_in: Vec<[f64; 2]>,
    hull: Vec<[f64; 2]>,
    kernel: [f64; 2 * SMOOTH_RADIUS + 1],
    kernel_perim: [f64; 2 * PERIM_RADIUS + 1],
    /// Floor and valid cell counts of the 2 × 2 blocks (multiscale statistics).
    block_floor: Vec<u16>,
    block_valid: Vec<u16>,
    /// 1 for the valid cells ahead of the robot (centre x > 0), for the front entropy.
    front_valid: Vec<u8>,
    /// Valid cells in all and ahead of the robot.
    valid_cells: usize,
    front_valid_cells: usize,
    block_means_2: BlockMeanTable,
    block_means_4: BlockMeanTable,
    pub summary: RegionSummary,
}

impl ShapeStage {
    pub fn new(geom: &PassGeometry) -> Self {
        let n = geom.grid.n;
        let cells = n * n;
        // The Moore follower visits a boundary cell at most 4 times; 4·cells bounds any
        // contour the grid can hold.
        let cap = 4 * cells;
        let mut kernel = [0.0; 2 * SMOOTH_RADIUS + 1];
        for (i, k) in kernel.iter_mut().enumerate() {
            let d = i as f64 - SMOOTH_RADIUS as f64;
            *k = (-0.5 * d * d / (SMOOTH_SIGMA * SMOOTH_SIGMA)).exp();
        }
        let s: f64 = kernel.iter().sum();
        kernel.iter_mut().for_each(|k| *k /= s);
        let mut kernel_perim = [0.0; 2 * PERIM_RADIUS + 1];
        for (i, k) in kernel_perim.iter_mut().enumerate() {
            let d = i as f64 - PERIM_RADIUS as f64;
            *k = (-0.5 * d * d / (PERIM_SIGMA * PERIM_SIGMA)).exp();
        }
        let s: f64 = kernel_perim.iter().sum();
        kernel_perim.iter_mut().for_each(|k| *k /= s);
        let g = &geom.grid;
        let front_valid: Vec<u8> = g
            .valid
            .iter()
            .zip(&g.centre_m)
            .map(|(&v, centre)| (v != 0 && centre[0] > 0.0) as u8)
            .collect();
        Self {
            n,
            valid_cells: g.valid.iter().filter(|&&v| v != 0).count(),
            front_valid_cells: front_valid.iter().filter(|&&v| v != 0).count(),
            front_valid,
            block_means_2: BlockMeanTable::new(4),
            block_means_4: BlockMeanTable::new(16),
            member: vec![0; cells],
            open: vec![0; (n + 2) * (n + 2)],
            queue: Vec::with_capacity(cells),
            contour: Vec::with_capacity(cap),
            pts: Vec::with_capacity(cap),
            smooth: Vec::with_capacity(cap),
            kappa: Vec::with_capacity(cap),
            ds: Vec::with_capacity(cap),
            scratch: Vec::with_capacity(cap),
            hull_in: Vec::with_capacity(cap),
            hull: Vec::with_capacity(2 * cap + 1),
            kernel,
            kernel_perim,
            block_floor: vec![0; (n / 2) * (n / 2)],
            block_valid: vec![0; (n / 2) * (n / 2)],
            summary: RegionSummary::default(),
        }
    }

    /// Shape features from `grid` (1 = floor, `n × n`, layout of [`PassGeometry`]).
    pub fn process(&mut self, geom: &PassGeometry, pass: &FloorPass, out: &mut FeatureVector) {
        self.process_grid(geom, &pass.grid, out);
        self.grid_statistics(geom, &pass.grid, out);
        self.landmarks(out);
    }

    /// The region-based part on an arbitrary binary grid (tests feed synthetic shapes).
    pub fn process_grid(&mut self, geom: &PassGeometry, grid: &[u8], out: &mut FeatureVector) {
        let g = &geom.grid;
        let res = g.resolution_m;
        self.flood_from_robot(geom, grid);
        // Region moments over cell centres.
        let (mut cnt, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        // The flood queue lists exactly the member cells: no scan of the whole grid.
        let n = self.n;
        for &e in &self.queue {
            let i = (e >> 16) as usize * n + (e & 0xffff) as usize;
            let [x, y] = g.centre_m[i];
            let (x, y) = (x as f64, y as f64);
            cnt += 1.0;
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
        }
        let zero = |out: &mut FeatureVector| {
            for f in SHAPE_REGION_FEATURES {
                out.set(*f, 0.0);
            }
        };
        if cnt == 0.0 {
            self.summary = RegionSummary::default();
            zero(out);
            return;
        }
        let (cx, cy) = (sx / cnt, sy / cnt);
        let mu20 = sxx / cnt - cx * cx;
        let mu02 = syy / cnt - cy * cy;
        let mu11 = sxy / cnt - cx * cy;
        let axis = 0.5 * (2.0 * mu11).atan2(mu20 - mu02);
        let area = cnt * res * res;

        self.trace_contour();
        let m = self.contour.len();
        if m < 3 {
            self.summary = RegionSummary {
                area_m2: area,
                centroid: Vec2::new(cx, cy),
                axis_angle_rad: axis,
                ..Default::default()
            };
            zero(out);
            return;
        }
        self.pts.clear();
        for &(r, c) in &self.contour {
            let p = g.cell_centre(r as usize, c as usize);
            self.pts.push([p.x, p.y]);
        }
        self.smooth.clear();
        for i in 0..m {
            let (mut x, mut y) = (0.0, 0.0);
            for (k, w) in self.kernel.iter().enumerate() {
                let j = (i + m * SMOOTH_RADIUS + k - SMOOTH_RADIUS) % m;
                x += w * self.pts[j][0];
                y += w * self.pts[j][1];
            }
            self.smooth.push([x, y]);
        }
        // Orientation from the smoothed contour; perimeter from the lightly smoothed one.
        let mut twice_area = 0.0;
        for i in 0..m {
            let a = self.smooth[i];
            let b = self.smooth[(i + 1) % m];
            twice_area += a[0] * b[1] - b[0] * a[1];
        }
        let light = |i: usize| {
            let (mut x, mut y) = (0.0, 0.0);
            for (k, w) in self.kernel_perim.iter().enumerate() {
                let j = (i + m * PERIM_RADIUS + k - PERIM_RADIUS) % m;
                x += w * self.pts[j][0];
                y += w * self.pts[j][1];
            }
            [x, y]
        };
        let first = light(0);
        let (mut perim, mut prev) = (0.0, first);
        for i in 1..=m {
            let q = if i == m { first } else { light(i) };
            perim += (q[0] - prev[0]).hypot(q[1] - prev[1]);
            prev = q;
        }
        let orient = if twice_area >= 0.0 { 1.0 } else { -1.0 };
        // Curvature.
        self.kappa.clear();
        self.ds.clear();
        for i in 0..m {
            let p = self.smooth[(i + m - 1) % m];
            let q = self.smooth[i];
            let r = self.smooth[(i + 1) % m];
            let (ax, ay) = (q[0] - p[0], q[1] - p[1]);
            let (bx, by) = (r[0] - q[0], r[1] - q[1]);
            let d0 = ax.hypot(ay);
            let d1 = bx.hypot(by);
            let ds = 0.5 * (d0 + d1);
            // Turning angle over arc length: exact for the polygon whatever the spacing of
            // its vertices (the chain code alternates steps of 1 and √2 cells, which the
            // central-difference formula mistakes for curvature).
            let k = if ds > 0.0 {
                orient * (ax * by - ay * bx).atan2(ax * bx + ay * by) / ds
            } else {
                0.0
            };
            self.kappa.push(k);
            self.ds.push(ds);
        }
        let (mean, var, kmin, kmax) = stats(&self.kappa);
        out.set(Feature::CurvMean, mean);
        out.set(Feature::CurvMedian, median(&self.kappa, &mut self.scratch));
        out.set(Feature::CurvVar, var);
        out.set(Feature::CurvStd, var.sqrt());
        out.set(Feature::CurvMax, kmax);
        out.set(Feature::CurvMin, kmin);
        out.set(Feature::CurvInflections, inflections(&self.kappa) as f64);
        let bend: f64 = self
            .kappa
            .iter()
            .zip(&self.ds)
            .map(|(k, d)| k * k * d)
            .sum();
        out.set(
            Feature::BendingEnergy,
            if perim > 0.0 { bend / perim } else { 0.0 },
        );

        // Boundary-to-centroid distances (reuse `kappa`'s sibling buffer `ds`).
        self.ds.clear();
        for p in &self.smooth {
            self.ds.push((p[0] - cx).hypot(p[1] - cy));
        }
        let (dmean, dvar, dmin, dmax) = stats(&self.ds);
        out.set(Feature::DistMean, dmean);
        out.set(Feature::DistMedian, median(&self.ds, &mut self.scratch));
        out.set(Feature::DistMax, dmax);
        out.set(Feature::DistMin, dmin);
        let (mut m3, mut m4) = (0.0, 0.0);
        for d in &self.ds {
            let e = d - dmean;
            m3 += e * e * e;
            m4 += e * e * e * e;
        }
        m3 /= m as f64;
        m4 /= m as f64;
        // A spread below 1 µm is a perfect circle up to rounding: no shape to the histogram.
        let (skew, kurt) = if dvar > 1e-12 {
            (m3 / dvar.powf(1.5), m4 / (dvar * dvar))
        } else {
            (0.0, 0.0)
        };
        out.set(Feature::DistSkewness, skew);
        out.set(Feature::DistKurtosis, kurt);

        out.set(Feature::Thinness, 4.0 * PI * area / (perim * perim));
        out.set(Feature::AreaPerimeter, area / perim);
        // Bounding box along the principal axes, over the cell centres of the boundary plus
        // half a cell on each side (exact for an axis-aligned rectangle of cells).
        let (ca, sa) = (axis.cos(), axis.sin());
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &self.pts {
            let u = p[0] * ca + p[1] * sa;
            let v = -p[0] * sa + p[1] * ca;
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let bbox = (u1 - u0 + res) * (v1 - v0 + res);
        out.set(Feature::Rectangularity, area / bbox);
        let hull_p = self.hull_perimeter();
        let temp = if perim > hull_p {
            1.0 / (2.0 * perim / (perim - hull_p)).log2()
        } else {
            0.0
        };
        out.set(Feature::Temperature, temp);
        out.set(Feature::Symmetry, self.symmetry(geom, cx, cy, axis));
        self.summary = RegionSummary {
            area_m2: area,
            centroid: Vec2::new(cx, cy),
            axis_angle_rad: axis,
            perimeter_m: perim,
            hull_perimeter_m: hull_p,
            contour_len: m,
        };
    }

    fn flood_from_robot(&mut self, geom: &PassGeometry, grid: &[u8]) {
        let n = self.n;
        self.member.fill(0);
        self.queue.clear();
        let Some(start) = geom.grid.cell_of(Vec2::new(0.0, 0.0)) else {
            return;
        };
        if grid[start] == 0 {
            return;
        }
        let p = n + 2;
        for (row, line) in grid.chunks_exact(n).enumerate() {
            let open = &mut self.open[(row + 1) * p + 1..][..n];
            for (o, &g) in open.iter_mut().zip(line) {
                *o = (g != 0) as u8;
            }
        }
        // Padded-index offsets of the 8 neighbours, in `DIRS` order (the visiting order,
        // hence the queue's, is that of the plain bounds-tested version).
        let offsets = DIRS.map(|(dr, dc)| dr as isize * p as isize + dc as isize);
        self.member[start] = 1;
        self.open[(start / n + 1) * p + start % n + 1] = 0;
        // Queue entries are (row << 16 | col): no division per visited cell (the `i / n`
        // of a plain index was the hottest instruction of the shape stage in a profile).
        let pack = |r: usize, c: usize| ((r as u32) << 16) | c as u32;
        self.queue.push(pack(start / n, start % n));
        // Borrowed apart, so the slices' pointers and lengths stay in registers across the
        // pushes instead of being reloaded from `self` for every neighbour.
        let (open, member, queue) = (&mut self.open[..], &mut self.member[..], &mut self.queue);
        let mut head = 0;
        while head < queue.len() {
            let e = queue[head];
            head += 1;
            let (r, c) = ((e >> 16) as usize, (e & 0xffff) as usize);
            let centre = (r + 1) * p + c + 1;
            for (&(dr, dc), &off) in DIRS.iter().zip(&offsets) {
                let j = centre.wrapping_add_signed(off);
                if open[j] != 0 {
                    open[j] = 0;
                    let (rr, cc) = (
                        r.wrapping_add_signed(dr as isize),
                        c.wrapping_add_signed(dc as isize),
                    );
                    member[rr * n + cc] = 1;
                    queue.push(pack(rr, cc));
                }
            }
        }
    }

    fn is_member(&self, r: i32, c: i32) -> bool {
        let n = self.n as i32;
        r >= 0 && c >= 0 && r < n && c < n && self.member[(r * n + c) as usize] != 0
    }

    /// Sonka's inner boundary tracing (8-connectivity) from the raster-first member cell.
    fn trace_contour(&mut self) {
        self.contour.clear();
        let Some(first) = self.member.iter().position(|&v| v != 0) else {
            return;
        };
        let n = self.n;
        let (mut r, mut c) = ((first / n) as i32, (first % n) as i32);
        self.contour.push((r as u16, c as u16));
        let mut dir = 7usize;
        let cap = self.contour.capacity();
        loop {
            let start = if dir % 2 == 0 {
                (dir + 7) % 8
            } else {
                (dir + 6) % 8
            };
            let mut found = false;
            for i in 0..8 {
                let d = (start + i) % 8;
                let (rr, cc) = (r + DIRS[d].0, c + DIRS[d].1);
                if self.is_member(rr, cc) {
                    r = rr;
                    c = cc;
                    dir = d;
                    found = true;
                    break;
                }
            }
            if !found {
                return; // a single isolated cell
            }
            self.contour.push((r as u16, c as u16));
            let k = self.contour.len();
            if k >= 4
                && self.contour[k - 1] == self.contour[1]
                && self.contour[k - 2] == self.contour[0]
            {
                self.contour.truncate(k - 2);
                return;
            }
            if k >= cap {
                return;
            }
        }
    }

    /// Andrew's monotone chain over the smoothed boundary; returns the hull perimeter.
    fn hull_perimeter(&mut self) -> f64 {
        self.hull_in.clear();
        self.hull_in.extend_from_slice(&self.smooth);
        self.hull_in
            .sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        self.hull.clear();
        for &p in &self.hull_in {
            while self.hull.len() >= 2
                && cross(
                    self.hull[self.hull.len() - 2],
                    self.hull[self.hull.len() - 1],
                    p,
                ) <= 0.0
            {
                self.hull.pop();
            }
            self.hull.push(p);
        }
        let lower = self.hull.len() + 1;
        for &p in self.hull_in.iter().rev().skip(1) {
            while self.hull.len() >= lower
                && cross(
                    self.hull[self.hull.len() - 2],
                    self.hull[self.hull.len() - 1],
                    p,
                ) <= 0.0
            {
                self.hull.pop();
            }
            self.hull.push(p);
        }
        // The chain ends where it started; its length is the closed hull's perimeter.
        self.hull
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum()
    }

    /// Overlap / union of the region and its mirror image about the major axis.
    fn symmetry(&self, geom: &PassGeometry, cx: f64, cy: f64, axis: f64) -> f64 {
        let g = &geom.grid;
        let (c2, s2) = ((2.0 * axis).cos(), (2.0 * axis).sin());
        let (mut count, mut overlap) = (0usize, 0usize);
        let n = self.n;
        for &e in &self.queue {
            let i = (e >> 16) as usize * n + (e & 0xffff) as usize;
            count += 1;
            let [x, y] = g.centre_m[i];
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let q = Vec2::new(cx + c2 * dx + s2 * dy, cy + s2 * dx - c2 * dy);
            if let Some(j) = g.cell_of(q) {
                overlap += self.member[j] as usize;
            }
        }
        if count == 0 {
            return 0.0;
        }
        overlap as f64 / (2 * count - overlap) as f64
    }

    fn grid_statistics(&mut self, geom: &PassGeometry, grid: &[u8], out: &mut FeatureVector) {
        let g = &geom.grid;
        // Branch-free integer counts (the valid ones are the geometry's, counted in `new`).
        let (valid, fvalid) = (self.valid_cells, self.front_valid_cells);
        let (mut floor, mut ffloor) = (0usize, 0usize);
        for ((&v, &front), &cell) in g.valid.iter().zip(&self.front_valid).zip(grid) {
            floor += v as usize * cell as usize;
            ffloor += front as usize * cell as usize;
        }
        let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        out.set(Feature::EntropyImage, entropy2_bits(frac(floor, valid)));
        out.set(Feature::EntropyFront, entropy2_bits(frac(ffloor, fvalid)));
        let ((s1, e1), (s2, e2)) = self.multiscale(geom, grid);
        out.set(Feature::Ms1Std, s1);
        out.set(Feature::Ms1Entropy, e1);
        out.set(Feature::Ms2Std, s2);
        out.set(Feature::Ms2Entropy, e2);
    }

    fn landmarks(&self, out: &mut FeatureVector) {
        let mut pts = [[0.0f64; 2]; 16];
        let (mut mx, mut my) = (0.0, 0.0);
        for (s, f) in SECTOR_DMIN.iter().enumerate() {
            let az = s as f64 * PI / 8.0;
            let d = out.get(*f);
            pts[s] = [d * az.cos(), d * az.sin()];
            mx += pts[s][0] / 16.0;
            my += pts[s][1] / 16.0;
        }
        let norm2: f64 = pts.iter().map(|p| p[0] * p[0] + p[1] * p[1]).sum();
        let centred2: f64 = pts
            .iter()
            .map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2))
            .sum();
        let centred1: f64 = pts.iter().map(|p| (p[0] - mx).hypot(p[1] - my)).sum();
        out.set(Feature::LandmarkNorm, norm2.sqrt());
        out.set(Feature::LandmarkRms, (centred2 / 16.0).sqrt());
        out.set(Feature::LandmarkMean, centred1 / 16.0);
        out.set(Feature::LandmarkCentroid, centred2.sqrt());
    }
}

/// Features `process_grid` writes (zeroed when the robot's cell is not floor).
const SHAPE_REGION_FEATURES: &[Feature] = &[
    Feature::CurvMean,
    Feature::CurvMedian,
    Feature::CurvVar,
    Feature::CurvStd,
    Feature::CurvMax,
    Feature::CurvMin,
    Feature::CurvInflections,
    Feature::BendingEnergy,
    Feature::DistMean,
    Feature::DistMedian,
    Feature::DistMax,
    Feature::DistMin,
    Feature::DistSkewness,
    Feature::DistKurtosis,
    Feature::Thinness,
    Feature::AreaPerimeter,
    Feature::Rectangularity,
    Feature::Temperature,
    Feature::Symmetry,
];

/// (mean, population variance, min, max); zeros for an empty slice.
fn stats(v: &[f64]) -> (f64, f64, f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0, 0.0, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    let min = v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, var, min, max)
}

/// Median (upper median for even lengths) via selection on a reused scratch copy.
fn median(v: &[f64], scratch: &mut Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    scratch.clear();
    scratch.extend_from_slice(v);
    let mid = scratch.len() / 2;
    *scratch.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
}

/// Sign changes of κ around the closed boundary, with hysteresis.
fn inflections(kappa: &[f64]) -> usize {
    let t = INFLECTION_HYSTERESIS_PER_M;
    let Some(start) = kappa.iter().position(|k| k.abs() > t) else {
        return 0;
    };
    let mut state = kappa[start] > 0.0;
    let mut count = 0;
    for i in 1..=kappa.len() {
        let k = kappa[(start + i) % kappa.len()];
        if (state && k < -t) || (!state && k > t) {
            state = !state;
            count += 1;
        }
    }
    count
}

/// The mean `floor / valid` of a block of `levels` cells and its histogram bin
/// `round(mean · levels)` for every pair of counts, computed once instead of a division and
/// a libm `round` call per block (the same expressions, so the same bits).
#[derive(Debug, Clone)]
struct BlockMeanTable {
    levels: usize,
    mean: Vec<f64>,
    bin: Vec<u8>,
}

impl BlockMeanTable {
    fn new(levels: usize) -> Self {
        let side = levels + 1;
        let (mut mean, mut bin) = (vec![0.0; side * side], vec![0; side * side]);
        for floor in 0..side {
            for valid in 1..side {
                let v = floor as f64 / valid as f64;
                mean[floor * side + valid] = v;
                bin[floor * side + valid] = (v * levels as f64).round() as u8;
            }
        }
        Self { levels, mean, bin }
    }

    /// Table index of `floor` of `valid` cells (both at most `levels`).
    fn index(&self, floor: u32, valid: u32) -> usize {
        floor as usize * (self.levels + 1) + valid as usize
    }
}

/// Running (count, Σv, Σv², histogram) of block means for one block size.
#[derive(Default)]
struct BlockStats {
    count: usize,
    sum: f64,
    sum2: f64,
    hist: [usize; 17],
}

impl BlockStats {
    /// Adds a block with `floor` of its `valid` cells floor; blocks without valid cells
    /// do not count. Block values are rounded to the `levels + 1` values a full block takes.
    fn add(&mut self, floor: u32, valid: u32, means: &BlockMeanTable) {
        if valid == 0 {
            return;
        }
        let i = means.index(floor, valid);
        let v = means.mean[i];
        self.count += 1;
        self.sum += v;
        self.sum2 += v * v;
        self.hist[means.bin[i] as usize] += 1;
    }

    /// (std, entropy in bits).
    fn finish(&self, levels: usize) -> (f64, f64) {
        if self.count == 0 {
            return (0.0, 0.0);
        }
        let count = self.count as f64;
        let mean = self.sum / count;
        let std = (self.sum2 / count - mean * mean).max(0.0).sqrt();
        let entropy = self.hist[..=levels]
            .iter()
            .filter(|&&h| h > 0)
            .map(|&h| {
                let p = h as f64 / count;
                -p * p.log2()
            })
            .sum();
        (std, entropy)
    }
}

impl ShapeStage {
    /// (std, entropy in bits) of the block means of the valid cells for blocks of 2 × 2
    /// and 4 × 4 cells, in one pass: the 2 × 2 block counts are summed from the grid, the
    /// 4 × 4 ones from those (a 4-block is the four 2-blocks it covers).
    fn multiscale(&mut self, geom: &PassGeometry, grid: &[u8]) -> ((f64, f64), (f64, f64)) {
        let g = &geom.grid;
        let n = g.n;
        let n2 = n / 2;
        let mut s2 = BlockStats::default();
        for br in 0..n2 {
            let (a, b) = (2 * br * n, (2 * br + 1) * n);
            for bc in 0..n2 {
                let c = 2 * bc;
                let (mut floor, mut valid) = (0u32, 0u32);
                for i in [a + c, a + c + 1, b + c, b + c + 1] {
                    let v = g.valid[i] as u32;
                    valid += v;
                    floor += v * grid[i] as u32;
                }
                self.block_floor[br * n2 + bc] = floor as u16;
                self.block_valid[br * n2 + bc] = valid as u16;
                s2.add(floor, valid, &self.block_means_2);
            }
        }
        let mut s4 = BlockStats::default();
        for br in 0..n / 4 {
            let (a, b) = (2 * br * n2, (2 * br + 1) * n2);
            for bc in 0..n / 4 {
                let c = 2 * bc;
                let (mut floor, mut valid) = (0u32, 0u32);
                for i in [a + c, a + c + 1, b + c, b + c + 1] {
                    floor += self.block_floor[i] as u32;
                    valid += self.block_valid[i] as u32;
                }
                s4.add(floor, valid, &self.block_means_4);
            }
        }
        (
            s2.finish(self.block_means_2.levels),
            s4.finish(self.block_means_4.levels),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::omni::{LutParams, OmniLut, OmniRig};

    fn geometry() -> PassGeometry {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480");
        let rig = OmniRig::load(&dir.join("rig.toml")).unwrap();
        let lut = OmniLut::new(&rig, LutParams::default()).unwrap();
        PassGeometry::new(&rig, &lut)
    }

    /// Grid with the cells whose centre satisfies `inside` set.
    fn grid_of(geom: &PassGeometry, inside: impl Fn(f64, f64) -> bool) -> Vec<u8> {
        let g = &geom.grid;
        (0..g.n * g.n)
            .map(|i| {
                let [x, y] = g.centre_m[i];
                inside(x as f64, y as f64) as u8
            })
            .collect()
    }

    /// A disc of radius 1.5 m against closed forms: perimeter 2πR, curvature 1/R, bending
    /// energy 1/R², thinness 1, rectangularity π/4, symmetry 1, boundary distance R. The
    /// 0.05 m cells allow 3 % on lengths and mean curvature and 5 % on ratios; bending
    /// energy is the mean of κ², so the staircase roughness left after the σ = 0.15 m
    /// smoothing adds its variance: measured +6 %, allowed 8 %.
    #[test]
    fn disc_matches_closed_forms() {
        let geom = geometry();
        let r = 1.5;
        let grid = grid_of(&geom, |x, y| x.hypot(y) <= r);
        let mut st = ShapeStage::new(&geom);
        let mut out = FeatureVector::default();
        st.process_grid(&geom, &grid, &mut out);
        let close = |got: f64, want: f64, rel: f64, what: &str| {
            assert!(
                (got - want).abs() <= rel * want.abs(),
                "{what}: {got} vs {want}"
            );
        };
        close(st.summary.perimeter_m, 2.0 * PI * r, 0.03, "perimeter");
        close(st.summary.area_m2, PI * r * r, 0.03, "area");
        close(out.get(Feature::CurvMean), 1.0 / r, 0.03, "mean curvature");
        close(
            out.get(Feature::CurvMedian),
            1.0 / r,
            0.1,
            "median curvature",
        );
        close(
            out.get(Feature::BendingEnergy),
            1.0 / (r * r),
            0.08,
            "bending energy",
        );
        close(out.get(Feature::DistMean), r, 0.03, "boundary distance");
        close(out.get(Feature::Thinness), 1.0, 0.05, "thinness");
        close(
            out.get(Feature::Rectangularity),
            PI / 4.0,
            0.05,
            "rectangularity",
        );
        close(out.get(Feature::Symmetry), 1.0, 0.05, "symmetry");
        assert_eq!(out.get(Feature::CurvInflections), 0.0);
        assert!(
            out.get(Feature::CurvMin) > 0.0,
            "a disc is convex everywhere"
        );
        assert!(out.get(Feature::Temperature) < 0.2);
        assert!(st.summary.centroid.norm() < 0.01);
    }

    /// A 4 m × 1 m rectangle: axis-aligned, rectangularity 1 within 1 %; rotated by 30°, the
    /// principal axis is the long side within 1°, thinness 4π·4/10² within 7 % (the contour runs
    /// through the boundary cell centres, half a cell inside the edge: P measured 2.4 % short,
    /// so 4πA/P² is 5 % high) and
    /// rectangularity within 7 % of 1 (the bounding box spans the boundary cell centres plus
    /// one cell, exact on axis-aligned edges, up to one cell too wide on slanted ones: 4.25
    /// instead of 4 m² measured). A plus-shaped region is non-convex: inflections, negative
    /// curvature and a positive temperature.
    #[test]
    fn rectangle_and_cross() {
        let geom = geometry();
        let a = 30f64.to_radians();
        let (c, s) = (a.cos(), a.sin());
        let grid = grid_of(&geom, |x, y| {
            let (u, v) = (x * c + y * s, -x * s + y * c);
            u.abs() <= 2.0 && v.abs() <= 0.5
        });
        let mut st = ShapeStage::new(&geom);
        let mut out = FeatureVector::default();
        st.process_grid(&geom, &grid, &mut out);
        assert!((st.summary.axis_angle_rad - a).abs() < 1f64.to_radians());
        assert!((out.get(Feature::Rectangularity) - 1.0).abs() < 0.07);
        let thin = 4.0 * PI * 4.0 / 100.0;
        assert!((out.get(Feature::Thinness) - thin).abs() < 0.07 * thin);
        assert!(out.get(Feature::Symmetry) > 0.95);

        let aligned = grid_of(&geom, |x, y| x.abs() <= 2.0 && y.abs() <= 0.5);
        st.process_grid(&geom, &aligned, &mut out);
        assert!((out.get(Feature::Rectangularity) - 1.0).abs() < 0.01);
        assert!(st.summary.axis_angle_rad.abs() < 1e-9);

        let cross = grid_of(&geom, |x, y| {
            (x.abs() <= 2.0 && y.abs() <= 0.4) || (x.abs() <= 0.4 && y.abs() <= 2.0)
        });
        st.process_grid(&geom, &cross, &mut out);
        assert!(out.get(Feature::CurvInflections) >= 8.0);
        assert!(out.get(Feature::CurvMin) < 0.0);
        assert!(out.get(Feature::Temperature) > 0.0);
        assert!(st.summary.hull_perimeter_m < st.summary.perimeter_m);
    }

    #[test]
    fn entropy_of_two_levels() {
        assert_eq!(entropy2_bits(0.5), 1.0);
        assert_eq!(entropy2_bits(0.0), 0.0);
        assert_eq!(entropy2_bits(1.0), 0.0);
        assert!((entropy2_bits(0.25) - 0.811_278_124_459_132_9).abs() < 1e-12);
    }
}
