//! Acting: the safety layer that every motion command passes on its way to the motors,
//! whatever produced it (a learned behavior, a teacher's joystick, the wander). It cannot
//! be switched off against a real robot; only the lockstep evaluator may bypass it.

pub mod echo_memory;
pub mod safety;

pub use safety::{SafeCommand, SafetyLayer, SafetyParams, SafetyStats, Verdict};
