//! Levenberg–Marquardt training of the networks of `ann`, as MATLAB's `trainlm` does.
//! Training minimises the sum of squared standardised errors: each epoch solves
//! (JᵀJ + μI) δ = Jᵀe by Cholesky (J = ∂ỹ/∂w over the training rows, e = t̃ − ỹ) and
//! accepts w + δ only if it lowers the training SSE (μ × 0.1), else raises μ × 10 and
//! solves again; it stops when μ > 1e10, after `max_epochs`, when ‖Jᵀe‖ < 1e-7 (MATLAB's
//! `min_grad` on its `normgX`), or when the validation SSE has been above its best for 6
//! consecutive epochs (MATLAB's `max_fail`), and returns the best-validation weights.
//! Weights start by Nguyen–Widrow, seeded (ChaCha8, one stream per hidden size).
//!
//! The hidden size is chosen over a range (1..=9 in the thesis) by the test NMSE of a
//! 60/20/20 train/validation/test split by trajectory (`metrics`), never by sample. The
//! sizes train in parallel (`learn::par`): each from its own stream, so the networks, the
//! curve and the progress callback's sequence are the same for any number of threads.

use std::ops::RangeInclusive;

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Ann, AnnError, Shape, MAX_HIDDEN};
use crate::learn::metrics::{nmse, train_validation_test_by_group, ThreeWaySplit};
use crate::learn::par::map_ordered;
use crate::progress::Progress;

impl Shape {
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
        mean_output_nmse(&predicted, no, rows.iter().map(|&r| self.target(r)))
    }
}

/// Mean NMSE over `n_outputs` outputs of `predicted` (row-major, one row per sample)
/// against the samples' `targets`, each output normalised by its own variance so outputs in
/// different units weigh the same.
pub(crate) fn mean_output_nmse<'t>(
    predicted: &[f64],
    n_outputs: usize,
    targets: impl Iterator<Item = &'t [f64]> + Clone,
) -> Result<f64, AnnError> {
    let rows = predicted.len() / n_outputs.max(1);
    let (mut p, mut t) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let mut total = 0.0;
    for o in 0..n_outputs {
        p.clear();
        t.clear();
        for (k, target) in targets.clone().enumerate() {
            p.push(predicted[k * n_outputs + o]);
            t.push(target[o]);
        }
        total += nmse(&p, &t)?;
    }
    Ok(total / n_outputs as f64)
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
        let (w, run) = lm_run(
            hidden,
            w0,
            &AnnRows {
                shape: &shape,
                block: &train,
            },
            &AnnRows {
                shape: &shape,
                block: &validation,
            },
            config,
            &mut |e| {
                on_epoch(&EpochProgress {
                    initialisation: init,
                    ..*e
                })
            },
        );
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

/// What Levenberg–Marquardt minimises: a sum of squared residuals over some rows of a data
/// set with weights `w`, and its Jacobian. The feedforward networks (`Block`) and the
/// Elman networks (`elman`, by backpropagation through time) share the one loop of
/// [`lm_run`].
pub(super) trait LmProblem {
    /// Residuals (rows × outputs).
    fn residuals(&self) -> usize;
    /// Σ e² at `w`.
    fn sse(&self, w: &[f64]) -> f64;
    /// J (residuals × n_weights, J = ∂ỹ/∂w) and e = t̃ − ỹ at `w`.
    fn jacobian(&self, w: &[f64], j: &mut DMatrix<f64>, e: &mut DVector<f64>);
}

/// A feedforward network's rows as an LM problem.
struct AnnRows<'a> {
    shape: &'a Shape,
    block: &'a Block,
}

impl LmProblem for AnnRows<'_> {
    fn residuals(&self) -> usize {
        self.block.rows * self.shape.outputs
    }

    fn sse(&self, w: &[f64]) -> f64 {
        self.block.sse(self.shape, w)
    }

    fn jacobian(&self, w: &[f64], j: &mut DMatrix<f64>, e: &mut DVector<f64>) {
        self.block.jacobian(self.shape, w, j, e)
    }
}

/// How one LM run went (the weights kept are returned beside it).
pub(super) struct LmRun {
    pub epochs: usize,
    pub best_epoch: usize,
    pub stop: LmStop,
    pub training_sse: Vec<f64>,
    pub validation_sse: Vec<f64>,
    pub rejected_steps: usize,
}

/// One LM run from `w` on `train`, early-stopped on `validation` (no residuals: no early
/// stop); returns the kept weights (best validation, else last). `hidden` only labels the
/// progress.
pub(super) fn lm_run(
    hidden: usize,
    mut w: Vec<f64>,
    train: &impl LmProblem,
    validation: &impl LmProblem,
    config: &LmConfig,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> (Vec<f64>, LmRun) {
    let p = w.len();
    let m = train.residuals();
    let mut j = DMatrix::<f64>::zeros(m, p);
    let mut e = DVector::<f64>::zeros(m);
    let mut mu = config.mu_initial;
    let mut sse = train.sse(&w);
    let has_validation = validation.residuals() > 0;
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
        best_val = validation.sse(&w);
        run.validation_sse.push(best_val);
    }
    let mut failures = 0;
    let mut trial = vec![0.0; p];
    let val_rows = validation.residuals().max(1) as f64;
    'epochs: while run.epochs < config.max_epochs {
        train.jacobian(&w, &mut j, &mut e);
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
                    let s = train.sse(&trial);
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
            val = validation.sse(&w);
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
            hidden,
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
/// (ties: the smaller network). `progress` sees one unit per hidden size trained, as it
/// finishes; `on_epoch` every epoch, in the order of a sequential loop (`learn::par`).
pub fn select_hidden(
    samples: &Samples,
    groups: &[usize],
    hidden: RangeInclusive<usize>,
    config: &LmConfig,
    progress: &Progress,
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
    let sizes: Vec<usize> = hidden.collect();
    let stage = progress.stage("LM, hidden sizes", sizes.len() as u64);
    let fits = map_ordered(
        &sizes,
        |_, &h, report| -> Result<(HiddenPoint, LmFit), AnnError> {
            let fit = train_lm(
                samples,
                h,
                &split.train,
                &split.validation,
                config,
                &mut |e| report(*e),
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
            stage.set_message(format_args!(
                "hidden {h} done: test NMSE {:.4}",
                point.test_nmse
            ));
            stage.inc(1);
            Ok((point, fit))
        },
        &mut |e: EpochProgress| on_epoch(&e),
    );
    let mut curve = Vec::with_capacity(fits.len());
    let mut best: Option<(f64, LmFit)> = None;
    for result in fits {
        let (point, fit) = result?;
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
    use crate::learn::metrics::MetricsError;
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
        let sel = select_hidden(
            &s,
            &g,
            1..=9,
            &config,
            &Progress::quiet(),
            &mut no_progress(),
        )
        .unwrap();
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
        let sel = select_hidden(
            &s,
            &g,
            1..=1,
            &config,
            &Progress::quiet(),
            &mut no_progress(),
        )
        .unwrap();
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
        let a = select_hidden(
            &s,
            &g,
            2..=3,
            &config,
            &Progress::quiet(),
            &mut no_progress(),
        )
        .unwrap();
        let b = select_hidden(
            &s,
            &g,
            2..=3,
            &config,
            &Progress::quiet(),
            &mut no_progress(),
        )
        .unwrap();
        assert_eq!(a.best.ann, b.best.ann);
        assert_eq!(a.curve, b.curve);
        let c = select_hidden(
            &s,
            &g,
            2..=3,
            &LmConfig { seed: 12, ..config },
            &Progress::quiet(),
            &mut no_progress(),
        )
        .unwrap();
        assert_ne!(a.best.ann, c.best.ann);
    }

    /// The hidden sizes train in parallel: with a 1-thread and a 2-thread pool every
    /// network's weights, every NMSE of the curve and the progress sequence are equal bit
    /// for bit.
    #[test]
    fn selection_is_bit_identical_for_any_thread_count() {
        let (x, y, g) = data(|a, b| (a * b).sin() + 0.5 * a, 12, 25, 13);
        let s = Samples::new(&x, &y, 2, 1).unwrap();
        let config = LmConfig {
            seed: 3,
            max_epochs: 40,
            ..Default::default()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut progress = Vec::new();
            let sel = pool
                .install(|| {
                    select_hidden(&s, &g, 1..=5, &config, &Progress::quiet(), &mut |p| {
                        progress.push((p.hidden, p.epoch, p.training_mse.to_bits()))
                    })
                })
                .unwrap();
            let bits = |v: &[f64]| v.iter().map(|w| w.to_bits()).collect::<Vec<_>>();
            let curve: Vec<_> = sel
                .curve
                .iter()
                .map(|p| {
                    (
                        p.hidden,
                        p.epochs,
                        p.test_nmse.to_bits(),
                        p.training_nmse.to_bits(),
                    )
                })
                .collect();
            let weights = (
                bits(sel.best.ann.hidden_layer()),
                bits(sel.best.ann.output_layer()),
            );
            (curve, weights, progress)
        };
        let one = run(1);
        assert_eq!(one.0.len(), 5);
        // Independently: each size trained on its own, in a plain loop.
        let split = train_validation_test_by_group(&g, 0.6, 0.2, config.seed).unwrap();
        for (h, point) in (1..=5).zip(&one.0) {
            let fit = train_lm(
                &s,
                h,
                &split.train,
                &split.validation,
                &config,
                &mut no_progress(),
            )
            .unwrap();
            let test = s.nmse(&fit.ann, &split.test).unwrap();
            assert_eq!((point.0, point.1, point.2), (h, fit.epochs, test.to_bits()));
        }
        // The sequential order: all epochs of H = 1, then of H = 2, …
        assert!(one.2.windows(2).all(|w| w[0].0 <= w[1].0), "{:?}", one.2);
        assert_eq!(one, run(2));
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
            select_hidden(
                &s,
                &[0, 0, 1],
                1..=2,
                &cfg,
                &Progress::quiet(),
                &mut no_progress()
            ),
            Err(AnnError::Metrics(MetricsError::TooFewGroups {
                groups: 2,
                into: 3
            }))
        ));
    }
}
