//! Per-pixel geometry of the omnidirectional image, computed once from the rig.
//!
//! For every pixel (row-major index `row·width + col`, pixel centre at (row, col)):
//! masks (inside the mirror, robot body, at/above the horizon, floor), the floor point
//! (X, Y) in the robot frame (+x forward, +y left, metres), its range, the angular sector,
//! the metric radial bin and the area weight (m² of floor the pixel covers). Floor pixels
//! are also listed compactly in row-major order for per-frame loops that touch nothing else.
//!
//! Masks use the affine-corrected sensor radius ρ: body if ρ < `body_mask_radius_px`,
//! inside the mirror if ρ ≤ `mirror_radius_px`, horizon if f(ρ) ≥ 0 (the ray does not reach
//! the floor). Floor = inside the mirror, not body, not horizon.
//!
//! Sectors: `sectors` equal wedges of robot azimuth θ, counter-clockwise from +x. Sector 0
//! is centred straight ahead, θ ∈ [−w/2, w/2) with w = 360°/sectors (±11.25° for 16);
//! sector s is centred at s·w, so with 16 sectors sector 4 is the robot's left (+90°),
//! 8 straight behind, 12 the right (−90°).
//!
//! Radial bins are uniform in metric floor range, not in pixel radius (SPEC §4: on the
//! simulated rig everything beyond 3 m lies in the outer ~27 px before the horizon): bin k
//! holds ranges [k·Δ, (k+1)·Δ) with Δ = `max_range_m`/`radial_bins`; floor pixels at or
//! beyond `max_range_m` get [`NO_BIN`]. Bins nearer than the body mask's range are empty
//! (0.26 m on the simulated rig: bin 0 of 0.15 m holds no pixel).
//!
//! Area weight: the pixel → floor map is (row, col) → q = A⁻¹(u − centre) → R(ρ)·q/ρ with
//! R(ρ) = H·ρ/(−f(ρ)); its Jacobian determinant is R·R′/(ρ·(c − d·e)) with
//! R′ = H·(ρ·f′ − f)/f². Weights grow without bound towards the horizon (a pixel 1 px
//! below it covers square metres), which is why the radial bins stop at `max_range_m`.

use thiserror::Error;

use super::rig::OmniRig;

/// Sector of pixels with no azimuth (outside the mirror or at the exact centre).
pub const NO_SECTOR: u8 = u8::MAX;
/// Radial bin of non-floor pixels and of floor beyond `max_range_m`.
pub const NO_BIN: u8 = u8::MAX;

/// Bits of [`OmniLut::flags`].
pub mod flags {
    /// ρ ≤ mirror radius.
    pub const IN_MIRROR: u8 = 1;
    /// ρ < body mask radius.
    pub const BODY: u8 = 2;
    /// f(ρ) ≥ 0: the ray looks at or above the horizon.
    pub const ABOVE_HORIZON: u8 = 4;
    /// In the mirror, not body, below the horizon.
    pub const FLOOR: u8 = 8;
}

#[derive(Debug, Clone, PartialEq)]
pub struct LutParams {
    pub sectors: usize,
    pub radial_bins: usize,
    pub max_range_m: f64,
}

impl Default for LutParams {
    /// The thesis' visual sonar: 16 × 20 segments; 3 m is the range SPEC §4 names as the
    /// start of the image's outer rim, so bins are 0.15 m wide.
    fn default() -> Self {
        Self {
            sectors: 16,
            radial_bins: 20,
            max_range_m: 3.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum LutError {
    #[error("sectors = {0}: must be 1..=254")]
    Sectors(usize),
    #[error("radial_bins = {0}: must be 1..=254")]
    RadialBins(usize),
    #[error("max_range_m = {0}: must be a positive number of metres")]
    MaxRange(f64),
}

/// One floor pixel, for per-frame loops (20 bytes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorPixel {
    /// Row-major pixel index.
    pub index: u32,
    pub sector: u8,
    /// [`NO_BIN`] beyond `max_range_m`.
    pub bin: u8,
    pub area_m2: f32,
    pub x_m: f32,
    pub y_m: f32,
}

/// The lookup tables. Per-pixel tables are `height·width` long, row-major; floats are f32
/// (relative precision 6e-8: 0.6 µm at 10 m).
#[derive(Debug, Clone)]
pub struct OmniLut {
    width_px: usize,
    height_px: usize,
    params: LutParams,
    flags: Vec<u8>,
    sector: Vec<u8>,
    bin: Vec<u8>,
    floor_xy_m: Vec<[f32; 2]>,
    range_m: Vec<f32>,
    area_m2: Vec<f32>,
    floor_pixels: Vec<FloorPixel>,
    segment_pixels: Vec<u32>,
    segment_area_m2: Vec<f64>,
}

/// Sector of robot azimuth `azimuth_rad` (CCW from +x) among `sectors` wedges, sector 0
/// centred on +x.
pub fn sector_of_azimuth(azimuth_rad: f64, sectors: usize) -> usize {
    let width = std::f64::consts::TAU / sectors as f64;
    let u = (azimuth_rad + 0.5 * width).rem_euclid(std::f64::consts::TAU);
    ((u / width) as usize).min(sectors - 1)
}

/// Centre azimuth of sector `s`, in (−π, π].
pub fn sector_centre_rad(s: usize, sectors: usize) -> f64 {
    crate::geom::wrap_angle(s as f64 * std::f64::consts::TAU / sectors as f64)
}

impl OmniLut {
    /// Builds every table; the only allocating step.
    pub fn new(rig: &OmniRig, params: LutParams) -> Result<Self, LutError> {
        if params.sectors == 0 || params.sectors > 254 {
            return Err(LutError::Sectors(params.sectors));
        }
        if params.radial_bins == 0 || params.radial_bins > 254 {
            return Err(LutError::RadialBins(params.radial_bins));
        }
        if !(params.max_range_m.is_finite() && params.max_range_m > 0.0) {
            return Err(LutError::MaxRange(params.max_range_m));
        }
        let model = &rig.model;
        let (w, h) = (model.width_px(), model.height_px());
        let n = w * h;
        let (c, d, e) = model.affine_cde();
        let inv_det = 1.0 / (c - d * e).abs();
        let height_m = rig.camera_height_m;
        let bin_width_m = params.max_range_m / params.radial_bins as f64;
        let segments = params.sectors * params.radial_bins;

        let mut lut = Self {
            width_px: w,
            height_px: h,
            flags: vec![0; n],
            sector: vec![NO_SECTOR; n],
            bin: vec![NO_BIN; n],
            floor_xy_m: vec![[f32::NAN; 2]; n],
            range_m: vec![f32::NAN; n],
            area_m2: vec![0.0; n],
            floor_pixels: Vec::new(),
            segment_pixels: vec![0; segments],
            segment_area_m2: vec![0.0; segments],
            params,
        };
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let [qx, qy] = model.sensor_point(row as f64, col as f64);
                let rho = qx.hypot(qy);
                let f = model.f(rho);
                let mut fl = 0;
                if rho <= rig.mirror_radius_px {
                    fl |= flags::IN_MIRROR;
                    if rho > 0.0 {
                        let az = crate::geom::wrap_angle(qy.atan2(qx) - rig.forward_azimuth_rad);
                        lut.sector[i] = sector_of_azimuth(az, lut.params.sectors) as u8;
                    }
                }
                if rho < rig.body_mask_radius_px {
                    fl |= flags::BODY;
                }
                if f >= 0.0 {
                    fl |= flags::ABOVE_HORIZON;
                }
                if fl == flags::IN_MIRROR {
                    fl |= flags::FLOOR;
                    // With a zero body mask the centre pixel (ρ = 0) is floor: range 0, and
                    // area 0 since R·R′/ρ has no finite value to evaluate there.
                    let scale = height_m / -f;
                    let p = rig.robot_from_camera(qx * scale, qy * scale);
                    let range = rho * scale;
                    let d_range = height_m * (rho * model.f_prime(rho) - f) / (f * f);
                    let area = if rho > 0.0 {
                        (range * d_range / rho).abs() * inv_det
                    } else {
                        0.0
                    };
                    let bin = if range < lut.params.max_range_m {
                        ((range / bin_width_m) as usize).min(lut.params.radial_bins - 1) as u8
                    } else {
                        NO_BIN
                    };
                    lut.floor_xy_m[i] = [p.x as f32, p.y as f32];
                    lut.range_m[i] = range as f32;
                    lut.area_m2[i] = area as f32;
                    lut.bin[i] = bin;
                    let sector = lut.sector[i];
                    if bin != NO_BIN && sector != NO_SECTOR {
                        let s = sector as usize * lut.params.radial_bins + bin as usize;
                        lut.segment_pixels[s] += 1;
                        lut.segment_area_m2[s] += area;
                    }
                    lut.floor_pixels.push(FloorPixel {
                        index: i as u32,
                        sector,
                        bin,
                        area_m2: area as f32,
                        x_m: p.x as f32,
                        y_m: p.y as f32,
                    });
                }
                lut.flags[i] = fl;
            }
        }
        lut.floor_pixels.shrink_to_fit();
        Ok(lut)
    }

    pub fn width_px(&self) -> usize {
        self.width_px
    }
    pub fn height_px(&self) -> usize {
        self.height_px
    }
    pub fn params(&self) -> &LutParams {
        &self.params
    }
    /// Row-major index of pixel (row, col).
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.width_px + col
    }
    /// Per-pixel [`flags`] bits.
    pub fn flags(&self) -> &[u8] {
        &self.flags
    }
    pub fn is_floor(&self, i: usize) -> bool {
        self.flags[i] & flags::FLOOR != 0
    }
    /// Per-pixel sector, [`NO_SECTOR`] outside the mirror (defined above the horizon too).
    pub fn sectors(&self) -> &[u8] {
        &self.sector
    }
    /// Per-pixel radial bin, [`NO_BIN`] for non-floor pixels and floor beyond max range.
    pub fn bins(&self) -> &[u8] {
        &self.bin
    }
    /// Per-pixel floor point [x_m, y_m] in the robot frame, NaN for non-floor pixels.
    pub fn floor_xy_m(&self) -> &[[f32; 2]] {
        &self.floor_xy_m
    }
    /// Per-pixel floor range in m, NaN for non-floor pixels.
    pub fn range_m(&self) -> &[f32] {
        &self.range_m
    }
    /// Per-pixel floor area in m², 0 for non-floor pixels.
    pub fn area_m2(&self) -> &[f32] {
        &self.area_m2
    }
    /// Floor pixels in row-major order.
    pub fn floor_pixels(&self) -> &[FloorPixel] {
        &self.floor_pixels
    }
    /// Index of segment (sector, bin) in the per-segment tables.
    pub fn segment_index(&self, sector: usize, bin: usize) -> usize {
        sector * self.params.radial_bins + bin
    }
    /// Floor pixels per segment (sector-major); 0 for bins nearer than the body mask.
    pub fn segment_pixels(&self) -> &[u32] {
        &self.segment_pixels
    }
    /// Floor area per segment in m², the sum of the pixels' area weights.
    pub fn segment_area_m2(&self) -> &[f64] {
        &self.segment_area_m2
    }
    /// Edge k of the radial bins, k ∈ 0..=radial_bins: k·max_range_m/radial_bins.
    pub fn bin_edge_m(&self, k: usize) -> f64 {
        k as f64 * self.params.max_range_m / self.params.radial_bins as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sector_zero_is_centred_ahead() {
        let deg = f64::to_radians;
        assert_eq!(sector_of_azimuth(0.0, 16), 0);
        assert_eq!(sector_of_azimuth(deg(11.2), 16), 0);
        assert_eq!(sector_of_azimuth(deg(-11.2), 16), 0);
        assert_eq!(sector_of_azimuth(deg(11.3), 16), 1);
        assert_eq!(sector_of_azimuth(deg(-11.3), 16), 15);
        assert_eq!(sector_of_azimuth(deg(90.0), 16), 4);
        assert_eq!(sector_of_azimuth(deg(-90.0), 16), 12);
        assert_eq!(sector_of_azimuth(deg(180.0), 16), 8);
        assert_eq!(sector_of_azimuth(deg(-180.0), 16), 8);
        assert!((sector_centre_rad(12, 16) - deg(-90.0)).abs() < 1e-12);
    }
}
