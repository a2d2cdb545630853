//! The robot side: the ARCOS protocol of the Pioneer 3-DX spoken directly (no ARIA).
//!
//! Bottom up: `params` holds the P3-DX geometry and conversion factors (SPEC §1); the pure
//! protocol layer (`packet` framing and the resynchronising reader, `command` client commands,
//! `sip` server information packets, `sync` the SYNC2 identity, `config_packet` the 0x20
//! reply, `odometry` the 15-bit position unwrapping) never does I/O. On top sit `transport`
//! (serial and TCP byte pipes), `link` (one connection: handshake, commands, SIPs) and
//! `driver` (the long-lived connection with link-loss detection, keep-alive and reconnect).
//! `state` is what the rest of the program knows about the robot, in SI units.

pub mod params;

pub mod command;
pub mod config_packet;
pub mod odometry;
pub mod packet;
pub mod sip;
pub mod sync;

pub mod driver;
pub mod link;
pub mod transport;

pub mod limits;
pub mod state;
