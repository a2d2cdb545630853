//! The camera as mounted on the robot: the OCamCalib model plus `rig.toml` (camera height,
//! forward azimuth, body and mirror radii), and the camera ↔ robot frame change.
//!
//! Frames: the OCam camera frame has x along image rows, y along image columns, z up; the
//! robot frame (REP 103) has +x forward, +y left, z up. Both are right-handed with z up, so
//! they differ by a rotation about z: the robot's +x lies at camera-frame azimuth
//! `forward_azimuth_rad` = atan2(y_cam, x_cam) (e.g. π when forward is "up" in the image,
//! towards row 0), and a robot azimuth θ (counter-clockwise from +x) is camera azimuth
//! θ + forward_azimuth_rad. The mirror's viewpoint is taken to lie on the robot's vertical
//! axis through the robot origin.
//!
//! `rig.toml` (unknown keys are refused):
//! ```toml
//! calib_results = "calib_results.txt"  # path relative to rig.toml
//! camera_height_m = 0.45               # mirror viewpoint above the floor
//! forward_azimuth_deg = 180.0          # camera-frame azimuth of the robot's +x
//! body_mask_radius_px = 40.0           # ρ below this sees the robot/camera itself
//! mirror_radius_px = 235.0             # ρ above this is outside the mirror
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

use super::ocam::{OcamLoadError, OcamModel};
use crate::geom::Vec2;

#[derive(Debug, Error)]
pub enum RigError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Toml {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error(transparent)]
    Calib(#[from] OcamLoadError),
    #[error("{key} = {value}: {reason}")]
    Invalid {
        key: &'static str,
        value: f64,
        reason: &'static str,
    },
}

/// The raw `rig.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub calib_results: String,
    pub camera_height_m: f64,
    pub forward_azimuth_deg: f64,
    pub body_mask_radius_px: f64,
    pub mirror_radius_px: f64,
}

/// The validated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct OmniRig {
    pub model: OcamModel,
    /// Height of the mirror's single viewpoint above the floor.
    pub camera_height_m: f64,
    /// Camera-frame azimuth atan2(y_cam, x_cam) of the robot's +x axis.
    pub forward_azimuth_rad: f64,
    /// Sensor radius ρ (affine-corrected, px) below which pixels see the robot itself.
    pub body_mask_radius_px: f64,
    /// Sensor radius ρ above which pixels are outside the mirror.
    pub mirror_radius_px: f64,
}

impl OmniRig {
    pub fn new(
        model: OcamModel,
        camera_height_m: f64,
        forward_azimuth_rad: f64,
        body_mask_radius_px: f64,
        mirror_radius_px: f64,
    ) -> Result<Self, RigError> {
        let bad = |key, value, reason| Err(RigError::Invalid { key, value, reason });
        if !(camera_height_m.is_finite() && camera_height_m > 0.0) {
            return bad(
                "camera_height_m",
                camera_height_m,
                "must be a positive number of metres",
            );
        }
        if !forward_azimuth_rad.is_finite() {
            return bad("forward_azimuth", forward_azimuth_rad, "must be finite");
        }
        if !(body_mask_radius_px.is_finite() && body_mask_radius_px >= 0.0) {
            return bad("body_mask_radius_px", body_mask_radius_px, "must be ≥ 0 px");
        }
        if !(mirror_radius_px.is_finite() && mirror_radius_px > body_mask_radius_px) {
            return bad(
                "mirror_radius_px",
                mirror_radius_px,
                "must exceed body_mask_radius_px",
            );
        }
        Ok(Self {
            model,
            camera_height_m,
            forward_azimuth_rad,
            body_mask_radius_px,
            mirror_radius_px,
        })
    }

    /// Parses a `rig.toml`; `calib_results` is resolved relative to `base_dir`.
    pub fn from_toml_str(text: &str, path: &Path, base_dir: &Path) -> Result<Self, RigError> {
        let raw: RigFile = toml::from_str(text).map_err(|source| RigError::Toml {
            path: path.to_owned(),
            source,
        })?;
        let model = OcamModel::load(&base_dir.join(&raw.calib_results))?;
        Self::new(
            model,
            raw.camera_height_m,
            raw.forward_azimuth_deg.to_radians(),
            raw.body_mask_radius_px,
            raw.mirror_radius_px,
        )
    }

    /// Loads `rig.toml` and the calibration file it names.
    pub fn load(path: &Path) -> Result<Self, RigError> {
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml_str(&text, path, base)
    }

    /// Rotates a horizontal camera-frame vector into the robot frame.
    pub fn robot_from_camera(&self, x_cam: f64, y_cam: f64) -> Vec2 {
        Vec2::new(x_cam, y_cam).rotated(-self.forward_azimuth_rad)
    }

    /// Rotates a horizontal robot-frame vector into the camera frame.
    pub fn camera_from_robot(&self, p: Vec2) -> (f64, f64) {
        let q = p.rotated(self.forward_azimuth_rad);
        (q.x, q.y)
    }

    /// Floor point of pixel (row, col) in the robot frame, metres; `None` at or above the
    /// horizon. Masks are not applied here (see `OmniLut`).
    pub fn floor_point_robot(&self, row: f64, col: f64) -> Option<Vec2> {
        let (x, y) = self.model.floor_point(row, col, self.camera_height_m)?;
        Some(self.robot_from_camera(x, y))
    }

    /// Pixel (row, col) seeing the floor point `p` (robot frame, metres).
    pub fn pixel_of_floor_point(&self, p: Vec2) -> (f64, f64) {
        let (x, y) = self.camera_from_robot(p);
        self.model.world2cam([x, y, -self.camera_height_m])
    }

    /// Pixel (row, col) of the ray at robot azimuth `azimuth_rad` (CCW from +x) and
    /// `elevation_rad` above the horizontal.
    pub fn pixel_of_direction(&self, azimuth_rad: f64, elevation_rad: f64) -> (f64, f64) {
        let (s, c) = (azimuth_rad + self.forward_azimuth_rad).sin_cos();
        let (se, ce) = elevation_rad.sin_cos();
        self.model.world2cam([ce * c, ce * s, se])
    }

    /// Robot azimuth (CCW from +x, in (−π, π]) of the ray of pixel (row, col).
    pub fn azimuth_of_pixel_rad(&self, row: f64, col: f64) -> f64 {
        let [x, y] = self.model.sensor_point(row, col);
        crate::geom::wrap_angle(y.atan2(x) - self.forward_azimuth_rad)
    }
}
