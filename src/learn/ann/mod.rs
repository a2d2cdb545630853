//! Feedforward neural networks with one tanh hidden layer and linear outputs (SPEC §6,
//! thesis §5.3 and §6): the scenario models and the ANN behaviors. This module is what the
//! run-time behaviors call — the network, its forward pass and [`Ann::predict`]; the
//! Levenberg–Marquardt training is `lm` (re-exported here).
//!
//! The network works in standardised units: every input and output is shifted by its
//! training mean and divided by its training standard deviation (population, divide by N),
//! both stored in the model, so ỹ = W₂ tanh(W₁ x̃ + b₁) + b₂ and y = mean_y + std_y · ỹ.
//! [`Ann::predict`] is the control-loop query: it allocates nothing (the hidden
//! activations live on the stack, at most [`MAX_HIDDEN`]). The Elman recurrent networks
//! (thesis §6.3: the same layers with the previous hidden activations fed back, run over a
//! window of the last L inputs) are `elman`, trained by the same LM loop.

use super::metrics::MetricsError;

mod elman;
mod lm;

pub use elman::{
    best_sequence_length, select_hidden_elman, select_sequence_length, train_elman, Elman,
    ElmanFit, ElmanHiddenSelection, ElmanWindow, SequenceLengthPoint, Sequences, MAX_ELMAN_INPUTS,
    MAX_SEQUENCE, SEQUENCE_CANDIDATES,
};
pub use lm::{
    select_hidden, train_lm, EpochProgress, HiddenPoint, HiddenSelection, LmConfig, LmFit, LmStop,
    Samples,
};

/// The checks every network's parameters pass at construction: the weights and the means
/// finite (`[input_mean, output_mean]`), the standard deviations (`[input_std,
/// output_std]`) finite and positive.
pub(crate) fn check_parameters(
    hidden_layer: &[f64],
    output_layer: &[f64],
    means: [&[f64]; 2],
    stds: [&[f64]; 2],
) -> Result<(), AnnError> {
    let finite = |what, v: &[f64]| {
        if v.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(AnnError::NonFiniteParameter { what })
        }
    };
    finite("hidden_layer", hidden_layer)?;
    finite("output_layer", output_layer)?;
    finite("input_mean", means[0])?;
    finite("output_mean", means[1])?;
    for (what, s) in [("input_std", stds[0]), ("output_std", stds[1])] {
        if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(AnnError::NotPositive { what });
        }
    }
    Ok(())
}

/// Largest hidden layer: the thesis uses 1–9; the stack buffer of [`Ann::predict`] is this
/// long.
pub const MAX_HIDDEN: usize = 32;

/// Why a network, or its training, was refused.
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
    #[error("sequence length {length}: must be 1..={}", elman::MAX_SEQUENCE)]
    SequenceLength { length: usize },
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
        check_parameters(
            hidden_layer,
            output_layer,
            [&input_mean[..], &output_mean[..]],
            [&input_std[..], &output_std[..]],
        )?;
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn refuses_bad_layers() {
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
