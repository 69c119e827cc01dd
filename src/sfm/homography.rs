//! Homographies between bearings, for planar scenes: when the matches of a
//! pair lie on one plane (a floor or a ceiling seen from two panoramas),
//! the essential matrix is ambiguous and RANSAC can return a pose tens of
//! degrees off that explains every match. Fitting `u2 ~ H u1` and
//! decomposing H gives the two physically different candidates, which the
//! dense matcher then tells apart (the wrong one matches only the plane).
//!
//! Convention: `X2 = R X1 + T`, plane `N . X1 = d`, `H = R + T N^T / d`.
//! Decomposition after Ma, Soatto, Kosecka and Sastry, "An Invitation to
//! 3-D Vision", section 5.3.3.

use crate::linalg::sym_eigen;
use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

/// Least-squares H from `u2 x (H u1) = 0` (at least 4 correspondences),
/// scaled so that its middle singular value is 1 and `u2 . H u1 > 0`.
pub fn fit(u1: &[DVec3], u2: &[DVec3]) -> Option<DMat3> {
    if u1.len() < 4 {
        return None;
    }
    let mut ata = [[0.0; 9]; 9];
    for (a, b) in u1.iter().zip(u2) {
        // Rows of [b]x (I kron a^T): the three components of b x (H a).
        let bx = [[0.0, -b.z, b.y], [b.z, 0.0, -b.x], [-b.y, b.x, 0.0]];
        for row3 in bx {
            let mut row = [0.0; 9];
            for r in 0..3 {
                for c in 0..3 {
                    row[r * 3 + c] = row3[r] * a[c];
                }
            }
            for i in 0..9 {
                for j in 0..9 {
                    ata[i][j] += row[i] * row[j];
                }
            }
        }
    }
    let (vals, vecs) = sym_eigen(&ata);
    if vals[1] <= vals[0] * (1.0 + 1e-9) + 1e-300 {
        return None;
    }
    let h = super::essential::from_row_major(&vecs[0]);
    let (s, _) = singular_values_sq(&h);
    if s.y <= 0.0 {
        return None;
    }
    let mut h = h * (1.0 / s.y.sqrt());
    let sign: f64 = u1.iter().zip(u2).map(|(a, b)| b.dot(h * *a)).sum();
    if sign < 0.0 {
        h = -h;
    }
    Some(h)
}

/// Eigenvalues of `H^T H` descending (squared singular values) and their eigenvectors as columns.
fn singular_values_sq(h: &DMat3) -> (DVec3, DMat3) {
    let g = h.transpose() * *h;
    let arr = [[g.x_axis.x, g.y_axis.x, g.z_axis.x], [g.x_axis.y, g.y_axis.y, g.z_axis.y], [g.x_axis.z, g.y_axis.z, g.z_axis.z]];
    let (vals, vecs) = sym_eigen(&arr);
    (
        DVec3::new(vals[2], vals[1], vals[0]),
        DMat3::from_cols(DVec3::from_array(vecs[2]), DVec3::from_array(vecs[1]), DVec3::from_array(vecs[0])),
    )
}

/// Angle in degrees between `u2` and the transfer `H u1`.
pub fn transfer_error_deg(h: &DMat3, u1: DVec3, u2: DVec3) -> f64 {
    (*h * u1).angle_between(u2).to_degrees()
}

/// The poses (`cam2_from_cam1`, unit translation) a normalised H allows with
/// the plane in front of camera 1 for most of `u1`; usually two. Empty when
/// H is a rotation (no translation to recover).
pub fn decompose(h: &DMat3, u1: &[DVec3]) -> Vec<Pose> {
    let (s2, v) = singular_values_sq(h);
    let (s1, s3) = (s2.x, s2.z);
    if s1 - s3 < 1e-9 {
        return vec![];
    }
    let (v1, v2, v3) = (v.x_axis, v.y_axis, v.z_axis);
    let k = (s1 - s3).sqrt();
    let (a, b) = ((1.0 - s3).max(0.0).sqrt(), (s1 - 1.0).max(0.0).sqrt());
    let mut out = vec![];
    for u in [(v1 * a + v3 * b) / k, (v1 * a - v3 * b) / k] {
        let uu = DMat3::from_cols(v2, u, v2.cross(u));
        let (hv2, hu) = (*h * v2, *h * u);
        let w = DMat3::from_cols(hv2, hu, hv2.cross(hu));
        let r = w * uu.transpose();
        let mut n = v2.cross(u);
        let mut t = (*h - r) * n;
        // The plane must be in front: N . X1 = d > 0 for the points on it.
        let front = u1.iter().filter(|x| n.dot(**x) > 0.0).count();
        if front * 2 < u1.len() {
            n = -n;
            t = -t;
        }
        let _ = n;
        if t.length() > 1e-12 {
            out.push(Pose::new(r, t.normalize()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_and_decomposes_a_floor_homography() {
        let truth = Pose::from_center(DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(0.03), DVec3::new(1.5, 0.05, 0.8));
        // Floor 1.4 m below camera 1 (y down): N = +y, d = 1.4.
        let pts: Vec<DVec3> = (0..60).map(|i| DVec3::new(-3.0 + (i % 10) as f64 * 0.6, 1.4, -3.0 + (i / 10) as f64 * 1.1)).collect();
        let u1: Vec<DVec3> = pts.iter().map(|x| x.normalize()).collect();
        let u2: Vec<DVec3> = pts.iter().map(|x| truth.transform(*x).normalize()).collect();
        let h = fit(&u1, &u2).unwrap();
        for (a, b) in u1.iter().zip(&u2) {
            let e = transfer_error_deg(&h, *a, *b);
            assert!(e < 1e-5, "{e}");
        }
        let cands = decompose(&h, &u1);
        assert_eq!(cands.len(), 2);
        let best = cands
            .iter()
            .map(|p| p.rotation_angle_to(&truth).to_degrees().max(p.translation.angle_between(truth.translation.normalize()).to_degrees()))
            .fold(f64::MAX, f64::min);
        assert!(best < 1e-6, "{best}");
        // And the other candidate is far: that is the ambiguity.
        let worst = cands.iter().map(|p| p.rotation_angle_to(&truth).to_degrees()).fold(0.0, f64::max);
        assert!(worst > 1.0, "{worst}");
    }
}
