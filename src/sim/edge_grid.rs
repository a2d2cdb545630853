//! A uniform grid over the obstacle edges of a world, so that ray casts and footprint
//! queries touch only the edges near them.
//!
//! Built once per world: each edge is registered in every cell it may cross (a cell counts
//! when the edge passes within the cell's half-diagonal of its centre, a conservative test),
//! stored in one flat array indexed by per-cell offsets. Ray casts walk the cells along the
//! ray (Amanatides–Woo) and stop at the first cell whose exit lies beyond the best hit;
//! nearest-edge queries search a box that doubles until the best distance is inside it.
//! Nothing here allocates after construction.

use crate::geom::Vec2;

/// Target cell size: 1 m holds a few walls of an office and a 5 m sonar ray crosses about
/// seven cells.
const CELL_M: f64 = 1.0;
/// The grid never exceeds 512 × 512 cells (1 MiB of offsets); bigger maps get bigger cells.
const MAX_CELLS: f64 = 512.0 * 512.0;

/// One obstacle edge with its axis-aligned bounding box.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Edge {
    pub a: Vec2,
    pub b: Vec2,
    pub lo: Vec2,
    pub hi: Vec2,
}

impl Edge {
    pub fn new(a: Vec2, b: Vec2) -> Self {
        Self {
            a,
            b,
            lo: Vec2::new(a.x.min(b.x), a.y.min(b.y)),
            hi: Vec2::new(a.x.max(b.x), a.y.max(b.y)),
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct EdgeGrid {
    edges: Vec<Edge>,
    origin: Vec2,
    cell_m: f64,
    nx: usize,
    ny: usize,
    /// Edges of cell `c` are `items[start[c]..start[c + 1]]`, cells row-major in x.
    start: Vec<u32>,
    items: Vec<u32>,
}

impl EdgeGrid {
    pub fn new(edges: Vec<Edge>) -> Self {
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for e in &edges {
            lo = Vec2::new(lo.x.min(e.lo.x), lo.y.min(e.lo.y));
            hi = Vec2::new(hi.x.max(e.hi.x), hi.y.max(e.hi.y));
        }
        if edges.is_empty() {
            return Self {
                edges,
                origin: Vec2::default(),
                cell_m: CELL_M,
                nx: 0,
                ny: 0,
                start: vec![0],
                items: Vec::new(),
            };
        }
        // A margin of 1 mm keeps edges on the outer boundary strictly inside the grid.
        let pad = 1e-3;
        let origin = Vec2::new(lo.x - pad, lo.y - pad);
        let span = Vec2::new(hi.x - lo.x + 2.0 * pad, hi.y - lo.y + 2.0 * pad);
        let mut cell_m = CELL_M;
        while (span.x / cell_m).ceil() * (span.y / cell_m).ceil() > MAX_CELLS {
            cell_m *= 2.0;
        }
        let nx = ((span.x / cell_m).ceil() as usize).max(1);
        let ny = ((span.y / cell_m).ceil() as usize).max(1);
        let mut grid = Self {
            edges,
            origin,
            cell_m,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            items: Vec::new(),
        };

        // Two passes: count per cell, then fill at the prefix-sum offsets.
        let mut counts = vec![0u32; nx * ny];
        grid.for_cells_of_edges(|c, _| counts[c] += 1);
        let mut acc = 0u32;
        for (c, n) in counts.iter().enumerate() {
            grid.start[c] = acc;
            acc += n;
        }
        grid.start[nx * ny] = acc;
        let mut cursor: Vec<u32> = grid.start[..nx * ny].to_vec();
        let mut items = vec![0u32; acc as usize];
        grid.for_cells_of_edges(|c, i| {
            items[cursor[c] as usize] = i;
            cursor[c] += 1;
        });
        grid.items = items;
        grid
    }

    fn for_cells_of_edges(&self, mut f: impl FnMut(usize, u32)) {
        let half_diag = self.cell_m * std::f64::consts::FRAC_1_SQRT_2 * (1.0 + 1e-9);
        for (i, e) in self.edges.iter().enumerate() {
            let Some((x0, x1, y0, y1)) = self.cell_range(e.lo, e.hi) else {
                continue;
            };
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    let centre = self.origin
                        + Vec2::new(
                            (ix as f64 + 0.5) * self.cell_m,
                            (iy as f64 + 0.5) * self.cell_m,
                        );
                    if point_segment_distance(centre, e.a, e.b) <= half_diag {
                        f(iy * self.nx + ix, i as u32);
                    }
                }
            }
        }
    }

    pub fn len(&self) -> usize {
        self.edges.len()
    }

    /// Inclusive cell index ranges covering the box `lo`–`hi`, or `None` if it misses the grid.
    fn cell_range(&self, lo: Vec2, hi: Vec2) -> Option<(usize, usize, usize, usize)> {
        if self.nx == 0 {
            return None;
        }
        let fx0 = ((lo.x - self.origin.x) / self.cell_m).floor();
        let fy0 = ((lo.y - self.origin.y) / self.cell_m).floor();
        let fx1 = ((hi.x - self.origin.x) / self.cell_m).floor();
        let fy1 = ((hi.y - self.origin.y) / self.cell_m).floor();
        let (mx, my) = ((self.nx - 1) as f64, (self.ny - 1) as f64);
        if fx1 < 0.0 || fy1 < 0.0 || fx0 > mx || fy0 > my || fx0.is_nan() || fy0.is_nan() {
            return None;
        }
        Some((
            fx0.max(0.0) as usize,
            fx1.min(mx) as usize,
            fy0.max(0.0) as usize,
            fy1.min(my) as usize,
        ))
    }

    fn cell_edges(&self, ix: usize, iy: usize) -> impl Iterator<Item = &Edge> {
        let c = iy * self.nx + ix;
        self.items[self.start[c] as usize..self.start[c + 1] as usize]
            .iter()
            .map(|&i| &self.edges[i as usize])
    }

    /// Calls `f` for every edge registered in a cell overlapping `lo`–`hi` (an edge may come
    /// more than once); stops and returns true as soon as `f` does.
    pub fn any_near(&self, lo: Vec2, hi: Vec2, mut f: impl FnMut(&Edge) -> bool) -> bool {
        let Some((x0, x1, y0, y1)) = self.cell_range(lo, hi) else {
            return false;
        };
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                for e in self.cell_edges(ix, iy) {
                    if f(e) {
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Minimum of `dist(edge)` over all edges, for a query whose bounding box is `lo`–`hi`;
    /// `dist` must be at least the distance from that box to the edge. Infinity without edges.
    pub fn nearest(&self, lo: Vec2, hi: Vec2, dist: impl Fn(&Edge) -> f64) -> f64 {
        self.nearest_within(lo, hi, f64::INFINITY, dist)
    }

    /// [`Self::nearest`] for a query that only cares about distances up to `max_m`: the
    /// search stops once every edge within `max_m` of the box has been seen, and answers
    /// infinity when the minimum lies beyond.
    pub fn nearest_within(
        &self,
        lo: Vec2,
        hi: Vec2,
        max_m: f64,
        dist: impl Fn(&Edge) -> f64,
    ) -> f64 {
        let mut best = f64::INFINITY;
        if self.nx == 0 {
            return best;
        }
        let mut r = self.cell_m;
        loop {
            let (qlo, qhi) = (Vec2::new(lo.x - r, lo.y - r), Vec2::new(hi.x + r, hi.y + r));
            let whole = match self.cell_range(qlo, qhi) {
                Some((x0, x1, y0, y1)) => {
                    for iy in y0..=y1 {
                        for ix in x0..=x1 {
                            for e in self.cell_edges(ix, iy) {
                                if aabb_aabb_distance(lo, hi, e.lo, e.hi) < best {
                                    best = best.min(dist(e));
                                }
                            }
                        }
                    }
                    x0 == 0 && y0 == 0 && x1 == self.nx - 1 && y1 == self.ny - 1
                }
                None => false,
            };
            // Every edge within r of the query box is registered in a searched cell.
            if best <= r || whole {
                return if best <= max_m { best } else { f64::INFINITY };
            }
            if r >= max_m {
                return f64::INFINITY;
            }
            r *= 2.0;
        }
    }

    /// Nearest intersection of the ray `origin + t·dir` (|dir| = 1), 0 ≤ t ≤ `max_t`.
    pub fn raycast(&self, origin: Vec2, dir: Vec2, max_t: f64) -> Option<f64> {
        if self.nx == 0 || max_t.is_nan() {
            return None;
        }
        // Clip [0, max_t] to the grid box.
        let gmax =
            self.origin + Vec2::new(self.nx as f64 * self.cell_m, self.ny as f64 * self.cell_m);
        let (mut t0, mut t1) = (0.0f64, max_t);
        for (o, d, lo, hi) in [
            (origin.x, dir.x, self.origin.x, gmax.x),
            (origin.y, dir.y, self.origin.y, gmax.y),
        ] {
            if d == 0.0 {
                if o < lo || o > hi {
                    return None;
                }
            } else {
                let (ta, tb) = ((lo - o) / d, (hi - o) / d);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if t0 > t1 {
            return None;
        }
        let p = origin + dir * t0;
        let mut ix =
            (((p.x - self.origin.x) / self.cell_m).floor().max(0.0) as usize).min(self.nx - 1);
        let mut iy =
            (((p.y - self.origin.y) / self.cell_m).floor().max(0.0) as usize).min(self.ny - 1);
        let axis = |o: f64, d: f64, i: usize, g: f64| -> (f64, f64) {
            if d > 0.0 {
                ((g + (i + 1) as f64 * self.cell_m - o) / d, self.cell_m / d)
            } else if d < 0.0 {
                ((g + i as f64 * self.cell_m - o) / d, -self.cell_m / d)
            } else {
                (f64::INFINITY, f64::INFINITY)
            }
        };
        let (mut tx, dtx) = axis(origin.x, dir.x, ix, self.origin.x);
        let (mut ty, dty) = axis(origin.y, dir.y, iy, self.origin.y);
        let mut best = max_t;
        let mut hit = false;
        loop {
            for e in self.cell_edges(ix, iy) {
                if let Some(t) = ray_segment(origin, dir, e) {
                    if t <= best {
                        best = t;
                        hit = true;
                    }
                }
            }
            let t_exit = tx.min(ty);
            if (hit && best <= t_exit) || t_exit > t1 {
                break;
            }
            if tx < ty {
                if dir.x > 0.0 && ix + 1 < self.nx {
                    ix += 1;
                } else if dir.x < 0.0 && ix > 0 {
                    ix -= 1;
                } else {
                    break;
                }
                tx += dtx;
            } else {
                if dir.y > 0.0 && iy + 1 < self.ny {
                    iy += 1;
                } else if dir.y < 0.0 && iy > 0 {
                    iy -= 1;
                } else {
                    break;
                }
                ty += dty;
            }
        }
        hit.then_some(best)
    }

    /// Every edge, for exhaustive checks.
    #[cfg(test)]
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }
}

/// Ray parameter t ≥ 0 where `origin + t·dir` meets the edge, if it does.
pub(crate) fn ray_segment(origin: Vec2, dir: Vec2, e: &Edge) -> Option<f64> {
    let seg = e.b - e.a;
    let denom = dir.cross(seg);
    // Parallel rays never hit a segment's face; 1e-12 is far below any real angle.
    if denom.abs() < 1e-12 {
        return None;
    }
    let ao = e.a - origin;
    let t = ao.cross(seg) / denom;
    let u = ao.cross(dir) / denom;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Distance from `origin` to the nearest point of the segment `a`–`b` that lies inside
/// the cone of half-angle `half_rad` (< 90°) about the unit direction `axis`; infinity when
/// no part of the segment is inside. The segment's part inside a convex cone is one
/// interval, and the distance along a line is convex, so the minimum is at an end of that
/// interval (a segment end inside, or where the segment crosses a cone edge) or at the
/// foot of the perpendicular from `origin`, if that is inside.
pub fn cone_segment_distance(origin: Vec2, axis: Vec2, half_rad: f64, a: Vec2, b: Vec2) -> f64 {
    let local = |p: Vec2| {
        let d = p - origin;
        Vec2::new(d.dot(axis), axis.cross(d))
    };
    let (a, b) = (local(a), local(b));
    let (sin_h, cos_h) = half_rad.sin_cos();
    let inside = |p: Vec2| p.x >= 0.0 && p.y.abs() * cos_h <= p.x * sin_h;
    let mut best = f64::INFINITY;
    for p in [a, b] {
        if inside(p) {
            best = best.min(p.norm());
        }
    }
    let ab = b - a;
    let len2 = ab.dot(ab);
    if len2 > 0.0 {
        let t = -a.dot(ab) / len2;
        if (0.0..=1.0).contains(&t) {
            let foot = a + ab * t;
            if inside(foot) {
                best = best.min(foot.norm());
            }
        }
        for edge in [Vec2::new(cos_h, sin_h), Vec2::new(cos_h, -sin_h)] {
            let denom = edge.cross(ab);
            if denom.abs() < 1e-15 {
                continue;
            }
            // r·edge = a + t·ab: r = (a × ab)/(edge × ab), t = (a × edge)/(edge × ab).
            let r = a.cross(ab) / denom;
            let t = a.cross(edge) / denom;
            if r >= 0.0 && (0.0..=1.0).contains(&t) {
                best = best.min(r);
            }
        }
    }
    best
}

/// Distance from point `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.dot(ab);
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Distance between two axis-aligned boxes (0 when they overlap).
pub(crate) fn aabb_aabb_distance(alo: Vec2, ahi: Vec2, blo: Vec2, bhi: Vec2) -> f64 {
    let dx = (blo.x - ahi.x).max(alo.x - bhi.x).max(0.0);
    let dy = (blo.y - ahi.y).max(alo.y - bhi.y).max(0.0);
    dx.hypot(dy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_grid(rng: &mut ChaCha8Rng, n: usize, extent_m: f64) -> EdgeGrid {
        let edges = (0..n)
            .map(|_| {
                let a = Vec2::new(
                    rng.random_range(-extent_m..extent_m),
                    rng.random_range(-extent_m..extent_m),
                );
                let len = rng.random_range(0.05..4.0);
                let th: f64 = rng.random_range(-3.2..3.2);
                Edge::new(a, a + Vec2::new(th.cos(), th.sin()) * len)
            })
            .collect();
        EdgeGrid::new(edges)
    }

    #[test]
    fn grid_raycast_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for round in 0..20 {
            let g = random_grid(&mut rng, 60, 8.0);
            for _ in 0..200 {
                // Origins also outside the grid, directions including the axes.
                let o = Vec2::new(rng.random_range(-12.0..12.0), rng.random_range(-12.0..12.0));
                let th = if rng.random_bool(0.1) {
                    rng.random_range(0..4) as f64 * std::f64::consts::FRAC_PI_2
                } else {
                    rng.random_range(-3.2..3.2)
                };
                let d = Vec2::new(th.cos(), th.sin());
                let max_t = rng.random_range(0.5..20.0);
                let brute = g
                    .edges()
                    .iter()
                    .filter_map(|e| ray_segment(o, d, e))
                    .filter(|t| *t <= max_t)
                    .fold(None, |b: Option<f64>, t| Some(b.map_or(t, |b| b.min(t))));
                let got = g.raycast(o, d, max_t);
                match (got, brute) {
                    (Some(a), Some(b)) => {
                        assert!((a - b).abs() < 1e-12, "round {round}: {a} vs {b}")
                    }
                    (None, None) => {}
                    other => panic!("round {round}: {other:?} from {o:?} at {th}"),
                }
            }
        }
    }

    #[test]
    fn grid_nearest_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for _ in 0..20 {
            let g = random_grid(&mut rng, 40, 10.0);
            for _ in 0..200 {
                let p = Vec2::new(rng.random_range(-15.0..15.0), rng.random_range(-15.0..15.0));
                let brute = g
                    .edges()
                    .iter()
                    .map(|e| point_segment_distance(p, e.a, e.b))
                    .fold(f64::INFINITY, f64::min);
                let got = g.nearest(p, p, |e| point_segment_distance(p, e.a, e.b));
                assert_eq!(got, brute, "{p:?}");
            }
        }
    }
}
