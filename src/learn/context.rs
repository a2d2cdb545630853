//! Context classification by perceptual trace (thesis §5.2): recorded ticks cut into
//! labelled context segments, each segment's perceptual trace, the nearest labelled
//! reference of a query trace by DTW and by LCSS, the thesis's "add one more"
//! cross-validation, and the labelled reference set as a model file (`context_set`).
//!
//! **Labels** (the thesis's OL/OR, L/R, S, DE), per tick of one demonstration, from the
//! command sent and catalog features:
//! - curvature κ = ω / |v| (`w_rad_s`, `v_m_s`; > 0 turning left), clamped to
//!   ±[`LabelRule::kappa_max_per_m`] = 4 1/m (a radius of 0.25 m, the robot's own size: any
//!   tighter turn is a turn on the spot). The guard for v ≈ 0: ω / 0 clamps to ±4 by the
//!   sign of ω, and ω = 0 gives κ = 0 whatever v is.
//! - turning when |ω| ≥ 0.04 rad/s (2.3 °/s) **and** |κ| ≥ 0.15 1/m (radius ≤ 6.7 m): the
//!   corridor teacher's centring turns reach |κ| 0.15–0.3 1/m at v = 0.3 m/s (its 5 % / 95 %
//!   quantiles −0.30 / +0.26 1/m in the `make models` corridor recording), straight driving
//!   stays below 0.03; the ω bound keeps a stopped robot's tiny ω from counting as a turn.
//! - not turning: **S** (straight or stopped). Turning with the critical distance `dc_m`
//!   (nearest obstacle in the ±30° critical zone) below 1.2 m — the coordination's
//!   `safe_m`, below which the obstacle gain is non-zero — **OL** / **OR** by the sign of
//!   ω; turning with no close obstacle **L** / **R**.
//! - **DE**: a maximal run of ticks turning the same way whose turned angle Σ|ω|·Δt reaches
//!   π/2 (Δt the demonstration's median tick step) and in which, at some tick, the front
//!   is closed on both sides: the three front sonar sectors `sector_15_dmin_m`,
//!   `sector_00_dmin_m`, `sector_01_dmin_m` (−33.75° … +33.75°) all below 1.2 m. Every tick
//!   of such a run is DE.
//!
//! **Segments**: maximal runs of at least [`LabelRule::min_ticks`] = 5 ticks (0.5 s at the
//! 10 Hz tick) of the same label, the same scenario label (`scenario` column) and no time
//! gap (a step over 1.5 × the median ends a run; the recorder skips unperceived frames);
//! shorter runs are dropped, not merged. A tick with a non-finite input (a feature the
//! perception did not see) belongs to no segment.
//!
//! **Trace**: per tick (1/rc, θc, β, κ) = (`inv_dc_per_m`, `theta_c_rad`, `beta_rad`, κ) as
//! in Table 5.10, β only for corridor traces (the thesis: β "predominantly influences the
//! corridor centering behavior" and is omitted in open and cluttered scenarios; here β is
//! in the trace exactly when the set is restricted to the corridor scenario); a segment's
//! trace is its first [`MAX_TRACE`] = 20 ticks (the thesis's longest trace memory), so a
//! reference holds 5 to 20 elements. [`TraceSpec::alpha`] adds the corridor's lateral
//! offset angle α (`alpha_rad`) after θc, an extension: the thesis's trace cannot tell a
//! robot driving straight on the centre line from one beside a wall.
//!
//! **Matching**: every dimension standardised by the reference set's mean and population
//! std (a std below 1e-12 counts as 1). DTW: the open-end distance (the query against the
//! best-matching prefix of each reference, [`Dtw::open_end_prefixes`]: a query is the
//! start of a context, not a whole one — the full DTW against whole references scored
//! .42–.76 at length 1 against open-end's .87–.99 on the README's six recordings); the
//! nearest reference has the minimum, ties to the first. LCSS: similarity L / min(n, m), ε = 0.5 std in every dimension (half a
//! standard deviation: within the tick-to-tick spread of a manoeuvre, well below the gap
//! between a left and a right turn's κ), δ = 5 ticks (a quarter of the longest trace); the
//! maximum wins, and a tie — common for short queries, a 1-element query fully matches
//! many references — goes to the label most frequent among the tied references (then the
//! first label in OL, OR, L, R, S, DE order), its first tied reference.
//!
//! **"Add one more" cross-validation**: each segment in turn is the query against all the
//! others (standardised by the others' mean and std); its first 1, 2, … 20 elements are
//! matched; at length k a query shorter than k contributes its whole trace. Accuracy per
//! length is the fraction of queries whose nearest reference has the query's label; the
//! confusion is at length 20.
//!
//! **Context RNNs** ([`one_step_rnns`], §5.2, Table 5.11): per context an Elman network
//! predicting the next tick's κ from the last [`RNN_WINDOW`] elements of the trace (κ
//! itself among them), trained by Levenberg–Marquardt with BPTT on the context's segments
//! (60/20/20 by segment; hidden 1..=5 by test NMSE; `ann::select_hidden_elman`). The
//! context set file carries them ([`ContextNetwork`]), each clamping its inputs to the range
//! of its context's references, and a behavior whose model is a context set drives by them
//! (`decide::learned`): every tick the trace of the last ticks is matched
//! ([`Matcher::nearest_dtw`], among the references of contexts that have a network) and
//! the matched context's network predicts the curvature.

use serde::{Deserialize, Serialize};

use crate::learn::ann::Elman;
use crate::learn::model::{ElmanFile, InputRange};
use crate::learn::sequence::{Dtw, Lcss};
use crate::model_file::VersionedModel;
use crate::scenario::Scenario;

/// Longest perceptual trace (elements), the thesis's 20.
pub const MAX_TRACE: usize = 20;
/// Name of the curvature dimension of a trace.
pub const KAPPA_NAME: &str = "kappa_per_m";
/// Name of a context network's output: the next tick's κ.
pub const NEXT_KAPPA_NAME: &str = "next_kappa_per_m";
/// Model file kind.
pub const KIND: &str = "context_set";
/// Model file version.
pub const FORMAT_VERSION: u32 = 1;

/// A behavioral context of the thesis (§5.2); `context as usize` is its index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Context {
    /// Turn left to avoid an obstacle.
    OL,
    /// Turn right to avoid an obstacle.
    OR,
    /// Turn left to centre or align (no close obstacle).
    L,
    /// Turn right to centre or align.
    R,
    /// Straight motion or stop.
    S,
    /// Turn within a dead end.
    DE,
}

impl Context {
    /// Every context in index order.
    pub const ALL: [Context; 6] = [
        Context::OL,
        Context::OR,
        Context::L,
        Context::R,
        Context::S,
        Context::DE,
    ];
    /// Number of contexts.
    pub const COUNT: usize = 6;

    pub fn name(self) -> &'static str {
        match self {
            Context::OL => "OL",
            Context::OR => "OR",
            Context::L => "L",
            Context::R => "R",
            Context::S => "S",
            Context::DE => "DE",
        }
    }
}

impl std::fmt::Display for Context {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a context set or a cross-validation was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ContextError {
    #[error("{0}")]
    Invalid(String),
    #[error("the cross-validation needs at least 2 context segments, found {0}")]
    TooFewSegments(usize),
}

fn invalid(msg: impl Into<String>) -> ContextError {
    ContextError::Invalid(msg.into())
}

/// One control tick: what the labelling rule and the trace read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub t_s: f64,
    pub v_m_s: f64,
    pub w_rad_s: f64,
    /// `dc_m`: nearest obstacle in the critical zone (max range if none).
    pub dc_m: f64,
    /// `inv_dc_per_m` = 1/rc.
    pub inv_dc_per_m: f64,
    /// `theta_c_rad`: bearing of that obstacle.
    pub theta_c_rad: f64,
    /// `beta_rad`: corridor orientation error.
    pub beta_rad: f64,
    /// `alpha_rad`: corridor lateral offset angle (read by a [`TraceSpec::alpha`] trace).
    pub alpha_rad: f64,
    /// `sector_15_dmin_m`, `sector_00_dmin_m`, `sector_01_dmin_m`: the front −33.75°…+33.75°.
    pub front_dmin_m: [f64; 3],
    pub scenario: Option<Scenario>,
}

/// The ticks of one demonstration (the rows of one `demo` of one recording, in order).
#[derive(Debug, Clone, PartialEq)]
pub struct DemoTicks {
    /// Index of the recording (CSV file) among those read.
    pub recording: usize,
    pub demo: usize,
    pub ticks: Vec<Tick>,
}

/// The labelling rule's thresholds (see the module doc for the reasons of the defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelRule {
    /// |κ| clamp (1/m).
    pub kappa_max_per_m: f64,
    /// Turning needs |κ| at least this (1/m) …
    pub turn_kappa_per_m: f64,
    /// … and |ω| at least this (rad/s).
    pub turn_w_rad_s: f64,
    /// An obstacle is close (OL/OR) when `dc_m` is below this (m).
    pub close_dc_m: f64,
    /// The front is closed when the three front sectors are all below this (m).
    pub blocked_m: f64,
    /// A blocked turn becomes DE once it has turned this far (rad).
    pub dead_end_turn_rad: f64,
    /// Shortest segment (ticks).
    pub min_ticks: usize,
}

impl Default for LabelRule {
    fn default() -> Self {
        Self {
            kappa_max_per_m: 4.0,
            turn_kappa_per_m: 0.15,
            turn_w_rad_s: 0.04,
            close_dc_m: 1.2,
            blocked_m: 1.2,
            dead_end_turn_rad: std::f64::consts::FRAC_PI_2,
            min_ticks: 5,
        }
    }
}

impl LabelRule {
    /// Positive finite thresholds, at least one tick a segment.
    pub fn validate(&self) -> Result<(), ContextError> {
        for (name, v) in [
            ("kappa_max_per_m", self.kappa_max_per_m),
            ("turn_kappa_per_m", self.turn_kappa_per_m),
            ("turn_w_rad_s", self.turn_w_rad_s),
            ("close_dc_m", self.close_dc_m),
            ("blocked_m", self.blocked_m),
            ("dead_end_turn_rad", self.dead_end_turn_rad),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(format!(
                    "rule.{name}: {v} is not a positive number"
                )));
            }
        }
        if self.min_ticks == 0 {
            return Err(invalid(
                "rule.min_ticks: 0; a segment needs at least 1 tick",
            ));
        }
        Ok(())
    }

    /// Path curvature κ = ω / |v| (1/m), clamped to ±`kappa_max_per_m`; 0 when ω = 0.
    pub fn kappa_per_m(&self, v_m_s: f64, w_rad_s: f64) -> f64 {
        if w_rad_s == 0.0 {
            return 0.0;
        }
        (w_rad_s / v_m_s.abs()).clamp(-self.kappa_max_per_m, self.kappa_max_per_m)
    }

    /// +1 turning left, −1 right, 0 not turning.
    fn turn_sign(&self, t: &Tick) -> i8 {
        let k = self.kappa_per_m(t.v_m_s, t.w_rad_s);
        if t.w_rad_s.abs() >= self.turn_w_rad_s && k.abs() >= self.turn_kappa_per_m {
            if t.w_rad_s > 0.0 {
                1
            } else {
                -1
            }
        } else {
            0
        }
    }

    /// The label of every tick of a demonstration (`None`: a non-finite input; α and β
    /// are inputs only when the trace has them).
    pub fn tick_labels(&self, ticks: &[Tick], spec: TraceSpec) -> Vec<Option<Context>> {
        let dt = median_step_s(ticks);
        let valid = |t: &Tick| {
            [
                t.t_s,
                t.v_m_s,
                t.w_rad_s,
                t.dc_m,
                t.inv_dc_per_m,
                t.theta_c_rad,
                t.front_dmin_m[0],
                t.front_dmin_m[1],
                t.front_dmin_m[2],
            ]
            .iter()
            .all(|v| v.is_finite())
                && (!spec.beta || t.beta_rad.is_finite())
                && (!spec.alpha || t.alpha_rad.is_finite())
        };
        let mut labels: Vec<Option<Context>> = ticks
            .iter()
            .map(|t| {
                if !valid(t) {
                    return None;
                }
                let close = t.dc_m < self.close_dc_m;
                Some(match (self.turn_sign(t), close) {
                    (0, _) => Context::S,
                    (1, true) => Context::OL,
                    (_, true) => Context::OR,
                    (1, false) => Context::L,
                    (_, false) => Context::R,
                })
            })
            .collect();
        // Dead ends: runs turning one way, long enough, blocked at some tick.
        let mut i = 0;
        while i < ticks.len() {
            let sign = if labels[i].is_some() {
                self.turn_sign(&ticks[i])
            } else {
                0
            };
            if sign == 0 {
                i += 1;
                continue;
            }
            let mut j = i + 1;
            while j < ticks.len()
                && labels[j].is_some()
                && self.turn_sign(&ticks[j]) == sign
                && !gap(ticks[j - 1].t_s, ticks[j].t_s, dt)
            {
                j += 1;
            }
            let turned_rad: f64 = ticks[i..j].iter().map(|t| t.w_rad_s.abs() * dt).sum();
            let blocked = ticks[i..j]
                .iter()
                .any(|t| t.front_dmin_m.iter().all(|&d| d < self.blocked_m));
            if blocked && turned_rad >= self.dead_end_turn_rad {
                for l in &mut labels[i..j] {
                    *l = Some(Context::DE);
                }
            }
            i = j;
        }
        labels
    }

    /// The context segments of a demonstration (see the module doc).
    pub fn segments(&self, demo: &DemoTicks, spec: TraceSpec) -> Vec<Segment> {
        let ticks = &demo.ticks;
        let labels = self.tick_labels(ticks, spec);
        let dt = median_step_s(ticks);
        let mut out = Vec::new();
        let mut i = 0;
        while i < ticks.len() {
            let Some(label) = labels[i] else {
                i += 1;
                continue;
            };
            let mut j = i + 1;
            while j < ticks.len()
                && labels[j] == Some(label)
                && ticks[j].scenario == ticks[i].scenario
                && !gap(ticks[j - 1].t_s, ticks[j].t_s, dt)
            {
                j += 1;
            }
            if j - i >= self.min_ticks {
                let mut trace = Vec::with_capacity(MAX_TRACE * MAX_DIM);
                for t in &ticks[i..j.min(i + MAX_TRACE)] {
                    trace.push(t.inv_dc_per_m);
                    trace.push(t.theta_c_rad);
                    if spec.alpha {
                        trace.push(t.alpha_rad);
                    }
                    if spec.beta {
                        trace.push(t.beta_rad);
                    }
                    trace.push(self.kappa_per_m(t.v_m_s, t.w_rad_s));
                }
                out.push(Segment {
                    label,
                    scenario: ticks[i].scenario,
                    recording: demo.recording,
                    demo: demo.demo,
                    start_tick: i,
                    start_t_s: ticks[i].t_s,
                    ticks: j - i,
                    trace,
                });
            }
            i = j;
        }
        out
    }
}

/// The median positive step of `t_s` (0.1 s, the 10 Hz tick, with fewer than two ticks).
fn median_step_s(ticks: &[Tick]) -> f64 {
    let mut steps: Vec<f64> = ticks
        .windows(2)
        .map(|w| w[1].t_s - w[0].t_s)
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if steps.is_empty() {
        return 0.1;
    }
    steps.sort_by(f64::total_cmp);
    steps[steps.len() / 2]
}

/// A time gap between consecutive ticks: more than 1.5 median steps.
fn gap(t0_s: f64, t1_s: f64, dt_s: f64) -> bool {
    !(t1_s - t0_s <= 1.5 * dt_s)
}

/// Most dimensions of a trace element: 1/rc, θc, α, β, κ.
pub const MAX_DIM: usize = 5;

/// Which of the optional dimensions a trace has, between θc and κ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TraceSpec {
    /// `alpha_rad`, the corridor's lateral offset angle: not in the thesis's trace. Without
    /// it nothing in a trace tells a robot driving straight beside a wall from one on the
    /// centre line (`train context --trace-alpha`).
    pub alpha: bool,
    /// `beta_rad`, the corridor orientation error: in the thesis's corridor trace.
    pub beta: bool,
}

impl TraceSpec {
    /// The thesis's trace: β exactly in the corridor scenario (plus α when asked).
    pub fn for_scenario(scenario: Option<Scenario>, alpha: bool) -> Self {
        Self {
            alpha,
            beta: scenario == Some(Scenario::Corridor),
        }
    }

    /// The spec whose dimensions are exactly `names`.
    pub fn of_features(names: &[String]) -> Option<Self> {
        [false, true]
            .into_iter()
            .flat_map(|alpha| [false, true].map(|beta| Self { alpha, beta }))
            .find(|s| trace_features(*s) == names)
    }
}

/// The trace dimension names, in order.
pub fn trace_features(spec: TraceSpec) -> Vec<String> {
    let mut v = vec!["inv_dc_per_m", "theta_c_rad"];
    if spec.alpha {
        v.push("alpha_rad");
    }
    if spec.beta {
        v.push("beta_rad");
    }
    v.push(KAPPA_NAME);
    v.into_iter().map(String::from).collect()
}

/// One labelled context segment and its perceptual trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub label: Context,
    pub scenario: Option<Scenario>,
    pub recording: usize,
    pub demo: usize,
    /// Index of its first tick within the demonstration.
    pub start_tick: usize,
    pub start_t_s: f64,
    /// Length of the whole segment (ticks); the trace holds the first ≤ 20.
    pub ticks: usize,
    /// Row-major, `dim` values an element.
    pub trace: Vec<f64>,
}

#[cfg(test)]
impl Segment {
    /// A segment of `label` whose trace is `trace` (`dim` values an element), from
    /// nowhere in particular: for tests that plant their references.
    pub(crate) fn planted(label: Context, trace: Vec<f64>, dim: usize) -> Self {
        Self {
            label,
            scenario: None,
            recording: 0,
            demo: 0,
            start_tick: 0,
            start_t_s: 0.0,
            ticks: trace.len() / dim,
            trace,
        }
    }
}

#[cfg(test)]
impl ContextSetFile {
    /// Two contexts told apart only by the executed curvature in the trace (1/rc, θc, κ):
    /// L (κ = 1.5 1/m) and S (κ = 0), two references each with 1/rc 0.5 and 0.6, θc 0.1;
    /// each with a constant network (every weight 0: the output is its de-standardisation
    /// mean): L predicts κ = 2, S κ = 0.
    pub(crate) fn planted_l_and_s() -> Self {
        let segment = |label, kappa: f64, inv_dc: f64| {
            Segment::planted(
                label,
                (0..6).flat_map(|_| [inv_dc, 0.1, kappa]).collect(),
                3,
            )
        };
        let mut set = ContextSetFile::new(
            None,
            TraceSpec::default(),
            LabelRule::default(),
            MatchParams::default(),
            vec!["planted".into()],
            vec![
                segment(Context::L, 1.5, 0.5),
                segment(Context::L, 1.5, 0.6),
                segment(Context::S, 0.0, 0.5),
                segment(Context::S, 0.0, 0.6),
            ],
        );
        for (context, kappa) in [(Context::L, 2.0), (Context::S, 0.0)] {
            let net = Elman::new(
                &[0.0; 5],
                &[0.0, 0.0],
                vec![0.0; 3],
                vec![1.0; 3],
                vec![kappa],
                vec![1.0],
                3,
            )
            .unwrap();
            set.networks.push(ContextNetwork {
                context,
                network: ElmanFile::from_elman(&net, &set.features, &[NEXT_KAPPA_NAME.into()])
                    .unwrap(),
            });
        }
        set.validate().unwrap();
        set
    }
}

/// Matching parameters (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MatchParams {
    /// LCSS ε in every dimension, as a fraction of its std (standardised: ε itself).
    pub epsilon_std_fraction: f64,
    /// LCSS δ (ticks).
    pub delta_ticks: usize,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            epsilon_std_fraction: 0.5,
            delta_ticks: 5,
        }
    }
}

impl MatchParams {
    pub fn validate(&self) -> Result<(), ContextError> {
        if !(self.epsilon_std_fraction.is_finite() && self.epsilon_std_fraction > 0.0) {
            return Err(invalid(format!(
                "matching.epsilon_std_fraction: {} is not a positive number",
                self.epsilon_std_fraction
            )));
        }
        Ok(())
    }
}

/// Per-dimension mean and population std of the elements of a reference set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraceScale {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl TraceScale {
    /// Over every element of `traces` (`dim` values each); a std below 1e-12 is 1.
    pub fn fit<'a>(traces: impl Iterator<Item = &'a [f64]> + Clone, dim: usize) -> Self {
        let mut sum = vec![0.0; dim];
        let mut n = 0usize;
        for t in traces.clone() {
            for e in t.chunks_exact(dim) {
                for (s, x) in sum.iter_mut().zip(e) {
                    *s += x;
                }
                n += 1;
            }
        }
        let n = n.max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let mut ss = vec![0.0; dim];
        for t in traces {
            for e in t.chunks_exact(dim) {
                for k in 0..dim {
                    ss[k] += (e[k] - mean[k]).powi(2);
                }
            }
        }
        let std = ss
            .iter()
            .map(|s| {
                let sd = (s / n).sqrt();
                if sd < 1e-12 {
                    1.0
                } else {
                    sd
                }
            })
            .collect();
        Self { mean, std }
    }

    fn apply(&self, raw: &[f64], out: &mut Vec<f64>) {
        let dim = self.mean.len();
        out.clear();
        out.extend(
            raw.iter()
                .enumerate()
                .map(|(i, x)| (x - self.mean[i % dim]) / self.std[i % dim]),
        );
    }
}

/// The nearest reference of each query prefix, by both methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Nearest {
    /// Index of the reference with the least open-end DTW distance.
    pub dtw: usize,
    /// Index of the reference with the greatest LCSS similarity (ties by label vote).
    pub lcss: usize,
}

/// Matches query traces against a labelled reference set.
#[derive(Debug, Clone)]
pub struct Matcher {
    dim: usize,
    scale: TraceScale,
    labels: Vec<Context>,
    refs_z: Vec<Vec<f64>>,
    epsilon: Vec<f64>,
    delta: usize,
    dtw: Dtw,
    lcss: Lcss,
    query_z: Vec<f64>,
    dtw_out: Vec<f64>,
    lcss_out: Vec<usize>,
    /// `[reference][prefix − 1]`.
    dist: Vec<Vec<f64>>,
    common: Vec<Vec<usize>>,
}

impl Matcher {
    /// A matcher standardising by the references' own mean and std.
    pub fn new(refs: &[(Context, &[f64])], dim: usize, params: &MatchParams) -> Self {
        let scale = TraceScale::fit(refs.iter().map(|r| r.1), dim);
        Self::with_scale(refs, scale, params)
    }

    /// A matcher with a given standardisation (`scale.mean.len()` dimensions).
    pub fn with_scale(refs: &[(Context, &[f64])], scale: TraceScale, params: &MatchParams) -> Self {
        let dim = scale.mean.len();
        let refs_z = refs
            .iter()
            .map(|r| {
                let mut z = Vec::new();
                scale.apply(r.1, &mut z);
                z
            })
            .collect();
        let longest = refs
            .iter()
            .map(|r| r.1.len() / dim.max(1))
            .max()
            .unwrap_or(0);
        // Reserved for queries and references of up to MAX_TRACE elements, so the run
        // time's matching allocates nothing from its first tick.
        Self {
            dim,
            scale,
            labels: refs.iter().map(|r| r.0).collect(),
            refs_z,
            epsilon: vec![params.epsilon_std_fraction; dim],
            delta: params.delta_ticks,
            dtw: Dtw::with_capacity(longest.max(MAX_TRACE)),
            lcss: Lcss::default(),
            query_z: Vec::with_capacity(MAX_TRACE * dim),
            dtw_out: Vec::with_capacity(MAX_TRACE),
            lcss_out: Vec::new(),
            dist: Vec::new(),
            common: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    pub fn label(&self, reference: usize) -> Context {
        self.labels[reference]
    }

    /// The reference nearest to the whole `query` (raw, not standardised) by the open-end
    /// DTW distance, ties to the first; `None` for an empty query or reference set. What
    /// the run time asks every tick: each reference's recursion is abandoned once a row is
    /// past the nearest so far (exact: the costs are non-negative); allocates nothing (the
    /// buffers are reserved for MAX_TRACE elements).
    pub fn nearest_dtw(&mut self, query: &[f64]) -> Option<usize> {
        if query.len() < self.dim || self.labels.is_empty() {
            return None;
        }
        self.scale.apply(query, &mut self.query_z);
        let mut best = (0, f64::INFINITY);
        for (r, z) in self.refs_z.iter().enumerate() {
            // Abandoned past the best so far: only a strictly nearer one replaces it.
            let d = self
                .dtw
                .open_end_distance(&self.query_z, z, self.dim, best.1);
            if d < best.1 {
                best = (r, d);
            }
        }
        Some(best.0)
    }

    /// The nearest references of the query's first 1, 2, … n elements (`query` raw, not
    /// standardised; n its element count). Empty for an empty query or reference set.
    pub fn match_prefixes(&mut self, query: &[f64]) -> Vec<Nearest> {
        let n = query.len() / self.dim;
        if n == 0 || self.labels.is_empty() {
            return Vec::new();
        }
        self.scale.apply(query, &mut self.query_z);
        self.dist.clear();
        self.common.clear();
        for r in &self.refs_z {
            self.dtw
                .open_end_prefixes(&self.query_z, r, self.dim, &mut self.dtw_out);
            self.dist.push(self.dtw_out.clone());
            self.lcss.prefix_lengths(
                &self.query_z,
                r,
                &self.epsilon,
                self.delta,
                &mut self.lcss_out,
            );
            self.common.push(self.lcss_out.clone());
        }
        let ref_len: Vec<usize> = self.refs_z.iter().map(|r| r.len() / self.dim).collect();
        (0..n)
            .map(|k| {
                let mut dtw = 0;
                for r in 1..self.labels.len() {
                    if self.dist[r][k] < self.dist[dtw][k] {
                        dtw = r;
                    }
                }
                // Similarity L / min(k + 1, m) compared as fractions (exact).
                let sim = |r: usize| (self.common[r][k], (k + 1).min(ref_len[r]).max(1));
                let mut best = sim(0);
                for r in 1..self.labels.len() {
                    let s = sim(r);
                    if s.0 * best.1 > best.0 * s.1 {
                        best = s;
                    }
                }
                let tied: Vec<usize> = (0..self.labels.len())
                    .filter(|&r| {
                        let s = sim(r);
                        s.0 * best.1 == best.0 * s.1
                    })
                    .collect();
                let mut votes = [0usize; Context::COUNT];
                for &r in &tied {
                    votes[self.labels[r] as usize] += 1;
                }
                let mut winner = 0;
                for c in 1..Context::COUNT {
                    if votes[c] > votes[winner] {
                        winner = c;
                    }
                }
                let lcss = *tied
                    .iter()
                    .find(|&&r| self.labels[r] as usize == winner)
                    .expect("the winning label has a tied reference");
                Nearest { dtw, lcss }
            })
            .collect()
    }
}

/// Results of the "add one more" cross-validation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CvResult {
    /// Queries of each context (index order of [`Context::ALL`]).
    pub queries_per_context: [usize; Context::COUNT],
    /// `[length − 1][context]`: queries of that context matched to its label at that length.
    pub dtw_correct: Vec<[usize; Context::COUNT]>,
    pub lcss_correct: Vec<[usize; Context::COUNT]>,
    /// At length [`MAX_TRACE`]: `[true][predicted]`.
    pub dtw_confusion: [[usize; Context::COUNT]; Context::COUNT],
    pub lcss_confusion: [[usize; Context::COUNT]; Context::COUNT],
}

/// Which matching method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Dtw,
    Lcss,
}

impl CvResult {
    fn correct(&self, method: Method) -> &[[usize; Context::COUNT]] {
        match method {
            Method::Dtw => &self.dtw_correct,
            Method::Lcss => &self.lcss_correct,
        }
    }

    /// Total queries.
    pub fn queries(&self) -> usize {
        self.queries_per_context.iter().sum()
    }

    /// Accuracy over all queries at prefix length `length` (1..=20).
    pub fn accuracy(&self, method: Method, length: usize) -> f64 {
        let c: usize = self.correct(method)[length - 1].iter().sum();
        c as f64 / self.queries().max(1) as f64
    }

    /// Accuracy of one context's queries at `length`; `None` without queries.
    pub fn context_accuracy(&self, method: Method, length: usize, c: Context) -> Option<f64> {
        let n = self.queries_per_context[c as usize];
        (n > 0).then(|| self.correct(method)[length - 1][c as usize] as f64 / n as f64)
    }
}

/// "Add one more" cross-validation (module doc) over labelled traces of `dim` values an
/// element.
pub fn add_one_more_cv(
    traces: &[(Context, &[f64])],
    dim: usize,
    params: &MatchParams,
) -> Result<CvResult, ContextError> {
    if traces.len() < 2 {
        return Err(ContextError::TooFewSegments(traces.len()));
    }
    let mut out = CvResult {
        queries_per_context: [0; Context::COUNT],
        dtw_correct: vec![[0; Context::COUNT]; MAX_TRACE],
        lcss_correct: vec![[0; Context::COUNT]; MAX_TRACE],
        dtw_confusion: [[0; Context::COUNT]; Context::COUNT],
        lcss_confusion: [[0; Context::COUNT]; Context::COUNT],
    };
    for q in 0..traces.len() {
        let others: Vec<(Context, &[f64])> = traces
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != q)
            .map(|(_, r)| *r)
            .collect();
        let mut matcher = Matcher::new(&others, dim, params);
        let (truth, query) = traces[q];
        let query = &query[..query.len().min(MAX_TRACE * dim)];
        let nearest = matcher.match_prefixes(query);
        let Some(&last) = nearest.last() else {
            continue;
        };
        let t = truth as usize;
        out.queries_per_context[t] += 1;
        for k in 0..MAX_TRACE {
            let m = nearest.get(k).copied().unwrap_or(last);
            out.dtw_correct[k][t] += usize::from(others[m.dtw].0 == truth);
            out.lcss_correct[k][t] += usize::from(others[m.lcss].0 == truth);
        }
        out.dtw_confusion[t][others[last.dtw].0 as usize] += 1;
        out.lcss_confusion[t][others[last.lcss].0 as usize] += 1;
    }
    Ok(out)
}

/// One reference of the model file: a labelled segment's trace (raw, not standardised).
pub type Reference = Segment;

/// The labelled reference set (kind `context_set`): what the run time would match a
/// perceptual trace against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextSetFile {
    pub format_version: u32,
    pub kind: String,
    /// The scenario the set is restricted to (`None`: every segment).
    pub scenario: Option<Scenario>,
    /// The trace dimensions: `inv_dc_per_m`, `theta_c_rad`, [`beta_rad`,] `kappa_per_m`.
    pub features: Vec<String>,
    pub max_trace: usize,
    /// The run time's query: the trace of the last this many ticks (1..=`max_trace`).
    #[serde(default = "default_run_trace_ticks")]
    pub run_trace_ticks: usize,
    pub rule: LabelRule,
    pub matching: MatchParams,
    /// Mean and std of the references' elements (the standardisation of a query).
    pub scale: TraceScale,
    /// The recordings the references came from (`Segment::recording` indexes this).
    pub recordings: Vec<String>,
    pub references: Vec<Reference>,
    /// Per context its one-step κ network (Elman, inputs the trace's dimensions, output
    /// `next_kappa_per_m`); a context without one is not matched at run time. Absent in the
    /// files of before the run-time matching: such a set can be cross-validated, not driven.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub networks: Vec<ContextNetwork>,
}

/// The run time's default query length (elements): short, so a new manoeuvre takes over
/// the match within half a second of starting (the references are whole contexts from
/// their first tick; a query straddling two contexts matches neither well). The "add one
/// more" CV at length 5: .81–.96 by DTW on the README's recordings.
pub const RUN_TRACE_TICKS: usize = 5;

fn default_run_trace_ticks() -> usize {
    RUN_TRACE_TICKS
}

/// What the context networks read (`train context --rnn-inputs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RnnInputs {
    /// The whole trace element, κ among it (the thesis's context data set).
    Trace,
    /// The perceived dimensions only (1/rc, θc, [β]).
    Perceived,
}

/// One context's network as the context set file keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextNetwork {
    pub context: Context,
    pub network: ElmanFile,
}

impl ContextSetFile {
    /// A set of `segments` (traces of `spec`) with their scale.
    pub fn new(
        scenario: Option<Scenario>,
        spec: TraceSpec,
        rule: LabelRule,
        matching: MatchParams,
        recordings: Vec<String>,
        segments: Vec<Segment>,
    ) -> Self {
        let features = trace_features(spec);
        let scale = TraceScale::fit(segments.iter().map(|s| s.trace.as_slice()), features.len());
        Self {
            format_version: FORMAT_VERSION,
            kind: KIND.into(),
            scenario,
            features,
            max_trace: MAX_TRACE,
            run_trace_ticks: RUN_TRACE_TICKS,
            rule,
            matching,
            scale,
            recordings,
            references: segments,
            networks: Vec::new(),
        }
    }

    /// The set with the trained networks of `rnns` (those that have one), each clamping its
    /// inputs to the range of its context's references.
    pub fn with_networks(mut self, rnns: &[ContextRnn]) -> Result<Self, ContextError> {
        let dim = self.dim();
        let output = [NEXT_KAPPA_NAME.to_string()];
        for rnn in rnns {
            let Some(net) = &rnn.net else { continue };
            let width = net.n_inputs().min(dim);
            let (mut min, mut max) = (vec![f64::INFINITY; width], vec![f64::NEG_INFINITY; width]);
            for r in self.references.iter().filter(|r| r.label == rnn.context) {
                for e in r.trace.chunks_exact(dim) {
                    for k in 0..width {
                        min[k] = min[k].min(e[k]);
                        max[k] = max[k].max(e[k]);
                    }
                }
            }
            let mut network = ElmanFile::from_elman(net, &self.features[..width], &output)
                .map_err(|e| invalid(format!("the {} network: {e}", rnn.context)))?;
            network.input_range = Some(InputRange { min, max });
            self.networks.push(ContextNetwork {
                context: rnn.context,
                network,
            });
        }
        self.validate()?;
        Ok(self)
    }

    /// A matcher over the references of the contexts that have a network (what the run
    /// time matches among), with the stored scale.
    pub fn driving_matcher(&self) -> Matcher {
        let refs: Vec<(Context, &[f64])> = self
            .references
            .iter()
            .filter(|r| self.networks.iter().any(|n| n.context == r.label))
            .map(|r| (r.label, r.trace.as_slice()))
            .collect();
        Matcher::with_scale(&refs, self.scale.clone(), &self.matching)
    }

    pub fn dim(&self) -> usize {
        self.features.len()
    }

    /// A matcher over the references with the stored scale.
    pub fn matcher(&self) -> Matcher {
        let refs: Vec<(Context, &[f64])> = self
            .references
            .iter()
            .map(|r| (r.label, r.trace.as_slice()))
            .collect();
        Matcher::with_scale(&refs, self.scale.clone(), &self.matching)
    }
}

impl VersionedModel for ContextSetFile {
    const KIND: &'static str = KIND;
    const FORMAT_VERSION: u32 = FORMAT_VERSION;
    type Invalid = ContextError;

    fn header(&self) -> (u32, &str) {
        (self.format_version, &self.kind)
    }

    fn validate(&self) -> Result<(), ContextError> {
        if TraceSpec::of_features(&self.features).is_none() {
            return Err(invalid(format!(
                "features: {:?}; a trace is {:?} with optionally alpha_rad, then beta_rad, before {KAPPA_NAME:?}",
                self.features,
                trace_features(TraceSpec::default()),
            )));
        }
        let dim = self.dim();
        if !(1..=MAX_TRACE).contains(&self.max_trace) {
            return Err(invalid(format!(
                "max_trace: {} is not 1..={MAX_TRACE}",
                self.max_trace
            )));
        }
        if !(1..=self.max_trace).contains(&self.run_trace_ticks) {
            return Err(invalid(format!(
                "run_trace_ticks: {} is not 1..={}",
                self.run_trace_ticks, self.max_trace
            )));
        }
        self.rule.validate()?;
        self.matching.validate()?;
        for (name, v) in [
            ("scale.mean", &self.scale.mean),
            ("scale.std", &self.scale.std),
        ] {
            if v.len() != dim {
                return Err(invalid(format!(
                    "{name}: {} values for {dim} features",
                    v.len()
                )));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(invalid(format!("{name}[{i}]: not a finite number")));
            }
        }
        if let Some(i) = self.scale.std.iter().position(|s| !(*s > 0.0)) {
            return Err(invalid(format!(
                "scale.std[{i}]: {} is not positive",
                self.scale.std[i]
            )));
        }
        if self.references.is_empty() {
            return Err(invalid("references: none"));
        }
        for (i, r) in self.references.iter().enumerate() {
            let n = r.trace.len() / dim;
            if r.trace.len() % dim != 0 {
                return Err(invalid(format!(
                    "references[{i}].trace: {} values are not a whole number of {dim}-value elements",
                    r.trace.len()
                )));
            }
            if !(1..=self.max_trace).contains(&n) {
                return Err(invalid(format!(
                    "references[{i}].trace: {n} elements, not 1..={}",
                    self.max_trace
                )));
            }
            if let Some(j) = r.trace.iter().position(|x| !x.is_finite()) {
                return Err(invalid(format!(
                    "references[{i}].trace[{j}]: not a finite number"
                )));
            }
            if r.ticks < n || !r.start_t_s.is_finite() {
                return Err(invalid(format!(
                    "references[{i}]: ticks {} shorter than its trace ({n}) or start_t_s {} not finite",
                    r.ticks, r.start_t_s
                )));
            }
            if r.recording >= self.recordings.len() {
                return Err(invalid(format!(
                    "references[{i}].recording: {} but {} recordings are named",
                    r.recording,
                    self.recordings.len()
                )));
            }
            if self.scenario.is_some() && r.scenario != self.scenario {
                return Err(invalid(format!(
                    "references[{i}].scenario: {:?} in a set of scenario {:?}",
                    r.scenario, self.scenario
                )));
            }
        }
        for (i, n) in self.networks.iter().enumerate() {
            let at = format!("networks[{i}] ({})", n.context);
            if self.networks[..i].iter().any(|m| m.context == n.context) {
                return Err(invalid(format!("{at}: a second network of the context")));
            }
            if !self.references.iter().any(|r| r.label == n.context) {
                return Err(invalid(format!(
                    "{at}: the set has no reference of the context to match"
                )));
            }
            n.network
                .validate()
                .map_err(|e| invalid(format!("{at}: {e}")))?;
            let reads = &n.network.input_features;
            if !(reads == &self.features || reads[..] == self.features[..dim - 1])
                || n.network.output_features != [NEXT_KAPPA_NAME]
            {
                return Err(invalid(format!(
                    "{at}: reads {reads:?} and predicts {:?}; a context network reads the trace {:?} (or all of it but {KAPPA_NAME}) and predicts [{NEXT_KAPPA_NAME:?}]",
                    n.network.output_features, self.features
                )));
            }
            if n.network.sequence_length > self.max_trace {
                return Err(invalid(format!(
                    "{at}: sequence_length {} is longer than max_trace {}",
                    n.network.sequence_length, self.max_trace
                )));
            }
        }
        let fit = TraceScale::fit(self.references.iter().map(|r| r.trace.as_slice()), dim);
        for k in 0..dim {
            for (name, a, b) in [
                ("mean", self.scale.mean[k], fit.mean[k]),
                ("std", self.scale.std[k], fit.std[k]),
            ] {
                if (a - b).abs() > 1e-9 * (1.0 + b.abs()) {
                    return Err(invalid(format!(
                        "scale.{name}[{k}]: {a}, but the references' {name} is {b}"
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Window (elements) of the context RNNs: a quarter second before the half-second minimum
/// segment, so every segment of 5 ticks gives windows.
pub const RNN_WINDOW: usize = 5;

/// One context's one-step κ network, as its test split scored it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContextRnn {
    pub context: Context,
    pub segments: usize,
    /// Windows (one per tick that has a next tick in its segment).
    pub samples: usize,
    /// Test MSE of the next κ ((1/m)²) and test NMSE, on the segments held out for test.
    pub test_mse: Option<f64>,
    pub test_nmse: Option<f64>,
    /// Why there is no network, when there is none.
    pub note: Option<String>,
    /// The network, `None` when none was trained (see `note`); the report gives its hidden
    /// size (`hidden`), the context set file the network.
    #[serde(rename = "hidden", serialize_with = "hidden_size")]
    pub net: Option<Elman>,
}

impl ContextRnn {
    /// The hidden size chosen (`None` without a network).
    pub fn hidden(&self) -> Option<usize> {
        self.net.as_ref().map(Elman::n_hidden)
    }
}

fn hidden_size<S: serde::Serializer>(net: &Option<Elman>, s: S) -> Result<S::Ok, S::Error> {
    net.as_ref().map(Elman::n_hidden).serialize(s)
}

/// The context RNNs of `segments` (traces of `dim` values an element, κ last); see the
/// module doc. Contexts with fewer than 3 segments (no three-way split) or a constant κ get
/// a note instead.
///
/// `with_kappa`: the networks read the whole trace element, κ among it (the thesis's
/// context data set); without it they read only the perceived dimensions (1/rc, θc, [β]) of
/// the window and still predict the next κ — in the closed loop a network reading its own
/// κ learns mostly κ' ≈ κ (the one-step autocorrelation) and keeps turning the way it
/// turns, whatever the trace perceives.
pub fn one_step_rnns(
    segments: &[Segment],
    dim: usize,
    with_kappa: bool,
    seed: u64,
) -> Vec<ContextRnn> {
    let width = if with_kappa { dim } else { dim - 1 };
    use crate::learn::ann::{select_hidden_elman, LmConfig, Sequences};
    let config = LmConfig {
        seed,
        max_epochs: 200,
        ..LmConfig::default()
    };
    Context::ALL
        .iter()
        .map(|&context| {
            let of: Vec<&Segment> = segments
                .iter()
                .filter(|s| s.label == context && s.trace.len() / dim >= 2)
                .collect();
            let (mut inputs, mut first, mut ends, mut targets, mut groups) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (g, s) in of.iter().enumerate() {
                let n = s.trace.len() / dim;
                let start = first.len();
                for t in 0..n {
                    first.push(start);
                    if t + 1 < n {
                        ends.push(start + t);
                        targets.push(s.trace[(t + 1) * dim + dim - 1]);
                        groups.push(g);
                    }
                }
                for e in s.trace.chunks_exact(dim) {
                    inputs.extend_from_slice(&e[..width]);
                }
            }
            let mut out = ContextRnn {
                context,
                segments: of.len(),
                samples: ends.len(),
                test_mse: None,
                test_nmse: None,
                note: None,
                net: None,
            };
            if of.len() < 3 {
                out.note = Some(format!("{} segment(s): a 60/20/20 split needs 3", of.len()));
                return out;
            }
            let fitted =
                Sequences::new(&inputs, &first, &ends, &targets, width, 1).and_then(|seqs| {
                    let sel = select_hidden_elman(
                        &seqs,
                        &groups,
                        RNN_WINDOW,
                        1..=5,
                        &config,
                        &crate::progress::Progress::quiet(),
                    )?;
                    let mut se = 0.0;
                    for &k in &sel.split.test {
                        let mut y = [0.0];
                        sel.best
                            .net
                            .predict_window(seqs.window_rows(k, RNN_WINDOW), &mut y)?;
                        se += (y[0] - targets[k]).powi(2);
                    }
                    let point = sel
                        .curve
                        .iter()
                        .find(|p| p.hidden == sel.best.net.n_hidden())
                        .copied();
                    Ok((
                        sel.best.net.clone(),
                        se / sel.split.test.len().max(1) as f64,
                        point,
                    ))
                });
            match fitted {
                Ok((net, mse, point)) => {
                    out.net = Some(net);
                    out.test_mse = Some(mse);
                    out.test_nmse = point.map(|p| p.test_nmse);
                }
                Err(e) => out.note = Some(e.to_string()),
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Segments whose next κ is a fixed function of the current element (κ' = 0.8 κ +
    /// 0.5 θc): the OL network predicts it nearly exactly on held-out segments; a context
    /// with two segments gets a note and no network.
    #[test]
    fn context_rnns_predict_the_next_curvature_of_their_context() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let dim = 3;
        let segment = |label: Context, rng: &mut rand_chacha::ChaCha8Rng| {
            let mut trace = Vec::new();
            let mut kappa: f64 = rng.random_range(-1.0..1.0);
            for _ in 0..MAX_TRACE {
                let (inv_rc, theta_c) = (rng.random_range(0.3..2.0), rng.random_range(-0.5..0.5));
                trace.extend([inv_rc, theta_c, kappa]);
                kappa = 0.8 * kappa + 0.5 * theta_c;
            }
            Segment::planted(label, trace, 3)
        };
        let mut segments: Vec<Segment> = (0..15).map(|_| segment(Context::OL, &mut rng)).collect();
        segments.extend((0..2).map(|_| segment(Context::S, &mut rng)));
        let rnns = one_step_rnns(&segments, dim, true, 1);
        assert_eq!(rnns.len(), Context::COUNT);
        let ol = &rnns[Context::OL as usize];
        assert_eq!((ol.segments, ol.samples), (15, 15 * (MAX_TRACE - 1)));
        assert!(ol.test_nmse.unwrap() < 0.01, "{ol:?}");
        assert!(ol.test_mse.unwrap() < 0.01, "{ol:?}");
        let s = &rnns[Context::S as usize];
        assert!(
            s.hidden().is_none() && s.note.as_deref().unwrap().contains("needs 3"),
            "{s:?}"
        );
        assert!(rnns[Context::DE as usize].hidden().is_none());
    }
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn tick(t_s: f64, v: f64, w: f64, dc: f64, front: [f64; 3], s: Option<Scenario>) -> Tick {
        Tick {
            t_s,
            v_m_s: v,
            w_rad_s: w,
            dc_m: dc,
            inv_dc_per_m: 1.0 / dc,
            theta_c_rad: 0.1,
            beta_rad: -0.05,
            alpha_rad: 0.2,
            front_dmin_m: front,
            scenario: s,
        }
    }

    /// Appends `n` ticks at 10 Hz.
    fn run(
        ticks: &mut Vec<Tick>,
        n: usize,
        v: f64,
        w: f64,
        dc: f64,
        front: [f64; 3],
        s: Option<Scenario>,
    ) {
        for _ in 0..n {
            let t = ticks.len() as f64 * 0.1;
            ticks.push(tick(t, v, w, dc, front, s));
        }
    }

    fn spans(segs: &[Segment]) -> Vec<(Context, usize, usize, Option<Scenario>)> {
        segs.iter()
            .map(|s| (s.label, s.start_tick, s.ticks, s.scenario))
            .collect()
    }

    #[test]
    fn curvature_guard_clamps_and_keeps_the_sign_of_omega() {
        let r = LabelRule::default();
        assert_eq!(r.kappa_per_m(0.0, 0.5), 4.0);
        assert_eq!(r.kappa_per_m(0.0, -0.5), -4.0);
        assert_eq!(r.kappa_per_m(0.0, 0.0), 0.0);
        assert_eq!(r.kappa_per_m(0.3, 0.0), 0.0);
        assert!((r.kappa_per_m(0.2, 0.1) - 0.5).abs() < 1e-15);
        assert!((r.kappa_per_m(-0.2, -0.1) + 0.5).abs() < 1e-15);
        assert_eq!(r.kappa_per_m(0.01, 0.2), 4.0);
    }

    /// Known turns and straights give exactly the expected segments: short runs dropped,
    /// a blocked turn of ≥ 90° is DE (a blocked turn of 14° and an unblocked 180° one are
    /// not), a scenario change, a time gap and a NaN feature end a segment.
    #[test]
    fn labelling_rule_cuts_known_segments() {
        let c = Some(Scenario::Corridor);
        let open = [3.0; 3];
        let mut t = Vec::new();
        run(&mut t, 10, 0.3, 0.0, 3.0, open, c); // S 0..10
        run(&mut t, 8, 0.3, 0.3, 0.8, [2.0, 0.8, 2.0], c); // OL 10..18 (κ = 1)
        run(&mut t, 10, 0.3, -0.3, 3.0, open, c); // R 18..28
        run(&mut t, 30, 0.0, 0.6, 0.5, [0.5; 3], c); // DE: 30 × 0.06 rad = 1.8 rad
        run(&mut t, 6, 0.3, 0.01, 3.0, open, c); // S (|ω| < 0.04)
        run(&mut t, 5, 0.0, 0.5, 0.5, [0.5; 3], c); // OL: blocked, 0.25 rad only
        run(&mut t, 6, 0.3, -0.03, 3.0, open, c); // S (|κ| = 0.1 < 0.15)
        run(&mut t, 6, 0.3, 0.0, 3.0, open, Some(Scenario::Open)); // S, another scenario
        run(&mut t, 4, 0.3, 0.0, 3.0, open, Some(Scenario::Open)); // … joins: S of 10
        let demo = DemoTicks {
            recording: 0,
            demo: 7,
            ticks: t,
        };
        let rule = LabelRule::default();
        let segs = rule.segments(&demo, TraceSpec::default());
        assert_eq!(
            spans(&segs),
            vec![
                (Context::S, 0, 10, c),
                (Context::OL, 10, 8, c),
                (Context::R, 18, 10, c),
                (Context::DE, 28, 30, c),
                (Context::S, 58, 6, c),
                (Context::OL, 64, 5, c),
                (Context::S, 69, 6, c),
                (Context::S, 75, 10, Some(Scenario::Open)),
            ]
        );
        // The trace: (1/rc, θc, κ) of the first ≤ 20 ticks.
        assert_eq!(segs[1].trace.len(), 8 * 3);
        assert_eq!(&segs[1].trace[..3], &[1.0 / 0.8, 0.1, 0.3 / 0.3]);
        assert_eq!(segs[3].trace.len(), MAX_TRACE * 3);
        assert_eq!(&segs[3].trace[..3], &[2.0, 0.1, 4.0]);
        assert!((segs[1].start_t_s - 1.0).abs() < 1e-12);
        // With β: four values an element, β third.
        let with_beta = rule.segments(
            &demo,
            TraceSpec {
                alpha: false,
                beta: true,
            },
        );
        assert_eq!(spans(&with_beta), spans(&segs));
        assert_eq!(&with_beta[1].trace[..4], &[1.0 / 0.8, 0.1, -0.05, 1.0]);
        // With α and β: five values, α after θc; the names match and name the spec back.
        let spec = TraceSpec {
            alpha: true,
            beta: true,
        };
        let with_both = rule.segments(&demo, spec);
        assert_eq!(spans(&with_both), spans(&segs));
        assert_eq!(&with_both[1].trace[..5], &[1.0 / 0.8, 0.1, 0.2, -0.05, 1.0]);
        let names = trace_features(spec);
        assert_eq!(names[2], "alpha_rad");
        assert_eq!(TraceSpec::of_features(&names), Some(spec));
        assert_eq!(TraceSpec::of_features(&names[1..]), None);
        // A tick whose α is missing is in no segment of an α trace only.
        let mut no_alpha = demo.clone();
        for t in &mut no_alpha.ticks {
            t.alpha_rad = f64::NAN;
        }
        assert!(rule.segments(&no_alpha, spec).is_empty());
        assert_eq!(
            spans(&rule.segments(&no_alpha, TraceSpec::default())),
            spans(&segs)
        );

        // Short runs between equal labels are dropped, not merged; a one-side-open
        // 180° turn in place is OL; a time gap and a NaN end a run.
        let mut t = Vec::new();
        run(&mut t, 6, 0.3, 0.0, 3.0, open, None); // S 0..6
        run(&mut t, 2, 0.3, 0.3, 3.0, open, None); // L, dropped
        run(&mut t, 6, 0.3, 0.0, 3.0, open, None); // S 8..14
        run(&mut t, 30, 0.0, -0.6, 0.5, [2.0, 0.5, 0.5], None); // OR 14..44, not DE
        run(&mut t, 24, 0.3, 0.0, 3.0, open, None); // S 44..68, cut by a gap and a NaN
        for k in 50..t.len() {
            t[k].t_s += 0.5;
        }
        t[62].theta_c_rad = f64::NAN;
        let demo = DemoTicks {
            recording: 1,
            demo: 0,
            ticks: t,
        };
        assert_eq!(
            spans(&rule.segments(&demo, TraceSpec::default())),
            vec![
                (Context::S, 0, 6, None),
                (Context::S, 8, 6, None),
                (Context::OR, 14, 30, None),
                (Context::S, 44, 6, None),
                (Context::S, 50, 12, None),
                (Context::S, 63, 5, None),
            ]
        );
    }

    fn random_refs(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> Vec<(Context, Vec<f64>)> {
        (0..n)
            .map(|i| {
                let len = rng.random_range(5..=MAX_TRACE);
                let trace = (0..len * dim)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                (Context::ALL[i % Context::COUNT], trace)
            })
            .collect()
    }

    /// A query that is a copy of the start of a reference finds that very reference, at
    /// every prefix length, by both methods.
    #[test]
    fn a_copied_reference_prefix_matches_its_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let dim = 3;
        let refs = random_refs(&mut rng, 12, dim);
        let view: Vec<(Context, &[f64])> = refs.iter().map(|(c, t)| (*c, t.as_slice())).collect();
        let params = MatchParams {
            epsilon_std_fraction: 0.05,
            delta_ticks: 5,
        };
        let mut m = Matcher::new(&view, dim, &params);
        for (r, (_, trace)) in refs.iter().enumerate() {
            let len = trace.len() / dim;
            for k in 1..=len {
                let got = m.match_prefixes(&trace[..k * dim]);
                assert_eq!(got.len(), k);
                assert_eq!(
                    got[k - 1],
                    Nearest { dtw: r, lcss: r },
                    "reference {r}, prefix {k}"
                );
            }
        }
    }

    /// Naive scale, full-matrix DTW (minimum over the last row) and memo-free LCSS table,
    /// the same decision rules: the "add one more" counts computed independently.
    fn brute_force_cv(
        traces: &[(Context, Vec<f64>)],
        dim: usize,
        eps: f64,
        delta: usize,
    ) -> (Vec<[usize; 6]>, Vec<[usize; 6]>) {
        let mut dtw_ok = vec![[0usize; 6]; MAX_TRACE];
        let mut lcss_ok = vec![[0usize; 6]; MAX_TRACE];
        for q in 0..traces.len() {
            let others: Vec<&(Context, Vec<f64>)> = traces
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != q)
                .map(|p| p.1)
                .collect();
            let elems: Vec<&[f64]> = others.iter().flat_map(|o| o.1.chunks(dim)).collect();
            let mut mean = vec![0.0; dim];
            let mut std = vec![0.0; dim];
            for k in 0..dim {
                mean[k] = elems.iter().map(|e| e[k]).sum::<f64>() / elems.len() as f64;
                let var = elems.iter().map(|e| (e[k] - mean[k]).powi(2)).sum::<f64>()
                    / elems.len() as f64;
                std[k] = if var.sqrt() < 1e-12 { 1.0 } else { var.sqrt() };
            }
            let z = |t: &[f64]| -> Vec<Vec<f64>> {
                t.chunks(dim)
                    .map(|e| (0..dim).map(|k| (e[k] - mean[k]) / std[k]).collect())
                    .collect()
            };
            let refs: Vec<Vec<Vec<f64>>> = others.iter().map(|o| z(&o.1)).collect();
            let query = z(&traces[q].1);
            let truth = traces[q].0;
            for k in 1..=MAX_TRACE {
                let qk = &query[..k.min(query.len())];
                let n = qk.len();
                let mut dists = Vec::new();
                let mut sims = Vec::new();
                for r in &refs {
                    let m = r.len();
                    let mut d = vec![vec![f64::INFINITY; m + 1]; n + 1];
                    d[0][0] = 0.0;
                    let mut l = vec![vec![0usize; m + 1]; n + 1];
                    for i in 1..=n {
                        for j in 1..=m {
                            let c: f64 = (0..dim)
                                .map(|x| (qk[i - 1][x] - r[j - 1][x]).powi(2))
                                .sum::<f64>()
                                .sqrt();
                            d[i][j] = c + d[i - 1][j - 1].min(d[i - 1][j]).min(d[i][j - 1]);
                            let close = i.abs_diff(j) <= delta
                                && (0..dim).all(|x| (qk[i - 1][x] - r[j - 1][x]).abs() <= eps);
                            l[i][j] = if close {
                                l[i - 1][j - 1] + 1
                            } else {
                                l[i - 1][j].max(l[i][j - 1])
                            };
                        }
                    }
                    dists.push(d[n][1..].iter().copied().fold(f64::INFINITY, f64::min));
                    sims.push(l[n][m] as f64 / n.min(m) as f64);
                }
                let mut best_d = 0;
                for r in 0..refs.len() {
                    if dists[r] < dists[best_d] {
                        best_d = r;
                    }
                }
                let top = sims.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let mut votes = [0usize; 6];
                for r in 0..refs.len() {
                    if sims[r] == top {
                        votes[others[r].0 as usize] += 1;
                    }
                }
                let best_label = (0..6).rev().max_by_key(|&c| votes[c]).unwrap();
                dtw_ok[k - 1][truth as usize] += usize::from(others[best_d].0 == truth);
                lcss_ok[k - 1][truth as usize] += usize::from(best_label == truth as usize);
            }
        }
        (dtw_ok, lcss_ok)
    }

    /// Context c's traces: level c·spacing in 1/rc, −c in θc, a ramp in κ whose sign
    /// alternates with c, plus noise σ; lengths 5..=20.
    fn synthetic_set(
        rng: &mut ChaCha8Rng,
        per_context: usize,
        spacing: f64,
        sigma: f64,
    ) -> Vec<(Context, Vec<f64>)> {
        let mut out = Vec::new();
        for (ci, &c) in Context::ALL.iter().enumerate() {
            for _ in 0..per_context {
                let len = rng.random_range(5..=MAX_TRACE);
                let mut t = Vec::new();
                for i in 0..len {
                    let sign = if ci % 2 == 0 { 1.0 } else { -1.0 };
                    t.push(ci as f64 * spacing + sigma * rng.random_range(-1.0..1.0));
                    t.push(-(ci as f64) * spacing + sigma * rng.random_range(-1.0..1.0));
                    t.push(sign * 0.1 * i as f64 + sigma * rng.random_range(-1.0..1.0));
                }
                out.push((c, t));
            }
        }
        out
    }

    /// On clearly distinct contexts the "add one more" CV reaches accuracy 1 at length 20
    /// with both methods; on a noisy set its per-length counts equal the brute force's.
    #[test]
    fn add_one_more_cv_is_perfect_on_distinct_contexts_and_equals_brute_force() {
        let params = MatchParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let distinct = synthetic_set(&mut rng, 4, 1.0, 0.05);
        let view: Vec<(Context, &[f64])> =
            distinct.iter().map(|(c, t)| (*c, t.as_slice())).collect();
        let cv = add_one_more_cv(&view, 3, &params).unwrap();
        assert_eq!(cv.queries(), 24);
        assert_eq!(cv.queries_per_context, [4; 6]);
        assert_eq!(cv.accuracy(Method::Dtw, 20), 1.0);
        assert_eq!(cv.accuracy(Method::Lcss, 20), 1.0);
        for c in 0..6 {
            assert_eq!(cv.dtw_confusion[c][c], 4);
            assert_eq!(cv.lcss_confusion[c][c], 4);
        }
        let (d, l) = brute_force_cv(
            &distinct,
            3,
            params.epsilon_std_fraction,
            params.delta_ticks,
        );
        assert_eq!(cv.dtw_correct, d);
        assert_eq!(cv.lcss_correct, l);

        let noisy = synthetic_set(&mut rng, 5, 0.3, 0.6);
        let view: Vec<(Context, &[f64])> = noisy.iter().map(|(c, t)| (*c, t.as_slice())).collect();
        let cv = add_one_more_cv(&view, 3, &params).unwrap();
        let (d, l) = brute_force_cv(&noisy, 3, params.epsilon_std_fraction, params.delta_ticks);
        assert_eq!(cv.dtw_correct, d);
        assert_eq!(cv.lcss_correct, l);
        // The noisy set is not trivially separable (else the comparison proves little).
        assert!(cv.accuracy(Method::Dtw, 1) < 0.9 && cv.accuracy(Method::Lcss, 1) < 0.9);
        // The confusion at 20 holds every query once, its diagonal the length-20 count.
        for (conf, ok) in [(&cv.dtw_confusion, &d), (&cv.lcss_confusion, &l)] {
            assert_eq!(conf.iter().flatten().sum::<usize>(), 30);
            for c in 0..6 {
                assert_eq!(conf[c][c], ok[MAX_TRACE - 1][c]);
            }
        }
        assert_eq!(
            add_one_more_cv(&view[..1], 3, &params).unwrap_err(),
            ContextError::TooFewSegments(1)
        );
    }

    fn sample_file() -> ContextSetFile {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let segments = random_refs(&mut rng, 8, 4)
            .into_iter()
            .enumerate()
            .map(|(i, (label, trace))| Segment {
                label,
                scenario: Some(Scenario::Corridor),
                recording: i % 2,
                demo: i,
                start_tick: 3 * i,
                start_t_s: 0.3 * i as f64,
                ticks: trace.len() / 4 + i,
                trace,
            })
            .collect();
        ContextSetFile::new(
            Some(Scenario::Corridor),
            TraceSpec::for_scenario(Some(Scenario::Corridor), false),
            LabelRule::default(),
            MatchParams::default(),
            vec!["a.csv".into(), "b.csv".into()],
            segments,
        )
    }

    /// The file round-trips (and matches as before); corrupted ones are refused naming the
    /// key and the reason.
    #[test]
    fn context_set_file_round_trips_and_refuses_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.json");
        let file = sample_file();
        assert_eq!(
            file.features,
            trace_features(TraceSpec {
                alpha: false,
                beta: true
            })
        );
        file.save(&path).unwrap();
        let back = ContextSetFile::load(&path).unwrap();
        assert_eq!(back.references.len(), 8);
        for (a, b) in back.references.iter().zip(&file.references) {
            assert_eq!(a.label, b.label);
            for (x, y) in a.trace.iter().zip(&b.trace) {
                assert!((x - y).abs() <= 1e-15 * y.abs().max(1.0));
            }
        }
        let q = &file.references[2].trace[..3 * 4];
        assert_eq!(
            back.matcher().match_prefixes(q),
            file.matcher().match_prefixes(q)
        );

        let text = std::fs::read_to_string(&path).unwrap();
        let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let refused = |v: &serde_json::Value| {
            std::fs::write(&path, serde_json::to_string(v).unwrap()).unwrap();
            ContextSetFile::load(&path).unwrap_err().to_string()
        };
        let name = path.display().to_string();
        let mut bad = json.clone();
        bad["references"][1]["label"] = "XX".into();
        let e = refused(&bad);
        assert!(
            e.starts_with(&format!(
                "{name}: references[1].label: unknown variant `XX`"
            )),
            "{e}"
        );
        let mut bad = json.clone();
        bad["references"][0]["trace"].as_array_mut().unwrap().pop();
        let e = refused(&bad);
        assert!(
            e.contains("references[0].trace: ")
                && e.contains("not a whole number of 4-value elements"),
            "{e}"
        );
        let mut bad = json.clone();
        bad["features"][2] = "gamma_rad".into();
        assert!(
            refused(&bad).contains("features: [\"inv_dc_per_m\", \"theta_c_rad\", \"gamma_rad\"")
        );
        let mut bad = json.clone();
        bad["scale"]["std"][1] = 0.0.into();
        assert!(refused(&bad).ends_with("scale.std[1]: 0 is not positive"));
        let mut bad = json.clone();
        bad["references"][3]["trace"][0] = 1e3.into();
        assert!(
            refused(&bad).contains("scale.mean[0]: "),
            "the stored scale no longer fits"
        );
        let mut bad = json.clone();
        bad["references"][4]["scenario"] = "open".into();
        assert!(refused(&bad)
            .contains("references[4].scenario: Some(Open) in a set of scenario Some(Corridor)"));
        json["kind"] = "scenario_classifier".into();
        assert!(refused(&json).contains("kind: \"scenario_classifier\" is not supported"));
    }

    /// The run time's nearest reference is the one of least open-end DTW distance, computed
    /// here independently as the least full DTW over every prefix of each standardised
    /// reference (ties to the first), for queries of 1 to 8 elements.
    #[test]
    fn nearest_dtw_equals_brute_force_over_reference_prefixes() {
        let file = sample_file();
        let mut matcher = file.matcher();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let z = |raw: &[f64]| -> Vec<f64> {
            raw.iter()
                .enumerate()
                .map(|(i, x)| (x - file.scale.mean[i % 4]) / file.scale.std[i % 4])
                .collect()
        };
        let mut dtw = Dtw::default();
        for n in 1..=8 {
            let query: Vec<f64> = (0..4 * n).map(|_| rng.random_range(-1.0..2.0)).collect();
            let qz = z(&query);
            let mut best = (usize::MAX, f64::INFINITY);
            for (r, reference) in file.references.iter().enumerate() {
                let rz = z(&reference.trace);
                for j in 1..=rz.len() / 4 {
                    let d = dtw.distance(&qz, &rz[..4 * j], 4);
                    if d < best.1 - 1e-12 {
                        best = (r, d);
                    }
                }
            }
            assert_eq!(matcher.nearest_dtw(&query), Some(best.0), "query of {n}");
        }
        assert_eq!(matcher.nearest_dtw(&[]), None);
    }

    fn constant_rnn(context: Context, kappa: f64, inputs: usize) -> ContextRnn {
        ContextRnn {
            context,
            segments: 3,
            samples: 10,
            test_mse: Some(0.0),
            test_nmse: Some(0.0),
            note: None,
            net: Some(
                Elman::new(
                    &vec![0.0; inputs + 2],
                    &[0.0, 0.0],
                    vec![0.0; inputs],
                    vec![1.0; inputs],
                    vec![kappa],
                    vec![1.0],
                    RNN_WINDOW,
                )
                .unwrap(),
            ),
        }
    }

    /// Networks enter the file with their context's input range, of the whole element or
    /// of the perceived part; a file whose networks do not fit its set is refused naming
    /// the network and the reason; `AnyModel` loads the set as a behavior model.
    #[test]
    fn context_networks_are_kept_checked_and_loaded() {
        let file = sample_file();
        let labels: Vec<Context> = file.references.iter().map(|r| r.label).collect();
        let (a, b) = (
            labels[0],
            *labels.iter().find(|&&l| l != labels[0]).unwrap(),
        );
        let set = file
            .clone()
            .with_networks(&[constant_rnn(a, 0.5, 4), constant_rnn(b, -0.5, 3)])
            .unwrap();
        assert_eq!(set.networks.len(), 2);
        assert_eq!(
            set.networks[1].network.input_features,
            trace_features(TraceSpec {
                alpha: false,
                beta: true
            })[..3]
        );
        let range = set.networks[0].network.input_range.as_ref().unwrap();
        let of_a: Vec<f64> = set
            .references
            .iter()
            .filter(|r| r.label == a)
            .flat_map(|r| r.trace.chunks_exact(4).map(|e| e[0]))
            .collect();
        assert_eq!(
            range.min[0],
            of_a.iter().copied().fold(f64::INFINITY, f64::min)
        );
        assert_eq!(
            range.max[0],
            of_a.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        );
        assert!(set.networks.iter().all(|n| n.network.to_elman().is_ok()));
        // The run-time matcher holds only the references of contexts with a network.
        let with_net = labels.iter().filter(|&&l| l == a || l == b).count();
        assert_eq!(set.driving_matcher().len(), with_net);

        let without_a = ContextSetFile::new(
            file.scenario,
            TraceSpec::of_features(&file.features).unwrap(),
            file.rule,
            file.matching,
            file.recordings.clone(),
            file.references
                .iter()
                .filter(|r| r.label != a)
                .cloned()
                .collect(),
        );
        let e = without_a
            .with_networks(&[constant_rnn(a, 0.0, 4)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no reference of the context"), "{e}");
        let e = file
            .clone()
            .with_networks(&[constant_rnn(a, 0.0, 4), constant_rnn(a, 1.0, 4)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("networks[1] ({a}): a second network")),
            "{e}"
        );
        let mut bad = set.clone();
        bad.networks[0].network.input_features[1] = "alpha_rad".into();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("networks[0]") && e.contains("reads"), "{e}");
        let mut bad = set.clone();
        bad.run_trace_ticks = 0;
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("run_trace_ticks: 0"));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.json");
        set.save(&path).unwrap();
        match crate::learn::model::AnyModel::load(&path).unwrap() {
            crate::learn::model::AnyModel::ContextSet(back) => assert_eq!(back.networks.len(), 2),
            other => panic!("loaded as {other:?}"),
        }
    }
}
