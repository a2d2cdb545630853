//! The robot side: the ARCOS protocol of the Pioneer 3-DX spoken directly (no ARIA).
//!
//! `params` holds the P3-DX geometry and conversion factors (SPEC §1). The pure protocol
//! layer (packets, commands, SIP, CONFIG) never does I/O; the transports and the
//! connection driver sit on top of it.

pub mod command;
pub mod config_packet;
pub mod driver;
pub mod link;
pub mod odometry;
pub mod packet;
pub mod params;
pub mod sip;
pub mod sync;
pub mod transport;
