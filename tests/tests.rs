//! Integration tests: one test binary, one module per area.

mod config;
mod omni;
mod robot;
mod run;
mod safety;
mod sim;
