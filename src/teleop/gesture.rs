//! Gesture steering (thesis §4.2.3; `run --teleop gesture[:ADDR:PORT]`): the teacher walks
//! behind the robot and turns an imaginary steering wheel; any body tracker (a Kinect with
//! OpenNI, a depth camera with a pose estimator) sends the skeleton's joints as UDP JSON
//! datagrams, one per tracked frame:
//!
//! ```json
//! {"token": "SECRET", "tracked": true,
//!  "joints": {"head": [x, y, z], "neck": [x, y, z], "torso": [x, y, z],
//!             "left_hand": [x, y, z], "right_hand": [x, y, z]}}
//! ```
//!
//! in metres in the tracker's frame: x to the tracker's right, y up, z away from the
//! tracker (the teacher's distance); `left_hand` is the teacher's own left. A datagram
//! without the token ([`crate::secret`]) is counted and ignored; `"tracked": false` (or no
//! datagram) for more than [`TRACKING_LOSS_S`] stops the robot.
//!
//! [`GestureMapper`]: the **psi pose** (both hands above the head, ≥ 0.3 m apart) held for
//! [`PSI_FRAMES`] frames calibrates — the teacher's distance then (which must be within
//! 1.5–3.5 m, the tracker's reliable range) becomes the reference, and the steering angle
//! then the zero. The **steering angle** is the angle of the line from the left to the
//! right hand against the perpendicular of the body axis (torso → neck), positive when the
//! right hand is higher (a left turn as the teacher sees the wheel); below the 5° dead zone
//! nothing turns, at the upper bound (`full=`, 45°) the turn rate is `w=`, linear between;
//! the command is the running mean of the last 5. **v** is P-control on the distance:
//! v = clamp(kp·(d_ref − d), 0, v_max) — the teacher steps closer to push the robot on; a
//! teacher closer than 30 % of d_ref stops it.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::clock::Clock;
use crate::geom::wrap_angle;
use crate::motion::Command;
use crate::slot::SlotWriter;

/// No tracked frame for longer than this stops the robot (s).
pub const TRACKING_LOSS_S: f64 = 0.3;
/// Frames in a row the psi pose must be held to calibrate (≈ 0.33 s at 30 Hz).
pub const PSI_FRAMES: u32 = 10;
/// The tracker's reliable range: the reference distance must lie in it (m).
pub const DISTANCE_RANGE_M: (f64, f64) = (1.5, 3.5);
/// Below this share of the reference distance the robot stops.
pub const TOO_CLOSE_SHARE: f64 = 0.3;
/// Steering angles below this do not turn (°).
pub const DEAD_ZONE_DEG: f64 = 5.0;
/// Commands averaged.
pub const MEAN_OF: usize = 5;
/// Default address: loopback (the tracker usually runs on the robot PC).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8300";

/// `gesture[:ADDR:PORT][,token-file=PATH][,v=M_S][,w=DEG_S][,full=DEG][,kp=1_S]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GestureSpec {
    pub listen: SocketAddr,
    pub token_file: Option<std::path::PathBuf>,
    pub v_max_m_s: f64,
    pub w_max_rad_s: f64,
    /// The steering angle of the full turn rate (the upper bound), degrees.
    pub full_turn_deg: f64,
    /// The speed gain on the distance error (1/s).
    pub kp_per_s: f64,
}

impl Default for GestureSpec {
    fn default() -> Self {
        Self {
            listen: DEFAULT_ADDR.parse().expect("default address"),
            token_file: None,
            v_max_m_s: 0.3,
            w_max_rad_s: 30f64.to_radians(),
            full_turn_deg: 45.0,
            kp_per_s: 0.5,
        }
    }
}

impl GestureSpec {
    pub fn parse(text: &str) -> Result<Self, String> {
        let usage = "expected gesture[:ADDR:PORT][,token-file=PATH][,v=M_S][,w=DEG_S][,full=DEG]\
                     [,kp=1_S], e.g. gesture:127.0.0.1:8300";
        let rest = text
            .strip_prefix("gesture")
            .ok_or_else(|| format!("--teleop {text:?}: {usage}"))?;
        let mut parts = rest.split(',');
        let addr = parts.next().unwrap_or("");
        let mut spec = GestureSpec::default();
        if let Some(a) = addr.strip_prefix(':') {
            spec.listen = a
                .parse()
                .map_err(|_| format!("--teleop gesture:{a:?}: not ADDR:PORT ({usage})"))?;
        } else if !addr.is_empty() {
            return Err(format!("--teleop {text:?}: {usage}"));
        }
        for p in parts {
            let num = |v: &str, what: &str, lo: f64, hi: f64| -> Result<f64, String> {
                v.parse::<f64>()
                    .ok()
                    .filter(|x| (lo..=hi).contains(x))
                    .ok_or_else(|| {
                        format!("--teleop gesture {what}={v:?}: a number in {lo}..={hi}")
                    })
            };
            match p.split_once('=') {
                Some(("token-file", v)) if !v.is_empty() => spec.token_file = Some(v.into()),
                Some(("v", v)) => spec.v_max_m_s = num(v, "v", 0.0, 2.0)?,
                Some(("w", v)) => spec.w_max_rad_s = num(v, "w", 0.0, 180.0)?.to_radians(),
                Some(("full", v)) => spec.full_turn_deg = num(v, "full", 10.0, 90.0)?,
                Some(("kp", v)) => spec.kp_per_s = num(v, "kp", 0.0, 10.0)?,
                _ => {
                    return Err(format!(
                        "--teleop gesture: unknown option {p:?} (allowed: token-file=, v=, w=, \
                         full=, kp=)"
                    ))
                }
            }
        }
        if !spec.listen.ip().is_loopback() {
            tracing::warn!(addr = %spec.listen, "gesture stream listens beyond loopback");
        }
        Ok(spec)
    }
}

/// The joints the mapping reads (m, tracker frame).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct Joints {
    pub head: [f64; 3],
    pub neck: [f64; 3],
    pub torso: [f64; 3],
    pub left_hand: [f64; 3],
    pub right_hand: [f64; 3],
}

/// One datagram.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct GestureMessage {
    pub token: String,
    #[serde(default = "tracked_default")]
    pub tracked: bool,
    pub joints: Option<Joints>,
}

fn tracked_default() -> bool {
    true
}

/// The steering angle of a skeleton, uncalibrated (rad): the hand line (left → right hand)
/// against the perpendicular of the body axis (torso → neck), in the teacher's view (x
/// mirrored), positive when the right hand is higher.
pub fn steering_angle_rad(j: &Joints) -> f64 {
    // The teacher faces the tracker: the teacher's right is the tracker's −x.
    let hand = (
        -(j.right_hand[0] - j.left_hand[0]),
        j.right_hand[1] - j.left_hand[1],
    );
    let body = (-(j.neck[0] - j.torso[0]), j.neck[1] - j.torso[1]);
    let hand_rad = hand.1.atan2(hand.0);
    let body_rad = (-body.0).atan2(body.1);
    wrap_angle(hand_rad - body_rad)
}

/// Both hands above the head and at least 0.3 m apart: the psi pose.
pub fn is_psi_pose(j: &Joints) -> bool {
    j.left_hand[1] > j.head[1]
        && j.right_hand[1] > j.head[1]
        && (j.left_hand[0] - j.right_hand[0]).abs() >= 0.3
}

/// The calibration of the psi pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub distance_m: f64,
    pub zero_rad: f64,
}

/// What became of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mapped {
    /// Not calibrated yet (the psi pose held for this many frames so far).
    Uncalibrated(u32),
    /// Calibrated now.
    Calibrated(Calibration),
    /// A psi pose outside the reliable range: refused.
    OutOfRange(f64),
    /// The command.
    Command(Command),
}

/// Skeleton frames → commands (see the module docs).
#[derive(Debug, Clone)]
pub struct GestureMapper {
    spec: GestureSpec,
    psi_frames: u32,
    calibration: Option<Calibration>,
    recent_w: [f64; MEAN_OF],
    next: usize,
}

impl GestureMapper {
    pub fn new(spec: &GestureSpec) -> Self {
        Self {
            spec: spec.clone(),
            psi_frames: 0,
            calibration: None,
            recent_w: [0.0; MEAN_OF],
            next: 0,
        }
    }

    pub fn calibration(&self) -> Option<Calibration> {
        self.calibration
    }

    /// Tracking was lost: the running mean starts again from rest.
    pub fn lost(&mut self) {
        self.recent_w = [0.0; MEAN_OF];
        self.psi_frames = 0;
    }

    /// One tracked frame.
    pub fn frame(&mut self, j: &Joints) -> Mapped {
        if is_psi_pose(j) {
            self.psi_frames += 1;
            if self.psi_frames >= PSI_FRAMES {
                let d = j.torso[2];
                if !(DISTANCE_RANGE_M.0..=DISTANCE_RANGE_M.1).contains(&d) {
                    self.psi_frames = 0;
                    return Mapped::OutOfRange(d);
                }
                let c = Calibration {
                    distance_m: d,
                    zero_rad: steering_angle_rad(j),
                };
                self.calibration = Some(c);
                self.psi_frames = 0;
                self.recent_w = [0.0; MEAN_OF];
                return Mapped::Calibrated(c);
            }
            if self.calibration.is_none() {
                return Mapped::Uncalibrated(self.psi_frames);
            }
            // Arms up is no steering: hold still while the pose is held.
            return Mapped::Command(Command::STOP);
        }
        self.psi_frames = 0;
        let Some(c) = self.calibration else {
            return Mapped::Uncalibrated(0);
        };
        let d = j.torso[2];
        let angle_deg = wrap_angle(steering_angle_rad(j) - c.zero_rad).to_degrees();
        let turn = ((angle_deg.abs() - DEAD_ZONE_DEG) / (self.spec.full_turn_deg - DEAD_ZONE_DEG))
            .clamp(0.0, 1.0);
        self.recent_w[self.next] = angle_deg.signum() * turn * self.spec.w_max_rad_s;
        self.next = (self.next + 1) % MEAN_OF;
        let w_rad_s = self.recent_w.iter().sum::<f64>() / MEAN_OF as f64;
        if !(d >= TOO_CLOSE_SHARE * c.distance_m) {
            return Mapped::Command(Command::STOP);
        }
        let v_m_s = (self.spec.kp_per_s * (c.distance_m - d)).clamp(0.0, self.spec.v_max_m_s);
        Mapped::Command(Command { v_m_s, w_rad_s })
    }
}

/// What the gesture input counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GestureStats {
    pub datagrams: u64,
    /// Datagrams that were not JSON of the message, or lacked the token.
    pub malformed: u64,
    pub wrong_token: u64,
    pub calibrations: u64,
    pub out_of_range: u64,
    /// Times tracking was lost for more than 300 ms (each published a stop).
    pub tracking_losses: u64,
    pub commands: u64,
}

/// Reads the stream on `socket` until `stop`, publishing the mapped commands and a stop
/// at start, on tracking loss and at the end.
pub fn serve(
    socket: UdpSocket,
    spec: &GestureSpec,
    token: &str,
    clock: &dyn Clock,
    commands: &mut SlotWriter<Command>,
    stop: &AtomicBool,
) -> GestureStats {
    let mut stats = GestureStats::default();
    commands.publish(Command::STOP, clock.now_s());
    if socket
        .set_read_timeout(Some(Duration::from_millis(20)))
        .is_err()
    {
        return stats;
    }
    let mut mapper = GestureMapper::new(spec);
    let mut last_tracked_s = f64::NEG_INFINITY;
    let mut live = false;
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        if let Ok(n) = socket.recv(&mut buf) {
            stats.datagrams += 1;
            let now_s = clock.now_s();
            match serde_json::from_slice::<GestureMessage>(&buf[..n]) {
                Err(_) => stats.malformed += 1,
                Ok(m) if !crate::secret::same_secret(&m.token, token) => stats.wrong_token += 1,
                Ok(GestureMessage {
                    tracked: true,
                    joints: Some(j),
                    ..
                }) => {
                    last_tracked_s = now_s;
                    match mapper.frame(&j) {
                        Mapped::Command(c) => {
                            stats.commands += 1;
                            commands.publish(c, now_s);
                            live = true;
                        }
                        Mapped::Calibrated(c) => {
                            stats.calibrations += 1;
                            tracing::info!(?c, "gesture: calibrated on the psi pose");
                        }
                        Mapped::OutOfRange(d) => {
                            stats.out_of_range += 1;
                            tracing::warn!(
                                "gesture: psi pose at {d:.2} m, outside 1.5–3.5 m; not calibrated"
                            );
                        }
                        Mapped::Uncalibrated(_) => {}
                    }
                }
                Ok(_) => {}
            }
        }
        let now_s = clock.now_s();
        if live && now_s - last_tracked_s > TRACKING_LOSS_S {
            stats.tracking_losses += 1;
            commands.publish(Command::STOP, now_s);
            mapper.lost();
            live = false;
        }
    }
    commands.publish(Command::STOP, clock.now_s());
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slot::latest_slot;

    /// An upright teacher at `d` m with the hands at shoulder height, 0.6 m apart, the right
    /// hand `rise` m higher than the left.
    fn skeleton(d: f64, rise: f64) -> Joints {
        Joints {
            head: [0.0, 1.7, d],
            neck: [0.0, 1.5, d],
            torso: [0.0, 1.1, d],
            // The teacher's left hand is on the tracker's right (+x).
            left_hand: [0.3, 1.3 - rise / 2.0, d],
            right_hand: [-0.3, 1.3 + rise / 2.0, d],
        }
    }

    fn psi(d: f64) -> Joints {
        Joints {
            left_hand: [0.4, 1.9, d],
            right_hand: [-0.4, 1.9, d],
            ..skeleton(d, 0.0)
        }
    }

    fn calibrated(d: f64) -> GestureMapper {
        let mut m = GestureMapper::new(&GestureSpec::default());
        for k in 1..PSI_FRAMES {
            assert_eq!(m.frame(&psi(d)), Mapped::Uncalibrated(k));
        }
        assert!(matches!(m.frame(&psi(d)), Mapped::Calibrated(_)));
        m
    }

    fn command(m: &mut GestureMapper, j: &Joints) -> Command {
        match m.frame(j) {
            Mapped::Command(c) => c,
            other => panic!("{other:?}"),
        }
    }

    /// Hand-computed angles: level hands 0; the right hand 0.2 m higher over 0.6 m is
    /// atan(1/3) = 18.435° to the left; a body leaning 11.31° (0.08 m over 0.4 m) with the
    /// hands square to it is 0; the left hand higher is a right turn.
    #[test]
    fn steering_angles_match_hand_computed_ones() {
        let tol = 1e-9;
        assert!(steering_angle_rad(&skeleton(2.5, 0.0)).abs() < tol);
        let a = steering_angle_rad(&skeleton(2.5, 0.2)).to_degrees();
        assert!((a - (1.0f64 / 3.0).atan().to_degrees()).abs() < 1e-9, "{a}");
        assert!((a - 18.434_948_822_922).abs() < 1e-9);
        assert!((steering_angle_rad(&skeleton(2.5, -0.2)).to_degrees() + a).abs() < tol);
        // Leaning to the teacher's left (the tracker's +x): neck at +0.08 over 0.4 m; hands
        // square to the body: the right hand higher by 0.6·tan(11.31°) = 0.12 m.
        let lean = Joints {
            neck: [0.08, 1.5, 2.5],
            ..skeleton(2.5, 0.12)
        };
        assert!(
            steering_angle_rad(&lean).abs() < tol,
            "{}",
            steering_angle_rad(&lean).to_degrees()
        );
    }

    /// After the psi pose at 2.5 m: 18.435° to the left gives ω = (18.435 − 5)/(45 − 5) ·
    /// 30 °/s = 10.076 °/s, reached through the running mean of 5 (1/5, 2/5, … of it); 3°
    /// is in the dead zone; 60° is beyond the bound: 30 °/s. The distances: 2.0 m is
    /// 0.5 m closer than the reference, v = 0.5/s · 0.5 m = 0.25 m/s; 1.0 m would be 0.75 m/s,
    /// capped at 0.3; 2.7 m (farther) 0; 0.7 m (< 30 % of 2.5 m = 0.75 m) stops.
    #[test]
    fn commands_follow_the_angle_the_bound_the_mean_and_the_distance() {
        let mut m = calibrated(2.5);
        let c = m.calibration().unwrap();
        assert_eq!(c.distance_m, 2.5);
        let w_full = 30f64.to_radians();
        let want = (18.434_948_822_922 - 5.0) / 40.0 * w_full;
        for k in 1..=7 {
            let cmd = command(&mut m, &skeleton(2.0, 0.2));
            let share = (k.min(5) as f64) / 5.0;
            assert!((cmd.w_rad_s - share * want).abs() < 1e-9, "{k}: {cmd:?}");
            assert!((cmd.v_m_s - 0.25).abs() < 1e-12);
        }
        let mut m = calibrated(2.5);
        let dead = 0.6 * 3f64.to_radians().tan();
        for _ in 0..5 {
            assert_eq!(command(&mut m, &skeleton(2.7, dead)).w_rad_s, 0.0);
        }
        assert_eq!(command(&mut m, &skeleton(2.7, dead)).v_m_s, 0.0);
        let beyond = 0.6 * 60f64.to_radians().tan();
        for _ in 0..5 {
            command(&mut m, &skeleton(1.0, -beyond));
        }
        let c = command(&mut m, &skeleton(1.0, -beyond));
        assert!((c.w_rad_s + w_full).abs() < 1e-9, "{c:?}");
        assert_eq!(c.v_m_s, 0.3);
        assert_eq!(command(&mut m, &skeleton(0.7, 0.0)), Command::STOP);
        assert_eq!(command(&mut m, &skeleton(0.76, 0.0)).v_m_s, 0.3);
        // A psi pose at 4 m is refused; the calibration stands.
        for _ in 1..PSI_FRAMES {
            m.frame(&psi(4.0));
        }
        assert_eq!(m.frame(&psi(4.0)), Mapped::OutOfRange(4.0));
        assert_eq!(m.calibration().unwrap().distance_m, 2.5);
    }

    #[test]
    fn gesture_spec_parses_and_names_bad_options() {
        let s = GestureSpec::parse("gesture").unwrap();
        assert_eq!(s, GestureSpec::default());
        let s = GestureSpec::parse("gesture:127.0.0.1:9000,full=60,kp=1,v=0.2").unwrap();
        assert_eq!(s.listen, "127.0.0.1:9000".parse().unwrap());
        assert_eq!((s.full_turn_deg, s.kp_per_s, s.v_max_m_s), (60.0, 1.0, 0.2));
        for (bad, says) in [
            ("gestures", "expected gesture"),
            ("gesture:nowhere", "not ADDR:PORT"),
            ("gesture,full=5", "10..=90"),
            ("gesture,fast", "unknown option"),
        ] {
            let e = GestureSpec::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    /// Over loopback UDP: datagrams with a wrong token do nothing; the psi pose calibrates;
    /// stepping closer drives; when the datagrams stop, the published command is a stop
    /// within 300 ms (+ the 20 ms poll and 80 ms of slack), and `"tracked": false`
    /// counts as no datagram.
    #[test]
    fn the_stream_drives_and_tracking_loss_stops_within_300_ms() {
        use std::time::Instant;
        let token = "0123456789abcdef0123";
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = socket.local_addr().unwrap();
        let (mut w, mut r) = latest_slot(Command::STOP);
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let server = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let clock = crate::clock::MonotonicClock::new();
                serve(
                    socket,
                    &GestureSpec::default(),
                    token,
                    &clock,
                    &mut w,
                    &stop,
                )
            })
        };
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let send = |tok: &str, tracked: bool, j: &Joints| {
            let m = serde_json::json!({"token": tok, "tracked": tracked, "joints": {
                "head": j.head, "neck": j.neck, "torso": j.torso,
                "left_hand": j.left_hand, "right_hand": j.right_hand}});
            tx.send_to(m.to_string().as_bytes(), addr).unwrap();
            std::thread::sleep(Duration::from_millis(33));
        };
        for _ in 0..PSI_FRAMES {
            send("wrong-token-0123456789", true, &psi(2.5));
        }
        for _ in 0..10 {
            send("wrong-token-0123456789", true, &skeleton(2.0, 0.0));
        }
        assert_eq!(r.latest().value, Command::STOP);
        for _ in 0..PSI_FRAMES {
            send(token, true, &psi(2.5));
        }
        for _ in 0..10 {
            send(token, true, &skeleton(2.0, 0.0));
        }
        assert!((r.latest().value.v_m_s - 0.25).abs() < 1e-12);
        // Tracking lost: the tracker says so, then nothing comes.
        send(token, false, &skeleton(2.0, 0.0));
        let t0 = Instant::now();
        while r.latest().value != Command::STOP && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(5));
        }
        // The last tracked frame was two 33 ms sends before t0.
        let took = t0.elapsed() + Duration::from_millis(66);
        assert_eq!(r.latest().value, Command::STOP);
        assert!(took <= Duration::from_millis(400), "{took:?}");
        assert!(took >= Duration::from_millis(250), "{took:?}");
        stop.store(true, Ordering::Relaxed);
        let stats = server.join().unwrap();
        assert_eq!(stats.wrong_token, (PSI_FRAMES + 10) as u64);
        assert_eq!((stats.calibrations, stats.commands), (1, 10));
        assert_eq!(stats.tracking_losses, 1);
    }
}
