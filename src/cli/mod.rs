//! The application layer's commands that are more than a call into the library: perceiving
//! one frame with its overlay and truth (`omnipilot perceive`) and rendering the bench
//! recording (`omnipilot bench-data`).

pub mod bench_data;
pub mod perceive;
