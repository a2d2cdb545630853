//! Perception: from the camera frame to the percept the controller reads. So far this holds
//! the visual features computed from the binary floor image and the homing marker masks
//! (`features`); segmentation and PCA are built on other branches and join here.

pub mod features;
