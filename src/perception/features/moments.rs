//! Image moments of the free floor and the corridor-following angles α, β (thesis §3.2.2,
//! Fig. 3.7, §6.1).
//!
//! The moments are metric: sums over the floor pixels nearer than max range, each weighted
//! by the floor area it covers (m²), at its floor point in the robot frame, plus the robot's
//! body disc (floor the camera cannot see). The region is the whole disc around the robot,
//! not only the front: clipped by a disc centred on the robot, a straight corridor is
//! mirror-symmetric about the line through the robot across the corridor, so the principal
//! axes are exactly along and across the corridor for any heading and offset, whereas a
//! front half-disc cut turns with the robot and tilts the axis by several degrees at 45°.
//!
//! The ellipse with the same second moments has semi-axes 2√(λ/m00), λ the eigenvalues of
//! the central moment matrix [μ20 μ11; μ11 μ02]. The look-ahead point A lies `lookahead_m`
//! (2 m) from the centroid along the major axis, on the forward side. β = −θ (the heading
//! relative to the axis); α = θ − bearing(A), i.e. atan of the robot's lateral offset from
//! the axis over the along-axis distance to A, which is independent of the heading; both
//! are 0 on the centre line of a corridor, α > 0 left of it.

use std::f64::consts::PI;

use super::catalog::{Feature, FeatureVector};
use super::pass::FloorPass;
use super::FeatureParams;
use crate::geom::wrap_angle;

#[derive(Debug, Clone)]
pub struct MomentStage {
    lookahead_m: f64,
}

impl MomentStage {
    pub fn new(params: &FeatureParams) -> Self {
        Self {
            lookahead_m: params.lookahead_m,
        }
    }

    /// `perimeter_m`: the region boundary length from the shape stage.
    pub fn process(&mut self, pass: &FloorPass, perimeter_m: f64, out: &mut FeatureVector) {
        let m00 = pass.m00;
        let (cx, cy) = (pass.m10 / m00, pass.m01 / m00);
        let mu20 = pass.m20 - cx * pass.m10;
        let mu02 = pass.m02 - cy * pass.m01;
        let mu11 = pass.m11 - cx * pass.m01;
        let theta = 0.5 * (2.0 * mu11).atan2(mu20 - mu02);
        // atan2 ∈ (−π, π] gives θ ∈ (−π/2, π/2]: the axis direction (cos θ, sin θ) already
        // points forward (x ≥ 0).
        let half_sum = 0.5 * (mu20 + mu02);
        let root = (0.25 * (mu20 - mu02).powi(2) + mu11 * mu11).sqrt();
        let l1 = half_sum + root;
        let l2 = (half_sum - root).max(0.0);
        let a = 2.0 * (l1 / m00).sqrt();
        let b = 2.0 * (l2 / m00).sqrt();
        let ax = cx + self.lookahead_m * theta.cos();
        let ay = cy + self.lookahead_m * theta.sin();
        let bearing = ay.atan2(ax);
        out.set(Feature::M00, m00);
        out.set(Feature::CentroidX, cx);
        out.set(Feature::CentroidY, cy);
        out.set(Feature::Perimeter, perimeter_m);
        out.set(
            Feature::Circularity,
            if perimeter_m > 0.0 {
                4.0 * PI * m00 / (perimeter_m * perimeter_m)
            } else {
                0.0
            },
        );
        out.set(Feature::AxisAngle, theta);
        out.set(Feature::SemiMajor, a);
        out.set(Feature::SemiMinor, b);
        out.set(Feature::AxisRatio, if a > 0.0 { b / a } else { 0.0 });
        out.set(Feature::LookaheadX, ax);
        out.set(Feature::LookaheadY, ay);
        out.set(Feature::LookaheadBearing, bearing);
        out.set(Feature::Alpha, wrap_angle(theta - bearing));
        out.set(Feature::Beta, -theta);
    }
}
