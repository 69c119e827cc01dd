//! The essential matrix from bearing correspondences: the normalised 8-point
//! algorithm on the sphere (Solarte et al. 2021, "Robust 360-8PA"), the
//! projection onto essential matrices, and the decomposition into a relative
//! pose with a cheirality check on the full rays.
//!
//! Convention: `E = [t]x R` of `cam2_from_cam1`, so that `u2^T E u1 = 0`.
//! The GPU twin of `eight_point` lives in `wgsl/ransac_essential.wgsl`.

use crate::linalg::{svd3, sym_eigen};
use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

/// `N = diag(S, S, K)` applied to the bearings of one image before the DLT.
///
/// Bearings of a panorama fill the whole sphere, but the rows of the 8-point
/// system still weight the axes unevenly; scaling x, y by S and z by K so
/// that the three axes carry equal second moments conditions `A^T A` (the
/// role Hartley's normalisation plays for pinholes). Solarte et al. fit S
/// and K by Levenberg-Marquardt; the moment balance is its closed form for
/// the isotropic target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normaliser {
    pub s: f64,
    pub k: f64,
}

impl Normaliser {
    pub const IDENTITY: Normaliser = Normaliser { s: 1.0, k: 1.0 };

    pub fn fit(bearings: &[DVec3]) -> Self {
        if bearings.is_empty() {
            return Self::IDENTITY;
        }
        let n = bearings.len() as f64;
        let xy = bearings.iter().map(|u| u.x * u.x + u.y * u.y).sum::<f64>() / (2.0 * n);
        let zz = bearings.iter().map(|u| u.z * u.z).sum::<f64>() / n;
        // Balance the axes, keeping the overall scale of unit vectors.
        let target = (2.0 * xy + zz) / 3.0;
        let s = if xy > 1e-12 { (target / xy).sqrt() } else { 1.0 };
        let k = if zz > 1e-12 { (target / zz).sqrt() } else { 1.0 };
        Self { s: s.clamp(0.1, 10.0), k: k.clamp(0.1, 10.0) }
    }

    pub fn diag(&self) -> DVec3 {
        DVec3::new(self.s, self.s, self.k)
    }
}

/// One row of the 8-point system: coefficients of `E[r][c]` at index `3r + c`.
pub fn dlt_row(u1: DVec3, u2: DVec3) -> [f64; 9] {
    let (a, b) = (u1.to_array(), u2.to_array());
    std::array::from_fn(|i| b[i / 3] * a[i % 3])
}

/// Row-major 9-vector to matrix (`e[3r + c]` is row r, column c).
pub fn from_row_major(e: &[f64; 9]) -> DMat3 {
    DMat3::from_cols_array(&[e[0], e[3], e[6], e[1], e[4], e[7], e[2], e[5], e[8]])
}

/// The least-squares 8-point solution (n >= 8) projected onto the essential
/// manifold, normalised to unit Frobenius norm. `None` when the system is
/// degenerate (the two smallest singular values of A are equal).
pub fn eight_point(u1: &[DVec3], u2: &[DVec3]) -> Option<DMat3> {
    assert_eq!(u1.len(), u2.len());
    if u1.len() < 8 {
        return None;
    }
    let (n1, n2) = (Normaliser::fit(u1), Normaliser::fit(u2));
    let (d1, d2) = (n1.diag(), n2.diag());
    let mut ata = [[0.0; 9]; 9];
    for (a, b) in u1.iter().zip(u2) {
        let row = dlt_row(*a * d1, *b * d2);
        for i in 0..9 {
            for j in 0..9 {
                ata[i][j] += row[i] * row[j];
            }
        }
    }
    let (vals, vecs) = sym_eigen(&ata);
    if vals[1] <= vals[0] * (1.0 + 1e-9) + 1e-300 {
        return None;
    }
    // Undo the normalisation: u~2^T F u~1 = u2^T (N2 F N1) u1.
    let f = vecs[0];
    let e: [f64; 9] = std::array::from_fn(|i| f[i] * d2[i / 3] * d1[i % 3]);
    Some(project_essential(&from_row_major(&e)))
}

/// The nearest essential matrix (two equal singular values, one zero), unit Frobenius norm.
pub fn project_essential(m: &DMat3) -> DMat3 {
    let (u, _, v) = svd3(m);
    let e = u * DMat3::from_diagonal(DVec3::new(1.0, 1.0, 0.0)) * v.transpose();
    e * std::f64::consts::FRAC_1_SQRT_2
}

/// Depths `(d1, d2)` along the two rays of the point closest to both:
/// `d1 R u1 + t ~ d2 u2` in camera 2.
pub fn triangulate_depths(rel: &Pose, u1: DVec3, u2: DVec3) -> Option<(f64, f64)> {
    let a = rel.rotation * u1;
    let b = u2;
    let t = rel.translation;
    // Minimise |d1 a - d2 b + t|^2.
    let (aa, bb, ab) = (a.dot(a), b.dot(b), a.dot(b));
    let det = aa * bb - ab * ab;
    if det < 1e-12 {
        return None;
    }
    let (at, bt) = (a.dot(t), b.dot(t));
    let d1 = (ab * bt - bb * at) / det;
    let d2 = (aa * bt - ab * at) / det;
    Some((d1, d2))
}

/// The four poses an essential matrix allows, with unit translation.
/// Correspondences that `rel` triangulates in front of both cameras.
pub fn count_in_front(rel: &Pose, u1: &[DVec3], u2: &[DVec3]) -> usize {
    u1.iter().zip(u2).filter(|(a, b)| triangulate_depths(rel, **a, **b).is_some_and(|(d1, d2)| d1 > 0.0 && d2 > 0.0)).count()
}

pub fn candidate_poses(e: &DMat3) -> [Pose; 4] {
    let (u, _, v) = svd3(e);
    let w = DMat3::from_cols(DVec3::new(0.0, 1.0, 0.0), DVec3::new(-1.0, 0.0, 0.0), DVec3::Z);
    let fix = |r: DMat3| if r.determinant() < 0.0 { -r } else { r };
    let r1 = fix(u * w * v.transpose());
    let r2 = fix(u * w.transpose() * v.transpose());
    let t = u.z_axis;
    [Pose::new(r1, t), Pose::new(r1, -t), Pose::new(r2, t), Pose::new(r2, -t)]
}

/// The pose of `cam2_from_cam1` (unit translation) that puts the most
/// correspondences in front of both cameras. With bearings, "in front" is a
/// positive depth along each full ray, so points behind a panorama count
/// as much as points ahead of it. Returns the pose and the count.
pub fn decompose(e: &DMat3, u1: &[DVec3], u2: &[DVec3]) -> (Pose, usize) {
    let mut best = (Pose::IDENTITY, 0usize);
    for p in candidate_poses(e) {
        let n = count_in_front(&p, u1, u2);
        if n > best.1 {
            best = (p, n);
        }
    }
    best
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::scene::camera::epipolar::{self, sin2_error};

    /// Points around two panoramas 1.3 m apart, seen from both.
    pub fn scene(n: usize, seed: u64) -> (Pose, Vec<DVec3>, Vec<DVec3>) {
        let mut s = seed;
        let mut rnd = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let rel = Pose::from_center(DMat3::from_rotation_y(0.3) * DMat3::from_rotation_x(0.05), DVec3::new(1.2, 0.1, 0.5));
        let (mut u1, mut u2) = (vec![], vec![]);
        while u1.len() < n {
            let x = DVec3::new(rnd() * 4.0, rnd() * 1.5, rnd() * 4.0);
            if x.length() < 0.5 || rel.transform(x).length() < 0.5 {
                continue;
            }
            u1.push(x.normalize());
            u2.push(rel.transform(x).normalize());
        }
        (rel, u1, u2)
    }

    #[test]
    fn eight_point_recovers_the_essential_matrix_and_pose() {
        let (rel, u1, u2) = scene(40, 3);
        let e = eight_point(&u1, &u2).unwrap();
        let truth = epipolar::essential(&rel);
        let truth = truth * (1.0 / truth.to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt());
        let d = (e - truth).to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt();
        let d2 = (e + truth).to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(d.min(d2) < 1e-9, "{d} {d2}");
        for (a, b) in u1.iter().zip(&u2) {
            assert!(sin2_error(&e, *a, *b) < 1e-18);
        }
        let (p, n) = decompose(&e, &u1, &u2);
        assert_eq!(n, 40);
        assert!(p.rotation_angle_to(&rel) < 1e-7);
        assert!((p.translation - rel.translation.normalize()).length() < 1e-7);
    }

    #[test]
    fn eight_point_handles_pure_forward_motion_and_rejects_too_few() {
        // Identity rotation makes the diagonal of E zero, which breaks
        // solvers that fix one entry to 1.
        let rel = Pose::new(DMat3::IDENTITY, DVec3::new(0.0, 0.0, 1.0));
        let pts: Vec<DVec3> =
            (0..20).map(|i| DVec3::new((i as f64 * 1.7).sin() * 3.0, (i as f64 * 0.9).cos(), (i as f64 * 2.3).cos() * 3.0)).collect();
        let u1: Vec<DVec3> = pts.iter().map(|x| x.normalize()).collect();
        let u2: Vec<DVec3> = pts.iter().map(|x| rel.transform(*x).normalize()).collect();
        let e = eight_point(&u1, &u2).unwrap();
        let (p, _) = decompose(&e, &u1, &u2);
        assert!(p.rotation_angle_to(&rel) < 1e-7);
        assert!((p.translation - DVec3::Z).length() < 1e-7);
        assert!(eight_point(&u1[..7], &u2[..7]).is_none());
    }

    #[test]
    fn normaliser_balances_axes() {
        let u: Vec<DVec3> = (0..100).map(|i| DVec3::new((i as f64).sin(), (i as f64 * 0.3).cos() * 0.2, 0.1).normalize()).collect();
        let n = Normaliser::fit(&u);
        let d = n.diag();
        let xy = u.iter().map(|v| (v.x * d.x).powi(2) + (v.y * d.y).powi(2)).sum::<f64>() / 200.0;
        let zz = u.iter().map(|v| (v.z * d.z).powi(2)).sum::<f64>() / 100.0;
        assert!((xy - zz).abs() < 1e-9 * xy.max(zz) || n.k == 10.0, "{xy} {zz} {n:?}");
    }
}
