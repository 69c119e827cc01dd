//! Matches against ground truth: consistency with the true relative pose
//! (angular epipolar error), and, where the capture has depth maps, the
//! distance to the true correspondence. The epipolar test cannot see an
//! error along the epipolar circle; the depth test can, which is what makes
//! it the honest check of a dense matcher that searches along that circle.

use crate::scene::camera::epipolar;
use crate::scene::camera::{Erp, Pose};
use crate::scene::matches::PixelMatch;
use serde::Serialize;

/// Epipolar consistency threshold of the protocol, degrees.
pub const CONSISTENT_DEG: f64 = 0.5;
/// A match is "true" within this angle of the correspondence that ground-truth depth gives.
pub const TRUE_DEG: f64 = 1.0;

pub struct PairTruth<'a> {
    pub erp: Erp,
    pub a: Pose,
    pub b: Pose,
    /// Distance along the ray per pixel of image a, at `erp`'s size.
    pub depth_a: Option<&'a [f32]>,
}

#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct MatchScore {
    pub raw: usize,
    pub consistent: usize,
    pub inlier_ratio: f64,
    /// Within `TRUE_DEG` of the true correspondence (null without depth).
    pub true_matches: Option<usize>,
}

impl PairTruth<'_> {
    pub fn score(&self, matches: &[PixelMatch]) -> MatchScore {
        let e = epipolar::essential(&self.b.compose(&self.a.inverse()));
        let mut s = MatchScore { raw: matches.len(), true_matches: self.depth_a.map(|_| 0), ..Default::default() };
        for m in matches {
            let ua = self.erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64);
            let ub = self.erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64);
            if epipolar::angular_error_deg(&e, ua, ub) < CONSISTENT_DEG {
                s.consistent += 1;
            }
            if let (Some(depth), Some(n)) = (self.depth_a, s.true_matches.as_mut()) {
                let c = (m.a[0].floor() as i64).clamp(0, self.erp.width as i64 - 1) as usize;
                let r = (m.a[1].floor() as i64).clamp(0, self.erp.height as i64 - 1) as usize;
                let d = depth[r * self.erp.width as usize + c] as f64;
                if d.is_finite() && d > 0.0 {
                    let world = self.a.inverse().transform(ua * d);
                    if self.b.transform(world).angle_between(ub).to_degrees() < TRUE_DEG {
                        *n += 1;
                    }
                }
            }
        }
        s.inlier_ratio = if s.raw > 0 { s.consistent as f64 / s.raw as f64 } else { 0.0 };
        s
    }
}

impl PairTruth<'_> {
    /// Error of an estimated `b_from_a` in degrees: max of the rotation
    /// error and the angle between translation directions (scale-free).
    pub fn pose_error_deg(&self, est: &Pose) -> f64 {
        let g = self.b.compose(&self.a.inverse());
        let t = g.translation.angle_between(est.translation).to_degrees();
        g.rotation_angle_to(est).to_degrees().max(if t.is_nan() { 180.0 } else { t })
    }
}

/// min / q1 / median / q3 / max of a list.
pub fn quartiles(v: &[f64]) -> [f64; 5] {
    if v.is_empty() {
        return [f64::NAN; 5];
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| {
        let x = p * (s.len() - 1) as f64;
        let (i, f) = (x.floor() as usize, x - x.floor());
        if i + 1 < s.len() {
            s[i] * (1.0 - f) + s[i + 1] * f
        } else {
            s[i]
        }
    };
    [s[0], q(0.25), q(0.5), q(0.75), s[s.len() - 1]]
}

/// Ground-truth covisibility of two panoramas from their depth maps: the
/// fraction of image a's pixels (every `step`-th row and column) whose
/// surface point is seen by b, i.e. b's depth in that direction agrees
/// within 5% (no occluder in front of it).
pub fn covisibility(erp: &Erp, a: &Pose, depth_a: &[f32], b: &Pose, depth_b: &[f32], step: u32) -> f64 {
    let (mut seen, mut total) = (0usize, 0usize);
    let a_inv = a.inverse();
    for r in (step / 2..erp.height).step_by(step as usize) {
        for c in (step / 2..erp.width).step_by(step as usize) {
            let d = depth_a[(r * erp.width + c) as usize] as f64;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            total += 1;
            let world = a_inv.transform(erp.pixel_center_bearing(c, r) * d);
            let in_b = b.transform(world);
            let (x, y) = erp.bearing_to_pixel(in_b);
            let (cb, rb) = ((x as u32).min(erp.width - 1), (y as u32).min(erp.height - 1));
            let db = depth_b[(rb * erp.width + cb) as usize] as f64;
            if db.is_finite() && (db - in_b.length()).abs() < 0.05 * in_b.length() {
                seen += 1;
            }
        }
    }
    if total == 0 {
        0.0
    } else {
        seen as f64 / total as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    #[test]
    fn scores_epipolar_and_true_matches() {
        let erp = Erp::new(64, 32);
        let a = Pose::IDENTITY;
        let b = Pose::from_center(DMat3::IDENTITY, DVec3::new(1.0, 0.0, 0.0));
        let depth = vec![2.0f32; 64 * 32];
        let ua = erp.pixel_center_bearing(20, 16);
        let (bx, by) = erp.bearing_to_pixel(b.transform(ua * 2.0));
        let good = PixelMatch { a: [20.5, 16.5], b: [bx as f32, by as f32], confidence: 1.0 };
        // Same epipolar circle (the equator), wrong depth: consistent but not true.
        let (cx, cy) = erp.bearing_to_pixel(b.transform(ua * 5.0));
        let along = PixelMatch { b: [cx as f32, cy as f32], ..good };
        let off = PixelMatch { b: [bx as f32, by as f32 - 4.0], ..good };
        let t = PairTruth { erp, a, b, depth_a: Some(&depth) };
        let s = t.score(&[good, along, off]);
        assert_eq!((s.raw, s.consistent, s.true_matches), (3, 2, Some(1)));
        assert!((s.inlier_ratio - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(quartiles(&[4.0, 1.0, 3.0, 2.0, 5.0]), [1.0, 2.0, 3.0, 4.0, 5.0]);
    }
}
