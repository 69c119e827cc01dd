//! Pose accuracy against `gt.json`.
//!
//! * Pairwise relative-pose AUC at 1/3/5/10 degrees, as in the COLMAP
//!   benchmark: the error of a pair is max(rotation error, angle between the
//!   relative translation directions); a pair with an unregistered image
//!   counts as 180 degrees. Invariant to the model's similarity frame.
//! * Median absolute rotation and position errors after a similarity
//!   alignment (Horn) of the registered camera centres onto the truth.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use super::median;
use crate::scene::camera::{relative, Pose};
use glam::{DMat3, DQuat, DVec3};
use serde::Serialize;
use std::collections::HashMap;

pub const THRESHOLDS: [f64; 4] = [1.0, 3.0, 5.0, 10.0];

#[derive(Clone, Debug, Serialize)]
pub struct PoseReport {
    pub registered: usize,
    pub total: usize,
    pub pairs: usize,
    /// Percentages at `THRESHOLDS`.
    pub auc: [f64; 4],
    /// The same over the pairs whose images are both registered: how good
    /// the model is where it exists (`auc` also charges what is missing).
    pub auc_registered: [f64; 4],
    /// Pairs within 5 degrees, among the registered pairs.
    pub registered_pairs_within_5deg: usize,
    pub registered_pairs: usize,
    pub median_pair_error_deg: f64,
    /// After similarity alignment; `None` with fewer than 3 registered images.
    pub median_rotation_error_deg: Option<f64>,
    /// In ground-truth units (metres for synthetic scenes).
    pub median_position_error: Option<f64>,
}

fn angle_deg(a: DVec3, b: DVec3) -> f64 {
    let (na, nb) = (a.length(), b.length());
    if na == 0.0 || nb == 0.0 {
        return if na == nb { 0.0 } else { 180.0 };
    }
    a.cross(b).length().atan2(a.dot(b)).to_degrees()
}

/// max(rotation error, translation direction error) of pair (i, j), in degrees.
pub fn pair_error(gi: &Pose, gj: &Pose, ei: &Pose, ej: &Pose) -> f64 {
    let g = relative(gi, gj);
    let e = relative(ei, ej);
    g.rotation_angle_to(&e).to_degrees().max(angle_deg(g.translation, e.translation))
}

/// The COLMAP benchmark's AUC (percent): trapezoids over sorted errors with
/// (0, 0) prepended, cut at the threshold, divided by it.
pub fn auc(errors: &[f64], thresholds: &[f64]) -> Vec<f64> {
    let mut e: Vec<f64> = errors.to_vec();
    e.sort_by(|a, b| a.total_cmp(b));
    let n = e.len();
    let mut xs = vec![0.0];
    xs.extend(&e);
    let mut rs = vec![0.0];
    rs.extend((1..=n).map(|i| i as f64 / n as f64));
    thresholds
        .iter()
        .map(|&t| {
            if n == 0 {
                return 0.0;
            }
            let last = xs.partition_point(|&x| x < t);
            let mut r: Vec<f64> = rs[..last].to_vec();
            r.push(rs[last - 1]);
            let mut x: Vec<f64> = xs[..last].to_vec();
            x.push(t);
            let area: f64 = (1..x.len()).map(|k| 0.5 * (r[k] + r[k - 1]) * (x[k] - x[k - 1])).sum();
            100.0 * area / t
        })
        .collect()
}

/// Eigenvector of the largest eigenvalue of a symmetric 4x4 matrix (Jacobi).
fn top_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4).flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| a[i][j] * a[i][j]).sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let best = (0..4).max_by(|&i, &j| a[i][i].total_cmp(&a[j][j])).unwrap();
    [v[0][best], v[1][best], v[2][best], v[3][best]]
}

/// Similarity `(s, R, t)` minimising `sum |s R x + t - y|^2` (Horn 1987).
pub fn align_similarity(x: &[DVec3], y: &[DVec3]) -> Option<(f64, DMat3, DVec3)> {
    if x.len() < 3 || x.len() != y.len() {
        return None;
    }
    let n = x.len() as f64;
    let cx = x.iter().sum::<DVec3>() / n;
    let cy = y.iter().sum::<DVec3>() / n;
    let mut s = [[0.0f64; 3]; 3];
    let (mut sx2, mut sy2) = (0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        let (a, b) = (*a - cx, *b - cy);
        sx2 += a.length_squared();
        sy2 += b.length_squared();
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += a[i] * b[j];
            }
        }
    }
    if sx2 < 1e-18 {
        return None;
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nmat = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let q = top_eigenvector(nmat);
    let r = DMat3::from_quat(DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize());
    // Symmetric scale: robust to which side is noisier.
    let scale = (sy2 / sx2).sqrt();
    let t = cy - scale * (r * cx);
    Some((scale, r, t))
}

/// Evaluate estimated poses (by image name) against the truth.
pub fn evaluate(gt: &[(String, Pose)], est: &HashMap<String, Pose>) -> PoseReport {
    let mut errors = Vec::new();
    let mut registered_errors = Vec::new();
    for (i, (ni, gi)) in gt.iter().enumerate() {
        for (nj, gj) in &gt[i + 1..] {
            let e = match (est.get(ni), est.get(nj)) {
                (Some(ei), Some(ej)) => {
                    let e = pair_error(gi, gj, ei, ej);
                    registered_errors.push(e);
                    e
                }
                _ => 180.0,
            };
            errors.push(e);
        }
    }
    let a = auc(&errors, &THRESHOLDS);
    let ar = auc(&registered_errors, &THRESHOLDS);
    let reg: Vec<(&Pose, &Pose)> = gt.iter().filter_map(|(n, g)| est.get(n).map(|e| (g, e))).collect();
    let centres_e: Vec<DVec3> = reg.iter().map(|(_, e)| e.center()).collect();
    let centres_g: Vec<DVec3> = reg.iter().map(|(g, _)| g.center()).collect();
    let (mut rot, mut pos) = (None, None);
    if let Some((s, r, t)) = align_similarity(&centres_e, &centres_g) {
        let re: Vec<f64> =
            reg.iter().map(|(g, e)| Pose::new(e.rotation * r.transpose(), DVec3::ZERO).rotation_angle_to(g).to_degrees()).collect();
        let pe: Vec<f64> = reg.iter().map(|(g, e)| (s * (r * e.center()) + t - g.center()).length()).collect();
        rot = Some(median(re));
        pos = Some(median(pe));
    }
    PoseReport {
        registered: reg.len(),
        total: gt.len(),
        pairs: errors.len(),
        auc: [a[0], a[1], a[2], a[3]],
        auc_registered: [ar[0], ar[1], ar[2], ar[3]],
        registered_pairs_within_5deg: registered_errors.iter().filter(|&&e| e <= 5.0).count(),
        registered_pairs: registered_errors.len(),
        median_pair_error_deg: if errors.is_empty() { f64::NAN } else { median(errors) },
        median_rotation_error_deg: rot,
        median_position_error: pos,
    }
}

/// Pair errors of one pair of rooms (both images registered), from the
/// rooms that `gt.json` names: where a multi-room model is right inside
/// rooms and wrong between them, this says which doorway failed.
#[derive(Clone, Debug, Serialize)]
pub struct RoomPairs {
    pub rooms: [String; 2],
    pub pairs: usize,
    /// Pairs with both images registered.
    pub registered_pairs: usize,
    pub within_5deg: usize,
    pub median_error_deg: Option<f64>,
}

/// `RoomPairs` for every pair of rooms (including a room with itself), in
/// name order; empty when no image names a room.
pub fn by_room_pair(gt: &[(String, Pose, Option<String>)], est: &HashMap<String, Pose>) -> Vec<RoomPairs> {
    let mut groups: std::collections::BTreeMap<[String; 2], (usize, Vec<f64>)> = Default::default();
    for (i, (ni, gi, ri)) in gt.iter().enumerate() {
        for (nj, gj, rj) in &gt[i + 1..] {
            let (Some(ri), Some(rj)) = (ri, rj) else { continue };
            let key = if ri <= rj { [ri.clone(), rj.clone()] } else { [rj.clone(), ri.clone()] };
            let g = groups.entry(key).or_default();
            g.0 += 1;
            if let (Some(ei), Some(ej)) = (est.get(ni), est.get(nj)) {
                g.1.push(pair_error(gi, gj, ei, ej));
            }
        }
    }
    groups
        .into_iter()
        .map(|(rooms, (pairs, errs))| RoomPairs {
            rooms,
            pairs,
            registered_pairs: errs.len(),
            within_5deg: errs.iter().filter(|&&e| e <= 5.0).count(),
            median_error_deg: (!errs.is_empty()).then(|| median(errs)),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn room_pairs_show_which_rooms_disagree() {
        let gt = random_poses(5, 3);
        let rooms = ["a", "a", "a", "b", "b"];
        let named: Vec<(String, Pose, Option<String>)> =
            gt.iter().zip(rooms).map(|((n, p), r)| (n.clone(), *p, Some(r.to_string()))).collect();
        // Room b turned by 30 degrees about the vertical as a whole: right inside, wrong against a.
        let turn = DMat3::from_rotation_y(30f64.to_radians());
        let est: HashMap<String, Pose> = gt
            .iter()
            .zip(rooms)
            .map(|((n, p), r)| (n.clone(), if r == "b" { similarity(p, 1.0, turn, DVec3::ZERO) } else { *p }))
            .collect();
        let rp = by_room_pair(&named, &est);
        let get = |a: &str, b: &str| rp.iter().find(|r| r.rooms == [a.to_string(), b.to_string()]).unwrap();
        assert_eq!((get("a", "a").pairs, get("a", "a").within_5deg), (3, 3));
        assert_eq!((get("b", "b").pairs, get("b", "b").within_5deg), (1, 1));
        assert_eq!((get("a", "b").pairs, get("a", "b").within_5deg), (6, 0));
        assert!(get("a", "b").median_error_deg.unwrap() > 20.0);
    }

    fn random_poses(n: usize, seed: u64) -> Vec<(String, Pose)> {
        let mut r = rand_pcg::Pcg64::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let axis = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize();
                let rot = DMat3::from_axis_angle(axis, r.random_range(0.0..3.0));
                let c = DVec3::new(r.random_range(-5.0..5.0), r.random_range(-1.6..-1.4), r.random_range(-5.0..5.0));
                (format!("im{i}"), Pose::from_center(rot, c))
            })
            .collect()
    }

    fn similarity(p: &Pose, s: f64, r: DMat3, t: DVec3) -> Pose {
        // World' = s R World + t: the camera centre moves, the rotation composes.
        Pose::from_center(p.rotation * r.transpose(), s * (r * p.center()) + t)
    }

    #[test]
    fn auc_follows_the_colmap_formula() {
        // Errors 0.5, 2 and 8 at threshold 10: recall steps 1/3, 2/3, 1.
        let a = auc(&[2.0, 0.5, 8.0], &[1.0, 10.0]);
        let want10 =
            (0.5 * (1.0 / 3.0) * 0.5 + 0.5 * (1.0 / 3.0 + 2.0 / 3.0) * 1.5 + 0.5 * (2.0 / 3.0 + 1.0) * 6.0 + 1.0 * 2.0) / 10.0 * 100.0;
        assert!((a[1] - want10).abs() < 1e-9, "{} vs {want10}", a[1]);
        let want1 = (0.5 * (1.0 / 3.0) * 0.5 + (1.0 / 3.0) * 0.5) / 1.0 * 100.0;
        assert!((a[0] - want1).abs() < 1e-9, "{} vs {want1}", a[0]);
        assert_eq!(auc(&[0.0; 5], &[1.0]), vec![100.0]);
        assert_eq!(auc(&[], &[1.0]), vec![0.0]);
    }

    #[test]
    fn truth_against_itself_in_another_frame_scores_100() {
        let gt = random_poses(12, 1);
        let r = DMat3::from_axis_angle(DVec3::new(0.3, 0.9, -0.2).normalize(), 1.1);
        let est: HashMap<String, Pose> = gt.iter().map(|(n, p)| (n.clone(), similarity(p, 3.7, r, DVec3::new(10.0, -2.0, 5.0)))).collect();
        let rep = evaluate(&gt, &est);
        assert_eq!((rep.registered, rep.total, rep.pairs), (12, 12, 66));
        for a in rep.auc {
            assert!((a - 100.0).abs() < 1e-6, "{:?}", rep.auc);
        }
        assert!(rep.median_rotation_error_deg.unwrap() < 1e-6);
        assert!(rep.median_position_error.unwrap() < 1e-6);
    }

    #[test]
    fn auc_drops_as_noise_grows_and_with_missing_images() {
        let gt = random_poses(15, 2);
        let mut r = rand_pcg::Pcg64::seed_from_u64(3);
        let mut last = [101.0; 4];
        for &sigma_deg in &[0.2f64, 1.0, 3.0] {
            let est: HashMap<String, Pose> = gt
                .iter()
                .map(|(n, p)| {
                    let axis = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize();
                    let noise = DMat3::from_axis_angle(axis, sigma_deg.to_radians() * r.random_range(0.5..1.5));
                    (n.clone(), Pose::from_center(noise * p.rotation, p.center() + DVec3::splat(0.02 * sigma_deg)))
                })
                .collect();
            let rep = evaluate(&gt, &est);
            assert!(rep.auc[3] < last[3] && rep.auc[1] <= last[1], "{sigma_deg}: {:?} after {:?}", rep.auc, last);
            assert!(rep.auc[3] < 100.0);
            last = rep.auc;
        }
        let mut est: HashMap<String, Pose> = gt.iter().cloned().collect();
        est.remove("im0");
        let rep = evaluate(&gt, &est);
        assert_eq!(rep.registered, 14);
        let missing = 14.0 / 105.0;
        assert!((rep.auc[2] - 100.0 * (1.0 - missing)).abs() < 1e-6, "{:?}", rep.auc);
        // Over the registered pairs only, the missing image costs nothing.
        assert_eq!(rep.registered_pairs, 91);
        assert_eq!(rep.registered_pairs_within_5deg, 91);
        assert!((rep.auc_registered[2] - 100.0).abs() < 1e-6, "{:?}", rep.auc_registered);
    }
}
