//! Learning behaviors from demonstrations (SPEC §6): Gaussian mixtures fitted by EM with the
//! number of components chosen by BIC (`gmm`), feedforward networks trained by
//! Levenberg–Marquardt with the hidden size chosen by test NMSE (`ann`), Gaussian mixture
//! regression (`gmr`), stable dynamical systems ẋ = Σ h_k(x) A_k x by SEDS (`seds`, with its
//! L-BFGS in `lbfgs`), error metrics and trajectory-wise cross-validation (`metrics`),
//! demonstration CSV files (`dataset`), versioned JSON model files (`model`), the
//! `train`/`rollout` entry points the CLI calls (`train`), and the behavior triplets
//! learned from recorded demonstrations (`behavior`).

// `!(x > 0.0)` is the deliberate test that also refuses NaN; and the numeric kernels index
// several parallel arrays with one loop variable, which iterator chains would obscure.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

mod linalg;

pub mod ann;
pub mod behavior;
pub mod dataset;
pub mod gmm;
pub mod gmr;
pub mod lbfgs;
pub mod metrics;
pub mod model;
pub mod seds;
pub mod train;

pub use train::{
    rollout, train_ann_from_csv, train_ds_from_csv, AnnTrainJob, AnnTrainReport, TrainReport,
};
