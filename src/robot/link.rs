//! One ARCOS connection over a [`Transport`]: the handshake, commands out, SIPs in.
//!
//! Handshake (SPEC §1, ARIA `ArRobot::asyncConnectHandler`): SYNC0, SYNC1, SYNC2, each
//! retried until echoed; a SIP during sync means the robot is still open from an earlier
//! session, so CLOSE is sent and the sync restarts. The SYNC2 echo carries the identity.
//! Then OPEN, the optional CONFIG request (reply 0x20, waited for with a timeout), the
//! optional HOSTBAUD switch, VEL 0 and RVEL 0 *before* ENABLE (ARCOS resumes the last motion
//! after an outage), ENABLE 1 and SONAR 1.

use std::io;
use std::time::{Duration, Instant};

use thiserror::Error;

use super::command::{host_baud_index, id, Command};
use super::config_packet::{ConfigPacket, CONFIG_PACKET_ID};
use super::packet::{Packet, PacketError, PacketReader, ReaderStats};
use super::sip::Sip;
use super::sync::RobotIdentity;
use super::transport::Transport;

/// Handshake tuning.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// How long to wait for each SYNC echo. The robot answers within one SIP cycle (100 ms);
    /// 300 ms leaves room for a loaded host.
    pub echo_timeout: Duration,
    /// Attempts per SYNC stage before the round is given up.
    pub sync_tries: u32,
    /// Full SYNC0..2 rounds (a "still open" CLOSE also starts a new round).
    pub sync_rounds: u32,
    /// Time to let the robot process CLOSE before syncing again.
    pub close_wait: Duration,
    /// Ask for the CONFIG packet after OPEN.
    pub request_config: bool,
    pub config_timeout: Duration,
    /// Switch the serial line to this baud after OPEN (9600/19200/38400/57600/115200).
    pub host_baud: Option<u32>,
    /// Turn the sonar on at the end of the handshake.
    pub sonar_on: bool,
    /// Enable the motors at the end of the handshake (after VEL 0 / RVEL 0). A run
    /// connects with this off, builds everything else, then calls
    /// [`Link::enable_motors`]; a reconnect re-enables them if they were enabled.
    pub enable_motors: bool,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            echo_timeout: Duration::from_millis(300),
            sync_tries: 3,
            sync_rounds: 3,
            close_wait: Duration::from_millis(300),
            request_config: true,
            config_timeout: Duration::from_millis(500),
            host_baud: None,
            sonar_on: true,
            enable_motors: true,
        }
    }
}

/// Errors of a link.
#[derive(Debug, Error)]
pub enum LinkError {
    #[error("robot link I/O: {0}")]
    Io(#[from] io::Error),
    #[error("no echo to SYNC{stage} after {rounds} rounds")]
    NoSync { stage: u8, rounds: u32 },
    #[error("HOSTBAUD {0} is not an ARCOS baud (9600, 19200, 38400, 57600, 115200)")]
    BadBaud(u32),
    #[error(transparent)]
    Packet(#[from] PacketError),
}

/// Counters of one link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub reader: ReaderStats,
    pub sips: u64,
    /// SIP-typed packets whose contents did not parse.
    pub bad_sips: u64,
    /// Valid packets that were neither SIPs nor expected replies.
    pub other_packets: u64,
    pub commands_sent: u64,
    /// Times the handshake found the robot still open and sent CLOSE.
    pub still_open_closes: u64,
    pub sync_retries: u64,
}

/// Outcome of one SYNC0..2 round.
enum Round {
    Synced(RobotIdentity),
    StillOpen,
    NoEcho(u8),
}

/// An open ARCOS connection.
pub struct Link {
    transport: Box<dyn Transport>,
    reader: PacketReader,
    identity: RobotIdentity,
    config: Option<ConfigPacket>,
    stats: LinkStats,
    last_send: Instant,
    tx: Vec<u8>,
    rx: [u8; 256],
}

fn is_sip_id(pid: u8) -> bool {
    pid & 0xF0 == 0x30
}

impl Link {
    /// Runs the full handshake on `transport`.
    pub fn connect(transport: Box<dyn Transport>, opts: &LinkOptions) -> Result<Self, LinkError> {
        let mut link = Self {
            transport,
            reader: PacketReader::new(),
            identity: RobotIdentity::default(),
            config: None,
            stats: LinkStats::default(),
            last_send: Instant::now(),
            tx: Vec::with_capacity(64),
            rx: [0; 256],
        };
        link.handshake(opts)?;
        Ok(link)
    }

    fn handshake(&mut self, opts: &LinkOptions) -> Result<(), LinkError> {
        let mut last_stage = 0;
        let mut identity = None;
        for _ in 0..opts.sync_rounds.max(1) {
            match self.sync_round(opts)? {
                Round::Synced(id) => {
                    identity = Some(id);
                    break;
                }
                Round::StillOpen => {
                    tracing::info!("robot still open from an earlier session; sending CLOSE");
                    self.stats.still_open_closes += 1;
                    self.send(&Command::Close)?;
                    self.drain_for(opts.close_wait)?;
                }
                Round::NoEcho(stage) => last_stage = stage,
            }
        }
        let Some(identity) = identity else {
            return Err(LinkError::NoSync {
                stage: last_stage,
                rounds: opts.sync_rounds,
            });
        };
        tracing::info!(name = %identity.name, class = %identity.class, subclass = %identity.subclass, "robot synced");
        self.identity = identity;
        self.send(&Command::Open)?;
        if opts.request_config {
            self.send(&Command::Config)?;
            let deadline = Instant::now() + opts.config_timeout;
            while self.config.is_none() && Instant::now() < deadline {
                let left = deadline.saturating_duration_since(Instant::now());
                if let Some(p) = self.next_packet(left)? {
                    self.absorb(&p);
                }
            }
            if self.config.is_none() {
                tracing::info!("no CONFIG reply; continuing without it");
            }
        }
        if let Some(baud) = opts.host_baud {
            let index = host_baud_index(baud).ok_or(LinkError::BadBaud(baud))?;
            self.send(&Command::HostBaud(index))?;
            // Let the command leave at the old speed before the line changes under it.
            std::thread::sleep(Duration::from_millis(50));
            self.transport.set_baud(baud)?;
            self.reader.clear();
        }
        if opts.enable_motors {
            self.enable_motors()?;
        }
        if opts.sonar_on {
            self.send(&Command::Sonar(true))?;
        }
        Ok(())
    }

    /// VEL 0, RVEL 0, ENABLE 1: after any outage ARCOS resumes the last motion on ENABLE,
    /// so it is zeroed first.
    pub fn enable_motors(&mut self) -> Result<(), LinkError> {
        self.send(&Command::Vel(0))?;
        self.send(&Command::RVel(0))?;
        self.send(&Command::Enable(true))
    }

    fn sync_round(&mut self, opts: &LinkOptions) -> Result<Round, LinkError> {
        let stages = [
            (Command::Sync0, id::SYNC0),
            (Command::Sync1, id::SYNC1),
            (Command::Sync2, id::SYNC2),
        ];
        let mut identity = RobotIdentity::default();
        for (stage, (cmd, echo_id)) in stages.iter().enumerate() {
            let mut echoed = false;
            for attempt in 0..opts.sync_tries.max(1) {
                if attempt > 0 {
                    self.stats.sync_retries += 1;
                }
                self.send(cmd)?;
                let deadline = Instant::now() + opts.echo_timeout;
                while !echoed && Instant::now() < deadline {
                    let left = deadline.saturating_duration_since(Instant::now());
                    let Some(p) = self.next_packet(left)? else {
                        continue;
                    };
                    if is_sip_id(p.id()) {
                        return Ok(Round::StillOpen);
                    }
                    if p.id() == *echo_id {
                        if *echo_id == id::SYNC2 {
                            identity = RobotIdentity::parse(p.args());
                        }
                        echoed = true;
                    } else {
                        self.stats.other_packets += 1;
                    }
                }
                if echoed {
                    break;
                }
            }
            if !echoed {
                return Ok(Round::NoEcho(stage as u8));
            }
        }
        Ok(Round::Synced(identity))
    }

    /// Reads and drops packets for `dur` (used after CLOSE).
    fn drain_for(&mut self, dur: Duration) -> Result<(), LinkError> {
        let deadline = Instant::now() + dur;
        while Instant::now() < deadline {
            let left = deadline.saturating_duration_since(Instant::now());
            if self.next_packet(left)?.is_some() {
                self.stats.other_packets += 1;
            }
        }
        Ok(())
    }

    /// Bookkeeping for a packet that is not the one being waited for.
    fn absorb(&mut self, p: &Packet) {
        if p.id() == CONFIG_PACKET_ID {
            self.config = Some(ConfigPacket::parse(p.args()));
        } else if is_sip_id(p.id()) {
            self.stats.sips += 1;
        } else {
            self.stats.other_packets += 1;
        }
    }

    /// The next valid packet, waiting at most `timeout`.
    pub fn next_packet(&mut self, timeout: Duration) -> Result<Option<Packet>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(p) = self.reader.pop() {
                self.stats.reader = self.reader.stats();
                return Ok(Some(p));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.stats.reader = self.reader.stats();
                return Ok(None);
            }
            let n = self.transport.read(&mut self.rx, left)?;
            // The reader has room for at least one read buffer once popped empty.
            let mut rest = &self.rx[..n];
            while !rest.is_empty() {
                let taken = self.reader.push(rest);
                rest = &rest[taken..];
                if taken == 0 {
                    break;
                }
            }
        }
    }

    /// The next SIP, waiting at most `timeout`; other packets are handled and counted.
    pub fn next_sip(&mut self, timeout: Duration) -> Result<Option<Sip>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(p) = self.next_packet(left)? else {
                return Ok(None);
            };
            if is_sip_id(p.id()) {
                match Sip::from_packet(&p) {
                    Ok(sip) => {
                        self.stats.sips += 1;
                        return Ok(Some(sip));
                    }
                    Err(e) => {
                        tracing::debug!(error = %e, "dropping malformed SIP");
                        self.stats.bad_sips += 1;
                    }
                }
            } else {
                self.absorb(&p);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Sends one command.
    pub fn send(&mut self, cmd: &Command) -> Result<(), LinkError> {
        self.tx.clear();
        cmd.encode_into(&mut self.tx)?;
        self.transport.write_all(&self.tx)?;
        self.last_send = Instant::now();
        self.stats.commands_sent += 1;
        Ok(())
    }

    /// Time since the last command went out (for the keep-alive).
    pub fn since_last_send(&self) -> Duration {
        self.last_send.elapsed()
    }

    pub fn identity(&self) -> &RobotIdentity {
        &self.identity
    }

    /// The CONFIG reply, if the robot sent one.
    pub fn config(&self) -> Option<&ConfigPacket> {
        self.config.as_ref()
    }

    pub fn stats(&self) -> LinkStats {
        LinkStats {
            reader: self.reader.stats(),
            ..self.stats
        }
    }

    /// Clean close: motors off, then CLOSE.
    pub fn close(mut self) -> Result<(), LinkError> {
        self.send(&Command::Enable(false))?;
        self.send(&Command::Close)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::sip::Sip;
    use std::collections::VecDeque;
    use std::sync::{Arc, Mutex};

    /// In-memory robot: echoes SYNCs (if `answers`), optionally sends one SIP first (a robot
    /// still open from an earlier session) until it sees CLOSE, never answers CONFIG.
    struct Scripted {
        answers: bool,
        still_open: bool,
        synced: bool,
        reader: PacketReader,
        outbox: VecDeque<u8>,
        log: Arc<Mutex<Vec<Command>>>,
    }

    impl Transport for Scripted {
        fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
            if self.still_open && self.outbox.is_empty() {
                let mut v = Vec::new();
                Sip::default().to_packet().encode_into(&mut v);
                self.outbox.extend(v);
            }
            if self.outbox.is_empty() {
                std::thread::sleep(timeout.min(Duration::from_millis(5)));
                return Ok(0);
            }
            let n = buf.len().min(self.outbox.len());
            for b in buf.iter_mut().take(n) {
                *b = self.outbox.pop_front().unwrap_or(0);
            }
            Ok(n)
        }
        fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
            self.reader.push(data);
            while let Some(p) = self.reader.pop() {
                // An open robot reads IDs 0–2 as PULSE/OPEN/CLOSE.
                let Ok(cmd) = Command::decode(&p, self.synced || self.still_open) else {
                    continue;
                };
                self.log
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push(cmd.clone());
                let mut reply = Vec::new();
                match cmd {
                    Command::Close => self.still_open = false,
                    Command::Sync0 | Command::Sync1 if self.answers && !self.still_open => {
                        Packet::empty(p.id()).encode_into(&mut reply)
                    }
                    Command::Sync2 if self.answers && !self.still_open => {
                        self.synced = true;
                        RobotIdentity::new("n", "c", "s")
                            .to_packet()
                            .map_err(io::Error::other)?
                            .encode_into(&mut reply)
                    }
                    _ => {}
                }
                self.outbox.extend(reply);
            }
            Ok(())
        }
        fn set_baud(&mut self, _baud: u32) -> io::Result<()> {
            Ok(())
        }
        fn describe(&self) -> String {
            "scripted".into()
        }
    }

    fn scripted(answers: bool, still_open: bool) -> (Box<dyn Transport>, Arc<Mutex<Vec<Command>>>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let t = Scripted {
            answers,
            still_open,
            synced: false,
            reader: PacketReader::new(),
            outbox: VecDeque::new(),
            log: log.clone(),
        };
        (Box::new(t), log)
    }

    fn fast() -> LinkOptions {
        LinkOptions {
            echo_timeout: Duration::from_millis(20),
            close_wait: Duration::from_millis(20),
            config_timeout: Duration::from_millis(30),
            ..LinkOptions::default()
        }
    }

    #[test]
    fn handshake_order_without_config_reply() {
        let (t, log) = scripted(true, false);
        let link = Link::connect(t, &fast()).expect("handshake");
        assert_eq!(link.identity(), &RobotIdentity::new("n", "c", "s"));
        assert!(link.config().is_none(), "no CONFIG reply was sent");
        use Command::*;
        let want = vec![
            Sync0,
            Sync1,
            Sync2,
            Open,
            Config,
            Vel(0),
            RVel(0),
            Enable(true),
            Sonar(true),
        ];
        assert_eq!(*log.lock().unwrap(), want);
    }

    #[test]
    fn still_open_robot_gets_close_then_resync() {
        let (t, log) = scripted(true, true);
        let link = Link::connect(t, &fast()).expect("handshake");
        assert_eq!(link.stats().still_open_closes, 1);
        let log = log.lock().unwrap();
        use Command::*;
        // The first SYNC0 reaches an open robot, which reads it as PULSE.
        assert_eq!(&log[..2], &[Pulse, Close]);
        assert_eq!(&log[2..5], &[Sync0, Sync1, Sync2]);
    }

    #[test]
    fn silent_robot_fails_after_all_rounds() {
        let (t, log) = scripted(false, false);
        let opts = fast();
        match Link::connect(t, &opts) {
            Err(LinkError::NoSync {
                stage: 0,
                rounds: 3,
            }) => {}
            Err(e) => panic!("wrong error {e}"),
            Ok(_) => panic!("a silent robot cannot sync"),
        }
        // 3 rounds × 3 tries of SYNC0.
        assert_eq!(log.lock().unwrap().len(), 9);
    }
}
