//! `wgsl/dense_epipolar.wgsl`: dense matching along epipolar great circles,
//! once a pair has a relative pose. A grid of query pixels in image A is
//! searched along the feasible arc of its epipolar circle in B by NCC of
//! tangent-plane patches; the winners are searched back from B to A, and
//! only matches that return to their query (left-right consistency) and
//! have a distinct peak are kept. The CPU twin (`search_cpu`) runs the same
//! algorithm in f64.

use crate::camera::{Erp, Pose};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::raster::{PixelFormat, Raster};
use crate::resample::lum_quads::{self, lum_texel};
use crate::sfm::external::PixelMatch;
use anyhow::{bail, Result};
use glam::{DVec3, Vec4};

pub const RADIUS: i32 = 3;
const TAPS: usize = 49;
const MIN_ALPHA: f64 = 0.99;

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub rot: [[f32; 4]; 3],
    pub trans: [f32; 4],
    pub width: u32,
    pub height: u32,
    pub n_queries: u32,
    pub max_steps: u32,
    pub base1: u32,
    pub base2: u32,
    pub patch_step: f32,
    pub sweep_step: f32,
    pub min_std: f32,
    pub epipole_margin: f32,
    pub exclusion: u32,
    /// 1: the kernel only says which queries a sweep would search (`valid`) and how far (`steps`).
    pub probe: u32,
    /// `SweepSettings::stride`.
    pub stride: u32,
    pub _pad: [u32; 3],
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
        storage: &[Access::Texture, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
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

/// Two same-sized RGBA8 panoramas, one after the other, as the kernel reads them.
pub struct ImagePair<'a> {
    pub a: &'a Raster,
    pub b: &'a Raster,
}

impl ImagePair<'_> {
    /// The luminance quads of both panoramas, `a` then `b` (`b`'s base is
    /// `a.words.len()`, see `wgsl/common/lum_erp.wgsl`).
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

fn params(rel: &Pose, width: u32, height: u32, n: usize, s: &SweepSettings, base1: u32, base2: u32) -> Params {
    let r = rel.rotation.transpose(); // rows of R as columns
    let row = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
    let t = rel.translation;
    Params {
        rot: [row(r.x_axis), row(r.y_axis), row(r.z_axis)],
        trans: [t.x as f32, t.y as f32, t.z as f32, 0.0],
        width,
        height,
        n_queries: n as u32,
        max_steps: (std::f64::consts::PI / s.sweep_step).ceil() as u32,
        base1,
        base2,
        patch_step: s.patch_step as f32,
        sweep_step: s.sweep_step as f32,
        min_std: s.min_std as f32,
        epipole_margin: s.epipole_margin as f32,
        exclusion: s.exclusion,
        probe: 0,
        stride: s.stride,
        _pad: [0; 3],
    }
}

/// GPU sweep of `queries` (bearings in image `a`) into image `b`, with `rel` = `b_from_a`.
pub fn search_gpu(ctx: &GpuContext, images: &ImagePair, rel: &Pose, queries: &[DVec3], s: &SweepSettings) -> Result<Vec<SweepResult>> {
    if queries.is_empty() {
        images.check()?;
        return Ok(vec![]);
    }
    let img = images.upload(ctx)?;
    search_gpu_on(ctx, &img, images.a.width, images.a.height, rel, queries, s, 0, images.a.words.len() as u32)
}

/// Parameters, query buffer and output buffer of one sweep dispatch.
#[allow(clippy::too_many_arguments)]
pub fn sweep_buffers(
    ctx: &GpuContext,
    rel: &Pose,
    width: u32,
    height: u32,
    queries: &[DVec3],
    s: &SweepSettings,
    base1: u32,
    base2: u32,
) -> Result<(Params, gpu::GpuBuffer, gpu::GpuBuffer)> {
    let q: Vec<Vec4> = queries.iter().map(|u| u.as_vec3().extend(0.0)).collect();
    let qb = gpu::buffer::upload_array(ctx, "dense queries", &q)?;
    let out = gpu::buffer::storage_zeroed(ctx, "dense matches", queries.len() as u64 * 32)?;
    Ok((params(rel, width, height, queries.len(), s, base1, base2), qb, out))
}

/// The sweep of every query in one dispatch, `probe` as in `Params`; `search_gpu_on` sweeps only the queries a probe keeps.
#[allow(clippy::too_many_arguments)]
pub fn dispatch_all(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    (width, height): (u32, u32),
    rel: &Pose,
    queries: &[DVec3],
    s: &SweepSettings,
    (base1, base2): (u32, u32),
    probe: bool,
) -> Result<Vec<SweepResult>> {
    if !(1..=2).contains(&s.stride) {
        bail!("dense sweep stride {}: give 1 (every step) or 2 (every other step, then the peak's neighbours)", s.stride);
    }
    if queries.is_empty() {
        return Ok(vec![]);
    }
    let (mut p, qb, out) = sweep_buffers(ctx, rel, width, height, queries, s, base1, base2)?;
    p.probe = probe as u32;
    ctx.run_bound::<DenseEpipolar>(&p, &[img.into(), (&qb).into(), (&out).into()], Workgroups::for_items(queries.len() as u64, 64))?;
    Ok(bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, out.size)?))
}

/// What the kernel writes for a query it does not match.
const NO_MATCH: SweepResult = SweepResult { dir: [0.0; 4], second: -1.0, alpha: 0.0, valid: 0, steps: 0 };

/// The sweep, compacted: a probe finds the queries with a textured patch
/// and an arc to search, and only those are swept, longest arcs first, so
/// that the lanes of a SIMD group loop alike. Each query's result is the
/// one `dispatch_all` gives it, bit for bit (queries are independent).
#[allow(clippy::too_many_arguments)]
fn search_gpu_on(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    width: u32,
    height: u32,
    rel: &Pose,
    queries: &[DVec3],
    s: &SweepSettings,
    base1: u32,
    base2: u32,
) -> Result<Vec<SweepResult>> {
    let probe = dispatch_all(ctx, img, (width, height), rel, queries, s, (base1, base2), true)?;
    let mut order: Vec<usize> = (0..queries.len()).filter(|&i| probe[i].valid == 1 && probe[i].steps > 0).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(probe[i].steps));
    crate::timing::count("dense.queries_swept", order.len() as u64);
    crate::timing::count("dense.queries_probed", queries.len() as u64);
    // NCC evaluations of the sweep (steps of the arcs, before any stride).
    crate::timing::count("dense.sweep_steps", order.iter().map(|&i| probe[i].steps as u64).sum());
    let active: Vec<DVec3> = order.iter().map(|&i| queries[i]).collect();
    let swept = dispatch_all(ctx, img, (width, height), rel, &active, s, (base1, base2), false)?;
    let mut out = vec![NO_MATCH; queries.len()];
    for (&i, r) in order.iter().zip(swept) {
        out[i] = r;
    }
    Ok(out)
}

/// Bilinear luminance and coverage of `img` in direction `d` (twin of `wgsl/common/lum_erp.wgsl`).
pub(crate) fn sample_lum(img: &Raster, erp: &Erp, d: DVec3) -> (f64, f64) {
    let (x, y) = erp.bearing_to_pixel(d);
    let (x, y) = (x - 0.5, y - 0.5);
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let (c, r) = (fx as i64, fy as i64);
    let lerp = |a: (f64, f64), b: (f64, f64), t: f64| (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
    let top = lerp(lum_texel(img, c, r), lum_texel(img, c + 1, r), tx);
    let bot = lerp(lum_texel(img, c, r + 1), lum_texel(img, c + 1, r + 1), tx);
    lerp(top, bot, ty)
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

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RefineParams {
    pub rot: [[f32; 4]; 3],
    pub trans: [f32; 4],
    pub width: u32,
    pub height: u32,
    pub n: u32,
    pub search: i32,
    pub base1: u32,
    pub base2: u32,
    pub patch_step: f32,
    pub offset_step: f32,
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
        storage: &[Access::Texture, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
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

fn refine_params(rel: &Pose, width: u32, height: u32, n: usize, r: &RefineSettings, base1: u32, base2: u32) -> RefineParams {
    let p = params(rel, width, height, n, &SweepSettings::for_width(width), base1, base2);
    RefineParams {
        rot: p.rot,
        trans: p.trans,
        width,
        height,
        n: n as u32,
        search: r.search.clamp(1, MAX_REFINE_SEARCH),
        base1,
        base2,
        patch_step: r.patch_step as f32,
        offset_step: r.offset_step as f32,
    }
}

/// Parameters, match buffer and output buffer of one refinement dispatch.
#[allow(clippy::too_many_arguments)]
pub fn refine_buffers(
    ctx: &GpuContext,
    rel: &Pose,
    width: u32,
    height: u32,
    pairs: &[(DVec3, DVec3)],
    r: &RefineSettings,
    base1: u32,
    base2: u32,
) -> Result<(RefineParams, gpu::GpuBuffer, gpu::GpuBuffer)> {
    let data: Vec<Vec4> = pairs.iter().flat_map(|(a, b)| [a.as_vec3().extend(0.0), b.as_vec3().extend(0.0)]).collect();
    let pb = gpu::buffer::upload_array(ctx, "refine pairs", &data)?;
    let out = gpu::buffer::storage_zeroed(ctx, "refined", pairs.len() as u64 * 32)?;
    Ok((refine_params(rel, width, height, pairs.len(), r, base1, base2), pb, out))
}

#[allow(clippy::too_many_arguments)]
fn refine_gpu_on(
    ctx: &GpuContext,
    img: &gpu::GpuTexture,
    width: u32,
    height: u32,
    rel: &Pose,
    pairs: &[(DVec3, DVec3)],
    r: &RefineSettings,
    base1: u32,
    base2: u32,
) -> Result<Vec<Refined>> {
    if pairs.is_empty() {
        return Ok(vec![]);
    }
    crate::timing::count("dense.refined_matches", pairs.len() as u64);
    let t0 = std::time::Instant::now();
    let (p, pb, out) = refine_buffers(ctx, rel, width, height, pairs, r, base1, base2)?;
    ctx.run_bound::<PatchRefine>(&p, &[img.into(), (&pb).into(), (&out).into()], Workgroups::for_items(pairs.len() as u64, 64))?;
    let refined = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, out.size)?);
    log::debug!("refined {} matches in {:.4} s", pairs.len(), t0.elapsed().as_secs_f64());
    Ok(refined)
}

/// GPU 2D refinement of matches `(u1 in a, u2 in b)`, with `rel` = `b_from_a` framing the patches.
pub fn refine_gpu(ctx: &GpuContext, images: &ImagePair, rel: &Pose, pairs: &[(DVec3, DVec3)], r: &RefineSettings) -> Result<Vec<Refined>> {
    let img = images.upload(ctx)?;
    refine_gpu_on(ctx, &img, images.a.width, images.a.height, rel, pairs, r, 0, images.a.words.len() as u32)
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
        if full_deg <= 0.0 {
            return self.matches.len() as f64;
        }
        let erp = Erp::new(width, width / 2);
        self.matches
            .iter()
            .map(|m| {
                let u1 = erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64);
                let u2 = erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64);
                parallax_weight(&self.pose, u1, u2, full_deg)
            })
            .sum()
    }
}

/// A pair's two working panoramas on the GPU and the query grid, shared
/// by all of the pair's candidate poses.
pub struct Working<'a> {
    ctx: &'a GpuContext,
    img: gpu::GpuTexture,
    width: u32,
    height: u32,
    base_b: u32,
    queries: Vec<DVec3>,
}

impl Working<'_> {
    /// Sweep from a, left-right check from b, then 2D refinement: `(u1, refined u2, ncc)`.
    /// With `from_b` the roles swap: queries are in b and `rel` is `a_from_b`.
    fn pass(&self, rel: &Pose, o: &DenseOptions, r: &RefineSettings, from_b: bool) -> Result<Vec<(DVec3, DVec3, f32)>> {
        let queries = &self.queries;
        let s = SweepSettings { stride: o.sweep_stride, ..SweepSettings::for_width(self.width) };
        let (b1, b2) = if from_b { (self.base_b, 0) } else { (0, self.base_b) };
        let sweep = crate::timing::span("dense.sweep");
        let fwd = search_gpu_on(self.ctx, &self.img, self.width, self.height, rel, queries, &s, b1, b2)?;
        let keep: Vec<usize> = (0..queries.len())
            .filter(|&i| fwd[i].valid == 1 && fwd[i].ncc() >= o.min_ncc && fwd[i].ncc() - fwd[i].second >= o.min_margin)
            .collect();
        let back_q: Vec<DVec3> = keep.iter().map(|&i| fwd[i].bearing()).collect();
        let back = search_gpu_on(self.ctx, &self.img, self.width, self.height, &rel.inverse(), &back_q, &s, b2, b1)?;
        let tol = o.lr_tolerance * s.sweep_step;
        let consistent: Vec<(DVec3, DVec3)> = keep
            .iter()
            .zip(&back)
            .filter(|(&i, bk)| bk.valid == 1 && bk.bearing().angle_between(queries[i]) <= tol)
            .map(|(&i, _)| (queries[i], fwd[i].bearing()))
            .collect();
        drop(sweep);
        let _refine = crate::timing::span("dense.refine");
        let refined = refine_gpu_on(self.ctx, &self.img, self.width, self.height, rel, &consistent, r, b1, b2)?;
        Ok(consistent
            .iter()
            .zip(&refined)
            .filter(|(_, f)| f.valid == 1 && f.dir[3] >= o.min_ncc)
            .map(|((u1, _), f)| (*u1, f.bearing(), f.dir[3]))
            .collect())
    }
}

/// Dense matches of a pair from an initial relative pose `b_from_a` (the
/// translation scale is irrelevant). `a` and `b` are RGBA8 panoramas at the
/// working size, with alpha 0 where masked. Each round sweeps the epipolar
/// circles of the current pose, refines the winners in 2D, and re-estimates
/// the pose from them (GPU RANSAC); the last sweep keeps the refined matches
/// that agree with the final pose. `None` when the matches do not support
/// one pose: the initial pose was wrong. `start` and `complete` are its two
/// halves, for a caller that drops some candidates after their first round.
pub fn match_pair(ctx: &GpuContext, a: &Raster, b: &Raster, rel: &Pose, o: &DenseOptions, out_width: u32) -> Result<Option<DensePair>> {
    let w = Working::new(ctx, a, b, o)?;
    match start(&w, rel, o)? {
        Some(p) => complete(p, o, out_width),
        None => Ok(None),
    }
}

/// A candidate pose part way through `match_pair`: the rounds it has had.
pub struct Progress<'w> {
    w: &'w Working<'w>,
    /// The pose the next round sweeps: the last round's fit.
    pub pose: Pose,
    /// The last round's refined matches, `(u1, u2, ncc)`.
    last: Vec<(DVec3, DVec3, f32)>,
    /// Rounds done.
    pub rounds: u32,
    /// How far the last fit moved the pose, degrees (infinite after a
    /// fallback fit: its matches inherit the start pose's error).
    pub moved_deg: f64,
}

/// The first round of `match_pair`; `None` when it rejects the pose.
pub fn start<'w>(w: &'w Working<'w>, rel: &Pose, o: &DenseOptions) -> Result<Option<Progress<'w>>> {
    let mut p = Progress { w, pose: *rel, last: vec![], rounds: 0, moved_deg: f64::INFINITY };
    Ok(p.round(o)?.then_some(p))
}

/// The rounds of `match_pair` after `start`, and its final pass. A round
/// is skipped when the last fit moved the pose by less than
/// `DenseOptions::skip_round_deg`: it would sweep the same circles again.
pub fn complete(mut p: Progress, o: &DenseOptions, out_width: u32) -> Result<Option<DensePair>> {
    while p.rounds <= o.rounds {
        if p.moved_deg < o.skip_round_deg {
            log::debug!("dense: round {} skipped: the last fit moved the pose {:.4} deg", p.rounds, p.moved_deg);
            crate::timing::count("dense.rounds_skipped", 1);
            break;
        }
        if !p.round(o)? {
            return Ok(None);
        }
    }
    let Progress { w, pose, last, .. } = p;
    Ok(Some(crate::timing::time("dense.final", || w.finish(pose, last, o, out_width))?))
}

impl Progress<'_> {
    /// The last round's matches that agree with `pose`, counted by parallax
    /// as `DensePair::parallax_support` counts the final ones: the cheap
    /// score by which a caller can drop candidates that cannot win.
    pub fn support(&self, threshold_deg: f64, full_parallax_deg: f64) -> f64 {
        let (u1, u2): (Vec<DVec3>, Vec<DVec3>) = self.last.iter().map(|m| (m.0, m.1)).unzip();
        let agree = super::epipolar::inliers(&self.pose, &u1, &u2, super::epipolar::sin2_threshold(threshold_deg));
        u1.iter().zip(&u2).zip(&agree).filter(|(_, k)| **k).map(|((a, b), _)| parallax_weight(&self.pose, *a, *b, full_parallax_deg)).sum()
    }

    /// One round: sweep `pose`'s circles, then fit a pose to the matches.
    /// False when the matches do not support one pose.
    fn round(&mut self, o: &DenseOptions) -> Result<bool> {
        use super::ransac::{self, Backend, Problem, RansacOptions};
        let round = self.rounds;
        self.rounds += 1;
        let _timer = RoundTimer(std::time::Instant::now(), round);
        self.last = self.w.pass(&self.pose, o, &RefineSettings::for_width(self.w.width), false)?;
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
        let (ctx, pose) = (self.w.ctx, self.pose);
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
                super::epipolar::inliers(&pose, &u1, &u2, super::epipolar::sin2_threshold(o.threshold_deg)).iter().filter(|k| **k).count();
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
    let w = Working::new(ctx, a, b, o)?;
    let first = w.pass(rel, o, &RefineSettings::for_width(a.width), false)?;
    w.finish(*rel, first, o, out_width)
}

impl<'a> Working<'a> {
    /// `a` and `b` at the working size, and `o`'s query grid over `a` (and `b`).
    pub fn new(ctx: &'a GpuContext, a: &Raster, b: &Raster, o: &DenseOptions) -> Result<Self> {
        let images = ImagePair { a, b };
        images.check()?;
        let erp = Erp::new(a.width, a.height);
        let g = o.grid.max(1);
        let mut queries = vec![];
        for r in (g / 2..a.height).step_by(g as usize) {
            for c in (g / 2..a.width).step_by(g as usize) {
                queries.push(erp.pixel_center_bearing(c, r));
            }
        }
        Ok(Working { ctx, img: images.upload(ctx)?, width: a.width, height: a.height, base_b: a.words.len() as u32, queries })
    }

    /// The final matches of `pose`: `last` (the sweep from a), with the
    /// sweep from b when `both_ways`, kept where they agree with `pose`.
    fn finish(&self, pose: Pose, mut last: Vec<(DVec3, DVec3, f32)>, o: &DenseOptions, out_width: u32) -> Result<DensePair> {
        let th2 = super::epipolar::sin2_threshold(o.threshold_deg);
        let out_erp = Erp::new(out_width, out_width / 2);
        if o.both_ways {
            // The same grid from b: with both images' grids matched, a grid
            // pixel of one image links its pairs into multi-view tracks.
            let from_b = self.pass(&pose.inverse(), o, &RefineSettings::for_width(self.width), true)?;
            last.extend(from_b.into_iter().map(|(ub, ua, ncc)| (ua, ub, ncc)));
        }
        let (u1, u2): (Vec<DVec3>, Vec<DVec3>) = last.iter().map(|m| (m.0, m.1)).unzip();
        let agree = super::epipolar::inliers(&pose, &u1, &u2, th2);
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
        Ok(DensePair { candidates: last.len(), matches, pose })
    }
}

/// `b_from_a` of two `cam_from_world` poses.
pub fn relative(a: &Pose, b: &Pose) -> Pose {
    b.compose(&a.inverse())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::demo::textured_box_erp;
    use glam::DMat3;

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
        let rel = relative(&pa, &pb);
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
