//! p3p_score against its CPU twin (src/sfm/absolute_pose.rs), and the
//! absolute-pose RANSAC on the GPU against the one on the CPU.
//!
//! Tolerances: the kernel forms `1 - cos` in f32, whose resolution near 1
//! is 6e-8 (4e-4 of a 1-degree threshold's cap); costs agree within 1e-3
//! relative plus 2e-7 per correspondence, and inlier counts within 1% of the correspondences (those
//! at the threshold may fall either way). RANSAC on either backend draws the
//! same samples, so the refined poses agree within 0.01 degrees.

use glam::{DMat3, DVec3};
use im360::scene::camera::Pose;
use im360::sfm::absolute_pose::{self, AbsoluteOptions, GpuCorrespondences};
use im360::sfm::ransac::Backend;
use kernels_tests::{ctx, rng};
use rand::Rng;

/// Points around a camera (some straight up and down, some behind it at the
/// ERP seam), their bearings with noise, a third of them outliers.
fn problem(n: usize, seed: u64) -> (Pose, Vec<DVec3>, Vec<DVec3>) {
    let mut r = rng(seed);
    let truth = Pose::from_center(DMat3::from_rotation_y(r.random_range(-3.0..3.0)), DVec3::new(0.3, -0.1, 0.8));
    let mut x: Vec<DVec3> =
        (0..n).map(|_| DVec3::new(r.random_range(-5.0..5.0), r.random_range(-2.0..2.0), r.random_range(-5.0..5.0))).collect();
    let c = truth.center();
    let back = truth.rotation.transpose() * DVec3::NEG_Z;
    for (k, extra) in [c + DVec3::Y * 1.2, c - DVec3::Y * 1.5, c + back * 2.0].into_iter().enumerate() {
        if k < x.len() {
            x[k] = extra;
        }
    }
    let u = x
        .iter()
        .enumerate()
        .map(|(k, p)| {
            if k % 3 == 2 {
                DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize()
            } else {
                let noise = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)) * 0.003;
                (truth.transform(*p).normalize() + noise).normalize()
            }
        })
        .collect();
    (truth, u, x)
}

#[test]
fn scores_match_cpu() {
    let ctx = ctx();
    let cos_th = 1f64.to_radians().cos();
    // 4500 spans three uniform blocks (SCORE_CHUNK = 2048), so the carried sums are tested.
    const _: () = assert!(absolute_pose::SCORE_CHUNK < 4500 && 4500 < 3 * absolute_pose::SCORE_CHUNK);
    for (k, &n) in [0usize, 1, 63, 64, 65, 1000, 4500].iter().enumerate() {
        let (truth, u, x) = problem(n, 30 + k as u64);
        let mut r = rng(90 + k as u64);
        // The truth, perturbed poses and random ones. Each invocation scores 8, so
        // counts that leave slots empty: 70, 1, 9, and 515 (more than one workgroup).
        let count = [70, 1, 70, 515, 70, 9, 70][k];
        let poses: Vec<Pose> = (0..count)
            .map(|i| {
                let w = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0));
                let s = if i == 0 { 0.0 } else { 0.002 * i as f64 };
                Pose::new(im360::linalg::exp_so3(w * s) * truth.rotation, truth.translation + w * s)
            })
            .collect();
        let g = GpuCorrespondences::new(&ctx, &u, &x).unwrap().score(&ctx, &poses, cos_th).unwrap();
        let c = absolute_pose::score_cpu(&u, &x, &poses, cos_th);
        assert_eq!(g.len(), poses.len());
        for (h, (a, b)) in g.iter().zip(&c).enumerate() {
            assert!((a.cost as f64 - b.0).abs() <= 1e-3 * b.0 + 2e-7 * n as f64, "n={n} pose {h}: cost {} vs {}", a.cost, b.0);
            assert!((a.inliers as i64 - b.1 as i64).unsigned_abs() as usize <= n / 100 + 1, "n={n} pose {h}: {} vs {}", a.inliers, b.1);
        }
        if n >= 64 {
            // The true pose has the inliers: two thirds of the correspondences.
            assert!(g[0].inliers as usize >= n * 6 / 10, "n={n}: {}", g[0].inliers);
        }
    }
    assert!(GpuCorrespondences::new(&ctx, &[], &[]).unwrap().score(&ctx, &[], cos_th).unwrap().is_empty());
}

#[test]
fn gpu_ransac_matches_cpu() {
    let ctx = ctx();
    let (truth, u, x) = problem(400, 7);
    let o = AbsoluteOptions::default();
    let g = absolute_pose::estimate(&u, &x, &o, Backend::Gpu(&ctx)).unwrap().expect("registered on the GPU");
    let c = absolute_pose::estimate(&u, &x, &o, Backend::Cpu).unwrap().expect("registered on the CPU");
    assert!(g.pose.rotation_angle_to(&c.pose).to_degrees() < 0.01);
    assert!(g.pose.rotation_angle_to(&truth).to_degrees() < 0.2);
    assert!((g.num_inliers as i64 - c.num_inliers as i64).abs() <= 4);
    // Too few correspondences: no pose, no error.
    assert!(absolute_pose::estimate(&u[..5], &x[..5], &o, Backend::Gpu(&ctx)).unwrap().is_none());
}
