//! An occupancy grid over the scene's bounds, so that the samples of a ray
//! go where its surface can be. A cell is occupied while the SDF at its
//! centre is within a band of the zero level set (the cell's half diagonal,
//! so that any surface crossing it counts, plus a margin that lets the
//! surface move between updates); rays are then sampled only over their
//! occupied stretches and around their prior's depth.
//!
//! Why it matters here: uniform samples across a room-sized box are
//! 20 cm apart at 64 per ray, while VolSDF's beta ends near 1 cm, so the
//! surface falls between samples; over the occupied stretches (about a
//! metre per ray) the same 64 samples are 2 cm apart.

use super::hash_grid::Bounds;
use glam::{UVec3, Vec3};
use rand::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OccupancyOptions {
    /// Cells along the bounds' longest side.
    pub resolution: u32,
    /// Steps of uniform sampling before the first grid, and between updates.
    pub warmup: usize,
    pub every: usize,
    /// Extra band around the level set, in cells.
    pub margin_cells: f32,
}

impl Default for OccupancyOptions {
    fn default() -> Self {
        Self { resolution: 64, warmup: 200, every: 100, margin_cells: 2.0 }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Occupancy {
    pub bounds: Bounds,
    pub dims: UVec3,
    pub cell: f32,
    /// x fastest, then y, then z.
    pub cells: Vec<bool>,
}

impl Occupancy {
    /// The grid's cubic cells over `bounds`, `resolution` along the longest side.
    pub fn layout(bounds: &Bounds, resolution: u32) -> (UVec3, f32) {
        let cell = bounds.size.max_element() / resolution.max(1) as f32;
        ((bounds.size / cell).ceil().as_uvec3().max(UVec3::ONE), cell)
    }

    /// Cell centres, in the order of `cells`.
    pub fn centres(bounds: &Bounds, resolution: u32) -> Vec<Vec3> {
        let (d, cell) = Self::layout(bounds, resolution);
        (0..d.x * d.y * d.z)
            .map(|i| bounds.min + cell * (Vec3::new((i % d.x) as f32, (i / d.x % d.y) as f32, (i / (d.x * d.y)) as f32) + 0.5))
            .collect()
    }

    /// The grid from the SDF at `centres(bounds, resolution)`.
    pub fn from_sdf(bounds: Bounds, resolution: u32, sdf: &[f32], margin_cells: f32) -> Self {
        let (dims, cell) = Self::layout(&bounds, resolution);
        let band = (0.5 * 3f32.sqrt() + margin_cells) * cell;
        // NaN counts as occupied: never skip what cannot be judged.
        let cells = sdf.iter().map(|s| s.is_nan() || s.abs() < band).collect();
        Self { bounds, dims, cell, cells }
    }

    /// Fraction of occupied cells.
    pub fn fraction(&self) -> f32 {
        self.cells.iter().filter(|&&c| c).count() as f32 / self.cells.len().max(1) as f32
    }

    fn occupied(&self, p: Vec3) -> bool {
        let c = ((p - self.bounds.min) / self.cell).floor();
        if c.min_element() < 0.0 {
            return false;
        }
        let c = c.as_uvec3();
        if c.x >= self.dims.x || c.y >= self.dims.y || c.z >= self.dims.z {
            return false;
        }
        self.cells[((c.z * self.dims.y + c.y) * self.dims.x + c.x) as usize]
    }

    /// The occupied stretches of `o + t d` for t in [near, far], marched at
    /// half a cell (each hit widened by half a step, so no cell is cut short).
    pub fn segments(&self, o: Vec3, d: Vec3, near: f32, far: f32) -> Vec<(f32, f32)> {
        let step = 0.5 * self.cell;
        let mut out: Vec<(f32, f32)> = vec![];
        let mut t = near + 0.5 * step;
        while t < far {
            if self.occupied(o + t * d) {
                let (a, b) = ((t - step).max(near), (t + step).min(far));
                match out.last_mut() {
                    Some(last) if last.1 >= a => last.1 = b,
                    _ => out.push((a, b)),
                }
            }
            t += step;
        }
        out
    }
}

/// Union of intervals, sorted and merged.
pub fn merge(mut v: Vec<(f32, f32)>) -> Vec<(f32, f32)> {
    v.retain(|s| s.1 > s.0);
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out: Vec<(f32, f32)> = vec![];
    for s in v {
        match out.last_mut() {
            Some(last) if last.1 >= s.0 => last.1 = last.1.max(s.1),
            _ => out.push(s),
        }
    }
    out
}

/// `n` stratified samples over the union `support` (sorted, disjoint):
/// `(t, delta)` with delta the support's length over n, in increasing t.
pub fn stratified(support: &[(f32, f32)], n: usize, rng: &mut impl Rng) -> Vec<(f32, f32)> {
    let total: f32 = support.iter().map(|s| s.1 - s.0).sum();
    if n == 0 || total <= 0.0 {
        return vec![];
    }
    let delta = total / n as f32;
    let mut out = Vec::with_capacity(n);
    let (mut k, mut before) = (0usize, 0.0f32);
    for j in 0..n {
        let s = (j as f32 + rng.random::<f32>()) * delta;
        while k + 1 < support.len() && before + (support[k].1 - support[k].0) <= s {
            before += support[k].1 - support[k].0;
            k += 1;
        }
        out.push(((support[k].0 + (s - before)).min(support[k].1), delta));
    }
    out
}

/// `n` samples over `[near, far]`, `k` of them stratified over `focus` (a
/// stretch around the ray's prior depth) and the rest over the whole span,
/// in increasing t, each delta the gap to the next sample (the last one's
/// to `far`). With 64 samples over 10 m a sample stands every 16 cm, while
/// the density's width beta ends near a centimetre: the rendered depth is
/// then the first sample past the surface more than the surface.
pub fn stratified_with_focus(near: f32, far: f32, focus: (f32, f32), n: usize, k: usize, rng: &mut impl Rng) -> Vec<(f32, f32)> {
    let (a, b) = (focus.0.max(near), focus.1.min(far));
    let k = if b > a { k.min(n) } else { 0 };
    let mut t: Vec<f32> = stratified(&[(near, far.max(near))], n - k, rng).into_iter().map(|s| s.0).collect();
    t.extend(stratified(&[(a, b)], k, rng).into_iter().map(|s| s.0));
    t.sort_by(f32::total_cmp);
    let next = t.iter().skip(1).copied().chain(std::iter::once(far.max(near)));
    t.iter().zip(next).map(|(&ti, tn)| (ti, (tn - ti).max(0.0))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn room() -> (Bounds, Occupancy) {
        // A 4 m box seen from inside: SDF = distance to the nearest wall of [-2, 2]^3.
        let b = Bounds { min: Vec3::splat(-3.0), size: Vec3::splat(6.0) };
        let sdf: Vec<f32> = Occupancy::centres(&b, 30).iter().map(|p| 2.0 - p.abs().max_element()).collect();
        (b, Occupancy::from_sdf(b, 30, &sdf, 1.0))
    }

    #[test]
    fn a_ray_from_the_centre_is_occupied_only_near_the_wall() {
        let (_, occ) = room();
        assert_eq!(occ.dims, UVec3::splat(30));
        let f = occ.fraction();
        assert!(f > 0.1 && f < 0.6, "{f}");
        let seg = occ.segments(Vec3::ZERO, Vec3::X, 0.0, 3.0);
        assert_eq!(seg.len(), 1, "{seg:?}");
        // The wall at 2 m, with a band of (0.87 + 1) cells of 0.2 m each side.
        let (a, b) = seg[0];
        assert!(a < 2.0 - 0.3 && a > 2.0 - 0.6, "{seg:?}");
        assert!(b > 2.0 + 0.3, "{seg:?}");
        // Outside the bounds nothing is occupied.
        assert!(occ.segments(Vec3::splat(10.0), Vec3::X, 0.0, 5.0).is_empty());
    }

    #[test]
    fn samples_cover_the_support_in_order() {
        let support = merge(vec![(4.0, 5.0), (1.0, 2.0), (1.5, 2.5), (7.0, 7.0)]);
        assert_eq!(support, vec![(1.0, 2.5), (4.0, 5.0)]);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let s = stratified(&support, 50, &mut rng);
        assert_eq!(s.len(), 50);
        assert!(s.windows(2).all(|w| w[0].0 <= w[1].0));
        assert!(s.iter().all(|&(t, d)| ((1.0..=2.5).contains(&t) || (4.0..=5.0).contains(&t)) && (d - 0.05).abs() < 1e-6));
        // Both pieces get samples in proportion to their length (3:2).
        let first = s.iter().filter(|x| x.0 <= 2.5).count();
        assert!((29..=31).contains(&first), "{first}");
        assert!(stratified(&[], 8, &mut rng).is_empty());
    }

    #[test]
    fn focused_samples_are_sorted_dense_in_the_focus_and_tile_the_span() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
        let s = stratified_with_focus(0.5, 10.5, (4.0, 4.4), 64, 32, &mut rng);
        assert_eq!(s.len(), 64);
        assert!(s.windows(2).all(|w| w[0].0 <= w[1].0 && (w[0].0 + w[0].1 - w[1].0).abs() < 1e-5), "{s:?}");
        let last = s[63];
        assert!((last.0 + last.1 - 10.5).abs() < 1e-5);
        let inside = s.iter().filter(|x| (4.0..=4.4).contains(&x.0)).count();
        assert!((32..=34).contains(&inside), "{inside} in the focus");
        // A focus outside the span leaves the uniform samples.
        let u = stratified_with_focus(0.5, 10.5, (11.0, 12.0), 64, 32, &mut rng);
        assert_eq!(u.len(), 64);
        assert!(u.iter().all(|x| (0.5..=10.5).contains(&x.0)));
        assert!(u.windows(2).all(|w| w[1].0 - w[0].0 < 2.0 * 10.0 / 64.0));
        assert!(stratified_with_focus(1.0, 1.0, (0.0, 2.0), 0, 0, &mut rng).is_empty());
    }
}
