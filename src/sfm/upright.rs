//! Relative pose of two levelled panoramas. A tripod or a camera that
//! levels its output leaves only a turn about the vertical between two
//! panoramas, so the pose has three degrees of freedom (yaw, and the
//! direction of the translation) instead of five. For each yaw on a grid
//! the epipolar constraint is linear in the translation, and two
//! correspondences fix it; an exhaustive scan over yaw with two-point
//! samples needs far fewer inliers than the 8-point RANSAC of `ransac`:
//! on `apartment`, the long corridor pair whose true matches are 10 of 29
//! and the doorway pair whose inliers all lie near one door frame (8-point
//! RANSAC returns a pose tilted by 67 degrees) are found this way.
//!
//! The scan keeps every distinct peak over yaw, not only the best one: in a
//! symmetric room the true pose and its mirror image have similar sparse
//! support, and the caller decides between them with dense matching and
//! loops of pairs.

use super::essential::count_in_front;
use crate::random::pcg_hash;
use crate::scene::camera::epipolar::sin2_error;
use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

#[derive(Clone, Debug)]
pub struct UprightOptions {
    /// Inlier threshold on the angular epipolar error, degrees.
    pub threshold_deg: f64,
    /// Yaw grid step, degrees (peaks are then refined off the grid).
    pub yaw_step_deg: f64,
    /// Two-point translation samples per yaw.
    pub samples: u32,
    /// Fewest inliers of a peak.
    pub min_inliers: usize,
    /// Peaks closer than this in yaw are one peak, degrees.
    pub separation_deg: f64,
    /// A peak needs at least this fraction of the best peak's inliers.
    pub min_fraction: f64,
    /// At most this many peaks, best first.
    pub max_peaks: usize,
    pub seed: u32,
}

impl Default for UprightOptions {
    fn default() -> Self {
        Self {
            threshold_deg: 0.5,
            yaw_step_deg: 1.0,
            samples: 256,
            min_inliers: 10,
            separation_deg: 10.0,
            min_fraction: 0.6,
            max_peaks: 3,
            seed: 0,
        }
    }
}

/// One peak of the scan: an upright `cam2_from_cam1` with unit translation.
#[derive(Clone, Debug)]
pub struct UprightPose {
    pub pose: Pose,
    pub yaw_deg: f64,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
}

fn rotation(yaw_deg: f64) -> DMat3 {
    DMat3::from_rotation_y(yaw_deg.to_radians())
}

/// Best translation at one yaw: `(inliers, t)`. A two-point sample fixes
/// `t` as the common line of the two epipolar planes `R u1 x u2`.
fn best_translation(rot: &DMat3, u1: &[DVec3], u2: &[DVec3], th2: f64, o: &UprightOptions, salt: u32) -> (usize, DVec3) {
    let n = u1.len() as u32;
    let normals: Vec<DVec3> = u1.iter().zip(u2).map(|(a, b)| (*rot * *a).cross(*b)).collect();
    let mut best = (0usize, DVec3::X);
    for s in 0..o.samples {
        let h = pcg_hash(o.seed ^ pcg_hash(salt.wrapping_mul(0x9E37_79B9) ^ s));
        let i = h % n;
        let j = (i + 1 + pcg_hash(h) % (n - 1)) % n;
        let t = normals[i as usize].cross(normals[j as usize]);
        // Parallel planes: a zero-parallax match, or two on one epipolar plane.
        if t.length_squared() < 1e-18 {
            continue;
        }
        let pose = Pose::new(*rot, t.normalize());
        let e = crate::scene::camera::epipolar::essential(&pose);
        let c = u1.iter().zip(u2).filter(|(a, b)| sin2_error(&e, **a, **b) < th2).count();
        if c > best.0 {
            best = (c, pose.translation);
        }
    }
    best
}

/// Refine a peak: least-squares translation on its inliers, then the
/// five-parameter refinement, then the sign of `t` by cheirality.
fn refine(rot: DMat3, t: DVec3, u1: &[DVec3], u2: &[DVec3], th2: f64, threshold_deg: f64) -> Pose {
    let mut pose = Pose::new(rot, t);
    for _ in 0..2 {
        let mask = crate::scene::camera::epipolar::inliers(&pose, u1, u2, 4.0 * th2);
        let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&mask).filter(|(_, m)| **m).map(|((a, b), _)| (*a, *b)).unzip();
        if a.len() < 5 {
            break;
        }
        pose = super::relative_pose::refine(&pose, &a, &b, threshold_deg);
    }
    let mask = crate::scene::camera::epipolar::inliers(&pose, u1, u2, th2);
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&mask).filter(|(_, m)| **m).map(|((a, b), _)| (*a, *b)).unzip();
    let flipped = Pose::new(pose.rotation, -pose.translation);
    if count_in_front(&flipped, &a, &b) > count_in_front(&pose, &a, &b) {
        flipped
    } else {
        pose
    }
}

/// Yaw (radians) of the turn about the vertical nearest to `r`.
pub fn yaw_of(r: &DMat3) -> f64 {
    (r.z_axis.x - r.x_axis.z).atan2(r.x_axis.x + r.z_axis.z)
}

/// Least-squares translation for a fixed rotation: the direction most
/// nearly in every epipolar plane `R u1 x u2`, signed like `hint`; and
/// the robust cost (squared sines truncated at `cap`) of the pose it makes.
fn translation_for(rot: &DMat3, u1: &[DVec3], u2: &[DVec3], hint: DVec3, cap: f64) -> (f64, DVec3) {
    let mut m = [[0.0; 3]; 3];
    for (a, b) in u1.iter().zip(u2) {
        // Unnormalised: a match with little parallax has an epipolar plane
        // that noise sets, and it should weigh little. (Normalised planes
        // let the yaw run to the end of its window on the bedroom doorway
        // pair; normalising only below 2 degrees of parallax, with two
        // Cauchy reweightings, lowered apartment's AUC@5 from 84 to 78.)
        let n = (*rot * *a).cross(*b).to_array();
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += n[i] * n[j];
            }
        }
    }
    let (_, vecs) = crate::linalg::sym_eigen(&m);
    let mut t = DVec3::from_array(vecs[0]);
    if t.dot(hint) < 0.0 {
        t = -t;
    }
    let e = crate::scene::camera::epipolar::essential(&Pose::new(*rot, t));
    (u1.iter().zip(u2).map(|(a, b)| sin2_error(&e, *a, *b).min(cap)).sum(), t)
}

/// The best upright pose with a yaw within `half_width_deg` of
/// `yaw_centre` (radians), fitted to all of `u1 <-> u2` rather than to the
/// inliers of a free pose: the yaw grid (0.25 degrees) with two-point
/// translations as in `estimate`, then a finer yaw search with the
/// least-squares translation of the inliers. For levelled panoramas, where
/// the tilt is known to be zero and a free five-parameter fit to matches in
/// one doorway is not (on `apartment` the bedroom doorway pair came out
/// tilted by 3.8 to 8.6 degrees, nearly all of its error). Returns the pose
/// and its inliers; `None` with fewer than `min_inliers`.
pub fn fit_levelled(u1: &[DVec3], u2: &[DVec3], yaw_centre: f64, half_width_deg: f64, o: &UprightOptions) -> Option<(Pose, Vec<bool>)> {
    if u1.len() < o.min_inliers.max(2) || u1.len() != u2.len() {
        return None;
    }
    let th2 = crate::scene::camera::epipolar::sin2_threshold(o.threshold_deg);
    let step = 0.25f64.to_radians();
    let n = (half_width_deg.to_radians() / step).ceil() as i64;
    // The grid scan scores at most `SCAN_MATCHES` matches (an even stride);
    // the polish below uses them all.
    const SCAN_MATCHES: usize = 400;
    let stride = u1.len().div_ceil(SCAN_MATCHES);
    let (s1, s2): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).step_by(stride).map(|(a, b)| (*a, *b)).unzip();
    let (mut best_count, mut best_yaw, mut best_t) = (0usize, yaw_centre, DVec3::X);
    for k in -n..=n {
        let yaw = yaw_centre + k as f64 * step;
        let (c, t) = best_translation(&DMat3::from_rotation_y(yaw), &s1, &s2, th2, o, (k + n) as u32);
        if c > best_count {
            (best_count, best_yaw, best_t) = (c, yaw, t);
        }
    }
    if best_count * stride < o.min_inliers {
        return None;
    }
    let cap = 4.0 * th2;
    let mut pose = Pose::new(DMat3::from_rotation_y(best_yaw), best_t);
    for (span, fine) in [(step, 0.01f64.to_radians()), (0.01f64.to_radians(), 0.001f64.to_radians())] {
        let mask = crate::scene::camera::epipolar::inliers(&pose, u1, u2, cap);
        let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&mask).filter(|(_, k)| **k).map(|((a, b), _)| (*a, *b)).unzip();
        let centre = yaw_of(&pose.rotation);
        let m = (span / fine).round() as i64;
        let mut best = (f64::INFINITY, pose);
        for k in -m..=m {
            let rot = DMat3::from_rotation_y(centre + k as f64 * fine);
            let (c, t) = translation_for(&rot, &a, &b, pose.translation, cap);
            if c < best.0 {
                best = (c, Pose::new(rot, t));
            }
        }
        pose = best.1;
    }
    // Cheirality picks the sign of the baseline.
    let mask = crate::scene::camera::epipolar::inliers(&pose, u1, u2, th2);
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&mask).filter(|(_, k)| **k).map(|((a, b), _)| (*a, *b)).unzip();
    let flipped = Pose::new(pose.rotation, -pose.translation);
    if count_in_front(&flipped, &a, &b) > count_in_front(&pose, &a, &b) {
        pose = flipped;
    }
    let inliers = crate::scene::camera::epipolar::inliers(&pose, u1, u2, th2);
    (inliers.iter().filter(|k| **k).count() >= o.min_inliers).then_some((pose, inliers))
}

/// The distinct upright poses the correspondences support, best first;
/// empty when none has `min_inliers`. Deterministic for a seed.
pub fn estimate(u1: &[DVec3], u2: &[DVec3], o: &UprightOptions) -> Vec<UprightPose> {
    if u1.len() < o.min_inliers.max(2) || u1.len() != u2.len() {
        return vec![];
    }
    let th2 = crate::scene::camera::epipolar::sin2_threshold(o.threshold_deg);
    let steps = (360.0 / o.yaw_step_deg).round().max(1.0) as usize;
    let scan: Vec<(usize, DVec3)> =
        (0..steps).map(|k| best_translation(&rotation(k as f64 * o.yaw_step_deg), u1, u2, th2, o, k as u32)).collect();
    // Peaks: grid maxima, best first, at least `separation_deg` apart.
    let mut order: Vec<usize> = (0..steps).collect();
    order.sort_by(|&a, &b| scan[b].0.cmp(&scan[a].0).then(a.cmp(&b)));
    let mut peaks: Vec<UprightPose> = vec![];
    let sep = (o.separation_deg / o.yaw_step_deg).round() as usize;
    let mut taken: Vec<usize> = vec![];
    for k in order {
        let count = scan[k].0;
        let best = peaks.first().map_or(count, |p| p.num_inliers);
        if count < o.min_inliers || (count as f64) < o.min_fraction * best as f64 || peaks.len() >= o.max_peaks {
            break;
        }
        let near = |j: &usize| {
            let d = k.abs_diff(*j);
            d.min(steps - d) < sep
        };
        if taken.iter().any(near) {
            continue;
        }
        taken.push(k);
        let yaw = k as f64 * o.yaw_step_deg;
        let pose = refine(rotation(yaw), scan[k].1, u1, u2, th2, o.threshold_deg);
        let inliers = crate::scene::camera::epipolar::inliers(&pose, u1, u2, th2);
        let num_inliers = inliers.iter().filter(|x| **x).count();
        if num_inliers >= o.min_inliers {
            peaks.push(UprightPose { pose, yaw_deg: yaw, inliers, num_inliers });
        }
    }
    peaks.sort_by_key(|p| std::cmp::Reverse(p.num_inliers));
    peaks
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points in a box room seen from two upright panoramas; `outliers`
    /// random pairs appended.
    fn scene(yaw: f64, t_world: DVec3, n: usize, outliers: usize, seed: u32) -> (Pose, Vec<DVec3>, Vec<DVec3>) {
        let rel = Pose::new(DMat3::from_rotation_y(yaw), -(DMat3::from_rotation_y(yaw) * t_world));
        let r = |k: u32| (pcg_hash(seed ^ pcg_hash(k)) as f64 / u32::MAX as f64) * 2.0 - 1.0;
        let (mut u1, mut u2) = (vec![], vec![]);
        for i in 0..n as u32 {
            let p = DVec3::new(3.0 * r(6 * i), 1.2 * r(6 * i + 1), 3.0 * r(6 * i + 2));
            let p = p + p.normalize() * 1.0;
            u1.push(p.normalize());
            u2.push(rel.transform(p).normalize());
        }
        for i in 0..outliers as u32 {
            let k = 1000 + 6 * i;
            u1.push(DVec3::new(r(k), r(k + 1), r(k + 2)).normalize());
            u2.push(DVec3::new(r(k + 3), r(k + 4), r(k + 5)).normalize());
        }
        (Pose::new(rel.rotation, rel.translation.normalize()), u1, u2)
    }

    #[test]
    fn recovers_an_upright_pose_from_a_third_inliers() {
        for (seed, yaw) in [(1u32, 2.4f64), (2, -0.7), (3, 3.1)] {
            let (truth, u1, u2) = scene(yaw, DVec3::new(1.5, 0.0, -0.8), 12, 24, seed);
            let peaks = estimate(&u1, &u2, &UprightOptions::default());
            assert!(!peaks.is_empty(), "seed {seed}: no peak");
            let p = &peaks[0];
            assert!(p.pose.relative_pose_difference_deg(&truth) < 1.0, "seed {seed}: {:?} vs {:?}", p.pose, truth);
            assert!(p.inliers[..12].iter().all(|x| *x), "seed {seed}: a true match is an outlier");
            assert!(p.num_inliers <= 14, "seed {seed}: {} inliers", p.num_inliers);
        }
    }

    #[test]
    fn is_deterministic_and_refuses_too_few_matches() {
        let (_, u1, u2) = scene(1.0, DVec3::new(0.5, 0.0, 1.0), 20, 10, 7);
        let a = estimate(&u1, &u2, &UprightOptions::default());
        let b = estimate(&u1, &u2, &UprightOptions::default());
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.pose, y.pose);
        }
        assert!(estimate(&u1[..5], &u2[..5], &UprightOptions::default()).is_empty());
        assert!(estimate(&[], &[], &UprightOptions::default()).is_empty());
    }

    #[test]
    fn a_levelled_fit_has_no_tilt_and_finds_the_yaw() {
        let (truth, u1, u2) = scene(2.0, DVec3::new(1.2, 0.0, 0.5), 60, 30, 5);
        let o = UprightOptions::default();
        // Start 3 degrees off in yaw, search +-5.
        let (p, inliers) = fit_levelled(&u1, &u2, 2.0 + 3f64.to_radians(), 5.0, &o).expect("levelled fit");
        assert!(p.tilt() < 1e-12);
        // The polish's least squares run over matches within twice the
        // threshold, where a stray match or two may pull a little.
        assert!(p.relative_pose_difference_deg(&truth) < 0.1, "{}", p.relative_pose_difference_deg(&truth));
        assert!(inliers[..60].iter().filter(|k| **k).count() >= 58);
        assert!((yaw_of(&truth.rotation) - 2.0).abs() < 1e-12);
        // Outside the window there is no such pose.
        assert!(fit_levelled(&u1, &u2, 2.0 + 40f64.to_radians(), 5.0, &o).is_none_or(|(q, _)| q.relative_pose_difference_deg(&truth) > 5.0));
        assert!(fit_levelled(&u1[..5], &u2[..5], 2.0, 5.0, &o).is_none());
    }

    #[test]
    fn random_matches_give_no_peak() {
        let (_, u1, u2) = scene(0.0, DVec3::X, 0, 60, 11);
        assert!(estimate(&u1, &u2, &UprightOptions::default()).is_empty());
    }
}
