//! The simulated 16-sonar ring of the P3-DX: beam cones, range noise and firing schedule.
//!
//! Each transducer sits at its `SONAR_MOUNTS` pose. A beam is a cone (30° total by default,
//! the half-power width of the Polaroid 6500 transducers); the echo is the distance to the
//! nearest wall or box edge anywhere inside the cone, computed exactly
//! ([`World::cone_range_m`]), with Gaussian range noise σ = base + fraction·range from a
//! seeded RNG. (The cone was once sampled by five rays 7.5° apart; a partition end between
//! two rays went unseen while the rays read the wall behind it, and the safety layer,
//! trusting that reading, erased the end from its memory: a real transducer hears the
//! nearest reflector in its cone.) No hit within 5 m reports exactly `SONAR_MAX_RANGE_M` (no echo). As on the
//! real robot each ring (0–7 front, 8–15 rear) fires one transducer every 40 ms in sequence,
//! both rings at once: firing k (k = 1, 2, …) happens at k·40 ms and fires transducers
//! (k−1) mod 8 and 8 + (k−1) mod 8.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::geom::Pose2;
use crate::robot::params::{SONAR_FIRING_PERIOD_S, SONAR_MAX_RANGE_M, SONAR_MOUNTS};
use crate::sim::body::SonarEcho;
use crate::sim::world::World;

/// Sonar model parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarParams {
    /// Total cone width (below 180°); 0 is an ideal single-ray beam.
    pub cone_total_rad: f64,
    /// Range noise σ = `noise_base_m` + `noise_frac` · range.
    pub noise_base_m: f64,
    pub noise_frac: f64,
    pub max_range_m: f64,
}

impl Default for SonarParams {
    /// 30° cone, σ = 1 cm + 1 % of range.
    fn default() -> Self {
        Self {
            cone_total_rad: 30f64.to_radians(),
            noise_base_m: 0.01,
            noise_frac: 0.01,
            max_range_m: SONAR_MAX_RANGE_M,
        }
    }
}

/// The ring: model, RNG and firing schedule.
#[derive(Debug, Clone)]
pub struct SonarRing {
    params: SonarParams,
    rng: ChaCha8Rng,
    /// Number of the next firing (1-based); it happens at `next_firing · 40 ms`.
    next_firing: u64,
}

impl SonarRing {
    /// A ring whose first firing is at 40 ms.
    pub fn new(params: SonarParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_firing: 1,
        }
    }

    pub fn params(&self) -> &SonarParams {
        &self.params
    }

    /// Simulated time of the next firing.
    pub fn next_fire_time_s(&self) -> f64 {
        self.next_firing as f64 * SONAR_FIRING_PERIOD_S
    }

    /// Transducers fired by firing number `k` (1-based): (front, rear).
    pub fn firing_pair(k: u64) -> (u8, u8) {
        let slot = ((k - 1) % 8) as u8;
        (slot, 8 + slot)
    }

    /// Range noise σ at `range_m`.
    pub fn sigma_m(&self, range_m: f64) -> f64 {
        self.params.noise_base_m + self.params.noise_frac * range_m
    }

    /// Noise-free echo of transducer `index` from the robot at `pose`: the nearest obstacle
    /// inside the cone (along the axis for a zero cone), or `None` when nothing lies within
    /// the maximum range.
    pub fn beam_range_m(&self, world: &World, pose: &Pose2, index: usize) -> Option<f64> {
        let m = SONAR_MOUNTS[index];
        let origin = pose.transform_point(m.position());
        let axis = pose.heading_rad + m.heading_rad();
        let half = 0.5 * self.params.cone_total_rad;
        if half > 0.0 {
            world.cone_range_m(origin, axis, half, self.params.max_range_m)
        } else {
            world.raycast(origin, axis, self.params.max_range_m)
        }
    }

    /// Fires the next pair of transducers from `pose` and advances the schedule.
    pub fn fire(&mut self, world: &World, pose: &Pose2) -> [SonarEcho; 2] {
        let (front, rear) = Self::firing_pair(self.next_firing);
        self.next_firing += 1;
        [front, rear].map(|i| {
            let range_m = match self.beam_range_m(world, pose, i as usize) {
                Some(r) => {
                    let z: f64 = self.rng.sample(StandardNormal);
                    (r + z * self.sigma_m(r)).clamp(0.0, self.params.max_range_m)
                }
                None => self.params.max_range_m,
            };
            SonarEcho { index: i, range_m }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Vec2;
    use crate::sim::world::{Floor, Wall};

    fn wall_ahead(x_m: f64) -> World {
        let w = Wall {
            a: Vec2::new(x_m, -50.0),
            b: Vec2::new(x_m, 50.0),
            height_m: 1.0,
            colour: [0; 3],
        };
        World::new(
            "w".into(),
            vec![w],
            vec![],
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        )
    }

    #[test]
    fn facing_a_wall_each_beam_reads_the_nearest_point_in_its_cone_within_3_sigma() {
        // Wall at x = 2 m, robot at the origin facing it. From a transducer at x = mx with
        // its cone spanning [a − 15°, a + 15°], the nearest wall point is straight ahead
        // (2 − mx) when 0° is inside the cone, else along the cone edge nearer to 0°,
        // (2 − mx)/cos(edge), when that edge points at the wall.
        let world = wall_ahead(2.0);
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut ring = SonarRing::new(SonarParams::default(), 7);
        let half = 15f64.to_radians();
        for _ in 0..8 {
            for e in ring.fire(&world, &pose) {
                let m = SONAR_MOUNTS[e.index as usize];
                let a = m.heading_rad();
                let edge = if a.abs() <= half {
                    0.0
                } else {
                    a - a.signum() * half
                };
                let expect = if edge.cos() > 1e-9 {
                    Some((2.0 - m.x_m) / edge.cos()).filter(|r| *r <= SONAR_MAX_RANGE_M)
                } else {
                    None
                };
                match expect {
                    Some(expect) => {
                        let tol = 3.0 * ring.sigma_m(expect);
                        assert!(
                            (e.range_m - expect).abs() <= tol,
                            "sonar {}: {} vs {expect}",
                            e.index,
                            e.range_m
                        );
                    }
                    None => assert_eq!(
                        e.range_m, SONAR_MAX_RANGE_M,
                        "sonar {} should see nothing",
                        e.index
                    ),
                }
            }
        }
    }

    /// The exact cone range against an independent computation: the minimum over 4001
    /// rays across the cone (each a ray–segment intersection), on random segments. The
    /// rays are 0.0075° apart, so at ≤ 5 m they miss the true minimum by under 1 mm,
    /// except where the nearest point is a segment end seen end-on between two rays.
    #[test]
    fn cone_range_is_the_nearest_point_inside_the_cone() {
        use rand::{Rng, SeedableRng};
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let half = 15f64.to_radians();
        let mut seen = 0;
        for _ in 0..300 {
            let n = rng.random_range(1..6);
            let walls: Vec<Wall> = (0..n)
                .map(|_| {
                    let a = Vec2::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
                    let d = Vec2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
                    Wall {
                        a,
                        b: a + d,
                        height_m: 1.0,
                        colour: [0; 3],
                    }
                })
                .collect();
            let world = World::new(
                "r".into(),
                walls.clone(),
                vec![],
                Floor::default(),
                vec![],
                vec![],
                vec![],
                None,
            );
            let axis = rng.random_range(-3.2..3.2);
            let got = world.cone_range_m(Vec2::default(), axis, half, SONAR_MAX_RANGE_M);
            let mut brute = f64::INFINITY;
            for k in 0..=4000 {
                let a = axis - half + 2.0 * half * k as f64 / 4000.0;
                if let Some(r) = world.raycast(Vec2::default(), a, SONAR_MAX_RANGE_M) {
                    brute = brute.min(r);
                }
            }
            // A segment end inside the cone is a candidate the rays can only approach.
            let ends = walls
                .iter()
                .flat_map(|w| [w.a, w.b])
                .filter(|p| {
                    crate::geom::wrap_angle(p.y.atan2(p.x) - axis).abs() <= half
                        && p.norm() <= SONAR_MAX_RANGE_M
                })
                .map(|p| p.norm())
                .fold(f64::INFINITY, f64::min);
            let want = brute.min(ends);
            match got {
                Some(r) => {
                    seen += 1;
                    assert!(r <= want + 1e-9 && r >= want - 1e-3, "{r} vs {want}");
                }
                None => assert!(want.is_infinite(), "missed {want}"),
            }
        }
        assert!(seen > 100, "only {seen} cones held a wall");
    }

    #[test]
    fn a_partition_end_between_the_old_rays_is_heard() {
        // A wall at x = 0.8 m from y = −0.3 m to −3 m: its end lies at −20.6° from the
        // origin, inside a 30° cone about −10°, and is its nearest point.
        let world = World::new(
            "end".into(),
            vec![Wall {
                a: Vec2::new(0.8, -0.3),
                b: Vec2::new(0.8, -3.0),
                height_m: 1.0,
                colour: [0; 3],
            }],
            vec![],
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        );
        let r = world
            .cone_range_m(
                Vec2::default(),
                -10f64.to_radians(),
                15f64.to_radians(),
                5.0,
            )
            .unwrap();
        assert!((r - 0.8f64.hypot(0.3)).abs() < 1e-12, "{r}");
        // Outside the cone (axis at +10°: the end is 30.6° off) it is not heard.
        assert!(world
            .cone_range_m(Vec2::default(), 10f64.to_radians(), 15f64.to_radians(), 5.0)
            .is_none());
    }

    #[test]
    fn single_ray_beam_reads_range_along_its_axis() {
        let world = wall_ahead(3.0);
        let params = SonarParams {
            cone_total_rad: 0.0,
            noise_base_m: 0.0,
            noise_frac: 0.0,
            ..Default::default()
        };
        let ring = SonarRing::new(params, 1);
        let pose = Pose2::new(0.5, 0.2, 0.1);
        for (i, m) in SONAR_MOUNTS.iter().enumerate().take(8) {
            let o = pose.transform_point(m.position());
            let a = pose.heading_rad + m.heading_rad();
            let expect = (3.0 - o.x) / a.cos();
            match ring.beam_range_m(&world, &pose, i) {
                Some(r) => assert!((r - expect).abs() < 1e-9, "{i}: {r} vs {expect}"),
                None => assert!(a.cos() <= 0.0 || expect > SONAR_MAX_RANGE_M, "{i}"),
            }
        }
    }

    #[test]
    fn no_echo_reports_max_range_exactly() {
        let world = World::new(
            "empty".into(),
            vec![],
            vec![],
            Floor::default(),
            vec![],
            vec![],
            vec![],
            None,
        );
        let mut ring = SonarRing::new(SonarParams::default(), 3);
        for _ in 0..8 {
            for e in ring.fire(&world, &Pose2::default()) {
                assert_eq!(e.range_m, SONAR_MAX_RANGE_M);
            }
        }
    }

    #[test]
    fn firing_order_walks_each_ring_in_sequence() {
        let got: Vec<(u8, u8)> = (1..=9).map(SonarRing::firing_pair).collect();
        let want: Vec<(u8, u8)> = (0..8).chain(0..1).map(|s| (s, s + 8)).collect();
        assert_eq!(got, want);
    }
}
