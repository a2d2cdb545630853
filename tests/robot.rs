//! End-to-end tests of the ARCOS stack: `RobotDriver` against the `sim::emulator` over a pty
//! pair and over TCP, with a deterministic fake body (ideal unicycle, fixed sonar echoes).

use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use omnipilot::geom::Pose2;
use omnipilot::robot::command::Command;
use omnipilot::robot::driver::{DriverEvent, DriverOptions, RobotDriver};
use omnipilot::robot::odometry::Odometry;
use omnipilot::robot::params::{ANGLE_CONV_FACTOR_RAD, WHEEL_BASE_M};
use omnipilot::robot::sip::Sip;
use omnipilot::robot::transport::RobotEndpoint;
use omnipilot::sim::body::{BodyLimits, BodyMotion, RobotBody, SonarEcho};
use omnipilot::sim::emulator::{Emulator, EmulatorOptions, PtyEmulator};

/// Range the fake body reports for transducer `i`: 0.5 m + 0.25 m·i.
fn fake_range_m(i: u8) -> f64 {
    0.5 + 0.25 * f64::from(i)
}

/// Ideal unicycle: velocities change instantly; one transducer fires every 40 ms, 0..15 in turn.
struct FakeBody {
    pose: Pose2,
    v_m_s: f64,
    w_rad_s: f64,
    limits: BodyLimits,
    since_fire_s: f64,
    next_index: u8,
    pending: Vec<SonarEcho>,
}

impl FakeBody {
    fn new() -> Self {
        Self {
            pose: Pose2::new(0.0, 0.0, 0.0),
            v_m_s: 0.0,
            w_rad_s: 0.0,
            limits: BodyLimits::default(),
            since_fire_s: 0.0,
            next_index: 0,
            pending: Vec::new(),
        }
    }
}

impl RobotBody for FakeBody {
    fn command(&mut self, motion: BodyMotion) {
        (self.v_m_s, self.w_rad_s) = match motion {
            BodyMotion::Twist { v_m_s, w_rad_s } => (v_m_s, w_rad_s),
            BodyMotion::Wheels {
                left_m_s,
                right_m_s,
            } => (
                (left_m_s + right_m_s) / 2.0,
                (right_m_s - left_m_s) / WHEEL_BASE_M,
            ),
            BodyMotion::EmergencyStop => (0.0, 0.0),
        };
    }
    fn set_limits(&mut self, limits: BodyLimits) {
        self.limits = limits;
    }
    fn limits(&self) -> BodyLimits {
        self.limits
    }
    fn advance(&mut self, dt_s: f64) {
        // Exact arc integration so the odometry check below compares with a closed form.
        let th = self.pose.heading_rad;
        let dth = self.w_rad_s * dt_s;
        let (dx, dy) = if dth.abs() < 1e-12 {
            (self.v_m_s * dt_s * th.cos(), self.v_m_s * dt_s * th.sin())
        } else {
            let r = self.v_m_s / self.w_rad_s;
            (
                r * ((th + dth).sin() - th.sin()),
                -r * ((th + dth).cos() - th.cos()),
            )
        };
        self.pose = Pose2::new(self.pose.x_m + dx, self.pose.y_m + dy, th + dth);
        self.since_fire_s += dt_s;
        while self.since_fire_s >= 0.040 {
            self.since_fire_s -= 0.040;
            self.pending.push(SonarEcho {
                index: self.next_index,
                range_m: fake_range_m(self.next_index),
            });
            self.next_index = (self.next_index + 1) % 16;
        }
    }
    fn odometry(&self) -> Pose2 {
        self.pose
    }
    fn wheel_velocities_m_s(&self) -> (f64, f64) {
        let half = self.w_rad_s * WHEEL_BASE_M / 2.0;
        (self.v_m_s - half, self.v_m_s + half)
    }
    fn stalled(&self) -> (bool, bool) {
        (false, false)
    }
    fn bumpers(&self) -> (u8, u8) {
        (0, 0)
    }
    fn drain_sonar(&mut self, out: &mut Vec<SonarEcho>) {
        out.append(&mut self.pending);
    }
    fn battery_v(&self) -> f64 {
        12.6
    }
}

fn spawn_pty(body: &Arc<Mutex<FakeBody>>) -> PtyEmulator {
    Emulator::new(body.clone(), EmulatorOptions::default())
        .spawn_pty()
        .expect("pty emulator")
}

fn velocities(body: &Arc<Mutex<FakeBody>>) -> (f64, f64) {
    let b = body.lock().unwrap();
    (b.v_m_s, b.w_rad_s)
}

/// Polls the driver for `dur`, returning the SIPs seen.
fn collect_sips(driver: &mut RobotDriver, dur: Duration) -> Vec<Sip> {
    let end = Instant::now() + dur;
    let mut sips = Vec::new();
    while Instant::now() < end {
        if let DriverEvent::Sip(s) = driver.poll(Duration::from_millis(50)) {
            sips.push(s);
        }
    }
    sips
}

#[test]
fn pty_sync_drive_sonar_and_sip_rate() {
    let body = Arc::new(Mutex::new(FakeBody::new()));
    let emu = spawn_pty(&body);
    let endpoint = RobotEndpoint::parse(&format!("serial:{}", emu.slave_path)).unwrap();
    let mut driver = RobotDriver::connect(endpoint, DriverOptions::default()).expect("connect");
    let id = driver.identity().clone();
    assert_eq!(
        (id.name.as_str(), id.class.as_str(), id.subclass.as_str()),
        ("omnipilot-sim", "Pioneer", "p3dx-sh")
    );
    let config = driver.config().expect("CONFIG reply").clone();
    // BodyLimits::default(): 1500 mm/s, 300 deg/s, 300 mm/s².
    assert_eq!(
        (
            config.trans_vel_max_mm_s,
            config.rot_vel_max_deg_s,
            config.trans_accel_mm_s2
        ),
        (1500, 300, 300)
    );

    driver.send_motion(300, 20).unwrap();
    // Let the command land, then measure for 2 s.
    let _ = collect_sips(&mut driver, Duration::from_millis(300));
    let (v, w) = velocities(&body);
    assert!(
        (v - 0.3).abs() < 1e-12 && (w - 20f64.to_radians()).abs() < 1e-12,
        "body v={v} w={w}"
    );

    let t0 = Instant::now();
    let sips = collect_sips(&mut driver, Duration::from_secs(2));
    let secs = t0.elapsed().as_secs_f64();
    // 10 Hz: allow ±25% for a loaded 2-core machine.
    let rate_hz = sips.len() as f64 / secs;
    assert!((7.5..=12.5).contains(&rate_hz), "SIP rate {rate_hz} Hz");

    // Wheel speeds of the unicycle, to the mm/s the wire carries.
    let half_mm_s = 20f64.to_radians() * WHEEL_BASE_M / 2.0 * 1000.0;
    let last = sips.last().unwrap();
    assert!(last.moving && last.flags.motors_enabled);
    assert!((f64::from(last.left_vel_mm_s) - (300.0 - half_mm_s)).abs() <= 0.5 + 1e-9);
    assert!((f64::from(last.right_vel_mm_s) - (300.0 + half_mm_s)).abs() <= 0.5 + 1e-9);
    assert_eq!(last.rot_vel_ddeg_s, Some(200));

    // Sonar: every reading is the fake body's fixed range; 2.5 firings per 100 ms SIP.
    let mut seen = [false; 16];
    let mut readings = 0usize;
    for s in &sips {
        for r in s.sonar.as_slice() {
            assert!(r.number < 16);
            assert_eq!(
                f64::from(r.range_mm),
                (fake_range_m(r.number) * 1000.0).round(),
                "sonar {}",
                r.number
            );
            seen[usize::from(r.number)] = true;
            readings += 1;
        }
    }
    let per_sip = readings as f64 / sips.len() as f64;
    assert!((2.0..=3.0).contains(&per_sip), "{per_sip} readings per SIP");
    assert!(
        seen.iter().all(|&s| s),
        "not every transducer reported: {seen:?}"
    );

    // Odometry from the SIPs against the closed form of the arc: chord = 2R·sin(Δθ/2), R = v/ω.
    let mut odo = Odometry::new();
    let first = odo.update(&sips[0]);
    let mut dth_ticks = 0i64;
    let mut prev = sips[0].th_raw;
    let mut end = first;
    for s in &sips[1..] {
        end = odo.update(s);
        dth_ticks += (i64::from(s.th_raw) - i64::from(prev) + 2048).rem_euclid(4096) - 2048;
        prev = s.th_raw;
    }
    let dth = dth_ticks as f64 * ANGLE_CONV_FACTOR_RAD;
    let r_m = 0.3 / 20f64.to_radians();
    let chord_expected = 2.0 * r_m * (dth / 2.0).sin();
    let chord = ((end.x_m - first.x_m).powi(2) + (end.y_m - first.y_m).powi(2)).sqrt();
    // Each SIP pose is rounded to 1 mm and 1/4096 turn: a few mm of slack.
    assert!(
        (chord - chord_expected).abs() < 0.005,
        "chord {chord} vs {chord_expected}"
    );
    assert!(dth > 0.5, "robot should have turned ~0.7 rad, turned {dth}");

    // Keep-alive: after the handshake the client never stayed silent for more than 500 ms
    // (PULSE after 400 ms idle), although the test sent nothing for over 2 s.
    let timed = emu.handle.command_log_timed();
    let open_at = timed.iter().position(|(_, c)| *c == Command::Open).unwrap();
    let gaps: Vec<Duration> = timed[open_at..]
        .windows(2)
        .map(|w| w[1].0.duration_since(w[0].0))
        .collect();
    let max_gap = gaps.iter().max().copied().unwrap_or_default();
    assert!(
        max_gap <= Duration::from_millis(500),
        "client silent for {max_gap:?}"
    );
    let pulses = timed.iter().filter(|(_, c)| *c == Command::Pulse).count();
    assert!(pulses >= 4, "{pulses} keep-alive PULSEs in ~2.3 s of idle");

    driver.close().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        velocities(&body),
        (0.0, 0.0),
        "ENABLE 0 / CLOSE stop the body"
    );
    let log = emu.handle.command_log();
    assert_eq!(log.last(), Some(&Command::Close));
    emu.handle.stop();
    emu.join.join().unwrap();
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Seen {
    Sip,
    LinkLost,
    Reconnected,
}

#[test]
fn pty_cut_link_watchdog_and_reconnect() {
    let body = Arc::new(Mutex::new(FakeBody::new()));
    let emu = spawn_pty(&body);
    let endpoint = RobotEndpoint::parse(&format!("serial:{}", emu.slave_path)).unwrap();
    let mut driver = RobotDriver::connect(endpoint, DriverOptions::default()).expect("connect");
    driver.send_motion(200, 0).unwrap();

    // The driver runs on its own thread, as the robot thread does, recording what it sees.
    let events: Arc<Mutex<Vec<(Instant, Seen)>>> = Arc::new(Mutex::new(Vec::new()));
    let done = Arc::new(AtomicBool::new(false));
    let driver_thread = {
        let (events, done) = (events.clone(), done.clone());
        std::thread::spawn(move || {
            while !done.load(Ordering::SeqCst) {
                let seen = match driver.poll(Duration::from_millis(50)) {
                    DriverEvent::Sip(_) => Seen::Sip,
                    DriverEvent::LinkLost => Seen::LinkLost,
                    DriverEvent::Reconnected => Seen::Reconnected,
                    DriverEvent::Idle => continue,
                };
                events.lock().unwrap().push((Instant::now(), seen));
            }
            driver
        })
    };
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(velocities(&body).0, 0.2, "body follows VEL 200");

    let t_cut = Instant::now();
    emu.handle.cut_link();
    // Sample the body: it must keep moving until the watchdog fires ~2 s after the last packet
    // the emulator heard (a keep-alive at most 400 ms before the cut).
    let mut stopped_at = None;
    while t_cut.elapsed() < Duration::from_millis(2800) {
        if stopped_at.is_none() && velocities(&body).0 == 0.0 {
            stopped_at = Some(t_cut.elapsed());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let stopped_at = stopped_at.expect("watchdog never stopped the body");
    assert!(
        stopped_at >= Duration::from_millis(1500) && stopped_at <= Duration::from_millis(2300),
        "watchdog stopped the body {stopped_at:?} after the cut"
    );
    assert_eq!(emu.handle.stats().watchdog_trips, 1);
    let lost_at = events
        .lock()
        .unwrap()
        .iter()
        .find(|(t, e)| *e == Seen::LinkLost && *t > t_cut)
        .map(|(t, _)| t.duration_since(t_cut))
        .expect("driver reported LinkLost");
    // link_timeout 1 s after the last SIP (≤ 100 ms before the cut) plus polling slack.
    assert!(
        lost_at <= Duration::from_millis(1300),
        "LinkLost after {lost_at:?}"
    );

    let log_len_at_restore = emu.handle.command_log().len();
    let closes_before = emu.handle.stats().closes;
    emu.handle.restore_link();
    let t_restore = Instant::now();
    let reconnected = loop {
        let found = events
            .lock()
            .unwrap()
            .iter()
            .any(|(t, e)| *e == Seen::Reconnected && *t > t_restore);
        if found {
            break true;
        }
        if t_restore.elapsed() > Duration::from_secs(8) {
            break false;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        reconnected,
        "driver did not reconnect within 8 s of the restore"
    );
    std::thread::sleep(Duration::from_millis(300));
    done.store(true, Ordering::SeqCst);
    let driver = driver_thread.join().unwrap();

    // The emulator was still open: the driver saw SIPs during sync and sent CLOSE.
    assert!(
        emu.handle.stats().closes > closes_before,
        "no CLOSE on the still-open path"
    );
    let log = emu.handle.command_log();
    let after: Vec<&Command> = log[log_len_at_restore..].iter().collect();
    let open_at = after
        .iter()
        .rposition(|c| **c == Command::Open)
        .expect("OPEN after restore");
    let close_at = after
        .iter()
        .position(|c| **c == Command::Close)
        .expect("CLOSE after restore");
    assert!(close_at < open_at);
    let tail = &after[open_at..];
    let motions: Vec<&&Command> = tail.iter().filter(|c| c.is_motion()).take(2).collect();
    assert_eq!(motions, vec![&&Command::Vel(0), &&Command::RVel(0)]);
    let first_motion = tail.iter().position(|c| c.is_motion()).unwrap();
    let enable = tail
        .iter()
        .position(|c| **c == Command::Enable(true))
        .expect("ENABLE 1");
    assert!(first_motion < enable, "VEL 0 must precede ENABLE: {tail:?}");
    assert_eq!(
        velocities(&body),
        (0.0, 0.0),
        "old motion must not resume after reconnect"
    );

    let stats = driver.stats();
    assert_eq!(stats.reconnects, 1);
    assert!(stats.sips >= 5 && stats.packets_ok >= stats.sips);
    let sips_after = events
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, e)| *e == Seen::Sip && *t > t_restore)
        .count();
    assert!(
        sips_after >= 2,
        "SIPs flow again after reconnect ({sips_after})"
    );
    driver.close().unwrap();
    emu.handle.stop();
    emu.join.join().unwrap();
}

#[test]
fn tcp_clients_one_after_another() {
    let body = Arc::new(Mutex::new(FakeBody::new()));
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let emulator = Emulator::new(body.clone(), EmulatorOptions::default());
    let handle = emulator.handle();
    let server = std::thread::spawn(move || emulator.serve_tcp(listener));
    let endpoint = RobotEndpoint::parse(&format!("tcp:127.0.0.1:{port}")).unwrap();

    for round in 0..2 {
        let mut driver =
            RobotDriver::connect(endpoint.clone(), DriverOptions::default()).expect("tcp connect");
        assert_eq!(driver.identity().subclass, "p3dx-sh");
        driver.send(&Command::vel2_mm_s(-200.0, 200.0)).unwrap();
        let sips = collect_sips(&mut driver, Duration::from_millis(1000));
        assert!(sips.len() >= 7, "round {round}: {} SIPs in 1 s", sips.len());
        let (v, w) = velocities(&body);
        // VEL2 ±200 mm/s: spin in place at 0.4 m/s / wheel base.
        assert!(
            v.abs() < 1e-12 && (w - 0.4 / WHEEL_BASE_M).abs() < 1e-9,
            "v={v} w={w}"
        );
        let last = sips.last().unwrap();
        assert_eq!((last.left_vel_mm_s, last.right_vel_mm_s), (-200, 200));
        driver.close().unwrap();
        // Wait until the emulator has seen the client go.
        let t = Instant::now();
        while handle.stats().sessions < round + 1 && t.elapsed() < Duration::from_secs(3) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert_eq!(handle.stats().sessions, round + 1);
        assert_eq!(velocities(&body), (0.0, 0.0));
    }
    assert_eq!(handle.stats().opens, 2);
    handle.stop();
    server.join().unwrap().unwrap();
}

#[test]
fn connect_fails_cleanly_without_robot() {
    // Nothing listens on this port once the listener is dropped.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = RobotEndpoint::parse(&format!("tcp:127.0.0.1:{port}")).unwrap();
    assert!(RobotDriver::connect(endpoint, DriverOptions::default()).is_err());
}

/// Polls until a SIP satisfying `pred` arrives (or 2 s pass).
fn wait_sip(driver: &mut RobotDriver, pred: impl Fn(&Sip) -> bool) -> Option<Sip> {
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        if let DriverEvent::Sip(s) = driver.poll(Duration::from_millis(50)) {
            if pred(&s) {
                return Some(s);
            }
        }
    }
    None
}

#[test]
fn tcp_limits_seto_estop_and_disabled_motors() {
    let body = Arc::new(Mutex::new(FakeBody::new()));
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let emulator = Emulator::new(body.clone(), EmulatorOptions::default());
    let handle = emulator.handle();
    let server = std::thread::spawn(move || emulator.serve_tcp(listener));
    let endpoint = RobotEndpoint::parse(&format!("tcp:127.0.0.1:{port}")).unwrap();
    let mut opts = DriverOptions::default();
    // HOSTBAUD is a no-op on TCP but must still be sent and leave the link working.
    opts.link.host_baud = Some(38400);
    let mut driver = RobotDriver::connect(endpoint, opts).expect("tcp connect");
    assert!(handle.command_log().contains(&Command::HostBaud(2)));

    // Limit setters: SETA/SETRA positive = acceleration, negative = deceleration.
    for c in [
        Command::SetV(800),
        Command::SetRv(120),
        Command::SetA(400),
        Command::SetA(-250),
        Command::SetRa(90),
        Command::SetRa(-45),
    ] {
        driver.send(&c).unwrap();
    }
    wait_sip(&mut driver, |_| true).expect("SIP");
    let l = body.lock().unwrap().limits;
    let want = [
        0.8,
        120f64.to_radians(),
        0.4,
        0.25,
        90f64.to_radians(),
        45f64.to_radians(),
    ];
    let got = [
        l.max_v_m_s,
        l.max_w_rad_s,
        l.accel_m_s2,
        l.decel_m_s2,
        l.rot_accel_rad_s2,
        l.rot_decel_rad_s2,
    ];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "limits {l:?}");
    }

    // Drive 0.5 m/s for a while, then SETO: the next SIPs report positions near the origin.
    driver.send_motion(500, 0).unwrap();
    let far = wait_sip(&mut driver, |s| s.x_raw > 200).expect("robot moved");
    assert!(far.moving);
    driver.send(&Command::SetO).unwrap();
    // After SETO x restarts near 0 (at most about one SIP period of travel, 50 mm).
    let reset = wait_sip(&mut driver, |s| s.x_raw < 100).expect("SETO reset the odometry");
    assert!(reset.y_raw < 5 || reset.y_raw > 0x7FFB, "y {}", reset.y_raw);

    // E_STOP stops at once and raises the e-stop flag.
    driver.send(&Command::EStop).unwrap();
    let stopped = wait_sip(&mut driver, |s| s.flags.e_stop).expect("e-stop flag");
    assert_eq!((stopped.left_vel_mm_s, stopped.right_vel_mm_s), (0, 0));
    assert_eq!(velocities(&body), (0.0, 0.0));

    // Motors disabled: motion commands only set the remembered setpoint; ENABLE applies it.
    driver.send(&Command::Enable(false)).unwrap();
    driver.send_twist(0.1, 10f64.to_radians()).unwrap();
    let off = wait_sip(&mut driver, |s| !s.flags.motors_enabled).expect("motors off");
    assert_eq!((off.left_vel_mm_s, off.right_vel_mm_s), (0, 0));
    assert_eq!(velocities(&body), (0.0, 0.0));
    driver.send(&Command::Enable(true)).unwrap();
    wait_sip(&mut driver, |s| s.flags.motors_enabled && !s.flags.e_stop).expect("motors on");
    let (v, w) = velocities(&body);
    assert!(
        (v - 0.1).abs() < 1e-12 && (w - 10f64.to_radians()).abs() < 1e-12,
        "v={v} w={w}"
    );

    // STOP zeroes the motion.
    driver.send(&Command::Stop).unwrap();
    wait_sip(&mut driver, |s| !s.moving).expect("stopped");
    assert_eq!(velocities(&body), (0.0, 0.0));

    driver.close().unwrap();
    handle.stop();
    server.join().unwrap().unwrap();
}

#[test]
fn tcp_noisy_line_drops_and_counts_bad_sips() {
    let body = Arc::new(Mutex::new(FakeBody::new()));
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let opts = EmulatorOptions {
        corrupt_every_nth_sip: Some(3),
        ..EmulatorOptions::default()
    };
    let emulator = Emulator::new(body.clone(), opts);
    let handle = emulator.handle();
    let server = std::thread::spawn(move || emulator.serve_tcp(listener));
    let endpoint = RobotEndpoint::parse(&format!("tcp:127.0.0.1:{port}")).unwrap();
    let mut driver = RobotDriver::connect(endpoint, DriverOptions::default()).expect("connect");
    let before = driver.stats();
    let sips = collect_sips(&mut driver, Duration::from_millis(1500));
    let after = driver.stats();
    let sent = handle.stats().sips_sent;
    // Every third SIP has a bad checksum: it is dropped and counted, the rest get through
    // (±1 for SIPs in flight at the window edges), and the link is never declared lost.
    let dropped = after.packets_dropped - before.packets_dropped;
    assert!(dropped >= 3, "dropped {dropped}");
    assert!(
        (sent / 3).abs_diff(after.packets_dropped) <= 1,
        "sent {sent}, dropped {}",
        after.packets_dropped
    );
    assert!(sips.len() >= 8, "{} SIPs got through", sips.len());
    assert!(after.bytes_discarded > before.bytes_discarded);
    assert_eq!(after.link_losses, 0);
    driver.close().unwrap();
    handle.stop();
    server.join().unwrap().unwrap();
}
