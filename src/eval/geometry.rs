//! Surface accuracy between a reconstructed mesh and the ground truth:
//! area-weighted point samples on each, nearest-point distances through the
//! other's BVH, then accuracy (pred -> gt), completeness (gt -> pred), the
//! chamfer distance (their mean) and precision, recall and F-score at a
//! threshold (5 cm by default), and the share of the surface that lies
//! outside the truth's bounding box: surface where the home has none.

use crate::scene::bvh::Bvh;
use crate::scene::Mesh;
use crate::scene::Tri;
use glam::Vec3;
use rand::{Rng, SeedableRng};
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct GeometryReport {
    pub samples: usize,
    pub threshold: f32,
    pub accuracy: f32,
    pub completeness: f32,
    pub chamfer: f32,
    pub precision: f32,
    pub recall: f32,
    pub fscore: f32,
    /// Share of the mesh's area outside the truth's bounding box grown by
    /// the threshold.
    pub outside: f32,
}

/// `n` points uniformly distributed over the mesh's area (seeded).
pub fn sample_points(m: &Mesh, n: usize, seed: u64) -> Vec<Vec3> {
    let tris: Vec<[Vec3; 3]> = m.triangles().collect();
    let mut cdf = Vec::with_capacity(tris.len());
    let mut acc = 0.0f64;
    for [a, b, c] in &tris {
        acc += 0.5 * (*b - *a).cross(*c - *a).length() as f64;
        cdf.push(acc);
    }
    if tris.is_empty() || acc <= 0.0 {
        return vec![];
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let u = rng.random_range(0.0..acc);
            let k = cdf.partition_point(|&c| c <= u).min(tris.len() - 1);
            let [a, b, c] = tris[k];
            let (mut r1, mut r2) = (rng.random::<f32>(), rng.random::<f32>());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            a + (b - a) * r1 + (c - a) * r2
        })
        .collect()
}

fn bvh_of(m: &Mesh) -> Bvh {
    Bvh::build(&m.triangles().map(|v| Tri { v, material: 0 }).collect::<Vec<_>>())
}

pub fn evaluate(pred: &Mesh, gt: &Mesh, samples: usize, threshold: f32, seed: u64) -> GeometryReport {
    let (bp, bg) = (bvh_of(pred), bvh_of(gt));
    let sp = sample_points(pred, samples, seed);
    let sg = sample_points(gt, samples, seed + 1);
    let dp: Vec<f32> = sp.iter().map(|p| bg.nearest(*p)).collect();
    let dg: Vec<f32> = sg.iter().map(|p| bp.nearest(*p)).collect();
    let mean = |v: &[f32]| {
        if v.is_empty() {
            f32::INFINITY
        } else {
            (v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64) as f32
        }
    };
    let frac = |v: &[f32]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().filter(|&&d| d < threshold).count() as f32 / v.len() as f32
        }
    };
    let (accuracy, completeness) = (mean(&dp), mean(&dg));
    let (precision, recall) = (frac(&dp), frac(&dg));
    let fscore = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    let outside = outside_share(&sp, gt, threshold);
    GeometryReport {
        samples,
        threshold,
        accuracy,
        completeness,
        chamfer: 0.5 * (accuracy + completeness),
        precision,
        recall,
        fscore,
        outside,
    }
}

/// Share of `points` outside `gt`'s bounding box grown by `margin`.
fn outside_share(points: &[Vec3], gt: &Mesh, margin: f32) -> f32 {
    if points.is_empty() || gt.vertices.is_empty() {
        return 0.0;
    }
    let lo = gt.vertices.iter().fold(Vec3::INFINITY, |a, v| a.min(*v)) - margin;
    let hi = gt.vertices.iter().fold(Vec3::NEG_INFINITY, |a, v| a.max(*v)) + margin;
    let out = points.iter().filter(|p| p.cmplt(lo).any() || p.cmpgt(hi).any()).count();
    out as f32 / points.len() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(offset: f32, size: f32) -> Mesh {
        let p = |x: f32, z: f32| Vec3::new(x, offset, z);
        Mesh::from_triangles([[p(0.0, 0.0), p(size, 0.0), p(size, size)], [p(0.0, 0.0), p(size, size), p(0.0, size)]])
    }

    #[test]
    fn identical_meshes_score_perfectly() {
        let m = plane(0.0, 2.0);
        let r = evaluate(&m, &m, 5000, 0.05, 1);
        assert!(r.chamfer < 1e-5 && r.fscore == 1.0, "{r:?}");
    }

    #[test]
    fn a_shifted_plane_has_the_shift_as_chamfer() {
        let r = evaluate(&plane(0.03, 2.0), &plane(0.0, 2.0), 5000, 0.05, 2);
        assert!((r.chamfer - 0.03).abs() < 1e-3, "{r:?}");
        assert_eq!(r.fscore, 1.0);
        let r = evaluate(&plane(0.08, 2.0), &plane(0.0, 2.0), 5000, 0.05, 3);
        assert_eq!(r.fscore, 0.0);
        // Half the truth missing: recall near 0.5, precision 1.
        let r = evaluate(&plane(0.0, 1.0), &plane(0.0, 2.0).clone(), 20000, 0.05, 4);
        assert!(r.precision > 0.99 && (r.recall - 0.27).abs() < 0.03, "{r:?}");
        assert_eq!(r.outside, 0.0);
    }

    #[test]
    fn surface_beyond_the_truths_box_counts_as_outside() {
        // The truth spans x, z in [0, 1]; a plane of [0, 2] has three quarters
        // of its area beyond that box (and its margin of 5 cm).
        let r = evaluate(&plane(0.0, 2.0), &plane(0.0, 1.0), 20000, 0.05, 5);
        assert!((r.outside - (1.0 - 1.05 * 1.05 / 4.0)).abs() < 0.02, "{r:?}");
        assert_eq!(evaluate(&plane(0.0, 1.0), &plane(0.0, 1.0), 1000, 0.05, 6).outside, 0.0);
    }
}
