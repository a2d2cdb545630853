//! PCA of segmentation images (SPEC §4 "PCA", thesis §3.3): the mean image and the
//! eigen-images of downsampled floor masks, the explained variance of each component, the
//! projection of a run-time frame onto the first k components and the reconstruction.
//!
//! Images: [`MaskGrid`] block-averages the binary floor mask over a fixed `side × side` grid
//! laid on the bounding square of the LUT's floor pixels (the mirror annulus below the
//! horizon): each block's value is the fraction of its floor-set pixels the mask calls
//! floor, 0 for blocks with none (those have zero variance and never load a component).
//! The default side is 64 (4096 values): the thesis' 310 × 310 images cost 0.46 s to fit
//! per 135 images (NOTES.md) and 20 dot products of 96 100 values per frame, while 64 × 64
//! blocks of ≈ 7 × 7 pixels still resolve a doorway (≈ 10 px wide at 3 m) and fit in
//! ≈ 12 ms. The image domain rather than the bird's-eye grid because it holds everything
//! up to the horizon, as the thesis' images did, not only the 3 m disc. Each frame's
//! downsample counts the floor bytes of each block's row runs (≈ 7 pixels) eight bytes at a
//! time as one word (`count_nonzero`): runs that short keep a byte loop from vectorising,
//! which cost 4.6 % of a whole frame.
//!
//! Fit: the snapshot method. With the N centred images as rows of A (N × D, N ≪ D), the
//! eigen-decomposition of the N × N Gram matrix A·Aᵀ = U Λ Uᵀ gives the singular values
//! σᵢ = √λᵢ of A and its right singular vectors V = Aᵀ U Σ⁻¹ (the eigen-images); the
//! covariance eigenvalues are λᵢ / (N − 1). nalgebra's `SymmetricEigen` returns the
//! eigenvalues unsorted, so they are sorted here. Components with λᵢ ≤ 10⁻¹² · λ₁ carry
//! rounding only and are dropped; the kept ones are re-orthonormalised by Gram–Schmidt
//! (twice), since Aᵀuᵢ/σᵢ loses orthogonality as ε·λ₁/λᵢ for small λᵢ.
//!
//! Model files are versioned JSON ([`PcaFile`], through `crate::model_file`): loading
//! refuses a wrong version or kind, dimensions that do not match the grid, non-finite values, negative or unsorted
//! eigenvalues and components that are not orthonormal within 1e-6, each with its reason.
//!
//! [`Pca::project`] and [`Pca::reconstruct`] write into caller buffers and allocate nothing.

use std::path::Path;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::model_file::{ModelFileError, VersionedModel};
use crate::omni::OmniLut;

/// The only version written and read so far.
pub const FORMAT_VERSION: u32 = 1;
/// `kind` of a PCA model file.
pub const KIND_PCA: &str = "pca";
/// Default grid side of the downsampled images (see the module doc).
pub const DEFAULT_GRID_SIDE: usize = 64;
/// Components whose Gram eigenvalue is at most this fraction of the largest are dropped.
const RANK_TOLERANCE: f64 = 1e-12;
/// Orthonormality a loaded file must hold: |vᵢ·vⱼ − δᵢⱼ| ≤ 1e-6.
const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum PcaError {
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: String,
        expected: usize,
        got: usize,
    },
    #[error("{what} is not finite")]
    NonFinite { what: String },
    #[error("eigenvalues must be non-negative and non-increasing (index {index}: {value})")]
    Eigenvalues { index: usize, value: f64 },
    #[error("components {i} and {j} are not orthonormal: dot product {dot} (tolerance {ORTHONORMAL_TOLERANCE})")]
    NotOrthonormal { i: usize, j: usize, dot: f64 },
    #[error("need at least 2 images to fit, got {0}")]
    TooFewImages(usize),
    #[error("the images have no variance: every image equals the mean")]
    NoVariance,
    #[error("k = {k}: the model holds {available} components")]
    TooManyComponents { k: usize, available: usize },
    #[error("grid side {0}: must be 1..=1024")]
    GridSide(usize),
    #[error("image: {0}")]
    Image(String),
}

/// Block-averaging of a floor mask into a `side × side` image (see the module doc). Built
/// once from the LUT; [`MaskGrid::downsample`] allocates nothing.
#[derive(Debug, Clone)]
pub struct MaskGrid {
    side: usize,
    width_px: usize,
    height_px: usize,
    /// Runs of floor-set pixels on one image row inside one block: (first pixel index,
    /// length, block).
    runs: Vec<(u32, u16, u16)>,
    /// 1 / (floor-set pixels per block), 0 for empty blocks.
    inverse_count: Vec<f64>,
    /// Per-frame floor counts per block.
    counts: Vec<u32>,
}

impl MaskGrid {
    pub fn new(lut: &OmniLut, side: usize) -> Result<Self, PcaError> {
        if !(1..=1024).contains(&side) {
            return Err(PcaError::GridSide(side));
        }
        let (w, h) = (lut.width_px(), lut.height_px());
        let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
        for p in lut.floor_pixels() {
            let (r, c) = (p.index as usize / w, p.index as usize % w);
            (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
        }
        let mut runs = Vec::new();
        let mut count = vec![0u32; side * side];
        if r0 != usize::MAX {
            // The bounding square, centred on the bounding box of the floor pixels.
            let extent = (r1 - r0 + 1).max(c1 - c0 + 1) as f64;
            let (cr, cc) = ((r0 + r1) as f64 / 2.0, (c0 + c1) as f64 / 2.0);
            let (top, left) = (cr - extent / 2.0 + 0.5, cc - extent / 2.0 + 0.5);
            let block_of = |v: usize, origin: f64| {
                (((v as f64 + 0.5 - origin) / extent * side as f64) as usize).min(side - 1)
            };
            let mut current: Option<(u32, u16, u16)> = None;
            for p in lut.floor_pixels() {
                let i = p.index as usize;
                let (r, c) = (i / w, i % w);
                let block = (block_of(r, top) * side + block_of(c, left)) as u16;
                count[block as usize] += 1;
                match &mut current {
                    Some((start, len, b))
                        if *b == block && *start as usize + *len as usize == i =>
                    {
                        *len += 1
                    }
                    _ => {
                        if let Some(run) = current.take() {
                            runs.push(run);
                        }
                        current = Some((i as u32, 1, block));
                    }
                }
            }
            runs.extend(current);
        }
        let inverse_count = count
            .iter()
            .map(|&n| if n > 0 { 1.0 / n as f64 } else { 0.0 })
            .collect();
        Ok(Self {
            side,
            width_px: w,
            height_px: h,
            runs,
            inverse_count,
            counts: vec![0; side * side],
        })
    }

    pub fn side(&self) -> usize {
        self.side
    }

    /// The mean floor point (robot frame, m) of each block's floor-set pixels, `None` for a
    /// block with none: where on the floor a block looks, e.g. to restrict a PCA to the
    /// blocks ahead of the robot.
    pub fn block_centres_m(&self, lut: &OmniLut) -> Vec<Option<(f64, f64)>> {
        let mut point = vec![(0.0f32, 0.0f32); self.width_px * self.height_px];
        for p in lut.floor_pixels() {
            point[p.index as usize] = (p.x_m, p.y_m);
        }
        let mut sum = vec![(0.0, 0.0, 0usize); self.dim()];
        for &(start, len, block) in &self.runs {
            let s = &mut sum[block as usize];
            for &(x, y) in &point[start as usize..start as usize + len as usize] {
                (s.0, s.1, s.2) = (s.0 + x as f64, s.1 + y as f64, s.2 + 1);
            }
        }
        sum.iter()
            .map(|&(x, y, n)| (n > 0).then(|| (x / n as f64, y / n as f64)))
            .collect()
    }

    /// Values per image, `side²`.
    pub fn dim(&self) -> usize {
        self.side * self.side
    }

    /// Number of floor-set pixels in each block.
    pub fn pixels_per_block(&self) -> impl Iterator<Item = usize> + '_ {
        self.inverse_count.iter().map(|&k| {
            if k > 0.0 {
                (1.0 / k).round() as usize
            } else {
                0
            }
        })
    }

    /// The floor fraction of every block of `mask` (one byte per image pixel, non-zero =
    /// floor) into `out` (`side²` values, row-major). Allocates nothing.
    pub fn downsample(&mut self, mask: &[u8], out: &mut [f64]) {
        assert_eq!(mask.len(), self.width_px * self.height_px, "mask size");
        assert_eq!(out.len(), self.dim(), "output size");
        self.counts.fill(0);
        for &(start, len, block) in &self.runs {
            let floor = count_nonzero(mask, start as usize, len as usize);
            self.counts[block as usize] += floor;
        }
        for ((o, &n), &k) in out.iter_mut().zip(&self.counts).zip(&self.inverse_count) {
            *o = n as f64 * k;
        }
    }
}

/// The projection of every run-time frame onto the first k components, as
/// [`Pca::project`] computes it but in single precision with the mean folded in:
/// yᵢ = vᵢᵀx − vᵢᵀmean, the offsets vᵢᵀmean precomputed in f64, the weights and the image
/// in f32 and 16 partial sums per component. Half the bytes of the f64 components and no
/// subtraction per value: the 20 dot products of 4096 values (f64, `Pca::project`) were 3.5 %
/// of the samples of a profile of `perception/whole_frame`, this is 0.9 %.
/// On block fractions in [0, 1] and unit-norm components the result is within 1e-4 of
/// [`Pca::project`] (|vᵢᵀx| ≤ ‖x‖ ≤ 64, f32 sums of ≤ 256 terms a lane).
#[derive(Debug, Clone)]
pub struct Projector {
    dim: usize,
    /// Row-major `k × dim`.
    weights: Vec<f32>,
    offsets: Vec<f64>,
    /// The image in f32 (reused).
    image: Vec<f32>,
}

/// Partial sums per dot product in [`Projector::project`]: four SSE registers of f32,
/// enough independent adds to hide their latency.
const PROJECTOR_LANES: usize = 16;

impl Projector {
    /// Components projected onto.
    pub fn k(&self) -> usize {
        self.offsets.len()
    }

    /// yᵢ for i < k into `out` (k values). Allocates nothing.
    pub fn project(&mut self, x: &[f64], out: &mut [f64]) -> Result<(), PcaError> {
        if x.len() != self.dim {
            return Err(PcaError::Dimension {
                what: "image".into(),
                expected: self.dim,
                got: x.len(),
            });
        }
        if out.len() != self.k() {
            return Err(PcaError::Dimension {
                what: "projection".into(),
                expected: self.k(),
                got: out.len(),
            });
        }
        for (d, &v) in self.image.iter_mut().zip(x) {
            *d = v as f32;
        }
        for ((y, w), &offset) in out
            .iter_mut()
            .zip(self.weights.chunks_exact(self.dim))
            .zip(&self.offsets)
        {
            let mut acc = [0.0f32; PROJECTOR_LANES];
            let (xc, wc) = (
                self.image.chunks_exact(PROJECTOR_LANES),
                w.chunks_exact(PROJECTOR_LANES),
            );
            let mut s: f64 = xc
                .remainder()
                .iter()
                .zip(wc.remainder())
                .map(|(&a, &b)| f64::from(a * b))
                .sum();
            for (xs, ws) in xc.zip(wc) {
                for l in 0..PROJECTOR_LANES {
                    acc[l] += xs[l] * ws[l];
                }
            }
            s += acc.iter().map(|&a| f64::from(a)).sum::<f64>();
            *y = s - offset;
        }
        Ok(())
    }
}

/// Bytes `0x01` in every lane of a `u64`.
const LANES_01: u64 = 0x0101_0101_0101_0101;

/// Number of non-zero bytes of `mask[start..start + len]`. A block's run within one row
/// is ≈ 7 pixels (64 blocks across the ≈ 460-pixel annulus), too short for the byte loop
/// to vectorise: eight bytes at a time are read as one word instead (the bytes past the
/// run masked off), each byte folded to its "non-zero" bit and the bits summed by one
/// multiplication.
#[inline(always)]
fn count_nonzero(mask: &[u8], start: usize, len: usize) -> u32 {
    let mut at = start;
    let end = start + len;
    let mut floor = 0u32;
    while at < end {
        let Some(bytes) = mask.get(at..at + 8) else {
            return floor + mask[at..end].iter().filter(|&&v| v != 0).count() as u32;
        };
        let mut word = u64::from_le_bytes(bytes.try_into().expect("8 bytes"));
        let taken = (end - at).min(8);
        if taken < 8 {
            word &= u64::MAX >> (8 * (8 - taken));
        }
        // Bit 7 of each byte: set when the byte is non-zero (the low seven bits plus 0x7f
        // carry into bit 7 unless they are all zero, and never out of the byte).
        let nonzero = ((word & (0x7f * LANES_01)) + 0x7f * LANES_01) | word;
        let ones = (nonzero >> 7) & LANES_01;
        floor += (ones.wrapping_mul(LANES_01) >> 56) as u32;
        at += taken;
    }
    floor
}

/// A fitted PCA: mean image and components (orthonormal eigen-images), strongest first.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    grid_side: usize,
    dim: usize,
    mean: Vec<f64>,
    /// Row-major `k × dim`: component i is `components[i·dim..(i+1)·dim]`.
    components: Vec<f64>,
    /// Covariance eigenvalues λᵢ/(N − 1), non-increasing.
    eigenvalues: Vec<f64>,
    /// Sum of all covariance eigenvalues (the total variance), kept components or not.
    total_variance: f64,
    n_images: usize,
}

impl Pca {
    /// Fits from `images` (each `grid_side²` values, e.g. from [`MaskGrid::downsample`]),
    /// keeping at most `max_components` components.
    pub fn fit(
        images: &[Vec<f64>],
        grid_side: usize,
        max_components: usize,
    ) -> Result<Self, PcaError> {
        let n = images.len();
        if n < 2 {
            return Err(PcaError::TooFewImages(n));
        }
        let dim = grid_side * grid_side;
        for (i, img) in images.iter().enumerate() {
            if img.len() != dim {
                return Err(PcaError::Dimension {
                    what: format!("image {i}"),
                    expected: dim,
                    got: img.len(),
                });
            }
            if img.iter().any(|v| !v.is_finite()) {
                return Err(PcaError::NonFinite {
                    what: format!("image {i}"),
                });
            }
        }
        let mut mean = vec![0.0; dim];
        for img in images {
            for (m, &v) in mean.iter_mut().zip(img) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let a = DMatrix::from_fn(n, dim, |i, j| images[i][j] - mean[j]);
        // A·Aᵀ as `a * a.transpose()`: NOTES.md measured the `*_tr_*` forms 12× slower.
        let gram = &a * a.transpose();
        let eig = gram.symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        let lambda_max = eig.eigenvalues[order[0]];
        if !(lambda_max > 0.0) {
            return Err(PcaError::NoVariance);
        }
        let total_variance =
            eig.eigenvalues.iter().map(|l| l.max(0.0)).sum::<f64>() / (n - 1) as f64;
        let mut components = Vec::new();
        let mut eigenvalues = Vec::new();
        for &i in &order {
            let lambda = eig.eigenvalues[i];
            if eigenvalues.len() == max_components || lambda <= RANK_TOLERANCE * lambda_max {
                break;
            }
            // vᵢ = Aᵀuᵢ / σᵢ.
            let u = eig.eigenvectors.column(i);
            let v = a.transpose() * u / lambda.sqrt();
            components.extend(v.iter());
            eigenvalues.push(lambda / (n - 1) as f64);
        }
        let k = eigenvalues.len();
        gram_schmidt(&mut components, k, dim);
        gram_schmidt(&mut components, k, dim);
        Ok(Self {
            grid_side,
            dim,
            mean,
            components,
            eigenvalues,
            total_variance,
            n_images: n,
        })
    }

    pub fn grid_side(&self) -> usize {
        self.grid_side
    }
    pub fn dim(&self) -> usize {
        self.dim
    }
    pub fn n_components(&self) -> usize {
        self.eigenvalues.len()
    }
    pub fn n_images(&self) -> usize {
        self.n_images
    }
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }
    /// Component (eigen-image) `i`, unit norm.
    pub fn component(&self, i: usize) -> &[f64] {
        &self.components[i * self.dim..(i + 1) * self.dim]
    }
    /// Covariance eigenvalues of the kept components, non-increasing.
    pub fn eigenvalues(&self) -> &[f64] {
        &self.eigenvalues
    }
    pub fn total_variance(&self) -> f64 {
        self.total_variance
    }

    /// Fraction of the total variance each kept component explains.
    pub fn explained_variance_ratio(&self) -> impl Iterator<Item = f64> + '_ {
        let t = self.total_variance;
        self.eigenvalues
            .iter()
            .map(move |&l| if t > 0.0 { l / t } else { 0.0 })
    }

    /// yᵢ = vᵢᵀ(x − mean) for i < `out.len()` (at most the kept components). Allocates
    /// nothing.
    pub fn project(&self, x: &[f64], out: &mut [f64]) -> Result<(), PcaError> {
        if x.len() != self.dim {
            return Err(PcaError::Dimension {
                what: "image".into(),
                expected: self.dim,
                got: x.len(),
            });
        }
        if out.len() > self.n_components() {
            return Err(PcaError::TooManyComponents {
                k: out.len(),
                available: self.n_components(),
            });
        }
        for (y, v) in out.iter_mut().zip(self.components.chunks_exact(self.dim)) {
            // Four partial sums: the dependency chain of one accumulator bounds a dot
            // product at one add per 4 cycles; four let the adds overlap.
            let mut acc = [0.0f64; 4];
            let (xc, vc) = (x.chunks_exact(4), v.chunks_exact(4));
            let (xr, vr, mr) = (
                xc.remainder(),
                vc.remainder(),
                self.mean.chunks_exact(4).remainder(),
            );
            for ((xs, vs), ms) in xc.zip(vc).zip(self.mean.chunks_exact(4)) {
                for l in 0..4 {
                    acc[l] += vs[l] * (xs[l] - ms[l]);
                }
            }
            let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
            for ((&xv, &vv), &mv) in xr.iter().zip(vr).zip(mr) {
                s += vv * (xv - mv);
            }
            *y = s;
        }
        Ok(())
    }

    /// The run-time form of [`Self::project`] onto the first `k` components
    /// ([`Projector`]). Allocates.
    pub fn projector(&self, k: usize) -> Result<Projector, PcaError> {
        if k > self.n_components() {
            return Err(PcaError::TooManyComponents {
                k,
                available: self.n_components(),
            });
        }
        let weights = self.components[..k * self.dim]
            .iter()
            .map(|&v| v as f32)
            .collect();
        let offsets = (0..k)
            .map(|i| {
                self.component(i)
                    .iter()
                    .zip(&self.mean)
                    .map(|(v, m)| v * m)
                    .sum()
            })
            .collect();
        Ok(Projector {
            dim: self.dim,
            weights,
            offsets,
            image: vec![0.0; self.dim],
        })
    }

    /// x̂ = mean + Σᵢ yᵢ vᵢ over the given coefficients into `out`. Allocates nothing.
    pub fn reconstruct(&self, coefficients: &[f64], out: &mut [f64]) -> Result<(), PcaError> {
        if out.len() != self.dim {
            return Err(PcaError::Dimension {
                what: "reconstruction".into(),
                expected: self.dim,
                got: out.len(),
            });
        }
        if coefficients.len() > self.n_components() {
            return Err(PcaError::TooManyComponents {
                k: coefficients.len(),
                available: self.n_components(),
            });
        }
        out.copy_from_slice(&self.mean);
        for (&y, v) in coefficients
            .iter()
            .zip(self.components.chunks_exact(self.dim))
        {
            for (o, &vv) in out.iter_mut().zip(v) {
                *o += y * vv;
            }
        }
        Ok(())
    }

    /// The file form of this model.
    pub fn to_file(&self) -> PcaFile {
        PcaFile {
            format_version: FORMAT_VERSION,
            kind: KIND_PCA.to_string(),
            grid_side: self.grid_side,
            n_images: self.n_images,
            total_variance: self.total_variance,
            mean: self.mean.clone(),
            eigenvalues: self.eigenvalues.clone(),
            components: self
                .components
                .chunks_exact(self.dim)
                .map(|c| c.to_vec())
                .collect(),
        }
    }

    /// Checks `file` (see the module doc; `origin` names it in errors) and builds the model.
    pub fn from_file(file: &PcaFile, origin: &str) -> Result<Self, ModelFileError<PcaError>> {
        file.check(origin)?;
        Ok(Self::from_checked(file))
    }

    fn from_checked(file: &PcaFile) -> Self {
        Self {
            grid_side: file.grid_side,
            dim: file.grid_side * file.grid_side,
            mean: file.mean.clone(),
            components: file.components.iter().flatten().cloned().collect(),
            eigenvalues: file.eigenvalues.clone(),
            total_variance: file.total_variance,
            n_images: file.n_images,
        }
    }

    pub fn save(&self, path: &Path) -> Result<(), ModelFileError<PcaError>> {
        self.to_file().save(path)
    }

    pub fn load(path: &Path) -> Result<Self, ModelFileError<PcaError>> {
        Ok(Self::from_checked(&PcaFile::load(path)?))
    }

    /// Writes the mean image and the first `k` eigen-images as 8-bit grey PNGs
    /// (`mean.png`, `eigen_00.png`, …) into `dir`, each block `scale × scale` pixels. The
    /// mean maps [0, 1] to black…white; an eigen-image maps ±max|v| to black…white (mid-grey
    /// is 0). Returns the paths written.
    pub fn write_images(
        &self,
        dir: &Path,
        k: usize,
        scale: usize,
    ) -> Result<Vec<std::path::PathBuf>, PcaError> {
        let s = self.grid_side;
        let scale = scale.max(1);
        let write = |name: String, value: &dyn Fn(usize) -> f64| -> Result<_, PcaError> {
            let grey: Vec<u8> = (0..s * s)
                .map(|i| (value(i).clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect();
            let big = crate::codec::enlarge_grey(&grey, s, s, scale);
            let path = dir.join(name);
            crate::codec::save_png(
                &path,
                &big,
                s * scale,
                s * scale,
                crate::codec::PngPixels::Grey,
            )
            .map_err(|e| PcaError::Image(e.to_string()))?;
            Ok(path)
        };
        let mut paths = vec![write("mean.png".into(), &|i| self.mean[i])?];
        for c in 0..k.min(self.n_components()) {
            let v = self.component(c);
            let m = v
                .iter()
                .fold(0.0f64, |a, &b| a.max(b.abs()))
                .max(f64::MIN_POSITIVE);
            paths.push(write(format!("eigen_{c:02}.png"), &|i| {
                0.5 + 0.5 * v[i] / m
            })?);
        }
        Ok(paths)
    }

    /// The scree plot (explained variance per component and cumulative) as SVG.
    pub fn write_scree_svg(&self, path: &Path, title: &str) -> anyhow::Result<()> {
        crate::plot::ScreePlot {
            title: title.to_string(),
            explained: self.explained_variance_ratio().collect(),
        }
        .write_svg(path)
    }
}

/// Orthonormalises the `k` rows of `m` (row-major `k × dim`) in place, in order
/// (modified Gram–Schmidt).
fn gram_schmidt(m: &mut [f64], k: usize, dim: usize) {
    for i in 0..k {
        let (done, rest) = m.split_at_mut(i * dim);
        let v = &mut rest[..dim];
        for u in done.chunks_exact(dim) {
            let d: f64 = u.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(x, &a)| *x -= d * a);
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

/// The model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PcaFile {
    pub format_version: u32,
    pub kind: String,
    /// The images are `grid_side × grid_side` blocks ([`MaskGrid`]).
    pub grid_side: usize,
    pub n_images: usize,
    /// Total variance of the training images (sum over all covariance eigenvalues).
    pub total_variance: f64,
    /// `grid_side²` values, row-major.
    pub mean: Vec<f64>,
    /// Covariance eigenvalue of each component, non-increasing.
    pub eigenvalues: Vec<f64>,
    /// One row of `grid_side²` values per component, orthonormal.
    pub components: Vec<Vec<f64>>,
}

impl VersionedModel for PcaFile {
    const KIND: &'static str = KIND_PCA;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = PcaError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    /// The content checks (see the module doc); the loader checks the header.
    fn validate(&self) -> Result<(), PcaError> {
        if !(1..=1024).contains(&self.grid_side) {
            return Err(PcaError::GridSide(self.grid_side));
        }
        let dim = self.grid_side * self.grid_side;
        let check_dim = |what: String, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(PcaError::Dimension {
                    what,
                    expected,
                    got,
                })
            }
        };
        let finite = |what: String, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(PcaError::NonFinite { what })
            }
        };
        check_dim("mean".into(), dim, self.mean.len())?;
        finite("mean".into(), &self.mean)?;
        check_dim(
            "eigenvalues (one per component)".into(),
            self.components.len(),
            self.eigenvalues.len(),
        )?;
        finite("eigenvalues".into(), &self.eigenvalues)?;
        finite("total_variance".into(), &[self.total_variance])?;
        for (i, c) in self.components.iter().enumerate() {
            check_dim(format!("components[{i}]"), dim, c.len())?;
            finite(format!("components[{i}]"), c)?;
        }
        for (i, &l) in self.eigenvalues.iter().enumerate() {
            if l < 0.0 || (i > 0 && l > self.eigenvalues[i - 1]) {
                return Err(PcaError::Eigenvalues { index: i, value: l });
            }
        }
        for (i, a) in self.components.iter().enumerate() {
            for (j, b) in self.components.iter().enumerate().take(i + 1) {
                let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                let expected = if i == j { 1.0 } else { 0.0 };
                if (dot - expected).abs() > ORTHONORMAL_TOLERANCE {
                    return Err(PcaError::NotOrthonormal { i, j, dot });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `n` images of side `side` in the span of `k` fixed random directions around a fixed
    /// mean, plus uniform noise of half-width `noise`.
    fn subspace_data(n: usize, side: usize, k: usize, noise: f64, seed: u64) -> Vec<Vec<f64>> {
        let d = side * side;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mean: Vec<f64> = (0..d).map(|_| rng.random_range(0.0..1.0)).collect();
        let basis: Vec<Vec<f64>> = (0..k)
            .map(|_| (0..d).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        (0..n)
            .map(|_| {
                let coef: Vec<f64> = (0..k)
                    .map(|j| rng.random_range(-1.0..1.0) * (k - j) as f64)
                    .collect();
                (0..d)
                    .map(|i| {
                        mean[i]
                            + (0..k).map(|j| coef[j] * basis[j][i]).sum::<f64>()
                            + rng.random_range(-noise..=noise)
                    })
                    .collect()
            })
            .collect()
    }

    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    #[test]
    fn a_k_dimensional_subspace_is_found_and_reconstructed_to_the_noise() {
        let (n, side, k, noise) = (40, 12, 3, 1e-4);
        let data = subspace_data(n, side, k, noise, 1);
        let pca = Pca::fit(&data, side, 10).unwrap();
        let ratios: Vec<f64> = pca.explained_variance_ratio().collect();
        let first_k: f64 = ratios[..k].iter().sum();
        assert!(
            first_k > 0.999,
            "first {k} ratios sum to {first_k}: {ratios:?}"
        );
        // Residual after k components: the noise outside the subspace. Uniform noise of
        // half-width a has variance a²/3 per value; the reconstruction keeps the part of
        // it inside the k-dimensional span and the mean (≈ (k+1)/d of it), so the RMS
        // residual lies below a/√3 and above half of it.
        let mut y = vec![0.0; k];
        let mut rec = vec![0.0; side * side];
        let mut sq = 0.0;
        for img in &data {
            pca.project(img, &mut y).unwrap();
            pca.reconstruct(&y, &mut rec).unwrap();
            sq += img
                .iter()
                .zip(&rec)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>();
        }
        let rms = (sq / (n * side * side) as f64).sqrt();
        let sigma = noise / 3f64.sqrt();
        assert!(
            rms < sigma && rms > 0.5 * sigma,
            "RMS residual {rms:e}, noise σ {sigma:e}"
        );
    }

    #[test]
    fn components_are_orthonormal() {
        let data = subspace_data(30, 10, 6, 1e-3, 2);
        let pca = Pca::fit(&data, 10, 29).unwrap();
        assert!(pca.n_components() >= 6);
        for i in 0..pca.n_components() {
            for j in 0..=i {
                let d = dot(pca.component(i), pca.component(j));
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((d - e).abs() < 1e-9, "v{i}·v{j} = {d}");
            }
        }
    }

    #[test]
    fn eigenvalues_match_an_svd_of_the_centred_data() {
        // Independent computation: nalgebra's SVD of the N × D centred data matrix,
        // covariance eigenvalue = σ²/(N − 1).
        let (n, side) = (12, 5);
        let data = subspace_data(n, side, 4, 0.05, 3);
        let pca = Pca::fit(&data, side, n).unwrap();
        let d = side * side;
        let mean: Vec<f64> = (0..d)
            .map(|j| data.iter().map(|r| r[j]).sum::<f64>() / n as f64)
            .collect();
        let a = DMatrix::from_fn(n, d, |i, j| data[i][j] - mean[j]);
        let mut sv: Vec<f64> = a
            .svd(false, false)
            .singular_values
            .iter()
            .cloned()
            .collect();
        sv.sort_by(|x, y| y.total_cmp(x));
        // Centring leaves rank N − 1; every kept component has its singular value.
        assert_eq!(pca.n_components(), n - 1);
        for (i, (&l, s)) in pca.eigenvalues().iter().zip(&sv).enumerate() {
            let expected = s * s / (n - 1) as f64;
            assert!(
                (l - expected).abs() <= 1e-8 * expected,
                "eigenvalue {i}: {l} vs SVD {expected}"
            );
        }
        let total: f64 = sv.iter().map(|s| s * s).sum::<f64>() / (n - 1) as f64;
        assert!((pca.total_variance() - total).abs() <= 1e-8 * total);
    }

    #[test]
    fn projection_is_v_transpose_times_the_centred_image() {
        let data = subspace_data(20, 8, 5, 0.01, 4);
        let pca = Pca::fit(&data, 8, 7).unwrap();
        let x = &data[3];
        let mut y = vec![0.0; 7];
        pca.project(x, &mut y).unwrap();
        for (i, &yi) in y.iter().enumerate() {
            // Independently: the plain sum Σⱼ vᵢⱼ(xⱼ − meanⱼ).
            let expected: f64 = (0..64)
                .map(|j| pca.component(i)[j] * (x[j] - pca.mean()[j]))
                .sum();
            assert!((yi - expected).abs() < 1e-12, "y{i} = {yi} vs {expected}");
        }
        let mut too_many = vec![0.0; 8];
        assert!(matches!(
            pca.project(x, &mut too_many),
            Err(PcaError::TooManyComponents { .. })
        ));
    }

    #[test]
    fn the_projector_matches_project_within_its_stated_bound() {
        // Block fractions in [0, 1] on the default 64 × 64 grid: random masks' fractions
        // around a fitted mean, and an image the components were not fitted on.
        let side = DEFAULT_GRID_SIDE;
        let dim = side * side;
        let image = |seed: u64| -> Vec<f64> {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..dim)
                .map(|j| {
                    let noise: f64 = rng.random_range(0.0..1.0);
                    // A smooth floor-like pattern plus noise, kept in [0, 1].
                    let (r, c) = ((j / side) as f64, (j % side) as f64);
                    (0.5 + 0.3 * (r / 9.0 + seed as f64).sin() * (c / 7.0).cos() + 0.2 * noise
                        - 0.1)
                        .clamp(0.0, 1.0)
                })
                .collect()
        };
        let data: Vec<Vec<f64>> = (0..30).map(image).collect();
        let pca = Pca::fit(&data, side, 20).unwrap();
        let k = pca.n_components().min(20);
        let mut projector = pca.projector(k).unwrap();
        assert_eq!(projector.k(), k);
        let (mut exact, mut fast) = (vec![0.0; k], vec![0.0; k]);
        let mut worst = 0.0f64;
        for x in data.iter().take(5).chain([&image(99)]) {
            pca.project(x, &mut exact).unwrap();
            projector.project(x, &mut fast).unwrap();
            for (a, b) in exact.iter().zip(&fast) {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst <= 1e-4, "largest difference {worst}");
        assert!(matches!(
            pca.projector(pca.n_components() + 1),
            Err(PcaError::TooManyComponents { .. })
        ));
        assert!(matches!(
            projector.project(&data[0][1..], &mut fast),
            Err(PcaError::Dimension { .. })
        ));
    }

    #[test]
    fn files_round_trip_and_bad_files_are_refused_with_the_reason() {
        let data = subspace_data(10, 6, 3, 0.01, 5);
        let pca = Pca::fit(&data, 6, 5).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pca.json");
        pca.save(&path).unwrap();
        // serde_json writes the shortest round-trip form; its default parser may land one
        // ulp off, so compare within 4 ulp-sized relative steps.
        let back = Pca::load(&path).unwrap();
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() <= 1e-15 * x.abs().max(y.abs()).max(1e-300))
        };
        assert_eq!(
            (back.grid_side(), back.n_components(), back.n_images()),
            (6, pca.n_components(), 10)
        );
        assert!(close(back.mean(), pca.mean()));
        assert!(close(back.eigenvalues(), pca.eigenvalues()));
        for i in 0..pca.n_components() {
            assert!(close(back.component(i), pca.component(i)), "component {i}");
        }
        let refused_file = |edit: &dyn Fn(&mut PcaFile)| {
            let mut f = pca.to_file();
            edit(&mut f);
            Pca::from_file(&f, "pca.json").unwrap_err()
        };
        let refused = |edit: &dyn Fn(&mut PcaFile)| {
            let e = refused_file(edit);
            assert!(e.to_string().starts_with("pca.json: "), "{e}");
            e.reason().cloned().unwrap_or_else(|| panic!("{e}"))
        };
        assert!(matches!(
            refused_file(&|f| f.format_version = 2),
            ModelFileError::Version { found: 2, .. }
        ));
        assert!(matches!(
            refused_file(&|f| f.kind = "seds".into()),
            ModelFileError::Kind { .. }
        ));
        assert!(matches!(
            refused(&|f| f.grid_side = 7),
            PcaError::Dimension { .. }
        ));
        assert!(matches!(
            refused(&|f| f.components[1].pop().map(|_| ()).unwrap()),
            PcaError::Dimension { .. }
        ));
        assert!(matches!(
            refused(&|f| f.mean[3] = f64::NAN),
            PcaError::NonFinite { .. }
        ));
        let e = refused(&|f| f.components[2] = f.components[1].clone());
        assert!(
            matches!(e, PcaError::NotOrthonormal { i: 2, j: 1, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("not orthonormal"), "{e}");
        assert!(matches!(
            refused(&|f| f.eigenvalues.swap(0, 1)),
            PcaError::Eigenvalues { index: 1, .. }
        ));
        // JSON has no NaN: a hand-edited null is refused by the parser with its path.
        let text = std::fs::read_to_string(&path).unwrap();
        let bad = text.replacen("\"format_version\": 1", "\"format_version\": null", 1);
        let e = PcaFile::from_json(&bad, "bad.json").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("bad.json: format_version: invalid type: null"),
            "{e}"
        );
    }

    #[test]
    fn images_and_scree_plot_are_written() {
        let data = subspace_data(10, 6, 3, 0.01, 6);
        let pca = Pca::fit(&data, 6, 5).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let paths = pca.write_images(dir.path(), 3, 4).unwrap();
        assert_eq!(paths.len(), 4);
        let bytes = std::fs::read(&paths[1]).unwrap();
        let (mut scratch, mut rgb) = (Vec::new(), vec![0u8; 3 * 24 * 24]);
        crate::camera::decode::png_to_rgb(&bytes, 24, 24, &mut scratch, &mut rgb).unwrap();
        // An eigen-image maps its extreme value to black or white.
        assert!(rgb.iter().any(|&p| p == 0 || p == 255));
        let svg = dir.path().join("scree.svg");
        pca.write_scree_svg(&svg, "scree").unwrap();
        let s = std::fs::read_to_string(&svg).unwrap();
        assert!(
            s.starts_with("<svg") && s.contains("scree"),
            "{}",
            &s[..100]
        );
    }
}
