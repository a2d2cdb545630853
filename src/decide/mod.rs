//! Deciding: the behaviors and the `Controller`, a pure function of what is perceived and
//! measured. `Controller::step` does no I/O, reads no clock (time is an argument) and
//! allocates nothing, so the same controller runs in real time on the robot and in lockstep
//! in the simulator.
//!
//! Behaviors: the sonar wander (the thesis's teacher behavior, §5.1.3, §7.2), or the learned
//! visual behaviors (`learned`: corridor following, obstacle avoidance, homing) coordinated
//! by arbitration or command fusion (`coordinate`), and the learned escape a blocked set
//! hands over to (`escape`). A learned set may have scenario behaviors instead of corridor
//! following (thesis §5.3): one per scenario label, the one of the percept's label
//! (`scenario`, the classifier stage) cruising in the corridor behavior's place. Without
//! fresh visual features the learned set stops the robot. `door_pass` steers through the
//! door the door detector finds ahead (thesis App. E; measured by `eval-doors`, not yet a
//! behavior of the `Controller`).

pub mod coordinate;
pub mod door_pass;
pub mod escape;
pub mod learned;
pub mod policy;
pub mod scenario;
pub mod wander;

pub use policy::{Policy, PolicyInput};

use std::path::PathBuf;

use crate::motion::Command;
use crate::perception::features::FeatureVector;
use crate::perception::pca::Pca;
use crate::robot::limits::Limits;
use crate::robot::state::RobotState;
use crate::scenario::Scenario;
use crate::task::Task;
use coordinate::{CoordinationParams, Mode};
use learned::{LearnedBehavior, Proposal};
use wander::WanderParams;

/// What perception delivers to the controller for one control tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percept {
    /// Capture time of the frame the percept was computed from (s), if any.
    pub frame_stamp_s: Option<f64>,
    /// That frame's visual features (`perception::pipeline`), if a frame was perceived.
    pub features: Option<FeatureVector>,
    /// That frame's scenario (label after hysteresis and probabilities), when the behavior
    /// set has a scenario classifier and the features are fresh.
    pub scenario: Option<scenario::ScenarioEstimate>,
}

/// The behavior set: the sonar wander alone, or learned visual behaviors with their
/// coordination.
#[derive(Debug, Clone, PartialEq)]
pub enum BehaviorConfig {
    SonarWander(WanderParams),
    Learned(LearnedSet),
}

/// One learned behavior of a set (models resolved against the config's folder).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedBehaviorConfig {
    pub kind: Task,
    /// The behavior's dynamical-system model file (`omnipilot train behavior`).
    pub model: PathBuf,
    /// Its speed law (avoid, homing); `None`: drive at `cruise_v_m_s`.
    pub speed_model: Option<PathBuf>,
    pub cruise_v_m_s: f64,
}

/// Learned behaviors (each kind at most once) and how they are coordinated.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedSet {
    /// The coordinated ones (corridor, avoid, homing).
    pub behaviors: Vec<LearnedBehaviorConfig>,
    /// The behaviors chosen by the scenario label, in [`Scenario::ALL`] order (thesis §5.3:
    /// one model per scenario): the one of the percept's label holds the corridor
    /// behavior's place in the coordination (a set has one or the other). `None`: the set
    /// has none.
    pub by_scenario: Option<Box<[LearnedBehaviorConfig; Scenario::COUNT]>>,
    /// The monolithic behavior (thesis §7.2: corridor following and obstacle avoidance in
    /// one model, learned from the sonar wander; kind `Task::Wander`, the task it
    /// imitates): it holds the corridor behavior's place and, with no avoid behavior beside
    /// it, drives whenever homing does not. `None`: the set has none.
    pub monolithic: Option<LearnedBehaviorConfig>,
    /// The escape a blocked set hands over to (`None`: the set has none, and a blocked robot
    /// stays where the safety layer holds it).
    pub escape: Option<LearnedBehaviorConfig>,
    pub coordination: CoordinationParams,
    /// Features of a frame older than this stop the robot (s).
    pub max_feature_age_s: f64,
}

impl LearnedSet {
    /// Every behavior of the set: the coordinated ones, the scenario ones, the escape.
    pub fn all_behaviors(&self) -> impl Iterator<Item = &LearnedBehaviorConfig> {
        self.behaviors
            .iter()
            .chain(self.by_scenario.iter().flat_map(|b| b.iter()))
            .chain(self.monolithic.iter())
            .chain(self.escape.iter())
    }
}

impl BehaviorConfig {
    /// Whether the behavior reads visual features (so a camera is needed).
    pub fn needs_vision(&self) -> bool {
        match self {
            BehaviorConfig::SonarWander(_) => false,
            BehaviorConfig::Learned(_) => true,
        }
    }
}

/// The learned behaviors of a set and their coordination.
#[derive(Debug, Clone)]
pub struct LearnedController {
    /// Indexed corridor, avoid, homing.
    behaviors: [Option<LearnedBehavior>; 3],
    /// Indexed by scenario: the one of the percept's label takes the corridor's index.
    by_scenario: Option<Box<[LearnedBehavior; Scenario::COUNT]>>,
    /// Takes the corridor's index when present.
    monolithic: Option<LearnedBehavior>,
    coordination: CoordinationParams,
    max_feature_age_s: f64,
    dt_s: f64,
    /// The command executed last tick (the state the dynamical systems integrate from).
    last: Proposal,
    weights: [f64; 3],
    escape: Option<LearnedBehavior>,
    handover: escape::Handover,
    v_max_m_s: f64,
    w_max_rad_s: f64,
    /// The context the corridor slot's behavior matched, on a tick whose command is its
    /// proposal (arbitration) or holds it (fusion); `None` otherwise.
    context: Option<crate::learn::context::Context>,
}

impl LearnedController {
    /// Every behavior of the set, the escape too.
    fn every_behavior(&self) -> impl Iterator<Item = &LearnedBehavior> {
        self.behaviors
            .iter()
            .flatten()
            .chain(self.by_scenario.iter().flat_map(|b| b.iter()))
            .chain(self.monolithic.iter())
            .chain(self.escape.iter())
    }

    /// The set's PCA: the pipeline projects each frame onto one PCA ([`Self::check_one_pca`]
    /// holds at load), and as many components as any behavior reads.
    fn pca(&self) -> Option<(&Pca, usize)> {
        let mut reading = self.every_behavior().filter_map(|b| b.pca());
        let (pca, k) = reading.next()?;
        Some((pca, reading.fold(k, |k, (_, n)| k.max(n))))
    }

    /// Refuses a set whose behaviors read the components of two PCAs (compared by value),
    /// naming both behaviors.
    fn check_one_pca(&self) -> anyhow::Result<()> {
        let mut first: Option<(&Pca, &'static str)> = None;
        for b in self.every_behavior() {
            let Some((pca, _)) = b.pca() else { continue };
            match first {
                None => first = Some((pca, b.kind.name())),
                Some((p, _)) if p == pca => {}
                Some((_, name)) => anyhow::bail!(
                    "the {} behavior reads the components of another PCA than the {name} \
                     behavior: the pipeline projects onto one PCA per behavior set",
                    b.kind.name()
                ),
            }
        }
        Ok(())
    }
}

/// What decides: the sonar wander or the learned set.
#[derive(Debug, Clone)]
pub enum Behavior {
    Wander(Box<wander::SonarWander>),
    Learned(Box<LearnedController>),
}

impl Behavior {
    pub fn name(&self) -> &'static str {
        match self {
            Behavior::Wander(_) => "sonar_wander",
            Behavior::Learned(_) => "learned",
        }
    }
}

/// The whole decision of one tick, built from the behavior-set config.
#[derive(Debug, Clone)]
pub struct Controller {
    behavior: Behavior,
}

impl Controller {
    /// Builds the controller of a behavior set run at `control_period_s` within `limits`;
    /// learned models are loaded here and a bad file is refused with its reason. `seed`
    /// seeds every random choice a behavior makes.
    pub fn new(
        behavior: &BehaviorConfig,
        limits: &Limits,
        control_period_s: f64,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let behavior = match behavior {
            BehaviorConfig::SonarWander(p) => {
                Behavior::Wander(Box::new(wander::SonarWander::new(*p, seed)))
            }
            BehaviorConfig::Learned(set) => {
                let w_max_rad_s = limits.max_rot_deg_s.to_radians();
                let load = |b: &LearnedBehaviorConfig| {
                    LearnedBehavior::load(
                        b.kind,
                        &b.model,
                        b.speed_model.as_deref(),
                        b.cruise_v_m_s,
                        limits.max_v_m_s,
                        w_max_rad_s,
                    )
                };
                let mut behaviors: [Option<LearnedBehavior>; 3] = [None, None, None];
                for b in &set.behaviors {
                    behaviors[b.kind as usize] = Some(load(b)?);
                }
                let by_scenario = match &set.by_scenario {
                    Some(b) => {
                        let [c, o, l] = &**b;
                        Some(Box::new([load(c)?, load(o)?, load(l)?]))
                    }
                    None => None,
                };
                let controller = LearnedController {
                    behaviors,
                    by_scenario,
                    monolithic: set.monolithic.as_ref().map(load).transpose()?,
                    coordination: set.coordination,
                    max_feature_age_s: set.max_feature_age_s,
                    dt_s: control_period_s,
                    last: Proposal::default(),
                    weights: [0.0; 3],
                    escape: set.escape.as_ref().map(load).transpose()?,
                    handover: escape::Handover::new(set.coordination.blocked_after_s),
                    v_max_m_s: limits.max_v_m_s,
                    w_max_rad_s,
                    context: None,
                };
                controller.check_one_pca()?;
                Behavior::Learned(Box::new(controller))
            }
        };
        Ok(Self { behavior })
    }

    /// The PCA the pipeline must project every frame onto for the set's networks on
    /// principal components, and how many components (`None` if none reads them).
    pub fn pca(&self) -> Option<(&Pca, usize)> {
        match &self.behavior {
            Behavior::Learned(c) => c.pca(),
            Behavior::Wander(_) => None,
        }
    }

    pub fn behavior_name(&self) -> &'static str {
        self.behavior.name()
    }

    /// The context the behavior that drove the last tick matched, if it drives by context
    /// matching (`None` otherwise, and while the escape or no behavior drove).
    pub fn matched_context(&self) -> Option<crate::learn::context::Context> {
        match &self.behavior {
            Behavior::Learned(c) => c.context,
            Behavior::Wander(_) => None,
        }
    }

    /// The coordination weights of the last tick [corridor, avoid, homing] (0 for the
    /// wander, and while the escape drives).
    pub fn weights(&self) -> [f64; 3] {
        match &self.behavior {
            Behavior::Learned(c) => c.weights,
            Behavior::Wander(_) => [0.0; 3],
        }
    }

    /// Decides the command for time `t_s` from the percept and the robot state; `held_s`
    /// is how long the safety layer has been holding the forward motion asked for
    /// ([`PolicyInput::held_s`]), `clear_ahead_m` how far it would let the robot drive
    /// straight ahead ([`PolicyInput::clear_ahead_m`]).
    pub fn step(
        &mut self,
        percept: &Percept,
        state: &RobotState,
        t_s: f64,
        held_s: f64,
        clear_ahead_m: f64,
    ) -> Command {
        match &mut self.behavior {
            Behavior::Wander(w) => w.step(state, t_s),
            Behavior::Learned(c) => c.step(percept, t_s, held_s, clear_ahead_m),
        }
    }
}

impl LearnedController {
    /// The behavior at coordination index `i` (corridor, avoid, homing) this tick: index 0 is
    /// the monolithic behavior when the set has one, with scenario behaviors the one of the
    /// scenario `label` (none without a label).
    fn slot(&mut self, i: usize, label: Option<Scenario>) -> Option<&mut LearnedBehavior> {
        if let (Some(m), 0) = (&mut self.monolithic, i) {
            return Some(m);
        }
        match (&mut self.by_scenario, i) {
            (Some(by), 0) => label.map(|l| &mut by[l as usize]),
            _ => self.behaviors[i].as_mut(),
        }
    }

    /// Every behavior of the set but the escape (the coordinated ones, every scenario one).
    fn all_behaviors(&mut self) -> impl Iterator<Item = &mut LearnedBehavior> {
        self.behaviors
            .iter_mut()
            .flatten()
            .chain(self.by_scenario.iter_mut().flat_map(|b| b.iter_mut()))
            .chain(self.monolithic.iter_mut())
    }

    /// Without fresh features the robot stops (and the integrated state restarts from rest).
    fn step(&mut self, percept: &Percept, t_s: f64, held_s: f64, clear_ahead_m: f64) -> Command {
        let fresh = percept
            .frame_stamp_s
            .is_some_and(|s| t_s - s <= self.max_feature_age_s);
        self.context = None;
        let Some(f) = percept.features.as_ref().filter(|_| fresh) else {
            self.last = Proposal::default();
            self.weights = [0.0; 3];
            self.handover.reset();
            // A gap in the features: the recurrent behaviors' windows start again.
            for b in self.all_behaviors() {
                b.reset();
            }
            if let Some(e) = self.escape.as_mut() {
                e.reset();
            }
            return Command::default();
        };
        if let Some(escape) = self.escape.as_mut() {
            let proposal = escape.propose(f, self.last, self.dt_s);
            let limits = (self.v_max_m_s, self.w_max_rad_s);
            if let Some(c) = self
                .handover
                .step(t_s, held_s, clear_ahead_m, proposal, limits)
            {
                // Every fresh tick enters the recurrent behaviors' windows, driving or not.
                let last = self.last;
                for b in self.all_behaviors() {
                    b.observe(f, last);
                }
                self.weights = [0.0; 3];
                self.last = Proposal {
                    v_m_s: c.v_m_s,
                    w_rad_s: c.w_rad_s,
                };
                return c;
            }
        }
        let label = percept.scenario.map(|s| s.label);
        let present = [0, 1, 2].map(|i| self.slot(i, label).is_some_and(|b| b.applicable(f)));
        self.weights = coordinate::weights(&self.coordination, f, present);
        let mut out = Proposal::default();
        let mut best = (0usize, f64::NEG_INFINITY);
        let mut proposals = [Proposal::default(); 3];
        let (last, dt_s) = (self.last, self.dt_s);
        for (i, proposal) in proposals.iter_mut().enumerate() {
            let weight = self.weights[i];
            match (weight > 0.0, self.slot(i, label)) {
                (true, Some(b)) => {
                    *proposal = b.propose(f, last, dt_s);
                    if weight > best.1 {
                        best = (i, weight);
                    }
                }
                (false, Some(b)) => b.observe(f, last),
                (_, None) => {}
            }
        }
        // The scenario behaviors of the other labels keep their windows too.
        if let Some(by) = self.by_scenario.as_mut() {
            for (s, b) in Scenario::ALL.iter().zip(by.iter_mut()) {
                if Some(*s) != label {
                    b.observe(f, last);
                }
            }
        }
        // Only a context-matching behavior in the corridor slot matches contexts.
        let corridor_drove =
            self.weights[0] > 0.0 && (self.coordination.mode == Mode::Fusion || best.0 == 0);
        if corridor_drove {
            self.context = self.slot(0, label).and_then(|b| b.matched_context());
        }
        match self.coordination.mode {
            Mode::Arbitration => out = proposals[best.0],
            Mode::Fusion => {
                for (weight, p) in self.weights.iter().zip(&proposals) {
                    out.v_m_s += weight * p.v_m_s;
                    out.w_rad_s += weight * p.w_rad_s;
                }
            }
        }
        self.last = out;
        self.handover.observe(out, self.weights[2] >= 0.5, t_s);
        Command {
            v_m_s: out.v_m_s,
            w_rad_s: out.w_rad_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::ann::Ann;
    use crate::learn::model::AnnFile;
    use crate::model_file::VersionedModel;
    use scenario::ScenarioEstimate;

    /// A network of one input whose ω is `omega_rad_s` whatever the input: zero weights out
    /// of the hidden layer, the output mean ω.
    fn constant_network(input: &str, omega_rad_s: f64) -> AnnFile {
        let ann = Ann::new(
            &[1.0, 0.0],
            &[0.0, 0.0],
            vec![0.0],
            vec![1.0],
            vec![omega_rad_s],
            vec![1.0],
        )
        .unwrap();
        AnnFile::from_ann(&ann, &[input.into()], &["omega_rad_s".into()]).unwrap()
    }

    /// A behavior of `kind` driving `model`, no speed law, cruising at 0.3 m/s.
    fn behavior(kind: Task, model: std::path::PathBuf) -> LearnedBehaviorConfig {
        LearnedBehaviorConfig {
            kind,
            model,
            speed_model: None,
            cruise_v_m_s: 0.3,
        }
    }

    /// A set of the coordinated `behaviors` alone, default coordination.
    fn learned_set(behaviors: Vec<LearnedBehaviorConfig>) -> LearnedSet {
        LearnedSet {
            behaviors,
            by_scenario: None,
            monolithic: None,
            escape: None,
            coordination: CoordinationParams::default(),
            max_feature_age_s: 0.5,
        }
    }

    /// Behaviors on principal components: the controller reports the one PCA they read
    /// and the most components any reads (the pipeline projects that many); two
    /// behaviors on different PCAs are refused at load, naming both.
    #[test]
    fn behaviors_on_components_share_one_pca() {
        let dir = tempfile::tempdir().unwrap();
        let pca = |seed: f64, name: &str| {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed.to_bits());
            let images: Vec<Vec<f64>> = (0..6)
                .map(|_| (0..4).map(|_| rng.random_range(0.0..1.0)).collect())
                .collect();
            Pca::fit(&images, 2, 3)
                .unwrap()
                .save(&dir.path().join(name))
                .unwrap();
        };
        pca(0.7, "a_pca.json");
        pca(1.3, "b_pca.json");
        // The behaviors hold the file as loaded (JSON keeps 17 digits, not every last bit).
        let a = Pca::load(&dir.path().join("a_pca.json")).unwrap();
        let network = |name: &str, input: &str, pca_file: &str, kind: Task| {
            let mut file = constant_network(input, 0.1);
            file.pca = Some(pca_file.into());
            let path = dir.path().join(name);
            file.save(&path).unwrap();
            behavior(kind, path)
        };
        let set = |behaviors| BehaviorConfig::Learned(learned_set(behaviors));
        let shared = set(vec![
            network("c.json", "pc_01", "a_pca.json", Task::Corridor),
            network("o.json", "pc_03", "a_pca.json", Task::Avoid),
        ]);
        let c = Controller::new(&shared, &Limits::default(), 0.1, 1).unwrap();
        let (p, k) = c.pca().unwrap();
        assert_eq!((p, k), (&a, 3));
        let apart = set(vec![
            network("c.json", "pc_01", "a_pca.json", Task::Corridor),
            network("o.json", "pc_02", "b_pca.json", Task::Avoid),
        ]);
        let err = Controller::new(&apart, &Limits::default(), 0.1, 1)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("another PCA") && err.contains("corridor"),
            "{err}"
        );
    }

    /// A context-matching corridor behavior beside a constant avoidance network, arbitrated:
    /// the matched context is reported on the ticks the context behavior's proposal is the
    /// command, and not when avoidance outweighs it, drives alone or nothing drives.
    #[test]
    fn a_context_is_reported_only_on_ticks_the_context_behavior_drives() {
        use crate::learn::context::{Context, ContextSetFile};
        let dir = tempfile::tempdir().unwrap();
        let context_path = dir.path().join("context.json");
        ContextSetFile::planted_l_and_s()
            .save(&context_path)
            .unwrap();
        let avoid_path = dir.path().join("avoid.json");
        constant_network("dc_m", -0.4).save(&avoid_path).unwrap();
        let set = learned_set(vec![
            behavior(Task::Corridor, context_path),
            behavior(Task::Avoid, avoid_path),
        ]);
        let mut c =
            Controller::new(&BehaviorConfig::Learned(set), &Limits::default(), 0.1, 1).unwrap();
        let state = RobotState::default();
        let step = |c: &mut Controller, dc_m: f64| {
            use crate::perception::features::Feature;
            let mut f = FeatureVector::default();
            f.set(Feature::Dc, dc_m);
            f.set(Feature::InvDc, 0.55);
            f.set(Feature::ThetaC, 0.1);
            let p = Percept {
                frame_stamp_s: Some(0.0),
                features: Some(f),
                scenario: None,
            };
            c.step(&p, &state, 0.0, 0.0, 5.0);
            (c.weights(), c.matched_context())
        };
        // Far from obstacles the context behavior drives: no element yet, then S (the
        // first command stood still).
        assert_eq!(step(&mut c, 3.0), ([1.0, 0.0, 0.0], None));
        assert_eq!(step(&mut c, 3.0), ([1.0, 0.0, 0.0], Some(Context::S)));
        // Both propose, the context behavior weighs more: it drives.
        let (w, context) = step(&mut c, 1.1);
        assert!(w[0] > w[1] && w[1] > 0.0, "{w:?}");
        assert_eq!(context, Some(Context::S));
        // Both propose, avoidance weighs more: it drives, and no context is reported.
        let (w, context) = step(&mut c, 0.8);
        assert!(w[1] > w[0] && w[0] > 0.0, "{w:?}");
        assert_eq!(context, None);
        // Avoidance alone.
        assert_eq!(step(&mut c, 0.5), ([0.0, 1.0, 0.0], None));
        // A gap in the features: nothing drove.
        let p = Percept {
            frame_stamp_s: None,
            features: None,
            scenario: None,
        };
        c.step(&p, &state, 0.0, 0.0, 5.0);
        assert_eq!(c.matched_context(), None);
    }

    /// A set of three scenario networks (ω = a constant per scenario) and an avoidance
    /// network: the percept's label chooses the one that cruises; near an obstacle
    /// avoidance subsumes it; without a label nothing cruises and the set falls back to
    /// avoidance.
    #[test]
    fn the_scenario_label_chooses_the_behavior_that_cruises() {
        let dir = tempfile::tempdir().unwrap();
        let constant = |kind: Task, name: &str, omega: f64| {
            let path = dir.path().join(name);
            constant_network("dc_m", omega).save(&path).unwrap();
            behavior(kind, path)
        };
        let (wc, wo, wl, wa) = (0.1, -0.2, 0.3, -0.4);
        let mut set = learned_set(vec![constant(Task::Avoid, "avoid.json", wa)]);
        set.by_scenario = Some(Box::new([
            constant(Task::Scenario, "c.json", wc),
            constant(Task::Scenario, "o.json", wo),
            constant(Task::Scenario, "l.json", wl),
        ]));
        let mut c =
            Controller::new(&BehaviorConfig::Learned(set), &Limits::default(), 0.1, 1).unwrap();
        let percept = |dc_m: f64, label: Option<Scenario>| {
            let mut f = FeatureVector::default();
            f.set(crate::perception::features::Feature::Dc, dc_m);
            Percept {
                frame_stamp_s: Some(0.0),
                features: Some(f),
                scenario: label.map(|label| ScenarioEstimate {
                    label,
                    frame_label: label,
                    p: [1.0 / 3.0; 3],
                }),
            }
        };
        let state = RobotState::default();
        let w = |c: &mut Controller, p: Percept| c.step(&p, &state, 0.0, 0.0, 5.0).w_rad_s;
        for (label, want) in [
            (Scenario::Corridor, wc),
            (Scenario::Open, wo),
            (Scenario::Cluttered, wl),
        ] {
            let got = w(&mut c, percept(3.0, Some(label)));
            assert!((got - want).abs() < 1e-12, "{label}: {got} vs {want}");
            assert_eq!(c.weights(), [1.0, 0.0, 0.0]);
            // At the critical distance avoidance takes over whatever the label.
            let got = w(&mut c, percept(0.5, Some(label)));
            assert!((got - wa).abs() < 1e-12, "{label} near: {got}");
            assert_eq!(c.weights(), [0.0, 1.0, 0.0]);
        }
        // No label: no scenario behavior; the set falls back to the one it has.
        let got = w(&mut c, percept(3.0, None));
        assert!((got - wa).abs() < 1e-12, "no label: {got}");
    }

    /// A monolithic set (one instance-based model, thesis §7.2): its behavior drives at
    /// every obstacle distance — nothing subsumes it — with the nearest instance's ω (k = 1);
    /// without fresh features the robot stops.
    #[test]
    fn a_monolithic_behavior_drives_at_every_distance() {
        use crate::learn::model::{InstanceFile, FORMAT_VERSION, KIND_INSTANCE};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        InstanceFile {
            format_version: FORMAT_VERSION,
            kind: KIND_INSTANCE.into(),
            input_features: vec!["dc_m".into()],
            output_features: vec!["omega_rad_s".into()],
            distance_weights: vec![1.0],
            k: 1,
            cluster_gap: None,
            instances: vec![vec![0.5], vec![3.0]],
            outputs: vec![-0.3, 0.2],
        }
        .save(&path)
        .unwrap();
        let mut set = learned_set(Vec::new());
        set.monolithic = Some(LearnedBehaviorConfig {
            cruise_v_m_s: 0.25,
            ..behavior(Task::Wander, path)
        });
        let mut c =
            Controller::new(&BehaviorConfig::Learned(set), &Limits::default(), 0.1, 1).unwrap();
        let state = RobotState::default();
        for (dc_m, want) in [(0.4, -0.3), (0.9, -0.3), (2.5, 0.2), (6.0, 0.2)] {
            let mut f = FeatureVector::default();
            f.set(crate::perception::features::Feature::Dc, dc_m);
            let p = Percept {
                frame_stamp_s: Some(0.0),
                features: Some(f),
                scenario: None,
            };
            let cmd = c.step(&p, &state, 0.0, 0.0, 5.0);
            assert!((cmd.w_rad_s - want).abs() < 1e-9, "dc {dc_m}: {cmd:?}");
            assert_eq!(cmd.v_m_s, 0.25);
            assert_eq!(c.weights(), [1.0, 0.0, 0.0]);
        }
        let stale = Percept {
            frame_stamp_s: Some(0.0),
            features: Some(FeatureVector::default()),
            scenario: None,
        };
        assert_eq!(c.step(&stale, &state, 1.0, 0.0, 5.0), Command::default());
    }
}
