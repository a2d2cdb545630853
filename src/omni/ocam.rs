//! The OCamCalib (Scaramuzza) omnidirectional camera model, read from and written to the
//! toolbox's standard `calib_results.txt`.
//!
//! Conventions (those of the toolbox, kept unchanged so users bring their own file):
//! OCam's "x" is the image **row** and "y" the image **column**, both 0-based with the centre
//! of pixel (r, c) at coordinates (r, c). A pixel is first un-skewed by the affine matrix
//! `[c d; e 1]` around the centre (`xc` = centre row, `yc` = centre column) to sensor-plane
//! coordinates (x', y'), ρ = |(x', y')|, and the ray is (x', y', f(ρ)) with
//! f(ρ) = a0 + a1·ρ + … (`pol`, a0 < 0, a1 = 0 in the toolbox's fit). The frame (row, col, z)
//! is right-handed with z pointing up, away from the floor: floor rays have z < 0 and rays
//! with f(ρ) ≥ 0 look at or above the horizon. `world2cam` uses the inverse polynomial
//! ρ = b0 + b1·θ + … (`invpol`) of the elevation θ = atan(z / |(x, y)|) in radians.
//!
//! File layout: lines starting with `#` and blank lines are skipped; the first five data
//! lines are `pol` ("length a0 a1 …"), `invpol` ("length b0 b1 …"), centre "xc yc", affine
//! "c d e" and image size "height width"; anything after them (some toolbox versions append
//! an intrinsic matrix) is ignored.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// Why a `calib_results.txt` was refused. `line` is 1-based, as an editor shows it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OcamError {
    #[error("line {line}: {reason}")]
    Line { line: usize, reason: String },
    #[error("missing section {section}: the file has no data line for it (read {lines} lines)")]
    MissingSection { section: &'static str, lines: usize },
    #[error("invalid model: {0}")]
    Invalid(String),
    #[error("{section}: {reason}")]
    Implausible {
        section: &'static str,
        reason: String,
    },
}

/// Reading a calibration file from disk failed.
#[derive(Debug, Error)]
pub enum OcamLoadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Parse { path: PathBuf, source: OcamError },
}

/// Largest polynomial length accepted. The toolbox uses 5 for `pol` and up to ~25 for
/// `invpol` (seen in shipped files); 64 leaves room without accepting garbage lines.
const MAX_POLY_LEN: usize = 64;

/// Largest error of the round trip ρ → elevation (by `pol`) → ρ (by `invpol`) accepted over
/// the image radius (px). The toolbox fits `invpol` until it is below 0.01 px; our
/// generator's is 0.002 px; an `invpol` of another calibration is off by tens of pixels.
pub const MAX_ROUND_TRIP_PX: f64 = 1.0;

/// The calibrated camera: `pol`, `invpol`, centre, affine and image size.
#[derive(Debug, Clone, PartialEq)]
pub struct OcamModel {
    pol: Vec<f64>,
    invpol: Vec<f64>,
    xc_row_px: f64,
    yc_col_px: f64,
    c: f64,
    d: f64,
    e: f64,
    height_px: usize,
    width_px: usize,
}

/// Evaluates Σ coeffs[k]·x^k by Horner's rule.
fn horner(coeffs: &[f64], x: f64) -> f64 {
    coeffs.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

impl OcamModel {
    /// Builds a model from its parts, with the same checks the parser applies.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        pol: Vec<f64>,
        invpol: Vec<f64>,
        centre_row_col_px: (f64, f64),
        affine_cde: (f64, f64, f64),
        height_px: usize,
        width_px: usize,
    ) -> Result<Self, OcamError> {
        let (c, d, e) = affine_cde;
        let m = Self {
            pol,
            invpol,
            xc_row_px: centre_row_col_px.0,
            yc_col_px: centre_row_col_px.1,
            c,
            d,
            e,
            height_px,
            width_px,
        };
        m.check().map_err(OcamError::Invalid)?;
        Ok(m)
    }

    fn check(&self) -> Result<(), String> {
        if self.pol.is_empty() || self.pol.len() > MAX_POLY_LEN {
            return Err(format!(
                "pol has {} coefficients (1..={MAX_POLY_LEN} allowed)",
                self.pol.len()
            ));
        }
        if self.invpol.is_empty() || self.invpol.len() > MAX_POLY_LEN {
            return Err(format!(
                "invpol has {} coefficients (1..={MAX_POLY_LEN} allowed)",
                self.invpol.len()
            ));
        }
        let all = self.pol.iter().chain(&self.invpol);
        if let Some(v) = all
            .chain([&self.xc_row_px, &self.yc_col_px, &self.c, &self.d, &self.e])
            .find(|v| !v.is_finite())
        {
            return Err(format!("non-finite value {v}"));
        }
        if self.pol[0] >= 0.0 {
            return Err(format!(
                "pol a0 = {} must be negative (OCamCalib convention: the image centre looks down, z < 0)",
                self.pol[0]
            ));
        }
        Self::check_affine(self.c, self.d, self.e)?;
        Self::check_size(self.height_px, self.width_px)
    }

    fn check_affine(c: f64, d: f64, e: f64) -> Result<(), String> {
        // The toolbox's affine is near identity (|c−1|, |d|, |e| ≲ 0.01 in shipped files);
        // a determinant below 1e-6 cannot be inverted meaningfully.
        let det = c - d * e;
        if det.abs() < 1e-6 {
            return Err(format!(
                "affine c d e = {c} {d} {e} is singular (c − d·e = {det})"
            ));
        }
        Ok(())
    }

    fn check_size(height_px: usize, width_px: usize) -> Result<(), String> {
        // 65 535 px per side keeps row·width + col within u32 pixel indices used by the LUTs.
        if height_px == 0 || width_px == 0 || height_px > 65_535 || width_px > 65_535 {
            return Err(format!(
                "image size {height_px}×{width_px} must be 1..=65535 per side"
            ));
        }
        Ok(())
    }

    /// Parses the text of a `calib_results.txt`.
    pub fn parse(text: &str) -> Result<Self, OcamError> {
        const SECTIONS: [&str; 5] = [
            "pol (\"length a0 a1 …\")",
            "invpol (\"length b0 b1 …\")",
            "centre (\"xc yc\")",
            "affine (\"c d e\")",
            "image size (\"height width\")",
        ];
        let mut data: Vec<(usize, &str)> = Vec::with_capacity(5);
        let mut lines_read = 0;
        for (i, raw) in text.lines().enumerate() {
            lines_read = i + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            data.push((i + 1, line));
            if data.len() == SECTIONS.len() {
                break; // trailing sections are ignored
            }
        }
        if data.len() < SECTIONS.len() {
            return Err(OcamError::MissingSection {
                section: SECTIONS[data.len()],
                lines: lines_read,
            });
        }
        let err = |line: usize, reason: String| OcamError::Line { line, reason };

        let (pol_line, pol_text) = data[0];
        let pol = parse_poly(pol_text, "pol").map_err(|r| err(pol_line, r))?;
        if pol[0] >= 0.0 {
            return Err(err(
                pol_line,
                format!("pol a0 = {} must be negative (OCamCalib convention: the image centre looks down, z < 0)", pol[0]),
            ));
        }
        let (inv_line, inv_text) = data[1];
        let invpol = parse_poly(inv_text, "invpol").map_err(|r| err(inv_line, r))?;

        let (centre_line, centre_text) = data[2];
        let centre =
            parse_floats::<2>(centre_text, "centre \"xc yc\"").map_err(|r| err(centre_line, r))?;

        let (aff_line, aff_text) = data[3];
        let [c, d, e] =
            parse_floats::<3>(aff_text, "affine \"c d e\"").map_err(|r| err(aff_line, r))?;
        Self::check_affine(c, d, e).map_err(|r| err(aff_line, r))?;

        let (size_line, size_text) = data[4];
        let tokens: Vec<&str> = size_text.split_whitespace().collect();
        if tokens.len() != 2 {
            return Err(err(
                size_line,
                format!(
                    "image size \"height width\" needs 2 values, found {}",
                    tokens.len()
                ),
            ));
        }
        let mut size = [0usize; 2];
        for (k, t) in tokens.iter().enumerate() {
            size[k] = t.parse::<usize>().map_err(|_| {
                err(
                    size_line,
                    format!("image size value {} `{t}` is not a positive integer", k + 1),
                )
            })?;
        }
        Self::check_size(size[0], size[1]).map_err(|r| err(size_line, r))?;

        Ok(Self {
            pol,
            invpol,
            xc_row_px: centre[0],
            yc_col_px: centre[1],
            c,
            d,
            e,
            height_px: size[0],
            width_px: size[1],
        })
    }

    /// Reads and parses a `calib_results.txt` file (at most
    /// [`crate::files::CALIBRATION`]'s size) and checks that it describes a camera
    /// ([`Self::check_plausible`]).
    pub fn load(path: &Path) -> Result<Self, OcamLoadError> {
        let text =
            crate::files::read_to_string(path, crate::files::CALIBRATION).map_err(|source| {
                OcamLoadError::Io {
                    path: path.to_owned(),
                    source,
                }
            })?;
        let parse = |text: &str| {
            let m = Self::parse(text)?;
            m.check_plausible()?;
            Ok(m)
        };
        parse(&text).map_err(|source| OcamLoadError::Parse {
            path: path.to_owned(),
            source,
        })
    }

    /// The image radius over which the polynomials must hold: half the shorter side (px),
    /// where an omnidirectional mirror's image lies (the toolbox fits `invpol` at least that
    /// far).
    pub fn image_radius_px(&self) -> f64 {
        self.height_px.min(self.width_px) as f64 / 2.0
    }

    /// Checks what parsing cannot: the centre lies inside the image, `pol` maps each radius
    /// to one elevation (strictly increasing over the image radius, so the mapping can be
    /// inverted), and `invpol` inverts it there within [`MAX_ROUND_TRIP_PX`].
    pub fn check_plausible(&self) -> Result<(), OcamError> {
        let (h, w) = (self.height_px as f64, self.width_px as f64);
        let (row, col) = (self.xc_row_px, self.yc_col_px);
        if !(row >= 0.0 && row < h && col >= 0.0 && col < w) {
            return Err(OcamError::Implausible {
                section: "centre",
                reason: format!(
                    "(row {row}, column {col}) lies outside the {}×{} image (height × width); \
                     allowed is 0 ≤ row < {} and 0 ≤ column < {}",
                    self.height_px, self.width_px, self.height_px, self.width_px
                ),
            });
        }
        let radius_px = self.image_radius_px();
        let steps = radius_px.ceil() as usize;
        let mut last_rad = f64::NEG_INFINITY;
        for k in 0..=steps {
            let rho_px = (k as f64).min(radius_px);
            let theta_rad = self.elevation_rad(rho_px);
            if !(theta_rad > last_rad) {
                return Err(OcamError::Implausible {
                    section: "pol",
                    reason: format!(
                        "the elevation atan(f(ρ)/ρ) is {theta_rad} rad at ρ = {rho_px} px, not \
                         above {last_rad} rad one pixel nearer the centre; allowed is a pol whose \
                         elevation rises over ρ = 0..{radius_px} px (the image radius)"
                    ),
                });
            }
            last_rad = theta_rad;
            let back_px = self.rho_of_elevation_px(theta_rad);
            if !((back_px - rho_px).abs() <= MAX_ROUND_TRIP_PX) {
                return Err(OcamError::Implausible {
                    section: "invpol",
                    reason: format!(
                        "does not invert pol: ρ = {rho_px} px has elevation {theta_rad:.4} rad, \
                         which invpol maps to ρ = {back_px} px; allowed is within \
                         {MAX_ROUND_TRIP_PX} px over ρ = 0..{radius_px} px (the image radius)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Writes the model in the toolbox's layout (same headers and order). Numbers use Rust's
    /// shortest round-trip form instead of the toolbox's `%e`/`%f` (6 decimals), so that
    /// `parse(to_calib_results_string())` gives back the identical model.
    pub fn to_calib_results_string(&self) -> String {
        self.to_calib_results_string_with_preamble(&[])
    }

    /// As [`Self::to_calib_results_string`], with extra `#` comment lines first (e.g. the
    /// parameters of the generator that produced the model).
    pub fn to_calib_results_string_with_preamble(&self, preamble: &[String]) -> String {
        let mut s = String::new();
        for line in preamble {
            let _ = writeln!(s, "#{line}");
        }
        if !preamble.is_empty() {
            s.push('\n');
        }
        let poly = |s: &mut String, coeffs: &[f64]| {
            let _ = write!(s, "{}", coeffs.len());
            for a in coeffs {
                let _ = write!(s, " {a:e}");
            }
            s.push_str(" \n\n");
        };
        s.push_str("#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world\n\n");
        poly(&mut s, &self.pol);
        s.push_str("#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam\n\n");
        poly(&mut s, &self.invpol);
        s.push_str("#center: \"row\" and \"column\", starting from 0 (C convention)\n\n");
        let _ = writeln!(s, "{:?} {:?}\n", self.xc_row_px, self.yc_col_px);
        s.push_str("#affine parameters \"c\", \"d\", \"e\"\n\n");
        let _ = writeln!(s, "{:?} {:?} {:?}\n", self.c, self.d, self.e);
        s.push_str("#image size: \"height\" and \"width\"\n\n");
        let _ = writeln!(s, "{} {}\n", self.height_px, self.width_px);
        s
    }

    /// `pol` coefficients a0, a1, … (ascending powers of ρ in px).
    pub fn pol(&self) -> &[f64] {
        &self.pol
    }
    /// `invpol` coefficients b0, b1, … (ascending powers of the elevation θ in rad; ρ in px).
    pub fn invpol(&self) -> &[f64] {
        &self.invpol
    }
    /// Image centre (row, column) in px, 0-based.
    pub fn centre_row_col_px(&self) -> (f64, f64) {
        (self.xc_row_px, self.yc_col_px)
    }
    /// Affine parameters (c, d, e).
    pub fn affine_cde(&self) -> (f64, f64, f64) {
        (self.c, self.d, self.e)
    }
    pub fn height_px(&self) -> usize {
        self.height_px
    }
    pub fn width_px(&self) -> usize {
        self.width_px
    }

    /// f(ρ) = Σ a_k ρ^k: the ray's z for sensor radius `rho_px`.
    pub fn f(&self, rho_px: f64) -> f64 {
        horner(&self.pol, rho_px)
    }

    /// f'(ρ), used by the LUT's area Jacobian.
    pub fn f_prime(&self, rho_px: f64) -> f64 {
        self.pol
            .iter()
            .enumerate()
            .skip(1)
            .rev()
            .fold(0.0, |acc, (k, &a)| acc * rho_px + k as f64 * a)
    }

    /// Elevation of the ray at sensor radius ρ: atan(f(ρ)/ρ), −π/2 at the centre.
    pub fn elevation_rad(&self, rho_px: f64) -> f64 {
        self.f(rho_px).atan2(rho_px)
    }

    /// ρ = invpol(θ): sensor radius in px of a ray at elevation `theta_rad`.
    pub fn rho_of_elevation_px(&self, theta_rad: f64) -> f64 {
        horner(&self.invpol, theta_rad)
    }

    /// Removes the affine distortion: pixel (row, col) → sensor-plane (x', y') in px, with
    /// x' along rows and y' along columns, relative to the centre.
    pub fn sensor_point(&self, row: f64, col: f64) -> [f64; 2] {
        let du = row - self.xc_row_px;
        let dv = col - self.yc_col_px;
        let inv_det = 1.0 / (self.c - self.d * self.e);
        [
            inv_det * (du - self.d * dv),
            inv_det * (-self.e * du + self.c * dv),
        ]
    }

    /// Sensor radius ρ in px of pixel (row, col).
    pub fn rho_px(&self, row: f64, col: f64) -> f64 {
        let [x, y] = self.sensor_point(row, col);
        x.hypot(y)
    }

    /// Unit ray of pixel (row, col) in the camera frame (x along rows, y along columns, z up).
    pub fn cam2world(&self, row: f64, col: f64) -> [f64; 3] {
        let [x, y] = self.sensor_point(row, col);
        let z = self.f(x.hypot(y));
        let inv_norm = 1.0 / (x * x + y * y + z * z).sqrt();
        [x * inv_norm, y * inv_norm, z * inv_norm]
    }

    /// Pixel (row, col) of a ray (any length) in the camera frame. A ray along the z axis
    /// maps to the centre.
    pub fn world2cam(&self, ray: [f64; 3]) -> (f64, f64) {
        let [x, y, z] = ray;
        let norm = x.hypot(y);
        if norm == 0.0 {
            return (self.xc_row_px, self.yc_col_px);
        }
        let theta_rad = (z / norm).atan();
        let rho_px = self.rho_of_elevation_px(theta_rad);
        let xs = x / norm * rho_px;
        let ys = y / norm * rho_px;
        (
            xs * self.c + ys * self.d + self.xc_row_px,
            xs * self.e + ys + self.yc_col_px,
        )
    }

    /// Floor point (x_m, y_m) in the camera frame (x along rows, y along columns) seen by
    /// pixel (row, col) from `camera_height_m` above the floor: range H·ρ/(−f(ρ)). `None`
    /// when f(ρ) ≥ 0 (the ray looks at or above the horizon).
    pub fn floor_point(&self, row: f64, col: f64, camera_height_m: f64) -> Option<(f64, f64)> {
        let [x, y] = self.sensor_point(row, col);
        let z = self.f(x.hypot(y));
        if z >= 0.0 {
            return None;
        }
        let scale = camera_height_m / -z;
        Some((x * scale, y * scale))
    }
}

/// Parses "length a0 a1 …" and checks the declared length.
fn parse_poly(text: &str, name: &str) -> Result<Vec<f64>, String> {
    let mut tokens = text.split_whitespace();
    let first = tokens.next().unwrap_or("");
    let len: usize = first.parse().map_err(|_| {
        format!("{name}: the first value `{first}` must be the coefficient count (an integer)")
    })?;
    if len == 0 || len > MAX_POLY_LEN {
        return Err(format!(
            "{name}: coefficient count {len} outside 1..={MAX_POLY_LEN}"
        ));
    }
    let mut coeffs = Vec::with_capacity(len);
    for (k, t) in tokens.enumerate() {
        coeffs.push(parse_finite(t).map_err(|r| format!("{name} coefficient {k}: {r}"))?);
    }
    if coeffs.len() != len {
        return Err(format!(
            "{name} declares {len} coefficients but the line holds {}",
            coeffs.len()
        ));
    }
    Ok(coeffs)
}

fn parse_floats<const N: usize>(text: &str, what: &str) -> Result<[f64; N], String> {
    let tokens: Vec<&str> = text.split_whitespace().collect();
    if tokens.len() != N {
        return Err(format!("{what} needs {N} values, found {}", tokens.len()));
    }
    let mut out = [0.0; N];
    for (k, t) in tokens.iter().enumerate() {
        out[k] = parse_finite(t).map_err(|r| format!("{what} value {}: {r}", k + 1))?;
    }
    Ok(out)
}

fn parse_finite(token: &str) -> Result<f64, String> {
    let v: f64 = token
        .parse()
        .map_err(|_| format!("`{token}` is not a number"))?;
    if !v.is_finite() {
        return Err(format!("`{token}` is not finite"));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A model with a non-trivial affine and centre (numbers of the size the toolbox
    /// produces for a 640×480 sensor).
    pub(crate) fn skewed_model() -> OcamModel {
        OcamModel::new(
            vec![-150.0, 0.0, 2.0e-3, -1.5e-6, 4.0e-9],
            vec![200.0, 120.0, 10.0],
            (241.5, 317.25),
            (1.02, 0.015, -0.01),
            480,
            640,
        )
        .unwrap()
    }

    #[test]
    fn cam2world_matches_hand_evaluation() {
        let m = skewed_model();
        let (row, col) = (100.0, 400.0);
        // Independent evaluation of the affine inverse: solve [c d; e 1]·[x y]ᵀ = [du dv]ᵀ
        // by Cramer's rule. du = 100 − 241.5 = −141.5, dv = 400 − 317.25 = 82.75,
        // det = 1.02 − 0.015·(−0.01) = 1.02015.
        let det: f64 = 1.02015;
        let x: f64 = (-141.5 - 0.015 * 82.75) / det;
        let y: f64 = (1.02 * 82.75 - (-0.01) * (-141.5)) / det;
        let rho = (x * x + y * y).sqrt();
        let z = -150.0 + 2.0e-3 * rho.powi(2) - 1.5e-6 * rho.powi(3) + 4.0e-9 * rho.powi(4);
        let n = (x * x + y * y + z * z).sqrt();
        let ray = m.cam2world(row, col);
        for (got, want) in ray.iter().zip([x / n, y / n, z / n]) {
            assert!((got - want).abs() < 1e-12, "{ray:?} vs {want}");
        }
        // And forwards: world2cam applies the affine [c d; e 1] to the invpol radius.
        let theta = (z / rho).atan();
        let r = 200.0 + 120.0 * theta + 10.0 * theta * theta;
        let (xs, ys) = (x / rho * r, y / rho * r);
        let (pr, pc) = m.world2cam([x, y, z]);
        assert!((pr - (1.02 * xs + 0.015 * ys + 241.5)).abs() < 1e-9);
        assert!((pc - (-0.01 * xs + ys + 317.25)).abs() < 1e-9);
    }

    #[test]
    fn f_prime_matches_finite_difference() {
        let m = skewed_model();
        for rho in [10.0, 80.0, 200.0] {
            let h = 1e-4;
            let fd = (m.f(rho + h) - m.f(rho - h)) / (2.0 * h);
            assert!((m.f_prime(rho) - fd).abs() < 1e-7, "rho {rho}");
        }
    }

    #[test]
    fn writer_round_trips_exactly() {
        let m = skewed_model();
        let text = m.to_calib_results_string_with_preamble(&[" made by a test".into()]);
        assert_eq!(OcamModel::parse(&text).unwrap(), m);
    }

    #[test]
    fn floor_point_is_ray_plane_intersection() {
        let m = skewed_model();
        let h = 0.45;
        let (row, col) = (200.0, 300.0);
        let (x, y) = m.floor_point(row, col, h).unwrap();
        let ray = m.cam2world(row, col);
        // The ray scaled to z = −H must land on (x, y); range = H·ρ/(−f(ρ)).
        let t = -h / ray[2];
        assert!((x - t * ray[0]).abs() < 1e-12 && (y - t * ray[1]).abs() < 1e-12);
        let rho = m.rho_px(row, col);
        assert!((x.hypot(y) - h * rho / -m.f(rho)).abs() < 1e-12);
    }
}
