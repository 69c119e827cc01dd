//! Degenerate two-view configurations: a camera that only turned (or moved
//! too little for its scene depth) has no measurable translation direction,
//! so its essential matrix is noise in the translation. COLMAP tests the
//! same with a homography; on bearings a pure rotation is simpler to test
//! directly: the rotation that best maps the first bearings onto the second
//! (Kabsch without centring), and how many inliers it explains.

use crate::linalg::rotation_from_covariance;
use glam::{DMat3, DVec3};

/// The rotation `R` minimising `sum |u2 - R u1|^2`.
pub fn fit_rotation(u1: &[DVec3], u2: &[DVec3]) -> Option<DMat3> {
    if u1.len() < 2 {
        return None;
    }
    let mut m = DMat3::ZERO;
    for (a, b) in u1.iter().zip(u2) {
        m += DMat3::from_cols(*b * a.x, *b * a.y, *b * a.z);
    }
    rotation_from_covariance(&m)
}

/// The fraction of correspondences that one rotation maps within
/// `threshold_deg` (after fitting it to them, twice re-selecting).
pub fn rotation_ratio(u1: &[DVec3], u2: &[DVec3], threshold_deg: f64) -> f64 {
    if u1.len() < 2 {
        return 0.0;
    }
    let cos_th = threshold_deg.to_radians().cos();
    let mut keep: Vec<bool> = vec![true; u1.len()];
    let mut ratio = 0.0;
    for _ in 0..3 {
        let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&keep).filter(|(_, k)| **k).map(|((a, b), _)| (*a, *b)).unzip();
        let Some(r) = fit_rotation(&a, &b) else { return 0.0 };
        keep = u1.iter().zip(u2).map(|(a, b)| (r * *a).dot(*b) > cos_th).collect();
        ratio = keep.iter().filter(|&&k| k).count() as f64 / u1.len() as f64;
        if ratio == 0.0 {
            break;
        }
    }
    ratio
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::camera::Pose;

    fn points() -> Vec<DVec3> {
        (0..200).map(|i| DVec3::new((i as f64 * 1.7).sin() * 4.0, (i as f64 * 0.9).cos() * 1.5, (i as f64 * 2.3).cos() * 4.0)).collect()
    }

    #[test]
    fn pure_rotation_is_detected_and_a_real_baseline_is_not() {
        let r = DMat3::from_rotation_y(0.8) * DMat3::from_rotation_x(0.1);
        for (baseline, rotation_only) in [(0.0, true), (0.005, true), (1.0, false)] {
            let b = Pose::from_center(r, DVec3::new(baseline, 0.0, 0.3 * baseline));
            let u1: Vec<DVec3> = points().iter().map(|x| x.normalize()).collect();
            let u2: Vec<DVec3> = points().iter().map(|x| b.transform(*x).normalize()).collect();
            let ratio = rotation_ratio(&u1, &u2, 0.5);
            assert_eq!(ratio > 0.8, rotation_only, "baseline {baseline}: {ratio}");
        }
        assert!(fit_rotation(&[DVec3::X], &[DVec3::Y]).is_none());
    }
}
