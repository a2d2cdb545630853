//! omnipilot: learn vision-based mobile-robot behaviors from demonstration and drive a
//! Pioneer 3-DX with them.
//!
//! The modules follow the path of the data, **sense → perceive → decide → act**, with the
//! simulator and the run-time loop around that spine. Start reading at `runtime` (the loop),
//! `decide` (the pure `Controller::step`) and `act` (the safety layer every command passes).

// `!(x > 0.0)` is how this crate refuses NaN together with out-of-range values; clippy's
// suggested `partial_cmp` spelling hides that intent.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod act; // safety layer between every command and the motors
pub mod camera; // Frame, the FrameSource trait, the grabber thread (newest frame wins)
pub mod config; // behavior-set TOML → validated Config
pub mod decide; // behaviors and the Controller (pure: percept + state → command)
pub mod demo; // scripted teachers, start poses, demonstration recording
pub mod eval; // lockstep evaluation episodes per task, scored against the simulator's truth
pub mod geom; // poses, points, angle helpers (SI units, REP 103 frames)
pub mod learn; // GMM/EM/BIC, GMR, SEDS, metrics, demonstration CSV, model files
pub mod omni; // OCamCalib camera model and per-pixel lookup tables
pub mod perception; // floor segmentation, visual features and PCA of the omni frame
pub mod plot; // SVG plots (trajectories, learned fields, PCA scree)
pub mod robot; // ARCOS protocol: packets, SIP, transports, connection driver, odometry
pub mod runtime; // the real-time loop, its threads, the injected clock, run reports
pub mod sim; // worlds, Pioneer kinematics, sonar, ARCOS robot emulator, lockstep harness
