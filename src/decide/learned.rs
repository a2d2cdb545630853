//! The learned visual behaviors (SPEC §6, thesis §7.1): corridor following, obstacle
//! avoidance and homing, each a map from two visual features to the rotational command,
//! learned from demonstrations.
//!
//! Representation, told apart by the model file's `kind` (`learn::behavior`), u = ω or κ as
//! the file names it:
//! - the stable dynamical system over the triplet x = (u, f₁, f₂): each tick the behavior
//!   integrates the u row from the command actually executed last tick,
//!   u ← u + dt·u̇(u, f₁, f₂), so the closed loop follows the learned dynamics toward the
//!   attractor (0, 0, 0);
//! - the feedforward network: u = net(f₁, …, f_n), a static map of this tick's features,
//!   each clamped to the range it had in training (a network extrapolates arbitrarily);
//! - the Elman network: u = net(the last L ticks' features), the features clamped as for
//!   the feedforward one and kept in a fixed ring ([`ElmanWindow`]) that every fresh tick
//!   feeds, whether the behavior drives or not ([`LearnedBehavior::observe`]), so the
//!   window is the perceptual trace of the last L ticks as in training. It is emptied when
//!   the features go missing or stale ([`LearnedBehavior::reset`]); until it fills, the
//!   window is shorter, as at the start of a demonstration stretch;
//! - the instance-based learner (thesis §7.2.1, `learn::instance`): u = the
//!   distance-weighted mean of the outputs of the k training instances nearest to this
//!   tick's features (weighted Manhattan distance), after keeping the largest cluster of
//!   their outputs; the monolithic behavior of a `kind = "monolithic"` set.
//!
//! - context matching (thesis §5.2, `learn::context`; the model file a `context_set` with
//!   its networks): every tick completes the last tick's trace element (1/rc, θc, [β,] κ)
//!   with the curvature κ of the command executed on it, as the recordings pair a tick's
//!   features with the command sent on it; the last `run_trace_ticks` elements are matched
//!   to the nearest labelled reference by open-end DTW, and that context's Elman network
//!   predicts κ from the last elements. Every context's window takes every element, so the
//!   network of a newly matched context has its history. A missing feature empties the
//!   trace; until an element is complete the behavior proposes to stand still.
//!
//! κ is turned into ω = κ·v with the behavior's speed.
//!
//! Speed: corridor following drives at its configured cruise speed; obstacle avoidance and
//! homing scale v_max by their learned speed laws (v/v_max = clamp(a·s + b, 0, 1) of dc and
//! ρg). Homing is applicable only while both markers are seen, and once ρg is below the
//! distance at which its demonstrations came to rest it has arrived and stands still.

use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::learn::ann::{Ann, Elman, ElmanWindow};
use crate::learn::behavior::{CommandVariable, SpeedLaw};
use crate::learn::context::{Context as TraceContext, LabelRule, Matcher, MAX_DIM};
use crate::learn::instance::{InstanceModel, Neighbours};
use crate::learn::model::{AnyModel, InputRange};
use crate::learn::seds::SedsEvaluator;
use crate::model_file::VersionedModel;
use crate::perception::features::{catalog::PC, Feature, FeatureVector};
use crate::perception::pca::Pca;
use crate::task::Task;

/// What one behavior proposes this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Proposal {
    pub v_m_s: f64,
    pub w_rad_s: f64,
}

/// Most features a behavior network reads (the size of its stack input buffer).
pub const MAX_NETWORK_INPUTS: usize = 20;
/// Most features an instance-based behavior reads (the thesis's wrapper stops at 20).
pub const MAX_INSTANCE_INPUTS: usize = 20;

/// The learned map of one behavior, with its scratch.
#[derive(Debug, Clone)]
enum Map {
    Ds {
        ds: SedsEvaluator,
        inputs: [Feature; 2],
        state: [f64; 3],
        rate: [f64; 3],
    },
    Network {
        ann: Ann,
        inputs: Vec<Feature>,
        /// Per input the training range the features are clamped to (±∞ when the file
        /// has none).
        lo: Vec<f64>,
        hi: Vec<f64>,
    },
    Recurrent {
        net: Elman,
        window: ElmanWindow,
        inputs: Vec<Feature>,
        lo: Vec<f64>,
        hi: Vec<f64>,
    },
    Instance {
        model: InstanceModel,
        inputs: Vec<Feature>,
        neighbours: Box<Neighbours>,
    },
    Context(Box<ContextMap>),
}

/// The run-time context matching of one behavior (see the module doc).
#[derive(Debug, Clone)]
struct ContextMap {
    matcher: Matcher,
    /// By context index ([`TraceContext::ALL`]): its network with its window of elements.
    networks: [Option<ContextNet>; TraceContext::COUNT],
    /// The perceived dimensions of an element; κ, the last dimension, is the command's.
    perceived: Vec<Feature>,
    /// The last ≤ `run_trace` complete elements, oldest first (`perceived.len() + 1` values
    /// each).
    trace: Vec<f64>,
    run_trace: usize,
    /// Last tick's perceived values, waiting for the command executed on it.
    pending: Option<[f64; MAX_DIM]>,
    rule: LabelRule,
    /// The context the last proposal matched.
    matched: Option<TraceContext>,
}

#[derive(Debug, Clone)]
struct ContextNet {
    net: Elman,
    window: ElmanWindow,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl ContextMap {
    fn dim(&self) -> usize {
        self.perceived.len() + 1
    }

    fn reset(&mut self) {
        self.trace.clear();
        self.pending = None;
        self.matched = None;
        for n in self.networks.iter_mut().flatten() {
            n.window.reset();
        }
    }

    /// Completes last tick's element with the command executed on it, and keeps this
    /// tick's perceived values for the next; a missing feature forgets the trace. Allocates
    /// nothing (the trace's capacity is reserved at load).
    fn record(&mut self, f: &FeatureVector, last: Proposal) {
        let dim = self.dim();
        if let Some(mut element) = self.pending.take() {
            element[dim - 1] = self.rule.kappa_per_m(last.v_m_s, last.w_rad_s);
            let element = &element[..dim];
            if self.trace.len() == self.run_trace * dim {
                self.trace.copy_within(dim.., 0);
                self.trace.truncate(self.trace.len() - dim);
            }
            self.trace.extend_from_slice(element);
            for n in self.networks.iter_mut().flatten() {
                // A network reads the whole element or all of it but κ (its range's width).
                let width = n.lo.len();
                let mut x = [0.0; MAX_DIM];
                for k in 0..width {
                    x[k] = element[k].clamp(n.lo[k], n.hi[k]);
                }
                // The width was checked at load.
                let _ = n.window.push(&x[..width]);
            }
        }
        let mut next = [0.0; MAX_DIM];
        for (k, &feature) in self.perceived.iter().enumerate() {
            next[k] = f.get(feature);
        }
        if next[..dim - 1].iter().all(|x| x.is_finite()) {
            self.pending = Some(next);
        } else {
            self.reset();
        }
    }

    /// κ of the matched context's network after the trace; NaN before the first complete
    /// element.
    fn predict(&mut self) -> f64 {
        let Some(reference) = self.matcher.nearest_dtw(&self.trace) else {
            self.matched = None;
            return f64::NAN;
        };
        let context = self.matcher.label(reference);
        self.matched = Some(context);
        let mut out = [0.0];
        match &self.networks[context as usize] {
            Some(n) if n.window.predict(&n.net, &mut out).is_ok() => out[0],
            // The matcher holds only contexts with a network, whose windows take every
            // element: a bug if this is reached; stand still.
            _ => f64::NAN,
        }
    }
}

/// A learned behavior with its model and scratch.
#[derive(Debug, Clone)]
pub struct LearnedBehavior {
    pub kind: Task,
    command: CommandVariable,
    map: Map,
    speed: Option<SpeedLaw>,
    speed_input: Option<Feature>,
    cruise_v_m_s: f64,
    v_max_m_s: f64,
    w_max_rad_s: f64,
    /// The PCA whose components (`pc_` features) a network on principal components reads,
    /// with how many it needs projected (the largest index read).
    pca: Option<(Pca, usize)>,
}

impl LearnedBehavior {
    /// Loads the model (and speed law) and resolves the feature names; every mismatch is
    /// refused with the file and the reason.
    pub fn load(
        kind: Task,
        model: &Path,
        speed_model: Option<&Path>,
        cruise_v_m_s: f64,
        v_max_m_s: f64,
        w_max_rad_s: f64,
    ) -> Result<Self> {
        let file = AnyModel::load(model)
            .with_context(|| format!("behavior {} model {}", kind.name(), model.display()))?;
        let catalog_feature = |name: &str| {
            Feature::from_name(name).with_context(|| {
                format!(
                    "{}: input {name:?} is not a catalog feature (`omnipilot features --list`)",
                    model.display()
                )
            })
        };
        // Only a feedforward network names the PCA its components come from.
        let feature = |name: &str| {
            let f = catalog_feature(name)?;
            if f.is_component() {
                bail!(
                    "{}: input {name:?} is a principal component; only a feedforward network \
                     (with its pca file) reads components",
                    model.display()
                );
            }
            Ok(f)
        };
        let mut pca = None;
        let command_of = |name: &str| {
            CommandVariable::from_state_name(name).with_context(|| {
                format!(
                    "{}: the command must be omega_rad_s or kappa_per_m, not {name:?}",
                    model.display()
                )
            })
        };
        let (command, map) = match file {
            AnyModel::Seds(file) => {
                if file.state_features.len() != 3 {
                    bail!(
                        "{}: a behavior model has the triplet (u, f1, f2) as its state; this one has {:?}",
                        model.display(),
                        file.state_features
                    );
                }
                if file.attractor.iter().any(|a| a.abs() > 1e-12) {
                    bail!(
                        "{}: a behavior's attractor is the origin; this model's is {:?}",
                        model.display(),
                        file.attractor
                    );
                }
                let map = Map::Ds {
                    inputs: [
                        feature(&file.state_features[1])?,
                        feature(&file.state_features[2])?,
                    ],
                    ds: file.to_seds()?.evaluator()?,
                    state: [0.0; 3],
                    rate: [0.0; 3],
                };
                (command_of(&file.state_features[0])?, map)
            }
            AnyModel::Ann(file) => {
                let (lo, hi) = network_io(
                    model,
                    &file.input_features,
                    &file.output_features,
                    file.input_range.as_ref(),
                )?;
                let inputs: Vec<Feature> = file
                    .input_features
                    .iter()
                    .map(|n| catalog_feature(n))
                    .collect::<Result<_>>()?;
                let reads_components = inputs.iter().any(|f| f.is_component());
                match (&file.pca, reads_components) {
                    (None, true) => bail!(
                        "{}: the inputs name pc_ components but the file names no pca model",
                        model.display()
                    ),
                    (Some(p), false) => bail!(
                        "{}: pca = {p:?}, but no input is a pc_ component",
                        model.display()
                    ),
                    _ => {}
                }
                if let Some(name) = &file.pca {
                    let path = model.parent().unwrap_or(Path::new(".")).join(name);
                    let loaded = Pca::load(&path).with_context(|| {
                        format!("{}: its pca {}", model.display(), path.display())
                    })?;
                    let k = inputs
                        .iter()
                        .filter_map(|f| PC.iter().position(|c| c == f))
                        .max()
                        .map_or(0, |i| i + 1);
                    if k > loaded.n_components() {
                        bail!(
                            "{}: reads pc_{k:02} but its pca {} holds {} components",
                            model.display(),
                            path.display(),
                            loaded.n_components()
                        );
                    }
                    pca = Some((loaded, k));
                }
                let map = Map::Network {
                    lo,
                    hi,
                    inputs,
                    ann: file.to_ann()?,
                };
                (command_of(&file.output_features[0])?, map)
            }
            AnyModel::Elman(file) => {
                let (lo, hi) = network_io(
                    model,
                    &file.input_features,
                    &file.output_features,
                    file.input_range.as_ref(),
                )?;
                let net = file.to_elman()?;
                let map = Map::Recurrent {
                    lo,
                    hi,
                    inputs: file
                        .input_features
                        .iter()
                        .map(|n| feature(n))
                        .collect::<Result<_>>()?,
                    window: ElmanWindow::new(&net),
                    net,
                };
                (command_of(&file.output_features[0])?, map)
            }
            AnyModel::Instance(file) => {
                if file.input_features.len() > MAX_INSTANCE_INPUTS {
                    bail!(
                        "{}: an instance-based behavior reads at most {MAX_INSTANCE_INPUTS} features; this one has {}",
                        model.display(),
                        file.input_features.len()
                    );
                }
                let map = Map::Instance {
                    inputs: file
                        .input_features
                        .iter()
                        .map(|n| feature(n))
                        .collect::<Result<_>>()?,
                    model: file.to_model()?,
                    neighbours: Box::default(),
                };
                (command_of(&file.output_features[0])?, map)
            }
            AnyModel::ContextSet(file) => {
                if file.networks.is_empty() {
                    bail!(
                        "{}: a context set without context networks cannot drive (train it \
                         again with `omnipilot train context`, which now writes them)",
                        model.display()
                    );
                }
                // The file's checks bound the trace to MAX_DIM dimensions.
                let dim = file.dim();
                let perceived = file.features[..dim - 1]
                    .iter()
                    .map(|n| feature(n))
                    .collect::<Result<Vec<_>>>()?;
                let mut networks: [Option<ContextNet>; TraceContext::COUNT] = Default::default();
                for stored in &file.networks {
                    let n = &stored.network;
                    let (lo, hi) = network_io(
                        model,
                        &n.input_features,
                        &n.output_features,
                        n.input_range.as_ref(),
                    )?;
                    let net = n.to_elman().with_context(|| {
                        format!("{}: the {} network", model.display(), stored.context)
                    })?;
                    networks[stored.context as usize] = Some(ContextNet {
                        window: ElmanWindow::new(&net),
                        net,
                        lo,
                        hi,
                    });
                }
                let map = Map::Context(Box::new(ContextMap {
                    matcher: file.driving_matcher(),
                    networks,
                    perceived,
                    trace: Vec::with_capacity(file.run_trace_ticks * dim),
                    run_trace: file.run_trace_ticks,
                    pending: None,
                    rule: file.rule,
                    matched: None,
                }));
                (CommandVariable::Curvature, map)
            }
        };
        let speed = speed_model.map(SpeedLaw::load).transpose()?;
        let speed_input = speed.as_ref().map(|s| feature(&s.input)).transpose()?;
        Ok(Self {
            kind,
            command,
            map,
            speed,
            speed_input,
            cruise_v_m_s,
            v_max_m_s,
            w_max_rad_s,
            pca,
        })
    }

    /// The PCA the pipeline must project every frame onto for this behavior, and how many
    /// components (`None` unless it is a network on principal components).
    pub fn pca(&self) -> Option<(&Pca, usize)> {
        self.pca.as_ref().map(|(p, k)| (p, *k))
    }

    /// Whether the behavior can act on these features (homing needs the markers).
    pub fn applicable(&self, f: &FeatureVector) -> bool {
        self.kind != Task::Homing || f.get(Feature::MarkersVisible) == 1.0
    }

    /// Records this tick's features without proposing (a recurrent network's window, a
    /// context trace; the other maps keep no history): the controller calls it for every behavior it does not
    /// consult on a tick with fresh features, with the command executed last tick (a
    /// context trace's κ). Allocates nothing.
    pub fn observe(&mut self, f: &FeatureVector, last: Proposal) {
        match &mut self.map {
            Map::Recurrent {
                window,
                inputs,
                lo,
                hi,
                ..
            } => {
                push_features(window, inputs, lo, hi, f);
            }
            Map::Context(c) => c.record(f, last),
            _ => {}
        }
    }

    /// Forgets the history (a recurrent network's window, a context trace), for a gap in
    /// the features.
    pub fn reset(&mut self) {
        match &mut self.map {
            Map::Recurrent { window, .. } => window.reset(),
            Map::Context(c) => c.reset(),
            _ => {}
        }
    }

    /// The context a context-matching behavior matched on its last proposal (`None` for
    /// the other maps, and before a trace element is complete); the controller reads it
    /// only on a tick the behavior drove.
    pub fn matched_context(&self) -> Option<TraceContext> {
        match &self.map {
            Map::Context(c) => c.matched,
            _ => None,
        }
    }

    /// The window length of a recurrent behavior (`None` for the others).
    pub fn sequence_length(&self) -> Option<usize> {
        match &self.map {
            Map::Recurrent { net, .. } => Some(net.sequence_length()),
            _ => None,
        }
    }

    /// The behavior's command for features `f`, given the command executed last tick and
    /// the control period; a recurrent behavior also records `f` (as [`Self::observe`]).
    /// Allocates nothing.
    pub fn propose(&mut self, f: &FeatureVector, last: Proposal, dt_s: f64) -> Proposal {
        let recorded = match &mut self.map {
            Map::Recurrent {
                window,
                inputs,
                lo,
                hi,
                ..
            } => push_features(window, inputs, lo, hi, f),
            Map::Context(c) => {
                c.record(f, last);
                true
            }
            _ => true,
        };
        let v = match (&self.speed, self.speed_input) {
            (Some(law), Some(input)) if law.arrived(f.get(input)) => return Proposal::default(),
            (Some(law), Some(input)) => self.v_max_m_s * law.fraction(f.get(input)),
            _ => self.cruise_v_m_s,
        };
        let u_last = match self.command {
            CommandVariable::Omega => last.w_rad_s,
            CommandVariable::Curvature if last.v_m_s.abs() > 0.05 => last.w_rad_s / last.v_m_s,
            CommandVariable::Curvature => 0.0,
        };
        let u = match &mut self.map {
            Map::Ds {
                ds,
                inputs,
                state,
                rate,
            } => {
                *state = [u_last, f.get(inputs[0]), f.get(inputs[1])];
                ds.velocity(state, rate);
                u_last + dt_s * rate[0]
            }
            Map::Network {
                ann,
                inputs,
                lo,
                hi,
            } => {
                let mut x = [0.0; MAX_NETWORK_INPUTS];
                for (i, &feature) in inputs.iter().enumerate() {
                    // NaN stays NaN (and the proposal becomes standing still).
                    x[i] = f.get(feature).clamp(lo[i], hi[i]);
                }
                let mut out = [0.0];
                match ann.predict(&x[..inputs.len()], &mut out) {
                    Ok(()) => out[0],
                    // The shapes were checked at load; a failure here is a bug, and the
                    // behavior then holds the last command.
                    Err(_) => u_last,
                }
            }
            Map::Instance {
                model,
                inputs,
                neighbours,
            } => {
                let mut q = [0.0; MAX_INSTANCE_INPUTS];
                for (i, &feature) in inputs.iter().enumerate() {
                    q[i] = f.get(feature);
                }
                // NaN for a missing feature (the proposal becomes standing still).
                model.predict(&q[..inputs.len()], neighbours)
            }
            // A missing feature emptied the window: stand still (below).
            Map::Recurrent { .. } if !recorded => f64::NAN,
            Map::Context(c) => c.predict(),
            Map::Recurrent { net, window, .. } => {
                let mut out = [0.0];
                match window.predict(net, &mut out) {
                    Ok(()) => out[0],
                    // As for the feedforward network: checked at load, a bug if it fails.
                    Err(_) => u_last,
                }
            }
        };
        let w = match self.command {
            CommandVariable::Omega => u,
            CommandVariable::Curvature => u * v.max(0.05),
        };
        if !(w.is_finite() && v.is_finite()) {
            // A feature the map needs is missing this tick: propose to stand still.
            return Proposal::default();
        }
        Proposal {
            v_m_s: v,
            w_rad_s: w.clamp(-self.w_max_rad_s, self.w_max_rad_s),
        }
    }
}

/// Checks a behavior network file's inputs and outputs (one output, at most
/// [`MAX_NETWORK_INPUTS`] inputs) and returns the input range it was trained on (unbounded
/// where the file has none), as (lo, hi).
fn network_io(
    model: &Path,
    input_features: &[String],
    output_features: &[String],
    input_range: Option<&InputRange>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    if output_features.len() != 1 {
        bail!(
            "{}: a behavior network has one output (omega_rad_s or kappa_per_m); this one has {:?}",
            model.display(),
            output_features
        );
    }
    let n = input_features.len();
    if n > MAX_NETWORK_INPUTS {
        bail!(
            "{}: {n} inputs; a behavior network reads at most {MAX_NETWORK_INPUTS}",
            model.display()
        );
    }
    Ok(match input_range {
        Some(r) => (r.min.clone(), r.max.clone()),
        None => (vec![f64::NEG_INFINITY; n], vec![f64::INFINITY; n]),
    })
}

/// Pushes the clamped features into a recurrent behavior's window; a missing one (NaN)
/// empties it instead, as a missing feature ends a demonstration stretch in training, and
/// returns false.
fn push_features(
    window: &mut ElmanWindow,
    inputs: &[Feature],
    lo: &[f64],
    hi: &[f64],
    f: &FeatureVector,
) -> bool {
    let mut x = [0.0; MAX_NETWORK_INPUTS];
    for (i, &feature) in inputs.iter().enumerate() {
        x[i] = f.get(feature).clamp(lo[i], hi[i]);
    }
    let x = &x[..inputs.len()];
    if x.iter().all(|v| v.is_finite()) && window.push(x).is_ok() {
        true
    } else {
        window.reset();
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::model::AnnFile;

    /// A network on principal components reads `pc_` features and names its PCA beside
    /// it: loaded, it asks for as many components as its largest index; refused without
    /// the PCA, with a PCA but no component input, and reading beyond the PCA's
    /// components. The other representations may not read components.
    #[test]
    fn a_network_on_components_names_its_pca() {
        let dir = tempfile::tempdir().unwrap();
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let images: Vec<Vec<f64>> = (0..6)
            .map(|_| (0..4).map(|_| rng.random_range(0.0..1.0)).collect())
            .collect();
        Pca::fit(&images, 2, 3)
            .unwrap()
            .save(&dir.path().join("p.json"))
            .unwrap();
        let ann = Ann::new(
            &[0.5, -1.0, 0.1, 2.0, 0.3, -0.2],
            &[0.7, -0.4, 0.05],
            vec![0.0; 2],
            vec![1.0; 2],
            vec![0.0],
            vec![1.0],
        )
        .unwrap();
        let path = dir.path().join("net.json");
        let write = |inputs: &[&str], pca: Option<&str>| {
            let names: Vec<String> = inputs.iter().map(|s| s.to_string()).collect();
            let mut file = AnnFile::from_ann(&ann, &names, &["omega_rad_s".into()]).unwrap();
            file.pca = pca.map(str::to_string);
            file.save(&path).unwrap();
        };
        let load = || LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8);
        write(&["pc_02", "alpha_rad"], Some("p.json"));
        let mut b = load().unwrap();
        assert_eq!(b.pca().map(|(_, k)| k), Some(2));
        // Not projected (NaN): the behavior stands still.
        let mut f = FeatureVector::default();
        f.set(PC[1], f64::NAN);
        assert_eq!(b.propose(&f, Proposal::default(), 0.1), Proposal::default());
        f.set(PC[1], 0.2);
        assert!(b.propose(&f, Proposal::default(), 0.1).w_rad_s != 0.0);
        let err = |inputs: &[&str], pca: Option<&str>| {
            write(inputs, pca);
            format!("{:#}", load().unwrap_err())
        };
        let e = err(&["pc_02", "alpha_rad"], None);
        assert!(e.contains("names no pca"), "{e}");
        let e = err(&["beta_rad", "alpha_rad"], Some("p.json"));
        assert!(e.contains("no input is a pc_ component"), "{e}");
        let e = err(&["pc_04", "alpha_rad"], Some("p.json"));
        assert!(e.contains("holds 3 components"), "{e}");
        let e = err(&["pc_01", "alpha_rad"], Some("missing.json"));
        assert!(e.contains("missing.json"), "{e}");
        // A dynamical system on a component is refused by name.
        let eye = |s: f64| {
            (0..9)
                .map(|i| if i % 4 == 0 { s } else { 0.0 })
                .collect::<Vec<_>>()
        };
        let seds = crate::learn::seds::SedsModel {
            dim: 3,
            priors: vec![1.0],
            means: vec![0.0; 3],
            covariances: eye(1.0),
            a_matrices: eye(-1.0),
        };
        let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        crate::learn::model::ModelFile::from_seds(
            &seds,
            &names(&["omega_rad_s", "pc_01", "beta_rad"]),
            &names(&["d0", "d1", "d2"]),
            &[0.0; 3],
        )
        .save(&path)
        .unwrap();
        let e = format!("{:#}", load().unwrap_err());
        assert!(e.contains("only a feedforward network"), "{e}");
    }

    /// A 2-input, 2-hidden network written as a model file, loaded as the corridor
    /// behavior: its ω is the closed-form network output, clamped to ω_max, and κ models
    /// are turned into ω = κ·v.
    #[test]
    fn network_behavior_is_the_closed_form_network() {
        let hidden = [0.5, -1.0, 0.1, 2.0, 0.3, -0.2];
        let output = [0.7, -0.4, 0.05];
        let (im, is) = (vec![0.1, -0.2], vec![0.5, 2.0]);
        let (om, os) = (vec![0.02], vec![0.3]);
        let ann = Ann::new(
            &hidden,
            &output,
            im.clone(),
            is.clone(),
            om.clone(),
            os.clone(),
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let path = dir.path().join("net.json");
        AnnFile::from_ann(
            &ann,
            &names(&["alpha_rad", "beta_rad"]),
            &names(&["omega_rad_s"]),
        )
        .unwrap()
        .save(&path)
        .unwrap();
        let mut b = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8).unwrap();
        let mut f = FeatureVector::default();
        let (a, be) = (0.3, -0.1);
        f.set(Feature::Alpha, a);
        f.set(Feature::Beta, be);
        let x = [(a - im[0]) / is[0], (be - im[1]) / is[1]];
        let h0 = (hidden[0] * x[0] + hidden[1] * x[1] + hidden[2]).tanh();
        let h1 = (hidden[3] * x[0] + hidden[4] * x[1] + hidden[5]).tanh();
        let w = om[0] + os[0] * (output[0] * h0 + output[1] * h1 + output[2]);
        let p = b.propose(&f, Proposal::default(), 0.1);
        assert!((p.w_rad_s - w).abs() < 1e-12, "{} vs {w}", p.w_rad_s);
        assert_eq!(p.v_m_s, 0.3);

        // The same network read as curvature: ω = κ·v.
        AnnFile::from_ann(
            &ann,
            &names(&["alpha_rad", "beta_rad"]),
            &names(&["kappa_per_m"]),
        )
        .unwrap()
        .save(&path)
        .unwrap();
        let mut b = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8).unwrap();
        let p = b.propose(&f, Proposal::default(), 0.1);
        assert!((p.w_rad_s - (w * 0.3).clamp(-0.8, 0.8)).abs() < 1e-12);

        // A missing feature proposes to stand still.
        f.set(Feature::Beta, f64::NAN);
        assert_eq!(b.propose(&f, Proposal::default(), 0.1), Proposal::default());

        // With a training range in the file, inputs beyond it read as its edge.
        let mut file = AnnFile::from_ann(
            &ann,
            &names(&["alpha_rad", "beta_rad"]),
            &names(&["omega_rad_s"]),
        )
        .unwrap();
        file.input_range = Some(crate::learn::model::InputRange {
            min: vec![-0.2, -0.3],
            max: vec![0.2, 0.3],
        });
        file.save(&path).unwrap();
        let mut b = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8).unwrap();
        let mut inside = FeatureVector::default();
        inside.set(Feature::Alpha, 0.2);
        inside.set(Feature::Beta, -0.1);
        let mut beyond = inside;
        beyond.set(Feature::Alpha, 0.9);
        assert_eq!(
            b.propose(&beyond, Proposal::default(), 0.1),
            b.propose(&inside, Proposal::default(), 0.1)
        );
    }

    #[test]
    fn a_network_with_two_outputs_is_refused_naming_them() {
        let ann = Ann::new(
            &[1.0, 0.0],
            &[1.0, 0.0, 0.5, 0.1],
            vec![0.0],
            vec![1.0],
            vec![0.0, 0.0],
            vec![1.0, 1.0],
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("net.json");
        AnnFile::from_ann(
            &ann,
            &["alpha_rad".to_string()],
            &["omega_rad_s".to_string(), "v_m_s".to_string()],
        )
        .unwrap()
        .save(&path)
        .unwrap();
        let err = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8).unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("one output") && text.contains("v_m_s"),
            "{text}"
        );
    }

    /// A recurrent behavior run tick by tick — proposing on some ticks, only observing on
    /// others, a missing feature on one — proposes on each tick exactly (bit for bit) what
    /// the network computes on the training-time window of the ticks since the gap, the
    /// last L of them; at the gap it stands still.
    #[test]
    fn recurrent_behavior_runs_the_training_window_bit_for_bit() {
        use crate::learn::model::ElmanFile;
        let (ni, nh, l) = (2, 3, 4);
        let hidden: Vec<f64> = (0..nh * (ni + nh + 1))
            .map(|k| ((k * 7 % 11) as f64 - 5.0) * 0.13)
            .collect();
        let output = [0.6, -0.9, 0.4, 0.02];
        let net = Elman::new(
            &hidden,
            &output,
            vec![0.1, -0.2],
            vec![0.5, 2.0],
            vec![0.02],
            vec![0.3],
            l,
        )
        .unwrap();
        let names = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rnn.json");
        ElmanFile::from_elman(
            &net,
            &names(&["alpha_rad", "beta_rad"]),
            &names(&["omega_rad_s"]),
        )
        .unwrap()
        .save(&path)
        .unwrap();
        // ω_max 100 rad/s: nothing is clamped.
        let mut b = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 100.0).unwrap();
        assert_eq!(b.sequence_length(), Some(l));
        let mut since_gap: Vec<f64> = Vec::new();
        for k in 0..30 {
            let (a, be) = ((k as f64 * 0.37).sin(), (k as f64 * 0.21).cos() - 0.3);
            let mut f = FeatureVector::default();
            f.set(Feature::Alpha, a);
            f.set(Feature::Beta, if k == 13 { f64::NAN } else { be });
            if k == 13 {
                since_gap.clear();
                assert_eq!(b.propose(&f, Proposal::default(), 0.1), Proposal::default());
                continue;
            }
            since_gap.extend([a, be]);
            if k % 3 == 1 {
                b.observe(&f, Proposal::default());
                continue;
            }
            let p = b.propose(&f, Proposal::default(), 0.1);
            let rows = since_gap.len() / 2;
            let window = &since_gap[2 * rows.saturating_sub(l)..];
            let mut y = [0.0];
            net.predict_window(window, &mut y).unwrap();
            assert_eq!(p.w_rad_s.to_bits(), y[0].to_bits(), "tick {k}");
        }
        // After a reset the first tick is a window of one.
        b.reset();
        let mut f = FeatureVector::default();
        f.set(Feature::Alpha, 0.2);
        f.set(Feature::Beta, -0.1);
        let mut y = [0.0];
        net.predict_window(&[0.2, -0.1], &mut y).unwrap();
        assert_eq!(b.propose(&f, Proposal::default(), 0.1).w_rad_s, y[0]);
    }

    /// A context set of two contexts told apart only by the executed curvature in the
    /// trace (L: κ = 1.5 1/m, S: κ = 0; the perceived dimensions equal), each with a
    /// constant network (L predicts κ = 2, S κ = 0): the behavior stands still until last
    /// tick's element is complete, then matches the context of the command executed — the
    /// trace pairs a tick's features with the command executed on it — and drives with its
    /// network's κ, ω = κ·v; a missing feature empties the trace.
    #[test]
    fn context_behavior_matches_the_trace_of_the_commands_executed() {
        use crate::learn::context::{Context, ContextSetFile};
        let set = ContextSetFile::planted_l_and_s();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("context.json");
        set.save(&path).unwrap();
        let mut b = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 100.0).unwrap();
        let mut f = FeatureVector::default();
        f.set(Feature::InvDc, 0.55);
        f.set(Feature::ThetaC, 0.1);
        // No complete element yet.
        assert_eq!(b.propose(&f, Proposal::default(), 0.1), Proposal::default());
        assert_eq!(b.matched_context(), None);
        let turning = Proposal {
            v_m_s: 0.2,
            w_rad_s: 0.3,
        };
        let p = b.propose(&f, turning, 0.1);
        assert_eq!(b.matched_context(), Some(Context::L));
        assert!(
            (p.w_rad_s - 2.0 * 0.3).abs() < 1e-12 && p.v_m_s == 0.3,
            "{p:?}"
        );
        // Straight commands for the next ticks: the last 5 elements become S's.
        let straight = Proposal {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        };
        for _ in 0..5 {
            b.observe(&f, straight);
        }
        let p = b.propose(&f, straight, 0.1);
        assert_eq!(b.matched_context(), Some(Context::S));
        assert!(p.w_rad_s.abs() < 1e-12, "{p:?}");
        // A missing feature: the trace starts again, standing still for a tick.
        f.set(Feature::ThetaC, f64::NAN);
        assert_eq!(b.propose(&f, turning, 0.1), Proposal::default());
        f.set(Feature::ThetaC, 0.1);
        assert_eq!(b.propose(&f, turning, 0.1), Proposal::default());
        assert_eq!(b.matched_context(), None);
        b.propose(&f, turning, 0.1);
        assert_eq!(b.matched_context(), Some(Context::L));
    }

    /// A context set without networks (written before the run-time matching) cannot drive,
    /// and says how to get one that can.
    #[test]
    fn context_set_without_networks_is_refused_as_a_behavior() {
        use crate::learn::context::{
            Context, ContextSetFile, LabelRule, MatchParams, Segment, TraceSpec,
        };
        let seg = |label| {
            Segment::planted(
                label,
                (0..5).flat_map(|k| [0.5, 0.1 * k as f64, 0.0]).collect(),
                3,
            )
        };
        let set = ContextSetFile::new(
            None,
            TraceSpec::default(),
            LabelRule::default(),
            MatchParams::default(),
            vec!["r".into()],
            vec![seg(Context::S), seg(Context::L)],
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.json");
        set.save(&path).unwrap();
        let err = LearnedBehavior::load(Task::Corridor, &path, None, 0.3, 0.4, 0.8).unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("without context networks") && text.contains("train context"),
            "{text}"
        );
    }
}
