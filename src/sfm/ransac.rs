//! `wgsl/ransac_essential.wgsl`: RANSAC for the essential matrix on
//! bearings, with hypotheses generated and scored on the GPU in batches,
//! local optimisation on the host, and a CPU reference of the kernel.
//!
//! One hypothesis is one seeded minimal sample: hypothesis `h` of a run with
//! seed `s` draws the same 8 correspondences on every backend and in every
//! batching, so runs are reproducible and the GPU can be checked hypothesis
//! by hypothesis against the CPU.

use super::essential::{self, Normaliser};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::random::pcg_hash;
use crate::scene::camera::Pose;
use anyhow::Result;
use glam::{DMat3, DVec3, Vec4};

/// The 8 distinct correspondences of hypothesis `h` (`n >= 8`), as the kernel draws them.
pub fn sample8(seed: u32, h: u32, n: u32) -> [u32; 8] {
    let mut idx = [0u32; 8];
    for k in 0..8 {
        let mut c = pcg_hash(seed ^ pcg_hash(h.wrapping_mul(8).wrapping_add(k as u32))) % n;
        for _ in 0..8 {
            if !idx[..k].contains(&c) {
                break;
            }
            c = (c + 1) % n;
        }
        idx[k] = c;
    }
    idx
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n: u32,
        pub first: u32,
        pub count: u32,
        pub seed: u32,
        pub s1: f32,
        pub k1: f32,
        pub s2: f32,
        pub k2: f32,
        pub threshold2: f32,
        /// `score`: correspondences in the bound uniform block.
        pub block_n: u32,
        pub _pad: [u32; 2],
    }
}

/// Correspondences per uniform block (`CHUNK` in `wgsl/ransac_essential.wgsl`).
pub const CHUNK: usize = 2048;
/// Hypotheses per `score` invocation (its slots `s0`..`s7`).
const SLOTS: u64 = 8;

/// `Hypothesis` in the shader: E by rows, the MSAC cost and the inlier count.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Hypothesis {
    pub rows: [[f32; 4]; 3],
    pub cost: f32,
    pub inliers: u32,
    pub valid: u32,
    pub _pad: u32,
}

impl Hypothesis {
    pub fn essential(&self) -> DMat3 {
        let r = &self.rows;
        DMat3::from_cols_array(&[r[0][0], r[1][0], r[2][0], r[0][1], r[1][1], r[2][1], r[0][2], r[1][2], r[2][2]].map(|x| x as f64))
    }
}

const BINDINGS: &[Access] = &[Access::Read, Access::Uniform, Access::ReadWrite];

/// `generate` in `wgsl/ransac_essential.wgsl`: one hypothesis per invocation, zero sums.
pub struct RansacGenerate;

impl Kernel for RansacGenerate {
    const SPEC: KernelSpec = KernelSpec {
        name: "ransac_essential",
        entry: "generate",
        storage: BINDINGS,
        workgroup: Some([64, 1, 1]),
        bindings: &["bearings", "block", "out"],
    };
    type Params = Params;
}

/// `score` in `wgsl/ransac_essential.wgsl`: adds one uniform block to the sums.
pub struct RansacScore;

impl Kernel for RansacScore {
    const SPEC: KernelSpec = KernelSpec {
        name: "ransac_essential",
        entry: "score",
        storage: BINDINGS,
        workgroup: Some([64, 1, 1]),
        bindings: &["bearings", "block", "out"],
    };
    type Params = Params;
}

/// The correspondences on the GPU: all of them in one storage buffer (for
/// the samples) and in uniform blocks of `CHUNK` (for scoring).
pub struct GpuBearings {
    all: gpu::GpuBuffer,
    blocks: Vec<(gpu::GpuBuffer, u32)>,
}

impl GpuBearings {
    /// Uniform blocks: how many `score` dispatches (and timed passes) a batch takes.
    pub fn blocks(&self) -> usize {
        self.blocks.len()
    }
}

/// Correspondences as unit bearings, with the normalisation fitted once.
pub struct Problem {
    pub u1: Vec<DVec3>,
    pub u2: Vec<DVec3>,
    pub n1: Normaliser,
    pub n2: Normaliser,
}

impl Problem {
    pub fn new(u1: Vec<DVec3>, u2: Vec<DVec3>) -> Self {
        assert_eq!(u1.len(), u2.len());
        let u1: Vec<DVec3> = u1.into_iter().map(|u| u.normalize()).collect();
        let u2: Vec<DVec3> = u2.into_iter().map(|u| u.normalize()).collect();
        let (n1, n2) = (Normaliser::fit(&u1), Normaliser::fit(&u2));
        Self { u1, u2, n1, n2 }
    }

    pub fn len(&self) -> usize {
        self.u1.len()
    }

    pub fn is_empty(&self) -> bool {
        self.u1.is_empty()
    }

    pub fn params(&self, seed: u32, first: u32, count: u32, threshold2: f64) -> Params {
        Params {
            n: self.len() as u32,
            first,
            count,
            seed,
            s1: self.n1.s as f32,
            k1: self.n1.k as f32,
            s2: self.n2.s as f32,
            k2: self.n2.k as f32,
            threshold2: threshold2 as f32,
            block_n: 0,
            _pad: [0; 2],
        }
    }

    /// MSAC cost and inlier count of `e` (f64).
    pub fn score(&self, e: &DMat3, threshold2: f64) -> (f64, usize) {
        let mut cost = 0.0;
        let mut n = 0;
        for (a, b) in self.u1.iter().zip(&self.u2) {
            let err = crate::scene::camera::epipolar::sin2_error(e, *a, *b);
            cost += err.min(threshold2);
            n += (err < threshold2) as usize;
        }
        (cost, n)
    }

    pub fn inliers(&self, e: &DMat3, threshold2: f64) -> Vec<bool> {
        self.u1.iter().zip(&self.u2).map(|(a, b)| crate::scene::camera::epipolar::sin2_error(e, *a, *b) < threshold2).collect()
    }
}

/// Frobenius inner product of two DLT rows.
fn fdot(a: &[f64; 9], b: &[f64; 9]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `r` with its component along the unit `q` removed.
fn project_out(r: &mut [f64; 9], q: &[f64; 9]) {
    let d = fdot(r, q);
    r.iter_mut().zip(q).for_each(|(v, w)| *v -= d * w);
}

/// Below this share of its length left after projection, a row lies in the
/// span of the rows before it (`DEGENERATE` in the kernel).
const DEGENERATE: f64 = 1e-5;

/// Null vector of the 8x9 DLT system, as the kernel's `generate` finds it:
/// modified Gram-Schmidt on the rows, then the unit vector with the most of
/// itself outside their span (the first on ties), with the span projected
/// out twice. `None` when a row lies in the span of the ones before.
fn null_vector(m: &[[f64; 9]; 8]) -> Option<[f64; 9]> {
    let mut q = [[0.0; 9]; 8];
    for k in 0..8 {
        let mut r = m[k];
        let floor = DEGENERATE * fdot(&r, &r).sqrt();
        for qj in &q[..k] {
            project_out(&mut r, qj);
        }
        let l = fdot(&r, &r).sqrt();
        if l <= floor {
            return None;
        }
        q[k] = r.map(|v| v / l);
    }
    let left: [f64; 9] = std::array::from_fn(|j| 1.0 - q.iter().map(|qk| qk[j] * qk[j]).sum::<f64>());
    // The kernel stores x as a column-major 3x3 of E's entries and breaks
    // ties in that order: entry (r, c) is row-major index 3r + c.
    let order = [0, 3, 6, 1, 4, 7, 2, 5, 8];
    let at = order.iter().copied().fold(order[0], |best, j| if left[j] > left[best] { j } else { best });
    let mut x = [0.0; 9];
    x[at] = 1.0;
    for _ in 0..2 {
        for qk in &q {
            project_out(&mut x, qk);
        }
    }
    let n = fdot(&x, &x).sqrt();
    Some(x.map(|v| v / n))
}

/// CPU reference of the kernel: hypotheses `first..first + count`.
pub fn hypotheses_cpu(p: &Problem, seed: u32, first: u32, count: u32, threshold2: f64) -> Vec<Hypothesis> {
    let (d1, d2) = (p.n1.diag(), p.n2.diag());
    (first..first + count)
        .map(|h| {
            let idx = sample8(seed, h, p.len() as u32);
            let mut m = [[0.0; 9]; 8];
            for (row, &i) in m.iter_mut().zip(&idx) {
                *row = essential::dlt_row(p.u1[i as usize] * d1, p.u2[i as usize] * d2);
            }
            let Some(x) = null_vector(&m) else {
                return Hypothesis { rows: [[0.0; 4]; 3], cost: 0.0, inliers: 0, valid: 0, _pad: 0 };
            };
            let e: [f64; 9] = std::array::from_fn(|i| x[i] * d2[i / 3] * d1[i % 3]);
            let e = essential::project_essential(&essential::from_row_major(&e));
            let (cost, inliers) = p.score(&e, threshold2);
            let r = e.transpose();
            let row = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
            Hypothesis {
                rows: [row(r.x_axis), row(r.y_axis), row(r.z_axis)],
                cost: cost as f32,
                inliers: inliers as u32,
                valid: 1,
                _pad: 0,
            }
        })
        .collect()
}

/// The kernel: hypotheses `first..first + count` (the problem must have at least 8 correspondences).
pub fn hypotheses_gpu(ctx: &GpuContext, p: &Problem, seed: u32, first: u32, count: u32, threshold2: f64) -> Result<Vec<Hypothesis>> {
    anyhow::ensure!(p.len() >= 8, "RANSAC needs at least 8 correspondences, got {}", p.len());
    if count == 0 {
        return Ok(vec![]);
    }
    let buf = upload_bearings(ctx, p)?;
    hypotheses_gpu_on(ctx, p, &buf, seed, first, count, threshold2)
}

pub fn upload_bearings(ctx: &GpuContext, p: &Problem) -> Result<GpuBearings> {
    let data: Vec<Vec4> = p.u1.iter().zip(&p.u2).flat_map(|(a, b)| [a.as_vec3().extend(0.0), b.as_vec3().extend(0.0)]).collect();
    let blocks = gpu::buffer::upload_uniform_blocks(ctx, "bearing block", &data, 2, CHUNK)?;
    Ok(GpuBearings { all: gpu::buffer::upload_array(ctx, "bearings", &data)?, blocks })
}

/// Record `generate`, then one `score` per uniform block, for hypotheses
/// `first..first + count` (at least one) into `out` (64 bytes each).
#[allow(clippy::too_many_arguments)]
pub fn encode(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    p: &Problem,
    b: &GpuBearings,
    out: &gpu::GpuBuffer,
    (seed, first, count): (u32, u32, u32),
    th2: f64,
    mut profiler: Option<&mut gpu::Profiler>,
) -> Result<()> {
    let params = p.params(seed, first, count, th2);
    let first_block = &b.blocks.first().ok_or_else(|| anyhow::anyhow!("RANSAC needs correspondences"))?.0;
    ctx.dispatch::<RansacGenerate>(
        enc,
        &params,
        &[&b.all, first_block, out],
        Workgroups::for_items(count as u64, 64),
        profiler.as_deref_mut(),
    )?;
    let groups = Workgroups::for_items((count as u64).div_ceil(SLOTS), 64);
    for (block, n) in &b.blocks {
        ctx.dispatch::<RansacScore>(enc, &Params { block_n: *n, ..params }, &[&b.all, block, out], groups, profiler.as_deref_mut())?;
    }
    Ok(())
}

fn hypotheses_gpu_on(
    ctx: &GpuContext,
    p: &Problem,
    buf: &GpuBearings,
    seed: u32,
    first: u32,
    count: u32,
    th2: f64,
) -> Result<Vec<Hypothesis>> {
    let out = gpu::buffer::storage_zeroed(ctx, "hypotheses", count as u64 * 64)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode(ctx, &mut enc, p, buf, &out, (seed, first, count), th2, None)?;
    ctx.submit_checked("ransac_essential", enc)?;
    Ok(bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, out.size)?))
}

#[derive(Clone, Debug)]
pub struct RansacOptions {
    /// Inlier threshold on the angular epipolar error, degrees.
    pub threshold_deg: f64,
    /// Hypotheses per dispatch.
    pub batch: u32,
    pub max_hypotheses: u32,
    /// Stop once a better model would have been drawn with this probability.
    pub confidence: f64,
    pub min_inliers: usize,
    pub seed: u32,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self { threshold_deg: 0.5, batch: 4096, max_hypotheses: 65536, confidence: 0.9999, min_inliers: 15, seed: 0 }
    }
}

/// A verified two-view geometry.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TwoView {
    pub e: DMat3,
    /// `cam2_from_cam1` with unit translation.
    pub pose: Pose,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    pub hypotheses: u32,
    /// Other locally optimised poses, more than 5 degrees from `pose`, with
    /// at least 80% of its inliers: what an ambiguous configuration (points
    /// on a critical surface, a plane) also allows. Dense matching picks.
    pub alternatives: Vec<Pose>,
}

/// Which backend generates and scores the hypotheses.
#[derive(Clone, Copy)]
pub enum Backend<'a> {
    Gpu(&'a GpuContext),
    Cpu,
}

fn required_hypotheses(inlier_ratio: f64, confidence: f64) -> f64 {
    let w8 = inlier_ratio.clamp(1e-9, 1.0).powi(8);
    if w8 >= 1.0 - 1e-12 {
        return 1.0;
    }
    (1.0 - confidence).ln() / (1.0 - w8).ln()
}

/// Local optimisation of a hypothesis: decompose it, then alternate inlier
/// selection (first at twice the threshold, to gather support around a
/// rough model) with Levenberg-Marquardt over the five pose parameters.
/// Minimal 8-point samples of near-planar points (a floor) are noisy, and
/// so is the linear solution on their inliers; the five-parameter
/// refinement is not. Returns the essential matrix, its pose and MSAC cost.
fn local_optimise(p: &Problem, e: DMat3, th2: f64, threshold_deg: f64) -> (DMat3, Pose, f64) {
    let pick = |mask: &[bool]| -> (Vec<DVec3>, Vec<DVec3>) {
        p.u1.iter().zip(&p.u2).zip(mask).filter(|(_, m)| **m).map(|((a, b), _)| (*a, *b)).unzip()
    };
    let (a, b) = pick(&p.inliers(&e, 4.0 * th2));
    let (mut pose, _) = essential::decompose(&e, &a, &b);
    let (mut best_e, mut best_cost) = (e, p.score(&e, th2).0);
    let mut best_pose = pose;
    for (k, widen) in [4.0, 1.0, 1.0].into_iter().enumerate() {
        let em = crate::scene::camera::epipolar::essential(&pose);
        let (a, b) = pick(&p.inliers(if k == 0 { &e } else { &em }, widen * th2));
        if a.len() < 8 {
            break;
        }
        pose = super::relative_pose::refine(&pose, &a, &b, threshold_deg);
        let e2 = crate::scene::camera::epipolar::essential(&pose);
        // The epipolar residual cannot see cheirality, so the refinement can
        // slide into a pose that puts points behind a camera: re-decompose.
        pose = essential::decompose(&e2, &a, &b).0;
        let (c2, _) = p.score(&e2, th2);
        if c2 < best_cost {
            (best_e, best_cost, best_pose) = (e2, c2, pose);
        }
    }
    (best_e, best_pose, best_cost)
}

/// The essential matrix and relative pose best supported by the
/// correspondences, or `None` with fewer than `min_inliers` inliers.
pub fn estimate(backend: Backend<'_>, p: &Problem, opts: &RansacOptions) -> Result<Option<TwoView>> {
    if p.len() < opts.min_inliers.max(8) {
        return Ok(None);
    }
    let th2 = crate::scene::camera::epipolar::sin2_threshold(opts.threshold_deg);
    let buf = match backend {
        Backend::Gpu(ctx) => Some(upload_bearings(ctx, p)?),
        Backend::Cpu => None,
    };
    let mut best: Option<(DMat3, Pose, f64)> = None;
    let mut best_inliers = 0usize;
    let mut optimised: Vec<(Pose, usize)> = vec![];
    let mut drawn = 0u32;
    while drawn < opts.max_hypotheses {
        let count = opts.batch.min(opts.max_hypotheses - drawn);
        let hyps = match (backend, &buf) {
            (Backend::Gpu(ctx), Some(b)) => hypotheses_gpu_on(ctx, p, b, opts.seed, drawn, count, th2)?,
            _ => hypotheses_cpu(p, opts.seed, drawn, count, th2),
        };
        drawn += count;
        // The few cheapest of the batch get local optimisation (lowest cost
        // first, ties to the lowest index: deterministic).
        let mut order: Vec<usize> = (0..hyps.len()).filter(|&i| hyps[i].valid == 1).collect();
        order.sort_by(|&i, &j| hyps[i].cost.total_cmp(&hyps[j].cost).then(i.cmp(&j)));
        for &i in order.iter().take(3) {
            let (e, pose, cost) = local_optimise(p, hyps[i].essential(), th2, opts.threshold_deg);
            optimised.push((pose, p.score(&e, th2).1));
            if best.as_ref().is_none_or(|b| cost < b.2) {
                best = Some((e, pose, cost));
                best_inliers = p.score(&e, th2).1;
            }
        }
        if best_inliers > 0 && drawn as f64 >= required_hypotheses(best_inliers as f64 / p.len() as f64, opts.confidence) {
            break;
        }
    }
    let Some((e, pose, _)) = best else { return Ok(None) };
    let inliers = p.inliers(&e, th2);
    let num_inliers = inliers.iter().filter(|&&m| m).count();
    if num_inliers < opts.min_inliers {
        return Ok(None);
    }
    let differs = |a: &Pose, b: &Pose| a.relative_pose_difference_deg(b) > 5.0;
    let mut alternatives: Vec<Pose> = vec![];
    optimised.sort_by_key(|o| std::cmp::Reverse(o.1));
    for (q, n) in optimised {
        if n as f64 >= 0.8 * num_inliers as f64
            && differs(&q, &pose)
            && alternatives.iter().all(|x| differs(x, &q))
            && alternatives.len() < 3
        {
            alternatives.push(q);
        }
    }
    Ok(Some(TwoView { e, pose, inliers, num_inliers, hypotheses: drawn, alternatives }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sfm::essential::tests::scene;

    #[test]
    fn samples_are_distinct_and_reproducible() {
        for h in 0..200 {
            let s = sample8(7, h, 9);
            let mut t = s.to_vec();
            t.sort();
            t.dedup();
            assert_eq!(t.len(), 8, "{s:?}");
            assert_eq!(s, sample8(7, h, 9));
        }
        assert_ne!(sample8(7, 0, 1000), sample8(8, 0, 1000));
    }

    #[test]
    fn cpu_ransac_finds_the_pose_among_half_outliers() {
        let (rel, mut u1, mut u2) = scene(120, 5);
        // The first half get the bearing of another point.
        u2[..60].rotate_left(17);
        // Add angular noise of ~0.05 degrees.
        for (k, u) in u1.iter_mut().enumerate() {
            let d = DVec3::new((k as f64 * 1.3).sin(), (k as f64 * 2.1).cos(), (k as f64 * 0.7).sin()) * 0.0008;
            *u = (*u + d).normalize();
        }
        let p = Problem::new(u1, u2);
        let r = estimate(Backend::Cpu, &p, &RansacOptions { batch: 512, ..Default::default() }).unwrap().unwrap();
        assert!(r.num_inliers >= 55, "{}", r.num_inliers);
        assert!(r.pose.rotation_angle_to(&rel) < 0.2f64.to_radians());
        let t_err = r.pose.translation.angle_between(rel.translation.normalize()).to_degrees();
        assert!(t_err < 1.0, "{t_err}");
    }
}
