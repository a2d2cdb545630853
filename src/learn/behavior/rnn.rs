//! The Elman-network behaviors (thesis §6.3): the triplet demonstrations of `demos` cut into
//! windows of the last L feature vectors, each paired with the command demonstrated a
//! reaction time after its last tick (as the feedforward networks are), windows never
//! reaching across a demonstration stretch (a new stretch starts where the features were
//! missing or the demonstration changed; its first windows are shorter, as at the start of
//! a run). The sequence length is chosen over [`SEQUENCE_CANDIDATES`] by 5-fold
//! cross-validation with whole episodes held out (an episode's mirror image goes with it:
//! held out apart, it would be seen in training as its reflection), then the hidden size
//! at that length by test NMSE on a 60/20/20 split by episode.

use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use super::demos::{median_tick_s, triplet_dataset, DemoTable};
use super::{BehaviorSpec, REACTION_DELAY_S};
use crate::learn::ann::{
    best_sequence_length, select_hidden_elman, select_sequence_length, HiddenPoint, LmConfig,
    SequenceLengthPoint, Sequences, SEQUENCE_CANDIDATES,
};
use crate::learn::dataset::Dataset;
use crate::learn::model::{ElmanFile, InputRange};
use crate::progress::Progress;

/// At most this many windows train a behavior network: LM's Jacobian is windows × weights,
/// and each of its rows costs a backward pass through up to 20 steps. The windows ending at
/// a uniform stride of the ticks are kept; they still read every tick before them.
pub const MAX_RNN_WINDOWS: usize = 8000;

/// Starts per Elman fit, the lowest early-stopping error kept. With one start the CV table
/// of the `make models` corridor demonstrations was noisier than the differences between
/// the lengths (one fold's NMSE 0.02–0.21 from start to start); three tame it.
pub const RNN_INITIALISATIONS: usize = 3;

/// Folds of the sequence-length cross-validation.
pub const RNN_FOLDS: usize = 5;

/// Hidden neurons of the sequence-length cross-validation when the hidden size is not fixed
/// (the middle of the feedforward networks' 1..=9).
pub const RNN_CV_HIDDEN: usize = 5;

/// Epoch cap of an Elman fit. Early stopping ends most runs well before (measured on the
/// `make models` demonstrations: see the report's epochs); the cap bounds the worst case.
pub const RNN_MAX_EPOCHS: usize = 300;

/// The windows of a behavior: input rows (f₁, f₂) in time order, per row the first row of
/// its stretch, per sample the row its window ends at, its target (u a reaction time
/// later) and its episode.
#[derive(Debug, Clone, PartialEq)]
pub struct RnnData {
    pub input_names: Vec<String>,
    pub output_name: String,
    pub inputs: Vec<f64>,
    pub first: Vec<usize>,
    pub ends: Vec<usize>,
    pub targets: Vec<f64>,
    /// Episode id per sample (a demonstration and its mirror image share one).
    pub episodes: Vec<usize>,
    pub n_episodes: usize,
}

impl RnnData {
    pub fn sequences(&self) -> Result<Sequences<'_>> {
        Ok(Sequences::new(
            &self.inputs,
            &self.first,
            &self.ends,
            &self.targets,
            self.input_names.len(),
            1,
        )?)
    }
}

/// The windows of `triplets` (a `triplet_dataset`: groups are contiguous stretches): every
/// row is an input row; a sample ends at each row with a row `reaction_rows` later in the
/// same stretch (its u the target), thinned to every `stride`-th such row.
pub fn rnn_dataset(triplets: &Dataset, reaction_rows: usize, stride: usize) -> RnnData {
    let rows = triplets.len();
    let mut inputs = Vec::with_capacity(2 * rows);
    let mut first = Vec::with_capacity(rows);
    for i in 0..rows {
        inputs.extend_from_slice(&triplets.state(i)[1..]);
        let starts = i == 0 || triplets.groups[i] != triplets.groups[i - 1];
        first.push(if starts { i } else { first[i - 1] });
    }
    // Episodes: the demonstration a group's label names, its mirror image included.
    let mut names: Vec<&str> = Vec::new();
    let episode_of_group: Vec<usize> = triplets
        .group_labels
        .iter()
        .map(|l| {
            let name = l.strip_suffix(" (mirrored)").unwrap_or(l);
            match names.iter().position(|n| *n == name) {
                Some(k) => k,
                None => {
                    names.push(name);
                    names.len() - 1
                }
            }
        })
        .collect();
    let (mut ends, mut targets, mut episodes) = (Vec::new(), Vec::new(), Vec::new());
    let mut seen = 0usize;
    for i in 0..rows {
        let j = i + reaction_rows;
        if j >= rows || triplets.groups[j] != triplets.groups[i] {
            continue;
        }
        if seen % stride.max(1) == 0 {
            ends.push(i);
            targets.push(triplets.state(j)[0]);
            episodes.push(episode_of_group[triplets.groups[i]]);
        }
        seen += 1;
    }
    RnnData {
        input_names: triplets.state_names[1..].to_vec(),
        output_name: triplets.state_names[0].clone(),
        inputs,
        first,
        ends,
        targets,
        episodes,
        n_episodes: names.len(),
    }
}

/// What training an Elman behavior reported: the cross-validation table of the sequence
/// lengths, the hidden-size curve at the chosen one, and the choice.
#[derive(Debug, Clone, Serialize)]
pub struct RnnTrainReport {
    /// Windows trained on (after the stride) and input rows they read.
    pub windows: usize,
    pub rows: usize,
    pub episodes: usize,
    pub sequence_cv: Vec<SequenceLengthPoint>,
    pub sequence_length: usize,
    pub curve: Vec<HiddenPoint>,
    pub hidden: usize,
    pub test_nmse: f64,
    pub cv_seconds: f64,
    pub seconds: f64,
}

/// Learns the behavior's Elman network: windows of (f₁, f₂) → u ([`REACTION_DELAY_S`]
/// after the window's last tick), the sequence length over `lengths` by cross-validation by
/// episode (with `hidden`'s one size when it is one, else [`RNN_CV_HIDDEN`]), then the
/// hidden size over `hidden` by test NMSE.
pub fn train_behavior_rnn(
    tables: &[DemoTable],
    spec: &BehaviorSpec,
    hidden: std::ops::RangeInclusive<usize>,
    lengths: &[usize],
    seed: u64,
    progress: &Progress,
) -> Result<(ElmanFile, RnnTrainReport)> {
    let started = Instant::now();
    let reaction_rows = (REACTION_DELAY_S / median_tick_s(tables)?).round() as usize;
    let triplets = triplet_dataset(tables, spec)?;
    let all = rnn_dataset(&triplets, reaction_rows, 1);
    let data = rnn_dataset(
        &triplets,
        reaction_rows,
        all.ends.len().div_ceil(MAX_RNN_WINDOWS),
    );
    let seqs = data.sequences()?;
    let config = LmConfig {
        seed,
        max_epochs: RNN_MAX_EPOCHS,
        initialisations: RNN_INITIALISATIONS,
        ..LmConfig::default()
    };
    let cv_hidden = if hidden.start() == hidden.end() {
        *hidden.start()
    } else {
        RNN_CV_HIDDEN
    };
    let context = || {
        format!(
            "{} windows in {} episodes (the cross-validation by episode needs at least {RNN_FOLDS})",
            data.ends.len(),
            data.n_episodes
        )
    };
    let sequence_cv = select_sequence_length(
        &seqs,
        &data.episodes,
        lengths,
        cv_hidden,
        RNN_FOLDS,
        &config,
        progress,
    )
    .with_context(context)?;
    let cv_seconds = started.elapsed().as_secs_f64();
    let length = best_sequence_length(&sequence_cv).context("no sequence lengths to try")?;
    let selection = select_hidden_elman(&seqs, &data.episodes, length, hidden, &config, progress)
        .with_context(context)?;
    let net = &selection.best.net;
    let mut file = ElmanFile::from_elman(
        net,
        &data.input_names,
        std::slice::from_ref(&data.output_name),
    )?;
    let ni = data.input_names.len();
    let column = |i: usize| data.inputs.iter().skip(i).step_by(ni).cloned();
    file.input_range = Some(InputRange {
        min: (0..ni)
            .map(|i| column(i).fold(f64::INFINITY, f64::min))
            .collect(),
        max: (0..ni)
            .map(|i| column(i).fold(f64::NEG_INFINITY, f64::max))
            .collect(),
    });
    file.sequence_length_cv = sequence_cv.clone();
    file.validate()?;
    let best = *selection
        .curve
        .iter()
        .find(|p| p.hidden == net.n_hidden())
        .expect("the best network is on the curve");
    let report = RnnTrainReport {
        windows: data.ends.len(),
        rows: seqs.n_rows(),
        episodes: data.n_episodes,
        sequence_cv,
        sequence_length: length,
        curve: selection.curve,
        hidden: best.hidden,
        test_nmse: best.test_nmse,
        cv_seconds,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((file, report))
}

/// The sequence lengths tried by default.
pub fn default_sequence_lengths() -> Vec<usize> {
    SEQUENCE_CANDIDATES.to_vec()
}

impl std::fmt::Display for RnnTrainReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} windows over {} ticks in {} episodes",
            self.windows, self.rows, self.episodes
        )?;
        let hidden = self.sequence_cv.first().map_or(0, |p| p.hidden);
        writeln!(
            f,
            "sequence length by {RNN_FOLDS}-fold CV by episode ({hidden} hidden), test NMSE per fold:"
        )?;
        for p in &self.sequence_cv {
            let folds: Vec<String> = p.fold_nmse.iter().map(|v| format!("{v:.4}")).collect();
            let mark = if p.sequence_length == self.sequence_length {
                "  <- chosen"
            } else {
                ""
            };
            writeln!(
                f,
                "  L {:>2}: CV NMSE {:.4}  [{}]{mark}",
                p.sequence_length,
                p.cv_nmse,
                folds.join(" ")
            )?;
        }
        writeln!(
            f,
            "hidden size at L = {} (60/20/20 by episode):",
            self.sequence_length
        )?;
        for p in &self.curve {
            let mark = if p.hidden == self.hidden {
                "  <- chosen"
            } else {
                ""
            };
            writeln!(
                f,
                "  hidden {}: train NMSE {:.4}, validation {:.4}, test {:.4}, {} epochs ({:?}){mark}",
                p.hidden, p.training_nmse, p.validation_nmse, p.test_nmse, p.epochs, p.stop
            )?;
        }
        write!(
            f,
            "chosen L = {}, hidden = {} (test NMSE {:.4}), {:.1} s ({:.1} s of it the CV)",
            self.sequence_length, self.hidden, self.test_nmse, self.seconds, self.cv_seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Windows end where a later tick of the same stretch exists, the stride keeps every
    /// k-th of those, `first` restarts at each stretch, and a mirror image shares its
    /// episode.
    #[test]
    fn windows_stay_inside_their_stretch_and_mirrors_share_the_episode() {
        // Groups: 0 = demo a rows 0..4, 1 = a mirrored rows 4..8, 2 = demo b rows 8..11.
        let groups = vec![0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2];
        let triplets = Dataset {
            state_names: vec!["omega_rad_s".into(), "f1".into(), "f2".into()],
            velocity_names: vec!["d".into(); 3],
            states: (0..11)
                .flat_map(|i| [100.0 + i as f64, i as f64, -(i as f64)])
                .collect(),
            velocities: vec![0.0; 33],
            groups,
            group_labels: vec!["x#a".into(), "x#a (mirrored)".into(), "x#b".into()],
        };
        let d = rnn_dataset(&triplets, 2, 1);
        assert_eq!(d.first, [0, 0, 0, 0, 4, 4, 4, 4, 8, 8, 8]);
        assert_eq!(d.ends, [0, 1, 4, 5, 8]);
        assert_eq!(d.targets, [102.0, 103.0, 106.0, 107.0, 110.0]);
        assert_eq!(d.episodes, [0, 0, 0, 0, 1]);
        assert_eq!(d.n_episodes, 2);
        let s = d.sequences().unwrap();
        // Sample 3 ends at row 5 of the stretch starting at 4: a window of 3 is rows 4..=5.
        assert_eq!(s.window(3, 3), (4, 5));
        assert_eq!(s.window_rows(3, 3), [4.0, -4.0, 5.0, -5.0]);
        assert_eq!(s.window(1, 1), (1, 1));
        let thinned = rnn_dataset(&triplets, 2, 2);
        assert_eq!(thinned.ends, [0, 4, 8]);
    }
}
