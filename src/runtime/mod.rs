//! The run time: the one control tick and the two drivers that call it.
//!
//! - `tick`: perceive → decide → safety, one function for every driver.
//! - `control` (real time): the control thread runs the tick once a control period on the
//!   newest state and, with a camera, the period's frame as soon as it arrives; `robot_io`:
//!   the robot thread owns the ARCOS link, folds SIPs into the state and filters every
//!   command again before it is sent (each new one at once, the newest again at SIP rate
//!   with the freshest sonar); `latency`: the frame-to-command figures; `run` wires them with the camera, the teleop input and the
//!   recorder, and guarantees the motors are stopped and disabled on every way out.
//! - `lockstep` (eval, record, benches): the same tick stepped with the simulator on a
//!   simulated clock.
//! - `sources`: the in-process simulator and the camera source a run opens; `recorder`:
//!   the run's MCAP file (`foxglove_pb`: the protobuf images and sonar points in it);
//!   `live` (feature `live`): the same channels served to Foxglove while the robot drives;
//!   `preflight`: every check of a run's build phase that needs no hardware
//!   (`omnipilot check-config`).
//!
//! ```text
//!   robot-io thread ── RobotState ──▶ control thread ── Command ──▶ robot-io thread
//!   (SIP → state, safety, VEL/RVEL)    (ControlTick::step)          (at once, and per SIP)
//! ```

pub mod control;
pub mod foxglove_pb;
pub mod latency;
#[cfg(feature = "live")]
pub mod live;
pub mod lockstep;
pub mod preflight;
pub mod recorder;
pub mod report;
pub mod robot_io;
pub mod run;
pub mod sources;
pub mod supervise;
pub mod tick;
