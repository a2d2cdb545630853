//! Perception: from an omnidirectional frame to what the behaviors read. `segment` turns
//! the frame into the floor similarity map and the binary floor image (SPEC §3);
//! `features` computes the visual feature catalog (SPEC §4) from the floor image and the
//! homing marker masks; `perceive` runs both on one frame (simulated or a PNG) for
//! `omnipilot perceive`, with an overlay and the world's truth; `pipeline` is the run-time
//! stage (frame and sonar in, feature vector out, allocation-free) that the control loop and
//! the lockstep evaluator call; `pca` fits eigen-images of downsampled floor masks and
//! projects frames onto them (SPEC §4 "PCA"), optionally inside `pipeline`.

pub mod features;
pub mod pca;

pub mod pipeline;
pub mod segment;
