//! Integration tests: one test binary, one module per area.

mod config;
mod omni;
mod safety;
mod sim;
