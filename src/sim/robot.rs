//! `SimRobot`: a simulated Pioneer 3-DX body in a `World` — drive, sonar ring, collisions,
//! odometry and battery — behind the `RobotBody` trait the ARCOS emulator drives.
//!
//! `advance(dt_s)` splits time into sub-steps of at most 10 ms, cut exactly at the 40 ms
//! sonar firings so every echo is measured from the pose at its firing time. A sub-step
//! whose motion would make the footprint intersect an obstacle is cut back (by bisection)
//! to the last free pose along it; the body then stops, its measured velocity is 0 and the
//! stall flags of the pushing wheels are set, as a real P3-DX stalls against a wall. The
//! truth (`pose`, `clearance_m`, `collisions`, `contact_time_s`) is exposed for evaluation;
//! odometry is the truth relative to the start pose, optionally with encoder noise.

use std::collections::VecDeque;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::geom::Pose2;
use crate::robot::params::SONAR_COUNT;
use crate::sim::body::{BodyLimits, BodyMotion, RobotBody, SonarEcho};
use crate::sim::kinematics::{integrate_twist, DiffDrive};
use crate::sim::sonar::{SonarParams, SonarRing};
use crate::sim::world::World;

/// Longest kinematic sub-step: at the 1.5 m/s default maximum a 10 ms step moves 15 mm,
/// well under the 0.3 m clearances the worlds keep.
pub const MAX_SUBSTEP_S: f64 = 0.010;
/// A contact ends only once the clearance exceeds 10 mm, so a body creeping along a wall
/// after a stall does not count a new collision per sub-step.
pub const CONTACT_RELEASE_M: f64 = 0.010;
/// Bisection steps that place a blocked body at its last free pose: 16 halvings leave at
/// most 15 mm / 65536 ≈ 0.23 µm to the obstacle, less than the 15 µm the slowest default ramp
/// (0.3 m/s² from rest over 10 ms) moves, so a pushing body stays blocked every sub-step.
const CONTACT_BISECTIONS: usize = 16;
/// Sonar echoes kept for `drain_sonar`: 64 are 1.28 s of firings (two per 40 ms); a client
/// that drains less often loses the oldest, counted in `sonar_dropped`.
pub const SONAR_QUEUE_CAPACITY: usize = 64;

/// Everything configurable about the simulated body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimParams {
    pub limits: BodyLimits,
    pub sonar: SonarParams,
    /// Relative σ of the encoder increments (translation and rotation); 0 = perfect odometry.
    pub encoder_noise_frac: f64,
    pub battery_start_v: f64,
    pub battery_drain_v_per_h: f64,
    pub battery_min_v: f64,
}

impl Default for SimParams {
    /// A charged 12 V lead-acid pack (12.5 V) losing 0.5 V per hour of simulated time,
    /// never below 11.0 V.
    fn default() -> Self {
        Self {
            limits: BodyLimits::default(),
            sonar: SonarParams::default(),
            encoder_noise_frac: 0.0,
            battery_start_v: 12.5,
            battery_drain_v_per_h: 0.5,
            battery_min_v: 11.0,
        }
    }
}

/// The freshest reading of one transducer and when it was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarReading {
    pub range_m: f64,
    pub time_s: f64,
}

/// A simulated P3-DX.
#[derive(Debug)]
pub struct SimRobot {
    world: Arc<World>,
    params: SimParams,
    drive: DiffDrive,
    sonar: SonarRing,
    encoder_rng: ChaCha8Rng,
    start: Pose2,
    pose: Pose2,
    odometry: Pose2,
    time_s: f64,
    blocked: bool,
    in_contact: bool,
    collisions: u32,
    contact_time_s: f64,
    stalled: (bool, bool),
    queue: VecDeque<SonarEcho>,
    sonar_dropped: u64,
    latest: [Option<SonarReading>; SONAR_COUNT],
}

impl SimRobot {
    /// A robot at rest at `start` (world frame); the seed drives the sonar and encoder noise.
    pub fn new(world: Arc<World>, start: Pose2, params: SimParams, seed: u64) -> Self {
        let mut drive = DiffDrive::new(params.limits);
        drive.set_limits(params.limits);
        // Two independent streams from one seed: the sonar's and the encoders'.
        let sonar = SonarRing::new(params.sonar, seed);
        let encoder_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15);
        Self {
            world,
            params,
            drive,
            sonar,
            encoder_rng,
            start,
            pose: start,
            odometry: Pose2::default(),
            time_s: 0.0,
            blocked: false,
            in_contact: false,
            collisions: 0,
            contact_time_s: 0.0,
            stalled: (false, false),
            queue: VecDeque::with_capacity(SONAR_QUEUE_CAPACITY),
            sonar_dropped: 0,
            latest: [None; SONAR_COUNT],
        }
    }

    pub fn world(&self) -> &Arc<World> {
        &self.world
    }

    /// True pose in the world frame.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// The pose the robot was created at.
    pub fn start_pose(&self) -> Pose2 {
        self.start
    }

    /// True clearance of the footprint to the nearest obstacle (0 in contact).
    pub fn clearance_m(&self) -> f64 {
        self.world.footprint_clearance_m(&self.pose)
    }

    /// Number of contacts begun.
    pub fn collisions(&self) -> u32 {
        self.collisions
    }

    /// Total simulated time spent in contact.
    pub fn contact_time_s(&self) -> f64 {
        self.contact_time_s
    }

    /// Whether the body is in contact with an obstacle now.
    pub fn in_contact(&self) -> bool {
        self.in_contact
    }

    /// Simulated time since creation.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The freshest echo of each transducer (`None` until it first fired), for a lockstep
    /// harness that bypasses the protocol.
    pub fn sonar_latest(&self) -> &[Option<SonarReading>; SONAR_COUNT] {
        &self.latest
    }

    /// Echoes lost because the queue was full when nobody drained it.
    pub fn sonar_dropped(&self) -> u64 {
        self.sonar_dropped
    }

    /// Moves the body to `pose` (world frame) at rest, as MobileSim's SIM_SET_POSE does;
    /// odometry is not touched.
    pub fn teleport(&mut self, pose: Pose2) {
        self.pose = pose;
        self.drive.halt();
        self.blocked = false;
        self.in_contact = self.world.footprint_intersects(&pose);
    }

    fn substep(&mut self, h_s: f64) {
        let (v, w) = self.drive.step(h_s);
        let before = self.pose;
        let cand = integrate_twist(&before, v, w, h_s);
        if !self.world.footprint_intersects(&cand) {
            self.pose = cand;
            self.blocked = false;
        } else {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..CONTACT_BISECTIONS {
                let mid = 0.5 * (lo + hi);
                if self
                    .world
                    .footprint_intersects(&integrate_twist(&before, v, w, h_s * mid))
                {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            if lo > 0.0 {
                self.pose = integrate_twist(&before, v, w, h_s * lo);
            }
            self.drive.halt();
            self.blocked = true;
        }

        if self.blocked {
            if !self.in_contact {
                self.in_contact = true;
                self.collisions += 1;
            }
        } else if self.in_contact
            && self.world.footprint_clearance_m(&self.pose) > CONTACT_RELEASE_M
        {
            self.in_contact = false;
        }
        if self.in_contact {
            self.contact_time_s += h_s;
        }
        let (tl, tr) = self.drive.target_wheels();
        self.stalled = (self.blocked && tl != 0.0, self.blocked && tr != 0.0);
        self.update_odometry(&before);
    }

    fn update_odometry(&mut self, before: &Pose2) {
        let k = self.params.encoder_noise_frac;
        if k == 0.0 {
            // Exact: the truth relative to the start pose.
            let p = self.start.inverse_transform_point(self.pose.position());
            self.odometry = Pose2::new(p.x, p.y, self.pose.heading_rad - self.start.heading_rad);
            return;
        }
        let d = before.inverse_transform_point(self.pose.position());
        let dth = crate::geom::wrap_angle(self.pose.heading_rad - before.heading_rad);
        let (zt, zr): (f64, f64) = (
            self.encoder_rng.sample(StandardNormal),
            self.encoder_rng.sample(StandardNormal),
        );
        let delta = Pose2::new(
            d.x * (1.0 + k * zt),
            d.y * (1.0 + k * zt),
            dth * (1.0 + k * zr),
        );
        self.odometry = self.odometry.compose(&delta);
    }

    fn fire_sonar(&mut self) {
        let t = self.sonar.next_fire_time_s();
        for e in self.sonar.fire(&self.world, &self.pose) {
            self.latest[e.index as usize] = Some(SonarReading {
                range_m: e.range_m,
                time_s: t,
            });
            if self.queue.len() == SONAR_QUEUE_CAPACITY {
                self.queue.pop_front();
                self.sonar_dropped += 1;
            }
            self.queue.push_back(e);
        }
    }
}

impl RobotBody for SimRobot {
    fn command(&mut self, motion: BodyMotion) {
        self.drive.command(motion);
    }

    fn set_limits(&mut self, limits: BodyLimits) {
        self.drive.set_limits(limits);
    }

    fn limits(&self) -> BodyLimits {
        self.drive.limits()
    }

    fn advance(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let t_end = self.time_s + dt_s;
        // Firing times are k·40 ms computed from k, so they never drift; 1 ns absorbs the
        // round-off of the accumulated `time_s`.
        const EPS_S: f64 = 1e-9;
        while self.time_s < t_end - EPS_S {
            let t_next = (self.time_s + MAX_SUBSTEP_S)
                .min(t_end)
                .min(self.sonar.next_fire_time_s());
            let h = t_next - self.time_s;
            if h > 0.0 {
                self.substep(h);
                self.time_s = t_next;
            }
            while self.sonar.next_fire_time_s() <= self.time_s + EPS_S {
                self.fire_sonar();
            }
        }
        // Absorb the sub-nanosecond remainder so the clock never drifts over many calls.
        self.time_s = self.time_s.max(t_end);
    }

    fn odometry(&self) -> Pose2 {
        self.odometry
    }

    fn wheel_velocities_m_s(&self) -> (f64, f64) {
        if self.blocked {
            (0.0, 0.0)
        } else {
            self.drive.wheels()
        }
    }

    fn stalled(&self) -> (bool, bool) {
        self.stalled
    }

    /// The simulated P3-DX has no bumper ring.
    fn bumpers(&self) -> (u8, u8) {
        (0, 0)
    }

    fn drain_sonar(&mut self, out: &mut Vec<SonarEcho>) {
        out.extend(self.queue.drain(..));
    }

    fn battery_v(&self) -> f64 {
        let v =
            self.params.battery_start_v - self.params.battery_drain_v_per_h * self.time_s / 3600.0;
        v.max(self.params.battery_min_v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Vec2;
    use crate::robot::params::FRONT_FROM_AXLE_M;
    use crate::sim::world::{Floor, Wall};

    fn box_room() -> Arc<World> {
        let c = [
            Vec2::new(-5.0, -5.0),
            Vec2::new(5.0, -5.0),
            Vec2::new(5.0, 5.0),
            Vec2::new(-5.0, 5.0),
        ];
        let walls = (0..4)
            .map(|i| Wall {
                a: c[i],
                b: c[(i + 1) % 4],
                height_m: 1.0,
                colour: [0; 3],
            })
            .collect();
        Arc::new(World::new(
            "room".into(),
            walls,
            vec![],
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        ))
    }

    #[test]
    fn advance_fires_25_per_ring_per_second_in_any_slicing() {
        for dt in [0.1f64, 0.033, 0.25, 1.0] {
            let mut r = SimRobot::new(box_room(), Pose2::default(), SimParams::default(), 1);
            let mut out = Vec::new();
            let mut t = 0.0;
            while t < 1.0 - 1e-9 {
                let h = dt.min(1.0 - t);
                r.advance(h);
                r.drain_sonar(&mut out);
                t += h;
            }
            let front = out.iter().filter(|e| e.index < 8).count();
            let rear = out.iter().filter(|e| e.index >= 8).count();
            assert_eq!((front, rear), (25, 25), "dt {dt}");
            assert!((r.time_s() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_100_ms_interval_holds_two_or_three_readings_per_ring() {
        let mut r = SimRobot::new(box_room(), Pose2::default(), SimParams::default(), 1);
        let mut out = Vec::new();
        // 40 ms firings in 100 ms windows: 2, 3, 2, 3, 2 … (5 firings per 200 ms).
        let mut counts = Vec::new();
        for _ in 0..10 {
            out.clear();
            r.advance(0.1);
            r.drain_sonar(&mut out);
            counts.push(out.iter().filter(|e| e.index < 8).count());
        }
        assert_eq!(counts, vec![2, 3, 2, 3, 2, 3, 2, 3, 2, 3]);
    }

    #[test]
    fn straight_drive_odometry_and_truth_agree_with_the_ramp() {
        let start = Pose2::new(-2.0, 1.0, 0.5);
        let mut r = SimRobot::new(box_room(), start, SimParams::default(), 1);
        r.command(BodyMotion::Twist {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        });
        r.advance(3.0);
        // 1 s ramp to 0.3 m/s covers 0.15 m, then 2 s at 0.3 m/s: 0.75 m.
        let odo = r.odometry();
        assert!(
            (odo.x_m - 0.75).abs() < 1e-9 && odo.y_m.abs() < 1e-9,
            "{odo:?}"
        );
        let p = r.pose();
        assert!((p.x_m - (-2.0 + 0.75 * 0.5f64.cos())).abs() < 1e-9);
        assert!((p.y_m - (1.0 + 0.75 * 0.5f64.sin())).abs() < 1e-9);
        assert_eq!(r.collisions(), 0);
        assert!((r.battery_v() - (12.5 - 0.5 * 3.0 / 3600.0)).abs() < 1e-12);
    }

    #[test]
    fn encoder_noise_perturbs_odometry_by_about_its_fraction() {
        let params = SimParams {
            encoder_noise_frac: 0.01,
            ..Default::default()
        };
        let mut r = SimRobot::new(box_room(), Pose2::default(), params, 9);
        r.command(BodyMotion::Twist {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        });
        r.advance(3.0);
        // Independent 1 % errors on 300 sub-steps of up to 3 mm: σ = 1 % · √(Σ dᵢ²)
        // ≈ 1 % · 3 mm · √200 ≈ 0.4 mm, so 5 mm is a bound of more than 10σ.
        let (odo, truth) = (r.odometry(), r.pose());
        assert!((odo.x_m - truth.x_m).abs() < 5e-3, "{odo:?} vs {truth:?}");
        assert!(odo.x_m != truth.x_m, "noise must change the reading");
        assert!(
            odo.heading_rad.abs() < 1e-12,
            "no rotation, so no rotation error"
        );
    }

    #[test]
    fn pushing_a_wall_stalls_and_counts_one_collision() {
        let mut r = SimRobot::new(
            box_room(),
            Pose2::new(4.0, 0.0, 0.0),
            SimParams::default(),
            1,
        );
        r.command(BodyMotion::Twist {
            v_m_s: 0.5,
            w_rad_s: 0.0,
        });
        r.advance(5.0);
        // Front at the wall x = 5 within the bisection tolerance (well under 1 µm).
        assert!(
            (r.pose().x_m + FRONT_FROM_AXLE_M - 5.0).abs() < 1e-6,
            "{:?}",
            r.pose()
        );
        assert_eq!(r.stalled(), (true, true));
        assert_eq!(r.wheel_velocities_m_s(), (0.0, 0.0));
        assert_eq!(r.collisions(), 1);
        // Reached the wall after 0.79 m: 1.667 s ramp covers 0.417 m, then 0.745 s at 0.5.
        let t_contact = 0.5 / 0.3 + (0.79 - 0.5 * 0.5 / 0.3 / 2.0) / 0.5;
        assert!(
            (r.contact_time_s() - (5.0 - t_contact)).abs() < 0.02,
            "{}",
            r.contact_time_s()
        );
        r.command(BodyMotion::Twist {
            v_m_s: -0.3,
            w_rad_s: 0.0,
        });
        r.advance(2.0);
        assert_eq!(r.stalled(), (false, false));
        assert!(r.clearance_m() > 0.2, "{}", r.clearance_m());
        assert_eq!(r.collisions(), 1);
    }
}
