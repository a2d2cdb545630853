//! The one pass over the floor image that every feature stage reads from.
//!
//! `PassGeometry` is built once from the rig and the LUT: a compact table of the floor pixels
//! nearer than the LUT's max range (their visual-sonar segment, front wedge, panoramic column,
//! bird's-eye grid cell, area weight and floor point), and the geometry of the bird's-eye grid
//! (0.05 m cells over the disc of max range; 120 × 120 for 3 m). Per frame,
//! `FloorPass::process` walks that table once (≈ 0.2 M pixels on the 640 × 480 rig) and fills
//! the area sums of every segment, wedge and column, the floor moments, the binary grid and a
//! 1° polar scan of the first non-floor grid cell. One pass instead of one per stage because
//! the pixel loop, not the arithmetic, is the cost: all features take 0.44–0.45 ms a frame
//! (release, `perception/features` on the 30 bench frames' masks).
//!
//! The pixels of a row share their panoramic column for long runs, so the open column's floor
//! sum is kept in a register (`SlotSum`) and written back when the column changes, rather than
//! each `column_floor_m2[c] += a` waiting on the store before it (the hottest statement in a
//! profile otherwise); every sum gets the same additions in the same order, so the output is
//! bit-identical. The cell and segment sums, whose slot changes every few pixels, are summed in
//! place: there a mispredicted branch per change costs more than the store round trip.
//!
//! Grid layout: cell (row, col), index `row·n + col`; row 0 is the far front (x = +R), col 0
//! the far left (y = +R), so the grid reads like the bird's-eye view with forward up. The
//! robot's body disc (inside the LUT's body mask, ≈ 0.26 m) is counted as floor: the robot
//! stands on free floor, and it keeps the floor region around the robot connected.

use std::f64::consts::PI;

use crate::geom::Vec2;
use crate::omni::lut::{NO_BIN, NO_SECTOR};
use crate::omni::{OmniLut, OmniRig};

/// Marks "no segment / wedge / cell" in the u16 tables.
pub const NONE16: u16 = u16::MAX;
/// Front wedges of 2.5°: 72 across [−90°, 90°], so the 2/4/8 partitions (90°, 45°, 22.5°)
/// and the ±30° critical zone are unions of whole wedges.
/// 2.5° rather than 7.5°: with 7.5° wedges a wall seen at a grazing angle at the ±90° edge
/// of the half plane spans ~0.3 m of range inside one wedge and its segments fill late,
/// which put 4 % of 210 random poses outside max(0.1 m, 10 %) of the true dmin.
pub const FRONT_WEDGES: usize = 72;
pub const FRONT_WEDGE_RAD: f64 = PI / FRONT_WEDGES as f64;
/// Panoramic columns of 45° (thesis Fig. 3.6).
pub const COLUMNS: usize = 8;
/// Polar scan beams of 1°, beam b covering azimuth [b − 180°, b − 179°).
pub const BEAMS: usize = 360;

/// Grid cell size. 0.05 m: 120 × 120 cells for 3 m (14 400, cheap to scan every frame)
/// while a 0.3 m box still covers 6 × 6 cells.
pub const GRID_RESOLUTION_M: f64 = 0.05;

#[derive(Debug, Clone, Copy)]
pub struct PixelEntry {
    pub index: u32,
    /// `sector·bins + bin` of the 16-sector sonar, or [`NONE16`].
    pub seg16: u16,
    /// `wedge·bins + bin` of the front wedges, or [`NONE16`] behind the robot.
    pub front_seg: u16,
    /// Grid cell, or [`NONE16`] when the pixel's cell centre lies beyond max range.
    pub cell: u16,
    pub column: u8,
    pub area_m2: f32,
    pub x_m: f32,
    pub y_m: f32,
    pub azimuth_rad: f32,
}

/// Everything about the frame that does not depend on the frame.
#[derive(Debug, Clone)]
pub struct PassGeometry {
    pub width_px: usize,
    pub height_px: usize,
    pub sectors: usize,
    pub bins: usize,
    pub bin_width_m: f64,
    pub max_range_m: f64,
    /// Smallest floor range the camera sees (the body mask edge).
    pub body_range_m: f64,
    pub pixels: Vec<PixelEntry>,
    /// Total area of each 16-sector segment (pixels nearer than max range).
    pub seg16_area_m2: Vec<f64>,
    /// Total area of each front-wedge segment.
    pub front_area_m2: Vec<f64>,
    /// Total area of each panoramic column within max range.
    pub column_area_m2: [f64; COLUMNS],
    pub grid: GridGeometry,
}

#[derive(Debug, Clone)]
pub struct GridGeometry {
    pub n: usize,
    pub resolution_m: f64,
    /// `1 / resolution_m`.
    pub cells_per_m: f64,
    pub half_extent_m: f64,
    /// 1 if the cell centre lies within max range.
    pub valid: Vec<u8>,
    /// 1 if the cell lies in the robot's body disc (always floor).
    pub body: Vec<u8>,
    /// Total pixel area falling into each cell.
    pub cell_area_m2: Vec<f64>,
    /// For valid cells no pixel falls into (near max range a pixel covers more than a cell):
    /// the pixel seen at the cell centre, or `u32::MAX`.
    pub sample_pixel: Vec<u32>,
    /// Cell centres in the robot frame.
    pub centre_m: Vec<[f32; 2]>,
    pub range_m: Vec<f32>,
    /// First polar-scan beam a cell covers and how many (its angular width as seen from the
    /// robot, so a near cell blocks several 1° beams).
    pub beam_lo: Vec<u16>,
    pub beam_count: Vec<u16>,
}

impl GridGeometry {
    pub fn cell_centre(&self, row: usize, col: usize) -> Vec2 {
        let r = self.half_extent_m;
        Vec2::new(
            r - (row as f64 + 0.5) * self.resolution_m,
            r - (col as f64 + 0.5) * self.resolution_m,
        )
    }

    /// Cell of robot-frame point `p`, if inside the grid square.
    pub fn cell_of(&self, p: Vec2) -> Option<usize> {
        let r = self.half_extent_m;
        let row = self.cells_from_edge(r - p.x)?;
        let col = self.cells_from_edge(r - p.y)?;
        if row >= self.n || col >= self.n {
            return None;
        }
        Some(row * self.n + col)
    }

    /// `⌊d / resolution⌋` for a distance `d_m` from the grid's top or left edge, `None` when
    /// negative (or NaN). The quotient is taken as a product with the reciprocal, which is
    /// within 1e-13 of the exact quotient on the grid's scale (|d| / res ≤ 2n): away from an
    /// integer by more than 1e-6 both truncate to the same integer, and only nearer to one
    /// is the division done (a division per coordinate was the hottest instruction of the
    /// symmetry measure, which looks up one reflected point per region cell).
    fn cells_from_edge(&self, d_m: f64) -> Option<usize> {
        const MARGIN: f64 = 1e-6;
        let approx = d_m * self.cells_per_m;
        if approx >= MARGIN {
            // u32, not usize: one conversion instruction on x86-64 (a saturated huge value
            // leaves a negative fraction and takes the division).
            let k = approx as u32;
            let frac = approx - k as f64;
            if frac > MARGIN && frac < 1.0 - MARGIN {
                return Some(k as usize);
            }
        }
        let exact = d_m / self.resolution_m;
        // Negative (or NaN) values are outside; on the rest truncation is floor, without
        // the library call `f64::floor` compiles to on baseline x86-64.
        if !(exact >= 0.0) {
            return None;
        }
        Some(exact as usize)
    }
}

/// Column (0-based) of azimuth `az` (rad): column 0 = [135°, 180°], then clockwise in 45°
/// steps to column 7 = [−180°, −135°), so columns 1..8 run left to right across a panorama
/// centred on the heading and pairs (1, 8), (2, 7), (3, 6), (4, 5) mirror each other.
pub fn column_of_azimuth(az_rad: f64) -> usize {
    let k = ((PI - az_rad) / (PI / 4.0)).floor();
    (k.max(0.0) as usize).min(COLUMNS - 1)
}

/// Front wedge of azimuth `az` (rad), 0 = rightmost [−90°, −82.5°), or `None` behind.
pub fn front_wedge_of_azimuth(az_rad: f64) -> Option<usize> {
    if !(-PI / 2.0..=PI / 2.0).contains(&az_rad) {
        return None;
    }
    Some((((az_rad + PI / 2.0) / FRONT_WEDGE_RAD) as usize).min(FRONT_WEDGES - 1))
}

pub fn beam_of_azimuth(az_rad: f64) -> usize {
    ((az_rad.to_degrees() + 180.0).floor() as i64).rem_euclid(BEAMS as i64) as usize
}

impl PassGeometry {
    pub fn new(rig: &OmniRig, lut: &OmniLut) -> Self {
        let lp = lut.params();
        let (sectors, bins, max_range_m) = (lp.sectors, lp.radial_bins, lp.max_range_m);
        let bin_width_m = max_range_m / bins as f64;
        let n = (2.0 * max_range_m / GRID_RESOLUTION_M).ceil() as usize;
        let half_extent_m = n as f64 * GRID_RESOLUTION_M / 2.0;
        let cells = n * n;
        let mut grid = GridGeometry {
            n,
            resolution_m: GRID_RESOLUTION_M,
            cells_per_m: 1.0 / GRID_RESOLUTION_M,
            half_extent_m,
            valid: vec![0; cells],
            body: vec![0; cells],
            cell_area_m2: vec![0.0; cells],
            sample_pixel: vec![u32::MAX; cells],
            centre_m: vec![[0.0; 2]; cells],
            range_m: vec![0.0; cells],
            beam_lo: vec![0; cells],
            beam_count: vec![0; cells],
        };
        let body_range_m = lut
            .floor_pixels()
            .iter()
            .map(|p| (p.x_m as f64).hypot(p.y_m as f64))
            .fold(f64::INFINITY, f64::min);
        for row in 0..n {
            for col in 0..n {
                let i = row * n + col;
                let c = grid.cell_centre(row, col);
                let r = c.norm();
                grid.centre_m[i] = [c.x as f32, c.y as f32];
                grid.range_m[i] = r as f32;
                if r <= max_range_m {
                    grid.valid[i] = 1;
                }
                if r < body_range_m {
                    grid.body[i] = 1;
                }
                // Angular half-width of the cell: half its side over its range, at least
                // half a beam so every cell blocks the beam of its centre.
                let half = if r > 0.0 {
                    (0.5 * GRID_RESOLUTION_M / r).atan()
                } else {
                    PI
                };
                let az = c.y.atan2(c.x);
                let lo = (az - half).to_degrees() + 180.0;
                let hi = (az + half).to_degrees() + 180.0;
                let lo_b = lo.floor() as i64;
                let count = ((hi.floor() as i64 - lo_b + 1).max(1) as usize).min(BEAMS);
                grid.beam_lo[i] = lo_b.rem_euclid(BEAMS as i64) as u16;
                grid.beam_count[i] = count as u16;
            }
        }
        let mut pixels = Vec::new();
        let mut seg16_area_m2 = vec![0.0; sectors * bins];
        let mut front_area_m2 = vec![0.0; FRONT_WEDGES * bins];
        let mut column_area_m2 = [0.0; COLUMNS];
        for p in lut.floor_pixels() {
            let (x, y) = (p.x_m as f64, p.y_m as f64);
            let range = x.hypot(y);
            if range >= max_range_m || p.bin == NO_BIN {
                continue;
            }
            let az = y.atan2(x);
            let area = p.area_m2 as f64;
            let seg16 = if p.sector != NO_SECTOR {
                let s = p.sector as usize * bins + p.bin as usize;
                seg16_area_m2[s] += area;
                s as u16
            } else {
                NONE16
            };
            let front_seg = match front_wedge_of_azimuth(az) {
                Some(w) => {
                    let s = w * bins + p.bin as usize;
                    front_area_m2[s] += area;
                    s as u16
                }
                None => NONE16,
            };
            let column = column_of_azimuth(az);
            column_area_m2[column] += area;
            let cell = match grid.cell_of(Vec2::new(x, y)) {
                Some(c) if grid.valid[c] == 1 => {
                    grid.cell_area_m2[c] += area;
                    c as u16
                }
                _ => NONE16,
            };
            pixels.push(PixelEntry {
                index: p.index,
                seg16,
                front_seg,
                cell,
                column: column as u8,
                area_m2: p.area_m2,
                x_m: p.x_m,
                y_m: p.y_m,
                azimuth_rad: az as f32,
            });
        }
        let (w, h) = (lut.width_px(), lut.height_px());
        for i in 0..cells {
            if grid.valid[i] == 0 || grid.body[i] == 1 || grid.cell_area_m2[i] > 0.0 {
                continue;
            }
            let [cx, cy] = grid.centre_m[i];
            let (row, col) = rig.pixel_of_floor_point(Vec2::new(cx as f64, cy as f64));
            let (row, col) = (row.round(), col.round());
            if row >= 0.0 && col >= 0.0 && (row as usize) < h && (col as usize) < w {
                let idx = lut.index(row as usize, col as usize);
                if lut.is_floor(idx) {
                    grid.sample_pixel[i] = idx as u32;
                }
            }
        }
        Self {
            width_px: w,
            height_px: h,
            sectors,
            bins,
            bin_width_m,
            max_range_m,
            body_range_m,
            pixels,
            seg16_area_m2,
            front_area_m2,
            column_area_m2,
            grid,
        }
    }
}

/// The running sum of one slot of a table of sums, held in a register while consecutive
/// pixels add to the same slot (the pixels of a row share their panoramic column for long
/// runs) and written back when the slot changes. Every slot receives the same additions
/// in the same order as with `sums[slot] += a`, so the sums are bit-identical; what goes is
/// the store-to-load round trip through memory that chained each addition to the previous one.
struct SlotSum {
    slot: usize,
    sum: f64,
}

impl SlotSum {
    /// Starts at slot 0 of `sums` (not empty).
    fn open(sums: &[f64]) -> Self {
        Self {
            slot: 0,
            sum: sums[0],
        }
    }

    #[inline(always)]
    fn add(&mut self, sums: &mut [f64], slot: usize, value: f64) {
        if slot != self.slot {
            sums[self.slot] = self.sum;
            self.slot = slot;
            self.sum = sums[slot];
        }
        self.sum += value;
    }

    /// Writes the open slot back.
    fn close(self, sums: &mut [f64]) {
        sums[self.slot] = self.sum;
    }
}

/// Per-frame sums, all sized in `new`.
#[derive(Debug, Clone)]
pub struct FloorPass {
    pub seg16_nonfloor_m2: Vec<f64>,
    pub front_nonfloor_m2: Vec<f64>,
    /// Non-floor area times azimuth, per front segment (for the obstacle bearing).
    pub front_nonfloor_az: Vec<f64>,
    pub column_floor_m2: [f64; COLUMNS],
    pub floor_area_m2: f64,
    pub obstacle_area_m2: f64,
    /// Raw moments of the floor (m^(2+p+q)), pixels within max range plus the body disc.
    pub m00: f64,
    pub m10: f64,
    pub m01: f64,
    pub m20: f64,
    pub m11: f64,
    pub m02: f64,
    /// Floor area per grid cell, then the binary grid (1 floor) over valid cells.
    pub cell_floor_m2: Vec<f64>,
    pub grid: Vec<u8>,
    /// Range of the first non-floor grid cell per 1° beam, `max_range_m` if none.
    pub beam_range_m: [f64; BEAMS],
}

impl FloorPass {
    pub fn new(geom: &PassGeometry) -> Self {
        Self {
            seg16_nonfloor_m2: vec![0.0; geom.seg16_area_m2.len()],
            front_nonfloor_m2: vec![0.0; geom.front_area_m2.len()],
            front_nonfloor_az: vec![0.0; geom.front_area_m2.len()],
            column_floor_m2: [0.0; COLUMNS],
            floor_area_m2: 0.0,
            obstacle_area_m2: 0.0,
            m00: 0.0,
            m10: 0.0,
            m01: 0.0,
            m20: 0.0,
            m11: 0.0,
            m02: 0.0,
            cell_floor_m2: vec![0.0; geom.grid.n * geom.grid.n],
            grid: vec![0; geom.grid.n * geom.grid.n],
            beam_range_m: [geom.max_range_m; BEAMS],
        }
    }

    /// `mask`: one byte per image pixel, non-zero = floor.
    pub fn process(&mut self, geom: &PassGeometry, mask: &[u8]) {
        self.seg16_nonfloor_m2.fill(0.0);
        self.front_nonfloor_m2.fill(0.0);
        self.front_nonfloor_az.fill(0.0);
        self.cell_floor_m2.fill(0.0);
        self.column_floor_m2 = [0.0; COLUMNS];
        let (mut floor_a, mut obst_a) = (0.0, 0.0);
        let (mut m10, mut m01, mut m20, mut m11, mut m02) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut column_floor = SlotSum::open(&self.column_floor_m2);
        for p in &geom.pixels {
            let a = p.area_m2 as f64;
            if mask[p.index as usize] != 0 {
                floor_a += a;
                let (x, y) = (p.x_m as f64, p.y_m as f64);
                let (ax, ay) = (a * x, a * y);
                m10 += ax;
                m01 += ay;
                m20 += ax * x;
                m11 += ax * y;
                m02 += ay * y;
                column_floor.add(&mut self.column_floor_m2, p.column as usize, a);
                if p.cell != NONE16 {
                    self.cell_floor_m2[p.cell as usize] += a;
                }
            } else {
                obst_a += a;
                if p.seg16 != NONE16 {
                    self.seg16_nonfloor_m2[p.seg16 as usize] += a;
                }
                if p.front_seg != NONE16 {
                    self.front_nonfloor_m2[p.front_seg as usize] += a;
                    self.front_nonfloor_az[p.front_seg as usize] += a * p.azimuth_rad as f64;
                }
            }
        }
        column_floor.close(&mut self.column_floor_m2);
        // The body disc of radius r: area πr², first moments 0, ∫x² = ∫y² = πr⁴/4.
        let rb = geom.body_range_m;
        let body_a = PI * rb * rb;
        let body_2 = PI * rb.powi(4) / 4.0;
        self.floor_area_m2 = floor_a;
        self.obstacle_area_m2 = obst_a;
        self.m00 = floor_a + body_a;
        self.m10 = m10;
        self.m01 = m01;
        self.m20 = m20 + body_2;
        self.m11 = m11;
        self.m02 = m02 + body_2;

        let g = &geom.grid;
        self.beam_range_m = [geom.max_range_m; BEAMS];
        for i in 0..self.grid.len() {
            let floor = if g.valid[i] == 0 {
                false
            } else if g.body[i] == 1 {
                true
            } else if g.cell_area_m2[i] > 0.0 {
                // Majority vote by area: a cell is floor when ≥ half its area is.
                self.cell_floor_m2[i] >= 0.5 * g.cell_area_m2[i]
            } else if g.sample_pixel[i] != u32::MAX {
                mask[g.sample_pixel[i] as usize] != 0
            } else {
                false
            };
            self.grid[i] = floor as u8;
            if g.valid[i] == 1 && !floor {
                let r = g.range_m[i] as f64;
                let lo = g.beam_lo[i] as usize;
                for k in 0..g.beam_count[i] as usize {
                    let b = (lo + k) % BEAMS;
                    if r < self.beam_range_m[b] {
                        self.beam_range_m[b] = r;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_and_wedges_follow_their_definitions() {
        let d = |deg: f64| deg.to_radians();
        assert_eq!(column_of_azimuth(d(179.0)), 0);
        assert_eq!(column_of_azimuth(d(180.0)), 0);
        assert_eq!(column_of_azimuth(d(10.0)), 3);
        assert_eq!(column_of_azimuth(d(-10.0)), 4);
        assert_eq!(column_of_azimuth(d(-179.0)), 7);
        assert_eq!(front_wedge_of_azimuth(d(-90.0)), Some(0));
        assert_eq!(front_wedge_of_azimuth(d(0.1)), Some(36));
        assert_eq!(front_wedge_of_azimuth(d(-29.9)), Some(24));
        assert_eq!(front_wedge_of_azimuth(d(-30.1)), Some(23));
        assert_eq!(front_wedge_of_azimuth(d(90.0)), Some(71));
        assert_eq!(front_wedge_of_azimuth(d(91.0)), None);
        assert_eq!(beam_of_azimuth(d(-180.0)), 0);
        assert_eq!(beam_of_azimuth(d(0.5)), 180);
    }
}
