//! ba_linearize, ba_reduce_cameras and ba_reduce_points against their CPU twin (src/sfm/bundle/linearize.rs),
//! and the bundle adjustment on the GPU against the one on the CPU.
//!
//! Tolerances: the GPU assembles in f32 from f32 cameras and points, the
//! CPU in f64. Every word of an observation's camera-point block, and of a
//! camera's or point's sums, is within 2e-5 of the CPU value, relative to
//! the largest magnitude in that block (at least 1). The residuals are small against
//! the Jacobians, so this bounds the gradients at about 1e-6 rad absolute.
//! The solves compare results: final costs within 1% and camera rotations
//! within 1e-3 degrees, since each step is kept or not by the f64 cost.

use glam::{DMat3, DVec3};
use im360::scene::camera::Pose;
use im360::sfm::bundle::linearize::{self, Structure};
use im360::sfm::bundle::{self, Backend, BundleOptions, Loss, Observation, Problem};
use kernels_tests::{ctx, rng};
use rand::Rng;

/// Cameras in a room with noisy observations of random points, plus points
/// straight above and below a camera (the poles) and behind it (theta = +-pi).
fn problem(n_cams: usize, n_points: usize, seed: u64) -> Problem {
    let mut r = rng(seed);
    let cameras: Vec<Pose> = (0..n_cams)
        .map(|i| {
            let f = i as f64;
            Pose::from_center(DMat3::from_rotation_y(r.random_range(-3.1..3.1)), DVec3::new(f.cos() * 2.0, 0.1 * f.sin(), f.sin() * 2.0))
        })
        .collect();
    let mut points: Vec<DVec3> =
        (0..n_points).map(|_| DVec3::new(r.random_range(-5.0..5.0), r.random_range(-1.5..1.5), r.random_range(-5.0..5.0))).collect();
    if n_cams > 0 {
        let c = cameras[0].center();
        let back = cameras[0].rotation.transpose() * DVec3::new(0.0, 0.0, -1.0);
        points.extend([c + DVec3::Y * 1.3, c - DVec3::Y * 1.1, c + back * 3.0]);
    }
    let mut observations = vec![];
    for (j, x) in points.iter().enumerate() {
        for (i, c) in cameras.iter().enumerate() {
            if j < n_points && (i + j) % 3 == 2 {
                continue;
            }
            let noise = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)) * 0.01;
            observations.push(Observation::new(i, j, c.transform(*x).normalize() + noise));
        }
    }
    let mut fixed = vec![false; n_cams];
    if n_cams > 0 {
        fixed[0] = true;
    }
    Problem { cameras, fixed, points, observations }
}

fn close(g: &[f64], c: &[f64], what: &str) {
    let scale = c.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for (k, (a, b)) in g.iter().zip(c).enumerate() {
        assert!((a - b).abs() <= 2e-5 * scale, "{what} word {k}: gpu {a} cpu {b} (scale {scale})");
    }
}

#[test]
fn linearisation_matches_cpu() {
    let ctx = ctx();
    // 0 observations, 1 camera and a few, and sizes that are not multiples of 64.
    // A camera that sees nothing (no lanes of its own, zero sums), between
    // cameras whose runs are not multiples of RUN slots.
    let unseen = |mut p: Problem| {
        let last = p.cameras.len();
        p.cameras.push(p.cameras[0]);
        p.fixed.push(false);
        for o in p.observations.iter_mut().filter(|o| o.camera == last - 1) {
            o.camera = last;
        }
        p
    };
    let cases = [(1usize, 0usize), (2, 1), (3, 40), (7, 333), (5, 61)];
    for (k, &(cams, pts)) in cases.iter().enumerate() {
        let p = problem(cams, pts, 10 + k as u64);
        let p = if k == 4 { unseen(p) } else { p };
        let cams = p.cameras.len();
        let s = Structure::new(&p);
        for loss in [Loss::Squared, Loss::soft_l1_deg(0.3)] {
            let g = linearize::GpuProblem::new(&ctx, &p, &s).unwrap().linearize(&ctx, &p, loss).unwrap();
            let c = linearize::linearize_cpu(&p, &s, loss);
            assert_eq!(g.jcp.len(), p.observations.len());
            assert_eq!(g.cameras.len(), cams);
            assert_eq!(g.points.len(), p.points.len());
            for (i, (a, b)) in g.jcp.iter().zip(&c.jcp).enumerate() {
                close(a, b, &format!("{cams}x{pts} {loss:?} observation {i} camera-point block"));
            }
            for (i, (a, b)) in g.cameras.iter().zip(&c.cameras).enumerate() {
                close(a, b, &format!("{cams}x{pts} camera {i}"));
            }
            for (i, (a, b)) in g.points.iter().zip(&c.points).enumerate() {
                close(a, b, &format!("{cams}x{pts} point {i}"));
            }
            let (gc, cc) = (g.cost(), c.cost());
            assert!((gc - cc).abs() <= 1e-4 * cc.max(1e-6), "cost {gc} vs {cc}");
        }
    }
}

#[test]
fn linearisation_without_observations_is_zero() {
    let ctx = ctx();
    let mut p = problem(2, 0, 1);
    p.points.clear();
    p.observations.clear();
    let s = Structure::new(&p);
    let g = linearize::GpuProblem::new(&ctx, &p, &s).unwrap().linearize(&ctx, &p, Loss::Squared).unwrap();
    assert!(g.jcp.is_empty() && g.points.is_empty());
    assert_eq!(g.cameras.len(), 2);
    assert!(g.cameras.iter().all(|c| c.iter().all(|&v| v == 0.0)));
}

#[test]
fn gpu_bundle_adjustment_matches_cpu() {
    let ctx = ctx();
    let truth = problem(6, 200, 3);
    // Start from perturbed cameras and points.
    let mut start = truth.clone();
    let mut r = rng(4);
    for (i, c) in start.cameras.iter_mut().enumerate().skip(1) {
        let w = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)) * 0.02;
        *c = Pose::new(im360::linalg::exp_so3(w) * c.rotation, c.translation + w * (i as f64));
    }
    for x in start.points.iter_mut() {
        *x += DVec3::new(r.random_range(-0.1..0.1), r.random_range(-0.1..0.1), r.random_range(-0.1..0.1));
    }
    for loss in [Loss::Squared, Loss::soft_l1_deg(1.0)] {
        let o = BundleOptions { loss, ..Default::default() };
        let (mut g, mut c) = (start.clone(), start.clone());
        let sg = bundle::solve(&mut g, &o, Backend::Gpu(&ctx)).unwrap();
        let sc = bundle::solve(&mut c, &o, Backend::Cpu).unwrap();
        // The noisy observations' optimum is below the cost of the truth.
        assert!(sg.final_cost <= truth.cost(loss), "{sg:?} vs truth {}", truth.cost(loss));
        assert!(sg.final_cost < 0.2 * sg.initial_cost, "{sg:?}");
        assert!((sg.final_cost - sc.final_cost).abs() <= 0.01 * sc.final_cost, "gpu {sg:?} cpu {sc:?}");
        for i in 0..6 {
            let d = g.cameras[i].rotation_angle_to(&c.cameras[i]).to_degrees();
            assert!(d < 1e-3, "{loss:?} camera {i}: {d} degrees apart");
        }
    }
}
