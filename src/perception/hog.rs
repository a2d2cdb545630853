//! Histograms of oriented gradients (Dalal & Triggs 2005; thesis App. E, "a cell size of 8"):
//! the descriptor of the door detector, computed once over a whole grey image so that every
//! sliding window reads its blocks without recomputing them.
//!
//! Gradients are centred differences [−1, 0, 1] in x and y (the image edge replicated; with
//! `wrap_x` the columns wrap round, as a 360° panorama does). Each pixel votes its magnitude
//! into `bins` unsigned orientation bins over 0°–180° whose centres are k·180°/bins (0°, 20°,
//! …, 160° for 9): a vote goes to the two nearest centres in proportion to closeness, so a
//! vertical edge (a horizontal gradient, 0°) fills bin 0 alone. Cells are `cell_px`² pixels
//! (the remainder of a size that is not a multiple is left out); blocks are 2 × 2 cells at a
//! stride of one cell, each normalised by L2-Hys: v/√(‖v‖² + ε²), clipped at 0.2, normalised
//! again (ε = 1 grey level, so a flat block stays 0). No spatial (trilinear) interpolation
//! of the votes: a pixel votes in its own cell only.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq)]
pub struct HogParams {
    pub cell_px: usize,
    pub bins: usize,
    pub block_cells: usize,
    /// L2-Hys clipping level.
    pub clip: f32,
    /// Columns wrap round (a panorama): blocks also wrap, so there are as many block
    /// columns as cell columns.
    pub wrap_x: bool,
}

impl Default for HogParams {
    /// Dalal–Triggs: 8 px cells (the thesis's), 9 bins, 2 × 2 blocks, clip 0.2.
    fn default() -> Self {
        Self {
            cell_px: 8,
            bins: 9,
            block_cells: 2,
            clip: 0.2,
            wrap_x: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum HogError {
    #[error("HOG: {0}")]
    Params(String),
    #[error("HOG: image holds {got} bytes; a {width}×{height} grey image needs {expected}")]
    Size {
        got: usize,
        expected: usize,
        width: usize,
        height: usize,
    },
    #[error("HOG window: {0}")]
    Window(String),
}

/// ε of the block normalisation, in grey levels.
const NORM_EPS: f32 = 1.0;

/// The HOG of one image size: `new` allocates, `process` fills the cell histograms and the
/// normalised blocks and allocates nothing.
#[derive(Debug, Clone)]
pub struct Hog {
    params: HogParams,
    width_px: usize,
    height_px: usize,
    cells_x: usize,
    cells_y: usize,
    blocks_x: usize,
    blocks_y: usize,
    /// Cell histograms, row-major by cell, `bins` each.
    cells: Vec<f32>,
    /// Normalised blocks, row-major by block, `block_len` each.
    blocks: Vec<f32>,
}

impl Hog {
    pub fn new(params: HogParams, width_px: usize, height_px: usize) -> Result<Self, HogError> {
        if params.cell_px == 0 || params.bins < 2 || params.block_cells == 0 {
            return Err(HogError::Params(format!(
                "cell_px {}, bins {}, block_cells {}: allowed are cell_px ≥ 1, bins ≥ 2, \
                 block_cells ≥ 1",
                params.cell_px, params.bins, params.block_cells
            )));
        }
        if !(params.clip > 0.0 && params.clip <= 1.0) {
            return Err(HogError::Params(format!(
                "clip {}: allowed is 0 < clip ≤ 1",
                params.clip
            )));
        }
        let (cells_x, cells_y) = (width_px / params.cell_px, height_px / params.cell_px);
        if cells_x < params.block_cells || cells_y < params.block_cells {
            return Err(HogError::Params(format!(
                "a {width_px}×{height_px} image holds {cells_x}×{cells_y} cells of {} px; a \
                 block needs {}×{}",
                params.cell_px, params.block_cells, params.block_cells
            )));
        }
        let blocks_x = if params.wrap_x {
            cells_x
        } else {
            cells_x + 1 - params.block_cells
        };
        let blocks_y = cells_y + 1 - params.block_cells;
        let block_len = params.block_cells * params.block_cells * params.bins;
        Ok(Self {
            cells: vec![0.0; cells_x * cells_y * params.bins],
            blocks: vec![0.0; blocks_x * blocks_y * block_len],
            params,
            width_px,
            height_px,
            cells_x,
            cells_y,
            blocks_x,
            blocks_y,
        })
    }

    pub fn params(&self) -> &HogParams {
        &self.params
    }
    pub fn cells(&self) -> (usize, usize) {
        (self.cells_x, self.cells_y)
    }
    pub fn blocks(&self) -> (usize, usize) {
        (self.blocks_x, self.blocks_y)
    }
    /// Values of one block.
    pub fn block_len(&self) -> usize {
        self.params.block_cells * self.params.block_cells * self.params.bins
    }

    /// The (unnormalised) histogram of cell (`cx`, `cy`).
    pub fn cell(&self, cx: usize, cy: usize) -> &[f32] {
        let b = self.params.bins;
        &self.cells[(cy * self.cells_x + cx) * b..][..b]
    }

    /// The normalised block whose top-left cell is (`bx`, `by`): the cells' histograms in
    /// row-major cell order.
    pub fn block(&self, bx: usize, by: usize) -> &[f32] {
        let n = self.block_len();
        &self.blocks[(by * self.blocks_x + bx) * n..][..n]
    }

    /// Computes the cell histograms and the blocks of `grey` (row-major, one byte a pixel).
    pub fn process(&mut self, grey: &[u8]) -> Result<(), HogError> {
        let (w, h) = (self.width_px, self.height_px);
        if grey.len() != w * h {
            return Err(HogError::Size {
                got: grey.len(),
                expected: w * h,
                width: w,
                height: h,
            });
        }
        let HogParams {
            cell_px,
            bins,
            wrap_x,
            ..
        } = self.params;
        self.cells.fill(0.0);
        let bin_width = std::f32::consts::PI / bins as f32;
        for y in 0..self.cells_y * cell_px {
            let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let row = &grey[y * w..(y + 1) * w];
            let cy = y / cell_px;
            for x in 0..self.cells_x * cell_px {
                let (left, right) = if wrap_x {
                    ((x + w - 1) % w, (x + 1) % w)
                } else {
                    (x.saturating_sub(1), (x + 1).min(w - 1))
                };
                let gx = f32::from(row[right]) - f32::from(row[left]);
                let gy = f32::from(grey[down * w + x]) - f32::from(grey[up * w + x]);
                let mag = (gx * gx + gy * gy).sqrt();
                if mag == 0.0 {
                    continue;
                }
                // Unsigned orientation in [0, π).
                let mut theta = gy.atan2(gx);
                if theta < 0.0 {
                    theta += std::f32::consts::PI;
                }
                let pos = theta / bin_width;
                let lo = (pos.floor() as usize) % bins;
                let frac = pos - pos.floor();
                let hi = (lo + 1) % bins;
                let cell = &mut self.cells[(cy * self.cells_x + x / cell_px) * bins..][..bins];
                cell[lo] += mag * (1.0 - frac);
                cell[hi] += mag * frac;
            }
        }
        let k = self.params.block_cells;
        let n = self.block_len();
        for by in 0..self.blocks_y {
            for bx in 0..self.blocks_x {
                let out = &mut self.blocks[(by * self.blocks_x + bx) * n..][..n];
                let mut o = 0;
                for dy in 0..k {
                    for dx in 0..k {
                        let cx = (bx + dx) % self.cells_x;
                        let src = &self.cells[((by + dy) * self.cells_x + cx) * bins..][..bins];
                        out[o..o + bins].copy_from_slice(src);
                        o += bins;
                    }
                }
                l2_hys(out, self.params.clip);
            }
        }
        Ok(())
    }

    /// Length of the descriptor of a window `cells_w` cells wide over the full height.
    pub fn window_len(&self, cells_w: usize) -> usize {
        (cells_w + 1).saturating_sub(self.params.block_cells) * self.blocks_y * self.block_len()
    }

    /// Writes into `out` the descriptor of the window of `cells_w` cell columns starting at
    /// cell column `first_cell_x` over the image's full height: its blocks, block row by
    /// block row. With `wrap_x` the window may run past the right edge into the left one.
    pub fn window(
        &self,
        first_cell_x: usize,
        cells_w: usize,
        out: &mut [f32],
    ) -> Result<(), HogError> {
        let k = self.params.block_cells;
        if cells_w < k || cells_w > self.cells_x {
            return Err(HogError::Window(format!(
                "{cells_w} cells wide; allowed is {k}..={} for this image",
                self.cells_x
            )));
        }
        if !self.params.wrap_x && first_cell_x + cells_w > self.cells_x {
            return Err(HogError::Window(format!(
                "cells {first_cell_x}..{} pass the image's {} cell columns",
                first_cell_x + cells_w,
                self.cells_x
            )));
        }
        let expected = self.window_len(cells_w);
        if out.len() != expected {
            return Err(HogError::Window(format!(
                "output holds {}, the descriptor {expected}",
                out.len()
            )));
        }
        let n = self.block_len();
        let per_row = cells_w + 1 - k;
        for by in 0..self.blocks_y {
            for j in 0..per_row {
                let bx = (first_cell_x + j) % self.cells_x;
                out[(by * per_row + j) * n..][..n].copy_from_slice(self.block(bx, by));
            }
        }
        Ok(())
    }
}

/// L2-Hys in place: L2-normalise, clip at `clip`, L2-normalise again.
fn l2_hys(v: &mut [f32], clip: f32) {
    let scale = |v: &mut [f32]| {
        let norm = (v.iter().map(|x| x * x).sum::<f32>() + NORM_EPS * NORM_EPS).sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    };
    scale(v);
    v.iter_mut().for_each(|x| *x = x.min(clip));
    // Renormalised with ε relative to the unit scale (the clipped vector has norm ≤ 1).
    let norm = (v.iter().map(|x| x * x).sum::<f32>()).sqrt();
    if norm > 1e-6 {
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: usize, h: usize, f: impl Fn(usize, usize) -> u8) -> Vec<u8> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| f(x, y))
            .collect()
    }

    /// A vertical step edge (0 left of column 12, 200 from it) has a purely horizontal
    /// gradient: every vote lands in bin 0, 200 from each of the two columns beside the step
    /// (11 and 12) in every row, so the cell holding them has 8·2·200 in bin 0, nothing else.
    #[test]
    fn a_vertical_step_edge_fills_only_the_horizontal_gradient_bin() {
        let img = image(32, 16, |x, _| if x < 12 { 0 } else { 200 });
        let mut hog = Hog::new(HogParams::default(), 32, 16).unwrap();
        hog.process(&img).unwrap();
        for cy in 0..2 {
            for cx in 0..4 {
                let c = hog.cell(cx, cy);
                let expect0 = if cx == 1 { 3200.0 } else { 0.0 };
                assert!((c[0] - expect0).abs() < 1e-3, "cell {cx},{cy}: {c:?}");
                assert!(c[1..].iter().all(|&v| v == 0.0), "cell {cx},{cy}: {c:?}");
            }
        }
        // Block (0, 0) holds the edge cell in its right column, rows 0 and 1: two equal
        // entries, 1/√2 each after L2 (clipped to 0.2, renormalised to 1/√2 again), zeros
        // elsewhere.
        let b = hog.block(0, 0);
        assert!((b[9] - 1.0 / 2f32.sqrt()).abs() < 1e-4, "{b:?}");
        assert!((b[27] - 1.0 / 2f32.sqrt()).abs() < 1e-4, "{b:?}");
        assert!((b.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-4);
        // Block (1, 0) holds it in its left column of cells: entries 0 and 18.
        let b = hog.block(1, 0);
        assert!((b[0] - 1.0 / 2f32.sqrt()).abs() < 1e-4, "{b:?}");
        assert!((b[18] - 1.0 / 2f32.sqrt()).abs() < 1e-4, "{b:?}");
    }

    /// A horizontal edge (gradient at 90°) splits its votes evenly between the bins centred
    /// at 80° and 100° (bins 4 and 5).
    #[test]
    fn a_horizontal_edge_splits_between_the_bins_beside_90_degrees() {
        let img = image(16, 16, |_, y| if y < 4 { 10 } else { 110 });
        let mut hog = Hog::new(HogParams::default(), 16, 16).unwrap();
        hog.process(&img).unwrap();
        let c = hog.cell(0, 0);
        // Rows 3 and 4 see the step of 100; 8 columns each: 1600 in total, 800 per bin.
        assert!(
            (c[4] - 800.0).abs() < 1e-2 && (c[5] - 800.0).abs() < 1e-2,
            "{c:?}"
        );
        let rest: f32 = c
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 4 && *i != 5)
            .map(|(_, v)| v)
            .sum();
        assert!(rest.abs() < 1e-3, "{c:?}");
    }

    /// A linear ramp I = 4x + 3y has, away from the image edge, the gradient (8, 6):
    /// magnitude 10 at atan2(6, 8) = 36.87°, between the centres 20° and 40°: bin 1 gets
    /// 10·(1 − 0.8435), bin 2 10·0.8435 from each of the 64 pixels of the interior cell.
    #[test]
    fn a_ramp_matches_the_hand_computed_cell_histogram() {
        let img = image(24, 24, |x, y| (4 * x + 3 * y) as u8);
        let mut hog = Hog::new(HogParams::default(), 24, 24).unwrap();
        hog.process(&img).unwrap();
        let frac = (6f64.atan2(8.0).to_degrees() / 20.0 - 1.0) as f32;
        let c = hog.cell(1, 1);
        assert!((c[1] - 640.0 * (1.0 - frac)).abs() < 1e-2, "{c:?}");
        assert!((c[2] - 640.0 * frac).abs() < 1e-2, "{c:?}");
        let rest: f32 = c
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 1 && *i != 2)
            .map(|(_, v)| v)
            .sum();
        assert!(rest == 0.0, "{c:?}");
    }

    /// Blocks against an independent L2-Hys of the cell histograms (f64, straight from the
    /// formula) on a random image; and a wrapped image sees the step across its seam.
    #[test]
    fn blocks_match_an_independent_l2_hys_and_wrapping_sees_the_seam() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let img: Vec<u8> = (0..40 * 24).map(|_| rng.random()).collect();
        let mut hog = Hog::new(HogParams::default(), 40, 24).unwrap();
        hog.process(&img).unwrap();
        for (bx, by) in [(0, 0), (3, 1), (2, 0)] {
            let mut v: Vec<f64> = Vec::new();
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                v.extend(hog.cell(bx + dx, by + dy).iter().map(|&x| x as f64));
            }
            let n = (v.iter().map(|x| x * x).sum::<f64>() + 1.0).sqrt();
            let clipped: Vec<f64> = v.iter().map(|x| (x / n).min(0.2)).collect();
            let n2 = clipped.iter().map(|x| x * x).sum::<f64>().sqrt();
            for (a, b) in hog.block(bx, by).iter().zip(&clipped) {
                assert!((*a as f64 - b / n2).abs() < 1e-5, "{a} {}", b / n2);
            }
        }
        // Dark columns 0..20, bright 20..40: without wrapping only the step at 20 votes;
        // wrapped, the seam between columns 39 and 0 is a step too.
        let img = image(40, 16, |x, _| if x < 20 { 0 } else { 100 });
        let params = HogParams {
            wrap_x: true,
            ..HogParams::default()
        };
        let mut wrapped = Hog::new(params, 40, 16).unwrap();
        wrapped.process(&img).unwrap();
        assert!((wrapped.cell(0, 0)[0] - 800.0).abs() < 1e-3);
        assert!((wrapped.cell(4, 0)[0] - 800.0).abs() < 1e-3);
        assert_eq!(wrapped.blocks(), (5, 1));
        let mut plain = Hog::new(HogParams::default(), 40, 16).unwrap();
        plain.process(&img).unwrap();
        assert_eq!(plain.cell(0, 0)[0], 0.0);
        // A window across the seam reads blocks 4 and 0.
        let mut out = vec![0.0; wrapped.window_len(3)];
        wrapped.window(4, 3, &mut out).unwrap();
        assert_eq!(&out[..36], wrapped.block(4, 0));
        assert_eq!(&out[36..], wrapped.block(0, 0));
        assert!(plain.window(4, 3, &mut out).is_err());
    }
}
