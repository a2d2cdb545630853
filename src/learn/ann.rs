//! Feedforward neural networks with one tanh hidden layer and linear outputs, trained by
//! Levenberg–Marquardt as MATLAB's `trainlm` does (SPEC §6, thesis §5.3 and §6): the
//! scenario models and the ANN behaviors.
//!
//! The network works in standardised units: every input and output is shifted by its
//! training mean and divided by its training standard deviation (population, divide by N),
//! both stored in the model, so ỹ = W₂ tanh(W₁ x̃ + b₁) + b₂ and y = mean_y + std_y · ỹ.
//! Training minimises the sum of squared standardised errors: each epoch solves
//! (JᵀJ + μI) δ = Jᵀe by Cholesky (J = ∂ỹ/∂w over the training rows, e = t̃ − ỹ) and
//! accepts w + δ only if it lowers the training SSE (μ × 0.1), else raises μ × 10 and
//! solves again; it stops when μ > 1e10, after `max_epochs`, when ‖Jᵀe‖ < 1e-7 (MATLAB's
//! `min_grad` on its `normgX`), or when the validation SSE has been above its best for 6
//! consecutive epochs (MATLAB's `max_fail`), and returns the best-validation weights.
//! Weights start by Nguyen–Widrow, seeded (ChaCha8, one stream per hidden size).
//!
//! The hidden size is chosen over a range (1..=9 in the thesis) by the test NMSE of a
//! 60/20/20 train/validation/test split by trajectory (`metrics`), never by sample.
//! [`Ann::predict`] is the control-loop query: it allocates nothing (the hidden
//! activations live on the stack, at most [`MAX_HIDDEN`]).

use std::ops::RangeInclusive;

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::metrics::{nmse, train_validation_test_by_group, MetricsError, ThreeWaySplit};

/// Largest hidden layer: the thesis uses 1–9; the stack buffer of [`Ann::predict`] is this
/// long.
pub const MAX_HIDDEN: usize = 32;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AnnError {
    #[error("at least one input and one output are needed")]
    NoColumns,
    #[error("{what} has {len} values, not a multiple of its {width} columns")]
    Shape {
        what: &'static str,
        len: usize,
        width: usize,
    },
    #[error("the inputs have {inputs} rows, the targets {targets}")]
    Rows { inputs: usize, targets: usize },
    #[error("{what} row {row}, column {column} is not finite")]
    NonFinite {
        what: &'static str,
        row: usize,
        column: usize,
    },
    #[error("{hidden} hidden neurons: must be 1..={MAX_HIDDEN}")]
    Hidden { hidden: usize },
    #[error("no hidden sizes to try")]
    EmptyRange,
    #[error("row {row} is out of range ({rows} rows)")]
    RowIndex { row: usize, rows: usize },
    #[error("no training rows")]
    NoTrainingRows,
    #[error("output {output} is constant on the training rows: there is nothing to learn")]
    ConstantOutput { output: usize },
    #[error("{what}: expected {expected} values, got {got}")]
    Length {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{what} must be finite and positive")]
    NotPositive { what: &'static str },
    #[error("{what} is not finite")]
    NonFiniteParameter { what: &'static str },
    #[error("groups: {got} ids for {rows} rows")]
    Groups { rows: usize, got: usize },
    #[error(transparent)]
    Metrics(#[from] MetricsError),
}

/// Layer sizes and the layout of the flat weight vector: the hidden block first, H rows of
/// (w_h1 … w_hI, b_h), then the output block, O rows of (v_o1 … v_oH, c_o).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Shape {
    inputs: usize,
    hidden: usize,
    outputs: usize,
}

impl Shape {
    fn hidden_len(&self) -> usize {
        self.hidden * (self.inputs + 1)
    }

    fn n_weights(&self) -> usize {
        self.hidden_len() + self.outputs * (self.hidden + 1)
    }

    /// Standardised forward pass of one row: hidden activations into `a`, outputs into `y`.
    #[inline]
    fn forward(&self, w: &[f64], x: &[f64], a: &mut [f64], y: &mut [f64]) {
        let (ni, nh) = (self.inputs, self.hidden);
        for h in 0..nh {
            let row = &w[h * (ni + 1)..(h + 1) * (ni + 1)];
            let mut z = row[ni];
            for i in 0..ni {
                z += row[i] * x[i];
            }
            a[h] = z.tanh();
        }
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

    /// Rows ∂ỹ_o/∂w (o = 0..O) of one sample into `j` (O × n_weights, row-major), given its
    /// hidden activations `a`: ∂ỹ_o/∂v_oh = a_h, ∂ỹ_o/∂c_o = 1, ∂ỹ_o/∂w_hi =
    /// v_oh (1 − a_h²) x̃_i, ∂ỹ_o/∂b_h = v_oh (1 − a_h²); every other entry is 0.
    #[inline]
    fn jacobian_rows(&self, w: &[f64], x: &[f64], a: &[f64], j: &mut [f64]) {
        let (ni, nh, p) = (self.inputs, self.hidden, self.n_weights());
        let off = self.hidden_len();
        for o in 0..self.outputs {
            let r = &mut j[o * p..(o + 1) * p];
            r.iter_mut().for_each(|v| *v = 0.0);
            let v = &w[off + o * (nh + 1)..off + (o + 1) * (nh + 1)];
            for h in 0..nh {
                let d = v[h] * (1.0 - a[h] * a[h]);
                let row = &mut r[h * (ni + 1)..(h + 1) * (ni + 1)];
                for i in 0..ni {
                    row[i] = d * x[i];
                }
                row[ni] = d;
            }
            let out = &mut r[off + o * (nh + 1)..off + (o + 1) * (nh + 1)];
            out[..nh].copy_from_slice(&a[..nh]);
            out[nh] = 1.0;
        }
    }
}

/// A trained network with its standardisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Ann {
    shape: Shape,
    weights: Vec<f64>,
    input_mean: Vec<f64>,
    input_std: Vec<f64>,
    output_mean: Vec<f64>,
    output_std: Vec<f64>,
}

impl Ann {
    /// Builds a network from its layers: `hidden_layer` is H rows of I + 1 values (the
    /// weights of the standardised inputs, then the bias), `output_layer` O rows of H + 1
    /// (the weights of the hidden activations, then the bias), both flat row-major. Checks
    /// the sizes, finiteness and positive standard deviations.
    pub fn new(
        hidden_layer: &[f64],
        output_layer: &[f64],
        input_mean: Vec<f64>,
        input_std: Vec<f64>,
        output_mean: Vec<f64>,
        output_std: Vec<f64>,
    ) -> Result<Self, AnnError> {
        let (ni, no) = (input_mean.len(), output_mean.len());
        if ni == 0 || no == 0 {
            return Err(AnnError::NoColumns);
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
        if hidden_layer.len() % (ni + 1) != 0 {
            return Err(AnnError::Shape {
                what: "hidden_layer",
                len: hidden_layer.len(),
                width: ni + 1,
            });
        }
        let nh = hidden_layer.len() / (ni + 1);
        if nh == 0 || nh > MAX_HIDDEN {
            return Err(AnnError::Hidden { hidden: nh });
        }
        len("output_layer", no * (nh + 1), output_layer.len())?;
        let finite = |what, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(AnnError::NonFiniteParameter { what })
            }
        };
        finite("hidden_layer", hidden_layer)?;
        finite("output_layer", output_layer)?;
        finite("input_mean", &input_mean)?;
        finite("output_mean", &output_mean)?;
        for (what, s) in [("input_std", &input_std), ("output_std", &output_std)] {
            if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(AnnError::NotPositive { what });
            }
        }
        let mut weights = hidden_layer.to_vec();
        weights.extend_from_slice(output_layer);
        Ok(Self {
            shape: Shape {
                inputs: ni,
                hidden: nh,
                outputs: no,
            },
            weights,
            input_mean,
            input_std,
            output_mean,
            output_std,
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

    /// H × (I + 1) row-major: per hidden neuron the weights of the standardised inputs,
    /// then its bias.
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

    /// The outputs for one input row, in data units. Allocates nothing; refuses buffers of
    /// the wrong length.
    pub fn predict(&self, input: &[f64], out: &mut [f64]) -> Result<(), AnnError> {
        let s = self.shape;
        if input.len() != s.inputs {
            return Err(AnnError::Length {
                what: "input",
                expected: s.inputs,
                got: input.len(),
            });
        }
        if out.len() != s.outputs {
            return Err(AnnError::Length {
                what: "output",
                expected: s.outputs,
                got: out.len(),
            });
        }
        let mut a = [0.0; MAX_HIDDEN];
        let (ni, nh) = (s.inputs, s.hidden);
        for h in 0..nh {
            let row = &self.weights[h * (ni + 1)..(h + 1) * (ni + 1)];
            let mut z = row[ni];
            for i in 0..ni {
                z += row[i] * ((input[i] - self.input_mean[i]) / self.input_std[i]);
            }
            a[h] = z.tanh();
        }
        let layer = self.output_layer();
        for o in 0..s.outputs {
            let row = &layer[o * (nh + 1)..(o + 1) * (nh + 1)];
            let mut y = row[nh];
            for h in 0..nh {
                y += row[h] * a[h];
            }
            out[o] = self.output_mean[o] + self.output_std[o] * y;
        }
        Ok(())
    }

    /// Predictions for many rows (row-major, I columns in, O out); for evaluation, not for
    /// the control loop (it allocates the result).
    pub fn predict_rows(&self, inputs: &[f64]) -> Result<Vec<f64>, AnnError> {
        let (ni, no) = (self.shape.inputs, self.shape.outputs);
        if inputs.len() % ni != 0 {
            return Err(AnnError::Shape {
                what: "inputs",
                len: inputs.len(),
                width: ni,
            });
        }
        let mut out = vec![0.0; inputs.len() / ni * no];
        for (x, y) in inputs.chunks_exact(ni).zip(out.chunks_exact_mut(no)) {
            self.predict(x, y)?;
        }
        Ok(out)
    }
}

/// A data set for the network: row-major inputs (N × `n_inputs`) and targets
/// (N × `n_outputs`), checked for shape and finiteness.
#[derive(Debug, Clone, Copy)]
pub struct Samples<'a> {
    inputs: &'a [f64],
    targets: &'a [f64],
    n_inputs: usize,
    n_outputs: usize,
}

impl<'a> Samples<'a> {
    pub fn new(
        inputs: &'a [f64],
        targets: &'a [f64],
        n_inputs: usize,
        n_outputs: usize,
    ) -> Result<Self, AnnError> {
        if n_inputs == 0 || n_outputs == 0 {
            return Err(AnnError::NoColumns);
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
        let (ri, rt) = (inputs.len() / n_inputs, targets.len() / n_outputs);
        if ri != rt {
            return Err(AnnError::Rows {
                inputs: ri,
                targets: rt,
            });
        }
        Ok(Self {
            inputs,
            targets,
            n_inputs,
            n_outputs,
        })
    }

    pub fn len(&self) -> usize {
        self.inputs.len() / self.n_inputs
    }

    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }

    pub fn input(&self, row: usize) -> &[f64] {
        &self.inputs[row * self.n_inputs..(row + 1) * self.n_inputs]
    }

    pub fn target(&self, row: usize) -> &[f64] {
        &self.targets[row * self.n_outputs..(row + 1) * self.n_outputs]
    }

    fn check_rows(&self, rows: &[usize]) -> Result<(), AnnError> {
        match rows.iter().find(|&&r| r >= self.len()) {
            Some(&row) => Err(AnnError::RowIndex {
                row,
                rows: self.len(),
            }),
            None => Ok(()),
        }
    }

    /// Mean NMSE over the outputs (each output normalised by its own variance on `rows`,
    /// so outputs in different units weigh the same) of `ann` on `rows`.
    pub fn nmse(&self, ann: &Ann, rows: &[usize]) -> Result<f64, AnnError> {
        self.check_rows(rows)?;
        let no = self.n_outputs;
        let mut predicted = vec![0.0; rows.len() * no];
        for (k, &r) in rows.iter().enumerate() {
            ann.predict(self.input(r), &mut predicted[k * no..(k + 1) * no])?;
        }
        let mut total = 0.0;
        let (mut p, mut t) = (
            Vec::with_capacity(rows.len()),
            Vec::with_capacity(rows.len()),
        );
        for o in 0..no {
            p.clear();
            t.clear();
            for (k, &r) in rows.iter().enumerate() {
                p.push(predicted[k * no + o]);
                t.push(self.target(r)[o]);
            }
            total += nmse(&p, &t)?;
        }
        Ok(total / no as f64)
    }
}

/// Levenberg–Marquardt settings; the defaults are MATLAB `trainlm`'s.
#[derive(Debug, Clone, PartialEq)]
pub struct LmConfig {
    pub max_epochs: usize,
    pub mu_initial: f64,
    /// μ × this after a step that does not lower the training SSE.
    pub mu_increase: f64,
    /// μ × this after an accepted step.
    pub mu_decrease: f64,
    /// Stop when μ exceeds this.
    pub mu_max: f64,
    /// Stop when ‖Jᵀe‖ (standardised units) falls below this.
    pub min_gradient: f64,
    /// Stop when the validation SSE has been above its best this many epochs in a row.
    pub max_validation_failures: usize,
    /// Nguyen–Widrow starts per hidden size; the one with the lowest validation SSE (the
    /// training SSE without validation rows) is kept.
    pub initialisations: usize,
    pub seed: u64,
}

impl Default for LmConfig {
    fn default() -> Self {
        Self {
            max_epochs: 1000,
            mu_initial: 1e-3,
            mu_increase: 10.0,
            mu_decrease: 0.1,
            mu_max: 1e10,
            min_gradient: 1e-7,
            max_validation_failures: 6,
            initialisations: 1,
            seed: 0,
        }
    }
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LmStop {
    MaxEpochs,
    MuAboveMax,
    MinGradient,
    ValidationFailures,
}

/// One epoch as reported to a progress callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochProgress {
    pub hidden: usize,
    pub initialisation: usize,
    pub epoch: usize,
    /// Training MSE in standardised units (SSE / (rows · outputs)).
    pub training_mse: f64,
    /// Validation MSE in standardised units (NaN without validation rows).
    pub validation_mse: f64,
    pub mu: f64,
}

/// A trained network and its history.
#[derive(Debug, Clone)]
pub struct LmFit {
    /// The best-validation weights (the last ones without validation rows).
    pub ann: Ann,
    /// Accepted steps of the run kept.
    pub epochs: usize,
    /// The epoch `ann` comes from (0 = the initial weights).
    pub best_epoch: usize,
    pub stop: LmStop,
    /// Training SSE in standardised units at the initial weights and after every epoch.
    pub training_sse: Vec<f64>,
    /// Validation SSE at the same points (empty without validation rows).
    pub validation_sse: Vec<f64>,
    /// Trial steps refused because they did not lower the training SSE.
    pub rejected_steps: usize,
}

/// Standardised copies of some rows.
struct Block {
    x: Vec<f64>,
    t: Vec<f64>,
    rows: usize,
}

impl Block {
    fn new(s: &Samples, rows: &[usize], st: &Standardiser) -> Self {
        let (ni, no) = (s.n_inputs, s.n_outputs);
        let mut x = Vec::with_capacity(rows.len() * ni);
        let mut t = Vec::with_capacity(rows.len() * no);
        for &r in rows {
            x.extend((0..ni).map(|i| (s.input(r)[i] - st.in_mean[i]) / st.in_std[i]));
            t.extend((0..no).map(|o| (s.target(r)[o] - st.out_mean[o]) / st.out_std[o]));
        }
        Self {
            x,
            t,
            rows: rows.len(),
        }
    }

    fn sse(&self, shape: &Shape, w: &[f64]) -> f64 {
        let mut a = [0.0; MAX_HIDDEN];
        let mut y = vec![0.0; shape.outputs];
        let mut total = 0.0;
        for r in 0..self.rows {
            shape.forward(
                w,
                &self.x[r * shape.inputs..(r + 1) * shape.inputs],
                &mut a,
                &mut y,
            );
            for o in 0..shape.outputs {
                let e = self.t[r * shape.outputs + o] - y[o];
                total += e * e;
            }
        }
        total
    }

    /// J (rows·O × n_weights) and e = t̃ − ỹ at `w`.
    fn jacobian(&self, shape: &Shape, w: &[f64], j: &mut DMatrix<f64>, e: &mut DVector<f64>) {
        let (no, p) = (shape.outputs, shape.n_weights());
        let mut a = [0.0; MAX_HIDDEN];
        let mut y = vec![0.0; no];
        let mut rows = vec![0.0; no * p];
        for r in 0..self.rows {
            let x = &self.x[r * shape.inputs..(r + 1) * shape.inputs];
            shape.forward(w, x, &mut a, &mut y);
            shape.jacobian_rows(w, x, &a, &mut rows);
            for o in 0..no {
                let k = r * no + o;
                e[k] = self.t[k] - y[o];
                for c in 0..p {
                    j[(k, c)] = rows[o * p + c];
                }
            }
        }
    }
}

/// Training-row means and standard deviations.
struct Standardiser {
    in_mean: Vec<f64>,
    in_std: Vec<f64>,
    out_mean: Vec<f64>,
    out_std: Vec<f64>,
}

fn mean_std(s: &Samples, rows: &[usize], column: usize, target: bool) -> (f64, f64) {
    let get = |r: usize| {
        if target {
            s.target(r)[column]
        } else {
            s.input(r)[column]
        }
    };
    let n = rows.len() as f64;
    let mean = rows.iter().map(|&r| get(r)).sum::<f64>() / n;
    let var = rows.iter().map(|&r| (get(r) - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

impl Standardiser {
    fn new(s: &Samples, rows: &[usize]) -> Result<Self, AnnError> {
        let mut st = Self {
            in_mean: Vec::new(),
            in_std: Vec::new(),
            out_mean: Vec::new(),
            out_std: Vec::new(),
        };
        for i in 0..s.n_inputs {
            let (m, sd) = mean_std(s, rows, i, false);
            st.in_mean.push(m);
            // A constant input carries nothing; std 1 maps it to 0 on the training rows
            // (MATLAB's mapstd also leaves constant rows unscaled).
            st.in_std.push(if sd > 0.0 { sd } else { 1.0 });
        }
        for o in 0..s.n_outputs {
            let (m, sd) = mean_std(s, rows, o, true);
            if !(sd > 0.0) {
                return Err(AnnError::ConstantOutput { output: o });
            }
            st.out_mean.push(m);
            st.out_std.push(sd);
        }
        Ok(st)
    }
}

/// Nguyen–Widrow (1990) start: hidden rows uniform in [−1, 1] rescaled to length
/// β = 0.7 H^(1/I), biases uniform in [−β, β] (so the H neurons' active regions tile the
/// standardised input box); output weights and biases uniform in [−0.5, 0.5].
fn nguyen_widrow(shape: &Shape, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let (ni, nh) = (shape.inputs, shape.hidden);
    let beta = 0.7 * (nh as f64).powf(1.0 / ni as f64);
    let mut w = vec![0.0; shape.n_weights()];
    for h in 0..nh {
        let row = &mut w[h * (ni + 1)..(h + 1) * (ni + 1)];
        let mut norm: f64 = 0.0;
        for v in row[..ni].iter_mut() {
            *v = rng.random_range(-1.0..1.0);
            norm += *v * *v;
        }
        let norm = norm.sqrt().max(f64::MIN_POSITIVE);
        for v in row[..ni].iter_mut() {
            *v *= beta / norm;
        }
        row[ni] = rng.random_range(-beta..beta);
    }
    for v in w[shape.hidden_len()..].iter_mut() {
        *v = rng.random_range(-0.5..0.5);
    }
    w
}

/// Trains a network with `hidden` neurons on `train_rows` (standardisation from them),
/// early-stopped on `validation_rows` (may be empty: then no early stop and the last
/// weights are kept). `on_epoch` sees every epoch.
pub fn train_lm(
    samples: &Samples,
    hidden: usize,
    train_rows: &[usize],
    validation_rows: &[usize],
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<LmFit, AnnError> {
    if hidden == 0 || hidden > MAX_HIDDEN {
        return Err(AnnError::Hidden { hidden });
    }
    if train_rows.is_empty() {
        return Err(AnnError::NoTrainingRows);
    }
    samples.check_rows(train_rows)?;
    samples.check_rows(validation_rows)?;
    let st = Standardiser::new(samples, train_rows)?;
    let shape = Shape {
        inputs: samples.n_inputs,
        hidden,
        outputs: samples.n_outputs,
    };
    let train = Block::new(samples, train_rows, &st);
    let validation = Block::new(samples, validation_rows, &st);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(hidden as u64);
    let mut best: Option<(f64, Vec<f64>, LmRun)> = None;
    for init in 0..config.initialisations.max(1) {
        let w0 = nguyen_widrow(&shape, &mut rng);
        let (w, run) = lm_run(&shape, w0, &train, &validation, config, &mut |e| {
            on_epoch(&EpochProgress {
                initialisation: init,
                ..*e
            })
        });
        // The run's own selection criterion: best validation SSE, else the final training SSE.
        let score = if validation.rows > 0 {
            run.validation_sse[run.best_epoch]
        } else {
            *run.training_sse.last().expect("initial SSE")
        };
        if best.as_ref().is_none_or(|(b, _, _)| score < *b) {
            best = Some((score, w, run));
        }
    }
    let (_, w, run) = best.expect("at least one initialisation");
    let ann = Ann {
        shape,
        weights: w,
        input_mean: st.in_mean,
        input_std: st.in_std,
        output_mean: st.out_mean,
        output_std: st.out_std,
    };
    Ok(LmFit {
        ann,
        epochs: run.epochs,
        best_epoch: run.best_epoch,
        stop: run.stop,
        training_sse: run.training_sse,
        validation_sse: run.validation_sse,
        rejected_steps: run.rejected_steps,
    })
}

struct LmRun {
    epochs: usize,
    best_epoch: usize,
    stop: LmStop,
    training_sse: Vec<f64>,
    validation_sse: Vec<f64>,
    rejected_steps: usize,
}

/// One LM run from `w`; returns the kept weights (best validation, else last).
fn lm_run(
    shape: &Shape,
    mut w: Vec<f64>,
    train: &Block,
    validation: &Block,
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> (Vec<f64>, LmRun) {
    let p = shape.n_weights();
    let m = train.rows * shape.outputs;
    let mut j = DMatrix::<f64>::zeros(m, p);
    let mut e = DVector::<f64>::zeros(m);
    let mut mu = config.mu_initial;
    let mut sse = train.sse(shape, &w);
    let has_validation = validation.rows > 0;
    let mut run = LmRun {
        epochs: 0,
        best_epoch: 0,
        stop: LmStop::MaxEpochs,
        training_sse: vec![sse],
        validation_sse: Vec::new(),
        rejected_steps: 0,
    };
    let mut best_w = w.clone();
    let mut best_val = f64::INFINITY;
    if has_validation {
        best_val = validation.sse(shape, &w);
        run.validation_sse.push(best_val);
    }
    let mut failures = 0;
    let mut trial = vec![0.0; p];
    let val_rows = (validation.rows * shape.outputs).max(1) as f64;
    'epochs: while run.epochs < config.max_epochs {
        train.jacobian(shape, &w, &mut j, &mut e);
        let g = j.transpose() * &e;
        if g.norm() < config.min_gradient {
            run.stop = LmStop::MinGradient;
            break;
        }
        // NOTES (Numerics): `j.transpose() * &j` was 12× faster than `tr_mul` for JᵀJ.
        let jtj = j.transpose() * &j;
        loop {
            let mut a = jtj.clone();
            for d in 0..p {
                a[(d, d)] += mu;
            }
            // A failed factorisation (JᵀJ + μI numerically indefinite at tiny μ) counts as
            // a failed step: μ grows until it dominates.
            let accepted = match a.cholesky() {
                Some(ch) => {
                    let delta = ch.solve(&g);
                    for k in 0..p {
                        trial[k] = w[k] + delta[k];
                    }
                    let s = train.sse(shape, &trial);
                    // Strictly lower, as MATLAB's `perf2 < perf`: an equal SSE is refused.
                    if s < sse {
                        sse = s;
                        true
                    } else {
                        false
                    }
                }
                None => false,
            };
            if accepted {
                std::mem::swap(&mut w, &mut trial);
                mu *= config.mu_decrease;
                break;
            }
            run.rejected_steps += 1;
            mu *= config.mu_increase;
            if mu > config.mu_max {
                run.stop = LmStop::MuAboveMax;
                break 'epochs;
            }
        }
        run.epochs += 1;
        run.training_sse.push(sse);
        let mut val = f64::NAN;
        if has_validation {
            val = validation.sse(shape, &w);
            run.validation_sse.push(val);
            if val < best_val {
                best_val = val;
                best_w.copy_from_slice(&w);
                run.best_epoch = run.epochs;
                failures = 0;
            } else {
                failures += 1;
            }
        }
        on_epoch(&EpochProgress {
            hidden: shape.hidden,
            initialisation: 0,
            epoch: run.epochs,
            training_mse: sse / m as f64,
            validation_mse: val / val_rows,
            mu,
        });
        if has_validation && failures >= config.max_validation_failures {
            run.stop = LmStop::ValidationFailures;
            break;
        }
    }
    if has_validation {
        (best_w, run)
    } else {
        run.best_epoch = run.epochs;
        (w, run)
    }
}

/// One hidden size of a selection: NMSE (mean over outputs, data units) on each part of
/// the split.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HiddenPoint {
    pub hidden: usize,
    pub training_nmse: f64,
    pub validation_nmse: f64,
    pub test_nmse: f64,
    pub epochs: usize,
    pub best_epoch: usize,
    pub stop: LmStop,
}

/// The network with the lowest test NMSE over the hidden sizes tried, the whole curve and
/// the split used.
#[derive(Debug, Clone)]
pub struct HiddenSelection {
    pub best: LmFit,
    pub curve: Vec<HiddenPoint>,
    pub split: ThreeWaySplit,
}

impl HiddenSelection {
    pub fn best_point(&self) -> &HiddenPoint {
        self.curve
            .iter()
            .find(|p| p.hidden == self.best.ann.n_hidden())
            .expect("the best network is on the curve")
    }
}

/// Trains one network per hidden size in `hidden` on a 60/20/20 split by trajectory
/// (`groups`, one id per row, shuffled with `config.seed`) and keeps the lowest test NMSE
/// (ties: the smaller network).
pub fn select_hidden(
    samples: &Samples,
    groups: &[usize],
    hidden: RangeInclusive<usize>,
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<HiddenSelection, AnnError> {
    if groups.len() != samples.len() {
        return Err(AnnError::Groups {
            rows: samples.len(),
            got: groups.len(),
        });
    }
    if hidden.is_empty() {
        return Err(AnnError::EmptyRange);
    }
    let split = train_validation_test_by_group(groups, 0.6, 0.2, config.seed)?;
    let mut curve = Vec::new();
    let mut best: Option<(f64, LmFit)> = None;
    for h in hidden {
        let fit = train_lm(
            samples,
            h,
            &split.train,
            &split.validation,
            config,
            on_epoch,
        )?;
        let point = HiddenPoint {
            hidden: h,
            training_nmse: samples.nmse(&fit.ann, &split.train)?,
            validation_nmse: samples.nmse(&fit.ann, &split.validation)?,
            test_nmse: samples.nmse(&fit.ann, &split.test)?,
            epochs: fit.epochs,
            best_epoch: fit.best_epoch,
            stop: fit.stop,
        };
        curve.push(point);
        if best.as_ref().is_none_or(|(b, _)| point.test_nmse < *b) {
            best = Some((point.test_nmse, fit));
        }
    }
    Ok(HiddenSelection {
        best: best.expect("a non-empty range").1,
        curve,
        split,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    fn no_progress() -> impl FnMut(&EpochProgress) {
        |_| {}
    }

    /// `groups` trajectories of `per_group` points uniform on [−2, 2]², target f(x).
    fn data(
        f: impl Fn(f64, f64) -> f64,
        groups: usize,
        per_group: usize,
        seed: u64,
    ) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut x, mut y, mut g) = (Vec::new(), Vec::new(), Vec::new());
        for id in 0..groups {
            for _ in 0..per_group {
                let (a, b) = (rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
                x.extend([a, b]);
                y.push(f(a, b));
                g.push(id);
            }
        }
        (x, y, g)
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let shape = Shape {
            inputs: 3,
            hidden: 4,
            outputs: 2,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let p = shape.n_weights();
        for _ in 0..20 {
            let w: Vec<f64> = (0..p).map(|_| StandardNormal.sample(&mut rng)).collect();
            let x: Vec<f64> = (0..3).map(|_| StandardNormal.sample(&mut rng)).collect();
            let (mut a, mut y) = ([0.0; MAX_HIDDEN], [0.0; 2]);
            shape.forward(&w, &x, &mut a, &mut y);
            let mut j = vec![0.0; 2 * p];
            shape.jacobian_rows(&w, &x, &a, &mut j);
            // Central differences: truncation ≈ h²/6·|f'''| ≈ 1e-11, rounding ≈ 1e-16/h
            // ≈ 1e-11, far below the 1e-6 relative asked.
            let h = 1e-5;
            for k in 0..p {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[k] += h;
                wm[k] -= h;
                let (mut yp, mut ym) = ([0.0; 2], [0.0; 2]);
                shape.forward(&wp, &x, &mut a, &mut yp);
                shape.forward(&wm, &x, &mut a, &mut ym);
                for o in 0..2 {
                    let fd = (yp[o] - ym[o]) / (2.0 * h);
                    let an = j[o * p + k];
                    // 1e-6 relative to max(|J|, 1e-3): the rounding error of the differences
                    // is ≈ 1e-16·|y|/h ≈ 1e-11 absolute, so a relative bound on entries
                    // far below 1e-3 would measure the rounding, not the formula. Entries
                    // that are 0 analytically (another output's weights) are exactly 0 by
                    // differences too.
                    let rel = (fd - an).abs() / an.abs().max(1e-3);
                    assert!(
                        rel <= 1e-6,
                        "weight {k}, output {o}: analytic {an}, differences {fd}"
                    );
                    if an == 0.0 {
                        assert_eq!(fd, 0.0);
                    }
                }
            }
        }
    }

    #[test]
    fn lm_never_accepts_a_step_that_raises_the_training_sse() {
        let (x, y, _) = data(|a, b| (a * b).sin() + 0.3 * a, 1, 300, 1);
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let rows: Vec<usize> = (0..s.len()).collect();
        // μ starts tiny so the first steps are nearly Gauss–Newton and overshoot: the
        // rejection path must run.
        let config = LmConfig {
            mu_initial: 1e-9,
            max_epochs: 300,
            seed: 4,
            ..Default::default()
        };
        let fit = train_lm(&s, 5, &rows, &[], &config, &mut no_progress()).unwrap();
        assert!(fit.rejected_steps > 0, "no step was refused");
        assert_eq!(fit.training_sse.len(), fit.epochs + 1);
        for w in fit.training_sse.windows(2) {
            assert!(w[1] < w[0], "accepted {} after {}", w[1], w[0]);
        }
        // The recorded SSE is that of the returned network, recomputed in data units
        // through `predict` and standardised by hand (1e-9 relative: summation order).
        let (m, sd) = (fit.ann.output_mean()[0], fit.ann.output_std()[0]);
        let mut out = [0.0];
        let mut sse = 0.0;
        for r in 0..s.len() {
            fit.ann.predict(s.input(r), &mut out).unwrap();
            sse += ((s.target(r)[0] - m) / sd - (out[0] - m) / sd).powi(2);
        }
        let last = *fit.training_sse.last().unwrap();
        assert!((sse - last).abs() <= 1e-9 * last, "{sse} vs {last}");
    }

    #[test]
    fn fits_a_smooth_nonlinear_target_and_selects_more_than_one_neuron() {
        // y = sin(x₁) + ½x₂² on [−2, 2]², 30 trajectories of 40 points.
        let (x, y, g) = data(|a, b| a.sin() + 0.5 * b * b, 30, 40, 2);
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let config = LmConfig {
            seed: 5,
            ..Default::default()
        };
        let sel = select_hidden(&s, &g, 1..=9, &config, &mut no_progress()).unwrap();
        assert_eq!(sel.curve.len(), 9);
        for p in &sel.curve {
            if p.hidden >= 6 {
                assert!(p.test_nmse < 1e-3, "H = {}: {p:?}", p.hidden);
            }
        }
        let best = sel.best_point();
        assert!(best.hidden >= 2, "{:?}", sel.curve);
        let min = sel
            .curve
            .iter()
            .map(|p| p.test_nmse)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(best.test_nmse, min);
        // The test NMSE is the metrics module's on the test rows, recomputed here.
        let again = s.nmse(&sel.best.ann, &sel.split.test).unwrap();
        assert_eq!(again, best.test_nmse);
    }

    #[test]
    fn one_neuron_matches_least_squares_on_a_linear_target() {
        let f = |a: f64, b: f64| 1.5 * a - 0.7 * b + 0.3;
        let (x, y, g) = data(f, 20, 30, 6);
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let config = LmConfig {
            seed: 7,
            ..Default::default()
        };
        let sel = select_hidden(&s, &g, 1..=1, &config, &mut no_progress()).unwrap();
        let ann_nmse = sel.curve[0].test_nmse;
        // Independent least squares (nalgebra SVD) on the training rows, scored on the test
        // rows by the same metric.
        let tr = &sel.split.train;
        let a = DMatrix::from_fn(
            tr.len(),
            3,
            |r, c| if c == 2 { 1.0 } else { x[tr[r] * 2 + c] },
        );
        let b = DVector::from_fn(tr.len(), |r, _| y[tr[r]]);
        let coef = a.svd(true, true).solve(&b, 1e-14).unwrap();
        let te = &sel.split.test;
        let pred: Vec<f64> = te
            .iter()
            .map(|&r| coef[0] * x[r * 2] + coef[1] * x[r * 2 + 1] + coef[2])
            .collect();
        let truth: Vec<f64> = te.iter().map(|&r| y[r]).collect();
        let ls_nmse = nmse(&pred, &truth).unwrap();
        assert!(
            (ann_nmse - ls_nmse).abs() < 1e-6,
            "ANN {ann_nmse:e}, least squares {ls_nmse:e} ({:?})",
            sel.curve[0]
        );
    }

    #[test]
    fn predict_equals_the_formula_by_hand() {
        // I = 2, H = 2, O = 2 with round numbers.
        let ann = Ann::new(
            &[0.5, -1.0, 0.25, 2.0, 0.1, -0.3],
            &[1.5, -0.5, 0.2, -2.0, 0.75, 0.05],
            vec![1.0, -2.0],
            vec![2.0, 0.5],
            vec![10.0, -1.0],
            vec![3.0, 0.2],
        )
        .unwrap();
        let x = [0.3, -1.7];
        let (u0, u1): (f64, f64) = ((0.3 - 1.0) / 2.0, (-1.7 + 2.0) / 0.5);
        let a0 = (0.5 * u0 - 1.0 * u1 + 0.25).tanh();
        let a1 = (2.0 * u0 + 0.1 * u1 - 0.3).tanh();
        let y0 = 10.0 + 3.0 * (1.5 * a0 - 0.5 * a1 + 0.2);
        let y1 = -1.0 + 0.2 * (-2.0 * a0 + 0.75 * a1 + 0.05);
        let mut out = [0.0; 2];
        ann.predict(&x, &mut out).unwrap();
        // Same operations in a different association order: a few ulps.
        assert!(
            (out[0] - y0).abs() <= 1e-14 * y0.abs(),
            "{} vs {y0}",
            out[0]
        );
        assert!(
            (out[1] - y1).abs() <= 1e-14 * y1.abs(),
            "{} vs {y1}",
            out[1]
        );
        assert_eq!(
            ann.predict_rows(&[0.3, -1.7, 0.3, -1.7]).unwrap(),
            [out, out].concat()
        );
        assert_eq!(
            ann.predict(&[0.0], &mut out),
            Err(AnnError::Length {
                what: "input",
                expected: 2,
                got: 1
            })
        );
        assert!(matches!(
            ann.predict(&x, &mut [0.0; 3]),
            Err(AnnError::Length { what: "output", .. })
        ));
    }

    #[test]
    fn early_stopping_keeps_the_best_validation_weights() {
        // Noisy target, 9 neurons on few rows: validation turns up and stops the run.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (x, mut y, g) = data(|a, b| a.sin() * b.cos(), 12, 15, 9);
        for v in y.iter_mut() {
            let z: f64 = StandardNormal.sample(&mut rng);
            *v += 0.3 * z;
        }
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let split = train_validation_test_by_group(&g, 0.6, 0.2, 1).unwrap();
        let config = LmConfig {
            seed: 2,
            ..Default::default()
        };
        let fit = train_lm(
            &s,
            9,
            &split.train,
            &split.validation,
            &config,
            &mut no_progress(),
        )
        .unwrap();
        assert_eq!(
            fit.stop,
            LmStop::ValidationFailures,
            "{:?}",
            fit.validation_sse
        );
        assert_eq!(fit.epochs - fit.best_epoch, 6);
        let min = fit
            .validation_sse
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        assert_eq!(fit.validation_sse[fit.best_epoch], min);
        // The returned network is the best-validation one: its validation SSE recomputed
        // from `predict` equals the recorded minimum (1e-9 relative).
        let (m, sd) = (fit.ann.output_mean()[0], fit.ann.output_std()[0]);
        let mut out = [0.0];
        let sse: f64 = split
            .validation
            .iter()
            .map(|&r| {
                fit.ann.predict(s.input(r), &mut out).unwrap();
                ((s.target(r)[0] - out[0]) / sd).powi(2)
            })
            .sum();
        let _ = m;
        assert!((sse - min).abs() <= 1e-9 * min, "{sse} vs {min}");
    }

    #[test]
    fn training_is_deterministic_by_seed() {
        let (x, y, g) = data(|a, b| a * b, 6, 20, 3);
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let config = LmConfig {
            seed: 11,
            max_epochs: 30,
            ..Default::default()
        };
        let a = select_hidden(&s, &g, 2..=3, &config, &mut no_progress()).unwrap();
        let b = select_hidden(&s, &g, 2..=3, &config, &mut no_progress()).unwrap();
        assert_eq!(a.best.ann, b.best.ann);
        assert_eq!(a.curve, b.curve);
        let c = select_hidden(
            &s,
            &g,
            2..=3,
            &LmConfig { seed: 12, ..config },
            &mut no_progress(),
        )
        .unwrap();
        assert_ne!(a.best.ann, c.best.ann);
    }

    #[test]
    fn refuses_bad_input() {
        assert_eq!(
            Samples::new(&[1.0, 2.0, 3.0], &[1.0], 2, 1).unwrap_err(),
            AnnError::Shape {
                what: "inputs",
                len: 3,
                width: 2
            }
        );
        assert_eq!(
            Samples::new(&[1.0, f64::NAN], &[1.0], 2, 1).unwrap_err(),
            AnnError::NonFinite {
                what: "inputs",
                row: 0,
                column: 1
            }
        );
        assert_eq!(
            Samples::new(&[1.0, 2.0], &[1.0, 2.0], 2, 1).unwrap_err(),
            AnnError::Rows {
                inputs: 1,
                targets: 2
            }
        );
        let s = Samples::new(&[1.0, 2.0, 3.0], &[5.0, 5.0, 5.0], 1, 1).unwrap();
        let cfg = LmConfig::default();
        assert_eq!(
            train_lm(&s, 2, &[0, 1, 2], &[], &cfg, &mut no_progress()).unwrap_err(),
            AnnError::ConstantOutput { output: 0 }
        );
        assert_eq!(
            train_lm(&s, 0, &[0], &[], &cfg, &mut no_progress()).unwrap_err(),
            AnnError::Hidden { hidden: 0 }
        );
        assert_eq!(
            train_lm(&s, 1, &[0, 3], &[], &cfg, &mut no_progress()).unwrap_err(),
            AnnError::RowIndex { row: 3, rows: 3 }
        );
        assert!(matches!(
            select_hidden(&s, &[0, 0, 1], 1..=2, &cfg, &mut no_progress()),
            Err(AnnError::Metrics(MetricsError::TooFewGroups {
                groups: 2,
                into: 3
            }))
        ));
        let ok = |std: f64| {
            Ann::new(
                &[1.0, 0.0],
                &[1.0, 0.0],
                vec![0.0],
                vec![std],
                vec![0.0],
                vec![1.0],
            )
        };
        assert!(ok(1.0).is_ok());
        assert_eq!(
            ok(0.0).unwrap_err(),
            AnnError::NotPositive { what: "input_std" }
        );
        assert_eq!(
            Ann::new(
                &[1.0, 0.0],
                &[1.0],
                vec![0.0],
                vec![1.0],
                vec![0.0],
                vec![1.0]
            )
            .unwrap_err(),
            AnnError::Length {
                what: "output_layer",
                expected: 2,
                got: 1
            }
        );
    }
}
