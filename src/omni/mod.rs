//! The omnidirectional camera: the OCamCalib (Scaramuzza) model read from a standard
//! `calib_results.txt`, and the per-pixel lookup tables built once from it.
//!
//! `ocam` is the camera model (pixel ↔ ray), `simrig` generates the calibration of the
//! simulated camera, `rig` adds the mounting (camera height, forward azimuth, masks) read
//! from `rig.toml`, `lut` holds the per-pixel tables (masks, floor point, sector, metric
//! radial bin, area weight) and `remap` the panoramic and bird's-eye views.

pub mod lut;
pub mod ocam;
pub mod remap;
pub mod rig;
pub mod simrig;

pub use lut::{FloorPixel, LutError, LutParams, OmniLut};
pub use ocam::{OcamError, OcamLoadError, OcamModel};
pub use remap::{BirdsEyeParams, PanoramaParams, Remap, RemapError};
pub use rig::{OmniRig, RigError, RigFile};
