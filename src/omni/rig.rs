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
//!
//! Loading refuses a rig that cannot be a camera on the P3-DX, naming the file and the
//! value: a height outside [`CAMERA_HEIGHT_RANGE_M`], a mirror circle reaching more than
//! [`MIRROR_OUTSIDE_SHARE`] of its radius past the image (a wrong centre or radius, or the
//! image size written width first), and the calibration's own checks
//! (`OcamModel::check_plausible`). An OCamCalib file given as the rig is recognised and
//! answered with a `rig.toml` to start from.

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
    #[error("{key} = {value}: {reason}")]
    Implausible {
        key: &'static str,
        value: f64,
        reason: String,
    },
    #[error("{path}: {source}")]
    InFile {
        path: PathBuf,
        source: Box<RigError>,
    },
    #[error(
        "{path} is an OCamCalib calibration (calib_results.txt), not a rig file: --calib takes \
         a rig.toml that names the calibration and says how the camera sits on the robot. \
         Start from this one (measure the height and the radii on your robot) and save it as \
         {}:\n\n{template}",
        rig_path.display()
    )]
    CalibrationNotRig {
        path: PathBuf,
        rig_path: PathBuf,
        template: String,
    },
}

/// Lowest and highest mirror viewpoint accepted (m): a camera on the P3-DX's deck sits at
/// 0.25 m at least, the thesis' mast put it at 0.45 m; 3 m is above any indoor mast.
pub const CAMERA_HEIGHT_RANGE_M: std::ops::RangeInclusive<f64> = 0.2..=3.0;

/// How far the mirror circle may reach past the image edge, as a share of its radius: a
/// mirror slightly cropped by the sensor is common, a circle a third outside is a wrong
/// centre, radius or image size (height and width swapped).
pub const MIRROR_OUTSIDE_SHARE: f64 = 0.1;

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

/// The answer to an OCamCalib file passed as the rig: a `rig.toml` beside it that names it,
/// with the shipped rig's mounting values and a mirror radius just inside the image.
fn calibration_not_rig(path: &Path, model: &OcamModel) -> RigError {
    let file_name = path
        .file_name()
        .map_or_else(|| "calib_results.txt".into(), |n| n.to_string_lossy());
    let mirror_radius_px = (model.image_radius_px() - 5.0).max(2.0).floor();
    let template = format!(
        "calib_results = \"{file_name}\"\n\
         camera_height_m = 0.45\n\
         forward_azimuth_deg = 180.0\n\
         body_mask_radius_px = {:.1}\n\
         mirror_radius_px = {mirror_radius_px:.1}\n",
        (mirror_radius_px / 6.0).floor()
    );
    RigError::CalibrationNotRig {
        path: path.to_owned(),
        rig_path: path.with_file_name("rig.toml"),
        template,
    }
}

/// Refuses a mirror circle that reaches past the image by more than
/// [`MIRROR_OUTSIDE_SHARE`] of its radius (the circle is mapped through the affine).
fn check_mirror_in_image(model: &OcamModel, mirror_radius_px: f64) -> Result<(), RigError> {
    let (h, w) = (model.height_px() as f64, model.width_px() as f64);
    let (c, d, e) = model.affine_cde();
    let (row0, col0) = model.centre_row_col_px();
    let mut worst_px: f64 = 0.0;
    for k in 0..360 {
        let (s, co) = (k as f64).to_radians().sin_cos();
        let (x, y) = (mirror_radius_px * co, mirror_radius_px * s);
        let (row, col) = (c * x + d * y + row0, e * x + y + col0);
        // Pixel centres run from 0 to size − 1; half a pixel beyond is still in the image.
        let outside = (-0.5 - row)
            .max(row - (h - 0.5))
            .max(-0.5 - col)
            .max(col - (w - 0.5));
        worst_px = worst_px.max(outside);
    }
    if worst_px > MIRROR_OUTSIDE_SHARE * mirror_radius_px {
        let swapped = if (row0 < w && col0 < h)
            && mirror_radius_px <= (row0.min(w - row0)).min(col0.min(h - col0)) * 1.1
        {
            "; the circle would fit with height and width swapped: the toolbox writes \
             \"height width\" on the image size line"
        } else {
            ""
        };
        return Err(RigError::Implausible {
            key: "mirror_radius_px",
            value: mirror_radius_px,
            reason: format!(
                "the mirror circle around the centre (row {row0}, column {col0}) reaches \
                 {worst_px:.0} px past the edge of the {}×{} image (height × width); allowed \
                 is at most {:.0}% of the radius{swapped}",
                model.height_px(),
                model.width_px(),
                MIRROR_OUTSIDE_SHARE * 100.0
            ),
        });
    }
    Ok(())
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
        if !CAMERA_HEIGHT_RANGE_M.contains(&camera_height_m) {
            return Err(RigError::Implausible {
                key: "camera_height_m",
                value: camera_height_m,
                reason: format!(
                    "allowed is {}..={} m above the floor (a camera on a Pioneer 3-DX)",
                    CAMERA_HEIGHT_RANGE_M.start(),
                    CAMERA_HEIGHT_RANGE_M.end()
                ),
            });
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
        check_mirror_in_image(&model, mirror_radius_px)?;
        Ok(Self {
            model,
            camera_height_m,
            forward_azimuth_rad,
            body_mask_radius_px,
            mirror_radius_px,
        })
    }

    /// Parses a `rig.toml`; `calib_results` is resolved relative to `base_dir`. An
    /// OCamCalib file given in its place is recognised and answered with a rig file to
    /// start from.
    pub fn from_toml_str(text: &str, path: &Path, base_dir: &Path) -> Result<Self, RigError> {
        let raw: RigFile = match toml::from_str(text) {
            Ok(raw) => raw,
            Err(source) => {
                return Err(match OcamModel::parse(text) {
                    Ok(model) => calibration_not_rig(path, &model),
                    Err(_) => RigError::Toml {
                        path: path.to_owned(),
                        source,
                    },
                })
            }
        };
        let in_file = |e: RigError| RigError::InFile {
            path: path.to_owned(),
            source: Box::new(e),
        };
        let calib_path = base_dir.join(&raw.calib_results);
        let model = OcamModel::load(&calib_path).map_err(|e| in_file(e.into()))?;
        Self::new(
            model,
            raw.camera_height_m,
            raw.forward_azimuth_deg.to_radians(),
            raw.body_mask_radius_px,
            raw.mirror_radius_px,
        )
        .map_err(|e| match e {
            // The circle's centre and the image size come from the calibration: either
            // file may be the wrong one, so the message names both.
            RigError::Implausible {
                key: "mirror_radius_px",
                value,
                reason,
            } => in_file(RigError::Implausible {
                key: "mirror_radius_px",
                value,
                reason: format!(
                    "{reason} (the centre and the image size are those of {})",
                    calib_path.display()
                ),
            }),
            e => in_file(e),
        })
    }

    /// Loads `rig.toml` (at most [`crate::files::RIG`]'s size) and the calibration file it
    /// names.
    pub fn load(path: &Path) -> Result<Self, RigError> {
        let text = crate::files::read_to_string(path, crate::files::RIG).map_err(|source| {
            RigError::Io {
                path: path.to_owned(),
                source,
            }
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
