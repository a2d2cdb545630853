//! Remote teleoperation with a steering wheel and an accelerator pedal (SPEC §5, thesis
//! §4.2.1): the teacher sits at another PC, turns the wheel and presses the pedal; the robot
//! drives with what arrives over TCP and stops when it stops arriving.
//!
//! - [`station`]: the teacher's PC reads the wheel set and sends a command line every 50 ms
//!   (`omnipilot wheel`);
//! - [`server`]: the robot's command server and the line protocol (`run --teleop remote:`);
//! - [`view`]: the teacher's view, the robot's camera image with the sonar drawn in, as MJPEG
//!   over HTTP (`,view=PORT`).
//!
//! The items are re-exported here, so `teleop::remote::WheelSpec` and the like name them.

pub mod server;
pub mod station;
pub mod view;

pub use server::{encode_line, parse_line, serve, RemoteSpec, RemoteStats, MAX_LINE_BYTES};
pub use station::{
    run_station, wheel_command, WheelSpec, WheelState, DEAD_ZONE_DEG, FULL_TURN_DEG, SEND_PERIOD,
};
pub use view::{draw_sonar, draw_sonar_birds_eye, serve_view, Telemetry, ViewFeed};
