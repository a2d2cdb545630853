//! Perception: from an omnidirectional frame to what the behaviors read. `segment` turns
//! the frame into the floor similarity map and the binary floor image (SPEC §3);
//! `features` computes the visual feature catalog (SPEC §4) from the floor image and the
//! homing marker masks; `pca` fits eigen-images of downsampled floor masks and projects
//! frames onto them (SPEC §4 "PCA"); `hog` computes histograms of oriented gradients
//! (the door detector's descriptor, thesis App. E); `pipeline` is the run-time stage (frame and sonar in,
//! feature vector out, allocation-free) that the control tick and the lockstep evaluator
//! call; `omnipilot perceive` (`cli::perceive`) runs the same stages on a single frame.

pub mod features;
pub mod hog;
pub mod pca;

pub mod pipeline;
pub mod segment;
