//! omnipilot: learn vision-based mobile-robot behaviors from demonstration and drive a
//! Pioneer 3-DX with them.
//!
//! The modules follow the path of the data, **sense → perceive → decide → act**, with the
//! simulator and the run-time loop around that spine. They are listed here by layer, from
//! the bottom; a module uses only modules of its own layer or below (`tests/layers.rs`
//! fails on an edge that points up). Start reading at `runtime::tick` (the one control
//! tick), `decide` (the pure `Controller::step`) and `act` (the safety layer every command
//! passes).

// `!(x > 0.0)` is how this crate refuses NaN together with out-of-range values; clippy's
// suggested `partial_cmp` spelling hides that intent.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

// Shared types: geometry, time, hand-off between threads, the velocity command, the tasks,
// the versioned model files.
pub mod clock; // the injected clock (monotonic on the robot, simulated in lockstep)
pub mod files; // the one bounded reader of user files (regular files under a size limit)
pub mod geom; // poses, points, angle helpers (SI units, REP 103 frames)
pub mod mcap_read; // the one MCAP reader: CRCs checked, damaged chunks and messages skipped
pub mod model_file; // versioned JSON model files: size limit, key paths, validate (PCA and learn)
pub mod motion; // the velocity command every layer passes along
pub mod plot; // SVG rendering of plain plot data (trajectories, fields, curves)
pub mod progress; // progress of long work: bars on a terminal, plain lines in logs, or nothing
pub mod secret; // the one token of every listening port: made, read, created 0600, compared in constant time
pub mod scenario; // the scenario classes: corridor, open room, cluttered (thesis §5.1)
pub mod signals; // SIGINT and SIGTERM as a stop flag for long-running commands
pub mod slot; // latest-value slots between threads (newest wins)
pub mod task; // corridor, avoid, homing, wander, course
pub mod threads; // named threads and panic messages

// Sensors and actuators.
pub mod omni; // OCamCalib camera model and per-pixel lookup tables
pub mod robot; // ARCOS protocol: packets, SIP, transports, connection driver, limits

pub mod camera; // Frame, the FrameSource trait, the grabber thread, replay, V4L2
pub mod codec; // JPEG and PNG encoders (jpeg-encoder, png) and the RGB canvas the views draw on
pub mod sim; // worlds, kinematics, sonar, renderer, simulated camera, ARCOS emulator

// The pipeline: perceive → learn (models) → decide → act.
pub mod perception; // floor segmentation, visual features and PCA of the omni frame
pub mod learn; // GMM/EM/BIC, GMR, SEDS, ANN, metrics, demonstration data, model files
pub mod decide; // behaviors and the Controller (pure: percept + state → command)
pub mod act; // safety layer between every command and the motors

// Configuration and inputs.
pub mod config; // behavior-set TOML → validated Config
pub mod teleop; // joystick and steering-wheel teleoperation inputs

// The run time: the one tick, its real-time threads, the lockstep driver, the recorder.
pub mod runtime;

// Demonstrations and the application layer.
pub mod demo; // scripted teachers, start poses, demonstration recording and export
pub mod doctor; // checks a robot PC: serial port, ARCOS handshake, camera, calibration, models, disk
pub mod eval; // lockstep evaluation episodes per task, scored against the simulator's truth
pub mod train; // train ds / ann / behavior and rollout: read files, train, write models and plots
pub mod cli; // the command line: flags, typed options, dispatch (the binary calls cli::main)
