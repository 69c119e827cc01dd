//! Bundle adjustment on the sphere: cameras (`cam_from_world`) and points
//! refined together by Levenberg-Marquardt on the 2D angular residual in
//! the tangent plane of each observed bearing (the residual
//! `absolute_pose::refine` uses for one camera).
//!
//! One step: the GPU (`linearize`, `wgsl/ba_linearize.wgsl` and
//! `wgsl/ba_reduce_cameras.wgsl`, `wgsl/ba_reduce_points.wgsl`) assembles the residuals, Jacobians and
//! normal-equation blocks in f32; the host (`schur`) damps them, eliminates
//! the points (Schur complement), solves the reduced camera system with
//! faer (dense Cholesky) or block-Jacobi PCG when large, and
//! back-substitutes. A step is kept only if the cost, recomputed in f64 on
//! the host, goes down, so f32 assembly never makes the solution worse.
//! `Backend::Cpu` assembles in f64 instead: the reference the tests use.

pub mod linearize;
pub mod schur;

use crate::scene::camera::Pose;
use anyhow::Result;
use glam::{DMat3, DVec3};

/// The robust loss on the squared residual norm `q` (radians squared).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    Squared,
    /// `2 s^2 (sqrt(1 + q / s^2) - 1)`; `scale` in radians.
    SoftL1 {
        scale: f64,
    },
}

impl Loss {
    pub fn soft_l1_deg(scale_deg: f64) -> Self {
        Loss::SoftL1 { scale: scale_deg.to_radians() }
    }

    /// (cost, IRLS weight `d cost / d q`).
    pub fn evaluate(self, q: f64) -> (f64, f64) {
        match self {
            Loss::Squared => (q, 1.0),
            Loss::SoftL1 { scale } => {
                let s2 = scale * scale;
                let root = (1.0 + q / s2).sqrt();
                (2.0 * s2 * (root - 1.0), 1.0 / root)
            }
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct Observation {
    pub camera: usize,
    pub point: usize,
    /// Orthonormal basis of the tangent plane at the observed bearing.
    pub basis: (DVec3, DVec3),
}

impl Observation {
    pub fn new(camera: usize, point: usize, bearing: DVec3) -> Self {
        Self { camera, point, basis: super::absolute_pose::tangent_basis(bearing.normalize()) }
    }

    pub fn bearing(&self) -> DVec3 {
        self.basis.0.cross(self.basis.1)
    }
}

#[derive(Clone, Debug, Default)]
pub struct Problem {
    pub cameras: Vec<Pose>,
    /// Cameras held constant (at least one, to fix the frame; the scale is
    /// left to the damping).
    pub fixed: Vec<bool>,
    pub points: Vec<DVec3>,
    pub observations: Vec<Observation>,
}

impl Problem {
    pub fn residual(&self, o: &Observation) -> [f64; 2] {
        let d = self.cameras[o.camera].transform(self.points[o.point]).normalize_or_zero();
        [d.dot(o.basis.0), d.dot(o.basis.1)]
    }

    /// Total cost in f64: what decides whether a step is kept.
    pub fn cost(&self, loss: Loss) -> f64 {
        self.observations
            .iter()
            .map(|o| {
                let r = self.residual(o);
                loss.evaluate(r[0] * r[0] + r[1] * r[1]).0
            })
            .sum()
    }

    /// Angle in degrees between each observed bearing and its point's direction.
    pub fn errors_deg(&self) -> Vec<f64> {
        self.observations
            .iter()
            .map(|o| self.cameras[o.camera].transform(self.points[o.point]).angle_between(o.bearing()).to_degrees())
            .collect()
    }
}

/// Where the linearisation runs (the same choice RANSAC makes).
pub use super::ransac::Backend;

#[derive(Clone, Debug)]
pub struct BundleOptions {
    pub loss: Loss,
    pub max_iterations: usize,
    /// Stop when a kept step lowers the cost by less than this fraction.
    pub function_tolerance: f64,
    /// Reduced camera systems of up to this many free cameras are solved by
    /// dense Cholesky; larger ones by PCG.
    pub dense_max_cameras: usize,
}

impl Default for BundleOptions {
    fn default() -> Self {
        Self { loss: Loss::Squared, max_iterations: 30, function_tolerance: 1e-6, dense_max_cameras: 400 }
    }
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Summary {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub accepted: usize,
    pub observations: usize,
}

/// Levenberg-Marquardt (Marquardt's diagonal damping) until the cost stalls.
pub fn solve(p: &mut Problem, o: &BundleOptions, backend: Backend) -> Result<Summary> {
    let s = linearize::Structure::new(p);
    let gpu = match backend {
        Backend::Gpu(ctx) => Some((ctx, linearize::GpuProblem::new(ctx, p, &s)?)),
        Backend::Cpu => None,
    };
    let mut cost = p.cost(o.loss);
    let mut summary = Summary { initial_cost: cost, final_cost: cost, observations: p.observations.len(), ..Default::default() };
    if p.observations.is_empty() {
        return Ok(summary);
    }
    let mut lambda = 1e-4;
    for _ in 0..o.max_iterations {
        summary.iterations += 1;
        let lin = match &gpu {
            Some((ctx, g)) => g.linearize(ctx, p, o.loss)?,
            None => linearize::linearize_cpu(p, &s, o.loss),
        };
        let mut kept = None;
        for _ in 0..8 {
            let Some(step) = schur::step(p, &s, &lin, lambda, o.dense_max_cameras) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = schur::apply(p, &step);
            let c = candidate.cost(o.loss);
            if c.is_finite() && c < cost {
                kept = Some((candidate, c));
                lambda = (lambda / 3.0).max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        let Some((candidate, c)) = kept else { break };
        let gain = (cost - c) / cost.max(1e-300);
        *p = candidate;
        cost = c;
        summary.accepted += 1;
        if gain < o.function_tolerance {
            break;
        }
    }
    summary.final_cost = cost;
    Ok(summary)
}

/// A ring of panoramas around a room of points, with cameras (but the
/// first two, which fix the frame and the scale) and points perturbed by
/// about `noise`: the problem the tests and `im360-gpu bench` solve. Each
/// point is seen by three in four of the (at most 8) nearest cameras of the ring.
pub fn synthetic(n_cams: usize, n_points: usize, noise: f64) -> (Problem, Vec<Pose>, Vec<DVec3>) {
    let truth: Vec<Pose> = (0..n_cams)
        .map(|i| {
            let f = i as f64;
            Pose::from_center(
                DMat3::from_rotation_y(f * 0.9) * DMat3::from_rotation_x(0.05 * f.sin()),
                DVec3::new(f.cos(), 0.1 * f, f.sin()) * 1.5,
            )
        })
        .collect();
    let pts: Vec<DVec3> = (0..n_points)
        .map(|i| {
            let f = i as f64;
            DVec3::new((f * 1.3).sin() * 5.0, (f * 0.7).cos() * 1.4, (f * 2.9).cos() * 5.0)
        })
        .collect();
    let mut obs = vec![];
    for (j, x) in pts.iter().enumerate() {
        for (i, c) in truth.iter().enumerate() {
            let near = (i as isize - (j % n_cams) as isize).rem_euclid(n_cams as isize) < 8;
            if (i + j) % 4 != 3 && near {
                obs.push(Observation::new(i, j, c.transform(*x)));
            }
        }
    }
    let cameras = truth
        .iter()
        .enumerate()
        .map(|(i, c)| {
            if i == 0 {
                return *c;
            }
            let f = i as f64;
            let w = DVec3::new(f.sin(), f.cos(), (2.0 * f).sin()) * noise;
            Pose::new(crate::linalg::exp_so3(w) * c.rotation, c.translation + DVec3::new(f.cos(), -f.sin(), 0.5) * noise)
        })
        .collect();
    let points = pts.iter().enumerate().map(|(j, x)| *x + DVec3::new((j as f64).sin(), 0.3, (j as f64).cos()) * noise).collect();
    let mut fixed = vec![false; n_cams];
    fixed[0] = true;
    // Fix the scale too, by holding a second camera: the test compares to the truth directly.
    fixed[1] = true;
    let mut cams: Vec<Pose> = cameras;
    cams[1] = truth[1];
    (Problem { cameras: cams, fixed, points, observations: obs }, truth, pts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobians_match_finite_differences() {
        let (p, _, _) = synthetic(4, 20, 0.02);
        let h = 1e-6;
        for i in [0, 7, 33] {
            let o = p.observations[i];
            let b = linearize::observation_block(&p, i, Loss::Squared);
            // Numerical Jacobian of the residual: camera (rotation, translation) then point.
            let mut jac = [[0.0; 9]; 2];
            for k in 0..9 {
                let mut q = p.clone();
                let mut m = p.clone();
                let mut d = [0.0; 9];
                d[k] = h;
                q = schur::apply(&q, &schur::Step::single(o.camera, o.point, &d, p.cameras.len(), p.points.len()));
                d[k] = -h;
                m = schur::apply(&m, &schur::Step::single(o.camera, o.point, &d, p.cameras.len(), p.points.len()));
                let (rq, rm) = (q.residual(&o), m.residual(&o));
                jac[0][k] = (rq[0] - rm[0]) / (2.0 * h);
                jac[1][k] = (rq[1] - rm[1]) / (2.0 * h);
            }
            let r = p.residual(&o);
            for k in 0..6 {
                let g = jac[0][k] * r[0] + jac[1][k] * r[1];
                assert!((b[linearize::GC + k] - g).abs() < 1e-6, "obs {i} camera gradient {k}");
                for l in k..6 {
                    let v = jac[0][k] * jac[0][l] + jac[1][k] * jac[1][l];
                    assert!((b[linearize::JCC + linearize::upper(6, k, l)] - v).abs() < 1e-6 * (1.0 + v.abs()), "obs {i} ({k},{l})");
                }
                for m in 0..3 {
                    let v = jac[0][k] * jac[0][6 + m] + jac[1][k] * jac[1][6 + m];
                    assert!((b[linearize::JCP + 3 * k + m] - v).abs() < 1e-6 * (1.0 + v.abs()), "obs {i} cp ({k},{m})");
                }
            }
            for m in 0..3 {
                let g = jac[0][6 + m] * r[0] + jac[1][6 + m] * r[1];
                assert!((b[linearize::GP + m] - g).abs() < 1e-6, "obs {i} point gradient {m}");
            }
        }
    }

    #[test]
    fn cpu_bundle_adjustment_recovers_the_truth() {
        let (mut p, truth, pts) = synthetic(6, 120, 0.03);
        let before = p.cameras[3].rotation_angle_to(&truth[3]);
        let s = solve(&mut p, &BundleOptions::default(), Backend::Cpu).unwrap();
        assert!(s.final_cost < 1e-12 * s.initial_cost.max(1.0) + 1e-16, "{s:?}");
        for (i, (c, t)) in p.cameras.iter().zip(&truth).enumerate() {
            assert!(c.rotation_angle_to(t) < 1e-6, "camera {i}");
            assert!((c.center() - t.center()).length() < 1e-5, "camera {i}");
        }
        assert!(before > 1e-3);
        assert!((p.points[5] - pts[5]).length() < 1e-4);
    }

    #[test]
    fn soft_l1_resists_outliers_and_pcg_agrees_with_cholesky() {
        let (mut p, truth, _) = synthetic(6, 150, 0.02);
        // Every 10th observation points somewhere else entirely.
        for (k, o) in p.observations.iter_mut().enumerate() {
            if k % 10 == 0 {
                let f = k as f64;
                *o = Observation::new(o.camera, o.point, DVec3::new(f.sin(), 0.4, f.cos()));
            }
        }
        let mut q = p.clone();
        let mut squared = p.clone();
        let o = BundleOptions { loss: Loss::soft_l1_deg(0.5), max_iterations: 60, ..Default::default() };
        solve(&mut p, &o, Backend::Cpu).unwrap();
        let o_pcg = BundleOptions { dense_max_cameras: 0, ..o.clone() };
        solve(&mut q, &o_pcg, Backend::Cpu).unwrap();
        solve(&mut squared, &BundleOptions { max_iterations: 60, ..Default::default() }, Backend::Cpu).unwrap();
        let worst = |m: &Problem| (0..6).map(|i| m.cameras[i].rotation_angle_to(&truth[i]).to_degrees()).fold(0.0, f64::max);
        // Soft-L1 still feels gross outliers (a constant pull each), but far
        // less than the squared loss does.
        assert!(worst(&p) < 0.1, "soft-L1: {} degrees", worst(&p));
        assert!(worst(&p) * 5.0 < worst(&squared), "soft-L1 {} vs squared {}", worst(&p), worst(&squared));
        for i in 0..6 {
            assert!(p.cameras[i].rotation_angle_to(&q.cameras[i]).to_degrees() < 1e-3, "camera {i}: PCG differs");
        }
    }
}
