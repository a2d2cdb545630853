//! The omnidirectional camera renderer: what the simulated catadioptric camera sees of a
//! [`World`] from a robot pose, and the true floor mask of the same frame.
//!
//! The mirror is rigid on the robot, so every pixel's ray is fixed in the robot frame:
//! [`OmniRenderer::new`] tabulates, per pixel of the mirror annulus outside the body mask, its
//! azimuth bucket, its slope tan(elevation) and, below the horizon, its floor point and range
//! H/(−slope). Per frame [`OmniRenderer::render`] casts one 2-D ray per bucket against the walls
//! and boxes (each obstacle visits only the buckets it subtends) and keeps the sorted surfaces
//! along it; each pixel's ray, at height z(d) = H + slope·d, then meets the first surface whose
//! face spans z(d), the top of a box lower than the camera that it enters from above, the floor
//! if the floor range comes first, or nothing (ceiling colour). The floor mask is written from
//! that same decision, so it is the exact truth of the image; homing markers are painted on the
//! floor and count as floor.
//!
//! 1440 buckets (0.25°, about one per pixel on the 235 px mirror rim, 2π·235 ≈ 1477 px) misplace
//! a surface edge by at most 0.125°, ≤ 1 px. Floor appearance is procedural in world
//! coordinates, from integer hashes (tiles with grout, carpet speckle, wood planks with grain,
//! terrazzo chips, plain), so it is deterministic and the same from every pose. Illumination is
//! a global gain, a colour-temperature tilt and a linear brightness gradient over the world;
//! faces are shaded by a fixed overhead-and-side light so adjacent box faces differ. Sensor
//! noise and a JPEG round trip are separate post steps ([`SensorNoise`], [`JpegRoundTrip`]).

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use thiserror::Error;

use crate::geom::{wrap_angle, Pose2, Vec2};
use crate::omni::lut::flags;
use crate::omni::{LutError, LutParams, OmniLut, OmniRig};
use crate::sim::world::{Floor, FloorTexture, Rgb, World};

/// Colour of the red homing disc (the left one seen from the goal).
pub const MARKER_RED_RGB: Rgb = [220, 30, 30];
/// Colour of the green homing disc.
pub const MARKER_GREEN_RGB: Rgb = [30, 170, 60];

/// Surfaces kept per azimuth bucket. Office corridor rays cross at most 9 surfaces before
/// one no ray can look over (measured over its start poses); 16 leaves room.
const MAX_HITS_PER_BUCKET: usize = 16;

/// Tile pitch and grout width: 0.4 m tiles (common office size 30–60 cm); 2 cm grout is
/// about one pixel at 1 m range on the simulated rig, so the grid stays visible nearby.
const TILE_M: f32 = 0.4;
const GROUT_M: f32 = 0.02;
/// Carpet speckle cell (1 cm: sub-pixel beyond 0.5 m, so it reads as noise) and its coarse
/// mottling cell.
const CARPET_FINE_M: f32 = 0.01;
const CARPET_COARSE_M: f32 = 0.08;
/// Wood planks: 12 cm wide along y, 1.0 m long along x, 6 mm gaps, 4 mm grain bands.
const PLANK_WIDTH_M: f32 = 0.12;
const PLANK_LENGTH_M: f32 = 1.0;
const PLANK_GAP_M: f32 = 0.006;
const GRAIN_M: f32 = 0.004;
/// Terrazzo: 3 cm chip cells, each holding one chip with probability 0.6.
const CHIP_M: f32 = 0.03;

#[derive(Debug, Clone, PartialEq)]
pub struct RenderParams {
    /// 2-D ray casts per frame; 1440 (0.25°) gives one bucket per pixel at the mirror rim.
    pub azimuth_buckets: usize,
    /// Ray-cast limit: surfaces farther than this are not seen.
    pub max_range_m: f64,
    /// Seen where a ray passes over every wall (there is no ceiling geometry).
    pub ceiling_rgb: Rgb,
    /// Outside the mirror annulus.
    pub outside_rgb: Rgb,
    /// Inside the body mask (the robot and the camera seen in the mirror).
    pub body_rgb: Rgb,
}

impl Default for RenderParams {
    fn default() -> Self {
        Self {
            azimuth_buckets: 1440,
            // Longer than any world in worlds/ (the office is 21 m across).
            max_range_m: 100.0,
            ceiling_rgb: [236, 238, 242],
            outside_rgb: [0, 0, 0],
            body_rgb: [35, 35, 40],
        }
    }
}

/// Lighting of one frame. The default is neutral (the frame shows the base colours).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Illumination {
    /// Global brightness factor (exposure).
    pub gain: f32,
    /// −1 (warm: red ×1.15, blue ×0.85) … +1 (cool: red ×0.85, blue ×1.15).
    pub colour_temperature: f32,
    /// Relative brightness change per metre along world x and y, about the centre of the
    /// world's bounds (e.g. 0.03 = 3 % brighter per metre towards +x).
    pub gradient_per_m: Vec2,
}

impl Default for Illumination {
    fn default() -> Self {
        Self {
            gain: 1.0,
            colour_temperature: 0.0,
            gradient_per_m: Vec2::new(0.0, 0.0),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum RenderError {
    #[error("azimuth_buckets = {0}: must be 8..=65535")]
    AzimuthBuckets(usize),
    #[error("max_range_m = {0}: must be a positive number of metres")]
    MaxRange(f64),
    #[error(transparent)]
    Lut(#[from] LutError),
    #[error("{name} holds {got} bytes; a {width}×{height} frame needs {expected}")]
    BufferSize {
        name: &'static str,
        expected: usize,
        got: usize,
        width: usize,
        height: usize,
    },
    #[error("sensor noise sigma = {0}: must be a number of grey levels in 0..=40")]
    NoiseSigma(f32),
    #[error("JPEG quality = {0}: must be 1..=100")]
    JpegQuality(u8),
    #[error("JPEG round trip: {0}")]
    Jpeg(String),
}

/// One pixel that sees the world (in the mirror, outside the body mask), 24 bytes.
#[derive(Debug, Clone, Copy)]
struct RayPixel {
    /// Row-major index.
    index: u32,
    bucket: u32,
    /// tan(elevation): the ray rises `slope` metres per metre of horizontal distance.
    slope: f32,
    /// Horizontal range of the floor hit; +∞ at or above the horizon.
    floor_range_m: f32,
    /// Floor hit in the robot frame (0 above the horizon).
    floor_x_m: f32,
    floor_y_m: f32,
}

/// A vertical surface crossed by a bucket's ray: a wall (`d_in == d_out`) or a box.
#[derive(Debug, Clone, Copy, Default)]
struct Hit {
    d_in_m: f32,
    d_out_m: f32,
    height_m: f32,
    /// Index into `surface_rgb` of the face hit at `d_in_m`.
    face: u16,
    /// Index of the box top (unused for walls).
    top: u16,
}

/// A box in its own frame, for the slab test.
#[derive(Debug, Clone)]
struct BoxGeom {
    centre: Vec2,
    heading_rad: f64,
    half_x_m: f64,
    half_y_m: f64,
    height_m: f32,
    corners: [Vec2; 4],
    /// Surfaces: faces +x, −x, +y, −y (box frame), then the top.
    first_surface: u16,
}

/// A floor appearance: texture and up to 4 colours (linear 0–255 floats).
#[derive(Debug, Clone, Copy, PartialEq)]
struct FloorStyle {
    texture: FloorTexture,
    colours: [[f32; 3]; 4],
    count: usize,
}

impl FloorStyle {
    fn new(texture: FloorTexture, colours: &[Rgb]) -> Self {
        let mut c = [[160.0; 3]; 4];
        let count = colours.len().clamp(1, 4);
        for (dst, src) in c.iter_mut().zip(colours) {
            *dst = rgbf(*src);
        }
        Self {
            texture,
            colours: c,
            count,
        }
    }
}

/// Texels of a [`FloorRaster`] per metre: 250 (4 mm, about a floor pixel of the simulated
/// rig beside the robot).
const FLOOR_TEXELS_PER_M: f32 = 250.0;

/// The period of a texture's raster in texels (x, y): a whole number of its cells, so the
/// pattern continues across the seams — tiles 3 × 3 (1.2 m), carpet 10 mottling cells
/// (0.8 m), wood one plank length by 8 planks (1.0 × 0.96 m; a row's plank is cut where the
/// period wraps), terrazzo 20 chip cells (0.6 m). At most 180 KB a style, so a frame's
/// lookups mostly stay in the core's cache (a 6 m period of RGB texels, 9.4 MB, made the
/// render slower than the hashes: the lookups missed to memory).
fn raster_period_texels(texture: FloorTexture) -> (usize, usize) {
    match texture {
        FloorTexture::Tiles => (300, 300),
        FloorTexture::Carpet => (200, 200),
        FloorTexture::Wood => (250, 240),
        FloorTexture::Terrazzo => (150, 150),
        FloorTexture::Plain => (1, 1),
    }
}

/// Brightness factors a texel can hold: every texture's lie in 0.4–1.3 (grout and plank
/// gaps darkest, light terrazzo chips brightest).
const TEXEL_FACTOR_MIN: f32 = 0.4;
const TEXEL_FACTOR_MAX: f32 = 1.3;
/// Factor step of the 14-bit code: 5.5e-5, far below a grey level on a 255 colour.
const TEXEL_FACTOR_STEP: f32 = (TEXEL_FACTOR_MAX - TEXEL_FACTOR_MIN) / 16383.0;

/// A procedural floor texture sampled once at texel centres over one period of it, two
/// bytes a texel (colour index in the top 2 bits, the brightness factor in 14): the frame
/// loop reads a texel where evaluating the hashes took ~20 ns a pixel, a third of a
/// lockstep tick. Nearest-texel sampling at 4 mm is a point sampling of the same pattern;
/// what is new is its repetition (see [`raster_period_texels`]). Built once per style and
/// process ([`floor_raster`]) and shared.
#[derive(Debug)]
struct FloorRaster {
    colours: [[f32; 3]; 4],
    period_x: usize,
    period_y: usize,
    /// Texels per metre over the period (the period in 1/m): x·this wraps with a floor.
    wrap_x_per_m: f32,
    wrap_y_per_m: f32,
    texels: Vec<u16>,
}

impl FloorRaster {
    fn new(style: &FloorStyle) -> Self {
        let (nx, ny) = raster_period_texels(style.texture);
        let mut texels = vec![0u16; nx * ny];
        for (j, row) in texels.chunks_exact_mut(nx).enumerate() {
            let y = (j as f32 + 0.5) / FLOOR_TEXELS_PER_M;
            for (i, t) in row.iter_mut().enumerate() {
                let x = (i as f32 + 0.5) / FLOOR_TEXELS_PER_M;
                let (colour, factor) = floor_texel(style, x, y);
                let code = ((factor.clamp(TEXEL_FACTOR_MIN, TEXEL_FACTOR_MAX) - TEXEL_FACTOR_MIN)
                    / TEXEL_FACTOR_STEP
                    + 0.5) as u16;
                *t = ((colour as u16) << 14) | code.min(0x3fff);
            }
        }
        Self {
            colours: style.colours,
            period_x: nx,
            period_y: ny,
            wrap_x_per_m: FLOOR_TEXELS_PER_M / nx as f32,
            wrap_y_per_m: FLOOR_TEXELS_PER_M / ny as f32,
            texels,
        }
    }

    /// The colour of the texel holding world point (x, y).
    #[inline(always)]
    fn rgb(&self, x: f32, y: f32) -> [f32; 3] {
        // The position within the period as a fraction, then the texel; no integer division.
        let (fx, fy) = (x * self.wrap_x_per_m, y * self.wrap_y_per_m);
        let (ux, uy) = (fx - fx.floor_fast(), fy - fy.floor_fast());
        let i = ((ux * self.period_x as f32) as usize).min(self.period_x - 1);
        let j = ((uy * self.period_y as f32) as usize).min(self.period_y - 1);
        let t = self.texels[j * self.period_x + i];
        let factor = TEXEL_FACTOR_MIN + f32::from(t & 0x3fff) * TEXEL_FACTOR_STEP;
        scale3(self.colours[usize::from(t >> 14)], factor)
    }
}

/// The raster of `style`, built on first use and kept for the process: an eval's episodes,
/// a test suite's renderers and a run's camera share one per floor style.
fn floor_raster(style: &FloorStyle) -> std::sync::Arc<FloorRaster> {
    use std::sync::{Arc, Mutex, OnceLock};
    type Cache = Mutex<Vec<(FloorStyle, Arc<FloorRaster>)>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
    // A panic elsewhere while holding the lock leaves the list intact: keep using it.
    let mut list = cache.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, r)) = list.iter().find(|(s, _)| s == style) {
        return r.clone();
    }
    let raster = Arc::new(FloorRaster::new(style));
    list.push((*style, raster.clone()));
    raster
}

/// How the frame loop colours one floor style: a plain colour, or its raster.
#[derive(Debug, Clone)]
enum FloorLook {
    Plain([f32; 3]),
    Raster(std::sync::Arc<FloorRaster>),
}

impl FloorLook {
    fn new(texture: FloorTexture, colours: &[Rgb]) -> Self {
        let style = FloorStyle::new(texture, colours);
        match texture {
            FloorTexture::Plain => Self::Plain(style.colours[0]),
            _ => Self::Raster(floor_raster(&style)),
        }
    }

    #[inline(always)]
    fn rgb(&self, x: f32, y: f32) -> [f32; 3] {
        match self {
            Self::Plain(c) => *c,
            Self::Raster(r) => r.rgb(x, y),
        }
    }
}

#[derive(Debug, Clone)]
struct RegionStyle {
    min: [f32; 2],
    max: [f32; 2],
    look: FloorLook,
}

#[derive(Debug, Clone, Copy)]
struct MarkerDisc {
    centre: [f32; 2],
    radius2_m2: f32,
    rgb: [f32; 3],
}

/// Renders 640×480-class omni frames of one world; see the module docs.
#[derive(Debug, Clone)]
pub struct OmniRenderer {
    width_px: usize,
    height_px: usize,
    camera_height_m: f32,
    params: RenderParams,
    pixels: Vec<RayPixel>,
    /// The ray pixels rendered when only some are wanted ([`Self::render_only`]).
    wanted: Option<Vec<RayPixel>>,
    /// Outside-mirror and body colours, copied into `dst_rgb` before the ray pixels.
    background_rgb: Vec<u8>,
    /// Robot-frame unit direction of each bucket's centre azimuth.
    bucket_dir: Vec<[f64; 2]>,
    /// Per frame: the surfaces along each bucket, sorted by `d_in_m`.
    hits: Vec<Hit>,
    hit_count: Vec<u8>,
    /// Per frame: the nearest surface no ray can look over (bounds the sorted list).
    hit_limit_m: Vec<f32>,
    /// Per frame: world-frame direction of each bucket.
    world_dir: Vec<[f32; 2]>,
    /// Shaded base colour of every wall, box face and box top.
    surface_rgb: Vec<[f32; 3]>,
    walls: Vec<(Vec2, Vec2, f32, u16)>,
    boxes: Vec<BoxGeom>,
    base_floor: FloorLook,
    regions: Vec<RegionStyle>,
    markers: Vec<MarkerDisc>,
    /// Largest ray slope in the image: a surface at distance d taller than H + max·d hides
    /// everything behind it from every pixel.
    max_slope: f32,
    world_centre_m: Vec2,
}

fn rgbf(c: Rgb) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

fn scale3(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

/// Shading of a vertical face with outward normal angle `normal_rad` (world frame): a key
/// light from azimuth 30° plus ambient; 0.70…1.0 keeps faces distinct but never dark.
fn face_shade(normal_rad: f64) -> f32 {
    let key = (normal_rad - 30f64.to_radians()).cos().max(0.0);
    (0.70 + 0.30 * key) as f32
}

/// Box tops face the overhead light: 8 % brighter than the base colour.
const TOP_SHADE: f32 = 1.08;

/// 32-bit integer hash of a lattice cell (Murmur-style finaliser).
#[inline]
fn hash2(ix: i32, iy: i32, salt: u32) -> u32 {
    let mut h = (ix as u32).wrapping_mul(0x8da6_b343)
        ^ (iy as u32).wrapping_mul(0xd816_3841)
        ^ salt.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h
}

/// Uniform [0, 1) from the top 24 bits of a hash.
#[inline]
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// `f32::floor` without the libm call it compiles to on baseline x86-64 (no SSE4.1
/// `roundss`): truncation, one less for a negative non-integer, the sign of a zero kept.
/// The same value for every f32 (`tests::fast_floor_is_floor`); the procedural floor
/// takes four a pixel.
trait FloorFast {
    fn floor_fast(self) -> f32;
}

impl FloorFast for f32 {
    #[inline(always)]
    fn floor_fast(self) -> f32 {
        // Beyond 2^23 every f32 is an integer (and NaN/∞ fail the test).
        if self.abs() < 8_388_608.0 {
            let t = self as i32 as f32;
            if t > self {
                t - 1.0
            } else {
                t.copysign(self)
            }
        } else {
            self
        }
    }
}

/// The procedural floor at world point (x, y) for one style: which of its colours, and the
/// brightness factor on it (every texture is a colour of its list times a factor).
#[inline]
fn floor_texel(style: &FloorStyle, x: f32, y: f32) -> (usize, f32) {
    let n = style.count;
    match style.texture {
        FloorTexture::Plain => (0, 1.0),
        FloorTexture::Tiles => {
            let (fx, fy) = (x / TILE_M, y / TILE_M);
            let (ix, iy) = (fx.floor_fast(), fy.floor_fast());
            let (u, v) = ((fx - ix) * TILE_M, (fy - iy) * TILE_M);
            if u < GROUT_M || v < GROUT_M {
                return (0, 0.55);
            }
            let (ix, iy) = (ix as i32, iy as i32);
            // ±4 % per tile: real tiles are never exactly equal.
            (
                ((ix + iy) & 1) as usize % n,
                0.96 + 0.08 * unit(hash2(ix, iy, 1)),
            )
        }
        FloorTexture::Carpet => {
            let hf = hash2(
                (x / CARPET_FINE_M).floor_fast() as i32,
                (y / CARPET_FINE_M).floor_fast() as i32,
                2,
            );
            let hc = hash2(
                (x / CARPET_COARSE_M).floor_fast() as i32,
                (y / CARPET_COARSE_M).floor_fast() as i32,
                3,
            );
            (
                (hf >> 4) as usize % n,
                (0.85 + 0.30 * unit(hf)) * (0.95 + 0.10 * unit(hc)),
            )
        }
        FloorTexture::Wood => {
            let fy = y / PLANK_WIDTH_M;
            let iy = fy.floor_fast();
            let v = (fy - iy) * PLANK_WIDTH_M;
            let iy = iy as i32;
            // Plank ends are staggered per row.
            let fx = x / PLANK_LENGTH_M + unit(hash2(iy, 0, 4));
            let ix = fx.floor_fast();
            let u = (fx - ix) * PLANK_LENGTH_M;
            if u < PLANK_GAP_M || v < PLANK_GAP_M {
                return (0, 0.45);
            }
            let ix = ix as i32;
            let hp = hash2(ix, iy, 5);
            let grain = unit(hash2((y / GRAIN_M).floor_fast() as i32, ix, 6));
            (
                (hp >> 4) as usize % n,
                (0.92 + 0.16 * unit(hp)) * (0.93 + 0.14 * grain),
            )
        }
        FloorTexture::Terrazzo => {
            // Matrix in colour 0; chips (a disc per cell, jittered) in the other colours,
            // or darker/lighter matrix when there is only one colour.
            let (fx, fy) = (x / CHIP_M, y / CHIP_M);
            let (ix, iy) = (fx.floor_fast() as i32, fy.floor_fast() as i32);
            let h = hash2(ix, iy, 7);
            let (cx, cy) = (0.3 + 0.4 * unit(h), 0.3 + 0.4 * unit(h.rotate_left(11)));
            let (u, v) = (fx - ix as f32 - cx, fy - iy as f32 - cy);
            let radius = 0.2 + 0.2 * unit(h.rotate_left(22));
            if unit(h.rotate_left(5)) < 0.6 && u * u + v * v < radius * radius {
                if n > 1 {
                    (1 + (h >> 3) as usize % (n - 1), 1.0)
                } else {
                    (0, if h & 1 == 0 { 0.6 } else { 1.25 })
                }
            } else {
                (0, 0.97 + 0.06 * unit(hash2(ix, iy, 8)))
            }
        }
    }
}

/// The base floor and the regions of `floor`, the later regions first (they win).
fn floor_looks(floor: &Floor) -> (FloorLook, Vec<RegionStyle>) {
    let regions = floor
        .regions
        .iter()
        .rev()
        .map(|r| RegionStyle {
            min: [r.min.x as f32, r.min.y as f32],
            max: [r.max.x as f32, r.max.y as f32],
            look: FloorLook::new(r.texture, &r.colours),
        })
        .collect();
    (FloorLook::new(floor.texture, &floor.colours), regions)
}

impl OmniRenderer {
    /// Builds the per-pixel tables and the world's surface list; the only allocating step.
    pub fn new(rig: &OmniRig, world: &World, params: RenderParams) -> Result<Self, RenderError> {
        if !(8..=65535).contains(&params.azimuth_buckets) {
            return Err(RenderError::AzimuthBuckets(params.azimuth_buckets));
        }
        if !(params.max_range_m.is_finite() && params.max_range_m > 0.0) {
            return Err(RenderError::MaxRange(params.max_range_m));
        }
        let lut = OmniLut::new(rig, LutParams::default())?;
        let model = &rig.model;
        let (w, h) = (model.width_px(), model.height_px());
        let n_buckets = params.azimuth_buckets;
        let bucket_width_rad = std::f64::consts::TAU / n_buckets as f64;

        let mut background_rgb = vec![0u8; w * h * 3];
        let mut pixels = Vec::new();
        let mut max_slope = f32::NEG_INFINITY;
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let fl = lut.flags()[i];
                let bg = if fl & flags::IN_MIRROR == 0 {
                    params.outside_rgb
                } else if fl & flags::BODY != 0 {
                    params.body_rgb
                } else {
                    [0, 0, 0]
                };
                background_rgb[3 * i..3 * i + 3].copy_from_slice(&bg);
                if fl & flags::IN_MIRROR == 0 || fl & flags::BODY != 0 {
                    continue;
                }
                let [x, y, z] = model.cam2world(row as f64, col as f64);
                let horizontal = x.hypot(y);
                if horizontal == 0.0 {
                    // The optical axis itself (only without a body mask): looks straight
                    // down at the robot's origin, which the robot covers anyway.
                    continue;
                }
                let slope = z / horizontal;
                let azimuth = rig.azimuth_of_pixel_rad(row as f64, col as f64);
                let bucket = (((azimuth + std::f64::consts::PI) / bucket_width_rad) as usize)
                    .min(n_buckets - 1);
                let (floor_range_m, floor_x_m, floor_y_m) = if fl & flags::FLOOR != 0 {
                    let [fx, fy] = lut.floor_xy_m()[i];
                    (lut.range_m()[i], fx, fy)
                } else {
                    (f32::INFINITY, 0.0, 0.0)
                };
                max_slope = max_slope.max(slope as f32);
                pixels.push(RayPixel {
                    index: i as u32,
                    bucket: bucket as u32,
                    slope: slope as f32,
                    floor_range_m,
                    floor_x_m,
                    floor_y_m,
                });
            }
        }
        let bucket_dir = (0..n_buckets)
            .map(|k| {
                let a = -std::f64::consts::PI + (k as f64 + 0.5) * bucket_width_rad;
                [a.cos(), a.sin()]
            })
            .collect();

        let mut surface_rgb = Vec::new();
        let mut walls = Vec::with_capacity(world.walls().len());
        for wall in world.walls() {
            let d = wall.b - wall.a;
            // Walls are seen from both sides; shade by the normal facing the light better.
            let normal = d.y.atan2(d.x) - std::f64::consts::FRAC_PI_2;
            let shade = face_shade(normal).max(face_shade(normal + std::f64::consts::PI));
            walls.push((
                wall.a,
                wall.b,
                wall.height_m as f32,
                surface_rgb.len() as u16,
            ));
            surface_rgb.push(scale3(rgbf(wall.colour), shade));
        }
        let mut boxes = Vec::with_capacity(world.boxes().len());
        for b in world.boxes() {
            let first = surface_rgb.len() as u16;
            let base = rgbf(b.colour);
            for normal_local in [
                0.0,
                std::f64::consts::PI,
                std::f64::consts::FRAC_PI_2,
                -std::f64::consts::FRAC_PI_2,
            ] {
                surface_rgb.push(scale3(base, face_shade(b.heading_rad + normal_local)));
            }
            surface_rgb.push(scale3(base, TOP_SHADE));
            boxes.push(BoxGeom {
                centre: b.centre,
                heading_rad: b.heading_rad,
                half_x_m: b.size_x_m / 2.0,
                half_y_m: b.size_y_m / 2.0,
                height_m: b.height_m as f32,
                corners: b.corners(),
                first_surface: first,
            });
        }
        let (base_floor, regions) = floor_looks(world.floor());
        let mut markers = Vec::new();
        for m in world.markers() {
            for (p, rgb) in [(m.red, MARKER_RED_RGB), (m.green, MARKER_GREEN_RGB)] {
                markers.push(MarkerDisc {
                    centre: [p.x as f32, p.y as f32],
                    radius2_m2: (m.radius_m * m.radius_m) as f32,
                    rgb: rgbf(rgb),
                });
            }
        }
        let bounds = world.bounds();
        Ok(Self {
            width_px: w,
            height_px: h,
            camera_height_m: rig.camera_height_m as f32,
            pixels,
            wanted: None,
            background_rgb,
            bucket_dir,
            hits: vec![Hit::default(); n_buckets * MAX_HITS_PER_BUCKET],
            hit_count: vec![0; n_buckets],
            hit_limit_m: vec![f32::INFINITY; n_buckets],
            world_dir: vec![[0.0; 2]; n_buckets],
            surface_rgb,
            walls,
            boxes,
            base_floor,
            regions,
            markers,
            max_slope,
            world_centre_m: (bounds.min + bounds.max) * 0.5,
            params,
        })
    }

    /// Replaces the floor appearance (base texture and regions), e.g. to test how
    /// perception copes with a floor it has not seen. Markers are kept.
    pub fn set_floor(&mut self, floor: &Floor) {
        (self.base_floor, self.regions) = floor_looks(floor);
    }

    pub fn width_px(&self) -> usize {
        self.width_px
    }
    pub fn height_px(&self) -> usize {
        self.height_px
    }
    pub fn params(&self) -> &RenderParams {
        &self.params
    }

    /// Renders the view from `pose` (world_from_robot) into `dst_rgb` (RGB8, row-major,
    /// 3·width·height bytes) and the true floor mask into `dst_floor_mask` (width·height
    /// bytes: 255 where the pixel sees floor or a marker, 0 elsewhere). Allocates nothing.
    /// Renders from now on only the pixels flagged in `wanted` (one flag per pixel; the
    /// others keep the background colour and the truth mask 0 there), each exactly as a
    /// full render would; `None` renders all again. A lockstep run renders only what its
    /// perception reads: about a third of a 640×480 frame.
    pub fn render_only(&mut self, wanted: Option<&[bool]>) {
        self.wanted = wanted.map(|w| {
            self.pixels
                .iter()
                .filter(|p| w.get(p.index as usize).copied().unwrap_or(true))
                .copied()
                .collect()
        });
    }

    pub fn render(
        &mut self,
        pose: &Pose2,
        illumination: &Illumination,
        dst_rgb: &mut [u8],
        dst_floor_mask: &mut [u8],
    ) -> Result<(), RenderError> {
        let n = self.width_px * self.height_px;
        let size_error = |name, expected, got: usize| RenderError::BufferSize {
            name,
            expected,
            got,
            width: self.width_px,
            height: self.height_px,
        };
        if dst_rgb.len() != 3 * n {
            return Err(size_error("dst_rgb", 3 * n, dst_rgb.len()));
        }
        if dst_floor_mask.len() != n {
            return Err(size_error("dst_floor_mask", n, dst_floor_mask.len()));
        }
        self.cast_buckets(pose);
        dst_rgb.copy_from_slice(&self.background_rgb);
        dst_floor_mask.fill(0);

        let t = illumination.colour_temperature.clamp(-1.0, 1.0);
        let g = illumination.gain.max(0.0);
        let channel_gain = [g * (1.0 - 0.15 * t), g, g * (1.0 + 0.15 * t)];
        let grad = [
            illumination.gradient_per_m.x as f32,
            illumination.gradient_per_m.y as f32,
        ];
        let (px, py) = (pose.x_m as f32, pose.y_m as f32);
        let (cx, cy) = (self.world_centre_m.x as f32, self.world_centre_m.y as f32);
        let (sin_h, cos_h) = (pose.heading_rad as f32).sin_cos();
        let light = |x: f32, y: f32| (1.0 + grad[0] * (x - cx) + grad[1] * (y - cy)).max(0.0);
        let height = self.camera_height_m;
        let ceiling = rgbf(self.params.ceiling_rgb);

        let pixels = self.wanted.as_deref().unwrap_or(&self.pixels);
        for p in pixels {
            let b = p.bucket as usize;
            let hits = &self.hits[b * MAX_HITS_PER_BUCKET..][..self.hit_count[b] as usize];
            // What the ray meets first: Some((surface, distance)) or None (floor/nothing).
            let mut seen: Option<(u16, f32)> = None;
            for hit in hits {
                if hit.d_in_m >= p.floor_range_m {
                    break;
                }
                let z = height + p.slope * hit.d_in_m;
                if z <= hit.height_m {
                    seen = Some((hit.face, hit.d_in_m));
                    break;
                }
                if p.slope < 0.0 && hit.d_out_m > hit.d_in_m {
                    // Above the entry face: the ray may come down onto the box top.
                    let d_top = (z - hit.height_m) / -p.slope + hit.d_in_m;
                    if d_top <= hit.d_out_m {
                        seen = Some((hit.top, d_top));
                        break;
                    }
                }
            }
            let i = p.index as usize;
            let (rgb, x, y) = match seen {
                Some((surface, d)) => {
                    let [dx, dy] = self.world_dir[b];
                    (self.surface_rgb[surface as usize], px + d * dx, py + d * dy)
                }
                None if p.floor_range_m.is_finite() => {
                    let x = px + cos_h * p.floor_x_m - sin_h * p.floor_y_m;
                    let y = py + sin_h * p.floor_x_m + cos_h * p.floor_y_m;
                    dst_floor_mask[i] = 255;
                    (self.floor_rgb(x, y), x, y)
                }
                None => (ceiling, px, py),
            };
            let s = if seen.is_none() && !p.floor_range_m.is_finite() {
                // The ceiling colour is a backdrop: lit only by the global terms.
                1.0
            } else {
                light(x, y)
            };
            let out = &mut dst_rgb[3 * i..3 * i + 3];
            // `as u8` saturates: values above 255 clip like an over-exposed sensor.
            out[0] = (rgb[0] * channel_gain[0] * s + 0.5) as u8;
            out[1] = (rgb[1] * channel_gain[1] * s + 0.5) as u8;
            out[2] = (rgb[2] * channel_gain[2] * s + 0.5) as u8;
        }
        Ok(())
    }

    /// Floor colour at world (x, y): markers over regions over the base floor.
    #[inline]
    fn floor_rgb(&self, x: f32, y: f32) -> [f32; 3] {
        for m in &self.markers {
            let (dx, dy) = (x - m.centre[0], y - m.centre[1]);
            if dx * dx + dy * dy <= m.radius2_m2 {
                return m.rgb;
            }
        }
        for r in &self.regions {
            if x >= r.min[0] && x <= r.max[0] && y >= r.min[1] && y <= r.max[1] {
                return r.look.rgb(x, y);
            }
        }
        self.base_floor.rgb(x, y)
    }

    /// The per-frame 2-D ray casts: for every bucket, the surfaces along its ray sorted by
    /// distance, up to the first one no pixel can look over.
    fn cast_buckets(&mut self, pose: &Pose2) {
        let n_buckets = self.params.azimuth_buckets;
        let (sin_h, cos_h) = pose.heading_rad.sin_cos();
        for (k, d) in self.bucket_dir.iter().enumerate() {
            self.world_dir[k] = [
                (cos_h * d[0] - sin_h * d[1]) as f32,
                (sin_h * d[0] + cos_h * d[1]) as f32,
            ];
        }
        self.hit_count.fill(0);
        self.hit_limit_m.fill(self.params.max_range_m as f32);
        let origin = pose.position();
        let bucket_of = |p: Vec2| -> f64 {
            let a = wrap_angle((p - origin).y.atan2((p - origin).x) - pose.heading_rad);
            (a + std::f64::consts::PI) / std::f64::consts::TAU * n_buckets as f64
        };

        for wi in 0..self.walls.len() {
            let (a, b, height_m, face) = self.walls[wi];
            let seg = b - a;
            let ao = a - origin;
            let t_num = ao.cross(seg);
            let (fa, fb) = (bucket_of(a), bucket_of(b));
            for k in bucket_span(fa, fb, n_buckets) {
                let d = self.world_dir_f64(k, sin_h, cos_h);
                let denom = d.cross(seg);
                // Rays parallel to a wall never see its face; 1e-12 is far below any angle.
                if denom.abs() < 1e-12 {
                    continue;
                }
                let t = t_num / denom;
                let u = ao.cross(d) / denom;
                if t >= 0.0 && (0.0..=1.0).contains(&u) {
                    self.insert_hit(
                        k,
                        Hit {
                            d_in_m: t as f32,
                            d_out_m: t as f32,
                            height_m,
                            face,
                            top: face,
                        },
                    );
                }
            }
        }
        for bi in 0..self.boxes.len() {
            let bx = self.boxes[bi].clone();
            let (sin_b, cos_b) = bx.heading_rad.sin_cos();
            let rel = origin - bx.centre;
            // The origin in the box frame.
            let ol = Vec2::new(
                cos_b * rel.x + sin_b * rel.y,
                -sin_b * rel.x + cos_b * rel.y,
            );
            let inside = ol.x.abs() <= bx.half_x_m && ol.y.abs() <= bx.half_y_m;
            let span = if inside {
                BucketSpan::all(n_buckets)
            } else {
                let fc = bucket_of(bx.centre);
                let (mut lo, mut hi) = (0.0f64, 0.0f64);
                for c in bx.corners {
                    let mut df = bucket_of(c) - fc;
                    let half = n_buckets as f64 / 2.0;
                    if df > half {
                        df -= n_buckets as f64;
                    } else if df < -half {
                        df += n_buckets as f64;
                    }
                    lo = lo.min(df);
                    hi = hi.max(df);
                }
                bucket_span(fc + lo, fc + hi, n_buckets)
            };
            for k in span {
                let d = self.world_dir_f64(k, sin_h, cos_h);
                let dl = Vec2::new(cos_b * d.x + sin_b * d.y, -sin_b * d.x + cos_b * d.y);
                // Slab test in the box frame; the entry slab names the face.
                let (mut t_in, mut t_out, mut face) = (f64::NEG_INFINITY, f64::INFINITY, 0u16);
                let mut miss = false;
                for (o, dd, half, faces) in [
                    (ol.x, dl.x, bx.half_x_m, [1u16, 0u16]),
                    (ol.y, dl.y, bx.half_y_m, [3u16, 2u16]),
                ] {
                    if dd.abs() < 1e-12 {
                        if o.abs() > half {
                            miss = true;
                        }
                        continue;
                    }
                    let (t0, t1) = ((-half - o) / dd, (half - o) / dd);
                    // Entering through −half when moving +, through +half when moving −.
                    let (near, far, f) = if t0 < t1 {
                        (t0, t1, faces[0])
                    } else {
                        (t1, t0, faces[1])
                    };
                    if near > t_in {
                        t_in = near;
                        face = f;
                    }
                    t_out = t_out.min(far);
                }
                if miss || t_in > t_out || t_out < 0.0 {
                    continue;
                }
                self.insert_hit(
                    k,
                    Hit {
                        d_in_m: t_in.max(0.0) as f32,
                        d_out_m: t_out as f32,
                        height_m: bx.height_m,
                        face: bx.first_surface + face,
                        top: bx.first_surface + 4,
                    },
                );
            }
        }
    }

    #[inline]
    fn world_dir_f64(&self, k: usize, sin_h: f64, cos_h: f64) -> Vec2 {
        let d = self.bucket_dir[k];
        Vec2::new(cos_h * d[0] - sin_h * d[1], sin_h * d[0] + cos_h * d[1])
    }

    /// Inserts `hit` into bucket `k`'s sorted list, dropping what lies behind the nearest
    /// surface no ray can look over, and the farthest entry when the list is full.
    fn insert_hit(&mut self, k: usize, hit: Hit) {
        let limit = self.hit_limit_m[k];
        if hit.d_in_m > limit {
            return;
        }
        let list = &mut self.hits[k * MAX_HITS_PER_BUCKET..][..MAX_HITS_PER_BUCKET];
        let mut count = self.hit_count[k] as usize;
        let mut pos = count;
        while pos > 0 && list[pos - 1].d_in_m > hit.d_in_m {
            pos -= 1;
        }
        if pos == MAX_HITS_PER_BUCKET {
            return;
        }
        let end = count.min(MAX_HITS_PER_BUCKET - 1);
        list.copy_within(pos..end, pos + 1);
        list[pos] = hit;
        count = end + 1;
        if hit.height_m >= self.camera_height_m + self.max_slope * hit.d_in_m {
            self.hit_limit_m[k] = hit.d_in_m;
            while count > 0 && list[count - 1].d_in_m > hit.d_in_m {
                count -= 1;
            }
        }
        self.hit_count[k] = count as u8;
    }
}

/// Buckets from fractional bucket position `fa` to `fb` the short way round, one bucket of
/// margin each side (the exact intersection test decides).
#[derive(Debug, Clone, Copy)]
struct BucketSpan {
    next: usize,
    remaining: usize,
    n: usize,
}

impl BucketSpan {
    fn all(n: usize) -> Self {
        Self {
            next: 0,
            remaining: n,
            n,
        }
    }
}

impl Iterator for BucketSpan {
    type Item = usize;
    fn next(&mut self) -> Option<usize> {
        if self.remaining == 0 {
            return None;
        }
        let k = self.next;
        self.next = (self.next + 1) % self.n;
        self.remaining -= 1;
        Some(k)
    }
}

fn bucket_span(fa: f64, fb: f64, n: usize) -> BucketSpan {
    let nf = n as f64;
    let (mut lo, mut hi) = if fa <= fb { (fa, fb) } else { (fb, fa) };
    if hi - lo > nf / 2.0 {
        // The short way crosses the ±π seam.
        (lo, hi) = (hi, lo + nf);
    }
    let start = lo.floor() as i64 - 1;
    let end = hi.floor() as i64 + 1;
    let len = ((end - start + 1) as usize).min(n);
    BucketSpan {
        next: start.rem_euclid(n as i64) as usize,
        remaining: len,
        n,
    }
}

/// Additive Gaussian sensor noise, deterministic by seed (a post step after `render`).
///
/// A channel value becomes `clamp(s + d, 0, 255)` with d = round(n) for n ~ N(0, σ): the
/// integer the float definition `clamp(s + n + 0.5) as u8` adds. The d come from a buffer
/// of 2¹⁶ draws made at construction: each block of [`NOISE_BLOCK_BYTES`] bytes of a frame
/// reads a run of it from a random start, drawn per block and frame from a ChaCha8 stream
/// (about 900 draws a 640×480 frame instead of one per byte). Within a block the values
/// are consecutive independent draws; from frame to frame a pixel's value comes from an
/// independent start. The loop over a run is a saturating add the compiler vectorises,
/// about 20× cheaper than a stream draw and a table lookup per byte.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    sigma: f32,
    /// d = round(n) of 2¹⁶ draws, then the first block again, so a run never wraps.
    offsets: Vec<i8>,
    rng: ChaCha8Rng,
    /// This frame's start in `offsets` of every block (reused).
    starts: Vec<u32>,
    /// Byte ranges `[lo, hi)` to write when only some pixels are wanted
    /// ([`Self::apply_only`]).
    wanted_runs: Option<Vec<(usize, usize)>>,
}

/// Bytes of a frame that read one run of the noise buffer.
pub const NOISE_BLOCK_BYTES: usize = 1024;
/// Draws in the noise buffer (a power of two: a start is a masked random word); 64 KB, so
/// the runs a frame reads stay in the core's cache.
const NOISE_BUFFER_LEN: usize = 1 << 16;
/// Largest σ the i8 offsets hold without clipping more than the 3.2σ tails.
pub const MAX_NOISE_SIGMA: f32 = 40.0;

impl SensorNoise {
    /// `sigma` in grey levels (0–255 scale), at most [`MAX_NOISE_SIGMA`].
    pub fn new(sigma: f32, seed: u64) -> Result<Self, RenderError> {
        if !(sigma.is_finite() && (0.0..=MAX_NOISE_SIGMA).contains(&sigma)) {
            return Err(RenderError::NoiseSigma(sigma));
        }
        let mut table_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_7ab1e);
        let normal = Normal::new(0.0f32, sigma).map_err(|_| RenderError::NoiseSigma(sigma))?;
        let mut offsets: Vec<i8> = (0..NOISE_BUFFER_LEN)
            .map(|_| {
                (normal.sample(&mut table_rng) + 0.5)
                    .floor()
                    .clamp(-127.0, 127.0) as i8
            })
            .collect();
        offsets.extend_from_within(..NOISE_BLOCK_BYTES);
        Ok(Self {
            sigma,
            offsets,
            rng: ChaCha8Rng::seed_from_u64(seed),
            starts: Vec::new(),
            wanted_runs: None,
        })
    }

    /// Adds noise from now on only to the pixels flagged in `wanted` (one flag per RGB
    /// pixel; `None`: all). A byte's noise does not depend on which others are written, so
    /// the wanted bytes get exactly the noise of a full pass, this frame and every later one.
    pub fn apply_only(&mut self, wanted: Option<&[bool]>) {
        self.wanted_runs = wanted.map(|w| {
            let mut runs: Vec<(usize, usize)> = Vec::new();
            for p in (0..w.len()).filter(|&p| w[p]) {
                match runs.last_mut() {
                    Some((_, end)) if *end == 3 * p => *end = 3 * p + 3,
                    _ => runs.push((3 * p, 3 * p + 3)),
                }
            }
            runs
        });
    }

    pub fn sigma(&self) -> f32 {
        self.sigma
    }

    /// `dst = clamp(src + noise)`; `src` and `dst` have the same length.
    pub fn apply(&mut self, src: &[u8], dst: &mut [u8]) -> Result<(), RenderError> {
        if src.len() != dst.len() {
            return Err(RenderError::BufferSize {
                name: "dst",
                expected: src.len(),
                got: dst.len(),
                width: src.len(),
                height: 1,
            });
        }
        // Every block's start, whether or not its bytes are written: the stream, and so
        // every later frame, is the same for any wanted set.
        let blocks = src.len().div_ceil(NOISE_BLOCK_BYTES);
        self.starts.clear();
        let mask = (NOISE_BUFFER_LEN - 1) as u32;
        for _ in 0..blocks {
            self.starts.push(self.rng.next_u32() & mask);
        }
        match self.wanted_runs.as_ref() {
            None => Self::add(&self.offsets, &self.starts, 0, src, dst),
            Some(runs) => {
                for &(lo, hi) in runs {
                    let hi = hi.min(src.len());
                    if lo < hi {
                        Self::add(
                            &self.offsets,
                            &self.starts,
                            lo,
                            &src[lo..hi],
                            &mut dst[lo..hi],
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// `dst = clamp(src + noise)` for the frame bytes from `first` on.
    fn add(offsets: &[i8], starts: &[u32], first: usize, src: &[u8], dst: &mut [u8]) {
        let mut at = first;
        let (mut src, mut dst) = (src, dst);
        while !src.is_empty() {
            let (block, within) = (at / NOISE_BLOCK_BYTES, at % NOISE_BLOCK_BYTES);
            let len = (NOISE_BLOCK_BYTES - within).min(src.len());
            let o = starts[block] as usize + within;
            let (s, src_rest) = src.split_at(len);
            let (d, dst_rest) = dst.split_at_mut(len);
            for ((s, d), &n) in s.iter().zip(d.iter_mut()).zip(&offsets[o..o + len]) {
                *d = (i16::from(*s) + i16::from(n)).clamp(0, 255) as u8;
            }
            (src, dst, at) = (src_rest, dst_rest, at + len);
        }
    }
}

/// Encodes a frame as baseline JPEG at quality `q` and decodes it again, to give simulated
/// frames the block and chroma artefacts of an MJPEG camera (a post step after `render`).
/// The encoder's output buffer is reused (jpeg-encoder, then zune-jpeg as the camera
/// sources decode); the codecs allocate their own tables internally.
#[derive(Debug, Clone)]
pub struct JpegRoundTrip {
    width_px: usize,
    height_px: usize,
    quality: u8,
    encoded: Vec<u8>,
    decoder: crate::camera::decode::JpegToRgb,
}

impl JpegRoundTrip {
    pub fn new(width_px: usize, height_px: usize, quality: u8) -> Result<Self, RenderError> {
        if !(1..=100).contains(&quality) {
            return Err(RenderError::JpegQuality(quality));
        }
        Ok(Self {
            width_px,
            height_px,
            quality,
            // 640×480 at q 85 encodes to ~60–120 kB; 3 bits per pixel covers q ≤ 95.
            encoded: Vec::with_capacity(width_px * height_px * 3 / 8 + 4096),
            decoder: crate::camera::decode::JpegToRgb::new(),
        })
    }

    pub fn quality(&self) -> u8 {
        self.quality
    }

    /// Size in bytes of the last encoded frame.
    pub fn encoded_len(&self) -> usize {
        self.encoded.len()
    }

    /// `dst` = decode(encode(`src`)); both RGB8 of the configured size.
    pub fn apply(&mut self, src: &[u8], dst: &mut [u8]) -> Result<(), RenderError> {
        let n = 3 * self.width_px * self.height_px;
        for (name, len) in [("src", src.len()), ("dst", dst.len())] {
            if len != n {
                return Err(RenderError::BufferSize {
                    name,
                    expected: n,
                    got: len,
                    width: self.width_px,
                    height: self.height_px,
                });
            }
        }
        self.encoded.clear();
        crate::codec::encode_jpeg_rgb(
            src,
            self.width_px,
            self.height_px,
            self.quality,
            &mut self.encoded,
        )
        .map_err(|e| RenderError::Jpeg(e.to_string()))?;
        self.decoder
            .decode_into(&self.encoded, self.width_px, self.height_px, dst)
            .map_err(RenderError::Jpeg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_bytes(n: usize, salt: u32) -> Vec<u8> {
        (0..n as u32)
            .map(|i| (hash2(i as i32, 0, salt) >> 24) as u8)
            .collect()
    }

    #[test]
    fn fast_floor_is_floor() {
        let special = [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0e-30,
            8_388_607.5,
            -8_388_607.5,
            8_388_608.0,
            -8_388_609.0,
            1e20,
            -1e20,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MIN_POSITIVE,
        ];
        let check = |x: f32| {
            assert_eq!(x.floor_fast().to_bits(), x.floor().to_bits(), "{x:e}");
        };
        special.iter().copied().for_each(check);
        assert!(f32::NAN.floor_fast().is_nan());
        // Every 97th bit pattern: all exponents, both signs, fractions of all kinds.
        (0..u32::MAX / 97)
            .map(|k| f32::from_bits(k * 97))
            .filter(|x| !x.is_nan())
            .for_each(check);
    }

    #[test]
    fn noise_is_gaussian_with_sigma_and_independent_between_pixels_and_frames() {
        // A mid-grey frame (no clamping): the added values are the noise itself.
        let n = 3 * 640 * 480;
        let src = vec![128u8; n];
        for sigma in [2.0f32, 3.0, 10.0] {
            let mut noise = SensorNoise::new(sigma, 3).unwrap();
            let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
            noise.apply(&src, &mut a).unwrap();
            noise.apply(&src, &mut b).unwrap();
            let d = |v: &[u8], i: usize| f64::from(v[i]) - 128.0;
            let mean = (0..n).map(|i| d(&a, i)).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| (d(&a, i) - mean).powi(2)).sum::<f64>() / n as f64;
            // Rounding to integers adds 1/12 to the variance (Sheppard).
            let want = f64::from(sigma).powi(2) + 1.0 / 12.0;
            // The frame's mean errs by the buffer's (2¹⁶ draws) and the frame's own sampling:
            // σ·√(2⁻¹⁶ + 1/n) ≈ 0.0042σ; four of those. The variance's standard error over
            // 9.2e5 values is var·√(2/n) ≈ 0.15 %.
            let mean_tol =
                4.0 * f64::from(sigma) * (1.0 / (1u64 << 16) as f64 + 1.0 / n as f64).sqrt();
            assert!(
                mean.abs() < mean_tol,
                "σ {sigma}: mean {mean} (±{mean_tol})"
            );
            assert!(
                (var / want - 1.0).abs() < 0.01,
                "σ {sigma}: var {var} vs {want}"
            );
            // Correlations: neighbours in a block, the same byte in the next frame.
            let corr = |x: &dyn Fn(usize) -> f64, y: &dyn Fn(usize) -> f64, m: usize| {
                (0..m).map(|i| (x(i) - mean) * (y(i) - mean)).sum::<f64>() / m as f64 / var
            };
            let next = corr(&|i| d(&a, i), &|i| d(&a, i + 1), n - 1);
            let frames = corr(&|i| d(&a, i), &|i| d(&b, i), n);
            // 4/√n ≈ 0.004: four standard errors of a zero correlation.
            assert!(
                next.abs() < 0.004,
                "σ {sigma}: neighbour correlation {next}"
            );
            assert!(
                frames.abs() < 0.004,
                "σ {sigma}: frame-to-frame correlation {frames}"
            );
        }
    }

    #[test]
    fn noise_saturates_at_the_ends_and_is_refused_beyond_the_range() {
        let mut noise = SensorNoise::new(10.0, 1).unwrap();
        let (black, white) = (vec![0u8; 4096], vec![255u8; 4096]);
        let mut out = vec![0u8; 4096];
        noise.apply(&black, &mut out).unwrap();
        // About half the draws are negative and clamp to 0; the rest add their value.
        let zeros = out.iter().filter(|&&v| v == 0).count();
        assert!((1700..2400).contains(&zeros), "{zeros} of 4096 at 0");
        noise.apply(&white, &mut out).unwrap();
        let full = out.iter().filter(|&&v| v == 255).count();
        assert!((1700..2400).contains(&full), "{full} of 4096 at 255");
        for bad in [-1.0, f32::NAN, MAX_NOISE_SIGMA + 1.0] {
            assert!(SensorNoise::new(bad, 1).is_err(), "σ {bad}");
        }
    }

    #[test]
    fn noise_on_wanted_pixels_only_matches_the_full_pass_there_and_after() {
        let pixels = 20_000;
        let src = frame_bytes(3 * pixels, 2);
        // Wanted: scattered runs and single pixels, across block boundaries.
        let wanted: Vec<bool> = (0..pixels)
            .map(|p| (p % 1000 < 300) || p % 97 == 0)
            .collect();
        let mut full = SensorNoise::new(2.0, 5).unwrap();
        let mut only = SensorNoise::new(2.0, 5).unwrap();
        only.apply_only(Some(&wanted));
        for frame in 0..3 {
            let (mut a, mut b) = (vec![0; src.len()], vec![0; src.len()]);
            full.apply(&src, &mut a).unwrap();
            only.apply(&src, &mut b).unwrap();
            for p in (0..pixels).filter(|&p| wanted[p]) {
                assert_eq!(
                    a[3 * p..3 * p + 3],
                    b[3 * p..3 * p + 3],
                    "frame {frame} pixel {p}"
                );
            }
        }
    }
}
