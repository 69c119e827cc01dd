//! Planar completion of a view's depth prior. Photometric stereo finds no
//! depth on untextured walls and ceilings, the larger part of an indoor
//! panorama; but the lines around them (corners, skirting, the ceiling's
//! edge, door frames) are matched, and they lie on those planes. Planes are
//! found by sequential RANSAC on the view's matched points; a plane is
//! *structural* (a room boundary rather than a table top) when almost no
//! matched point lies behind it along its ray. From inside a convex room
//! every ray leaves through the nearest boundary plane it crosses, so each
//! pixel without depth takes the nearest crossing of a structural plane.
//! Inverse depth on a plane is linear in the bearing: exact for planar
//! rooms, and the normals are the planes' own.

use crate::camera::{Erp, Pose};
use glam::DVec3;
use rand::{Rng, SeedableRng};

#[derive(Clone, Copy, Debug)]
pub struct PlanarOptions {
    pub max_planes: usize,
    /// A point is on a plane within `abs_tol + rel_tol * depth`.
    pub abs_tol: f64,
    pub rel_tol: f64,
    /// Least inliers of a plane, absolute and as a share of the matched points.
    pub min_inliers: usize,
    pub min_share: f64,
    /// Most matched points behind a structural plane, as a share of those whose rays cross it.
    pub max_behind: f64,
    /// Least ratio of the inliers' second to first spread (not a line).
    pub min_spread: f64,
    pub iterations: usize,
    /// Points RANSAC draws from (a deterministic stride when there are more).
    pub max_points: usize,
    pub min_depth: f64,
    pub max_depth: f64,
    /// The vertical in the camera frame, for levelled panoramas (the ERP's
    /// -y): planes are then drawn as horizontal (one point) or vertical
    /// (two points), far more robust on the noisy lines that bound walls
    /// than three free points. `None`: free planes only.
    pub up: Option<DVec3>,
    pub seed: u64,
}

impl Default for PlanarOptions {
    fn default() -> Self {
        Self {
            max_planes: 12,
            abs_tol: 0.01,
            rel_tol: 0.01,
            min_inliers: 30,
            min_share: 0.02,
            max_behind: 0.03,
            min_spread: 0.05,
            iterations: 600,
            max_points: 6000,
            min_depth: 0.1,
            max_depth: 100.0,
            up: Some(DVec3::NEG_Y),
            seed: 0,
        }
    }
}

/// A plane `n . x = dist` in the camera frame, `dist > 0` (facing away
/// from the camera at the origin).
#[derive(Clone, Copy, Debug)]
struct Plane {
    n: DVec3,
    dist: f64,
}

impl Plane {
    fn through(a: DVec3, b: DVec3, c: DVec3) -> Option<Self> {
        let n = (b - a).cross(c - a);
        let len = n.length();
        if len < 1e-9 {
            return None;
        }
        let n = n / len;
        let dist = n.dot(a);
        (dist.abs() > 1e-3).then(|| if dist > 0.0 { Plane { n, dist } } else { Plane { n: -n, dist: -dist } })
    }

    /// Least-squares plane and the ratio of its points' second to first spread.
    fn fit(points: &[DVec3]) -> Option<(Self, f64)> {
        let (mean, vals, n) = principal_axes(points);
        let dist = n.dot(mean);
        let spread = (vals[1].max(0.0) / vals[2].max(1e-30)).sqrt();
        (dist.abs() > 1e-3).then(|| (if dist > 0.0 { Plane { n, dist } } else { Plane { n: -n, dist: -dist } }, spread))
    }

    fn residual(&self, x: DVec3) -> f64 {
        (self.n.dot(x) - self.dist).abs()
    }

    fn depth(&self, u: DVec3) -> Option<f64> {
        let c = self.n.dot(u);
        (c > 1e-6).then(|| self.dist / c)
    }
}

/// Mean, scatter eigenvalues (ascending) and the least-spread axis (the
/// plane normal) of `points`.
pub(crate) fn principal_axes(points: &[DVec3]) -> (DVec3, [f64; 3], DVec3) {
    let mean = points.iter().copied().sum::<DVec3>() / points.len() as f64;
    let mut cov = [[0.0; 3]; 3];
    for x in points {
        let e = (*x - mean).to_array();
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += e[i] * e[j];
            }
        }
    }
    let (vals, vecs) = crate::sfm::linalg::sym_eigen(&cov);
    (mean, vals, DVec3::from_array(vecs[0]))
}

/// Fill the empty pixels (depth 0) of `depth` / `normals` (world frame) of
/// a `width` x `height` view with pose `pose`. `fillable[p]` says whether a
/// pixel may be filled (e.g. not masked). Returns the number filled.
pub fn complete(
    depth: &mut [f32],
    normals: &mut [[f32; 3]],
    width: u32,
    height: u32,
    pose: &Pose,
    fillable: &[bool],
    o: &PlanarOptions,
) -> usize {
    let erp = Erp::new(width, height);
    let w = width as usize;
    let bearing = |p: usize| erp.pixel_center_bearing((p % w) as u32, (p / w) as u32);
    let pts: Vec<DVec3> = depth.iter().enumerate().filter(|(_, d)| **d > 0.0).map(|(p, d)| *d as f64 * bearing(p)).collect();
    let planes = structural_planes(&pts, o);
    if planes.is_empty() {
        return 0;
    }
    let world_from_cam = pose.rotation.transpose();
    let mut filled = 0;
    for p in 0..depth.len() {
        if depth[p] > 0.0 || !fillable[p] {
            continue;
        }
        let u = bearing(p);
        let hit = planes.iter().filter_map(|pl| pl.depth(u).map(|d| (d, pl))).min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, pl)) = hit.filter(|(d, _)| (o.min_depth..=o.max_depth).contains(d)) {
            depth[p] = d as f32;
            normals[p] = (world_from_cam * -pl.n).as_vec3().to_array();
            filled += 1;
        }
    }
    filled
}

/// Sequential RANSAC for planes on `pts` (camera frame), keeping the
/// structural ones.
fn structural_planes(all: &[DVec3], o: &PlanarOptions) -> Vec<Plane> {
    let stride = all.len().div_ceil(o.max_points.max(1)).max(1);
    let pts: Vec<DVec3> = all.iter().step_by(stride).copied().collect();
    let tol = |x: DVec3| o.abs_tol + o.rel_tol * x.length();
    let need = o.min_inliers.max((o.min_share * pts.len() as f64).ceil() as usize);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(o.seed);
    let mut free: Vec<usize> = (0..pts.len()).collect();
    let mut out = vec![];
    let mut tried: Vec<Plane> = vec![];
    for _ in 0..o.max_planes {
        if free.len() < need.max(3) {
            break;
        }
        let mut best: Option<(usize, Plane)> = None;
        for _ in 0..o.iterations {
            // The first point is unexplained; the other two come from its
            // neighbourhood in pixel order half of the time (same surface,
            // more often), from anywhere otherwise.
            let i = free[rng.random_range(0..free.len())];
            let local = rng.random_bool(0.5);
            let other = |r: &mut rand_pcg::Pcg64| {
                if local {
                    let span = 64.min(pts.len() - 1);
                    pts[(i + pts.len() - span / 2 + r.random_range(0..=span)) % pts.len()]
                } else {
                    pts[r.random_range(0..pts.len())]
                }
            };
            let (a, b, c) = (pts[i], other(&mut rng), other(&mut rng));
            let pl = match o.up {
                // A third horizontal, a half vertical, the rest free.
                Some(up) => match rng.random_range(0..6) {
                    0 | 1 => Plane::through(a, a + up.any_orthonormal_vector(), a + up.cross(up.any_orthonormal_vector())),
                    2..=4 => Plane::through(a, b, b + up),
                    _ => Plane::through(a, b, c),
                },
                None => Plane::through(a, b, c),
            };
            let Some(pl) = pl else { continue };
            // Scored on all points, so that a wall keeps the crease it
            // shares with a plane found before it; found planes are not
            // found again.
            if tried.iter().any(|q: &Plane| q.n.dot(pl.n) > 0.985 && (q.dist - pl.dist).abs() < 0.1 * q.dist.max(0.1)) {
                continue;
            }
            let count = pts.iter().filter(|x| pl.residual(**x) <= tol(**x)).count();
            if best.is_none_or(|(n, _)| count > n) {
                best = Some((count, pl));
            }
        }
        let Some((count, pl)) = best else { break };
        let fresh = free.iter().filter(|&&i| pl.residual(pts[i]) <= tol(pts[i])).count();
        if count < need || 3 * fresh < need {
            break;
        }
        // Refit on every point near it (a crease point belongs to both planes).
        // Then again on the points within half the tolerance: points of a
        // neighbouring plane near the crease pull the first fit.
        let refit = |pl: Plane, scale: f64| {
            let near: Vec<DVec3> = pts.iter().copied().filter(|x| pl.residual(*x) <= scale * tol(*x)).collect();
            (near.len() >= 3).then(|| Plane::fit(&near)).flatten()
        };
        let (pl, spread) = refit(pl, 1.0).and_then(|(p, _)| refit(p, 0.5)).and_then(|(p, _)| refit(p, 0.25)).unwrap_or((pl, 0.0));
        tried.push(pl);
        free.retain(|&i| pl.residual(pts[i]) > tol(pts[i]));
        if spread < o.min_spread {
            continue;
        }
        // Points whose rays cross the plane, and those of them behind it.
        let (mut crossing, mut behind) = (0usize, 0usize);
        for x in all {
            if pl.n.dot(*x) > 0.0 {
                crossing += 1;
                // Beyond the plane, measured across it (robust at grazing
                // rays), with room for the fit's own error.
                behind += (pl.n.dot(*x) - pl.dist > 3.0 * tol(*x)) as usize;
            }
        }
        log::trace!(
            "plane n {:.3?} dist {:.2}: {count} inliers ({fresh} new), spread {spread:.2}, {behind} of {crossing} crossing points behind",
            pl.n,
            pl.dist
        );
        if (behind as f64) <= o.max_behind * crossing as f64 {
            out.push(pl);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    /// A camera in a 4 x 2.5 x 5 m box: depth along each bearing.
    fn box_depth(w: u32, h: u32, c: DVec3) -> Vec<f32> {
        let erp = Erp::new(w, h);
        let (lo, hi) = (DVec3::new(-2.0, -1.5, -2.0), DVec3::new(2.0, 1.0, 3.0));
        (0..w * h)
            .map(|p| {
                let d = erp.pixel_center_bearing(p % w, p / w);
                let mut t = f64::INFINITY;
                for a in 0..3 {
                    if d[a].abs() > 1e-12 {
                        let wall = if d[a] > 0.0 { hi[a] } else { lo[a] };
                        t = t.min((wall - c[a]) / d[a]);
                    }
                }
                t as f32
            })
            .collect()
    }

    #[test]
    fn a_box_room_is_completed_from_its_edges() {
        let (w, h) = (256u32, 128u32);
        let c = DVec3::new(0.3, 0.1, -0.2);
        let truth = box_depth(w, h, c);
        // Keep only pixels near the room's edges: where two walls meet, a
        // bearing's two nearest walls are almost equally far.
        let erp = Erp::new(w, h);
        let mut depth: Vec<f32> = (0..w * h)
            .map(|p| {
                let d = erp.pixel_center_bearing(p % w, p / w);
                let (lo, hi) = (DVec3::new(-2.0, -1.5, -2.0), DVec3::new(2.0, 1.0, 3.0));
                let mut ts: Vec<f64> =
                    (0..3).filter(|&a| d[a].abs() > 1e-12).map(|a| ((if d[a] > 0.0 { hi[a] } else { lo[a] }) - c[a]) / d[a]).collect();
                ts.sort_by(|a, b| a.total_cmp(b));
                let edge = ts.len() > 1 && ts[1] - ts[0] < 0.05 * ts[0];
                if edge {
                    truth[p as usize]
                } else {
                    0.0
                }
            })
            .collect();
        let before = depth.iter().filter(|d| **d > 0.0).count();
        assert!(before > 100 && before < (w * h / 4) as usize, "{before} edge pixels");
        let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
        let pose = Pose::from_center(DMat3::IDENTITY, c);
        let fillable = vec![true; (w * h) as usize];
        let n = complete(&mut depth, &mut normals, w, h, &pose, &fillable, &PlanarOptions::default());
        assert!(n as f64 > 0.9 * ((w * h) as usize - before) as f64, "filled {n} of {}", (w * h) as usize - before);
        let close = depth.iter().zip(&truth).filter(|(d, t)| **d > 0.0 && (**d - **t).abs() < 0.02 * **t).count();
        let empty = depth.iter().filter(|d| **d == 0.0).count();
        assert!(close as f64 > 0.97 * (w * h) as f64, "{close} pixels within 2%, {empty} empty");
        // Normals are axis-aligned.
        for (p, v) in normals.iter().enumerate() {
            if glam::Vec3::from(*v).length() > 0.5 {
                let m = v.iter().map(|x| x.abs()).fold(0.0, f32::max);
                assert!(m > 0.99, "pixel {p}: {v:?}");
            }
        }
    }

    #[test]
    fn a_region_without_a_plane_stays_empty() {
        let (w, h) = (64u32, 32u32);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        // Random depths on the border: nothing planar.
        let mut depth: Vec<f32> = (0..w * h).map(|p| if p % 7 == 0 { rng.random_range(1.0..5.0) } else { 0.0 }).collect();
        for d in &mut depth[(w * 8) as usize..(w * 24) as usize] {
            *d = 0.0;
        }
        for c in 0..w as usize {
            depth[8 * w as usize + c] = rng.random_range(1.0..5.0);
            depth[23 * w as usize + c] = rng.random_range(1.0..5.0);
        }
        let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
        let pose = Pose::from_center(DMat3::IDENTITY, DVec3::ZERO);
        let fillable = vec![true; (w * h) as usize];
        let before = depth.clone();
        complete(&mut depth, &mut normals, w, h, &pose, &fillable, &PlanarOptions::default());
        // The band between rows 9 and 22 is bordered by random depths only.
        let band = (9 * w as usize)..(22 * w as usize);
        let filled = band.clone().filter(|&p| before[p] == 0.0 && depth[p] > 0.0).count();
        assert!(filled < band.len() / 10, "{filled} filled");
    }
}
