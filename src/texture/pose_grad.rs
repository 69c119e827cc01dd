//! `wgsl/texture_pose_grad.wgsl` and `texture_pose_sum.wgsl`: how the
//! texture's photometric loss changes with each panorama's pose, gathered
//! on the GPU while the texture is optimised, and the damped Gauss-Newton
//! steps that the host takes on it (`PoseCorrections`).
//!
//! A panorama's correction is a turn `E` about its centre and a shift
//! `tau`, in the world frame (as the geometry stage's, so that the two
//! compose the same way): its rays start at `c + tau` and go along `E d`.
//! The mesh holds the frame, so every panorama may move, the first too.
//! Per pixel, the fragment's face stays and the point where the moved ray
//! meets that face's plane slides, which moves the uv and so the lookup of
//! the diffuse texture K_d: the Jacobian `J` of the pixel's colour to the
//! six unknowns `(w, dtau)`. The kernel sums `g = sum d_rgb . J`, the
//! loss's exact gradient through K_d (the specular term's dependence on
//! the pose is left out), and `H = sum s / max(|r|, floor) J^T J`, the
//! iteratively reweighted least-squares metric of the L1 term (`s` its
//! weight per pixel and channel, `r` the residual). A step is then
//! `-(H + lambda diag H)^-1 g`: scale-free, where a plain gradient step on
//! an L1 loss moves by its step size whatever the error.
//!
//! `cpu` is the reference of the sums; `cpu_moved` renders the pixels
//! under a correction by intersecting the moved rays with the faces'
//! planes in f64, for finite differences.

use super::mip::MipChain;
use super::photo::PLANES;
use super::raster::{Fragment, NO_FACE};
use super::sample::{fragment_uv, taps};
use super::ssim::at;
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::linalg::{exp_so3, solve};
use crate::scene::camera::Pose;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::{DMat3, DVec2, DVec3, Vec2, Vec3};

/// Values a workgroup (and a panorama's accumulator) sums: the gradient's
/// six, then H's upper triangle row by row (21).
pub const SUMS: usize = 27;
/// Pixels a workgroup sums: 64 invocations of four pixels each.
const GROUP_PIXELS: u32 = 256;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_pixels: u32,
        pub width: u32,
        pub height: u32,
        pub levels: u32,
        pub center: [f32; 3],
        pub lod_bias: f32,
        pub l1_scale: f32,
        pub floor: f32,
        pub _pad: [u32; 2],
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct SumParams {
        pub groups: u32,
        pub slot: u32,
        pub _pad: [u32; 2],
    }
}

pub struct TexturePoseGrad;
pub struct TexturePoseSum;

impl Kernel for TexturePoseGrad {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_pose_grad",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["frags", "face_uv", "face_verts", "texels", "lod", "d_rgb", "planes", "partials"],
    };
    type Params = Params;
}

impl Kernel for TexturePoseSum {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_pose_sum",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["partials", "accum"],
    };
    type Params = SumParams;
}

/// The kernel's per-face corners: v0, e1 = v1 - v0, e2 = v2 - v0, nine
/// f32 a face.
pub fn face_vertices(mesh: &Mesh) -> Result<Vec<f32>> {
    let n = mesh.vertices.len();
    let mut out = Vec::with_capacity(9 * mesh.faces.len());
    for f in &mesh.faces {
        if f.iter().any(|&v| v as usize >= n) {
            bail!("texture pose gradient: face {f:?} refers to a vertex past the {n} the mesh has");
        }
        let [a, b, c] = f.map(|v| mesh.vertices[v as usize]);
        for v in [a, b - a, c - a] {
            out.extend_from_slice(&v.to_array());
        }
    }
    Ok(out)
}

/// One view's inputs, as the kernel binds them.
#[derive(Clone, Copy)]
pub struct ViewInputs<'a> {
    pub frags: &'a [Fragment],
    /// Six a face (`sample::fragment_uv`).
    pub face_uv: &'a [f32],
    /// Nine a face (`face_vertices`).
    pub face_verts: &'a [f32],
    /// K_d's chain (`chain`), level 0 first.
    pub texels: &'a [f32],
    pub chain: MipChain,
    /// Level of detail per fragment (read with more than one level).
    pub lod: &'a [f32],
    pub d_rgb: &'a [f32],
    /// `photo_compose`'s planes of the view.
    pub planes: &'a [f32],
}

/// What the kernel's sums are taken with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SumOptions {
    /// The panorama's centre (world).
    pub center: Vec3,
    pub lod_bias: f32,
    /// The L1 term's weight per pixel and channel (`photo::scales`).
    pub l1_scale: f32,
    pub floor: f32,
}

impl ViewInputs<'_> {
    pub(crate) fn check(&self) -> Result<()> {
        let n = self.frags.len();
        let faces = self.face_verts.len() / 9;
        if !self.face_verts.len().is_multiple_of(9) || self.face_uv.len() != 6 * faces {
            bail!(
                "texture pose gradient: {} corner and {} uv values are not nine and six a face",
                self.face_verts.len(),
                self.face_uv.len()
            );
        }
        if let Some(f) = self.frags.iter().find(|f| f.face != NO_FACE && f.face as usize >= faces) {
            bail!("texture pose gradient: a fragment sees face {} of {faces}", f.face);
        }
        self.chain.check()?;
        if self.chain.channels != 3 || self.texels.len() != self.chain.values() {
            bail!("texture pose gradient: {} values for an RGB {}", self.texels.len(), self.chain);
        }
        if self.chain.levels > 1 && self.lod.len() != n {
            bail!("texture pose gradient: {} levels of detail for {n} fragments", self.lod.len());
        }
        if self.d_rgb.len() != 3 * n || self.planes.len() != super::ssim::packed_len(PLANES, n) {
            bail!("texture pose gradient: {} colour gradients and {} plane values for {n} pixels", self.d_rgb.len(), self.planes.len());
        }
        Ok(())
    }

    pub(crate) fn corner(&self, face: u32, k: usize) -> Vec3 {
        let b = 9 * face as usize + 3 * k;
        Vec3::from_slice(&self.face_verts[b..b + 3])
    }

    fn corner_uv(&self, face: u32, k: usize) -> Vec2 {
        let b = 6 * face as usize + 2 * k;
        Vec2::from_slice(&self.face_uv[b..b + 2])
    }

    /// The pixel's level of detail with the bias, clamped to the chain.
    fn level(&self, i: usize, bias: f32) -> f32 {
        if self.chain.levels <= 1 {
            return 0.0;
        }
        let l = self.lod[i];
        if l >= 0.0 {
            (l + bias).clamp(0.0, (self.chain.levels - 1) as f32)
        } else {
            0.0
        }
    }

    /// (level, weight) pairs of a trilinear lookup at `l`.
    fn blend(&self, l: f32) -> Vec<(u32, f32)> {
        let k0 = (l.floor() as u32).min(self.chain.levels - 1);
        let f = l - k0 as f32;
        if k0 + 1 >= self.chain.levels || f == 0.0 {
            vec![(k0, 1.0)]
        } else {
            vec![(k0, 1.0 - f), (k0 + 1, f)]
        }
    }

    /// d(channel c)/d(uv) of the lookup at `uv`, level of detail `l`.
    fn uv_grad(&self, uv: Vec2, l: f32, c: usize) -> Vec2 {
        let mut g = Vec2::ZERO;
        for (k, s) in self.blend(l) {
            let lv = self.chain.level(k);
            let (idx, w) = taps(uv, lv.width, lv.height);
            let (fx, fy) = (w[1] + w[3], w[2] + w[3]);
            let t = |j: usize| self.texels[(idx[j] + lv.offset) as usize * 3 + c];
            let du = ((1.0 - fy) * (t(1) - t(0)) + fy * (t(3) - t(2))) * lv.width as f32;
            let dv = ((1.0 - fx) * (t(2) - t(0)) + fx * (t(3) - t(1))) * lv.height as f32;
            g += s * Vec2::new(du, dv);
        }
        g
    }

    /// The lookup of channel `c` at `uv` in f64 (the taps' weights in f64).
    fn lookup_f64(&self, uv: DVec2, l: f32, c: usize) -> f64 {
        let mut v = 0.0;
        for (k, s) in self.blend(l) {
            let lv = self.chain.level(k);
            let size = DVec2::new(lv.width as f64, lv.height as f64);
            let p = (uv * size - 0.5).clamp(DVec2::splat(-1.0), size);
            let (base, f) = (p.floor(), p - p.floor());
            let cx = |x: f64| (x as i64).clamp(0, lv.width as i64 - 1) as u32;
            let cy = |y: f64| (y as i64).clamp(0, lv.height as i64 - 1) as u32;
            let (x0, x1, y0, y1) = (cx(base.x), cx(base.x + 1.0), cy(base.y), cy(base.y + 1.0));
            let t = |x: u32, y: u32| self.texels[((y * lv.width + x) + lv.offset) as usize * 3 + c] as f64;
            let top = (1.0 - f.x) * t(x0, y0) + f.x * t(x1, y0);
            let bottom = (1.0 - f.x) * t(x0, y1) + f.x * t(x1, y1);
            v += s as f64 * ((1.0 - f.y) * top + f.y * bottom);
        }
        v
    }

    /// Pixel `i`'s diffuse colour where the ray from `origin` along `dir`
    /// meets the plane of its face placed at `corners`, in f64 (the finite
    /// differences' renders).
    pub(crate) fn colour_where(&self, i: usize, corners: [DVec3; 3], origin: DVec3, dir: DVec3, bias: f32) -> [f64; 3] {
        let face = self.frags[i].face;
        let (e1, e2) = (corners[1] - corners[0], corners[2] - corners[0]);
        let n = e1.cross(e2);
        let s = n.dot(corners[0] - origin) / n.dot(dir);
        let rel = origin + s * dir - corners[0];
        let nn = n.dot(n);
        let (b1, b2) = (rel.dot(e2.cross(n)) / nn, rel.dot(n.cross(e1)) / nn);
        let uv = |k: usize| self.corner_uv(face, k).as_dvec2();
        let at_uv = (1.0 - b1 - b2) * uv(0) + b1 * uv(1) + b2 * uv(2);
        let l = self.level(i, bias);
        std::array::from_fn(|ch| self.lookup_f64(at_uv, l, ch))
    }

    /// Whether pixel `i` takes part: it sees a face and counts in the loss.
    pub(crate) fn counts(&self, i: usize) -> bool {
        self.frags[i].hit() && self.planes[at(15, i, self.frags.len())] > 0.0
    }
}

/// The generator `k`'s motion of the point `q` (from the centre): `e_k x q`
/// for the turns, `e_k` for the shifts.
fn generator(k: usize, q: Vec3) -> Vec3 {
    let e = Vec3::AXES[k % 3];
    if k < 3 {
        e.cross(q)
    } else {
        e
    }
}

/// Pixel `i`'s Jacobian, three channels by six unknowns, as the kernel
/// computes it in f32; `None` where it adds nothing.
pub(crate) fn pixel_jacobian(v: &ViewInputs, o: &SumOptions, i: usize) -> Option<[[f32; 6]; 3]> {
    let f = v.frags[i];
    let (v0, e1, e2) = (v.corner(f.face, 0), v.corner(f.face, 1), v.corner(f.face, 2));
    let n = e1.cross(e2);
    let nn = n.dot(n);
    let q = v0 + f.b1 * e1 + f.b2 * e2 - o.center;
    let dir = q.normalize();
    let nd = n.dot(dir);
    if !(nn > 0.0 && nd.abs() > 1e-4 * nn.sqrt()) {
        return None;
    }
    let (m1, m2) = (e2.cross(n) / nn, n.cross(e1) / nn);
    let uv0 = v.corner_uv(f.face, 0);
    let (du1, du2) = (v.corner_uv(f.face, 1) - uv0, v.corner_uv(f.face, 2) - uv0);
    let uv = fragment_uv(v.face_uv, &f);
    let duv: [Vec2; 6] = std::array::from_fn(|k| {
        let x = generator(k, q);
        let p = x - dir * (n.dot(x) / nd);
        du1 * m1.dot(p) + du2 * m2.dot(p)
    });
    let l = v.level(i, o.lod_bias);
    Some(std::array::from_fn(|c| {
        let g = v.uv_grad(uv, l, c);
        std::array::from_fn(|k| g.dot(duv[k]))
    }))
}

/// CPU reference of the kernel's sums over a view, in the kernel's order
/// of unknowns: `g` (6), then H's upper triangle.
pub fn cpu(v: &ViewInputs, o: &SumOptions) -> Result<[f64; SUMS]> {
    v.check()?;
    let n = v.frags.len();
    let mut s = [0.0f64; SUMS];
    for i in (0..n).filter(|&i| v.counts(i)) {
        let Some(j) = pixel_jacobian(v, o, i) else { continue };
        for (c, jc) in j.iter().enumerate() {
            let r = v.planes[at(5 * c, i, n)] - v.planes[at(5 * c + 1, i, n)];
            let w = (o.l1_scale / r.abs().max(o.floor)) as f64;
            let dl = v.d_rgb[3 * i + c] as f64;
            let mut k = 6;
            for a in 0..6 {
                s[a] += dl * jc[a] as f64;
                for b in a..6 {
                    s[k] += w * jc[a] as f64 * jc[b] as f64;
                    k += 1;
                }
            }
        }
    }
    Ok(s)
}

/// The pixels' diffuse colours with the view's rays moved by the
/// correction `(w, tau)` (turn `exp(w)`), each meeting its fragment's face's
/// plane, in f64; zeros where a pixel does not count. Finite differences
/// of `sum d_rgb . colour` are the gradient `cpu` sums.
pub fn cpu_moved(v: &ViewInputs, o: &SumOptions, w: DVec3, tau: DVec3) -> Result<Vec<f64>> {
    v.check()?;
    let (turn, c) = (exp_so3(w), o.center.as_dvec3());
    let mut out = vec![0.0; 3 * v.frags.len()];
    for i in (0..v.frags.len()).filter(|&i| v.counts(i)) {
        let f = v.frags[i];
        let (v0, e1, e2) = (v.corner(f.face, 0).as_dvec3(), v.corner(f.face, 1).as_dvec3(), v.corner(f.face, 2).as_dvec3());
        let dir = (v0 + f.b1 as f64 * e1 + f.b2 as f64 * e2 - c).normalize();
        let rgb = v.colour_where(i, [v0, v0 + e1, v0 + e2], c + tau, turn * dir, o.lod_bias);
        out[3 * i..3 * i + 3].copy_from_slice(&rgb);
    }
    Ok(out)
}

fn params(n: u32, chain: &MipChain, o: &SumOptions) -> Params {
    Params {
        n_pixels: n,
        width: chain.width,
        height: chain.height,
        levels: chain.levels,
        center: o.center.to_array(),
        lod_bias: o.lod_bias,
        l1_scale: o.l1_scale,
        floor: o.floor,
        _pad: [0; 2],
    }
}

/// Bytes of the per-workgroup sums of an `n`-pixel view.
pub fn partials_bytes(n: u32) -> u64 {
    (n.div_ceil(GROUP_PIXELS) as u64).max(1) * SUMS as u64 * 4
}

/// The GPU buffers of one view, as `encode` binds them.
pub struct GpuViewInputs<'a> {
    pub frags: &'a wgpu::Buffer,
    pub face_uv: &'a wgpu::Buffer,
    pub face_verts: &'a wgpu::Buffer,
    pub texels: &'a wgpu::Buffer,
    pub lod: Option<&'a wgpu::Buffer>,
    pub d_rgb: &'a wgpu::Buffer,
    pub planes: &'a wgpu::Buffer,
}

/// Record the sums of an `n`-pixel view into `partials`
/// (`partials_bytes(n)`), then add them into slot `slot` of `accum` (SUMS
/// f32 a slot).
#[allow(clippy::too_many_arguments)]
pub fn encode(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    n: u32,
    chain: &MipChain,
    v: &GpuViewInputs,
    o: &SumOptions,
    partials: &wgpu::Buffer,
    accum: &wgpu::Buffer,
    slot: u32,
    mut prof: Option<&mut Profiler>,
) -> Result<()> {
    if n == 0 {
        return Ok(());
    }
    let lod = v.lod.unwrap_or(v.frags);
    let binds = [v.frags, v.face_uv, v.face_verts, v.texels, lod, v.d_rgb, v.planes, partials];
    let groups = n.div_ceil(GROUP_PIXELS);
    ctx.dispatch::<TexturePoseGrad>(enc, &params(n, chain, o), &binds, Workgroups(groups as u64), prof.as_deref_mut())?;
    let sp = SumParams { groups, slot, _pad: [0; 2] };
    ctx.dispatch::<TexturePoseSum>(enc, &sp, &[partials, accum], Workgroups(1), prof)?;
    Ok(())
}

/// A view's inputs uploaded, for the one-view runs of the gradient
/// kernels (`gpu` here and in `vertex_grad`).
pub(crate) struct ViewBuffers {
    frags: gpu::GpuBuffer,
    face_uv: gpu::GpuBuffer,
    face_verts: gpu::GpuBuffer,
    texels: gpu::GpuBuffer,
    lod: Option<gpu::GpuBuffer>,
    d_rgb: gpu::GpuBuffer,
    planes: gpu::GpuBuffer,
}

impl ViewBuffers {
    pub(crate) fn upload(ctx: &GpuContext, v: &ViewInputs) -> Result<Self> {
        let up = |label: &str, data: &[f32]| gpu::buffer::upload_array(ctx, label, data);
        Ok(Self {
            frags: gpu::buffer::upload_array(ctx, "gradient fragments", v.frags)?,
            face_uv: up("gradient face uvs", v.face_uv)?,
            face_verts: up("gradient face corners", v.face_verts)?,
            texels: up("gradient texels", v.texels)?,
            lod: if v.chain.levels > 1 { Some(up("gradient lod", v.lod)?) } else { None },
            d_rgb: up("gradient d_rgb", v.d_rgb)?,
            planes: up("gradient planes", v.planes)?,
        })
    }

    pub(crate) fn inputs(&self) -> GpuViewInputs<'_> {
        GpuViewInputs {
            frags: &self.frags,
            face_uv: &self.face_uv,
            face_verts: &self.face_verts,
            texels: &self.texels,
            lod: self.lod.as_deref(),
            d_rgb: &self.d_rgb,
            planes: &self.planes,
        }
    }
}

/// The kernels on one view with upload and readback: its sums.
pub fn gpu(ctx: &GpuContext, v: &ViewInputs, o: &SumOptions) -> Result<[f64; SUMS]> {
    v.check()?;
    let n = v.frags.len() as u32;
    if n == 0 {
        return Ok([0.0; SUMS]);
    }
    let buffers = ViewBuffers::upload(ctx, v)?;
    let partials = gpu::buffer::storage_zeroed(ctx, "pose partials", partials_bytes(n))?;
    let accum = gpu::buffer::storage_zeroed(ctx, "pose sums", SUMS as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode(ctx, &mut enc, n, &v.chain, &buffers.inputs(), o, &partials, &accum, 0, None)?;
    ctx.submit_checked("texture_pose_grad", enc)?;
    let s = gpu::buffer::readback_array::<f32>(ctx, &accum)?;
    Ok(std::array::from_fn(|k| s[k] as f64))
}

/// The gradient and the metric of a slot's sums.
pub fn unpack(s: &[f64]) -> ([f64; 6], [[f64; 6]; 6]) {
    let g = std::array::from_fn(|k| s[k]);
    let mut h = [[0.0; 6]; 6];
    let pairs = (0..6).flat_map(|a| (a..6).map(move |b| (a, b)));
    for ((a, b), &v) in pairs.zip(&s[6..SUMS]) {
        (h[a][b], h[b][a]) = (v, v);
    }
    (g, h)
}

/// Levenberg damping, relative to the metric's diagonal: half a
/// Gauss-Newton step, as the texture moves under the poses too.
const DAMPING: f64 = 1.0;

/// How far one step may move a panorama.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLimits {
    /// Radians.
    pub turn: f64,
    /// Scene units.
    pub shift: f64,
}

/// Each panorama's correction: `(E, tau)`.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseCorrections {
    views: Vec<(DMat3, DVec3)>,
}

impl PoseCorrections {
    pub fn new(views: usize) -> Self {
        Self { views: vec![(DMat3::IDENTITY, DVec3::ZERO); views] }
    }

    pub fn len(&self) -> usize {
        self.views.len()
    }

    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// One damped Gauss-Newton step of panorama `k` on its sums; `false`
    /// where they do not determine one (too few pixels, a singular metric).
    pub fn step(&mut self, k: usize, sums: &[f64], limits: StepLimits) -> bool {
        let (g, h) = unpack(sums);
        let scale = (0..6).map(|i| h[i][i]).fold(0.0, f64::max);
        if !(scale > 0.0 && scale.is_finite()) {
            return false;
        }
        let mut a = h;
        for (i, row) in a.iter_mut().enumerate() {
            row[i] += DAMPING * h[i][i] + 1e-9 * scale;
        }
        let Some(d) = solve(a, g.map(|v| -v)) else { return false };
        let (mut w, mut t) = (DVec3::new(d[0], d[1], d[2]), DVec3::new(d[3], d[4], d[5]));
        if !(w.is_finite() && t.is_finite()) {
            return false;
        }
        if w.length() > limits.turn {
            w *= limits.turn / w.length();
        }
        if t.length() > limits.shift {
            t *= limits.shift / t.length();
        }
        let (turn, shift) = &mut self.views[k];
        *turn = exp_so3(w) * *turn;
        *shift += t;
        true
    }

    /// Panorama `k`'s pose (cam_from_world) with its correction: the
    /// centre shifted, the rays turned.
    pub fn refine(&self, k: usize, pose: &Pose) -> Pose {
        let (turn, shift) = &self.views[k];
        let rotation = pose.rotation * turn.transpose();
        Pose::new(rotation, -(rotation * (pose.center() + *shift)))
    }
}
