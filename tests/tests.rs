//! Integration tests: one test binary, one module per area.

mod config;
mod omni;
mod render;
mod robot;
mod run;
mod safety;
mod segment;
mod sim;
