//! `wgsl/texture_sample.wgsl` and its backward scatters
//! (`texture_sample_backward_fixed64.wgsl` and `_fixed.wgsl`,
//! deterministic, what training uses; `texture_sample_backward.wgsl` and
//! `_cas.wgsl`, float; see `gpu::scatter`): a
//! bilinear lookup of every channel at each fragment's uv, or a trilinear
//! one across a mip chain (`mip.rs`) at each fragment's level of detail
//! (`lod.rs`), and the adjoint that scatters output gradients to the
//! texels of every level. The uv convention and the taps live in
//! `wgsl/common/texel.wgsl`; `taps`, `mip_taps` and `fragment_uv` here are
//! their f32 twins, and `cpu_forward_mip` / `cpu_backward_mip` the
//! references (`cpu_forward` / `cpu_backward` their one-level case).

use super::mip::MipChain;
use super::raster::{Fragment, NO_FACE};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Scatter, ScatterTarget, Workgroups};
use anyhow::{bail, Result};
use glam::Vec2;

/// `width x height` texels of `channels` f32 each, row-major, channels
/// innermost. Row 0 is the top of the image (uv v = 0), as in glTF.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    pub channels: u32,
    pub data: Vec<f32>,
}

impl Texture {
    pub fn new(width: u32, height: u32, channels: u32) -> Self {
        Self { width, height, channels, data: vec![0.0; width as usize * height as usize * channels as usize] }
    }

    fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.channels == 0 {
            bail!("texture: {}x{} texels of {} channels is empty", self.width, self.height, self.channels);
        }
        let n = self.width as usize * self.height as usize * self.channels as usize;
        if self.data.len() != n {
            bail!("texture: {} values for {}x{}x{}", self.data.len(), self.width, self.height, self.channels);
        }
        Ok(())
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_pixels: u32,
        pub width: u32,
        pub height: u32,
        pub channels: u32,
        /// Values per fragment in the output (forward) or its gradient
        /// (backward), the texture's channels first: a stride past `channels`
        /// lets the lookup fill the front of a wider record, such as the
        /// specular network's inputs.
        pub stride: u32,
        /// Mip levels in the texel buffer (1: bilinear, and no level of detail
        /// is read).
        pub levels: u32,
        pub _pad: [u32; 2],
    }
}

const IO: &[Access] = &[Access::Read, Access::Read, Access::Read, Access::ReadWrite, Access::Read];

pub struct TextureSample;
pub struct TextureSampleBackward;
pub struct TextureSampleBackwardCas;
pub struct TextureSampleBackwardFixed;
pub struct TextureSampleBackwardFixed64;

impl Kernel for TextureSample {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_sample",
        entry: "main",
        storage: IO,
        workgroup: None,
        bindings: &["frags", "face_uv", "texels", "out", "lod"],
    };
    type Params = Params;
}

impl Kernel for TextureSampleBackward {
    const SPEC: KernelSpec =
        KernelSpec { name: "texture_sample_backward", bindings: &["frags", "face_uv", "d_out", "d_texels", "lod"], ..TextureSample::SPEC };
    type Params = Params;
}

impl Kernel for TextureSampleBackwardCas {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_sample_backward_cas",
        bindings: &["frags", "face_uv", "d_out", "cas_sums", "lod"],
        ..TextureSample::SPEC
    };
    type Params = Params;
}

impl Kernel for TextureSampleBackwardFixed {
    /// `IO` with the gradient as fixed-point sums.
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_sample_backward_fixed",
        bindings: &["frags", "face_uv", "d_out", "fixed_sums", "lod"],
        ..TextureSample::SPEC
    };
    type Params = Params;
}

impl Kernel for TextureSampleBackwardFixed64 {
    /// `IO` with the gradient as fixed-point sums, added as u64s.
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_sample_backward_fixed64",
        bindings: &["frags", "face_uv", "d_out", "fixed_sums", "lod"],
        ..TextureSample::SPEC
    };
    type Params = Params;
}

/// The shader's `fragment_uv`: `face_uv` holds six f32 per face, (u, v) of
/// its three corners.
pub fn fragment_uv(face_uv: &[f32], f: &Fragment) -> Vec2 {
    let k = 6 * f.face as usize;
    let uv = |j: usize| Vec2::new(face_uv[k + 2 * j], face_uv[k + 2 * j + 1]);
    (1.0 - f.b1 - f.b2) * uv(0) + f.b1 * uv(1) + f.b2 * uv(2)
}

/// The shader's `bilinear_taps`: four texel indices and their weights.
pub fn taps(uv: Vec2, width: u32, height: u32) -> ([u32; 4], [f32; 4]) {
    let size = Vec2::new(width as f32, height as f32);
    let p = (uv * size - 0.5).clamp(Vec2::splat(-1.0), size);
    let base = p.floor();
    let f = p - base;
    let (bx, by) = (base.x as i32, base.y as i32);
    let cx = |x: i32| x.clamp(0, width as i32 - 1) as u32;
    let cy = |y: i32| y.clamp(0, height as i32 - 1) as u32;
    let (x0, x1, y0, y1) = (cx(bx), cx(bx + 1), cy(by), cy(by + 1));
    let idx = [y0 * width + x0, y0 * width + x1, y1 * width + x0, y1 * width + x1];
    let w = [(1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y];
    (idx, w)
}

/// The shader's `mip_taps`: (texel index into the chain, weight) of the
/// four bilinear taps at level floor(lod), and four more at the next level
/// when lod has a fraction; `levels` 1 ignores `lod`.
pub fn mip_taps(uv: Vec2, chain: &MipChain, lod: f32) -> Vec<(u32, f32)> {
    let level = |k: u32, scale: f32| {
        let l = chain.level(k);
        let (idx, w) = taps(uv, l.width, l.height);
        (0..4).map(move |j| (idx[j] + l.offset, w[j] * scale))
    };
    if chain.levels <= 1 {
        return level(0, 1.0).collect();
    }
    let l = if lod >= 0.0 { lod.clamp(0.0, (chain.levels - 1) as f32) } else { 0.0 };
    let k0 = (l.floor() as u32).min(chain.levels - 1);
    let f = l - k0 as f32;
    if k0 + 1 >= chain.levels || f == 0.0 {
        return level(k0, 1.0).collect();
    }
    level(k0, 1.0 - f).chain(level(k0 + 1, f)).collect()
}

fn check(frags: &[Fragment], face_uv: &[f32]) -> Result<()> {
    if !face_uv.len().is_multiple_of(6) {
        bail!("texture_sample: {} uv values are not six per face", face_uv.len());
    }
    let faces = face_uv.len() / 6;
    if let Some(f) = frags.iter().find(|f| f.face != NO_FACE && f.face as usize >= faces) {
        bail!("texture_sample: a fragment sees face {} but only {faces} faces have uvs", f.face);
    }
    Ok(())
}

fn check_stride(channels: u32, stride: u32) -> Result<()> {
    if stride < channels {
        bail!("texture_sample: a stride of {stride} values per fragment cannot hold {channels} channels");
    }
    Ok(())
}

/// The checks of a lookup in `chain` holding `data`, with `lod` per
/// fragment where it has more than one level.
fn check_mip(frags: &[Fragment], face_uv: &[f32], chain: &MipChain, data_len: usize, lod: &[f32], stride: u32) -> Result<()> {
    chain.check()?;
    check(frags, face_uv)?;
    check_stride(chain.channels, stride)?;
    if data_len != chain.values() {
        bail!("texture_sample: {data_len} values for a {} mip chain of {} values", chain, chain.values());
    }
    if chain.levels > 1 && lod.len() != frags.len() {
        bail!("texture_sample: {} levels of detail for {} fragments", lod.len(), frags.len());
    }
    Ok(())
}

/// CPU reference of `texture_sample` on a mip chain: `stride` values per
/// fragment, the first `channels` the lookup (zero where it sees no face),
/// the rest zero.
pub fn cpu_forward_mip(frags: &[Fragment], face_uv: &[f32], chain: &MipChain, data: &[f32], lod: &[f32], stride: u32) -> Result<Vec<f32>> {
    check_mip(frags, face_uv, chain, data.len(), lod, stride)?;
    let (c, s) = (chain.channels as usize, stride as usize);
    let mut out = vec![0.0; frags.len() * s];
    for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit()) {
        let t = mip_taps(fragment_uv(face_uv, f), chain, lod.get(i).copied().unwrap_or(0.0));
        for k in 0..c {
            out[i * s + k] = t.iter().map(|&(j, w)| w * data[j as usize * c + k]).sum();
        }
    }
    Ok(out)
}

/// CPU reference of the backward pass on a mip chain: the gradient of
/// `sum(d_out * forward(chain))` to every level's texels, accumulated in
/// fragment order (`mip::cpu_adjoint` then carries it to level 0); `d_out`
/// holds `stride` values per fragment, the first `channels` read.
pub fn cpu_backward_mip(
    frags: &[Fragment],
    face_uv: &[f32],
    chain: &MipChain,
    lod: &[f32],
    d_out: &[f32],
    stride: u32,
) -> Result<Vec<f32>> {
    check_mip(frags, face_uv, chain, chain.values(), lod, stride)?;
    let (c, s) = (chain.channels as usize, stride as usize);
    if d_out.len() != frags.len() * s {
        bail!("texture_sample backward: {} gradients for {} fragments of {s} values", d_out.len(), frags.len());
    }
    let mut d = vec![0.0; chain.values()];
    for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit()) {
        let t = mip_taps(fragment_uv(face_uv, f), chain, lod.get(i).copied().unwrap_or(0.0));
        for k in 0..c {
            let g = d_out[i * s + k];
            for &(j, w) in &t {
                d[j as usize * c + k] += w * g;
            }
        }
    }
    Ok(d)
}

/// CPU reference of the bilinear `texture_sample` (one level).
pub fn cpu_forward(frags: &[Fragment], face_uv: &[f32], tex: &Texture, stride: u32) -> Result<Vec<f32>> {
    tex.check()?;
    cpu_forward_mip(frags, face_uv, &MipChain::single(tex), &tex.data, &[], stride)
}

/// CPU reference of the bilinear backward pass: the texel gradient.
pub fn cpu_backward(frags: &[Fragment], face_uv: &[f32], tex: &Texture, d_out: &[f32], stride: u32) -> Result<Vec<f32>> {
    tex.check()?;
    cpu_backward_mip(frags, face_uv, &MipChain::single(tex), &[], d_out, stride)
}

/// A mip chain and the level of detail per fragment to look it up at.
#[derive(Clone, Copy)]
pub struct Mip<'a> {
    pub levels: u32,
    /// f32 per fragment (`lod.rs`).
    pub lod: &'a wgpu::Buffer,
}

fn params(n_pixels: u32, tex: &Texture, stride: u32, mip: Option<Mip>) -> Result<Params> {
    check_stride(tex.channels, stride)?;
    let levels = mip.map_or(1, |m| m.levels.max(1));
    Ok(Params { n_pixels, width: tex.width, height: tex.height, channels: tex.channels, stride, levels, _pad: [0; 2] })
}

/// Record the forward lookup of `n_pixels` fragments into `out`, `stride`
/// values per fragment; with `mip`, `texels` holds the whole chain.
#[allow(clippy::too_many_arguments)]
pub fn encode_forward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    n_pixels: u32,
    tex: &Texture,
    frags: &wgpu::Buffer,
    face_uv: &wgpu::Buffer,
    texels: &wgpu::Buffer,
    out: &wgpu::Buffer,
    stride: u32,
    mip: Option<Mip>,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let g = Workgroups::for_items(n_pixels as u64, 64);
    // Without a chain no level of detail is read; any buffer binds.
    let lod = mip.map_or(frags, |m| m.lod);
    ctx.dispatch::<TextureSample>(enc, &params(n_pixels, tex, stride, mip)?, &[frags, face_uv, texels, out, lod], g, prof)?;
    Ok(())
}

/// Record the backward scatter, adding into `d_texels` (clear it first for
/// a fresh gradient and resolve it after; with `mip`, it holds the whole
/// chain, and `mip::encode_adjoint` carries it to level 0). `tex` gives
/// only the texture's dimensions; `d_out` holds `stride` values per
/// fragment.
#[allow(clippy::too_many_arguments)]
pub fn encode_backward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    n_pixels: u32,
    tex: &Texture,
    frags: &wgpu::Buffer,
    face_uv: &wgpu::Buffer,
    d_out: &wgpu::Buffer,
    d_texels: &ScatterTarget,
    stride: u32,
    mip: Option<Mip>,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let g = Workgroups::for_items(n_pixels as u64, 64);
    let lod = mip.map_or(frags, |m| m.lod);
    let p = params(n_pixels, tex, stride, mip)?;
    let s = [frags, face_uv, d_out, d_texels.target(), lod];
    match d_texels.scatter {
        Scatter::FixedPoint => ctx.dispatch::<TextureSampleBackwardFixed>(enc, &p, &s, g, prof)?,
        Scatter::FixedPoint64 => ctx.dispatch::<TextureSampleBackwardFixed64>(enc, &p, &s, g, prof)?,
        Scatter::FloatAtomics => ctx.dispatch::<TextureSampleBackward>(enc, &p, &s, g, prof)?,
        Scatter::CompareAndSwap => ctx.dispatch::<TextureSampleBackwardCas>(enc, &p, &s, g, prof)?,
    }
    Ok(())
}

/// `texture_sample` on a mip chain with upload and readback.
pub fn gpu_forward_mip(
    ctx: &GpuContext,
    frags: &[Fragment],
    face_uv: &[f32],
    chain: &MipChain,
    data: &[f32],
    lod: &[f32],
    stride: u32,
) -> Result<Vec<f32>> {
    check_mip(frags, face_uv, chain, data.len(), lod, stride)?;
    let n = frags.len();
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let uvb = gpu::buffer::upload_array(ctx, "face uvs", face_uv)?;
    let tb = gpu::buffer::upload_array(ctx, "texels", data)?;
    let lb = (chain.levels > 1).then(|| gpu::buffer::upload_array(ctx, "lod", lod)).transpose()?;
    let out = gpu::buffer::storage_zeroed(ctx, "sampled", (n * stride as usize * 4) as u64)?;
    let mip = lb.as_ref().map(|l| Mip { levels: chain.levels, lod: l });
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_forward(ctx, &mut enc, n as u32, &chain.dims(), &fb, &uvb, &tb, &out, stride, mip, None)?;
    ctx.submit_checked("texture_sample", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &out)?)
}

/// The bilinear `texture_sample` with upload and readback.
pub fn gpu_forward(ctx: &GpuContext, frags: &[Fragment], face_uv: &[f32], tex: &Texture, stride: u32) -> Result<Vec<f32>> {
    tex.check()?;
    gpu_forward_mip(ctx, frags, face_uv, &MipChain::single(tex), &tex.data, &[], stride)
}

/// The backward pass on a mip chain with upload and readback: the gradient
/// to every level's texels (before the adjoint).
#[allow(clippy::too_many_arguments)]
pub fn gpu_backward_mip(
    ctx: &GpuContext,
    frags: &[Fragment],
    face_uv: &[f32],
    chain: &MipChain,
    lod: &[f32],
    d_out: &[f32],
    stride: u32,
    scatter: Scatter,
) -> Result<Vec<f32>> {
    check_mip(frags, face_uv, chain, chain.values(), lod, stride)?;
    if d_out.len() != frags.len() * stride as usize {
        bail!("texture_sample backward: {} gradients for {} fragments of {stride} values", d_out.len(), frags.len());
    }
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let uvb = gpu::buffer::upload_array(ctx, "face uvs", face_uv)?;
    let gb = gpu::buffer::upload_array(ctx, "d sampled", d_out)?;
    let lb = (chain.levels > 1).then(|| gpu::buffer::upload_array(ctx, "lod", lod)).transpose()?;
    let d = ScatterTarget::new(ctx, "d texels", chain.values() as u32, (chain.values() * 4) as u64, scatter)?;
    let mip = lb.as_ref().map(|l| Mip { levels: chain.levels, lod: l });
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_backward(ctx, &mut enc, frags.len() as u32, &chain.dims(), &fb, &uvb, &gb, &d, stride, mip, None)?;
    d.encode_resolve(ctx, &mut enc, None)?;
    ctx.submit_checked("texture_sample_backward", enc)?;
    Ok(gpu::buffer::readback_array(ctx, d.values()?)?)
}

/// The bilinear backward pass with upload and readback: the texel gradient.
pub fn gpu_backward(
    ctx: &GpuContext,
    frags: &[Fragment],
    face_uv: &[f32],
    tex: &Texture,
    d_out: &[f32],
    stride: u32,
    scatter: Scatter,
) -> Result<Vec<f32>> {
    tex.check()?;
    gpu_backward_mip(ctx, frags, face_uv, &MipChain::single(tex), &[], d_out, stride, scatter)
}
