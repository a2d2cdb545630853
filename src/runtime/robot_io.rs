//! The robot I/O thread: it owns the ARCOS link, folds every SIP into the `RobotState`,
//! and passes each new command through the safety layer and sends it the moment it arrives
//! (the link is polled in [`COMMAND_POLL`] slices), and again at SIP rate with the freshest
//! sonar. Because safety runs here and not in the control thread, a stalled camera or a
//! slow stage never disables it: a command that stops arriving goes stale and the robot
//! stops.
//!
//! The thread enables the motors when it starts, after everything else of the run was
//! built. On every exit path (the stop flag, an error, a panic unwinding) the `MotorGuard`
//! stops the robot and disables the motors (VEL 0, RVEL 0, ENABLE 0, CLOSE); the
//! [`RobotThread`] handle raises the stop flag and joins the thread when it is dropped, so
//! a caller that returns early cannot leave the motors enabled.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::act::{SafeCommand, SafetyLayer, SafetyParams, Verdict};
use crate::clock::Clock;
use crate::motion::Command;
use crate::robot::command::twist_to_wire;
use crate::robot::driver::{DriverEvent, RobotDriver};
use crate::robot::limits::Limits;
use crate::robot::odometry::Odometry;
use crate::robot::sip::Sip;
use crate::robot::state::RobotState;
use crate::slot::{SlotReader, SlotWriter, Stamped};

use super::latency::{LatencyHistogram, LatencySummary};

/// How long the thread waits on the link before it looks for a new command: the most a
/// new command waits before it is filtered and written.
pub const COMMAND_POLL: Duration = Duration::from_millis(1);

/// At a SIP the filtered command is sent again unless the same one went out this recently
/// (s): the repetition at SIP rate covers a command packet the link dropped, without
/// doubling the traffic when commands arrive at the control rate.
const RESEND_AFTER_S: f64 = 0.05;

/// What the control thread hands the robot thread: the command and, when it was computed
/// from a camera frame, when that frame was grabbed (for the frame-to-wire latency).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlCommand {
    pub command: Command,
    pub frame_grabbed_s: Option<f64>,
}

impl ControlCommand {
    pub const STOP: Self = Self {
        command: Command::STOP,
        frame_grabbed_s: None,
    };
}

/// What the robot thread measured, for the run report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RobotIoStats {
    pub sips: u64,
    pub motion_commands: u64,
    /// Longest time between two motion commands sent to the robot (ms).
    pub max_command_gap_ms: f64,
    pub packets_ok: u64,
    pub packets_dropped: u64,
    pub bytes_discarded: u64,
    pub reconnects: u64,
    pub link_losses: u64,
    /// Smallest fresh sonar range seen (m): the clearance estimate without ground truth.
    pub min_sonar_range_m: f64,
    /// Rising edges of the stall flags.
    pub stall_events: u64,
    pub last_verdict: Option<Verdict>,
    /// Time from a frame's grab to the command computed from it written to the link (ms):
    /// the latency from the camera to the wheels' orders, short of the link's transfer.
    pub frame_to_written_ms: Option<LatencySummary>,
    /// VEL 0 / RVEL 0, ENABLE 0 and CLOSE reached the robot when the thread ended.
    pub motors_disabled_on_exit: bool,
    /// How many commands ended with each safety verdict (reported at the top of the summary).
    #[serde(skip)]
    pub safety: std::collections::BTreeMap<&'static str, u64>,
}

/// Stops the robot and disables its motors (VEL 0, RVEL 0, ENABLE 0, CLOSE) on `shutdown`,
/// or when dropped on any other path — an error return or a panic unwinding the thread.
pub struct MotorGuard {
    driver: Option<RobotDriver>,
}

impl MotorGuard {
    pub fn new(driver: RobotDriver) -> Self {
        Self {
            driver: Some(driver),
        }
    }
    /// The identity from the robot's SYNC2 echo.
    pub fn identity(&self) -> &crate::robot::sync::RobotIdentity {
        self.driver
            .as_ref()
            .expect("driver present until shutdown")
            .identity()
    }
    /// The robot's CONFIG reply (its own limits), if it sent one.
    pub fn config_packet(&self) -> Option<&crate::robot::config_packet::ConfigPacket> {
        self.driver.as_ref().and_then(|d| d.config())
    }
    pub fn driver(&mut self) -> &mut RobotDriver {
        self.driver.as_mut().expect("driver present until shutdown")
    }
    /// Stops and disables the motors and closes the link; true if every packet went out.
    pub fn shutdown(&mut self) -> bool {
        let Some(mut d) = self.driver.take() else {
            return false;
        };
        // If the link is down the robot's own watchdog stops it within 2 s.
        let stopped = d.send_motion(0, 0).is_ok();
        match d.close() {
            Ok(()) => stopped,
            Err(e) => {
                tracing::warn!("closing the robot link: {e}");
                false
            }
        }
    }
}

impl Drop for MotorGuard {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Folds one SIP into the state at time `now_s`.
pub fn apply_sip(state: &mut RobotState, odometry: &mut Odometry, sip: &Sip, now_s: f64) {
    state.stamp_s = now_s;
    state.odom_from_robot = odometry.update(sip);
    let l = sip.left_vel_mm_s as f64 / 1000.0;
    let r = sip.right_vel_mm_s as f64 / 1000.0;
    state.v_m_s = 0.5 * (l + r);
    state.w_rad_s = match sip.rot_vel_ddeg_s {
        Some(w) => (w as f64 / 10.0).to_radians(),
        None => (r - l) / crate::robot::params::WHEEL_BASE_M,
    };
    state.stall_left = sip.stall_bump.left_stall;
    state.stall_right = sip.stall_bump.right_stall;
    state.bumpers_front = sip.stall_bump.front_bumpers;
    state.bumpers_rear = sip.stall_bump.rear_bumpers;
    state.motors_enabled = sip.flags.motors_enabled;
    state.battery_v = sip.battery_v();
    for r in sip.sonar.as_slice() {
        state.record_sonar(r.number as usize, r.range_mm as f64 / 1000.0, now_s);
    }
}

/// The robot thread's inputs and outputs.
pub struct RobotIo {
    /// The command to send (from the control thread).
    pub commands: SlotReader<ControlCommand>,
    /// Every SIP updates each of these slots (one per reader).
    pub states: Vec<SlotWriter<RobotState>>,
    /// What was sent, with the safety verdict.
    pub verdicts: SlotWriter<(Command, Verdict)>,
}

/// The running robot thread. Dropping it raises the stop flag and waits for the thread,
/// whose guard has then stopped the robot and disabled the motors.
pub struct RobotThread {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<RobotIoStats>>,
}

impl RobotThread {
    /// Starts the thread: it enables the motors, sends the limits, and runs [`robot_loop`]
    /// until `stop`. If the thread cannot start, the guard (dropped with the closure)
    /// disables the motors.
    pub fn spawn(
        guard: MotorGuard,
        clock: Arc<dyn Clock>,
        limits: Limits,
        safety: SafetyParams,
        io: RobotIo,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let stop_t = stop.clone();
        let handle = crate::threads::spawn_named("robot-io", move || {
            robot_loop(guard, clock, limits, safety, io, stop_t)
        })?;
        Ok(Self {
            stop,
            handle: Some(handle),
        })
    }

    /// True when the thread ended (on its own only after a panic).
    pub fn is_finished(&self) -> bool {
        self.handle.as_ref().is_none_or(|h| h.is_finished())
    }

    /// Raises the stop flag and waits; `Err` holds the panic message.
    pub fn join(mut self) -> Result<RobotIoStats, String> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take() {
            Some(h) => h.join().map_err(|p| crate::threads::panic_message(&*p)),
            None => Err("the robot thread was already joined".into()),
        }
    }
}

impl Drop for RobotThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The last motion command the thread wrote, and the frame-to-wire latencies.
#[derive(Default)]
struct Outbox {
    /// Sequence number of the control command it came from (0 = none yet).
    seq: u64,
    /// What went out after the safety layer.
    wire: Option<Command>,
    at_s: f64,
    latency: LatencyHistogram,
}

impl Outbox {
    /// Writes the filtered `out` of `cmd` and accounts for it: the command gap, the verdict
    /// and, the first time a command computed from a frame goes out, its frame-to-wire
    /// latency (to the clock after the write).
    fn send(
        &mut self,
        guard: &mut MotorGuard,
        stats: &mut RobotIoStats,
        cmd: &Stamped<ControlCommand>,
        out: &SafeCommand,
        clock: &dyn Clock,
        now_s: f64,
    ) {
        let (v_mm_s, w_deg_s) = twist_to_wire(out.command.v_m_s, out.command.w_rad_s);
        // A failed send is a link problem the driver reports as LinkLost.
        let _ = guard.driver().send_motion(v_mm_s, w_deg_s);
        stats.motion_commands += 1;
        if self.wire.is_some() {
            stats.max_command_gap_ms = stats.max_command_gap_ms.max((now_s - self.at_s) * 1e3);
        }
        if let (true, Some(grabbed_s)) = (cmd.seq != self.seq, cmd.value.frame_grabbed_s) {
            self.latency.record((clock.now_s() - grabbed_s) * 1e3);
        }
        stats.last_verdict = Some(out.verdict);
        self.seq = cmd.seq;
        self.wire = Some(out.command);
        self.at_s = now_s;
    }
}

/// Runs the robot thread until `stop` is set: enables the motors, sends the limits, then
/// sends each new command at once and the newest one again per SIP, filtered by the safety
/// layer with the state as it is. Returns its statistics.
pub fn robot_loop(
    mut guard: MotorGuard,
    clock: Arc<dyn Clock>,
    limits: Limits,
    safety: SafetyParams,
    io: RobotIo,
    stop: Arc<AtomicBool>,
) -> RobotIoStats {
    let RobotIo {
        mut commands,
        mut states,
        mut verdicts,
    } = io;
    let mut layer = SafetyLayer::new(safety);
    let mut odometry = Odometry::new();
    let mut state = RobotState::default();
    let mut stats = RobotIoStats {
        min_sonar_range_m: f64::INFINITY,
        ..Default::default()
    };
    let mut sent = Outbox::default();
    let mut was_stalled = false;
    let mut stopped_for_staleness = false;
    // A failure here is a link problem: the driver reports it as LinkLost and re-enables
    // the motors when it reconnects.
    if let Err(e) = guard.driver().enable_motors() {
        tracing::warn!("enabling the motors: {e}");
    }
    for c in limits.commands() {
        let _ = guard.driver().send(&c);
    }
    while !stop.load(Ordering::Relaxed) {
        let event = guard.driver().poll(COMMAND_POLL);
        let now_s = clock.now_s();
        match event {
            DriverEvent::Sip(sip) => {
                stats.sips += 1;
                apply_sip(&mut state, &mut odometry, &sip, now_s);
                for r in sip.sonar.as_slice() {
                    let range_m = r.range_mm as f64 / 1000.0;
                    if range_m < crate::robot::params::SONAR_MAX_RANGE_M {
                        stats.min_sonar_range_m = stats.min_sonar_range_m.min(range_m);
                    }
                }
                if state.stalled() && !was_stalled {
                    stats.stall_events += 1;
                }
                was_stalled = state.stalled();
                for w in states.iter_mut() {
                    w.publish(state, now_s);
                }
                let cmd = commands.latest();
                let out = layer.filter(cmd.value.command, cmd.stamp_s, &state, now_s);
                let repeat = sent.wire == Some(out.command) && now_s - sent.at_s < RESEND_AFTER_S;
                if !repeat || cmd.seq != sent.seq {
                    sent.send(&mut guard, &mut stats, &cmd, &out, &*clock, now_s);
                    verdicts.publish((out.command, out.verdict), now_s);
                }
                stopped_for_staleness = false;
            }
            DriverEvent::Idle => {
                // No SIP: our own staleness stop, in case the link still carries commands.
                if !stopped_for_staleness && now_s - state.stamp_s > safety.max_state_age_s {
                    let _ = guard.driver().send_motion(0, 0);
                    stopped_for_staleness = true;
                    verdicts.publish((Command::STOP, Verdict::StaleState), now_s);
                }
            }
            DriverEvent::LinkLost => {
                stats.link_losses += 1;
                tracing::warn!("robot link lost; reconnecting");
                verdicts.publish((Command::STOP, Verdict::StaleState), now_s);
            }
            DriverEvent::Reconnected => {
                stats.reconnects += 1;
                tracing::info!("robot link re-established");
                // The robot kept counting while we were away; start unwrapping afresh.
                odometry.reset();
                for c in limits.commands() {
                    let _ = guard.driver().send(&c);
                }
            }
        }
        // A command the control thread published since the last send goes out now, filtered
        // with the state as it is; before the first SIP the state is stale and it is a stop.
        let cmd = commands.latest();
        if cmd.seq != sent.seq && !stopped_for_staleness {
            let now_s = clock.now_s();
            let out = layer.filter(cmd.value.command, cmd.stamp_s, &state, now_s);
            sent.send(&mut guard, &mut stats, &cmd, &out, &*clock, now_s);
            verdicts.publish((out.command, out.verdict), now_s);
        }
    }
    stats.frame_to_written_ms = sent.latency.summary();
    let ls = guard.driver().stats();
    stats.packets_ok = ls.packets_ok;
    stats.packets_dropped = ls.packets_dropped;
    stats.bytes_discarded = ls.bytes_discarded;
    stats.safety = layer.stats().counts;
    stats.motors_disabled_on_exit = guard.shutdown();
    stats
}
