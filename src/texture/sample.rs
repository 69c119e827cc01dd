//! `wgsl/texture_sample.wgsl` and its backward pair
//! (`texture_sample_backward.wgsl`, `texture_sample_backward_cas.wgsl`): a
//! bilinear lookup of every channel at each fragment's uv, and the adjoint
//! that scatters output gradients to the texels. The uv convention and the
//! taps live in `wgsl/common/texel.wgsl`; `taps` and `fragment_uv` here are
//! their f32 twins, and `cpu_forward` / `cpu_backward` the references.

use super::raster::{Fragment, NO_FACE};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Scatter, Workgroups};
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

#[repr(C)]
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
    pub _pad: [u32; 3],
}

const IO: &[Access] = &[Access::Read, Access::Read, Access::Read, Access::ReadWrite];

pub struct TextureSample;
pub struct TextureSampleBackward;
pub struct TextureSampleBackwardCas;

impl Kernel for TextureSample {
    const SPEC: KernelSpec = KernelSpec { name: "texture_sample", entry: "main", storage: IO, workgroup: None };
    type Params = Params;
}

impl Kernel for TextureSampleBackward {
    const SPEC: KernelSpec = KernelSpec { name: "texture_sample_backward", entry: "main", storage: IO, workgroup: None };
    type Params = Params;
}

impl Kernel for TextureSampleBackwardCas {
    const SPEC: KernelSpec = KernelSpec { name: "texture_sample_backward_cas", entry: "main", storage: IO, workgroup: None };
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

fn check(frags: &[Fragment], face_uv: &[f32], tex: &Texture) -> Result<()> {
    tex.check()?;
    if !face_uv.len().is_multiple_of(6) {
        bail!("texture_sample: {} uv values are not six per face", face_uv.len());
    }
    let faces = face_uv.len() / 6;
    if let Some(f) = frags.iter().find(|f| f.face != NO_FACE && f.face as usize >= faces) {
        bail!("texture_sample: a fragment sees face {} but only {faces} faces have uvs", f.face);
    }
    Ok(())
}

fn check_stride(tex: &Texture, stride: u32) -> Result<()> {
    if stride < tex.channels {
        bail!("texture_sample: a stride of {stride} values per fragment cannot hold {} channels", tex.channels);
    }
    Ok(())
}

/// CPU reference of `texture_sample`: `stride` values per fragment, the
/// first `channels` the lookup (zero where it sees no face), the rest zero.
pub fn cpu_forward(frags: &[Fragment], face_uv: &[f32], tex: &Texture, stride: u32) -> Result<Vec<f32>> {
    check(frags, face_uv, tex)?;
    check_stride(tex, stride)?;
    let (c, s) = (tex.channels as usize, stride as usize);
    let mut out = vec![0.0; frags.len() * s];
    for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit()) {
        let (idx, w) = taps(fragment_uv(face_uv, f), tex.width, tex.height);
        for k in 0..c {
            let t = |j: usize| tex.data[idx[j] as usize * c + k];
            out[i * s + k] = w[0] * t(0) + w[1] * t(1) + w[2] * t(2) + w[3] * t(3);
        }
    }
    Ok(out)
}

/// CPU reference of the backward pass: the texel gradient of
/// `sum(d_out * forward(texels))`, accumulated in fragment order; `d_out`
/// holds `stride` values per fragment, the first `channels` read.
pub fn cpu_backward(frags: &[Fragment], face_uv: &[f32], tex: &Texture, d_out: &[f32], stride: u32) -> Result<Vec<f32>> {
    check(frags, face_uv, tex)?;
    check_stride(tex, stride)?;
    let (c, s) = (tex.channels as usize, stride as usize);
    if d_out.len() != frags.len() * s {
        bail!("texture_sample backward: {} gradients for {} fragments of {s} values", d_out.len(), frags.len());
    }
    let mut d = vec![0.0; tex.data.len()];
    for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit()) {
        let (idx, w) = taps(fragment_uv(face_uv, f), tex.width, tex.height);
        for k in 0..c {
            let g = d_out[i * s + k];
            for j in 0..4 {
                d[idx[j] as usize * c + k] += w[j] * g;
            }
        }
    }
    Ok(d)
}

fn params(n_pixels: u32, tex: &Texture, stride: u32) -> Result<Params> {
    check_stride(tex, stride)?;
    Ok(Params { n_pixels, width: tex.width, height: tex.height, channels: tex.channels, stride, _pad: [0; 3] })
}

/// Record the forward lookup of `n_pixels` fragments into `out`, `stride`
/// values per fragment.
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
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let g = Workgroups::for_items(n_pixels as u64, 64);
    ctx.dispatch::<TextureSample>(enc, &params(n_pixels, tex, stride)?, &[frags, face_uv, texels, out], g, prof)?;
    Ok(())
}

/// Record the backward scatter, adding into `d_texels` (zero it first for
/// a fresh gradient). `tex` gives only the texture's dimensions; `d_out`
/// holds `stride` values per fragment.
#[allow(clippy::too_many_arguments)]
pub fn encode_backward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    n_pixels: u32,
    tex: &Texture,
    frags: &wgpu::Buffer,
    face_uv: &wgpu::Buffer,
    d_out: &wgpu::Buffer,
    d_texels: &wgpu::Buffer,
    stride: u32,
    scatter: Scatter,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let g = Workgroups::for_items(n_pixels as u64, 64);
    let (p, s) = (params(n_pixels, tex, stride)?, [frags, face_uv, d_out, d_texels]);
    match scatter {
        Scatter::FloatAtomics => ctx.dispatch::<TextureSampleBackward>(enc, &p, &s, g, prof)?,
        Scatter::CompareAndSwap => ctx.dispatch::<TextureSampleBackwardCas>(enc, &p, &s, g, prof)?,
    }
    Ok(())
}

/// `texture_sample` with upload and readback.
pub fn gpu_forward(ctx: &GpuContext, frags: &[Fragment], face_uv: &[f32], tex: &Texture, stride: u32) -> Result<Vec<f32>> {
    check(frags, face_uv, tex)?;
    check_stride(tex, stride)?;
    let n = frags.len();
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let uvb = gpu::buffer::upload_array(ctx, "face uvs", face_uv)?;
    let tb = gpu::buffer::upload_array(ctx, "texels", &tex.data)?;
    let out = gpu::buffer::storage_zeroed(ctx, "sampled", (n * stride as usize * 4) as u64)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_forward(ctx, &mut enc, n as u32, tex, &fb, &uvb, &tb, &out, stride, None)?;
    ctx.submit_checked("texture_sample", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &out)?)
}

/// The backward pass with upload and readback: the texel gradient.
pub fn gpu_backward(
    ctx: &GpuContext,
    frags: &[Fragment],
    face_uv: &[f32],
    tex: &Texture,
    d_out: &[f32],
    stride: u32,
    scatter: Scatter,
) -> Result<Vec<f32>> {
    check(frags, face_uv, tex)?;
    check_stride(tex, stride)?;
    if d_out.len() != frags.len() * stride as usize {
        bail!("texture_sample backward: {} gradients for {} fragments of {stride} values", d_out.len(), frags.len());
    }
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let uvb = gpu::buffer::upload_array(ctx, "face uvs", face_uv)?;
    let gb = gpu::buffer::upload_array(ctx, "d sampled", d_out)?;
    let d = gpu::buffer::storage_zeroed(ctx, "d texels", (tex.data.len() * 4) as u64)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_backward(ctx, &mut enc, frags.len() as u32, tex, &fb, &uvb, &gb, &d, stride, scatter, None)?;
    ctx.submit_checked("texture_sample_backward", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &d)?)
}
