//! Perception: from an omnidirectional frame to what the behaviors read. `segment` turns
//! the frame into the floor similarity map and the binary floor image (SPEC §3).

pub mod segment;
