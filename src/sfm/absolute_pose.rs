//! Absolute pose from bearing-to-point correspondences: Grunert's P3P on
//! bearings (any directions on the sphere, not only those in front of a
//! pinhole), RANSAC over it, and Levenberg-Marquardt refinement of the six
//! pose parameters on the 2D angular residual in the tangent plane of each
//! observed bearing (the residual bundle adjustment uses too).
//!
//! The RANSAC scores its hypotheses on the GPU (`wgsl/p3p_score.wgsl`), in
//! batches; P3P itself (a quartic per sample) stays on the host.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use super::ransac::Backend;
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::linalg::{real_roots, rotation_from_covariance, solve};
use crate::random::pcg_hash;
use crate::scene::camera::Pose;
use anyhow::Result;
use glam::{DMat3, DVec3, Vec4};

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn poly_add(a: &[f64], b: &[f64], sb: f64) -> Vec<f64> {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, x) in a.iter().enumerate() {
        out[i] += x;
    }
    for (i, y) in b.iter().enumerate() {
        out[i] += sb * y;
    }
    out
}

/// The rigid motion `cam = R world + t` that best aligns paired points (Kabsch).
pub fn align(world: &[DVec3], cam: &[DVec3]) -> Option<Pose> {
    if world.len() < 3 {
        return None;
    }
    let n = world.len() as f64;
    let (cw, cc) = (world.iter().sum::<DVec3>() / n, cam.iter().sum::<DVec3>() / n);
    let mut m = DMat3::ZERO;
    for (w, c) in world.iter().zip(cam) {
        let (dw, dc) = (*w - cw, *c - cc);
        m += DMat3::from_cols(dc * dw.x, dc * dw.y, dc * dw.z);
    }
    let r = rotation_from_covariance(&m)?;
    Some(Pose::new(r, cc - r * cw))
}

/// Grunert's P3P: the poses (`cam_from_world`) under which the three
/// bearings see the three points at positive depth. Up to four.
pub fn p3p(u: [DVec3; 3], p: [DVec3; 3]) -> Vec<Pose> {
    let u = u.map(|x| x.normalize());
    let (a2, b2, c2) = ((p[1] - p[2]).length_squared(), (p[0] - p[2]).length_squared(), (p[0] - p[1]).length_squared());
    if a2 < 1e-18 || b2 < 1e-18 || c2 < 1e-18 {
        return vec![];
    }
    let (ca, cb, cg) = (u[1].dot(u[2]), u[0].dot(u[2]), u[0].dot(u[1]));
    // With s2 = u s1 and s3 = v s1:
    //   u = N(v) / D(v), N = ((a2-c2)/b2)(1 + v^2 - 2 v cb) + 1 - v^2, D = 2 (cg - v ca),
    // and 1 + u^2 - 2 u cg = (c2/b2)(1 + v^2 - 2 v cb) gives a quartic in v.
    let k = (a2 - c2) / b2;
    let q = [1.0, -2.0 * cb, 1.0]; // 1 + v^2 - 2 v cb
    let n = poly_add(&q.map(|x| x * k), &[1.0, 0.0, -1.0], 1.0);
    let d = [2.0 * cg, -2.0 * ca];
    let d2 = poly_mul(&d, &d);
    let lhs = poly_add(&poly_add(&d2, &poly_mul(&n, &n), 1.0), &poly_mul(&poly_mul(&n, &d), &[cg]), -2.0);
    let quartic = poly_add(&lhs, &poly_mul(&poly_mul(&q, &d2), &[c2 / b2]), -1.0);
    let mut out = vec![];
    for v in real_roots(&quartic) {
        let dv = d[0] + d[1] * v;
        if dv.abs() < 1e-12 {
            continue;
        }
        let uu = (n[0] + n[1] * v + n[2] * v * v) / dv;
        let qv = 1.0 + v * v - 2.0 * v * cb;
        if qv <= 0.0 || uu <= 0.0 || v <= 0.0 {
            continue;
        }
        let s1 = (b2 / qv).sqrt();
        let cam = [u[0] * s1, u[1] * (uu * s1), u[2] * (v * s1)];
        if let Some(pose) = align(&p, &cam) {
            out.push(pose);
        }
    }
    out
}

/// An orthonormal basis of the tangent plane at unit `u`.
pub fn tangent_basis(u: DVec3) -> (DVec3, DVec3) {
    let e1 = u.any_orthonormal_vector();
    (e1, u.cross(e1))
}

/// 2D angular residual of point `x` observed by `pose` along the bearing whose
/// tangent basis is `basis`: the predicted direction's components in that
/// plane (zero when they agree; the length is about the angle in radians).
pub fn residual(pose: &Pose, x: DVec3, basis: (DVec3, DVec3)) -> [f64; 2] {
    let d = pose.transform(x).normalize_or_zero();
    [d.dot(basis.0), d.dot(basis.1)]
}

#[derive(Clone, Debug)]
pub struct AbsoluteOptions {
    pub threshold_deg: f64,
    pub max_iterations: u32,
    pub confidence: f64,
    pub min_inliers: usize,
    pub seed: u32,
    /// Minimal samples per scoring dispatch (each gives up to four poses).
    pub batch: u32,
}

impl Default for AbsoluteOptions {
    fn default() -> Self {
        Self { threshold_deg: 1.0, max_iterations: 20_000, confidence: 0.9999, min_inliers: 12, seed: 0, batch: 256 }
    }
}

#[derive(Clone, Debug)]
pub struct AbsolutePose {
    pub pose: Pose,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
}

fn is_inlier(pose: &Pose, x: DVec3, u: DVec3, cos_th: f64) -> bool {
    let d = pose.transform(x);
    d.dot(u) > cos_th * d.length()
}

/// `Score` in `wgsl/p3p_score.wgsl`: MSAC cost and inlier count of one pose.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Score {
    pub cost: f32,
    pub inliers: u32,
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ScoreParams {
        /// Correspondences in this block.
        pub n: u32,
        pub hypotheses: u32,
        pub cos_threshold: f32,
        /// 1: continue the previous block's sums.
        pub carry: u32,
    }
}

/// Correspondences per uniform block (`CHUNK` in `wgsl/p3p_score.wgsl`).
pub const SCORE_CHUNK: usize = 2048;
/// Hypotheses per invocation (the slots `a0`..`a7` in `wgsl/p3p_score.wgsl`).
const SCORE_SLOTS: usize = 8;

pub struct P3pScore;
impl Kernel for P3pScore {
    const SPEC: KernelSpec = KernelSpec {
        name: "p3p_score",
        entry: "main",
        storage: &[Access::Uniform, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["corr", "poses", "scores"],
    };
    type Params = ScoreParams;
}

/// CPU twin of the kernel (f64): `sum min(1 - cos, 1 - cos_th)` and the inliers.
pub fn score_cpu(u: &[DVec3], x: &[DVec3], poses: &[Pose], cos_th: f64) -> Vec<(f64, usize)> {
    poses
        .iter()
        .map(|p| {
            let (mut cost, mut n) = (0.0, 0);
            for (b, y) in u.iter().zip(x) {
                let d = p.transform(*y);
                let c = d.dot(*b) / d.length().max(1e-20);
                if c > cos_th {
                    cost += 1.0 - c;
                    n += 1;
                } else {
                    cost += 1.0 - cos_th;
                }
            }
            (cost, n)
        })
        .collect()
}

/// Correspondences uploaded once per RANSAC run.
pub struct GpuCorrespondences {
    /// Uniform blocks of up to `SCORE_CHUNK` correspondences, and their counts.
    blocks: Vec<(gpu::GpuBuffer, u32)>,
}

impl GpuCorrespondences {
    pub fn new(ctx: &GpuContext, u: &[DVec3], x: &[DVec3]) -> Result<Self> {
        let data: Vec<Vec4> = u.iter().zip(x).flat_map(|(b, y)| [b.as_vec3().extend(0.0), y.as_vec3().extend(0.0)]).collect();
        Ok(Self { blocks: gpu::buffer::upload_uniform_blocks(ctx, "p3p correspondences", &data, 2, SCORE_CHUNK)? })
    }

    /// The kernel on `poses`.
    pub fn score(&self, ctx: &GpuContext, poses: &[Pose], cos_th: f64) -> Result<Vec<Score>> {
        if poses.is_empty() {
            return Ok(vec![]);
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let out = self.encode(ctx, &mut enc, poses, cos_th, None)?;
        ctx.submit_checked("p3p_score", enc)?;
        Ok(bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, out.size)?))
    }

    /// Record the kernel on `poses` (at least one); the scores land in the returned buffer.
    pub fn encode(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        poses: &[Pose],
        cos_th: f64,
        mut profiler: Option<&mut gpu::Profiler>,
    ) -> Result<gpu::GpuBuffer> {
        let rows: Vec<[f32; 12]> = poses.iter().map(Pose::gpu_rows).collect();
        let pose_buf = gpu::buffer::upload_array(ctx, "p3p poses", &rows)?;
        let out = gpu::buffer::storage_zeroed(ctx, "p3p scores", (poses.len() * 8) as u64)?;
        // Each invocation scores `SCORE_SLOTS` hypotheses.
        let groups = Workgroups::for_items(poses.len().div_ceil(SCORE_SLOTS) as u64, 64);
        for (k, (block, n)) in self.blocks.iter().enumerate() {
            let params = ScoreParams { n: *n, hypotheses: poses.len() as u32, cos_threshold: cos_th as f32, carry: (k > 0) as u32 };
            ctx.dispatch::<P3pScore>(enc, &params, &[block, &pose_buf, &out], groups, profiler.as_deref_mut())?;
        }
        Ok(out)
    }
}

/// The three distinct correspondences of sample `it`.
fn sample3(seed: u32, it: u32, n: usize) -> [usize; 3] {
    let h = |k: u32| (pcg_hash(seed ^ pcg_hash(it.wrapping_mul(3).wrapping_add(k))) as usize) % n;
    let (i, mut j, mut k) = (h(0), h(1), h(2));
    if j == i {
        j = (j + 1) % n;
    }
    while k == i || k == j {
        k = (k + 1) % n;
    }
    [i, j, k]
}

/// RANSAC over P3P (MSAC scoring, on the GPU or the CPU twin, in batches
/// of `AbsoluteOptions::batch` samples), then refinement on the inliers
/// (twice, re-selecting).
pub fn estimate(u: &[DVec3], x: &[DVec3], o: &AbsoluteOptions, backend: Backend) -> Result<Option<AbsolutePose>> {
    let n = u.len();
    if n < o.min_inliers.max(4) {
        return Ok(None);
    }
    let u: Vec<DVec3> = u.iter().map(|b| b.normalize()).collect();
    let cos_th = o.threshold_deg.to_radians().cos();
    let gpu = match backend {
        Backend::Gpu(ctx) => Some((ctx, GpuCorrespondences::new(ctx, &u, x)?)),
        Backend::Cpu => None,
    };
    let mut best: Option<(Pose, f64, usize)> = None;
    let mut it = 0u32;
    let mut needed = o.max_iterations as f64;
    while (it as f64) < needed.min(o.max_iterations as f64) {
        let mut poses = vec![];
        for _ in 0..o.batch {
            let [i, j, k] = sample3(o.seed, it, n);
            it += 1;
            poses.extend(p3p([u[i], u[j], u[k]], [x[i], x[j], x[k]]));
        }
        let scores: Vec<(f64, usize)> = match &gpu {
            Some((ctx, g)) => g.score(ctx, &poses, cos_th)?.into_iter().map(|s| (s.cost as f64, s.inliers as usize)).collect(),
            None => score_cpu(&u, x, &poses, cos_th),
        };
        for (p, (cost, inliers)) in poses.iter().zip(scores) {
            if best.as_ref().is_none_or(|b| cost < b.1) {
                best = Some((*p, cost, inliers));
                let w = inliers as f64 / n as f64;
                needed = ((1.0 - o.confidence).ln() / (1.0 - w.powi(3)).max(1e-12).ln()).max(1.0);
            }
        }
    }
    let Some((mut pose, _, _)) = best else { return Ok(None) };
    for _ in 0..2 {
        let (bu, bx): (Vec<DVec3>, Vec<DVec3>) =
            u.iter().zip(x).filter(|(b, y)| is_inlier(&pose, **y, **b, cos_th)).map(|(b, y)| (*b, *y)).unzip();
        if bu.len() < 4 {
            break;
        }
        pose = refine(&pose, &bu, &bx, o.threshold_deg);
    }
    let inliers: Vec<bool> = u.iter().zip(x).map(|(b, y)| is_inlier(&pose, *y, *b, cos_th)).collect();
    let num_inliers = inliers.iter().filter(|&&k| k).count();
    Ok((num_inliers >= o.min_inliers).then_some(AbsolutePose { pose, inliers, num_inliers }))
}

fn perturb(p: &Pose, d: &[f64; 6]) -> Pose {
    Pose::new(crate::linalg::exp_so3(DVec3::new(d[0], d[1], d[2])) * p.rotation, p.translation + DVec3::new(d[3], d[4], d[5]))
}

/// Levenberg-Marquardt over the six pose parameters with soft-L1 (scale
/// `scale_deg`) on the 2D angular residuals.
pub fn refine(pose: &Pose, u: &[DVec3], x: &[DVec3], scale_deg: f64) -> Pose {
    if u.len() < 3 {
        return *pose;
    }
    let s = scale_deg.to_radians();
    let bases: Vec<(DVec3, DVec3)> = u.iter().map(|b| tangent_basis(b.normalize())).collect();
    let robust = |r: [f64; 2]| {
        let q = r[0] * r[0] + r[1] * r[1];
        2.0 * s * s * ((1.0 + q / (s * s)).sqrt() - 1.0)
    };
    let cost = |p: &Pose| x.iter().zip(&bases).map(|(y, e)| robust(residual(p, *y, *e))).sum::<f64>();
    let mut p = *pose;
    let mut c = cost(&p);
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let (mut jtj, mut jtr) = ([[0.0; 6]; 6], [0.0; 6]);
        let h = 1e-7;
        for (y, e) in x.iter().zip(&bases) {
            let r = residual(&p, *y, *e);
            let w = 1.0 / (1.0 + (r[0] * r[0] + r[1] * r[1]) / (s * s)).sqrt();
            let mut jac = [[0.0; 6]; 2];
            for k in 0..6 {
                let mut dp = [0.0; 6];
                dp[k] = h;
                let mut dm = [0.0; 6];
                dm[k] = -h;
                let (rp, rm) = (residual(&perturb(&p, &dp), *y, *e), residual(&perturb(&p, &dm), *y, *e));
                jac[0][k] = (rp[0] - rm[0]) / (2.0 * h);
                jac[1][k] = (rp[1] - rm[1]) / (2.0 * h);
            }
            for row in 0..2 {
                for i in 0..6 {
                    jtr[i] += w * jac[row][i] * r[row];
                    for j in 0..6 {
                        jtj[i][j] += w * jac[row][i] * jac[row][j];
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for i in 0..6 {
                a[i][i] += lambda * (jtj[i][i] + 1e-12);
            }
            let Some(dx) = solve(a, jtr.map(|v| -v)) else { break };
            let cand = perturb(&p, &dx);
            let c2 = cost(&cand);
            if c2 < c {
                improved = c - c2 > 1e-12 * c;
                (p, c) = (cand, c2);
                lambda = (lambda * 0.3).max(1e-9);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(n: usize) -> Vec<DVec3> {
        (0..n)
            .map(|i| {
                let f = i as f64;
                DVec3::new((f * 1.7).sin() * 3.0, (f * 0.9).cos() * 1.2, (f * 2.3).cos() * 3.5)
            })
            .collect()
    }

    #[test]
    fn p3p_recovers_the_pose_from_all_around_the_sphere() {
        let truth = Pose::from_center(DMat3::from_rotation_y(2.5) * DMat3::from_rotation_x(0.2), DVec3::new(0.4, -0.1, 0.7));
        let pts = points(12);
        for tri in [[0, 1, 2], [3, 7, 11], [2, 5, 9], [4, 6, 10]] {
            let p = tri.map(|i| pts[i]);
            let u = p.map(|x| truth.transform(x).normalize());
            let sols = p3p(u, p);
            assert!(!sols.is_empty(), "{tri:?}");
            let best =
                sols.iter().map(|s| s.rotation_angle_to(&truth) + (s.translation - truth.translation).length()).fold(f64::MAX, f64::min);
            assert!(best < 1e-6, "{tri:?}: {best}");
        }
    }

    #[test]
    fn ransac_and_refinement_find_the_pose_among_outliers() {
        let truth = Pose::from_center(DMat3::from_rotation_y(-1.1), DVec3::new(-0.5, 0.05, 1.2));
        let pts = points(80);
        let mut u: Vec<DVec3> = pts.iter().map(|x| truth.transform(*x).normalize()).collect();
        for (k, b) in u.iter_mut().enumerate() {
            if k % 3 == 0 {
                *b = DVec3::new((k as f64).sin(), (k as f64 * 0.3).cos(), 0.5).normalize();
            // outlier
            } else {
                *b = (*b + DVec3::new(0.001, -0.0007, 0.0004) * ((k % 5) as f64 - 2.0)).normalize();
                // ~0.1 degree noise
            }
        }
        let r = estimate(&u, &pts, &AbsoluteOptions::default(), Backend::Cpu).unwrap().unwrap();
        assert!(r.num_inliers >= 50, "{}", r.num_inliers);
        assert!(r.pose.rotation_angle_to(&truth).to_degrees() < 0.2);
        assert!((r.pose.center() - truth.center()).length() < 0.02);
    }
}
