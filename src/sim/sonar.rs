//! The simulated 16-sonar ring of the P3-DX: beam cones, range noise and firing schedule.
//!
//! Each transducer sits at its `SONAR_MOUNTS` pose. A beam is a cone (30° total by default,
//! the half-power width of the Polaroid 6500 transducers) sampled by a few rays; the echo is
//! the nearest hit inside the cone, with Gaussian range noise σ = base + fraction·range from
//! a seeded RNG. No hit within 5 m reports exactly `SONAR_MAX_RANGE_M` (no echo). As on the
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

/// Upper bound on rays per beam; 9 rays over 30° are 3.75° apart, finer than sonar resolves.
pub const MAX_RAYS_PER_BEAM: usize = 9;

/// Sonar model parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarParams {
    /// Total cone width; 0 with one ray is an ideal single-ray beam.
    pub cone_total_rad: f64,
    /// Rays sampling the cone, 1 to `MAX_RAYS_PER_BEAM`, spread evenly edge to edge.
    pub rays_per_beam: usize,
    /// Range noise σ = `noise_base_m` + `noise_frac` · range.
    pub noise_base_m: f64,
    pub noise_frac: f64,
    pub max_range_m: f64,
}

impl Default for SonarParams {
    /// 30° cone with 5 rays (7.5° apart: a 0.26 m wide object at 2 m always meets a ray),
    /// σ = 1 cm + 1 % of range.
    fn default() -> Self {
        Self {
            cone_total_rad: 30f64.to_radians(),
            rays_per_beam: 5,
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
    offsets_rad: [f64; MAX_RAYS_PER_BEAM],
    rays: usize,
    rng: ChaCha8Rng,
    /// Number of the next firing (1-based); it happens at `next_firing · 40 ms`.
    next_firing: u64,
}

impl SonarRing {
    /// A ring whose first firing is at 40 ms; `rays_per_beam` is clamped to 1..=9.
    pub fn new(params: SonarParams, seed: u64) -> Self {
        let rays = params.rays_per_beam.clamp(1, MAX_RAYS_PER_BEAM);
        let mut offsets_rad = [0.0; MAX_RAYS_PER_BEAM];
        if rays > 1 {
            for (i, o) in offsets_rad.iter_mut().take(rays).enumerate() {
                *o = params.cone_total_rad * (i as f64 / (rays - 1) as f64 - 0.5);
            }
        }
        Self {
            params,
            offsets_rad,
            rays,
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_firing: 1,
        }
    }

    pub fn params(&self) -> &SonarParams {
        &self.params
    }

    /// The ray directions relative to the beam axis.
    pub fn ray_offsets_rad(&self) -> &[f64] {
        &self.offsets_rad[..self.rays]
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

    /// Noise-free echo of transducer `index` from the robot at `pose`: the nearest hit of
    /// the cone's rays, or `None` when nothing lies within the maximum range.
    pub fn beam_range_m(&self, world: &World, pose: &Pose2, index: usize) -> Option<f64> {
        let m = SONAR_MOUNTS[index];
        let origin = pose.transform_point(m.position());
        let axis = pose.heading_rad + m.heading_rad();
        let mut best: Option<f64> = None;
        for off in self.ray_offsets_rad() {
            if let Some(r) = world.raycast(origin, axis + off, self.params.max_range_m) {
                best = Some(best.map_or(r, |b: f64| b.min(r)));
            }
        }
        best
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
    fn facing_a_wall_each_beam_reads_the_nearest_cone_ray_within_3_sigma() {
        // Wall at x = 2 m, robot at the origin facing it: a ray at angle a from a transducer at
        // x = mx reaches the wall at (2 − mx)/cos a, so the echo is the minimum over the rays.
        let world = wall_ahead(2.0);
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut ring = SonarRing::new(SonarParams::default(), 7);
        for _ in 0..8 {
            for e in ring.fire(&world, &pose) {
                let m = SONAR_MOUNTS[e.index as usize];
                let expect = ring
                    .ray_offsets_rad()
                    .iter()
                    .map(|o| m.heading_rad() + o)
                    .filter(|a| a.cos() > 1e-9)
                    .map(|a| (2.0 - m.x_m) / a.cos())
                    .filter(|r| *r <= SONAR_MAX_RANGE_M)
                    .fold(f64::INFINITY, f64::min);
                if expect.is_finite() {
                    let tol = 3.0 * ring.sigma_m(expect);
                    assert!(
                        (e.range_m - expect).abs() <= tol,
                        "sonar {}: {} vs {expect}",
                        e.index,
                        e.range_m
                    );
                } else {
                    assert_eq!(
                        e.range_m, SONAR_MAX_RANGE_M,
                        "sonar {} should see nothing",
                        e.index
                    );
                }
            }
        }
    }

    #[test]
    fn single_ray_beam_reads_range_along_its_axis() {
        let world = wall_ahead(3.0);
        let params = SonarParams {
            cone_total_rad: 0.0,
            rays_per_beam: 1,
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
