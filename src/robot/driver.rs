//! The robot connection as the robot thread sees it: connect once, then [`RobotDriver::poll`]
//! forever. The driver watches the SIP stream, declares the link lost after `link_timeout`
//! without a valid SIP, reconnects with exponential backoff (reopening the transport and
//! running the full handshake, which zeroes VEL/RVEL before ENABLE), and sends a PULSE when
//! nothing else went out for `keepalive_after` (ARCOS wants something at least every 500 ms).
//! It never panics on anything the robot or the line does.

use std::time::{Duration, Instant};

use thiserror::Error;

use super::command::Command;
use super::link::{Link, LinkError, LinkOptions, LinkStats};
use super::packet::ReaderStats;
use super::sip::Sip;
use super::sync::RobotIdentity;
use super::transport::{self, RobotEndpoint, TransportError};

/// Driver tuning.
#[derive(Debug, Clone)]
pub struct DriverOptions {
    pub link: LinkOptions,
    /// No valid SIP for this long means the link is lost (10 SIP periods).
    pub link_timeout: Duration,
    /// Send a PULSE when nothing was sent for this long; 400 ms keeps well inside the
    /// 500 ms the client must not stay silent.
    pub keepalive_after: Duration,
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
}

impl Default for DriverOptions {
    fn default() -> Self {
        Self {
            link: LinkOptions::default(),
            link_timeout: Duration::from_secs(1),
            keepalive_after: Duration::from_millis(400),
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(2),
        }
    }
}

/// Errors the driver reports to its caller.
#[derive(Debug, Error)]
pub enum DriverError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("robot link is down (reconnecting)")]
    NotConnected,
}

/// What one [`RobotDriver::poll`] saw.
#[derive(Debug, Clone, PartialEq)]
pub enum DriverEvent {
    Sip(Sip),
    /// Nothing arrived within the timeout (or a reconnect attempt failed).
    Idle,
    /// The link was just declared lost.
    LinkLost,
    /// The link is back after a loss.
    Reconnected,
}

/// Counters over the driver's whole life (all links).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    pub packets_ok: u64,
    pub packets_dropped: u64,
    pub bytes_discarded: u64,
    pub sips: u64,
    pub reconnects: u64,
    pub link_losses: u64,
    pub failed_connects: u64,
    pub keepalives: u64,
}

/// Owns the endpoint and the current link.
pub struct RobotDriver {
    endpoint: RobotEndpoint,
    opts: DriverOptions,
    link: Option<Link>,
    identity: RobotIdentity,
    last_sip: Instant,
    next_attempt: Instant,
    backoff: Duration,
    /// Reader counters of links already closed.
    past: ReaderStats,
    stats: DriverStats,
}

impl RobotDriver {
    /// Opens the endpoint and runs the handshake; fails if the robot does not answer.
    pub fn connect(endpoint: RobotEndpoint, opts: DriverOptions) -> Result<Self, DriverError> {
        let link = Self::open_link(&endpoint, &opts.link)?;
        let now = Instant::now();
        Ok(Self {
            endpoint,
            identity: link.identity().clone(),
            link: Some(link),
            last_sip: now,
            next_attempt: now,
            backoff: opts.backoff_initial,
            opts,
            past: ReaderStats::default(),
            stats: DriverStats::default(),
        })
    }

    fn open_link(endpoint: &RobotEndpoint, opts: &LinkOptions) -> Result<Link, DriverError> {
        let t = transport::open(endpoint)?;
        Ok(Link::connect(t, opts)?)
    }

    /// Waits up to `timeout` for the next event. During a reconnect attempt the handshake
    /// may take longer than `timeout` (up to rounds × stages × tries × echo timeout).
    pub fn poll(&mut self, timeout: Duration) -> DriverEvent {
        let deadline = Instant::now() + timeout;
        loop {
            let event = if self.link.is_some() {
                self.poll_link(deadline)
            } else {
                self.try_reconnect(deadline)
            };
            if let Some(e) = event {
                return e;
            }
            if Instant::now() >= deadline {
                return DriverEvent::Idle;
            }
        }
    }

    fn poll_link(&mut self, deadline: Instant) -> Option<DriverEvent> {
        let link = self.link.as_mut()?;
        if link.since_last_send() >= self.opts.keepalive_after {
            if let Err(e) = link.send(&Command::Pulse) {
                return Some(self.lose_link(&e.to_string()));
            }
            self.stats.keepalives += 1;
        }
        let now = Instant::now();
        let keepalive_due = self
            .opts
            .keepalive_after
            .saturating_sub(link.since_last_send());
        let lost_at = self.last_sip + self.opts.link_timeout;
        let wait = deadline
            .saturating_duration_since(now)
            .min(keepalive_due)
            .min(lost_at.saturating_duration_since(now))
            .max(Duration::from_millis(1));
        match link.next_sip(wait) {
            Ok(Some(sip)) => {
                self.last_sip = Instant::now();
                self.stats.sips += 1;
                Some(DriverEvent::Sip(sip))
            }
            Ok(None) if self.last_sip.elapsed() >= self.opts.link_timeout => {
                Some(self.lose_link("no SIP within the link timeout"))
            }
            Ok(None) => None,
            Err(e) => Some(self.lose_link(&e.to_string())),
        }
    }

    fn lose_link(&mut self, why: &str) -> DriverEvent {
        if let Some(link) = self.link.take() {
            self.fold(link.stats());
        }
        tracing::warn!(endpoint = %self.endpoint, reason = why, "robot link lost");
        self.stats.link_losses += 1;
        self.backoff = self.opts.backoff_initial;
        self.next_attempt = Instant::now() + self.backoff;
        DriverEvent::LinkLost
    }

    fn fold(&mut self, s: LinkStats) {
        self.past.packets_ok += s.reader.packets_ok;
        self.past.packets_dropped += s.reader.packets_dropped;
        self.past.bytes_discarded += s.reader.bytes_discarded;
    }

    fn try_reconnect(&mut self, deadline: Instant) -> Option<DriverEvent> {
        let now = Instant::now();
        if now < self.next_attempt {
            std::thread::sleep(
                self.next_attempt
                    .min(deadline)
                    .saturating_duration_since(now),
            );
            if Instant::now() < self.next_attempt {
                return None;
            }
        }
        match Self::open_link(&self.endpoint, &self.opts.link) {
            Ok(link) => {
                self.identity = link.identity().clone();
                self.link = Some(link);
                self.last_sip = Instant::now();
                self.backoff = self.opts.backoff_initial;
                self.stats.reconnects += 1;
                tracing::info!(endpoint = %self.endpoint, "robot link re-established");
                Some(DriverEvent::Reconnected)
            }
            Err(e) => {
                tracing::debug!(endpoint = %self.endpoint, error = %e, "reconnect failed");
                self.stats.failed_connects += 1;
                self.next_attempt = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(self.opts.backoff_max);
                // Return so the caller sees time pass while the robot is away.
                Some(DriverEvent::Idle)
            }
        }
    }

    /// Enables the motors (VEL 0, RVEL 0, ENABLE 1) and re-enables them after every
    /// reconnect from now on.
    pub fn enable_motors(&mut self) -> Result<(), DriverError> {
        self.opts.link.enable_motors = true;
        let link = self.link.as_mut().ok_or(DriverError::NotConnected)?;
        match link.enable_motors() {
            Ok(()) => Ok(()),
            Err(e) => {
                let msg = e.to_string();
                self.lose_link(&msg);
                Err(e.into())
            }
        }
    }

    /// True while a link is up.
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// Sends VEL (mm/s) and RVEL (deg/s).
    pub fn send_motion(&mut self, v_mm_s: i16, w_deg_s: i16) -> Result<(), DriverError> {
        self.send(&Command::Vel(v_mm_s))?;
        self.send(&Command::RVel(w_deg_s))
    }

    /// Sends an SI twist (m/s, rad/s) as VEL + RVEL, rounded and clamped to the P3-DX limits.
    pub fn send_twist(&mut self, v_m_s: f64, w_rad_s: f64) -> Result<(), DriverError> {
        let (v_mm_s, w_deg_s) = super::command::twist_to_wire(v_m_s, w_rad_s);
        self.send_motion(v_mm_s, w_deg_s)
    }

    /// Sends any command; fails while the link is down.
    pub fn send(&mut self, cmd: &Command) -> Result<(), DriverError> {
        let link = self.link.as_mut().ok_or(DriverError::NotConnected)?;
        match link.send(cmd) {
            Ok(()) => Ok(()),
            Err(e) => {
                let msg = e.to_string();
                self.lose_link(&msg);
                Err(e.into())
            }
        }
    }

    pub fn stats(&self) -> DriverStats {
        let cur = self
            .link
            .as_ref()
            .map(|l| l.stats().reader)
            .unwrap_or_default();
        DriverStats {
            packets_ok: self.past.packets_ok + cur.packets_ok,
            packets_dropped: self.past.packets_dropped + cur.packets_dropped,
            bytes_discarded: self.past.bytes_discarded + cur.bytes_discarded,
            ..self.stats
        }
    }

    /// The identity from the most recent SYNC2 echo.
    pub fn identity(&self) -> &RobotIdentity {
        &self.identity
    }

    /// The CONFIG reply of the current link, if any.
    pub fn config(&self) -> Option<&super::config_packet::ConfigPacket> {
        self.link.as_ref().and_then(|l| l.config())
    }

    pub fn endpoint(&self) -> &RobotEndpoint {
        &self.endpoint
    }

    /// Clean close (ENABLE 0, CLOSE) if the link is up.
    pub fn close(mut self) -> Result<(), DriverError> {
        match self.link.take() {
            Some(link) => Ok(link.close()?),
            None => Ok(()),
        }
    }
}
