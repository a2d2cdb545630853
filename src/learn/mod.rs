//! Learning behaviors from demonstrations (SPEC §6): Gaussian mixtures fitted by EM with the
//! number of components chosen by BIC (`gmm`), feedforward networks trained by
//! Levenberg–Marquardt with the hidden size chosen by test NMSE (`ann`), Gaussian mixture
//! regression (`gmr`), stable dynamical systems ẋ = Σ h_k(x) A_k x by SEDS (`seds`, with its
//! L-BFGS in `lbfgs`), error metrics and trajectory-wise cross-validation (`metrics`), the
//! one CSV reader (`csv`) and the data sets it reads (`dataset`), the SEDS and network
//! model files (`model`, loaded through `crate::model_file`), the Cauchy–Schwarz divergence
//! between mixtures (`divergence`), reinforcement learning on the corridor-following model
//! (`rl`, thesis ch. 8), fitting either to a data set
//! (`fit`), and the behaviors learned from recorded demonstrations (`behavior`: data set,
//! speed law, training); `classify` the scenario classifiers (naive Bayes, CART, random
//! forest, PNN, LDA/QDA, the 1-D SOM, mRMR and forward chaining) and their model file;
//! `sequence` DTW and LCSS, `context` the context segments, traces, matcher, "add one
//! more" CV and `context_set` file of §5.2; `instance` the lazy learners of the monolithic
//! behavior fusion (§7.2: the instance-based learner, locally weighted regression); `doors`
//! the door detector of App. E (HOG windows of the panorama, a random forest, the sliding
//! window's cumulative probability) and its ground truth; `par` runs independent trainings in parallel,
//! the same for any thread count. The commands that read and write files are `crate::train`.

// `!(x > 0.0)` is the deliberate test that also refuses NaN; and the numeric kernels index
// several parallel arrays with one loop variable, which iterator chains would obscure.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

mod linalg;

pub mod ann;
pub mod behavior;
pub mod classify;
pub mod context;
pub mod csv;
pub mod dataset;
pub mod divergence;
pub mod doors;
pub mod fit;
pub mod gmm;
pub mod gmr;
pub mod instance;
pub mod lbfgs;
pub mod metrics;
pub mod model;
mod par;
pub mod rl;
pub mod seds;
pub mod sequence;

pub use fit::{AnnTrainReport, TrainReport};
