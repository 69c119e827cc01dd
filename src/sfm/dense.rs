//! `wgsl/dense_epipolar.wgsl`: dense matching along epipolar great circles,
//! once a pair has a relative pose. A grid of query pixels in image A is
//! searched along the feasible arc of its epipolar circle in B by NCC of
//! tangent-plane patches; the winners are searched back from B to A, and
//! only matches that return to their query (left-right consistency) and
//! have a distinct peak are kept. The CPU twin (`search_cpu`) runs the same
//! algorithm in f64.

use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::raster::{PixelFormat, Raster};
use crate::resample::lum_quads::{self, sample_lum};
use crate::scene::camera::{Erp, Pose};
use crate::scene::matches::PixelMatch;
use anyhow::{bail, Result};
use glam::{DVec3, Vec4};

pub const RADIUS: i32 = 3;
const TAPS: usize = 49;
const MIN_ALPHA: f64 = 0.99;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        pub height: u32,
        pub n_queries: u32,
        pub max_steps: u32,
        pub patch_step: f32,
        pub sweep_step: f32,
        pub min_std: f32,
        pub epipole_margin: f32,
        pub exclusion: u32,
        /// 1: the kernel only says which queries a sweep would search (`valid`) and how far (`steps`).
        pub probe: u32,
        /// `SweepSettings::stride`.
        pub stride: u32,
        pub _pad: u32,
    }
}

/// `PoseJob` in `wgsl/common/pose_job.wgsl`: one pose of a batch, and the
/// layers of its two panoramas in the images texture.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PoseJob {
    pub rot: [[f32; 4]; 3],
    pub trans: [f32; 4],
    pub layers: [u32; 4],
}

impl PoseJob {
    /// Queries in layer `from`, searched in layer `to`; `rel` is `to`'s camera from `from`'s.
    pub fn new(rel: &Pose, (from, to): (u32, u32)) -> Self {
        let r = rel.rotation.transpose(); // rows of R as columns
        let row = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
        let t = rel.translation;
        Self {
            rot: [row(r.x_axis), row(r.y_axis), row(r.z_axis)],
            trans: [t.x as f32, t.y as f32, t.z as f32, 0.0],
            layers: [from, to, 0, 0],
        }
    }
}

/// One pose's share of a batched dispatch: `items` (query bearings, or
/// matches to refine) in the panorama of layer `layers.0`, searched in
/// layer `layers.1`, with `rel` = the second's camera from the first's.
#[derive(Clone, Copy, Debug)]
pub struct Job<'a, T> {
    pub rel: Pose,
    pub layers: (u32, u32),
    pub items: &'a [T],
}

/// The jobs' poses, and every item with its job's index.
fn flatten<'a, T>(jobs: &[Job<'a, T>]) -> (Vec<PoseJob>, Vec<(f32, &'a T)>) {
    let poses = jobs.iter().map(|j| PoseJob::new(&j.rel, j.layers)).collect();
    let items = jobs.iter().enumerate().flat_map(|(k, j)| j.items.iter().map(move |x| (k as f32, x))).collect();
    (poses, items)
}

/// The jobs' poses, and every query with its job's index in w.
fn flat_queries(jobs: &[Job<DVec3>]) -> (Vec<PoseJob>, Vec<Vec4>) {
    let (poses, items) = flatten(jobs);
    (poses, items.iter().map(|(k, u)| u.as_vec3().extend(*k)).collect())
}

/// Per-job slices of results given in the jobs' order.
fn split<T: Clone, U>(flat: &[T], jobs: &[Job<U>]) -> Vec<Vec<T>> {
    let mut at = 0;
    jobs.iter()
        .map(|j| {
            at += j.items.len();
            flat[at - j.items.len()..at].to_vec()
        })
        .collect()
}

/// `DenseMatch` in the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SweepResult {
    /// Matched bearing in image 2; `dir[3]` is its NCC.
    pub dir: [f32; 4],
    pub second: f32,
    pub alpha: f32,
    pub valid: u32,
    pub steps: u32,
}

impl SweepResult {
    pub fn bearing(&self) -> DVec3 {
        DVec3::new(self.dir[0] as f64, self.dir[1] as f64, self.dir[2] as f64)
    }
    pub fn ncc(&self) -> f32 {
        self.dir[3]
    }
}

pub struct DenseEpipolar;

impl Kernel for DenseEpipolar {
    const SPEC: KernelSpec = KernelSpec {
        name: "dense_epipolar",
        entry: "main",
        storage: &[Access::Texture, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["images", "jobs", "queries", "out"],
    };
    type Params = Params;
}

/// Search settings, in angles so that they do not depend on the image size.
#[derive(Clone, Copy, Debug)]
pub struct SweepSettings {
    pub patch_step: f64,
    pub sweep_step: f64,
    pub min_std: f64,
    pub epipole_margin: f64,
    pub exclusion: u32,
    /// 1 scores every step of the arc. 2 scores every other step, then the
    /// best one's two neighbours (the peak may move to one of them): about
    /// half the work, with the best away from the peak taken over the
    /// coarse steps only.
    pub stride: u32,
}

impl SweepSettings {
    /// One ERP pixel of a `width`-wide image per patch tap and per step.
    pub fn for_width(width: u32) -> Self {
        let px = std::f64::consts::TAU / width as f64;
        Self { patch_step: px, sweep_step: px, min_std: 0.02, epipole_margin: 3f64.to_radians(), exclusion: 3, stride: 1 }
    }
}

/// Two same-sized RGBA8 panoramas: layers 0 and 1 of the texture the kernels read.
pub struct ImagePair<'a> {
    pub a: &'a Raster,
    pub b: &'a Raster,
}

impl ImagePair<'_> {
    /// The luminance quads of both panoramas: `a` in layer 0, `b` in layer 1.
    pub fn upload(&self, ctx: &GpuContext) -> Result<gpu::GpuTexture> {
        self.check()?;
        let mut words = self.a.words.clone();
        words.extend_from_slice(&self.b.words);
        lum_quads::upload(ctx, &words, self.a.width, self.a.height)
    }

    fn check(&self) -> Result<()> {
        if self.a.format != PixelFormat::Rgba8 || self.b.format != PixelFormat::Rgba8 {
            bail!("dense matching needs RGBA8 panoramas");
        }
        if (self.a.width, self.a.height) != (self.b.width, self.b.height) {
            bail!(
                "dense matching needs two panoramas of one size, got {}x{} and {}x{}",
                self.a.width,
                self.a.height,
                self.b.width,
                self.b.height
            );
        }
        Ok(())
    }
}

fn params(width: u32, height: u32, n: usize, s: &SweepSettings) -> Params {
    Params {
        width,
        height,
        n_queries: n as u32,
        max_steps: (std::f64::consts::PI / s.sweep_step).ceil() as u32,
        patch_step: s.patch_step as f32,
        sweep_step: s.sweep_step as f32,
        min_std: s.min_std as f32,
        epipole_margin: s.epipole_margin as f32,
        exclusion: s.exclusion,
        probe: 0,
        stride: s.stride,
        _pad: 0,
    }
}

/// GPU sweep of `queries` (bearings in image `a`) into image `b`, with `rel` = `b_from_a`.
pub fn search_gpu(ctx: &GpuContext, images: &ImagePair, rel: &Pose, queries: &[DVec3], s: &SweepSettings) -> Result<Vec<SweepResult>> {
    if queries.is_empty() {
        images.check()?;
        return Ok(vec![]);
    }
    let img = images.upload(ctx)?;
    let job = Job { rel: *rel, layers: (0, 1), items: queries };
    Ok(search_batch(ctx, &img, (images.a.width, images.a.height), &[job], s)?.remove(0))
}

/// Buffers of one sweep dispatch: the parameters, the jobs' poses, the
/// queries (each with its job's index) and the output.
pub struct SweepBuffers {
    pub params: Params,
    pub poses: gpu::GpuBuffer,
    pub queries: gpu::GpuBuffer,
    pub out: gpu::GpuBuffer,
}

impl SweepBuffers {
    pub fn new(ctx: &GpuContext, (width, height): (u32, u32), poses: &[PoseJob], queries: &[Vec4], s: &SweepSettings) -> Result<Self> {
        Ok(Self {
            params: params(width, height, queries.len(), s),
            poses: gpu::buffer::upload_array(ctx, "dense poses", poses)?,
            queries: gpu::buffer::upload_array(ctx, "dense queries", queries)?,
            out: gpu::buffer::storage_zeroed(ctx, "dense matches", queries.len() as u64 * 32)?,
        })
    }

    /// The jobs' queries, flattened.
    pub fn for_jobs(ctx: &GpuContext, size: (u32, u32), jobs: &[Job<DVec3>], s: &SweepSettings) -> Result<Self> {
        let (poses, q) = flat_queries(jobs);
        Self::new(ctx, size, &poses, &q, s)
    }

    /// The bindings after the images, in the kernel's order.
    pub fn binds<'a>(&'a self, img: &'a gpu::GpuTexture) -> [gpu::Bind<'a>; 4] {
        [img.into(), (&self.poses).into(), (&self.queries).into(), (&self.out).into()]
    }
}

fn check_stride(s: &SweepSettings) -> Result<()> {
    if !(1..=2).contains(&s.stride) {
        bail!("dense sweep stride {}: give 1 (every step) or 2 (every other step, then the peak's neighbours)", s.stride);
    }
    Ok(())
}

/// One dispatch over `queries` (xyz: bearing, w: job index), `probe` as in `Params`.
fn dispatch_flat(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    size: (u32, u32),
    poses: &[PoseJob],
    queries: &[Vec4],
    s: &SweepSettings,
    probe: bool,
) -> Result<Vec<SweepResult>> {
    check_stride(s)?;
    if queries.is_empty() {
        return Ok(vec![]);
    }
    let mut b = SweepBuffers::new(ctx, size, poses, queries, s)?;
    b.params.probe = probe as u32;
    ctx.run_bound::<DenseEpipolar>(&b.params, &b.binds(img), Workgroups::for_items(queries.len() as u64, 64))?;
    Ok(bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &b.out, b.out.size)?))
}

/// The sweep of every query of every job in one dispatch, `probe` as in
/// `Params`, results in the jobs' order; `search_batch` sweeps only the
/// queries a probe keeps.
pub fn dispatch_all(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    size: (u32, u32),
    jobs: &[Job<DVec3>],
    s: &SweepSettings,
    probe: bool,
) -> Result<Vec<SweepResult>> {
    let (poses, q) = flat_queries(jobs);
    dispatch_flat(ctx, img, size, &poses, &q, s, probe)
}

/// What the kernel writes for a query it does not match.
const NO_MATCH: SweepResult = SweepResult { dir: [0.0; 4], second: -1.0, alpha: 0.0, valid: 0, steps: 0 };

/// The sweeps of many poses (of one pair or of many) in two dispatches,
/// compacted: a probe finds the queries with a textured patch and an arc
/// to search, and only those are swept, each job's longest arcs first, so
/// that the lanes of a SIMD group loop alike. Each query's result is the one a
/// dispatch of its job alone gives it, bit for bit (queries are
/// independent). Results per job, in the jobs' order.
pub fn search_batch(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    size: (u32, u32),
    jobs: &[Job<DVec3>],
    s: &SweepSettings,
) -> Result<Vec<Vec<SweepResult>>> {
    let (poses, queries) = flat_queries(jobs);
    let probe = dispatch_flat(ctx, img, size, &poses, &queries, s, true)?;
    // Longest arcs first within each job; jobs stay apart, so that a SIMD
    // group's lanes read one pair's panoramas near each other.
    let mut order: Vec<usize> = (0..queries.len()).filter(|&i| probe[i].valid == 1 && probe[i].steps > 0).collect();
    order.sort_by_key(|&i| (queries[i].w as u32, std::cmp::Reverse(probe[i].steps)));
    crate::timing::count("dense.queries_swept", order.len() as u64);
    crate::timing::count("dense.queries_probed", queries.len() as u64);
    // NCC evaluations of the sweep (steps of the arcs, before any stride).
    crate::timing::count("dense.sweep_steps", order.iter().map(|&i| probe[i].steps as u64).sum());
    let active: Vec<Vec4> = order.iter().map(|&i| queries[i]).collect();
    let swept = dispatch_flat(ctx, img, size, &poses, &active, s, false)?;
    let mut out = vec![NO_MATCH; queries.len()];
    for (&i, r) in order.iter().zip(swept) {
        out[i] = r;
    }
    Ok(split(&out, jobs))
}

/// The query patch around `u` on axes `(a, n)`, zero-mean and unit-norm;
/// `None` when it touches the mask or its std is below `min_std`.
fn patch_cpu(img: &Raster, erp: &Erp, u: DVec3, a: DVec3, n: DVec3, step: f64, min_std: f64) -> Option<[f64; TAPS]> {
    let mut pa = [0.0f64; TAPS];
    let mut covered = true;
    let mut k = 0;
    for j in -RADIUS..=RADIUS {
        for i in -RADIUS..=RADIUS {
            let v = sample_lum(img, erp, u + (a * i as f64 + n * j as f64) * step);
            covered &= v.1 >= MIN_ALPHA;
            pa[k] = v.0;
            k += 1;
        }
    }
    let mean = pa.iter().sum::<f64>() / TAPS as f64;
    pa.iter_mut().for_each(|v| *v -= mean);
    let ss: f64 = pa.iter().map(|v| v * v).sum();
    if !covered || ss < 1e-10 || (ss / TAPS as f64).sqrt() < min_std {
        return None;
    }
    pa.iter_mut().for_each(|v| *v /= ss.sqrt());
    Some(pa)
}

/// NCC of a normalised query patch against the patch of `img` around `u`.
fn ncc_cpu(pa: &[f64; TAPS], img: &Raster, erp: &Erp, u: DVec3, a: DVec3, n: DVec3, step: f64) -> f64 {
    let (mut sb, mut sbb, mut sab, mut cov) = (0.0, 0.0, 0.0, true);
    // Relative to the centre tap, as the kernels do (see their comment).
    let r = sample_lum(img, erp, u).0;
    let mut m = 0;
    for j in -RADIUS..=RADIUS {
        for i in -RADIUS..=RADIUS {
            let v = sample_lum(img, erp, u + (a * i as f64 + n * j as f64) * step);
            cov &= v.1 >= MIN_ALPHA;
            let d = v.0 - r;
            sb += d;
            sbb += d * d;
            sab += pa[m] * d;
            m += 1;
        }
    }
    let var_b = sbb - sb * sb / TAPS as f64;
    if cov && var_b > 1e-10 {
        sab / var_b.max(1e-20).sqrt()
    } else {
        -1.0
    }
}

/// A query's sweep set-up, as the kernel makes it before its loop (f64).
struct QuerySetup {
    pa: [f64; TAPS],
    ru1: DVec3,
    w: DVec3,
    n2: DVec3,
    total: f64,
    steps: u32,
}

/// `None` where the kernel gives up on the query before sweeping: too near
/// an epipole, or a patch that is masked or flat.
fn setup_cpu(images: &ImagePair, erp: &Erp, rel: &Pose, q: DVec3, s: &SweepSettings) -> Option<QuerySetup> {
    let max_steps = (std::f64::consts::PI / s.sweep_step).ceil() as u32;
    let (rot, t) = (rel.rotation, rel.translation);
    let u1 = q.normalize();
    let c2 = -(rot.transpose() * t);
    let tn = t.length();
    let cr = u1.cross(c2);
    if tn <= 0.0 || cr.length() < s.epipole_margin.sin() * tn {
        return None;
    }
    let n1 = cr.normalize();
    let a1 = n1.cross(u1);
    let pa = patch_cpu(images.a, erp, u1, a1, n1, s.patch_step, s.min_std)?;
    let ru1 = rot * u1;
    let that = t / tn;
    let total = ru1.dot(that).clamp(-1.0, 1.0).acos();
    let w = (that - ru1 * that.dot(ru1)).normalize();
    let steps = max_steps.min(((total - s.epipole_margin) / s.sweep_step).max(0.0) as u32);
    Some(QuerySetup { pa, ru1, w, n2: rot * n1, total, steps })
}

/// CPU reference of the kernel's probe: `valid` and `steps` of the queries a sweep would search.
pub fn probe_cpu(images: &ImagePair, rel: &Pose, queries: &[DVec3], s: &SweepSettings) -> Result<Vec<SweepResult>> {
    images.check()?;
    let erp = Erp::new(images.a.width, images.a.height);
    Ok(queries
        .iter()
        .map(|q| match setup_cpu(images, &erp, rel, *q, s) {
            Some(u) => SweepResult { valid: 1, steps: u.steps, ..NO_MATCH },
            None => NO_MATCH,
        })
        .collect())
}

/// CPU reference of the kernel (f64).
pub fn search_cpu(images: &ImagePair, rel: &Pose, queries: &[DVec3], s: &SweepSettings) -> Result<Vec<SweepResult>> {
    images.check()?;
    let erp = Erp::new(images.a.width, images.a.height);
    Ok(queries
        .iter()
        .map(|q| {
            let Some(QuerySetup { pa, ru1, w, n2, total, steps }) = setup_cpu(images, &erp, rel, *q, s) else {
                return NO_MATCH;
            };
            let step_ncc = |st: u32| {
                let alpha = st as f64 * s.sweep_step;
                let u2 = ru1 * alpha.cos() + w * alpha.sin();
                let scale = s.patch_step * (total - alpha).sin() / total.sin();
                let a2 = n2.cross(u2).normalize();
                ncc_cpu(&pa, images.b, &erp, u2, a2, n2, scale)
            };
            let (mut best, mut best_s, mut second, mut prev, mut before, mut after) = (-2.0, 0u32, -2.0f64, -2.0, -2.0, -2.0);
            let stride = if steps < s.stride { 1 } else { s.stride };
            for st in (stride..=steps).step_by(stride as usize) {
                let ncc = step_ncc(st);
                if st == best_s + stride {
                    after = ncc;
                }
                if ncc > best {
                    if st > best_s + s.exclusion {
                        second = second.max(best);
                    }
                    (best, best_s, before, after) = (ncc, st, prev, -2.0);
                } else if st > best_s + s.exclusion {
                    second = second.max(ncc);
                }
                prev = ncc;
            }
            if best_s == 0 {
                return NO_MATCH;
            }
            if stride == 2 {
                let lo = if best_s > 1 { step_ncc(best_s - 1) } else { -2.0 };
                let hi = if best_s < steps { step_ncc(best_s + 1) } else { -2.0 };
                if lo > best && lo >= hi {
                    (after, best, best_s) = (best, lo, best_s - 1);
                } else if hi > best {
                    (before, best, best_s) = (best, hi, best_s + 1);
                } else {
                    (before, after) = (lo, hi);
                }
            }
            let den = before - 2.0 * best + after;
            let delta = if before > -2.0 && after > -2.0 && den < 0.0 { (0.5 * (before - after) / den).clamp(-0.5, 0.5) } else { 0.0 };
            let alpha = (best_s as f64 + delta) * s.sweep_step;
            let u2 = ru1 * alpha.cos() + w * alpha.sin();
            SweepResult {
                dir: [u2.x as f32, u2.y as f32, u2.z as f32, best as f32],
                second: second as f32,
                alpha: alpha as f32,
                valid: 1,
                steps,
            }
        })
        .collect())
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct RefineParams {
        pub width: u32,
        pub height: u32,
        pub n: u32,
        pub search: i32,
        pub patch_step: f32,
        pub offset_step: f32,
        pub _pad: [u32; 2],
    }
}

/// `Refined` in `wgsl/patch_refine.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Refined {
    /// Refined bearing in image 2; `dir[3]` is its NCC.
    pub dir: [f32; 4],
    /// Offset from the input along the patch axes (a2, n2), radians.
    pub shift: [f32; 2],
    pub valid: u32,
    pub _pad: u32,
}

impl Refined {
    pub fn bearing(&self) -> DVec3 {
        DVec3::new(self.dir[0] as f64, self.dir[1] as f64, self.dir[2] as f64)
    }
}

pub struct PatchRefine;

impl Kernel for PatchRefine {
    const SPEC: KernelSpec = KernelSpec {
        name: "patch_refine",
        entry: "main",
        storage: &[Access::Texture, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["images", "jobs", "pairs", "out"],
    };
    type Params = RefineParams;
}

/// Search window of the refinement: offsets `-search..=search` of `offset_step` radians per axis.
#[derive(Clone, Copy, Debug)]
pub struct RefineSettings {
    pub patch_step: f64,
    pub offset_step: f64,
    pub search: i32,
}

impl RefineSettings {
    /// +-2.5 pixels of a `width`-wide ERP in half-pixel steps.
    pub fn for_width(width: u32) -> Self {
        let px = std::f64::consts::TAU / width as f64;
        Self { patch_step: px, offset_step: 0.5 * px, search: 5 }
    }
}

/// Most offsets per axis the kernel's score array holds.
pub const MAX_REFINE_SEARCH: i32 = 6;

fn refine_params(width: u32, height: u32, n: usize, r: &RefineSettings) -> RefineParams {
    RefineParams {
        width,
        height,
        n: n as u32,
        search: r.search.clamp(1, MAX_REFINE_SEARCH),
        patch_step: r.patch_step as f32,
        offset_step: r.offset_step as f32,
        _pad: [0; 2],
    }
}

/// Buffers of one refinement dispatch: the parameters, the jobs' poses,
/// the matches (u1 with its job's index, then u2) and the output.
pub struct RefineBuffers {
    pub params: RefineParams,
    pub poses: gpu::GpuBuffer,
    pub pairs: gpu::GpuBuffer,
    pub out: gpu::GpuBuffer,
}

impl RefineBuffers {
    pub fn for_jobs(ctx: &GpuContext, (width, height): (u32, u32), jobs: &[Job<(DVec3, DVec3)>], r: &RefineSettings) -> Result<Self> {
        let (poses, items) = flatten(jobs);
        let data: Vec<Vec4> = items.iter().flat_map(|(k, (a, b))| [a.as_vec3().extend(*k), b.as_vec3().extend(0.0)]).collect();
        Ok(Self {
            params: refine_params(width, height, items.len(), r),
            poses: gpu::buffer::upload_array(ctx, "refine poses", &poses)?,
            pairs: gpu::buffer::upload_array(ctx, "refine pairs", &data)?,
            out: gpu::buffer::storage_zeroed(ctx, "refined", items.len() as u64 * 32)?,
        })
    }

    /// The bindings after the images, in the kernel's order.
    pub fn binds<'a>(&'a self, img: &'a gpu::GpuTexture) -> [gpu::Bind<'a>; 4] {
        [img.into(), (&self.poses).into(), (&self.pairs).into(), (&self.out).into()]
    }
}

/// The refinement of many poses' matches in one dispatch; results per job,
/// in the jobs' order, each the one a dispatch of its job alone gives.
pub fn refine_batch(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    size: (u32, u32),
    jobs: &[Job<(DVec3, DVec3)>],
    r: &RefineSettings,
) -> Result<Vec<Vec<Refined>>> {
    let n: usize = jobs.iter().map(|j| j.items.len()).sum();
    if n == 0 {
        return Ok(jobs.iter().map(|_| vec![]).collect());
    }
    crate::timing::count("dense.refined_matches", n as u64);
    let t0 = std::time::Instant::now();
    let b = RefineBuffers::for_jobs(ctx, size, jobs, r)?;
    ctx.run_bound::<PatchRefine>(&b.params, &b.binds(img), Workgroups::for_items(n as u64, 64))?;
    let refined: Vec<Refined> = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &b.out, b.out.size)?);
    log::debug!("refined {n} matches of {} poses in {:.4} s", jobs.len(), t0.elapsed().as_secs_f64());
    Ok(split(&refined, jobs))
}

/// GPU 2D refinement of matches `(u1 in a, u2 in b)`, with `rel` = `b_from_a` framing the patches.
pub fn refine_gpu(ctx: &GpuContext, images: &ImagePair, rel: &Pose, pairs: &[(DVec3, DVec3)], r: &RefineSettings) -> Result<Vec<Refined>> {
    let img = images.upload(ctx)?;
    let job = Job { rel: *rel, layers: (0, 1), items: pairs };
    Ok(refine_batch(ctx, &img, (images.a.width, images.a.height), &[job], r)?.remove(0))
}

/// CPU reference of `patch_refine` (f64).
pub fn refine_cpu(images: &ImagePair, rel: &Pose, pairs: &[(DVec3, DVec3)], r: &RefineSettings) -> Result<Vec<Refined>> {
    images.check()?;
    let erp = Erp::new(images.a.width, images.a.height);
    let search = r.search.clamp(1, MAX_REFINE_SEARCH);
    let (rot, t) = (rel.rotation, rel.translation);
    let fail = |u2: DVec3, ncc: f64| Refined { dir: [u2.x as f32, u2.y as f32, u2.z as f32, ncc as f32], ..Default::default() };
    Ok(pairs
        .iter()
        .map(|(u1, u2)| {
            let (u1, u2) = (u1.normalize(), u2.normalize());
            let c2 = -(rot.transpose() * t);
            let cr = u1.cross(c2);
            let depths = super::essential::triangulate_depths(rel, u1, u2);
            let Some((d1, d2)) = depths.filter(|(d1, d2)| *d1 > 0.0 && *d2 > 0.0 && cr.length() >= 1e-6) else {
                return fail(u2, -1.0);
            };
            let n1 = cr.normalize();
            let a1 = n1.cross(u1);
            let n2 = rot * n1;
            let a2 = n2.cross(u2).normalize();
            let scale = r.patch_step * d1 / d2;
            let Some(pa) = patch_cpu(images.a, &erp, u1, a1, n1, r.patch_step, 0.0) else {
                return fail(u2, -1.0);
            };
            let side = (2 * search + 1) as usize;
            let mut scores = vec![0.0; side * side];
            let (mut best, mut bx, mut by) = (-2.0, 0i32, 0i32);
            for oy in -search..=search {
                for ox in -search..=search {
                    let c = u2 + (a2 * ox as f64 + n2 * oy as f64) * r.offset_step;
                    let ncc = ncc_cpu(&pa, images.b, &erp, c, a2, n2, scale);
                    scores[((oy + search) as usize) * side + (ox + search) as usize] = ncc;
                    if ncc > best {
                        (best, bx, by) = (ncc, ox, oy);
                    }
                }
            }
            if bx.abs() == search || by.abs() == search || best <= -1.0 {
                return fail(u2, best);
            }
            let at = ((by + search) as usize) * side + (bx + search) as usize;
            let (l, rr, d, uu) = (scores[at - 1], scores[at + 1], scores[at - side], scores[at + side]);
            let (dx, dy) = (l - 2.0 * best + rr, d - 2.0 * best + uu);
            let fx = if dx < 0.0 { (0.5 * (l - rr) / dx).clamp(-0.5, 0.5) } else { 0.0 };
            let fy = if dy < 0.0 { (0.5 * (d - uu) / dy).clamp(-0.5, 0.5) } else { 0.0 };
            let shift = [(bx as f64 + fx) * r.offset_step, (by as f64 + fy) * r.offset_step];
            let v = (u2 + a2 * shift[0] + n2 * shift[1]).normalize();
            Refined { dir: [v.x as f32, v.y as f32, v.z as f32, best as f32], shift: [shift[0] as f32, shift[1] as f32], valid: 1, _pad: 0 }
        })
        .collect())
}

/// Settings of a dense pair match.
#[derive(Clone, Copy, Debug)]
pub struct DenseOptions {
    /// Width of the working ERP (the input is downsampled to it).
    pub working_width: u32,
    /// Query grid spacing in working pixels.
    pub grid: u32,
    pub min_ncc: f32,
    /// Least gap between the peak and the best NCC away from it.
    pub min_margin: f32,
    /// Left-right tolerance, in working pixels.
    pub lr_tolerance: f64,
    /// Inlier threshold of the re-estimated pose, degrees.
    pub threshold_deg: f64,
    /// The first round's threshold when no pose fits within
    /// `threshold_deg`, degrees: its matches lie on the epipolar circles of
    /// the sparse start pose, whose error they inherit. A doorway pair of
    /// `office` (9 sparse inliers, start pose 0.9 degrees of rotation and 5
    /// of direction off) had 54 of 161 matches within 0.5 degrees and no
    /// fit; within 1.5 it had 136, and the next round at 0.5 degrees
    /// accepted the refitted pose. Only a fallback: fitting every first
    /// round at 1.5 degrees turned `apartment`'s true doorway pose into one
    /// the next round could not confirm, and its mirror won.
    pub fallback_threshold_deg: f64,
    /// Rounds of sweep, 2D refinement and pose re-estimation before the last sweep.
    pub rounds: u32,
    /// A pair whose refined matches agree with one pose less often than this is rejected.
    pub min_inlier_ratio: f64,
    pub min_matches: usize,
    /// A last pass from b's grid too (links pairs into multi-view tracks).
    pub both_ways: bool,
    /// Levelled panoramas: the pose is re-estimated upright (yaw within 5
    /// degrees of the current one, `upright::fit_levelled`) instead of by
    /// free 8-point RANSAC.
    pub levelled: bool,
    /// A round is skipped when the fit before it moved the pose (rotation
    /// or direction) by less than this, degrees: it would sweep nearly the
    /// same circles again. 0: every round runs.
    pub skip_round_deg: f64,
    /// `SweepSettings::stride` of every sweep.
    pub sweep_stride: u32,
}

impl Default for DenseOptions {
    fn default() -> Self {
        Self {
            working_width: 512,
            grid: 4,
            min_ncc: 0.85,
            min_margin: 0.05,
            lr_tolerance: 1.5,
            threshold_deg: 0.5,
            fallback_threshold_deg: 1.5,
            rounds: 1,
            // Doorway pairs see little of each other: on `apartment` the
            // three that join rooms have 81 to 371 dense matches with 47-48%
            // inliers; 100 and 0.5 rejected them all.
            min_inlier_ratio: 0.4,
            min_matches: 60,
            both_ways: true,
            levelled: false,
            skip_round_deg: 0.0,
            sweep_stride: 1,
        }
    }
}

/// Fewest matches a dense round's pose may rest on, whatever the ratio.
const MIN_FIT_INLIERS: usize = 24;

/// The outcome of dense matching one pair.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DensePair {
    /// Refined matches that agree with `pose`, in pixels of the output ERP.
    pub matches: Vec<PixelMatch>,
    /// `b_from_a` re-estimated from the refined dense matches (unit translation).
    pub pose: Pose,
    /// Refined matches before the final inlier test.
    pub candidates: usize,
}

impl DensePair {
    /// The matches counted by parallax under `pose` (the angle between
    /// `R u1` and `u2`): a match with `full_deg` or more counts as one, one
    /// with less in proportion; `full_deg` 0 counts every match as one. A
    /// symmetric room's mirror pose is nearly a pure rotation: its matches
    /// pair each surface with its twin at a similar bearing, with little
    /// parallax, where the true pose's have the baseline's.
    pub fn parallax_support(&self, width: u32, full_deg: f64) -> f64 {
        parallax_support(&self.pose, &self.matches, width, full_deg)
    }
}

/// `matches` (pixels of a `width`-wide ERP) counted by parallax under
/// `pose`, as `DensePair::parallax_support` counts a candidate's.
pub fn parallax_support(pose: &Pose, matches: &[PixelMatch], width: u32, full_deg: f64) -> f64 {
    if full_deg <= 0.0 {
        return matches.len() as f64;
    }
    let erp = Erp::new(width, width / 2);
    matches
        .iter()
        .map(|m| {
            let u1 = erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64);
            let u2 = erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64);
            parallax_weight(pose, u1, u2, full_deg)
        })
        .sum()
}

/// Working panoramas on the GPU (one layer each: those of one pair, or of
/// a batch of pairs) and the query grid, shared by every candidate pose
/// matched against them.
pub struct Working<'a> {
    ctx: &'a GpuContext,
    img: gpu::GpuTexture,
    width: u32,
    height: u32,
    queries: Vec<DVec3>,
}

/// A pass's matches `(u1, refined u2, ncc)`.
type Matches = Vec<(DVec3, DVec3, f32)>;

impl<'a> Working<'a> {
    /// `panoramas` (RGBA8, one size: the working size) as layers `0..`,
    /// and `o`'s query grid over that size.
    pub fn new(ctx: &'a GpuContext, panoramas: &[&Raster], o: &DenseOptions) -> Result<Self> {
        let Some(first) = panoramas.first() else { bail!("dense matching: no panoramas to match") };
        for p in panoramas {
            ImagePair { a: first, b: p }.check()?;
        }
        let erp = Erp::new(first.width, first.height);
        let g = o.grid.max(1);
        let mut queries = vec![];
        for r in (g / 2..first.height).step_by(g as usize) {
            for c in (g / 2..first.width).step_by(g as usize) {
                queries.push(erp.pixel_center_bearing(c, r));
            }
        }
        let words: Vec<u32> = panoramas.iter().flat_map(|p| p.words.iter().copied()).collect();
        let img = lum_quads::upload(ctx, &words, first.width, first.height)?;
        Ok(Working { ctx, img, width: first.width, height: first.height, queries })
    }

    /// One pass per job `(rel, (from, to))`, all in the same five
    /// dispatches: the sweep from the grid of `from` into `to` (`rel` =
    /// `to`'s camera from `from`'s), the left-right check back, then 2D
    /// refinement. Each job's matches `(u1 in from, refined u2 in to, ncc)`.
    fn passes(&self, jobs: &[(Pose, (u32, u32))], o: &DenseOptions) -> Result<Vec<Matches>> {
        let consistent = self.consistent(jobs, o)?;
        let _refine = crate::timing::span("dense.refine");
        let refine_jobs: Vec<Job<(DVec3, DVec3)>> =
            jobs.iter().zip(&consistent).map(|(&(rel, layers), c)| Job { rel, layers, items: c }).collect();
        let refined = refine_batch(self.ctx, &self.img, (self.width, self.height), &refine_jobs, &RefineSettings::for_width(self.width))?;
        Ok(consistent
            .iter()
            .zip(&refined)
            .map(|(c, r)| {
                c.iter()
                    .zip(r)
                    .filter(|(_, f)| f.valid == 1 && f.dir[3] >= o.min_ncc)
                    .map(|((u1, _), f)| (*u1, f.bearing(), f.dir[3]))
                    .collect()
            })
            .collect())
    }

    /// The first half of `passes`: each job's sweep winners `(u1, u2)` that
    /// pass the NCC and margin tests and return to their query when swept
    /// back, before 2D refinement.
    pub fn consistent(&self, jobs: &[(Pose, (u32, u32))], o: &DenseOptions) -> Result<Vec<Vec<(DVec3, DVec3)>>> {
        let size = (self.width, self.height);
        let queries = &self.queries;
        let s = SweepSettings { stride: o.sweep_stride, ..SweepSettings::for_width(self.width) };
        let _sweep = crate::timing::span("dense.sweep");
        let fwd_jobs: Vec<Job<DVec3>> = jobs.iter().map(|&(rel, layers)| Job { rel, layers, items: queries }).collect();
        let fwd = search_batch(self.ctx, &self.img, size, &fwd_jobs, &s)?;
        let keep: Vec<Vec<usize>> = fwd
            .iter()
            .map(|f| {
                (0..queries.len())
                    .filter(|&i| f[i].valid == 1 && f[i].ncc() >= o.min_ncc && f[i].ncc() - f[i].second >= o.min_margin)
                    .collect()
            })
            .collect();
        let back_q: Vec<Vec<DVec3>> = keep.iter().zip(&fwd).map(|(k, f)| k.iter().map(|&i| f[i].bearing()).collect()).collect();
        let back_jobs: Vec<Job<DVec3>> =
            jobs.iter().zip(&back_q).map(|(&(rel, (from, to)), q)| Job { rel: rel.inverse(), layers: (to, from), items: q }).collect();
        let back = search_batch(self.ctx, &self.img, size, &back_jobs, &s)?;
        let tol = o.lr_tolerance * s.sweep_step;
        Ok(keep
            .iter()
            .zip(&back)
            .zip(&fwd)
            .map(|((k, bk), f)| {
                k.iter()
                    .zip(bk)
                    .filter(|(&i, b)| b.valid == 1 && b.bearing().angle_between(queries[i]) <= tol)
                    .map(|(&i, _)| (queries[i], f[i].bearing()))
                    .collect()
            })
            .collect())
    }

    /// The final matches of each `(progress's pose and layers, last)`:
    /// `last` (the sweep from the first panorama), with the sweep from the
    /// second when `both_ways` (all in one batch of passes), kept where they
    /// agree with the pose.
    fn finish_all(&self, done: Vec<(Pose, (u32, u32), Matches)>, o: &DenseOptions, out_width: u32) -> Result<Vec<DensePair>> {
        let _final = crate::timing::span("dense.final");
        // The same grid from the second panorama: with both images' grids
        // matched, a grid pixel of one image links its pairs into multi-view tracks.
        let from_b = if o.both_ways && !done.is_empty() {
            let jobs: Vec<(Pose, (u32, u32))> = done.iter().map(|(pose, (a, b), _)| (pose.inverse(), (*b, *a))).collect();
            self.passes(&jobs, o)?
        } else {
            done.iter().map(|_| vec![]).collect()
        };
        Ok(done.into_iter().zip(from_b).map(|((pose, _, last), back)| finish(pose, last, back, o, out_width)).collect())
    }
}

/// A pair's dense matches under `pose`: `last` (from a) and `from_b` (from
/// b, as `(ub, ua, ncc)`), kept where they agree with `pose`.
fn finish(pose: Pose, mut last: Matches, from_b: Matches, o: &DenseOptions, out_width: u32) -> DensePair {
    let th2 = crate::scene::camera::epipolar::sin2_threshold(o.threshold_deg);
    let out_erp = Erp::new(out_width, out_width / 2);
    last.extend(from_b.into_iter().map(|(ub, ua, ncc)| (ua, ub, ncc)));
    let (u1, u2): (Vec<DVec3>, Vec<DVec3>) = last.iter().map(|m| (m.0, m.1)).unzip();
    let agree = crate::scene::camera::epipolar::inliers(&pose, &u1, &u2, th2);
    let matches: Vec<PixelMatch> = last
        .iter()
        .zip(&agree)
        .filter(|(_, k)| **k)
        .map(|((u1, u2, ncc), _)| {
            let (xa, ya) = out_erp.bearing_to_pixel(*u1);
            let (xb, yb) = out_erp.bearing_to_pixel(*u2);
            PixelMatch { a: [xa as f32, ya as f32], b: [xb as f32, yb as f32], confidence: ncc.clamp(0.0, 1.0) }
        })
        .collect();
    DensePair { candidates: last.len(), matches, pose }
}

/// The fewest final matches a verified pose keeps: what one round's fit
/// needs (`MIN_FIT_INLIERS`) for each direction swept. Each round asks for
/// `min_matches` before its fit, but the final pass keeps only the matches
/// within the threshold of the final pose: a wide pair in a large room was
/// accepted, turned by 94 to 178 degrees, on a handful of them.
fn fewest_final_matches(o: &DenseOptions) -> usize {
    MIN_FIT_INLIERS * if o.both_ways { 2 } else { 1 }
}

/// Dense matches of a pair from an initial relative pose `b_from_a` (the
/// translation scale is irrelevant). `a` and `b` are RGBA8 panoramas at the
/// working size, with alpha 0 where masked. Each round sweeps the epipolar
/// circles of the current pose, refines the winners in 2D, and re-estimates
/// the pose from them (GPU RANSAC); the last sweep keeps the refined matches
/// that agree with the final pose. `None` when the matches do not support
/// one pose: the initial pose was wrong. `start` and `complete` are its two
/// halves, for a caller that drops some candidates after their first round;
/// they take many candidates at once, of one pair or of many, and match
/// them in lockstep, each round of all of them in one batch of dispatches.
pub fn match_pair(ctx: &GpuContext, a: &Raster, b: &Raster, rel: &Pose, o: &DenseOptions, out_width: u32) -> Result<Option<DensePair>> {
    let w = Working::new(ctx, &[a, b], o)?;
    let Some(p) = start(&w, &[(*rel, (0, 1))], o)?.remove(0) else { return Ok(None) };
    Ok(complete(&w, vec![p], o, out_width)?.remove(0))
}

/// A candidate pose part way through `match_pair`: the rounds it has had.
pub struct Progress {
    /// Layers of the pair's two panoramas, a then b, in the `Working`.
    pub layers: (u32, u32),
    /// The pose the next round sweeps: the last round's fit.
    pub pose: Pose,
    /// The last round's refined matches, `(u1, u2, ncc)`.
    last: Matches,
    /// Rounds done.
    pub rounds: u32,
    /// How far the last fit moved the pose, degrees (infinite after a
    /// fallback fit: its matches inherit the start pose's error).
    pub moved_deg: f64,
}

/// The first round of `match_pair` for each start `(b_from_a, (a's layer,
/// b's layer))`; `None` where it rejects the pose.
pub fn start(w: &Working, starts: &[(Pose, (u32, u32))], o: &DenseOptions) -> Result<Vec<Option<Progress>>> {
    let mut ps: Vec<Progress> =
        starts.iter().map(|&(pose, layers)| Progress { layers, pose, last: vec![], rounds: 0, moved_deg: f64::INFINITY }).collect();
    let ok = rounds(w, &mut ps.iter_mut().collect::<Vec<_>>(), o)?;
    Ok(ps.into_iter().zip(ok).map(|(p, ok)| ok.then_some(p)).collect())
}

/// The rounds of `match_pair` after `start`, and its final pass, for each
/// progress. A round is skipped when the last fit moved the pose by less
/// than `DenseOptions::skip_round_deg`: it would sweep the same circles again.
pub fn complete(w: &Working, ps: Vec<Progress>, o: &DenseOptions, out_width: u32) -> Result<Vec<Option<DensePair>>> {
    let mut alive: Vec<Option<Progress>> = ps.into_iter().map(Some).collect();
    let mut settled = vec![false; alive.len()];
    loop {
        for (p, done) in alive.iter().zip(settled.iter_mut()) {
            let Some(p) = p.as_ref().filter(|_| !*done) else { continue };
            if p.rounds > o.rounds {
                *done = true;
            } else if p.moved_deg < o.skip_round_deg {
                log::debug!("dense: round {} skipped: the last fit moved the pose {:.4} deg", p.rounds, p.moved_deg);
                crate::timing::count("dense.rounds_skipped", 1);
                *done = true;
            }
        }
        let mut due: Vec<(usize, &mut Progress)> =
            alive.iter_mut().enumerate().zip(&settled).filter(|(_, d)| !**d).filter_map(|((k, p), _)| p.as_mut().map(|p| (k, p))).collect();
        if due.is_empty() {
            break;
        }
        let ok = rounds(w, &mut due.iter_mut().map(|(_, p)| &mut **p).collect::<Vec<_>>(), o)?;
        let rejected: Vec<usize> = due.iter().zip(ok).filter(|(_, ok)| !ok).map(|((k, _), _)| *k).collect();
        for k in rejected {
            alive[k] = None;
        }
    }
    let done: Vec<(Pose, (u32, u32), Matches)> =
        alive.iter_mut().flatten().map(|p| (p.pose, p.layers, std::mem::take(&mut p.last))).collect();
    let fewest = fewest_final_matches(o);
    let mut finished = w.finish_all(done, o, out_width)?.into_iter().map(|d| {
        let kept = d.matches.len() >= fewest;
        if !kept {
            log::debug!("dense: {} of {} final matches agree with the pose, fewer than {fewest}", d.matches.len(), d.candidates);
        }
        kept.then_some(d)
    });
    Ok(alive.iter().map(|p| p.as_ref().and_then(|_| finished.next().flatten())).collect())
}

/// One round of each progress, all at the same round: one batch of passes
/// over their poses' circles, then a pose fit each. False where the
/// matches do not support one pose.
fn rounds(w: &Working, ps: &mut [&mut Progress], o: &DenseOptions) -> Result<Vec<bool>> {
    let Some(first) = ps.first().map(|p| p.rounds) else { return Ok(vec![]) };
    debug_assert!(ps.iter().all(|p| p.rounds == first), "a batch's progresses are at one round");
    let _timer = RoundTimer(std::time::Instant::now(), first);
    let jobs: Vec<(Pose, (u32, u32))> = ps.iter().map(|p| (p.pose, p.layers)).collect();
    let lasts = w.passes(&jobs, o)?;
    ps.iter_mut()
        .zip(lasts)
        .map(|(p, last)| {
            let round = p.rounds;
            p.rounds += 1;
            p.last = last;
            p.fit(w.ctx, round, o)
        })
        .collect()
}

impl Progress {
    /// The last round's matches that agree with `pose`, counted by parallax
    /// as `DensePair::parallax_support` counts the final ones: the cheap
    /// score by which a caller can drop candidates that cannot win.
    pub fn support(&self, threshold_deg: f64, full_parallax_deg: f64) -> f64 {
        let (u1, u2): (Vec<DVec3>, Vec<DVec3>) = self.last.iter().map(|m| (m.0, m.1)).unzip();
        let agree =
            crate::scene::camera::epipolar::inliers(&self.pose, &u1, &u2, crate::scene::camera::epipolar::sin2_threshold(threshold_deg));
        u1.iter().zip(&u2).zip(&agree).filter(|(_, k)| **k).map(|((a, b), _)| parallax_weight(&self.pose, *a, *b, full_parallax_deg)).sum()
    }

    /// Fit a pose to round `round`'s matches (`last`). False when they do
    /// not support one pose.
    fn fit(&mut self, ctx: &GpuContext, round: u32, o: &DenseOptions) -> Result<bool> {
        use super::ransac::{self, Backend, Problem, RansacOptions};
        let last = &self.last;
        if last.len() < o.min_matches {
            log::debug!("dense: {} matches, fewer than {}", last.len(), o.min_matches);
            return Ok(false);
        }
        // The fit needs only the share of the matches the pair must agree
        // on: asking for `min_matches` inliers as well rejected a thin
        // doorway pair of `tiny` (73 dense matches, 59 agreeing) that the ratio
        // test passes.
        let min_inliers = ((o.min_inlier_ratio * last.len() as f64).ceil() as usize).max(MIN_FIT_INLIERS);
        let (u1, u2): (Vec<DVec3>, Vec<DVec3>) = last.iter().map(|m| (m.0, m.1)).unzip();
        let pose = self.pose;
        let fit = |th: f64| -> Result<Option<(Pose, usize)>> {
            Ok(if o.levelled {
                let uo = super::upright::UprightOptions { threshold_deg: th, min_inliers, ..Default::default() };
                super::upright::fit_levelled(&u1, &u2, super::upright::yaw_of(&pose.rotation), 5.0, &uo)
                    .map(|(p, m)| (p, m.iter().filter(|k| **k).count()))
            } else {
                let ro = RansacOptions { threshold_deg: th, min_inliers, ..Default::default() };
                ransac::estimate(Backend::Gpu(ctx), &Problem::new(u1.clone(), u2.clone()), &ro)?.map(|tv| (tv.pose, tv.num_inliers))
            })
        };
        let fit_span = crate::timing::span("dense.fit");
        let mut fitted = fit(o.threshold_deg)?;
        let mut fallback = false;
        if fitted.is_none() && round == 0 && round < o.rounds && o.fallback_threshold_deg > o.threshold_deg {
            fitted = fit(o.fallback_threshold_deg)?;
            fallback = fitted.is_some();
            if fallback {
                log::debug!("dense: the start pose's matches fit one pose within {} degrees only", o.fallback_threshold_deg);
            }
        }
        drop(fit_span);
        let Some((fitted, num_inliers)) = fitted else {
            let agree =
                crate::scene::camera::epipolar::inliers(&pose, &u1, &u2, crate::scene::camera::epipolar::sin2_threshold(o.threshold_deg))
                    .iter()
                    .filter(|k| **k)
                    .count();
            let ncc: f32 = last.iter().map(|m| m.2).sum::<f32>() / last.len() as f32;
            log::debug!("dense: no pose from {} matches ({agree} agree with the start pose, mean ncc {ncc:.3})", last.len());
            return Ok(false);
        };
        let moved_deg = if fallback { f64::INFINITY } else { pose.relative_pose_difference_deg(&fitted) };
        if log::log_enabled!(log::Level::Debug) {
            let ncc: f32 = last.iter().map(|m| m.2).sum::<f32>() / last.len() as f32;
            log::debug!(
                "dense round: {} matches, {} inliers, mean ncc {ncc:.3}; the fit moved the pose {moved_deg:.4} deg",
                last.len(),
                num_inliers
            );
        }
        if (num_inliers as f64) < o.min_inlier_ratio * last.len() as f64 {
            log::debug!("dense: {} of {} matches support one pose", num_inliers, last.len());
            return Ok(false);
        }
        (self.pose, self.moved_deg) = (fitted, moved_deg);
        Ok(true)
    }
}

/// A match's weight in a parallax count under `pose`: the angle between
/// `R u1` and `u2` over `full_deg`, at most one; one when `full_deg` is 0.
pub fn parallax_weight(pose: &Pose, u1: DVec3, u2: DVec3, full_deg: f64) -> f64 {
    if full_deg <= 0.0 {
        return 1.0;
    }
    ((pose.rotation * u1).angle_between(u2) / full_deg.to_radians()).min(1.0)
}

/// Adds a dense round's wall time to `dense.round_K` when the round ends,
/// however it ends (a rejected pair returns from inside it).
struct RoundTimer(std::time::Instant, u32);

impl Drop for RoundTimer {
    fn drop(&mut self) {
        crate::timing::add(&format!("dense.round_{}", self.1), self.0.elapsed().as_secs_f64());
    }
}

/// Dense matches that agree with `rel` held fixed (no re-estimation and no
/// acceptance test): for a pose that loops of pairs chose over the pair's
/// own verdict.
pub fn match_fixed(ctx: &GpuContext, a: &Raster, b: &Raster, rel: &Pose, o: &DenseOptions, out_width: u32) -> Result<DensePair> {
    let w = Working::new(ctx, &[a, b], o)?;
    let first = w.passes(&[(*rel, (0, 1))], o)?.remove(0);
    Ok(w.finish_all(vec![(*rel, (0, 1), first)], o, out_width)?.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::demo::textured_box_erp;
    use glam::DMat3;

    #[test]
    fn the_final_pass_keeps_only_the_matches_that_agree_and_a_handful_is_too_few() {
        // Points in front of both cameras, matched exactly under `pose`: all
        // agree; then all but 5 moved off their epipolar circles.
        let pose = Pose::new(DMat3::from_rotation_y(0.3), DVec3::X);
        let exact: Matches = (0..80)
            .map(|k| {
                let x = DVec3::new((k % 9) as f64 - 4.0, (k % 5) as f64 - 2.0, 6.0 + (k % 7) as f64);
                (x.normalize(), pose.transform(x).normalize(), 0.9)
            })
            .collect();
        let o = DenseOptions::default();
        let fewest = fewest_final_matches(&o);
        assert_eq!(fewest, 2 * MIN_FIT_INLIERS, "both directions are swept by default");
        assert_eq!(fewest_final_matches(&DenseOptions { both_ways: false, ..o }), MIN_FIT_INLIERS);
        assert!(finish(pose, exact.clone(), vec![], &o, 512).matches.len() >= fewest);
        let handful: Matches =
            exact.iter().enumerate().map(|(k, m)| if k < 5 { *m } else { (m.0, (m.1 + DVec3::Y * 0.2).normalize(), m.2) }).collect();
        assert_eq!(finish(pose, handful, vec![], &o, 512).matches.len(), 5, "only the handful agrees");
    }

    #[test]
    fn parallax_support_counts_matches_by_their_parallax() {
        let pose = Pose::new(DMat3::from_rotation_y(0.7), DVec3::X);
        let erp = Erp::new(512, 256);
        let u1 = DVec3::new(0.3, 0.2, 0.9).normalize();
        // u2 at 20, 5 and 0 degrees from R u1, turned about an axis across it.
        let r_u1 = pose.rotation * u1;
        let axis = r_u1.cross(DVec3::Y).normalize();
        let matches: Vec<PixelMatch> = [20.0f64, 5.0, 0.0]
            .iter()
            .map(|deg| {
                let u2 = glam::DQuat::from_axis_angle(axis, deg.to_radians()) * r_u1;
                let (xa, ya) = erp.bearing_to_pixel(u1);
                let (xb, yb) = erp.bearing_to_pixel(u2);
                PixelMatch { a: [xa as f32, ya as f32], b: [xb as f32, yb as f32], confidence: 1.0 }
            })
            .collect();
        let d = DensePair { matches, pose, candidates: 3 };
        // Pixels are f32: a few thousandths of a degree either way.
        assert!((d.parallax_support(512, 10.0) - 1.5).abs() < 1e-3, "{}", d.parallax_support(512, 10.0));
        assert_eq!(d.parallax_support(512, 0.0), 3.0);
        assert!((d.parallax_support(512, 40.0) - 25.0 / 40.0).abs() < 1e-3);
        assert_eq!(DensePair { matches: vec![], pose, candidates: 0 }.parallax_support(512, 10.0), 0.0);
    }

    #[test]
    fn cpu_sweep_finds_true_correspondences_in_a_textured_room() {
        let (ca, cb) = (DVec3::new(0.2, 0.1, -0.3), DVec3::new(1.0, 0.0, 0.4));
        let (pa, pb) = (Pose::from_center(DMat3::IDENTITY, ca), Pose::from_center(DMat3::from_rotation_y(0.4), cb));
        let (a, _) = textured_box_erp(256, &pa);
        let (b, _) = textured_box_erp(256, &pb);
        let rel = crate::scene::camera::relative(&pa, &pb);
        let erp = Erp::new(256, 128);
        let qs: Vec<DVec3> = (0..40).map(|k| erp.pixel_center_bearing((k * 37 + 5) % 256, 20 + (k * 13) % 90)).collect();
        let s = SweepSettings::for_width(256);
        let r = search_cpu(&ImagePair { a: &a, b: &b }, &rel, &qs, &s).unwrap();
        let mut good = 0;
        let mut tried = 0;
        for (q, m) in qs.iter().zip(&r) {
            if m.valid == 0 || m.ncc() < 0.8 {
                continue;
            }
            tried += 1;
            let x = crate::synthetic::demo::textured_box_hit(ca, *q);
            let truth = pb.transform(x).normalize();
            good += (m.bearing().angle_between(truth) < 2.0 * s.sweep_step) as usize;
        }
        assert!(tried >= 20, "{tried}");
        assert!(good as f64 >= 0.9 * tried as f64, "{good}/{tried}");
    }
}
