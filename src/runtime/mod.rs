//! The run-time loop: the injected clock, the latest-value slots between threads, the
//! control thread (fixed rate: perceive → decide) and the robot I/O thread (SIP rate:
//! safety layer with the freshest sonar → ARCOS), and the report a run leaves behind.

pub mod clock;
pub mod slot;
