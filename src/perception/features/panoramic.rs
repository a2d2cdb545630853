//! Panoramic-column and global floor features (thesis §3.2.1, Fig. 3.6).
//!
//! The panorama is cut into 8 columns of 45°, column 1 = [135°, 180°] (rear left) through
//! the heading (between columns 4 and 5) to column 8 = [−180°, −135°) (rear right), so the
//! pairs 1-8, 2-7, 3-6, 4-5 are left/right mirror images and their floor ratios read the
//! lateral alignment. A column's height is its free range, the mean over its 45 one-degree
//! beams of the first non-floor grid cell (the shaded column height of Fig. 3.6 is the
//! floor's extent in elevation, which is monotone in range); its amount of floor is the
//! area-weighted floor within max range. Ratios add 0.01 m² (about 4 pixels' area at 1 m) to
//! numerator and denominator so a fully blocked column gives a large finite number.
//! Wmax is measured on the bird's-eye grid in metres, across the heading, in front.

use super::catalog::{Feature, FeatureVector, COL_FLOOR, COL_HEIGHT};
use super::pass::{FloorPass, PassGeometry, BEAMS, COLUMNS};

const RATIO_EPS_M2: f64 = 0.01;

fn ratio(a: f64, b: f64) -> f64 {
    (a + RATIO_EPS_M2) / (b + RATIO_EPS_M2)
}

#[derive(Debug, Clone, Default)]
pub struct PanoramicStage {
    heights_m: [f64; COLUMNS],
}

impl PanoramicStage {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn process(&mut self, geom: &PassGeometry, pass: &FloorPass, out: &mut FeatureVector) {
        let per = BEAMS / COLUMNS;
        for c in 0..COLUMNS {
            // Column c covers azimuth [180° − 45°(c+1), 180° − 45°c) = beams
            // [360 − 45(c+1), 360 − 45c).
            let hi = BEAMS - per * c;
            let sum: f64 = pass.beam_range_m[hi - per..hi].iter().sum();
            self.heights_m[c] = sum / per as f64;
            out.set(COL_HEIGHT[c], self.heights_m[c]);
            out.set(COL_FLOOR[c], pass.column_floor_m2[c]);
        }
        let f = &pass.column_floor_m2;
        out.set(Feature::ColRatio18, ratio(f[0], f[7]));
        out.set(Feature::ColRatio27, ratio(f[1], f[6]));
        out.set(Feature::ColRatio36, ratio(f[2], f[5]));
        out.set(Feature::ColRatio45, ratio(f[3], f[4]));
        let left: f64 = f[..4].iter().sum();
        let right: f64 = f[4..].iter().sum();
        out.set(Feature::RightLeftFloorRatio, ratio(right, left));
        // Line through (1, h1) and (8, h8).
        let slope = (self.heights_m[7] - self.heights_m[0]) / 7.0;
        out.set(Feature::ColLineSlope, slope);
        out.set(Feature::ColLineIntercept, self.heights_m[0] - slope);

        out.set(Feature::FloorArea, pass.floor_area_m2);
        out.set(Feature::ObstacleArea, pass.obstacle_area_m2);
        out.set(
            Feature::Rfnf,
            pass.floor_area_m2 / pass.obstacle_area_m2.max(RATIO_EPS_M2),
        );
        let g = &geom.grid;
        let (mut best_len, mut best_mid_y, mut best_x) = (0usize, 0.0, 0.0);
        // Rows with centre x ≥ 0 are rows 0..n/2; nearest first so ties keep the nearer row.
        for row in (0..g.n / 2).rev() {
            let cells = &pass.grid[row * g.n..(row + 1) * g.n];
            let mut run = 0usize;
            for (col, &v) in cells.iter().enumerate() {
                run = if v != 0 { run + 1 } else { 0 };
                if run > best_len {
                    best_len = run;
                    let c0 = g.cell_centre(row, col + 1 - run);
                    let c1 = g.cell_centre(row, col);
                    best_mid_y = 0.5 * (c0.y + c1.y);
                    best_x = c0.x;
                }
            }
        }
        out.set(Feature::Wmax, best_len as f64 * g.resolution_m);
        out.set(Feature::WmaxMidY, best_mid_y);
        out.set(Feature::WmaxRowX, best_x);
    }
}
