//! The ARCOS robot emulator: the server side of the protocol over any byte stream, driving a
//! [`RobotBody`].
//!
//! It answers SYNC0/1/2 (the SYNC2 echo names it `omnipilot-sim` / `Pioneer` / `p3dx-sh`),
//! OPEN, CONFIG (0x20 built from the body limits), ENABLE, SONAR, the motion commands and the
//! limit setters, SETO, PULSE and CLOSE; while open it sends a SIP every 100 ms. Like ARCOS it
//! stops the body when it has heard no packet for 2 s and resumes the last motion when packets
//! come again, and it remembers the last motion across CLOSE and a disabled motor state, so a
//! client that ENABLEs without zeroing VEL/RVEL first sees the old motion resume. Motion
//! commands received while the motors are disabled only update that remembered setpoint.
//! The body is stepped in real time (every 10 ms) in the serve loop.
//!
//! [`EmulatorHandle`] stops the emulator, "cuts the cable" (bytes in are dropped, nothing goes
//! out) and restores it, and exposes counters and the log of decoded commands for tests.

use std::io;
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use crate::geom::{wrap_angle, Pose2};
use crate::robot::command::Command;
use crate::robot::config_packet::ConfigPacket;
use crate::robot::packet::{Packet, PacketReader};
use crate::robot::params::{
    ANGLE_CONV_FACTOR_RAD, MAX_V_M_S, MAX_W_DEG_S, SIP_PERIOD_S, WATCHDOG_S, WHEEL_BASE_M,
};
use crate::robot::sip::{Sip, SipFlags, SipIo, SonarReading, StallBump, MAX_SONAR_READINGS};
use crate::robot::sync::RobotIdentity;
use crate::robot::transport::{SerialTransport, TcpTransport, Transport};
use crate::sim::body::{BodyLimits, BodyMotion, RobotBody, SonarEcho};

/// Emulator settings.
#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    pub identity: RobotIdentity,
    pub serial_number: String,
    pub sip_period: Duration,
    /// Body integration step; 10 ms keeps the pose error of a 2 m/s robot under 2 cm per step.
    pub step_period: Duration,
    pub watchdog: Duration,
    /// Fault injection: corrupt the checksum of every n-th SIP (a noisy serial line).
    pub corrupt_every_nth_sip: Option<u32>,
}

impl Default for EmulatorOptions {
    fn default() -> Self {
        Self {
            identity: RobotIdentity::new("omnipilot-sim", "Pioneer", "p3dx-sh"),
            serial_number: "SIM-0001".into(),
            sip_period: Duration::from_secs_f64(SIP_PERIOD_S),
            step_period: Duration::from_millis(10),
            watchdog: Duration::from_secs_f64(WATCHDOG_S),
            corrupt_every_nth_sip: None,
        }
    }
}

/// Emulator counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    pub packets_ok: u64,
    pub packets_dropped: u64,
    pub bytes_discarded: u64,
    /// Valid packets that did not decode as a client command.
    pub bad_commands: u64,
    pub commands: u64,
    pub sips_sent: u64,
    pub opens: u64,
    pub closes: u64,
    pub watchdog_trips: u64,
    /// Bytes that arrived while the link was cut (lost, as on a pulled cable).
    pub bytes_lost_while_cut: u64,
    pub write_errors: u64,
    /// TCP clients served to completion.
    pub sessions: u64,
}

/// Entries kept in the command log before it stops growing.
const LOG_CAPACITY: usize = 100_000;

struct Shared {
    stop: AtomicBool,
    cut: AtomicBool,
    stats: Mutex<EmulatorStats>,
    log: Mutex<Vec<(Instant, Command)>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking test thread must not take the emulator down with a poisoned lock.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Control and inspection handle; cheap to clone, usable from any thread.
#[derive(Clone)]
pub struct EmulatorHandle {
    shared: Arc<Shared>,
}

impl EmulatorHandle {
    /// Asks the serve loops to return.
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::SeqCst);
    }
    /// Simulates a pulled cable: incoming bytes are dropped, nothing is sent.
    pub fn cut_link(&self) {
        self.shared.cut.store(true, Ordering::SeqCst);
    }
    pub fn restore_link(&self) {
        self.shared.cut.store(false, Ordering::SeqCst);
    }
    pub fn is_cut(&self) -> bool {
        self.shared.cut.load(Ordering::SeqCst)
    }
    pub fn stats(&self) -> EmulatorStats {
        *lock(&self.shared.stats)
    }
    /// Every decoded client command so far, in arrival order.
    pub fn command_log(&self) -> Vec<Command> {
        lock(&self.shared.log)
            .iter()
            .map(|(_, c)| c.clone())
            .collect()
    }
    /// The command log with arrival times.
    pub fn command_log_timed(&self) -> Vec<(Instant, Command)> {
        lock(&self.shared.log).clone()
    }
    fn stopped(&self) -> bool {
        self.shared.stop.load(Ordering::SeqCst)
    }
}

/// A pty emulator running on its own thread.
pub struct PtyEmulator {
    pub join: JoinHandle<()>,
    /// The pty slave path, usable as `serial:<path>`.
    pub slave_path: String,
    pub handle: EmulatorHandle,
}

/// The emulator, generic over the simulated body.
pub struct Emulator<B: RobotBody> {
    body: Arc<Mutex<B>>,
    opts: EmulatorOptions,
    handle: EmulatorHandle,
}

/// Per-connection protocol state.
struct Session {
    /// 0: nothing, 1: SYNC0 echoed, 2: SYNC1 echoed, 3: SYNC2 echoed.
    sync_stage: u8,
    open: bool,
    motors_enabled: bool,
    sonar_on: bool,
    e_stop: bool,
    /// The motion ARCOS would resume (after the watchdog, or on ENABLE).
    motion: BodyMotion,
    last_rx: Instant,
    watchdog_tripped: bool,
    /// Odometry origin set by SETO, in the body's odometry frame.
    origin: Pose2,
    reader: PacketReader,
    tx: Vec<u8>,
    echoes: Vec<SonarEcho>,
}

const STOPPED: BodyMotion = BodyMotion::Twist {
    v_m_s: 0.0,
    w_rad_s: 0.0,
};

impl<B: RobotBody + 'static> Emulator<B> {
    pub fn new(body: Arc<Mutex<B>>, opts: EmulatorOptions) -> Self {
        let shared = Shared {
            stop: AtomicBool::new(false),
            cut: AtomicBool::new(false),
            stats: Mutex::new(EmulatorStats::default()),
            log: Mutex::new(Vec::new()),
        };
        Self {
            body,
            opts,
            handle: EmulatorHandle {
                shared: Arc::new(shared),
            },
        }
    }

    pub fn handle(&self) -> EmulatorHandle {
        self.handle.clone()
    }

    /// Creates a pty pair and serves its master on a new thread. `serialport` does not
    /// promise that creating pty pairs is thread-safe (on Linux it uses `ptsname_r`, on
    /// other systems the static buffer of `ptsname`), so every creation in the process is
    /// serialised here and callers need no lock of their own.
    pub fn spawn_pty(self) -> io::Result<PtyEmulator> {
        static PAIR_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let pair = {
            // A panic while holding it cannot leave the lock's () inconsistent.
            let _creating = PAIR_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            TTYPort::pair()
        };
        let (master, slave) = pair.map_err(io::Error::from)?;
        let slave_path = slave
            .name()
            .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "pty slave has no name"))?;
        // `pair()` neither sets TIOCEXCL nor takes a flock on the slave, so clients can open
        // (and on reconnect reopen) it by path exclusively while this descriptor stays open.
        let handle = self.handle();
        let join = crate::threads::spawn_named("arcos-emulator", move || {
            // Holding the slave open keeps the master readable while a client reopens it.
            let _slave = slave;
            let mut t = SerialTransport::from_port(master);
            if let Err(e) = self.serve(&mut t) {
                tracing::warn!(error = %e, "emulator pty session ended");
            }
        })?;
        Ok(PtyEmulator {
            join,
            slave_path,
            handle,
        })
    }

    /// Serves TCP clients one after another (like MobileSim on 8101) until stopped.
    pub fn serve_tcp(&self, listener: TcpListener) -> io::Result<()> {
        listener.set_nonblocking(true)?;
        while !self.handle.stopped() {
            match listener.accept() {
                Ok((stream, peer)) => {
                    stream.set_nonblocking(false)?;
                    tracing::info!(%peer, "emulator: client connected");
                    let mut t = TcpTransport::from_stream(stream)?;
                    if let Err(e) = self.serve(&mut t) {
                        tracing::info!(%peer, error = %e, "emulator: client gone");
                    }
                    // A vanished client leaves the robot standing, as MobileSim does.
                    lock(&self.body).command(STOPPED);
                    lock(&self.handle.shared.stats).sessions += 1;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Serves one byte stream until stopped (`Ok`) or the stream fails (`Err`).
    pub fn serve(&self, t: &mut dyn Transport) -> io::Result<()> {
        let now = Instant::now();
        let mut s = Session {
            sync_stage: 0,
            open: false,
            motors_enabled: false,
            sonar_on: true,
            e_stop: false,
            motion: STOPPED,
            last_rx: now,
            watchdog_tripped: false,
            origin: Pose2::new(0.0, 0.0, 0.0),
            reader: PacketReader::new(),
            tx: Vec::with_capacity(256),
            echoes: Vec::with_capacity(64),
        };
        let base = self.handle.stats();
        let mut last_step = now;
        let mut next_sip = now + self.opts.sip_period;
        let mut rx = [0u8; 256];
        while !self.handle.stopped() {
            let n = t.read(&mut rx, Duration::from_millis(2))?;
            if self.handle.is_cut() {
                lock(&self.handle.shared.stats).bytes_lost_while_cut += n as u64;
            } else if n > 0 {
                let mut rest = &rx[..n];
                loop {
                    let taken = s.reader.push(rest);
                    rest = &rest[taken..];
                    while let Some(p) = s.reader.pop() {
                        self.on_packet(&mut s, &p, t);
                    }
                    if rest.is_empty() || taken == 0 {
                        break;
                    }
                }
                let r = s.reader.stats();
                let mut st = lock(&self.handle.shared.stats);
                st.packets_ok = base.packets_ok + r.packets_ok;
                st.packets_dropped = base.packets_dropped + r.packets_dropped;
                st.bytes_discarded = base.bytes_discarded + r.bytes_discarded;
            }
            let now = Instant::now();
            if now.duration_since(last_step) >= self.opts.step_period {
                lock(&self.body).advance(now.duration_since(last_step).as_secs_f64());
                last_step = now;
            }
            if s.open && !s.watchdog_tripped && now.duration_since(s.last_rx) >= self.opts.watchdog
            {
                tracing::debug!("emulator watchdog: nothing heard, stopping");
                s.watchdog_tripped = true;
                lock(&self.body).command(STOPPED);
                lock(&self.handle.shared.stats).watchdog_trips += 1;
            }
            if now >= next_sip {
                next_sip += self.opts.sip_period;
                if next_sip < now {
                    next_sip = now + self.opts.sip_period;
                }
                let sip = self.build_sip(&mut s);
                if s.open && !self.handle.is_cut() {
                    let sent = lock(&self.handle.shared.stats).sips_sent + 1;
                    let corrupt = self
                        .opts
                        .corrupt_every_nth_sip
                        .is_some_and(|n| n > 0 && sent % u64::from(n) == 0);
                    self.write_maybe_corrupt(&mut s, t, &sip.to_packet(), corrupt)?;
                    lock(&self.handle.shared.stats).sips_sent = sent;
                }
            }
        }
        Ok(())
    }

    fn write(&self, s: &mut Session, t: &mut dyn Transport, p: &Packet) -> io::Result<()> {
        self.write_maybe_corrupt(s, t, p, false)
    }

    fn write_maybe_corrupt(
        &self,
        s: &mut Session,
        t: &mut dyn Transport,
        p: &Packet,
        corrupt: bool,
    ) -> io::Result<()> {
        s.tx.clear();
        p.encode_into(&mut s.tx);
        if corrupt {
            if let Some(last) = s.tx.last_mut() {
                *last ^= 0x01;
            }
        }
        match t.write_all(&s.tx) {
            Ok(()) => Ok(()),
            // A full pty buffer (nobody reading the slave) is not fatal: the bytes are lost,
            // as they would be on a serial line with nobody listening.
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                ) =>
            {
                lock(&self.handle.shared.stats).write_errors += 1;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    fn apply_motion(&self, s: &mut Session, motion: BodyMotion) {
        s.motion = motion;
        if s.motors_enabled {
            lock(&self.body).command(motion);
        }
    }

    fn on_packet(&self, s: &mut Session, p: &Packet, t: &mut dyn Transport) {
        s.last_rx = Instant::now();
        if s.watchdog_tripped {
            // ARCOS resumes the last motion when it hears from the client again.
            s.watchdog_tripped = false;
            if s.open && s.motors_enabled {
                lock(&self.body).command(s.motion);
            }
        }
        let synced = s.open || s.sync_stage >= 3;
        let cmd = match Command::decode(p, synced) {
            Ok(c) => c,
            Err(e) => {
                tracing::debug!(error = %e, "emulator: undecodable command");
                lock(&self.handle.shared.stats).bad_commands += 1;
                return;
            }
        };
        {
            lock(&self.handle.shared.stats).commands += 1;
            let mut log = lock(&self.handle.shared.log);
            if log.len() < LOG_CAPACITY {
                log.push((s.last_rx, cmd.clone()));
            }
        }
        if let Err(e) = self.execute(s, cmd, t) {
            tracing::debug!(error = %e, "emulator: reply failed");
        }
    }

    fn execute(&self, s: &mut Session, cmd: Command, t: &mut dyn Transport) -> io::Result<()> {
        let (cur_v, cur_w) = match s.motion {
            BodyMotion::Twist { v_m_s, w_rad_s } => (v_m_s, w_rad_s),
            _ => (0.0, 0.0),
        };
        match cmd {
            Command::Sync0 => {
                s.sync_stage = 1;
                self.write(s, t, &Packet::empty(0))?;
            }
            Command::Sync1 if s.sync_stage >= 1 => {
                s.sync_stage = 2;
                self.write(s, t, &Packet::empty(1))?;
            }
            Command::Sync2 if s.sync_stage >= 2 => {
                s.sync_stage = 3;
                if let Ok(p) = self.opts.identity.to_packet() {
                    self.write(s, t, &p)?;
                }
            }
            Command::Sync1 | Command::Sync2 => {}
            Command::Open => {
                if !s.open {
                    s.open = true;
                    s.motors_enabled = false;
                    s.watchdog_tripped = false;
                    lock(&self.handle.shared.stats).opens += 1;
                }
            }
            Command::Close => {
                // Only a session that is open (or finished syncing) can be closed.
                if s.open {
                    lock(&self.handle.shared.stats).closes += 1;
                }
                s.open = false;
                s.sync_stage = 0;
                s.motors_enabled = false;
                lock(&self.body).command(STOPPED);
            }
            Command::Pulse | Command::Polling(_) | Command::BumpStall(_) | Command::HostBaud(_) => {
            }
            Command::Config => {
                if let Ok(p) = self.config_packet().to_packet() {
                    self.write(s, t, &p)?;
                }
            }
            Command::Enable(on) => {
                s.motors_enabled = on;
                if on {
                    s.e_stop = false;
                    lock(&self.body).command(s.motion);
                } else {
                    lock(&self.body).command(STOPPED);
                }
            }
            Command::Sonar(on) => s.sonar_on = on,
            Command::Vel(v_mm_s) => self.apply_motion(
                s,
                BodyMotion::Twist {
                    v_m_s: f64::from(v_mm_s) / 1000.0,
                    w_rad_s: cur_w,
                },
            ),
            Command::RVel(w_deg_s) => self.apply_motion(
                s,
                BodyMotion::Twist {
                    v_m_s: cur_v,
                    w_rad_s: f64::from(w_deg_s).to_radians(),
                },
            ),
            Command::Vel2 { left, right } => {
                let unit = crate::robot::params::VEL2_DIVISOR_MM_S / 1000.0;
                self.apply_motion(
                    s,
                    BodyMotion::Wheels {
                        left_m_s: f64::from(left) * unit,
                        right_m_s: f64::from(right) * unit,
                    },
                )
            }
            Command::Stop => {
                s.motion = STOPPED;
                lock(&self.body).command(STOPPED);
            }
            Command::EStop => {
                s.motion = STOPPED;
                s.e_stop = true;
                lock(&self.body).command(BodyMotion::EmergencyStop);
            }
            Command::SetO => s.origin = lock(&self.body).odometry(),
            Command::SetV(v) => {
                self.update_limits(|l| l.max_v_m_s = f64::from(v.unsigned_abs()) / 1000.0)
            }
            Command::SetRv(w) => {
                self.update_limits(|l| l.max_w_rad_s = f64::from(w.unsigned_abs()).to_radians())
            }
            Command::SetA(a) => {
                // ARCOS: positive sets the acceleration, negative the deceleration.
                let mag = f64::from(a.unsigned_abs()) / 1000.0;
                self.update_limits(|l| {
                    if a >= 0 {
                        l.accel_m_s2 = mag
                    } else {
                        l.decel_m_s2 = mag
                    }
                })
            }
            Command::SetRa(a) => {
                let mag = f64::from(a.unsigned_abs()).to_radians();
                self.update_limits(|l| {
                    if a >= 0 {
                        l.rot_accel_rad_s2 = mag
                    } else {
                        l.rot_decel_rad_s2 = mag
                    }
                })
            }
        }
        Ok(())
    }

    fn update_limits(&self, f: impl FnOnce(&mut BodyLimits)) {
        let mut body = lock(&self.body);
        let mut l = body.limits();
        f(&mut l);
        body.set_limits(l);
    }

    fn config_packet(&self) -> ConfigPacket {
        let l = lock(&self.body).limits();
        let mm = |m: f64| (m * 1000.0).round().clamp(0.0, 65535.0) as u16;
        let deg = |r: f64| r.to_degrees().round().clamp(0.0, 65535.0) as u16;
        ConfigPacket {
            robot_type: self.opts.identity.class.clone(),
            subtype: self.opts.identity.subclass.clone(),
            serial: self.opts.serial_number.clone(),
            rot_vel_top_deg_s: MAX_W_DEG_S as u16,
            trans_vel_top_mm_s: mm(MAX_V_M_S),
            rot_accel_top_deg_s2: deg(l.rot_accel_rad_s2.max(l.rot_decel_rad_s2)),
            trans_accel_top_mm_s2: mm(l.accel_m_s2.max(l.decel_m_s2)),
            name: self.opts.identity.name.clone(),
            sip_cycle_ms: self.opts.sip_period.as_millis().min(255) as u8,
            front_sonar: 1,
            rear_sonar: 1,
            watchdog_ms: self.opts.watchdog.as_millis().min(65535) as u16,
            rot_vel_max_deg_s: deg(l.max_w_rad_s),
            trans_vel_max_mm_s: mm(l.max_v_m_s),
            rot_accel_deg_s2: deg(l.rot_accel_rad_s2),
            rot_decel_deg_s2: deg(l.rot_decel_rad_s2),
            trans_accel_mm_s2: mm(l.accel_m_s2),
            trans_decel_mm_s2: mm(l.decel_m_s2),
            ..ConfigPacket::default()
        }
    }

    fn build_sip(&self, s: &mut Session) -> Sip {
        let mut body = lock(&self.body);
        s.echoes.clear();
        body.drain_sonar(&mut s.echoes);
        let rel = relative_pose(&s.origin, &body.odometry());
        let (left_m_s, right_m_s) = body.wheel_velocities_m_s();
        let (left_stall, right_stall) = body.stalled();
        let (front, rear) = body.bumpers();
        let battery_v = body.battery_v();
        drop(body);
        let (x_raw, y_raw, th_raw) = raw_pose(&rel);
        let mm_s = |v: f64| (v * 1000.0).round().clamp(-32768.0, 32767.0) as i16;
        let (l, r) = (mm_s(left_m_s), mm_s(right_m_s));
        let rot_ddeg_s = ((right_m_s - left_m_s) / WHEEL_BASE_M).to_degrees() * 10.0;
        let mut sip = Sip {
            moving: l != 0 || r != 0,
            x_raw,
            y_raw,
            th_raw,
            left_vel_mm_s: l,
            right_vel_mm_s: r,
            battery_dv: (battery_v * 10.0).round().clamp(0.0, 255.0) as u8,
            stall_bump: StallBump {
                left_stall,
                right_stall,
                rear_bumpers: rear & 0x7F,
                front_bumpers: front & 0x7F,
            },
            control_raw: th_raw,
            flags: SipFlags {
                motors_enabled: s.motors_enabled,
                sonar_arrays: if s.sonar_on { 0b11 } else { 0 },
                e_stop: s.e_stop,
                other_bits: 0,
            },
            compass_raw: 0,
            io: Some(SipIo::default()),
            battery_x10_dv: Some((battery_v * 10.0).round().clamp(0.0, 65535.0) as u16),
            charge_state: Some(0),
            rot_vel_ddeg_s: Some(rot_ddeg_s.round().clamp(-32768.0, 32767.0) as i16),
            ..Sip::default()
        };
        if s.sonar_on {
            for e in s
                .echoes
                .iter()
                .filter(|e| usize::from(e.index) < MAX_SONAR_READINGS)
            {
                let range_mm = (e.range_m * 1000.0).round().clamp(0.0, 65535.0) as u16;
                if !sip.sonar.push(SonarReading {
                    number: e.index,
                    range_mm,
                }) {
                    break;
                }
            }
        }
        sip
    }
}

/// `pose` expressed in the frame of `origin`.
fn relative_pose(origin: &Pose2, pose: &Pose2) -> Pose2 {
    let (dx, dy) = (pose.x_m - origin.x_m, pose.y_m - origin.y_m);
    let (s, c) = (-origin.heading_rad).sin_cos();
    Pose2::new(
        c * dx - s * dy,
        s * dx + c * dy,
        wrap_angle(pose.heading_rad - origin.heading_rad),
    )
}

/// The raw SIP counters for a pose: mm wrapped to 15 bits, heading in 4096ths of a turn.
pub fn raw_pose(p: &Pose2) -> (u16, u16, i16) {
    let wrap15 = |m: f64| {
        let mm = (m * 1000.0).round();
        if mm.is_finite() {
            (mm as i64).rem_euclid(0x8000) as u16
        } else {
            0
        }
    };
    let ticks = (p.heading_rad / ANGLE_CONV_FACTOR_RAD).round();
    let th = if ticks.is_finite() {
        (ticks as i64).rem_euclid(4096) as i16
    } else {
        0
    };
    (wrap15(p.x_m), wrap15(p.y_m), th)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::odometry::Odometry;

    #[test]
    fn raw_pose_inverts_through_odometry() {
        // The emulator's encoding and the client's odometry must agree to 1 mm / 1 tick,
        // also for negative coordinates that wrap below zero.
        let mut odo = Odometry::new();
        let (x, y, th) = raw_pose(&Pose2::new(0.0, 0.0, 0.0));
        odo.update_raw(x, y, th);
        for k in 1..200 {
            let p = Pose2::new(
                -0.05 * k as f64,
                0.03 * k as f64,
                wrap_angle(-0.1 * k as f64),
            );
            let (x, y, th) = raw_pose(&p);
            let q = odo.update_raw(x, y, th);
            assert!(
                (q.x_m - p.x_m).abs() <= 0.001 && (q.y_m - p.y_m).abs() <= 0.001,
                "{q:?} vs {p:?}"
            );
            assert!(wrap_angle(q.heading_rad - p.heading_rad).abs() <= ANGLE_CONV_FACTOR_RAD);
        }
    }

    #[test]
    fn relative_pose_of_origin_is_zero_and_rotates() {
        let o = Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let r = relative_pose(&o, &o);
        assert!(r.x_m.abs() < 1e-12 && r.y_m.abs() < 1e-12 && r.heading_rad.abs() < 1e-12);
        // One metre along world +y from the origin is one metre straight ahead of it.
        let r = relative_pose(&o, &Pose2::new(1.0, 3.0, std::f64::consts::FRAC_PI_2));
        assert!((r.x_m - 1.0).abs() < 1e-12 && r.y_m.abs() < 1e-12);
    }
}
