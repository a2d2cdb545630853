//! Panoramic (unwrapped) and bird's-eye (metric top view) remaps as lookup tables.
//!
//! A [`Remap`] stores, per destination pixel, the top-left source pixel of a 2×2
//! neighbourhood and four bilinear weights, computed once from the rig. `remap_into` then
//! only reads the source and writes a caller-owned destination: no allocation per frame.
//! Any number of interleaved 8-bit channels works (gray, RGB); destination pixels with no
//! valid source (outside the mirror, in the body mask, beyond the image) are written 0.
//!
//! Panorama: column j is robot azimuth θ = π − (j + ½)·360°/width, so the robot's left is
//! on the left half, straight ahead between the two middle columns and straight behind at
//! both edges; row i is elevation e_max − (i + ½)·(e_max − e_min)/height (top row highest).
//! Bird's-eye: row i is x = half_extent − (i + ½)·res (forward is up), column j is
//! y = half_extent − (j + ½)·res (the robot's left is on the left), the robot at the centre.

use thiserror::Error;

use super::rig::OmniRig;
use crate::geom::Vec2;

#[derive(Debug, Clone, PartialEq)]
pub struct PanoramaParams {
    pub width_px: usize,
    pub height_px: usize,
    pub elevation_min_rad: f64,
    pub elevation_max_rad: f64,
}

impl Default for PanoramaParams {
    /// 720 × 150 at 0.5° per pixel in both directions over the mirror's −60°…+15°.
    fn default() -> Self {
        Self {
            width_px: 720,
            height_px: 150,
            elevation_min_rad: (-60f64).to_radians(),
            elevation_max_rad: 15f64.to_radians(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct BirdsEyeParams {
    pub resolution_m_per_px: f64,
    pub half_extent_m: f64,
}

impl Default for BirdsEyeParams {
    /// 2 cm per pixel over ±5 m: 500 × 500.
    fn default() -> Self {
        Self {
            resolution_m_per_px: 0.02,
            half_extent_m: 5.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum RemapError {
    #[error("source has {len} bytes, not a multiple of {pixels} pixels ({width}×{height})")]
    SourceSize {
        len: usize,
        pixels: usize,
        width: usize,
        height: usize,
    },
    #[error("destination has {len} bytes, expected {expected} ({width}×{height}×{channels})")]
    DestinationSize {
        len: usize,
        expected: usize,
        width: usize,
        height: usize,
        channels: usize,
    },
    #[error("invalid remap parameters: {0}")]
    Params(&'static str),
}

/// Marks a destination pixel without a source.
const INVALID: u32 = u32::MAX;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    /// Row-major index of the top-left source pixel, or `INVALID`.
    base: u32,
    /// Weights of (r, c), (r, c+1), (r+1, c), (r+1, c+1).
    w: [f32; 4],
}

/// A source → destination lookup table with bilinear weights.
#[derive(Debug, Clone)]
pub struct Remap {
    src_width_px: usize,
    src_height_px: usize,
    dst_width_px: usize,
    dst_height_px: usize,
    entries: Vec<Entry>,
}

impl Remap {
    /// Builds the table from a function giving the source point (row, col) of each
    /// destination pixel (row, col), or `None`; source points in the body mask or outside
    /// the mirror are refused.
    fn build(
        rig: &OmniRig,
        dst_width_px: usize,
        dst_height_px: usize,
        source: impl Fn(usize, usize) -> Option<(f64, f64)>,
    ) -> Self {
        let (sw, sh) = (rig.model.width_px(), rig.model.height_px());
        let mut entries = Vec::with_capacity(dst_width_px * dst_height_px);
        for i in 0..dst_height_px {
            for j in 0..dst_width_px {
                let entry = source(i, j)
                    .filter(|&(r, c)| {
                        let rho = rig.model.rho_px(r, c);
                        rho >= rig.body_mask_radius_px && rho <= rig.mirror_radius_px
                    })
                    .and_then(|(r, c)| {
                        let (r0, c0) = (r.floor(), c.floor());
                        if r0 < 0.0 || c0 < 0.0 || r0 + 1.0 >= sh as f64 || c0 + 1.0 >= sw as f64 {
                            return None;
                        }
                        let (fr, fc) = ((r - r0) as f32, (c - c0) as f32);
                        Some(Entry {
                            base: (r0 as usize * sw + c0 as usize) as u32,
                            w: [
                                (1.0 - fr) * (1.0 - fc),
                                (1.0 - fr) * fc,
                                fr * (1.0 - fc),
                                fr * fc,
                            ],
                        })
                    })
                    .unwrap_or(Entry {
                        base: INVALID,
                        w: [0.0; 4],
                    });
                entries.push(entry);
            }
        }
        Self {
            src_width_px: sw,
            src_height_px: sh,
            dst_width_px,
            dst_height_px,
            entries,
        }
    }

    /// The panoramic (unwrapped) view.
    pub fn panorama(rig: &OmniRig, p: &PanoramaParams) -> Result<Self, RemapError> {
        if p.width_px == 0 || p.height_px == 0 {
            return Err(RemapError::Params("panorama size must be positive"));
        }
        if !(p.elevation_min_rad < p.elevation_max_rad)
            || p.elevation_min_rad <= -std::f64::consts::FRAC_PI_2
            || p.elevation_max_rad >= std::f64::consts::FRAC_PI_2
        {
            return Err(RemapError::Params(
                "elevations must satisfy −90° < min < max < 90°",
            ));
        }
        let d_az = std::f64::consts::TAU / p.width_px as f64;
        let d_el = (p.elevation_max_rad - p.elevation_min_rad) / p.height_px as f64;
        Ok(Self::build(rig, p.width_px, p.height_px, |i, j| {
            let az = std::f64::consts::PI - (j as f64 + 0.5) * d_az;
            let el = p.elevation_max_rad - (i as f64 + 0.5) * d_el;
            Some(rig.pixel_of_direction(az, el))
        }))
    }

    /// The bird's-eye (metric top) view of the floor.
    pub fn birds_eye(rig: &OmniRig, p: &BirdsEyeParams) -> Result<Self, RemapError> {
        if !(p.resolution_m_per_px > 0.0 && p.half_extent_m > 0.0) {
            return Err(RemapError::Params("resolution and extent must be positive"));
        }
        let side = (2.0 * p.half_extent_m / p.resolution_m_per_px).round() as usize;
        if side == 0 || side > 16_384 {
            return Err(RemapError::Params("bird's-eye side must be 1..=16384 px"));
        }
        Ok(Self::build(rig, side, side, |i, j| {
            let x = p.half_extent_m - (i as f64 + 0.5) * p.resolution_m_per_px;
            let y = p.half_extent_m - (j as f64 + 0.5) * p.resolution_m_per_px;
            Some(rig.pixel_of_floor_point(Vec2::new(x, y)))
        }))
    }

    pub fn dst_width_px(&self) -> usize {
        self.dst_width_px
    }
    pub fn dst_height_px(&self) -> usize {
        self.dst_height_px
    }
    /// Whether destination pixel `i` (row-major) has a source.
    pub fn is_valid(&self, i: usize) -> bool {
        self.entries[i].base != INVALID
    }

    /// Remaps `src` (source image, row-major, `channels` interleaved bytes per pixel, the
    /// count inferred from its length) into the caller-owned `dst`. Allocates nothing.
    pub fn remap_into(&self, src: &[u8], dst: &mut [u8]) -> Result<(), RemapError> {
        let pixels = self.src_width_px * self.src_height_px;
        if src.is_empty() || src.len() % pixels != 0 {
            return Err(RemapError::SourceSize {
                len: src.len(),
                pixels,
                width: self.src_width_px,
                height: self.src_height_px,
            });
        }
        let ch = src.len() / pixels;
        let expected = self.entries.len() * ch;
        if dst.len() != expected {
            return Err(RemapError::DestinationSize {
                len: dst.len(),
                expected,
                width: self.dst_width_px,
                height: self.dst_height_px,
                channels: ch,
            });
        }
        let stride = self.src_width_px * ch;
        for (entry, out) in self.entries.iter().zip(dst.chunks_exact_mut(ch)) {
            if entry.base == INVALID {
                out.fill(0);
                continue;
            }
            let b = entry.base as usize * ch;
            for (k, o) in out.iter_mut().enumerate() {
                let v = entry.w[0] * src[b + k] as f32
                    + entry.w[1] * src[b + ch + k] as f32
                    + entry.w[2] * src[b + stride + k] as f32
                    + entry.w[3] * src[b + stride + ch + k] as f32;
                *o = (v + 0.5) as u8;
            }
        }
        Ok(())
    }
}
