//! The training commands (app layer): `omnipilot train ds`, `train ann`, `train behavior`,
//! `train scenario`, `train context`, `train rl`, `train doors` (and `eval-doors`)
//! and `rollout` read their files, call the pure training of `learn` and write the model
//! files and plots. They sit above `decide` because the behavior plot runs the trained
//! model through the run-time behavior (`decide::learned`), which `learn` may not use.

mod ann;
mod behavior;
pub mod context;
pub mod doors;
mod ds;
pub mod rl;
pub mod scenario;

pub use ann::{train_ann_from_csv, AnnTrainJob};
pub use behavior::{
    speed_law_path, train_behavior_files, train_monolithic_files, train_pcr_files,
    train_scenario_model_files, write_behavior_plot,
};
pub use ds::{rollout, train_ds_from_csv, write_ds_svg, DsTrainJob};
