//! The translational speed of a learned behavior (SPEC §6): a [`SpeedLaw`]
//! v/v_max = clamp(a·s + b, 0, 1) of one visual input s (dc_m for avoid, rho_g_m for
//! homing), the stop model's ramp fitted by least squares over every demonstrated tick
//! with the saturated ones included ([`fit_ramp`]: a line through the unsaturated ticks
//! alone was pulled flat by the outliers of a noisy input, its slope under 0.5/0.75 of the
//! true one in the test below), and for a behavior that arrives (homing) the input below
//! which its demonstrations came to rest for good. The law is a versioned JSON file (kind
//! `linear_speed_law`) loaded through `crate::model_file`.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::demos::DemoTable;
use super::BehaviorSpec;
use crate::model_file::VersionedModel;
use crate::perception::features::Feature;

/// Version of the speed-law file.
pub const SPEED_FORMAT_VERSION: u32 = 1;
pub const KIND_SPEED: &str = "linear_speed_law";

/// v/v_max = clamp(slope·s + intercept, 0, 1) of one input s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedLaw {
    pub format_version: u32,
    pub kind: String,
    /// Catalog name of s.
    pub input: String,
    /// The v_max the fraction was measured against (m/s).
    pub v_max_m_s: f64,
    pub slope: f64,
    pub intercept: f64,
    /// Rows the fit used (0 < v < v_max).
    pub points: usize,
    /// Below this input the behavior has arrived and commands standing still (v = ω = 0):
    /// the largest input at which a demonstration had come to rest (v < 5 mm/s) and stayed
    /// there to its end. `None`: the behavior never arrives.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrived_below: Option<f64>,
}

impl SpeedLaw {
    /// The fraction of v_max at input `s`.
    pub fn fraction(&self, s: f64) -> f64 {
        (self.slope * s + self.intercept).clamp(0.0, 1.0)
    }

    /// Whether input `s` means the behavior has arrived.
    pub fn arrived(&self, s: f64) -> bool {
        self.arrived_below.is_some_and(|a| s < a)
    }

    /// The stop model's ramp fitted by least squares over every demonstrated row (the
    /// behavior's rows: `spec.require`), v_max the largest demonstrated speed; see
    /// [`fit_ramp`].
    pub fn fit(tables: &[DemoTable], spec: &BehaviorSpec) -> Result<Option<SpeedLaw>> {
        let Some(input) = &spec.speed_input else {
            return Ok(None);
        };
        let mut pts = Vec::new();
        let mut v_max: f64 = 0.0;
        for t in tables {
            let (s_col, v_col) = (t.column(input)?, t.column("v_m_s")?);
            let req = spec.require.as_deref().map(|n| t.column(n)).transpose()?;
            for r in &t.rows {
                if req.is_none_or(|c| r[c] == 1.0) && r[s_col].is_finite() && r[v_col].is_finite() {
                    v_max = v_max.max(r[v_col]);
                    pts.push((r[s_col], r[v_col]));
                }
            }
        }
        if !(v_max > 0.0) {
            bail!("the demonstrations never move: no speed law for {input}");
        }
        let fractions: Vec<(f64, f64)> = pts.iter().map(|&(s, v)| (s, v / v_max)).collect();
        let ramp = fit_ramp(&fractions).with_context(|| format!("speed law on {input}"))?;
        let slope = 1.0 / (ramp.full - ramp.zero);
        let arrived_below = if spec.arrives {
            Some(arrival_input(tables, spec, input)?)
        } else {
            None
        };
        Ok(Some(SpeedLaw {
            format_version: SPEED_FORMAT_VERSION,
            kind: KIND_SPEED.into(),
            input: input.clone(),
            v_max_m_s: v_max,
            slope,
            intercept: -ramp.zero * slope,
            points: fractions.len(),
            arrived_below,
        }))
    }
}

/// Why the content of a speed-law file is refused (the loader adds the file).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SpeedLawError {
    #[error("{what}: {value} is not finite")]
    NonFinite { what: &'static str, value: f64 },
    #[error("v_max_m_s: {0} must be positive")]
    VMax(f64),
    #[error("arrived_below: {0} must not be negative")]
    Arrival(f64),
    #[error("input: {0:?} is not a catalog feature (`omnipilot features --list`)")]
    Input(String),
}

impl VersionedModel for SpeedLaw {
    const KIND: &'static str = KIND_SPEED;
    const FORMAT_VERSION: u32 = SPEED_FORMAT_VERSION;
    type Invalid = SpeedLawError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), SpeedLawError> {
        let finite = |what, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(SpeedLawError::NonFinite { what, value })
            }
        };
        finite("slope", self.slope)?;
        finite("intercept", self.intercept)?;
        finite("v_max_m_s", self.v_max_m_s)?;
        if !(self.v_max_m_s > 0.0) {
            return Err(SpeedLawError::VMax(self.v_max_m_s));
        }
        if let Some(a) = self.arrived_below {
            finite("arrived_below", a)?;
            if a < 0.0 {
                return Err(SpeedLawError::Arrival(a));
            }
        }
        if Feature::from_name(&self.input).is_none() {
            return Err(SpeedLawError::Input(self.input.clone()));
        }
        Ok(())
    }
}

/// A ramp clamp((s − zero)/(full − zero), 0, 1): 0 at and below `zero`, 1 at and above
/// `full`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub zero: f64,
    pub full: f64,
    /// Mean squared error of the fit.
    pub mse: f64,
}

impl Ramp {
    pub fn at(&self, s: f64) -> f64 {
        ((s - self.zero) / (self.full - self.zero)).clamp(0.0, 1.0)
    }
}

/// Grid steps per axis of [`fit_ramp`]'s coarse search.
const RAMP_GRID: usize = 120;

/// The ramp closest in least squares to the points (s, fraction), saturated points
/// included (they place the ends; a line through the unsaturated points alone is pulled
/// flat by the outliers of a noisy input). Grid search of (zero, full) over the inputs'
/// range widened by half its span on both sides, then a 20 × 20 refinement around the
/// best cell.
pub fn fit_ramp(points: &[(f64, f64)]) -> Result<Ramp> {
    if points.len() < 10 {
        bail!("{} samples: too few for a speed law", points.len());
    }
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.0), a.1.max(p.0))
        });
    let span = hi - lo;
    if !(span > 0.0) {
        bail!("the input is constant ({lo}) over the samples");
    }
    let mse = |zero: f64, full: f64| {
        let r = Ramp {
            zero,
            full,
            mse: 0.0,
        };
        points
            .iter()
            .map(|&(s, f)| (r.at(s) - f).powi(2))
            .sum::<f64>()
            / points.len() as f64
    };
    // Every (zero, full) on a steps × steps grid over [zero range] × [full range], full > zero.
    let search = |zeros: (f64, f64), fulls: (f64, f64), steps: usize, best: &mut Ramp| {
        for i in 0..=steps {
            let zero = zeros.0 + (zeros.1 - zeros.0) * i as f64 / steps as f64;
            for j in 0..=steps {
                let full = fulls.0 + (fulls.1 - fulls.0) * j as f64 / steps as f64;
                if full > zero {
                    let e = mse(zero, full);
                    if e < best.mse {
                        *best = Ramp { zero, full, mse: e };
                    }
                }
            }
        }
    };
    let mut best = Ramp {
        zero: lo,
        full: hi,
        mse: mse(lo, hi),
    };
    let range = (lo - 0.5 * span, hi + 0.5 * span);
    search(range, range, RAMP_GRID, &mut best);
    let h = (range.1 - range.0) / RAMP_GRID as f64;
    let c = best;
    search(
        (c.zero - h, c.zero + h),
        (c.full - h, c.full + h),
        20,
        &mut best,
    );
    Ok(best)
}

/// Rest: the demonstrated speed below this (m/s).
const REST_SPEED_M_S: f64 = 0.005;

/// The largest speed input at which a demonstration came to rest for good: per
/// demonstration the input at the first tick of its final stretch at rest (usable rows
/// only), the largest over demonstrations. Refused when no demonstration ends at rest.
fn arrival_input(tables: &[DemoTable], spec: &BehaviorSpec, input: &str) -> Result<f64> {
    let mut arrival: Option<f64> = None;
    for t in tables {
        let (s_col, v_col) = (t.column(input)?, t.column("v_m_s")?);
        let req = spec.require.as_deref().map(|n| t.column(n)).transpose()?;
        let mut i = t.rows.len();
        while i > 0 {
            let demo = &t.demo[i - 1];
            let start = t.demo[..i]
                .iter()
                .rposition(|d| d != demo)
                .map_or(0, |p| p + 1);
            let rows = &t.rows[start..i];
            let usable = |r: &&Vec<f64>| req.is_none_or(|c| r[c] == 1.0) && r[s_col].is_finite();
            let at_rest: Vec<&Vec<f64>> = rows
                .iter()
                .rev()
                .take_while(|r| r[v_col].abs() < REST_SPEED_M_S)
                .filter(usable)
                .collect();
            if let Some(first) = at_rest.last() {
                arrival = Some(arrival.map_or(first[s_col], |a: f64| a.max(first[s_col])));
            }
            i = start;
        }
    }
    arrival.with_context(|| {
        format!(
            "no {} demonstration ends at rest: no arrival distance for {input}",
            spec.task
        )
    })
}

/// The law as a formula with its fit: `v/v_max = clamp(a·s + b, 0, 1) (v_max …, N points)`.
impl std::fmt::Display for SpeedLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "v/v_max = clamp({:.3}·{} + {:.3}, 0, 1) (v_max {:.2} m/s, {} points)",
            self.slope, self.input, self.intercept, self.v_max_m_s, self.points
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a known ramp (zero 0.45, full 1.2) with ±0.05 noise and a fifth of the
    /// inputs replaced by outliers far beyond `full` whose fraction is 0.7: the ramp is
    /// recovered within 0.06 m at both ends, where a line through the unsaturated points
    /// alone is flattened (its slope well under the true 1/0.75).
    #[test]
    fn ramp_fit_recovers_the_stop_model_despite_outliers() {
        let truth = Ramp {
            zero: 0.45,
            full: 1.2,
            mse: 0.0,
        };
        let mut pts = Vec::new();
        for i in 0..2000 {
            let s = 0.2 + 2.0 * (i as f64 * 0.618_034).fract();
            let noise = 0.05 * ((i as f64 * 12.9898).sin() * 43_758.545).fract();
            if i % 5 == 0 {
                pts.push((2.0 + s, 0.7));
            } else {
                pts.push((s, (truth.at(s) + noise).clamp(0.0, 1.0)));
            }
        }
        let r = fit_ramp(&pts).unwrap();
        assert!((r.zero - 0.45).abs() < 0.06, "{r:?}");
        assert!((r.full - 1.2).abs() < 0.06, "{r:?}");
        // The old fit: least squares through the unsaturated points.
        let inner: Vec<_> = pts.iter().filter(|p| p.1 > 0.02 && p.1 < 0.98).collect();
        let n = inner.len() as f64;
        let (ms, mf) = inner
            .iter()
            .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        let (sxy, sxx) = inner.iter().fold((0.0, 0.0), |a, p| {
            (a.0 + (p.0 - ms) * (p.1 - mf), a.1 + (p.0 - ms).powi(2))
        });
        assert!(sxy / sxx < 0.5 / 0.75, "line slope {}", sxy / sxx);
    }

    #[test]
    fn ramp_fit_refuses_too_few_or_constant_inputs() {
        assert!(fit_ramp(&[(1.0, 0.5); 5]).is_err());
        let err = fit_ramp(&[(1.0, 0.5); 50]).unwrap_err().to_string();
        assert!(err.contains("constant"), "{err}");
    }

    /// The shipped laws load; a damaged law is refused with the file, the key and the
    /// reason.
    #[test]
    fn laws_load_and_damaged_laws_are_refused() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let law = SpeedLaw::load(&root.join("avoid_ds_speed.json")).unwrap();
        assert_eq!(law.input, "dc_m");
        assert_eq!(law.arrived_below, None);
        // Independent of the loader: the file's own coefficients read as plain JSON,
        // clamp(slope·s + intercept, 0, 1).
        let raw: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join("avoid_ds_speed.json")).unwrap(),
        )
        .unwrap();
        let (slope, intercept) = (
            raw["slope"].as_f64().unwrap(),
            raw["intercept"].as_f64().unwrap(),
        );
        assert!(
            slope > 0.0 && intercept < 0.0,
            "a ramp up from dc > 0: {raw}"
        );
        assert_eq!(law.fraction(1.0), (slope + intercept).clamp(0.0, 1.0));
        assert_eq!(law.fraction(0.05), 0.0);
        assert!(SpeedLaw::load(&root.join("homing_ds_speed.json"))
            .unwrap()
            .arrived_below
            .is_some());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("law.json");
        let name = path.display().to_string();
        let text = std::fs::read_to_string(root.join("avoid_ds_speed.json")).unwrap();
        for (from, to, reason) in [
            (
                "\"dc_m\"",
                "\"dc\"",
                "input: \"dc\" is not a catalog feature",
            ),
            (
                "\"v_max_m_s\": 0.3",
                "\"v_max_m_s\": 0",
                "v_max_m_s: 0 must be positive",
            ),
            (
                // The key whatever the value: the models are regenerated.
                "\"slope\": ",
                "\"slope\": \"x\", \"s\": ",
                "slope: invalid type: string",
            ),
            (
                "\"linear_speed_law\"",
                "\"ann\"",
                "kind: \"ann\" is not supported",
            ),
        ] {
            assert!(text.contains(from), "{from}");
            std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
            let e = SpeedLaw::load(&path).unwrap_err().to_string();
            assert!(e.starts_with(&format!("{name}: {reason}")), "{e}");
        }
        // A saved law reads back as written.
        law.save(&path).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
    }
}
