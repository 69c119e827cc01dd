//! Epipolar geometry on the sphere: the angular distance of a bearing to the
//! epipolar great circle of its match, used to score matches against a
//! known relative pose (and, later, inside RANSAC).

use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

/// The essential matrix `[t]x R` of `cam2_from_cam1`.
pub fn essential(rel: &Pose) -> DMat3 {
    let t = rel.translation;
    let tx = DMat3::from_cols(DVec3::new(0.0, t.z, -t.y), DVec3::new(-t.z, 0.0, t.x), DVec3::new(t.y, -t.x, 0.0));
    tx * rel.rotation
}

/// Angle (degrees) between bearing `u2` and the epipolar plane of `u1`:
/// asin(|u2 . E u1| / |E u1|), 90 when `u1` lies on the baseline.
pub fn angular_error_deg(e: &DMat3, u1: DVec3, u2: DVec3) -> f64 {
    let l = *e * u1.normalize();
    let n = l.length();
    if n < 1e-15 {
        return 90.0;
    }
    (u2.normalize().dot(l) / n).abs().clamp(0.0, 1.0).asin().to_degrees()
}

/// An angular threshold in degrees as the squared sine the scorers compare
/// against (`crate::scene::camera::epipolar::sin2_error`, the `th2` of `inliers`).
pub fn sin2_threshold(deg: f64) -> f64 {
    deg.to_radians().sin().powi(2)
}

/// Which correspondences `rel` explains: squared sine of the angular
/// epipolar error below `th2` (see `sin2_error`).
pub fn inliers(rel: &Pose, u1: &[DVec3], u2: &[DVec3], th2: f64) -> Vec<bool> {
    let e = essential(rel);
    u1.iter().zip(u2).map(|(a, b)| sin2_error(&e, *a, *b) < th2).collect()
}

/// Squared sine of the symmetric angular epipolar error: the larger of the
/// angles of `u2` to the epipolar plane of `u1`, and of `u1` to that of `u2`.
pub fn sin2_error(e: &DMat3, u1: DVec3, u2: DVec3) -> f64 {
    let l2 = *e * u1;
    let l1 = e.transpose() * u2;
    let r = u2.dot(l2);
    let (n2, n1) = (l2.length_squared(), l1.length_squared());
    if n2 < 1e-300 || n1 < 1e-300 {
        return 1.0;
    }
    (r * r / n2.min(n1) / (u1.length_squared() * u2.length_squared())).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn true_correspondences_have_zero_error_and_others_do_not() {
        let p1 = Pose::IDENTITY;
        let p2 = Pose::from_center(DMat3::from_rotation_y(0.4), DVec3::new(1.0, 0.1, 0.5));
        let rel = p2.compose(&p1.inverse());
        let e = essential(&rel);
        for x in [DVec3::new(2.0, -1.0, 4.0), DVec3::new(-3.0, 0.5, -2.0), DVec3::new(0.1, 1.5, 0.2)] {
            let (u1, u2) = (p1.transform(x), p2.transform(x));
            assert!(angular_error_deg(&e, u1, u2) < 1e-9);
        }
        let bad = angular_error_deg(&e, DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 1.0, 0.0));
        assert!(bad > 5.0, "{bad}");
    }
}
