//! ransac_essential against its CPU reference (src/sfm/ransac.rs).
//!
//! Both draw the same minimal samples (bit-identical hashes), so they are
//! compared hypothesis by hypothesis. The kernel solves in f32 and the
//! reference in f64, so tolerances depend on the sample:
//! * all-inlier samples (well conditioned): E equal up to sign within 2e-3
//!   (Frobenius, unit-norm E) and inlier counts within 2% of n;
//! * every sample: the validity flag agrees for at least 99% of them.
//!
//! Both solve the 8x9 system the same way (modified Gram-Schmidt on the
//! rows, see `null_vector` in src/sfm/ransac.rs).
//!
//! The whole estimator (GPU scoring + host local optimisation) must give the
//! same pose as the all-CPU run within 0.05 degrees.

use glam::{DMat3, DVec3};
use im360::scene::camera::Pose;
use im360::sfm::ransac::{self, Backend, Problem, RansacOptions};
use kernels_tests::{ctx, rng};
use rand::Rng;

/// `n` correspondences between two panoramas, the first `outliers` of them
/// wrong, with bearings all over the sphere (including near the poles and
/// across the seam, where bearings have z < 0 and x ~ 0).
fn problem(n: usize, outliers: usize, seed: u64) -> (Pose, Problem) {
    let mut r = rng(seed);
    let rel = Pose::from_center(DMat3::from_rotation_y(0.7) * DMat3::from_rotation_z(0.04), DVec3::new(-1.1, 0.2, 0.8));
    let (mut u1, mut u2) = (vec![], vec![]);
    while u1.len() < n {
        let x = DVec3::new(r.random_range(-4.0..4.0), r.random_range(-1.5..1.5), r.random_range(-4.0..4.0));
        if x.length() < 0.5 || rel.transform(x).length() < 0.5 {
            continue;
        }
        u1.push(x.normalize());
        u2.push(rel.transform(x).normalize());
    }
    // Poles and seam explicitly.
    if n >= 12 {
        u1[outliers] = DVec3::new(0.001, -1.0, 0.002).normalize();
        u2[outliers] = rel.transform(u1[outliers] * 2.0).normalize();
        u1[outliers + 1] = DVec3::new(-1e-4, 0.1, -1.0).normalize();
        u2[outliers + 1] = rel.transform(u1[outliers + 1] * 3.0).normalize();
    }
    for u in u2.iter_mut().take(outliers) {
        *u = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize();
    }
    (rel, Problem::new(u1, u2))
}

fn frob(m: DMat3) -> f64 {
    m.to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn ransac_essential_matches_cpu_hypothesis_by_hypothesis() {
    let ctx = ctx();
    let th2 = 0.5f64.to_radians().sin().powi(2);
    // 4500 correspondences span three uniform blocks (CHUNK = 2048): the sums carry across dispatches.
    const _: () = assert!(ransac::CHUNK < 4500 && 4500 < 3 * ransac::CHUNK);
    for &(n, outliers, count) in &[(8usize, 0usize, 37u32), (13, 3, 100), (200, 60, 1000), (1000, 400, 130), (4500, 900, 45)] {
        let (_, p) = problem(n, outliers, n as u64);
        let g = ransac::hypotheses_gpu(&ctx, &p, 42, 5, count, th2).unwrap();
        let c = ransac::hypotheses_cpu(&p, 42, 5, count, th2);
        assert_eq!(g.len(), count as usize);
        let agree = g.iter().zip(&c).filter(|(a, b)| a.valid == b.valid).count();
        assert!(agree as f64 >= 0.99 * count as f64, "n={n}: validity agrees on {agree}/{count}");
        let mut checked = 0;
        for (h, (a, b)) in g.iter().zip(&c).enumerate() {
            let idx = ransac::sample8(42, 5 + h as u32, n as u32);
            if a.valid == 0 || b.valid == 0 || idx.iter().any(|&i| (i as usize) < outliers) {
                continue;
            }
            let (ea, eb) = (a.essential(), b.essential());
            let d = frob(ea - eb).min(frob(ea + eb));
            assert!(d < 2e-3, "n={n} hypothesis {h}: |E_gpu - E_cpu| = {d}");
            let di = (a.inliers as i64 - b.inliers as i64).unsigned_abs() as f64;
            assert!(di <= (0.02 * n as f64).max(1.0), "n={n} hypothesis {h}: inliers {} vs {}", a.inliers, b.inliers);
            checked += 1;
        }
        assert!(checked > 0, "n={n}: no all-inlier sample was compared");
    }
}

#[test]
fn ransac_essential_is_independent_of_batching_and_rejects_bad_sizes() {
    let ctx = ctx();
    let th2 = 1e-4;
    let (_, p) = problem(70, 20, 3);
    let all = ransac::hypotheses_gpu(&ctx, &p, 9, 0, 200, th2).unwrap();
    let tail = ransac::hypotheses_gpu(&ctx, &p, 9, 100, 100, th2).unwrap();
    assert_eq!(&all[100..], &tail[..]);
    assert!(ransac::hypotheses_gpu(&ctx, &p, 9, 0, 0, th2).unwrap().is_empty());
    let (_, small) = problem(7, 0, 4);
    let err = ransac::hypotheses_gpu(&ctx, &small, 9, 0, 10, th2).unwrap_err().to_string();
    assert!(err.contains("at least 8"), "{err}");
}

#[test]
fn gpu_ransac_gives_the_cpu_pose() {
    let ctx = ctx();
    let (rel, p) = problem(300, 150, 11);
    let o = RansacOptions { batch: 1024, seed: 1, ..Default::default() };
    let g = ransac::estimate(Backend::Gpu(&ctx), &p, &o).unwrap().expect("gpu pose");
    let c = ransac::estimate(Backend::Cpu, &p, &o).unwrap().expect("cpu pose");
    assert!(g.pose.rotation_angle_to(&c.pose) < 0.05f64.to_radians());
    assert!(g.pose.translation.angle_between(c.pose.translation).to_degrees() < 0.05);
    assert!(g.pose.rotation_angle_to(&rel) < 1e-3);
    assert!((g.num_inliers as i64 - c.num_inliers as i64).abs() <= 1);
    assert!(g.num_inliers >= 150);
}
