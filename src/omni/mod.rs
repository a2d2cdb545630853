//! The omnidirectional camera: the OCamCalib (Scaramuzza) model read from a standard
//! `calib_results.txt`, and the per-pixel lookup tables built once from it.
