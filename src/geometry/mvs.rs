//! Built-in depth and normal priors: multi-view stereo on the panoramas
//! with their poses, no network. A spherical plane sweep
//! (`wgsl/mvs_sweep.wgsl`) runs coarse to fine: the whole depth range at
//! half resolution, then a few coarse steps around each coarse winner at
//! full resolution. Geometric consistency (`wgsl/mvs_consistency.wgsl`)
//! keeps the depths that neighbouring views' own depth maps confirm and
//! averages them; normals come from a plane fit to each pixel's 5x5
//! neighbourhood of surviving points. CPU twins: `sweep_cpu`,
//! `consistency_cpu`.

use super::vertical_span::VerticalSpan;
use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::raster::{PixelFormat, Raster};
use crate::resample::lum_quads::sample_lum;
use crate::scene::camera::relative;
use crate::scene::camera::{Erp, Pose};
use anyhow::{bail, Result};
use glam::DVec3;

/// Taps of a patch side; 5x5 taps.
pub const RADIUS: i32 = 2;
const TAPS: usize = 25;
/// Sources one sweep or consistency dispatch can take.
pub const MAX_SOURCES: usize = 8;
const MIN_ALPHA: f64 = 0.99;
const EXCLUSION: usize = 2;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct SweepParams {
        pub width: u32,
        pub height: u32,
        pub n_src: u32,
        pub steps: u32,
        pub base_ref: u32,
        pub best_k: u32,
        pub n_pixels: u32,
        pub _pad0: u32,
        pub patch_step: f32,
        pub min_std: f32,
        pub _pad1: [f32; 2],
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ConsistencyParams {
        pub width: u32,
        pub height: u32,
        pub n_src: u32,
        pub base_ref: u32,
        pub min_agree: u32,
        pub n_pixels: u32,
        pub _pad0: [u32; 2],
        pub cos_tol: f32,
        pub rel_tol: f32,
        pub _pad1: [f32; 2],
    }
}

/// `Source` in both shaders: cam_src_from_cam_ref and where its data starts.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuSource {
    pub rot: [[f32; 4]; 3],
    pub trans: [f32; 4],
    pub base: u32,
    pub _pad: [u32; 3],
}

impl GpuSource {
    pub fn new(src_from_ref: &Pose, base: u32) -> Self {
        let r = src_from_ref.rotation.transpose(); // rows as columns
        let row = |v: DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
        let t = src_from_ref.translation;
        Self { rot: [row(r.x_axis), row(r.y_axis), row(r.z_axis)], trans: [t.x as f32, t.y as f32, t.z as f32, 0.0], base, _pad: [0; 3] }
    }
}

/// `Depth` in the sweep shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DepthSample {
    /// Along the bearing; 0 where invalid.
    pub depth: f32,
    /// Best aggregated NCC.
    pub score: f32,
    /// Best aggregated NCC away from the peak.
    pub second: f32,
    pub valid: u32,
}

pub struct MvsSweep;
pub struct MvsConsistency;

impl Kernel for MvsSweep {
    const SPEC: KernelSpec = KernelSpec {
        name: "mvs_sweep",
        entry: "main",
        storage: &[Access::Texture, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["images", "sources", "range", "out"],
    };
    type Params = SweepParams;
}

impl Kernel for MvsConsistency {
    const SPEC: KernelSpec = KernelSpec {
        name: "mvs_consistency",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["depths", "sources", "out"],
    };
    type Params = ConsistencyParams;
}

/// One sweep: the reference panorama, its sources (cam_src_from_cam_ref),
/// and per pixel the inverse-depth range `[far, near]` to search.
#[derive(Clone, Copy, Debug)]
pub struct SweepSettings {
    pub steps: u32,
    pub best_k: u32,
    /// Radians between patch taps.
    pub patch_step: f64,
    pub min_std: f64,
}

pub struct SweepInput<'a> {
    pub reference: &'a Raster,
    pub sources: &'a [(&'a Raster, Pose)],
    pub range: &'a [[f32; 2]],
}

impl SweepInput<'_> {
    fn check(&self) -> Result<()> {
        let r = self.reference;
        if r.format != PixelFormat::Rgba8 {
            bail!("plane sweep needs RGBA8 panoramas");
        }
        if self.sources.len() > MAX_SOURCES {
            bail!("plane sweep takes at most {MAX_SOURCES} sources, got {}", self.sources.len());
        }
        for (s, _) in self.sources {
            if (s.width, s.height) != (r.width, r.height) || s.format != PixelFormat::Rgba8 {
                bail!("plane sweep needs panoramas of one size and format: {}x{} and {}x{}", r.width, r.height, s.width, s.height);
            }
        }
        if self.range.len() != (r.width * r.height) as usize {
            bail!("plane sweep: {} depth ranges for {} pixels", self.range.len(), r.width * r.height);
        }
        Ok(())
    }
}

fn tangent_a(u: DVec3) -> DVec3 {
    let up = if u.y.abs() > 0.9 { DVec3::X } else { DVec3::Y };
    up.cross(u).normalize()
}

/// One sweep dispatch with its buffers (the bench times `encode` alone).
pub struct SweepJob {
    params: SweepParams,
    images: buffer::GpuTexture,
    sources: buffer::GpuBuffer,
    range: buffer::GpuBuffer,
    out: buffer::GpuBuffer,
}

impl SweepJob {
    /// Uploads the reference, its sources and the ranges.
    pub fn new(ctx: &GpuContext, input: &SweepInput, s: &SweepSettings) -> Result<Self> {
        input.check()?;
        let r = input.reference;
        let mut words = r.words.clone();
        let mut sources = vec![];
        for (img, rel) in input.sources {
            sources.push(GpuSource::new(rel, words.len() as u32));
            words.extend_from_slice(&img.words);
        }
        let images = crate::resample::lum_quads::upload(ctx, &words, r.width, r.height)?;
        let src = buffer::upload_array(ctx, "mvs sources", &sources)?;
        let range = buffer::upload_array(ctx, "mvs range", input.range)?;
        Self::on(ctx, images, src, range, r.width, r.height, 0, sources.len(), s)
    }

    #[allow(clippy::too_many_arguments)]
    fn on(
        ctx: &GpuContext,
        images: buffer::GpuTexture,
        sources: buffer::GpuBuffer,
        range: buffer::GpuBuffer,
        width: u32,
        height: u32,
        base_ref: u32,
        n_src: usize,
        s: &SweepSettings,
    ) -> Result<Self> {
        let n = (width * height) as usize;
        let out = buffer::storage_zeroed(ctx, "mvs depth", (n * 16) as u64)?;
        let params = SweepParams {
            width,
            height,
            n_src: n_src as u32,
            steps: s.steps,
            base_ref,
            best_k: s.best_k,
            n_pixels: n as u32,
            _pad0: 0,
            patch_step: s.patch_step as f32,
            min_std: s.min_std as f32,
            _pad1: [0.0; 2],
        };
        Ok(Self { params, images, sources, range, out })
    }

    pub fn encode(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, prof: Option<&mut Profiler>) -> Result<()> {
        let groups = Workgroups::for_items(self.params.n_pixels as u64, 64);
        let binds = [(&self.images).into(), (&self.sources).into(), (&self.range).into(), (&self.out).into()];
        ctx.dispatch_bound::<MvsSweep>(enc, &Default::default(), &self.params, &binds, groups, prof)?;
        Ok(())
    }

    pub fn run(&self, ctx: &GpuContext) -> Result<Vec<DepthSample>> {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode(ctx, &mut enc, None)?;
        ctx.submit_checked("mvs_sweep", enc)?;
        Ok(buffer::readback_array(ctx, &self.out)?)
    }

    /// Depth steps times pixels: the work one dispatch does.
    pub fn steps(&self) -> f64 {
        self.params.steps as f64 * self.params.n_pixels as f64
    }
}

/// The sweep kernel on its own (upload, run, readback).
pub fn sweep_gpu(ctx: &GpuContext, input: &SweepInput, s: &SweepSettings) -> Result<Vec<DepthSample>> {
    SweepJob::new(ctx, input, s)?.run(ctx)
}

/// NCC of the normalised reference patch against one source at depth `d`.
#[allow(clippy::too_many_arguments)]
fn source_ncc(img: &Raster, erp: &Erp, rel: &Pose, u: DVec3, a: DVec3, n: DVec3, d: f64, step: f64, pa: &[f64; TAPS]) -> f64 {
    let at = |x: DVec3| sample_lum(img, erp, rel.rotation * x + rel.translation);
    let r = at(d * u).0;
    let (mut sb, mut sbb, mut sab, mut cov) = (0.0, 0.0, 0.0, true);
    let mut m = 0;
    for j in -RADIUS..=RADIUS {
        for i in -RADIUS..=RADIUS {
            let v = at(d * (u + (a * i as f64 + n * j as f64) * step));
            cov &= v.1 >= MIN_ALPHA;
            let dv = v.0 - r;
            sb += dv;
            sbb += dv * dv;
            sab += pa[m] * dv;
            m += 1;
        }
    }
    let var_b = sbb - sb * sb / TAPS as f64;
    if cov && var_b > 1e-10 {
        sab / var_b.sqrt()
    } else {
        -1.0
    }
}

/// CPU reference of `mvs_sweep` (f64).
pub fn sweep_cpu(input: &SweepInput, s: &SweepSettings) -> Result<Vec<DepthSample>> {
    input.check()?;
    let r = input.reference;
    let erp = Erp::new(r.width, r.height);
    let n_src = input.sources.len();
    let k = (s.best_k as usize).min(n_src);
    let mut out = Vec::with_capacity(input.range.len());
    for (p, rg) in input.range.iter().enumerate() {
        let (far, near) = (rg[0] as f64, rg[1] as f64);
        // Written as the kernel does: NaN ranges are invalid too.
        if n_src == 0 || k == 0 || s.steps == 0 || far.is_nan() || far <= 0.0 || near.is_nan() || near < far {
            out.push(DepthSample { depth: 0.0, score: -1.0, second: -1.0, valid: 0 });
            continue;
        }
        let u = erp.pixel_center_bearing(p as u32 % r.width, p as u32 / r.width);
        let (a, n) = (tangent_a(u), u.cross(tangent_a(u)));
        let mut pa = [0.0; TAPS];
        let mut covered = true;
        let mut m = 0;
        for j in -RADIUS..=RADIUS {
            for i in -RADIUS..=RADIUS {
                let v = sample_lum(r, &erp, u + (a * i as f64 + n * j as f64) * s.patch_step);
                covered &= v.1 >= MIN_ALPHA;
                pa[m] = v.0;
                m += 1;
            }
        }
        let mean = pa.iter().sum::<f64>() / TAPS as f64;
        pa.iter_mut().for_each(|v| *v -= mean);
        let ss: f64 = pa.iter().map(|v| v * v).sum();
        if !covered || ss < 1e-10 || (ss / TAPS as f64).sqrt() < s.min_std {
            out.push(DepthSample { depth: 0.0, score: -1.0, second: -1.0, valid: 0 });
            continue;
        }
        pa.iter_mut().for_each(|v| *v /= ss.sqrt());
        let steps = s.steps as usize;
        let denom = (steps.max(2) - 1) as f64;
        let depth_at = |w: f64| 1.0 / (near + (far - near) * w);
        let scores: Vec<f64> = (0..steps)
            .map(|st| {
                let w = if steps == 1 { 0.5 } else { st as f64 / denom };
                let d = depth_at(w);
                let mut v: Vec<f64> =
                    input.sources.iter().map(|(img, rel)| source_ncc(img, &erp, rel, u, a, n, d, s.patch_step, &pa)).collect();
                v.sort_by(|x, y| y.total_cmp(x));
                v[..k].iter().sum::<f64>() / k as f64
            })
            .collect();
        // The first maximum, as the kernel's strict comparison keeps.
        let best_s = (0..steps).fold(0, |b, i| if scores[i] > scores[b] { i } else { b });
        let best = scores[best_s];
        let second = (0..steps).filter(|&i| i + EXCLUSION < best_s || i > best_s + EXCLUSION).map(|i| scores[i]).fold(-2.0, f64::max);
        let mut delta = 0.0;
        if best_s > 0 && best_s + 1 < steps {
            let (b, f) = (scores[best_s - 1], scores[best_s + 1]);
            let den = b - 2.0 * best + f;
            if den < 0.0 {
                delta = (0.5 * (b - f) / den).clamp(-0.5, 0.5);
            }
        }
        let w = if steps == 1 { 0.5 } else { (best_s as f64 + delta) / denom };
        out.push(DepthSample { depth: depth_at(w) as f32, score: best as f32, second: second as f32, valid: 1 });
    }
    Ok(out)
}

/// Consistency settings: a source agrees when the point returns within
/// `angle_tol` radians and `rel_tol` relative depth.
#[derive(Clone, Copy, Debug)]
pub struct ConsistencySettings {
    pub min_agree: u32,
    pub angle_tol: f64,
    pub rel_tol: f64,
}

/// Depth maps of one size: the reference and its sources.
pub struct ConsistencyInput<'a> {
    pub width: u32,
    pub height: u32,
    pub reference: &'a [f32],
    pub sources: &'a [(&'a [f32], Pose)],
}

impl ConsistencyInput<'_> {
    fn check(&self) -> Result<()> {
        let n = (self.width * self.height) as usize;
        if self.reference.len() != n || self.sources.iter().any(|(d, _)| d.len() != n) {
            bail!("consistency: depth maps must all be {}x{}", self.width, self.height);
        }
        if self.sources.len() > MAX_SOURCES {
            bail!("consistency takes at most {MAX_SOURCES} sources, got {}", self.sources.len());
        }
        Ok(())
    }
}

/// One consistency dispatch with its buffers.
pub struct ConsistencyJob {
    params: ConsistencyParams,
    depths: buffer::GpuBuffer,
    sources: buffer::GpuBuffer,
    out: buffer::GpuBuffer,
}

impl ConsistencyJob {
    pub fn new(ctx: &GpuContext, input: &ConsistencyInput, s: &ConsistencySettings) -> Result<Self> {
        input.check()?;
        let mut all = input.reference.to_vec();
        let mut sources = vec![];
        for (d, rel) in input.sources {
            sources.push(GpuSource::new(rel, all.len() as u32));
            all.extend_from_slice(d);
        }
        let depths = buffer::upload_array(ctx, "mvs depths", &all)?;
        let src = buffer::upload_array(ctx, "mvs sources", &sources)?;
        Self::on(ctx, depths, src, input.width, input.height, 0, sources.len(), s)
    }

    #[allow(clippy::too_many_arguments)]
    fn on(
        ctx: &GpuContext,
        depths: buffer::GpuBuffer,
        sources: buffer::GpuBuffer,
        width: u32,
        height: u32,
        base_ref: u32,
        n_src: usize,
        s: &ConsistencySettings,
    ) -> Result<Self> {
        let n = (width * height) as usize;
        let out = buffer::storage_zeroed(ctx, "mvs fused", (n * 8) as u64)?;
        let params = ConsistencyParams {
            width,
            height,
            n_src: n_src as u32,
            base_ref,
            min_agree: s.min_agree,
            n_pixels: n as u32,
            _pad0: [0; 2],
            cos_tol: s.angle_tol.cos() as f32,
            rel_tol: s.rel_tol as f32,
            _pad1: [0.0; 2],
        };
        Ok(Self { params, depths, sources, out })
    }

    pub fn encode(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, prof: Option<&mut Profiler>) -> Result<()> {
        let groups = Workgroups::for_items(self.params.n_pixels as u64, 64);
        ctx.dispatch::<MvsConsistency>(enc, &self.params, &[&self.depths, &self.sources, &self.out], groups, prof)?;
        Ok(())
    }

    pub fn run(&self, ctx: &GpuContext) -> Result<Vec<[f32; 2]>> {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode(ctx, &mut enc, None)?;
        ctx.submit_checked("mvs_consistency", enc)?;
        Ok(buffer::readback_array(ctx, &self.out)?)
    }
}

/// The consistency kernel on its own: per pixel (fused depth or 0, agreeing sources).
pub fn consistency_gpu(ctx: &GpuContext, input: &ConsistencyInput, s: &ConsistencySettings) -> Result<Vec<[f32; 2]>> {
    ConsistencyJob::new(ctx, input, s)?.run(ctx)
}

/// CPU reference of `mvs_consistency` (f64).
pub fn consistency_cpu(input: &ConsistencyInput, s: &ConsistencySettings) -> Result<Vec<[f32; 2]>> {
    input.check()?;
    let erp = Erp::new(input.width, input.height);
    let cos_tol = s.angle_tol.cos();
    let out = (0..input.reference.len())
        .map(|p| {
            let d = input.reference[p] as f64;
            if d.is_nan() || d <= 0.0 {
                return [0.0, 0.0];
            }
            let u = erp.pixel_center_bearing(p as u32 % input.width, p as u32 / input.width);
            let (mut agree, mut sum) = (0u32, d);
            for (sd, rel) in input.sources {
                let xs = rel.rotation * (d * u) + rel.translation;
                if xs.length_squared() <= 0.0 {
                    continue;
                }
                let (x, y) = erp.bearing_to_pixel(xs);
                let (c, r) = ((x as u32).min(input.width - 1), (y as u32).min(input.height - 1));
                let ds = sd[(r * input.width + c) as usize] as f64;
                if ds.is_nan() || ds <= 0.0 {
                    continue;
                }
                let back = rel.rotation.transpose() * (ds * erp.pixel_center_bearing(c, r) - rel.translation);
                let db = back.length();
                if db > 0.0 && (back / db).dot(u) >= cos_tol && (db - d).abs() <= s.rel_tol * d {
                    agree += 1;
                    sum += db;
                }
            }
            if agree >= s.min_agree {
                [(sum / (agree + 1) as f64) as f32, agree as f32]
            } else {
                [0.0, agree as f32]
            }
        })
        .collect();
    Ok(out)
}

/// World-space unit normals facing the camera, from a depth map: the
/// smallest-eigenvalue axis of each pixel's 5x5 neighbourhood of valid
/// points within `rel_tol` of its depth (at least 9 of them); zero where
/// there are too few.
pub fn normals_from_depth(depth: &[f32], width: u32, height: u32, pose: &Pose, rel_tol: f64) -> Vec<[f32; 3]> {
    let erp = Erp::new(width, height);
    let (w, h) = (width as i64, height as i64);
    let point = |c: i64, r: i64| -> Option<DVec3> {
        if r < 0 || r >= h {
            return None;
        }
        let c = c.rem_euclid(w);
        let d = depth[(r * w + c) as usize] as f64;
        (d > 0.0).then(|| d * erp.pixel_center_bearing(c as u32, r as u32))
    };
    let world_from_cam = pose.rotation.transpose();
    (0..(w * h))
        .map(|p| {
            let (c, r) = (p % w, p / w);
            let Some(x0) = point(c, r) else { return [0.0; 3] };
            let d0 = x0.length();
            let mut pts = Vec::with_capacity(25);
            for dr in -2..=2 {
                for dc in -2..=2 {
                    if let Some(x) = point(c + dc, r + dr) {
                        if (x.length() - d0).abs() <= rel_tol * d0 {
                            pts.push(x);
                        }
                    }
                }
            }
            if pts.len() < 9 {
                return [0.0; 3];
            }
            let mut n = super::planar::principal_axes(&pts).2;
            if n.dot(x0) > 0.0 {
                n = -n;
            }
            (world_from_cam * n).as_vec3().to_array()
        })
        .collect()
}

/// Options of `estimate`.
#[derive(Clone, Debug)]
pub struct MvsOptions {
    /// Sources per reference view (at most `MAX_SOURCES`).
    pub sources: usize,
    /// Sources whose NCC a depth's score averages (the rest may be occluded).
    pub best_k: u32,
    pub min_depth: f64,
    pub max_depth: f64,
    /// Depth steps of the coarse (half-resolution) and fine passes.
    pub coarse_steps: u32,
    pub fine_steps: u32,
    /// Coarse steps either side of the coarse winner that the fine pass searches.
    pub fine_span: f64,
    /// Patch tap spacing in pixels.
    pub patch_px: f64,
    pub min_std: f64,
    /// Least aggregated NCC of a kept depth.
    pub min_score: f32,
    /// Least margin of the coarse winner over the best score away from it:
    /// smooth shading matches equally well at many depths.
    pub min_margin: f32,
    pub consistency: ConsistencySettings,
    /// Relative depth step between neighbours of one surface, for normals.
    pub normal_rel_tol: f64,
    /// Planar completion of the untextured regions (`planar`); `None`: off.
    pub planar: Option<super::planar::PlanarOptions>,
}

impl Default for MvsOptions {
    fn default() -> Self {
        Self {
            sources: 4,
            best_k: 2,
            min_depth: 0.3,
            max_depth: 30.0,
            coarse_steps: 192,
            fine_steps: 24,
            fine_span: 2.0,
            patch_px: 1.5,
            min_std: 0.02,
            min_score: 0.5,
            min_margin: 0.0,
            consistency: ConsistencySettings { min_agree: 1, angle_tol: 0.0, rel_tol: 0.015 },
            normal_rel_tol: 0.05,
            planar: Some(Default::default()),
        }
    }
}

/// A view's prior: depth along each pixel's bearing (0: none) and its
/// world-space normal (zero: none).
#[derive(Clone, Debug)]
pub struct PriorMap {
    pub width: u32,
    pub height: u32,
    pub depth: Vec<f32>,
    pub normals: Vec<[f32; 3]>,
    /// Pixels with a depth from stereo, and from planar completion.
    pub stereo_pixels: usize,
    pub planar_pixels: usize,
    /// Pixels cleared as below the building's lowest floor or above its
    /// highest ceiling (`VerticalSpan`), stereo and filled.
    pub outside_pixels: usize,
}

/// Each view's sources: the `k` nearest other cameras by centre distance,
/// at least `min_baseline` apart (a pure rotation says nothing of depth).
pub fn nearest_views(poses: &[Pose], k: usize, min_baseline: f64) -> Vec<Vec<usize>> {
    (0..poses.len())
        .map(|i| {
            let c = poses[i].center();
            let mut others: Vec<(f64, usize)> = (0..poses.len())
                .filter(|&j| j != i)
                .map(|j| (poses[j].center().distance(c), j))
                .filter(|(d, _)| *d >= min_baseline)
                .collect();
            others.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            others.into_iter().take(k).map(|(_, j)| j).collect()
        })
        .collect()
}

/// Depth and normal priors of every view. `images` are the panoramas at
/// the working size (all one size, RGBA8, alpha = mask), `poses` their
/// cam_from_world, `sources[i]` the views view i is matched against.
/// `progress(done, total)` is called as views finish.
pub fn estimate(
    ctx: &GpuContext,
    images: &[Raster],
    poses: &[Pose],
    sources: &[Vec<usize>],
    o: &MvsOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<PriorMap>> {
    if images.len() != poses.len() || images.len() != sources.len() {
        bail!("mvs: {} images, {} poses and {} source lists", images.len(), poses.len(), sources.len());
    }
    if images.is_empty() {
        return Ok(vec![]);
    }
    if !(o.min_depth > 0.0 && o.max_depth > o.min_depth) {
        bail!("mvs: depth range must satisfy 0 < min < max, got {} .. {}", o.min_depth, o.max_depth);
    }
    let (w, h) = (images[0].width, images[0].height);
    if images.iter().any(|i| (i.width, i.height) != (w, h) || i.format != PixelFormat::Rgba8) || w < 8 {
        bail!("mvs: panoramas must be RGBA8 and of one size, at least 8 wide");
    }
    let total = 2 * images.len() + 1;
    let coarse: Vec<Raster> = images.iter().map(|i| crate::resample::erp_downsample::gpu(ctx, i, true)).collect::<Result<_>>()?;
    let (cw, ch) = (coarse[0].width, coarse[0].height);
    // Luminance quads (wgsl/common/lum_erp.wgsl); bases stay image index times width * height.
    let upload = |set: &[Raster]| -> Result<buffer::GpuTexture> {
        let words: Vec<u32> = set.iter().flat_map(|r| r.words.iter().copied()).collect();
        crate::resample::lum_quads::upload(ctx, &words, set[0].width, set[0].height)
    };
    let (coarse_buf, fine_buf) = (upload(&coarse)?, upload(images)?);
    let source_list = |i: usize, words: u32| -> Result<buffer::GpuBuffer> {
        let list: Vec<GpuSource> = sources[i]
            .iter()
            .take(o.sources.min(MAX_SOURCES))
            .map(|&j| GpuSource::new(&relative(&poses[i], &poses[j]), j as u32 * words))
            .collect();
        Ok(buffer::upload_array(ctx, "mvs sources", &list)?)
    };
    let n_src = |i: usize| sources[i].len().min(o.sources).min(MAX_SOURCES);
    let (far, near) = (1.0 / o.max_depth as f32, 1.0 / o.min_depth as f32);
    let coarse_step = (near - far) / (o.coarse_steps.max(2) - 1) as f32;
    let settings = |steps: u32, width: u32| SweepSettings {
        steps,
        best_k: o.best_k,
        patch_step: o.patch_px * std::f64::consts::TAU / width as f64,
        min_std: o.min_std,
    };
    let mut raw: Vec<Vec<f32>> = Vec::with_capacity(images.len());
    for i in 0..images.len() {
        let full = vec![[far, near]; (cw * ch) as usize];
        let range = buffer::upload_array(ctx, "mvs range", &full)?;
        let src = source_list(i, cw * ch)?;
        let c = SweepJob::on(ctx, coarse_buf.clone(), src, range, cw, ch, i as u32 * cw * ch, n_src(i), &settings(o.coarse_steps, cw))?
            .run(ctx)?;
        progress(2 * i + 1, total);
        // Each full-resolution pixel searches around its coarse pixel's winner.
        let span = o.fine_span as f32 * coarse_step;
        let fine_range: Vec<[f32; 2]> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) * cw / w, (p / w) * ch / h);
                let s = c[(y * cw + x) as usize];
                if s.valid == 1 && s.depth > 0.0 && s.score - s.second >= o.min_margin {
                    let inv = 1.0 / s.depth;
                    [(inv - span).max(far), (inv + span).min(near)]
                } else {
                    [0.0, 0.0]
                }
            })
            .collect();
        let range = buffer::upload_array(ctx, "mvs range", &fine_range)?;
        let src = source_list(i, w * h)?;
        let f = SweepJob::on(ctx, fine_buf.clone(), src, range, w, h, i as u32 * w * h, n_src(i), &settings(o.fine_steps, w))?.run(ctx)?;
        raw.push(f.iter().map(|s| if s.valid == 1 && s.score >= o.min_score { s.depth } else { 0.0 }).collect());
        log::debug!(
            "mvs view {i}: {} of {} pixels textured, {} above the score floor",
            f.iter().filter(|s| s.valid == 1).count(),
            f.len(),
            raw[i].iter().filter(|d| **d > 0.0).count()
        );
        progress(2 * i + 2, total);
    }
    let all: Vec<f32> = raw.iter().flatten().copied().collect();
    let depths = buffer::upload_array(ctx, "mvs depths", &all)?;
    let mut cons = o.consistency;
    if cons.angle_tol <= 0.0 {
        // Two pixels by default: the source's depth is read at its nearest
        // pixel centre, which is another surface point.
        cons.angle_tol = 2.0 * std::f64::consts::TAU / w as f64;
    }
    let mut fused_depths = Vec::with_capacity(images.len());
    for i in 0..images.len() {
        let src = source_list(i, w * h)?;
        let mut c = cons;
        c.min_agree = c.min_agree.min(n_src(i) as u32).max(1);
        let fused = ConsistencyJob::on(ctx, depths.clone(), src, w, h, i as u32 * w * h, n_src(i), &c)?.run(ctx)?;
        let depth: Vec<f32> = fused.iter().map(|f| f[0]).collect();
        log::debug!("mvs view {i}: {} pixels consistent", depth.iter().filter(|d| **d > 0.0).count());
        fused_depths.push(depth);
    }
    let fused_normals: Vec<Vec<[f32; 3]>> =
        fused_depths.iter().zip(poses).map(|(d, p)| normals_from_depth(d, w, h, p, o.normal_rel_tol)).collect();
    let shared = match &o.planar {
        Some(po) => {
            let views: Vec<&[f32]> = fused_depths.iter().map(|d| d.as_slice()).collect();
            let normals: Vec<&[[f32; 3]]> = fused_normals.iter().map(|n| n.as_slice()).collect();
            super::planar::global_planes(&views, &normals, poses, w, h, po)
        }
        None => vec![],
    };
    // Each view's planes take the world's vertical into its frame: a camera
    // tilted by a degree or two (true poses of a handheld capture) would
    // otherwise tilt its floor by as much.
    let world_up = o.planar.as_ref().and_then(|po| super::planar::world_up(poses, po));
    let centres: Vec<DVec3> = poses.iter().map(Pose::center).collect();
    let span = world_up.and_then(|u| VerticalSpan::of(&shared, u, &centres));
    if let Some(s) = &span {
        log::debug!("priors between the floor at {:?} and the ceiling at {:?}", s.floor, s.ceiling);
    }
    let mut out = Vec::with_capacity(images.len());
    for (i, (mut depth, mut normals)) in fused_depths.into_iter().zip(fused_normals).enumerate() {
        let mut outside_pixels = 0;
        let mut clear_outside = |depth: &mut [f32], normals: &mut [[f32; 3]], po: &super::planar::PlanarOptions| {
            if let Some(s) = &span {
                outside_pixels += s.clear_outside(depth, normals, w, h, &poses[i], |d| 3.0 * (po.abs_tol + po.rel_tol * d));
            }
        };
        let planar_pixels = match &o.planar {
            Some(po) => {
                clear_outside(&mut depth, &mut normals, po);
                let fillable: Vec<bool> = images[i].words.iter().map(|px| px >> 24 >= 128).collect();
                let up = world_up.map(|u| poses[i].rotation * u).or(po.up);
                let po = super::planar::PlanarOptions { min_depth: o.min_depth, max_depth: o.max_depth, seed: i as u64, up, ..*po };
                let stereo = depth.iter().filter(|d| **d > 0.0).count();
                super::planar::complete(&mut depth, &mut normals, w, h, &poses[i], &fillable, &shared, &po);
                clear_outside(&mut depth, &mut normals, &po);
                depth.iter().filter(|d| **d > 0.0).count() - stereo
            }
            None => 0,
        };
        let stereo_pixels = depth.iter().filter(|d| **d > 0.0).count() - planar_pixels;
        out.push(PriorMap { width: w, height: h, depth, normals, stereo_pixels, planar_pixels, outside_pixels });
    }
    progress(total, total);
    Ok(out)
}

/// Accuracy of a depth prior against the truth (both along the bearing,
/// same size; 0 or non-finite: none).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct DepthAccuracy {
    /// Fraction of pixels with a prior (of those with a true depth).
    pub completeness: f64,
    /// Over pixels with both: median absolute error (m), mean relative error,
    /// and the fraction within 5 cm and within 2%.
    pub median_abs: f64,
    pub mean_rel: f64,
    pub within_5cm: f64,
    pub within_2pct: f64,
    /// Median angle between prior and true normals, degrees (pixels with both).
    pub normal_median_deg: f64,
}

/// How a prior's frame maps onto the truth's: its depths scale by `scale`
/// and its world normals turn by `rotation` (a shift moves neither).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToTruth {
    pub scale: f32,
    pub rotation: glam::Mat3,
}

impl ToTruth {
    /// The prior is in the truth's frame already (true poses).
    pub const SAME: Self = Self { scale: 1.0, rotation: glam::Mat3::IDENTITY };
}

pub fn depth_accuracy(prior: &PriorMap, truth: &[f32], true_normals: Option<&[[f32; 3]]>, to: ToTruth) -> DepthAccuracy {
    let mut abs = vec![];
    let (mut rel, mut c5, mut c2, mut with_truth) = (0.0, 0usize, 0usize, 0usize);
    let mut angles = vec![];
    for (p, (&d, &t)) in prior.depth.iter().zip(truth).enumerate() {
        if !(t.is_finite() && t > 0.0) {
            continue;
        }
        with_truth += 1;
        if !(d.is_finite() && d > 0.0) {
            continue;
        }
        let e = (to.scale * d - t).abs() as f64;
        abs.push(e);
        rel += e / t as f64;
        c5 += (e <= 0.05) as usize;
        c2 += (e <= 0.02 * t as f64) as usize;
        if let Some(tn) = true_normals {
            let (a, b) = (to.rotation * glam::Vec3::from(prior.normals[p]), glam::Vec3::from(tn[p]));
            if a.length_squared() > 0.5 && b.length_squared() > 0.5 {
                angles.push(a.normalize().dot(b.normalize()).clamp(-1.0, 1.0).acos().to_degrees() as f64);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let n = abs.len().max(1) as f64;
    DepthAccuracy {
        completeness: abs.len() as f64 / with_truth.max(1) as f64,
        median_abs: median(&mut abs),
        mean_rel: rel / n,
        within_5cm: c5 as f64 / n,
        within_2pct: c2 as f64 / n,
        normal_median_deg: median(&mut angles),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn nearest_views_skip_self_and_short_baselines() {
        let poses: Vec<Pose> =
            [0.0, 0.01, 1.0, 2.0, 5.0].iter().map(|&x| Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, 0.0))).collect();
        let n = nearest_views(&poses, 2, 0.1);
        assert_eq!(n[0], vec![2, 3]);
        assert_eq!(n[2], vec![1, 0]);
        assert_eq!(n[4], vec![3, 2]);
    }

    #[test]
    fn accuracy_is_measured_in_the_truths_frame() {
        // A prior in a frame of half the scale, turned by r: its depths are
        // the truth's halved, its normals turned by r's inverse.
        let (w, h) = (16u32, 8u32);
        let truth: Vec<f32> = (0..w * h).map(|p| 1.0 + (p % 7) as f32 * 0.5).collect();
        let true_normals: Vec<[f32; 3]> = (0..w * h).map(|p| glam::Vec3::new(1.0, (p % 3) as f32, -1.0).normalize().to_array()).collect();
        let r = glam::Mat3::from_rotation_y(0.7);
        let prior = PriorMap {
            width: w,
            height: h,
            depth: truth.iter().map(|t| t / 2.0).collect(),
            normals: true_normals.iter().map(|n| (r.transpose() * glam::Vec3::from(*n)).to_array()).collect(),
            stereo_pixels: 0,
            planar_pixels: 0,
            outside_pixels: 0,
        };
        let a = depth_accuracy(&prior, &truth, Some(&true_normals), ToTruth { scale: 2.0, rotation: r });
        assert!(a.median_abs < 1e-6 && a.within_5cm == 1.0 && a.normal_median_deg < 0.01, "{a:?}");
        let raw = depth_accuracy(&prior, &truth, Some(&true_normals), ToTruth::SAME);
        assert!(raw.within_5cm < 0.1 && raw.normal_median_deg > 30.0, "{raw:?}");
    }

    #[test]
    fn normals_of_a_plane_face_the_camera() {
        // A floor 1.5 m below a camera: depth along each downward bearing.
        let (w, h) = (64u32, 32u32);
        let erp = Erp::new(w, h);
        let depth: Vec<f32> = (0..w * h)
            .map(|p| {
                let u = erp.pixel_center_bearing(p % w, p / w);
                if u.y > 0.3 {
                    (1.5 / u.y) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let pose = Pose::from_center(DMat3::IDENTITY, DVec3::ZERO);
        let n = normals_from_depth(&depth, w, h, &pose, 0.2);
        let mut checked = 0;
        for (p, v) in n.iter().enumerate() {
            if depth[p] > 0.0 && glam::Vec3::from(*v).length() > 0.5 {
                // +y is down in this ERP: the floor's normal points up, -y.
                assert!(v[1] < -0.999, "pixel {p}: {v:?}");
                checked += 1;
            }
        }
        assert!(checked > 100, "{checked} normals");
    }
}
