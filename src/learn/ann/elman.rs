//! Elman recurrent networks (SPEC §6, thesis §6.3): one tanh hidden layer whose previous
//! activations come back as context inputs, linear outputs, in the standardised units of
//! [`Ann`](super::Ann): ã_t = tanh(W x̃_t + U ã_{t−1} + b), ỹ = V ã_n + c. The network reads
//! a *window* of the last L feature vectors (L the sequence length, chosen by
//! cross-validation, the thesis's 16 for corridor following and 5 for obstacle avoidance)
//! with the context reset to zero at the window's first step, and predicts the output at
//! its last. Training and run time therefore compute the same function of the same
//! inputs: the run-time [`ElmanWindow`] is a fixed ring of L rows, and each tick runs the
//! window from its oldest row — at most L small steps (L = 20, H = 9: ≈ 2 200 multiply-adds
//! and 180 tanh), no allocation. A window is shorter than L at the start of a
//! demonstration stretch in training, and at run time at the start of a run or after the
//! features were missing (the ring is emptied then): those windows are trained on too, so
//! the first ticks of a run see the function trained for them.
//!
//! Training is Levenberg–Marquardt (the loop of `lm`) with the Jacobian by
//! backpropagation through time over each window, on windows cut inside each demonstration
//! stretch, never across one ([`Sequences`]). [`select_sequence_length`] scores the
//! candidate lengths by k-fold cross-validation by trajectory (whole episodes held out, the
//! fold's training episodes split 75/25 for early stopping); [`select_hidden_elman`] then
//! chooses the hidden size at that length by test NMSE on a 60/20/20 split by trajectory,
//! as the feedforward networks do. Both train their cases in parallel (`learn::par`), each
//! from its own seeded stream, so the results are the same for any number of threads.

use std::ops::RangeInclusive;

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::lm::{lm_run, mean_output_nmse, LmProblem};
use super::{check_parameters, AnnError, EpochProgress, HiddenPoint, LmConfig, LmStop, MAX_HIDDEN};
use crate::learn::metrics::{
    holdout_by_group, k_fold_by_group, train_validation_test_by_group, ThreeWaySplit,
};
use crate::learn::par::map_ordered;
use crate::progress::Progress;

/// Longest window (the stack buffer of the BPTT activations is this long).
pub const MAX_SEQUENCE: usize = 32;

/// The sequence lengths `train behavior --representation rnn` tries (the thesis plots
/// 1–20; these sample it, with its two choices, 16 and 5, among them).
pub const SEQUENCE_CANDIDATES: [usize; 7] = [1, 3, 5, 8, 12, 16, 20];

/// Most features an Elman network reads (the stack buffer of a standardised row).
pub const MAX_ELMAN_INPUTS: usize = 16;

/// Layer sizes and the layout of the flat weight vector: the hidden block first, H rows of
/// (w_h1 … w_hI, u_h1 … u_hH, b_h) — input weights, context weights, bias — then the output
/// block, O rows of (v_o1 … v_oH, c_o).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ElmanShape {
    inputs: usize,
    hidden: usize,
    outputs: usize,
}

impl ElmanShape {
    fn row_width(&self) -> usize {
        self.inputs + self.hidden + 1
    }

    fn hidden_len(&self) -> usize {
        self.hidden * self.row_width()
    }

    fn n_weights(&self) -> usize {
        self.hidden_len() + self.outputs * (self.hidden + 1)
    }

    /// One step in standardised units: `next` = tanh(W x + U prev + b). The one step of
    /// training and run time.
    #[inline]
    fn step(&self, w: &[f64], x: &[f64], prev: &[f64], next: &mut [f64]) {
        let (ni, nh, width) = (self.inputs, self.hidden, self.row_width());
        for h in 0..nh {
            let row = &w[h * width..(h + 1) * width];
            let mut z = row[ni + nh];
            for i in 0..ni {
                z += row[i] * x[i];
            }
            for k in 0..nh {
                z += row[ni + k] * prev[k];
            }
            next[h] = z.tanh();
        }
    }

    /// ỹ = V a + c.
    #[inline]
    fn output(&self, w: &[f64], a: &[f64], y: &mut [f64]) {
        let nh = self.hidden;
        let out = &w[self.hidden_len()..];
        for o in 0..self.outputs {
            let row = &out[o * (nh + 1)..(o + 1) * (nh + 1)];
            let mut s = row[nh];
            for h in 0..nh {
                s += row[h] * a[h];
            }
            y[o] = s;
        }
    }

    /// The window of standardised rows `x(0) … x(n − 1)` (oldest first, context 0 before
    /// the first): the activations after every step into `acts[1..=n]` (`acts[0]` = 0) and
    /// the outputs into `y`.
    #[inline]
    fn forward_window<'x>(
        &self,
        w: &[f64],
        n: usize,
        x: impl Fn(usize) -> &'x [f64],
        acts: &mut [[f64; MAX_HIDDEN]; MAX_SEQUENCE + 1],
        y: &mut [f64],
    ) {
        acts[0] = [0.0; MAX_HIDDEN];
        for t in 0..n {
            let (done, rest) = acts.split_at_mut(t + 1);
            self.step(w, x(t), &done[t], &mut rest[0]);
        }
        self.output(w, &acts[n], y);
    }

    /// Rows ∂ỹ_o/∂w (o = 0..O) of one window into `j` (O × n_weights, row-major) by
    /// backpropagation through time, given the activations of [`Self::forward_window`]:
    /// δ_n = v_o ⊙ (1 − a_n²), δ_{t−1} = (Uᵀ δ_t) ⊙ (1 − a_{t−1}²); step t adds δ_t x̃_t to
    /// the input weights, δ_t a_{t−1} to the context weights and δ_t to the biases.
    fn jacobian_rows<'x>(
        &self,
        w: &[f64],
        n: usize,
        x: impl Fn(usize) -> &'x [f64],
        acts: &[[f64; MAX_HIDDEN]; MAX_SEQUENCE + 1],
        j: &mut [f64],
    ) {
        let (ni, nh, width, p) = (self.inputs, self.hidden, self.row_width(), self.n_weights());
        let off = self.hidden_len();
        for o in 0..self.outputs {
            let r = &mut j[o * p..(o + 1) * p];
            r.iter_mut().for_each(|v| *v = 0.0);
            let v = &w[off + o * (nh + 1)..off + (o + 1) * (nh + 1)];
            let mut delta = [0.0; MAX_HIDDEN];
            for h in 0..nh {
                delta[h] = v[h] * (1.0 - acts[n][h] * acts[n][h]);
            }
            for t in (1..=n).rev() {
                let (xt, prev) = (x(t - 1), &acts[t - 1]);
                for h in 0..nh {
                    let d = delta[h];
                    let row = &mut r[h * width..(h + 1) * width];
                    for i in 0..ni {
                        row[i] += d * xt[i];
                    }
                    for k in 0..nh {
                        row[ni + k] += d * prev[k];
                    }
                    row[ni + nh] += d;
                }
                if t > 1 {
                    let mut back = [0.0; MAX_HIDDEN];
                    for k in 0..nh {
                        let mut s = 0.0;
                        for h in 0..nh {
                            s += w[h * width + ni + k] * delta[h];
                        }
                        back[k] = s * (1.0 - prev[k] * prev[k]);
                    }
                    delta = back;
                }
            }
            let out = &mut r[off + o * (nh + 1)..off + (o + 1) * (nh + 1)];
            out[..nh].copy_from_slice(&acts[n][..nh]);
            out[nh] = 1.0;
        }
    }
}

/// A trained Elman network with its standardisation and sequence length.
#[derive(Debug, Clone, PartialEq)]
pub struct Elman {
    shape: ElmanShape,
    weights: Vec<f64>,
    input_mean: Vec<f64>,
    input_std: Vec<f64>,
    output_mean: Vec<f64>,
    output_std: Vec<f64>,
    sequence_length: usize,
}

impl Elman {
    /// Builds a network from its layers: `hidden_layer` is H rows of I + H + 1 values (the
    /// weights of the standardised inputs, of the H context activations, then the bias),
    /// `output_layer` O rows of H + 1, both flat row-major; `sequence_length` is the window
    /// L in 1..=[`MAX_SEQUENCE`]. Checks the sizes, finiteness and positive deviations.
    pub fn new(
        hidden_layer: &[f64],
        output_layer: &[f64],
        input_mean: Vec<f64>,
        input_std: Vec<f64>,
        output_mean: Vec<f64>,
        output_std: Vec<f64>,
        sequence_length: usize,
    ) -> Result<Self, AnnError> {
        let (ni, no) = (input_mean.len(), output_mean.len());
        if ni == 0 || no == 0 {
            return Err(AnnError::NoColumns);
        }
        if ni > MAX_ELMAN_INPUTS {
            return Err(AnnError::Length {
                what: "input_mean (at most 16 inputs)",
                expected: MAX_ELMAN_INPUTS,
                got: ni,
            });
        }
        if !(1..=MAX_SEQUENCE).contains(&sequence_length) {
            return Err(AnnError::SequenceLength {
                length: sequence_length,
            });
        }
        let len = |what, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(AnnError::Length {
                    what,
                    expected,
                    got,
                })
            }
        };
        len("input_std", ni, input_std.len())?;
        len("output_std", no, output_std.len())?;
        if output_layer.len() % no != 0 || output_layer.len() / no < 2 {
            return Err(AnnError::Shape {
                what: "output_layer",
                len: output_layer.len(),
                width: no,
            });
        }
        let nh = output_layer.len() / no - 1;
        if nh > MAX_HIDDEN {
            return Err(AnnError::Hidden { hidden: nh });
        }
        len("hidden_layer", nh * (ni + nh + 1), hidden_layer.len())?;
        check_parameters(
            hidden_layer,
            output_layer,
            [&input_mean[..], &output_mean[..]],
            [&input_std[..], &output_std[..]],
        )?;
        let mut weights = hidden_layer.to_vec();
        weights.extend_from_slice(output_layer);
        Ok(Self {
            shape: ElmanShape {
                inputs: ni,
                hidden: nh,
                outputs: no,
            },
            weights,
            input_mean,
            input_std,
            output_mean,
            output_std,
            sequence_length,
        })
    }

    pub fn n_inputs(&self) -> usize {
        self.shape.inputs
    }

    pub fn n_hidden(&self) -> usize {
        self.shape.hidden
    }

    pub fn n_outputs(&self) -> usize {
        self.shape.outputs
    }

    /// The window L: the network reads at most the last L input rows.
    pub fn sequence_length(&self) -> usize {
        self.sequence_length
    }

    /// H × (I + H + 1) row-major: per hidden neuron the weights of the standardised inputs,
    /// of the context (the previous step's activations), then its bias.
    pub fn hidden_layer(&self) -> &[f64] {
        &self.weights[..self.shape.hidden_len()]
    }

    /// O × (H + 1) row-major: per output the weights of the hidden activations, then its
    /// bias (standardised output units).
    pub fn output_layer(&self) -> &[f64] {
        &self.weights[self.shape.hidden_len()..]
    }

    pub fn input_mean(&self) -> &[f64] {
        &self.input_mean
    }

    pub fn input_std(&self) -> &[f64] {
        &self.input_std
    }

    pub fn output_mean(&self) -> &[f64] {
        &self.output_mean
    }

    pub fn output_std(&self) -> &[f64] {
        &self.output_std
    }

    /// The outputs (data units) after the rows `rows(0) … rows(n − 1)`, oldest first, the
    /// context 0 before the first. Allocates nothing. The one run of a window for
    /// [`Self::predict_window`] and [`ElmanWindow::predict`].
    fn run<'x>(&self, n: usize, rows: impl Fn(usize) -> &'x [f64], out: &mut [f64]) {
        let s = self.shape;
        let (mut prev, mut next) = ([0.0; MAX_HIDDEN], [0.0; MAX_HIDDEN]);
        let mut x = [0.0; MAX_ELMAN_INPUTS];
        for t in 0..n {
            let row = rows(t);
            for i in 0..s.inputs {
                x[i] = (row[i] - self.input_mean[i]) / self.input_std[i];
            }
            s.step(&self.weights, &x[..s.inputs], &prev, &mut next);
            std::mem::swap(&mut prev, &mut next);
        }
        let mut y = [0.0; MAX_HIDDEN];
        s.output(&self.weights, &prev, &mut y[..s.outputs]);
        for o in 0..s.outputs {
            out[o] = self.output_mean[o] + self.output_std[o] * y[o];
        }
    }

    /// The outputs after a window of input rows (row-major, n × I, oldest first; 1 ≤ n ≤ L,
    /// a longer window is refused). Allocates nothing.
    pub fn predict_window(&self, window: &[f64], out: &mut [f64]) -> Result<(), AnnError> {
        let ni = self.shape.inputs;
        if window.len() % ni != 0 {
            return Err(AnnError::Shape {
                what: "window",
                len: window.len(),
                width: ni,
            });
        }
        let n = window.len() / ni;
        if n == 0 || n > self.sequence_length {
            return Err(AnnError::Length {
                what: "window rows (1..=sequence length)",
                expected: self.sequence_length,
                got: n,
            });
        }
        if out.len() != self.shape.outputs {
            return Err(AnnError::Length {
                what: "output",
                expected: self.shape.outputs,
                got: out.len(),
            });
        }
        self.run(n, |t| &window[t * ni..(t + 1) * ni], out);
        Ok(())
    }
}

/// The run-time window of an Elman network: the last L input rows in a fixed ring,
/// allocated once. [`ElmanWindow::push`] adds a tick's row (overwriting the oldest when
/// full), [`ElmanWindow::reset`] empties it (a gap in the features), and
/// [`ElmanWindow::predict`] runs the network over the rows held, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct ElmanWindow {
    rows: Vec<f64>,
    width: usize,
    capacity: usize,
    len: usize,
    /// Where the next row goes.
    next: usize,
}

impl ElmanWindow {
    /// An empty window for `net` (its inputs wide, its sequence length long).
    pub fn new(net: &Elman) -> Self {
        Self {
            rows: vec![0.0; net.sequence_length * net.shape.inputs],
            width: net.shape.inputs,
            capacity: net.sequence_length,
            len: 0,
            next: 0,
        }
    }

    /// Rows held (at most the sequence length).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn reset(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// Adds a row of the network's width (a row of another width is refused).
    pub fn push(&mut self, row: &[f64]) -> Result<(), AnnError> {
        if row.len() != self.width {
            return Err(AnnError::Length {
                what: "window row",
                expected: self.width,
                got: row.len(),
            });
        }
        let at = self.next * self.width;
        self.rows[at..at + self.width].copy_from_slice(row);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// The outputs after the rows held; refused when empty or when `net` is not the network
    /// the window was made for. Allocates nothing.
    pub fn predict(&self, net: &Elman, out: &mut [f64]) -> Result<(), AnnError> {
        if net.shape.inputs != self.width || net.sequence_length != self.capacity {
            return Err(AnnError::Length {
                what: "window (made for another network)",
                expected: self.capacity,
                got: net.sequence_length,
            });
        }
        if self.len == 0 {
            return Err(AnnError::NoTrainingRows);
        }
        if out.len() != net.shape.outputs {
            return Err(AnnError::Length {
                what: "output",
                expected: net.shape.outputs,
                got: out.len(),
            });
        }
        let (cap, w, len) = (self.capacity, self.width, self.len);
        let oldest = (self.next + cap - len) % cap;
        net.run(
            len,
            |t| {
                let r = (oldest + t) % cap;
                &self.rows[r * w..(r + 1) * w]
            },
            out,
        );
        Ok(())
    }
}

/// A sequence data set: input rows (N × `n_inputs`, in time order), per row the first row
/// of its stretch (windows never reach before it), and the samples: the row a sample's
/// window ends at and its target (S × `n_outputs`). Checked for shape, finiteness and
/// consistent stretches.
#[derive(Debug, Clone, Copy)]
pub struct Sequences<'a> {
    inputs: &'a [f64],
    first: &'a [usize],
    ends: &'a [usize],
    targets: &'a [f64],
    n_inputs: usize,
    n_outputs: usize,
}

impl<'a> Sequences<'a> {
    pub fn new(
        inputs: &'a [f64],
        first: &'a [usize],
        ends: &'a [usize],
        targets: &'a [f64],
        n_inputs: usize,
        n_outputs: usize,
    ) -> Result<Self, AnnError> {
        if n_inputs == 0 || n_outputs == 0 {
            return Err(AnnError::NoColumns);
        }
        if n_inputs > MAX_ELMAN_INPUTS {
            return Err(AnnError::Length {
                what: "inputs (at most 16 columns)",
                expected: MAX_ELMAN_INPUTS,
                got: n_inputs,
            });
        }
        for (what, v, w) in [
            ("inputs", inputs, n_inputs),
            ("targets", targets, n_outputs),
        ] {
            if v.len() % w != 0 {
                return Err(AnnError::Shape {
                    what,
                    len: v.len(),
                    width: w,
                });
            }
            if let Some(p) = v.iter().position(|x| !x.is_finite()) {
                return Err(AnnError::NonFinite {
                    what,
                    row: p / w,
                    column: p % w,
                });
            }
        }
        let rows = inputs.len() / n_inputs;
        if first.len() != rows {
            return Err(AnnError::Length {
                what: "first (one per input row)",
                expected: rows,
                got: first.len(),
            });
        }
        // A stretch starts at its own first row and runs on contiguously.
        for (r, &f) in first.iter().enumerate() {
            let ok = f == r || (r > 0 && f == first[r - 1]);
            if !ok {
                return Err(AnnError::RowIndex { row: f, rows });
            }
        }
        if ends.len() != targets.len() / n_outputs {
            return Err(AnnError::Rows {
                inputs: ends.len(),
                targets: targets.len() / n_outputs,
            });
        }
        if let Some(&row) = ends.iter().find(|&&e| e >= rows) {
            return Err(AnnError::RowIndex { row, rows });
        }
        Ok(Self {
            inputs,
            first,
            ends,
            targets,
            n_inputs,
            n_outputs,
        })
    }

    /// Samples (windows).
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    pub fn n_rows(&self) -> usize {
        self.inputs.len() / self.n_inputs
    }

    pub fn target(&self, sample: usize) -> &[f64] {
        &self.targets[sample * self.n_outputs..(sample + 1) * self.n_outputs]
    }

    /// The rows `start..=end` of `sample`'s window of at most `length` rows: it ends at the
    /// sample's row and never starts before its stretch.
    pub fn window(&self, sample: usize, length: usize) -> (usize, usize) {
        let end = self.ends[sample];
        let start = self.first[end].max((end + 1).saturating_sub(length.max(1)));
        (start, end)
    }

    /// The window's input rows, flat (for [`Elman::predict_window`]).
    pub fn window_rows(&self, sample: usize, length: usize) -> &[f64] {
        let (s, e) = self.window(sample, length);
        &self.inputs[s * self.n_inputs..(e + 1) * self.n_inputs]
    }

    fn check(&self, samples: &[usize]) -> Result<(), AnnError> {
        match samples.iter().find(|&&s| s >= self.len()) {
            Some(&row) => Err(AnnError::RowIndex {
                row,
                rows: self.len(),
            }),
            None => Ok(()),
        }
    }

    /// Mean NMSE over the outputs of `net` on `samples`, each window run through
    /// [`Elman::predict_window`] (the run-time path, data units).
    pub fn nmse(&self, net: &Elman, samples: &[usize]) -> Result<f64, AnnError> {
        self.check(samples)?;
        let no = self.n_outputs;
        let mut predicted = vec![0.0; samples.len() * no];
        for (k, &s) in samples.iter().enumerate() {
            net.predict_window(
                self.window_rows(s, net.sequence_length),
                &mut predicted[k * no..(k + 1) * no],
            )?;
        }
        mean_output_nmse(&predicted, no, samples.iter().map(|&s| self.target(s)))
    }
}

/// Standardised copies: every input row (windows reach rows outside the samples' ends) and
/// the targets of some samples with their windows.
struct SeqBlock<'a> {
    shape: ElmanShape,
    /// All input rows, standardised.
    x: &'a [f64],
    /// (start, end) row of each sample's window.
    windows: Vec<(usize, usize)>,
    t: Vec<f64>,
}

impl SeqBlock<'_> {
    fn row(&self, r: usize) -> &[f64] {
        let ni = self.shape.inputs;
        &self.x[r * ni..(r + 1) * ni]
    }
}

impl LmProblem for SeqBlock<'_> {
    fn residuals(&self) -> usize {
        self.windows.len() * self.shape.outputs
    }

    fn sse(&self, w: &[f64]) -> f64 {
        let mut acts = [[0.0; MAX_HIDDEN]; MAX_SEQUENCE + 1];
        let mut y = [0.0; MAX_HIDDEN];
        let no = self.shape.outputs;
        let mut total = 0.0;
        for (k, &(s, e)) in self.windows.iter().enumerate() {
            self.shape
                .forward_window(w, e + 1 - s, |t| self.row(s + t), &mut acts, &mut y[..no]);
            for o in 0..no {
                let d = self.t[k * no + o] - y[o];
                total += d * d;
            }
        }
        total
    }

    fn jacobian(&self, w: &[f64], j: &mut DMatrix<f64>, e: &mut DVector<f64>) {
        let (no, p) = (self.shape.outputs, self.shape.n_weights());
        let mut acts = [[0.0; MAX_HIDDEN]; MAX_SEQUENCE + 1];
        let mut y = [0.0; MAX_HIDDEN];
        let mut rows = vec![0.0; no * p];
        for (k, &(s, end)) in self.windows.iter().enumerate() {
            let n = end + 1 - s;
            self.shape
                .forward_window(w, n, |t| self.row(s + t), &mut acts, &mut y[..no]);
            self.shape
                .jacobian_rows(w, n, |t| self.row(s + t), &acts, &mut rows);
            for o in 0..no {
                let r = k * no + o;
                e[r] = self.t[r] - y[o];
                for c in 0..p {
                    j[(r, c)] = rows[o * p + c];
                }
            }
        }
    }
}

/// A trained Elman network and its history (as [`super::LmFit`]).
#[derive(Debug, Clone)]
pub struct ElmanFit {
    /// The best-validation weights (the last ones without validation samples).
    pub net: Elman,
    pub epochs: usize,
    pub best_epoch: usize,
    pub stop: LmStop,
    pub training_sse: Vec<f64>,
    pub validation_sse: Vec<f64>,
    pub rejected_steps: usize,
}

fn mean_std(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.clone().count() as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Start: the input weights of each hidden row by Nguyen–Widrow (uniform in [−1, 1]
/// rescaled to length β = 0.7 H^(1/I), bias uniform in [−β, β], as the feedforward nets),
/// the context weights uniform in ±0.5/√H (a row of U has norm ≈ 0.29 whatever H, so the
/// context starts as a mild echo that neither saturates nor dominates the inputs), the
/// output weights and biases uniform in [−0.5, 0.5].
fn initial_weights(shape: &ElmanShape, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let (ni, nh, width) = (shape.inputs, shape.hidden, shape.row_width());
    let beta = 0.7 * (nh as f64).powf(1.0 / ni as f64);
    let context = 0.5 / (nh as f64).sqrt();
    let mut w = vec![0.0; shape.n_weights()];
    for h in 0..nh {
        let row = &mut w[h * width..(h + 1) * width];
        let mut norm: f64 = 0.0;
        for v in row[..ni].iter_mut() {
            *v = rng.random_range(-1.0..1.0);
            norm += *v * *v;
        }
        let norm = norm.sqrt().max(f64::MIN_POSITIVE);
        for v in row[..ni].iter_mut() {
            *v *= beta / norm;
        }
        for v in row[ni..ni + nh].iter_mut() {
            *v = rng.random_range(-context..context);
        }
        row[ni + nh] = rng.random_range(-beta..beta);
    }
    for v in w[shape.hidden_len()..].iter_mut() {
        *v = rng.random_range(-0.5..0.5);
    }
    w
}

/// The case of the hidden-size selection's runs (the cross-validation's are its folds).
const HIDDEN_CASE: usize = 0xFFFF;

/// The random stream of one training case: distinct for every (hidden, length, case), so
/// no two runs of a selection share their starts and each is reproducible on its own.
fn stream(hidden: usize, length: usize, case: usize) -> u64 {
    ((hidden as u64) << 32) | ((length as u64) << 16) | case as u64
}

/// Trains an Elman network with `hidden` neurons and windows of at most `length` rows on
/// the `train` samples (standardisation from their end rows and targets), early-stopped on
/// the `validation` samples (may be empty: no early stop, the last weights kept). `case`
/// picks the random stream among the runs of one selection.
#[allow(clippy::too_many_arguments)]
pub fn train_elman(
    seqs: &Sequences,
    length: usize,
    hidden: usize,
    train: &[usize],
    validation: &[usize],
    config: &LmConfig,
    case: usize,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<ElmanFit, AnnError> {
    if hidden == 0 || hidden > MAX_HIDDEN {
        return Err(AnnError::Hidden { hidden });
    }
    if !(1..=MAX_SEQUENCE).contains(&length) {
        return Err(AnnError::SequenceLength { length });
    }
    if train.is_empty() {
        return Err(AnnError::NoTrainingRows);
    }
    seqs.check(train)?;
    seqs.check(validation)?;
    let (ni, no) = (seqs.n_inputs, seqs.n_outputs);
    let (mut in_mean, mut in_std, mut out_mean, mut out_std) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..ni {
        let (m, sd) = mean_std(train.iter().map(|&s| seqs.inputs[seqs.ends[s] * ni + i]));
        in_mean.push(m);
        // A constant input carries nothing; std 1 maps it to 0 (as the feedforward nets).
        in_std.push(if sd > 0.0 { sd } else { 1.0 });
    }
    for o in 0..no {
        let (m, sd) = mean_std(train.iter().map(|&s| seqs.target(s)[o]));
        if !(sd > 0.0) {
            return Err(AnnError::ConstantOutput { output: o });
        }
        out_mean.push(m);
        out_std.push(sd);
    }
    // The same expression as `Elman::run`, so training sees the bits run time computes.
    let x: Vec<f64> = seqs
        .inputs
        .chunks_exact(ni)
        .flat_map(|row| {
            (0..ni)
                .map(|i| (row[i] - in_mean[i]) / in_std[i])
                .collect::<Vec<_>>()
        })
        .collect();
    let shape = ElmanShape {
        inputs: ni,
        hidden,
        outputs: no,
    };
    let (t_mean, t_std) = (&out_mean, &out_std);
    let block = |samples: &[usize]| SeqBlock {
        shape,
        x: &x,
        windows: samples.iter().map(|&s| seqs.window(s, length)).collect(),
        t: samples
            .iter()
            .flat_map(|&s| (0..no).map(move |o| (seqs.target(s)[o] - t_mean[o]) / t_std[o]))
            .collect(),
    };
    let (train_block, validation_block) = (block(train), block(validation));
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(stream(hidden, length, case));
    let mut best: Option<(f64, Vec<f64>, super::lm::LmRun)> = None;
    for init in 0..config.initialisations.max(1) {
        let w0 = initial_weights(&shape, &mut rng);
        let (w, run) = lm_run(
            hidden,
            w0,
            &train_block,
            &validation_block,
            config,
            &mut |e| {
                on_epoch(&EpochProgress {
                    initialisation: init,
                    ..*e
                })
            },
        );
        let score = if validation.is_empty() {
            *run.training_sse.last().expect("initial SSE")
        } else {
            run.validation_sse[run.best_epoch]
        };
        if best.as_ref().is_none_or(|(b, _, _)| score < *b) {
            best = Some((score, w, run));
        }
    }
    let (_, w, run) = best.expect("at least one initialisation");
    Ok(ElmanFit {
        net: Elman {
            shape,
            weights: w,
            input_mean: in_mean,
            input_std: in_std,
            output_mean: out_mean,
            output_std: out_std,
            sequence_length: length,
        },
        epochs: run.epochs,
        best_epoch: run.best_epoch,
        stop: run.stop,
        training_sse: run.training_sse,
        validation_sse: run.validation_sse,
        rejected_steps: run.rejected_steps,
    })
}

/// One candidate sequence length of a cross-validation: the test NMSE of each fold (its
/// episodes held out) and their mean.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceLengthPoint {
    pub sequence_length: usize,
    /// The hidden size the cross-validation trained.
    pub hidden: usize,
    pub cv_nmse: f64,
    pub fold_nmse: Vec<f64>,
}

/// Scores every length in `lengths` by `folds`-fold cross-validation by trajectory
/// (`groups`: one id per sample, whole groups held out; shuffled with `config.seed`) with
/// `hidden` neurons. Each fold's training groups are split 75/25 (by group) into training
/// and early-stopping samples. Returns the points in the order of `lengths`; `progress` sees
/// one unit per (length, fold) trained.
pub fn select_sequence_length(
    seqs: &Sequences,
    groups: &[usize],
    lengths: &[usize],
    hidden: usize,
    folds: usize,
    config: &LmConfig,
    progress: &Progress,
) -> Result<Vec<SequenceLengthPoint>, AnnError> {
    if groups.len() != seqs.len() {
        return Err(AnnError::Groups {
            rows: seqs.len(),
            got: groups.len(),
        });
    }
    if lengths.is_empty() {
        return Err(AnnError::EmptyRange);
    }
    let splits = k_fold_by_group(groups, folds, config.seed)?;
    let mut inner = Vec::with_capacity(splits.len());
    for (f, split) in splits.iter().enumerate() {
        let g: Vec<usize> = split.train.iter().map(|&s| groups[s]).collect();
        let part = holdout_by_group(&g, 0.75, config.seed.wrapping_add(f as u64 + 1))?;
        let pick = |idx: &[usize]| idx.iter().map(|&k| split.train[k]).collect::<Vec<_>>();
        inner.push((pick(&part.train), pick(&part.test), split.test.clone()));
    }
    let cases: Vec<(usize, usize)> = lengths
        .iter()
        .flat_map(|&l| (0..folds).map(move |f| (l, f)))
        .collect();
    let stage = progress.stage("sequence length by CV", cases.len() as u64);
    let scores = map_ordered(
        &cases,
        |_, &(length, fold), _report: &dyn Fn(())| -> Result<f64, AnnError> {
            let (train, validation, test) = &inner[fold];
            let fit = train_elman(
                seqs,
                length,
                hidden,
                train,
                validation,
                config,
                fold,
                &mut |_| {},
            )?;
            let score = seqs.nmse(&fit.net, test)?;
            stage.set_message(format_args!("L {length} fold {fold}: NMSE {score:.4}"));
            stage.inc(1);
            Ok(score)
        },
        &mut |_| {},
    );
    let mut points: Vec<SequenceLengthPoint> = lengths
        .iter()
        .map(|&l| SequenceLengthPoint {
            sequence_length: l,
            hidden,
            cv_nmse: 0.0,
            fold_nmse: Vec::with_capacity(folds),
        })
        .collect();
    for ((k, _), score) in cases.iter().enumerate().zip(scores) {
        points[k / folds].fold_nmse.push(score?);
    }
    for p in &mut points {
        p.cv_nmse = p.fold_nmse.iter().sum::<f64>() / folds as f64;
    }
    Ok(points)
}

/// The length of the lowest cross-validation NMSE (ties: the shorter window).
pub fn best_sequence_length(points: &[SequenceLengthPoint]) -> Option<usize> {
    let mut best: Option<&SequenceLengthPoint> = None;
    for p in points {
        let better = best.is_none_or(|b| {
            p.cv_nmse < b.cv_nmse
                || (p.cv_nmse == b.cv_nmse && p.sequence_length < b.sequence_length)
        });
        if better {
            best = Some(p);
        }
    }
    best.map(|p| p.sequence_length)
}

/// The Elman network of the lowest test NMSE over the hidden sizes, the curve and the
/// split (as [`super::HiddenSelection`]).
#[derive(Debug, Clone)]
pub struct ElmanHiddenSelection {
    pub best: ElmanFit,
    pub curve: Vec<HiddenPoint>,
    pub split: ThreeWaySplit,
}

/// One network per hidden size in `hidden` with windows of `length` on a 60/20/20 split by
/// trajectory (`groups`, shuffled with `config.seed`), the lowest test NMSE kept (ties: the
/// smaller network), as `select_hidden` does for the feedforward networks.
pub fn select_hidden_elman(
    seqs: &Sequences,
    groups: &[usize],
    length: usize,
    hidden: RangeInclusive<usize>,
    config: &LmConfig,
    progress: &Progress,
) -> Result<ElmanHiddenSelection, AnnError> {
    if groups.len() != seqs.len() {
        return Err(AnnError::Groups {
            rows: seqs.len(),
            got: groups.len(),
        });
    }
    if hidden.is_empty() {
        return Err(AnnError::EmptyRange);
    }
    let split = train_validation_test_by_group(groups, 0.6, 0.2, config.seed)?;
    let sizes: Vec<usize> = hidden.collect();
    let stage = progress.stage("LM+BPTT, hidden sizes", sizes.len() as u64);
    let fits = map_ordered(
        &sizes,
        |_, &h, _report: &dyn Fn(())| -> Result<(HiddenPoint, ElmanFit), AnnError> {
            let fit = train_elman(
                seqs,
                length,
                h,
                &split.train,
                &split.validation,
                config,
                HIDDEN_CASE,
                &mut |_| {},
            )?;
            let point = HiddenPoint {
                hidden: h,
                training_nmse: seqs.nmse(&fit.net, &split.train)?,
                validation_nmse: seqs.nmse(&fit.net, &split.validation)?,
                test_nmse: seqs.nmse(&fit.net, &split.test)?,
                epochs: fit.epochs,
                best_epoch: fit.best_epoch,
                stop: fit.stop,
            };
            stage.set_message(format_args!(
                "hidden {h} done: test NMSE {:.4}",
                point.test_nmse
            ));
            stage.inc(1);
            Ok((point, fit))
        },
        &mut |_| {},
    );
    let mut curve = Vec::with_capacity(fits.len());
    let mut best: Option<(f64, ElmanFit)> = None;
    for result in fits {
        let (point, fit) = result?;
        curve.push(point);
        if best.as_ref().is_none_or(|(b, _)| point.test_nmse < *b) {
            best = Some((point.test_nmse, fit));
        }
    }
    Ok(ElmanHiddenSelection {
        best: best.expect("a non-empty range").1,
        curve,
        split,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::ann::{select_hidden, Samples};
    use rand_distr::{Distribution, StandardNormal};

    fn normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
        (0..n).map(|_| StandardNormal.sample(rng)).collect()
    }

    #[test]
    fn bptt_jacobian_matches_central_differences() {
        let shape = ElmanShape {
            inputs: 2,
            hidden: 4,
            outputs: 2,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let p = shape.n_weights();
        for n in [1, 2, 5, 9] {
            // Weights ×0.5 keep the tanh out of saturation, where every entry is tiny.
            let w: Vec<f64> = normal(&mut rng, p).iter().map(|v| 0.5 * v).collect();
            let x = normal(&mut rng, n * 2);
            let row = |t: usize| &x[t * 2..t * 2 + 2];
            let mut acts = [[0.0; MAX_HIDDEN]; MAX_SEQUENCE + 1];
            let mut y = [0.0; 2];
            shape.forward_window(&w, n, row, &mut acts, &mut y);
            let mut j = vec![0.0; 2 * p];
            shape.jacobian_rows(&w, n, row, &acts, &mut j);
            // Central differences: truncation ≈ h²/6·|f'''| ≈ 1e-11 and rounding ≈
            // 1e-16/h ≈ 1e-11, far below the 1e-6 asked, relative to max(|J|, 1e-3) (as
            // for the feedforward Jacobian: below 1e-3 a relative bound measures rounding).
            let h = 1e-5;
            for k in 0..p {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[k] += h;
                wm[k] -= h;
                let (mut yp, mut ym) = ([0.0; 2], [0.0; 2]);
                shape.forward_window(&wp, n, row, &mut acts, &mut yp);
                shape.forward_window(&wm, n, row, &mut acts, &mut ym);
                for o in 0..2 {
                    let fd = (yp[o] - ym[o]) / (2.0 * h);
                    let an = j[o * p + k];
                    let rel = (fd - an).abs() / an.abs().max(1e-3);
                    assert!(
                        rel <= 1e-6,
                        "n {n}, weight {k}, output {o}: BPTT {an}, differences {fd}"
                    );
                }
            }
            // The context weights matter only from the second step on.
            if n == 1 {
                let width = shape.row_width();
                for h in 0..shape.hidden {
                    for kk in 0..shape.hidden {
                        assert_eq!(j[h * width + shape.inputs + kk], 0.0);
                    }
                }
            }
        }
    }

    /// Inputs, first row per row, sample end rows, targets, episode per sample.
    type Task = (Vec<f64>, Vec<usize>, Vec<usize>, Vec<f64>, Vec<usize>);

    /// `episodes` sequences of `len` inputs uniform in [−1, 1], target x_{t−2} (the first
    /// two ticks of each have none and are not samples).
    fn delay_task(episodes: usize, len: usize, seed: u64) -> Task {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut x, mut first, mut ends, mut t, mut g) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for e in 0..episodes {
            let start = x.len();
            for k in 0..len {
                x.push(rng.random_range(-1.0..1.0));
                first.push(start);
                if k >= 2 {
                    ends.push(start + k);
                    t.push(x[start + k - 2]);
                    g.push(e);
                }
            }
        }
        (x, first, ends, t, g)
    }

    /// y_t = x_{t−2} with independent inputs: a feedforward network of x_t cannot do better
    /// than the mean (NMSE ≈ 1); the Elman network over a window of 4 must carry x_{t−2}
    /// through its context and reach a test NMSE below 0.02.
    #[test]
    fn elman_learns_a_two_step_delay_a_feedforward_net_cannot() {
        let (x, first, ends, t, g) = delay_task(30, 40, 5);
        let seqs = Sequences::new(&x, &first, &ends, &t, 1, 1).unwrap();
        let config = LmConfig {
            seed: 3,
            max_epochs: 300,
            ..Default::default()
        };
        let sel = select_hidden_elman(&seqs, &g, 4, 6..=6, &config, &Progress::quiet()).unwrap();
        let test = sel.curve[0].test_nmse;
        assert!(test < 0.02, "Elman test NMSE {test}: {:?}", sel.curve);
        // The feedforward network on the same samples: input x_t, target x_{t−2}.
        let ff_in: Vec<f64> = ends.iter().map(|&e| x[e]).collect();
        let s = Samples::new(&ff_in, &t, 1, 1).unwrap();
        let ff = select_hidden(&s, &g, 1..=6, &config, &Progress::quiet(), &mut |_| {}).unwrap();
        let ff_test = ff.best_point().test_nmse;
        assert!(ff_test > 0.9, "feedforward test NMSE {ff_test}");
    }

    /// The run-time ring (pushed tick by tick, reset at a stretch's start), the evaluation
    /// path (`predict_window` on the cut windows) and the training forward pass (standardised
    /// rows, as LM sees them) give the same bits for every sample.
    #[test]
    fn the_ring_the_window_and_the_training_pass_agree_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // Stretches of 7, 30 and 12 rows of 2 inputs; every row a sample (target random).
        let lens = [7, 30, 12];
        let rows: usize = lens.iter().sum();
        let x: Vec<f64> = normal(&mut rng, rows * 2)
            .iter()
            .map(|v| 3.0 * v + 1.0)
            .collect();
        let mut first = Vec::new();
        for (s, &l) in lens.iter().enumerate() {
            let start: usize = lens[..s].iter().sum();
            first.extend(std::iter::repeat_n(start, l));
        }
        let ends: Vec<usize> = (0..rows).collect();
        let t = normal(&mut rng, rows);
        let seqs = Sequences::new(&x, &first, &ends, &t, 2, 1).unwrap();
        let config = LmConfig {
            seed: 1,
            max_epochs: 5,
            ..Default::default()
        };
        let all: Vec<usize> = (0..rows).collect();
        for length in [1, 4, 16] {
            let fit = train_elman(&seqs, length, 3, &all, &[], &config, 0, &mut |_| {}).unwrap();
            let net = &fit.net;
            let mut window = ElmanWindow::new(net);
            let xs: Vec<f64> = x
                .chunks_exact(2)
                .flat_map(|r| {
                    (0..2)
                        .map(|i| (r[i] - net.input_mean[i]) / net.input_std[i])
                        .collect::<Vec<_>>()
                })
                .collect();
            let mut acts = [[0.0; MAX_HIDDEN]; MAX_SEQUENCE + 1];
            for r in 0..rows {
                if first[r] == r {
                    window.reset();
                }
                window.push(&x[r * 2..r * 2 + 2]).unwrap();
                let mut ring = [0.0];
                window.predict(net, &mut ring).unwrap();
                let mut cut = [0.0];
                net.predict_window(seqs.window_rows(r, length), &mut cut)
                    .unwrap();
                let (s, e) = seqs.window(r, length);
                let mut y = [0.0];
                net.shape.forward_window(
                    &net.weights,
                    e + 1 - s,
                    |k| &xs[(s + k) * 2..(s + k) * 2 + 2],
                    &mut acts,
                    &mut y,
                );
                let train = net.output_mean[0] + net.output_std[0] * y[0];
                assert_eq!(ring[0].to_bits(), cut[0].to_bits(), "L {length} row {r}");
                assert_eq!(ring[0].to_bits(), train.to_bits(), "L {length} row {r}");
                assert_eq!(window.len(), (r + 1 - first[r]).min(length));
            }
        }
        // The training SSE is that of these predictions (the same pass): recomputed in
        // data units and standardised by hand, 1e-9 relative (summation order).
        let fit = train_elman(&seqs, 4, 3, &all, &[], &config, 0, &mut |_| {}).unwrap();
        let net = &fit.net;
        let mut sse = 0.0;
        for r in 0..rows {
            let mut y = [0.0];
            net.predict_window(seqs.window_rows(r, 4), &mut y).unwrap();
            sse += ((t[r] - y[0]) / net.output_std[0]).powi(2);
        }
        let last = *fit.training_sse.last().unwrap();
        assert!((sse - last).abs() <= 1e-9 * last, "{sse} vs {last}");
    }

    #[test]
    fn lm_on_an_elman_never_accepts_a_worse_step_and_is_deterministic() {
        let (x, first, ends, t, _) = delay_task(6, 30, 2);
        let seqs = Sequences::new(&x, &first, &ends, &t, 1, 1).unwrap();
        let all: Vec<usize> = (0..seqs.len()).collect();
        let config = LmConfig {
            seed: 4,
            max_epochs: 40,
            mu_initial: 1e-9,
            ..Default::default()
        };
        let a = train_elman(&seqs, 3, 4, &all, &[], &config, 0, &mut |_| {}).unwrap();
        for w in a.training_sse.windows(2) {
            assert!(w[1] < w[0], "accepted {} after {}", w[1], w[0]);
        }
        let b = train_elman(&seqs, 3, 4, &all, &[], &config, 0, &mut |_| {}).unwrap();
        assert_eq!(a.net, b.net);
        let c = train_elman(&seqs, 3, 4, &all, &[], &config, 1, &mut |_| {}).unwrap();
        assert_ne!(a.net, c.net);
    }

    /// The cross-validation on the delay task: windows of 1 and 2 rows cannot see x_{t−2}
    /// (CV NMSE near 1), 3 and more can (far below), and the choice is the shortest of the
    /// lowest; the same table for 1 and 2 threads.
    #[test]
    fn cross_validation_finds_the_window_the_task_needs() {
        let (x, first, ends, t, g) = delay_task(15, 30, 8);
        let seqs = Sequences::new(&x, &first, &ends, &t, 1, 1).unwrap();
        let config = LmConfig {
            seed: 2,
            max_epochs: 200,
            ..Default::default()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                select_sequence_length(&seqs, &g, &[1, 2, 3, 6], 5, 3, &config, &Progress::quiet())
            })
            .unwrap()
        };
        let points = run(2);
        assert_eq!(points.len(), 4);
        assert!(
            points[0].cv_nmse > 0.8 && points[1].cv_nmse > 0.8,
            "{points:?}"
        );
        assert!(
            points[2].cv_nmse < 0.1 && points[3].cv_nmse < 0.1,
            "{points:?}"
        );
        for p in &points {
            assert_eq!(p.fold_nmse.len(), 3);
            let mean = p.fold_nmse.iter().sum::<f64>() / 3.0;
            assert_eq!(p.cv_nmse, mean);
        }
        let best = best_sequence_length(&points).unwrap();
        assert!(best == 3 || best == 6, "{best}");
        assert_eq!(points, run(1));
    }

    #[test]
    fn refuses_bad_networks_windows_and_data() {
        let ok = |l: usize| {
            Elman::new(
                &[1.0, 0.5, 0.0],
                &[1.0, 0.0],
                vec![0.0],
                vec![1.0],
                vec![0.0],
                vec![1.0],
                l,
            )
        };
        assert!(ok(3).is_ok());
        assert_eq!(ok(0).unwrap_err(), AnnError::SequenceLength { length: 0 });
        assert_eq!(ok(33).unwrap_err(), AnnError::SequenceLength { length: 33 });
        assert!(matches!(
            Elman::new(
                &[1.0, 0.0],
                &[1.0, 0.0],
                vec![0.0],
                vec![1.0],
                vec![0.0],
                vec![1.0],
                2
            ),
            Err(AnnError::Length {
                what: "hidden_layer",
                expected: 3,
                got: 2
            })
        ));
        let net = ok(3).unwrap();
        let mut out = [0.0];
        assert!(net.predict_window(&[0.1, 0.2, 0.3, 0.4], &mut out).is_err());
        assert!(net.predict_window(&[], &mut out).is_err());
        let mut w = ElmanWindow::new(&net);
        assert!(w.predict(&net, &mut out).is_err());
        assert!(w.push(&[1.0, 2.0]).is_err());
        // An inconsistent stretch (row 2 claims to start at 0 after row 1 started itself).
        assert!(Sequences::new(&[0.0, 1.0, 2.0], &[0, 1, 0], &[2], &[1.0], 1, 1).is_err());
        assert!(Sequences::new(&[0.0, 1.0], &[0, 0], &[2], &[1.0], 1, 1).is_err());
        assert!(Sequences::new(&[0.0, f64::NAN], &[0, 0], &[1], &[1.0], 1, 1).is_err());
    }
}
