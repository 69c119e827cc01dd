//! Stacked single-channel f32 planes (one per cube face) and the kernels
//! that build a SIFT scale space on them: `gray_from_rgba8`,
//! `gaussian_blur` (separable, clamped borders) and `downsample2`.
//! GPU versions encode into a caller's command encoder so that a whole
//! pyramid is one submission; CPU references follow the shaders' order of
//! operations.

use crate::gpu::{self, Access, GpuBuffer, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::resample::{tiles, TILE};
use anyhow::{bail, Result};

#[derive(Clone, Debug, PartialEq)]
pub struct Planes {
    pub width: u32,
    pub height: u32,
    pub layers: u32,
    pub data: Vec<f32>,
}

impl Planes {
    pub fn new(width: u32, height: u32, layers: u32) -> Self {
        Self { width, height, layers, data: vec![0.0; (width * height * layers) as usize] }
    }

    pub fn at(&self, layer: u32, x: u32, y: u32) -> f32 {
        self.data[((layer * self.height + y) * self.width + x) as usize]
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

pub struct GpuPlanes {
    pub buf: GpuBuffer,
    pub width: u32,
    pub height: u32,
    pub layers: u32,
}

impl GpuPlanes {
    pub fn zeroed(ctx: &GpuContext, width: u32, height: u32, layers: u32) -> Result<Self> {
        let buf = gpu::buffer::storage_zeroed(ctx, "planes", width as u64 * height as u64 * layers as u64 * 4)?;
        Ok(Self { buf, width, height, layers })
    }

    pub fn upload(ctx: &GpuContext, p: &Planes) -> Result<Self> {
        Ok(Self { buf: gpu::buffer::upload_array(ctx, "planes", &p.data)?, width: p.width, height: p.height, layers: p.layers })
    }

    pub fn read(&self, ctx: &GpuContext) -> Result<Planes> {
        let data = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &self.buf, self.buf.size)?);
        Ok(Planes { width: self.width, height: self.height, layers: self.layers, data })
    }

    fn groups(&self) -> (u32, u32, Workgroups) {
        let (tx, per) = tiles(self.width, self.height);
        (tx, per, Workgroups(per as u64 * self.layers as u64))
    }
}

// ---- gray_from_rgba8 -------------------------------------------------------

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GrayParams {
        pub width: u32,
        pub height: u32,
        pub layers: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: [u32; 3],
    }
}

pub struct GrayFromRgba8;

impl Kernel for GrayFromRgba8 {
    const SPEC: KernelSpec = KernelSpec {
        name: "gray_from_rgba8",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "gray", "valid"],
    };
    type Params = GrayParams;
}

/// Luminance and validity (alpha > 0.5) of `layers` stacked RGBA8 images.
pub fn gray_gpu(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    rgba: &GpuBuffer,
    width: u32,
    height: u32,
    layers: u32,
) -> Result<(GpuPlanes, GpuPlanes)> {
    let gray = GpuPlanes::zeroed(ctx, width, height, layers)?;
    let valid = GpuPlanes::zeroed(ctx, width, height, layers)?;
    let (tiles_x, tiles_per_layer, groups) = gray.groups();
    let p = GrayParams { width, height, layers, tiles_x, tiles_per_layer, _pad: [0; 3] };
    ctx.dispatch::<GrayFromRgba8>(enc, &p, &[rgba, &gray.buf, &valid.buf], groups, None)?;
    Ok((gray, valid))
}

pub fn gray_cpu(rgba: &[u32], width: u32, height: u32, layers: u32) -> (Planes, Planes) {
    let mut g = Planes::new(width, height, layers);
    let mut v = Planes::new(width, height, layers);
    for (i, &w) in rgba.iter().enumerate().take(g.len()) {
        let c = crate::raster::unpack_rgba8(w);
        g.data[i] = 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        v.data[i] = if c[3] > 0.5 { 1.0 } else { 0.0 };
    }
    (g, v)
}

// ---- gaussian_blur ---------------------------------------------------------

pub const MAX_RADIUS: usize = 31;
/// Outputs per invocation along the blur axis (`SEG` in the shader).
pub const BLUR_RUN: usize = 32;
const BLUR_GROUP: u32 = 64;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct BlurParams {
        pub width: u32,
        pub height: u32,
        pub layers: u32,
        pub axis: u32,
        pub radius: u32,
        pub runs: u32,
        pub _pad: [u32; 2],
        pub weights: [f32; 32],
    }
}

pub struct GaussianBlur;

impl Kernel for GaussianBlur {
    const SPEC: KernelSpec = KernelSpec {
        name: "gaussian_blur",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([BLUR_GROUP, 1, 1]),
        bindings: &["src", "dst"],
    };
    type Params = BlurParams;
}

/// Normalised weights for offsets 0..=radius, radius = ceil(3 sigma).
pub fn gaussian_weights(sigma: f32) -> Result<Vec<f32>> {
    if sigma.is_nan() || sigma <= 0.0 {
        bail!("gaussian_blur: sigma must be positive, got {sigma}");
    }
    let r = (3.0 * sigma).ceil() as usize;
    if r > MAX_RADIUS {
        bail!("gaussian_blur: sigma {sigma} needs radius {r} > {MAX_RADIUS}; downsample first");
    }
    let w: Vec<f64> = (0..=r).map(|k| (-((k * k) as f64) / (2.0 * sigma as f64 * sigma as f64)).exp()).collect();
    let sum = w[0] + 2.0 * w[1..].iter().sum::<f64>();
    Ok(w.iter().map(|v| (v / sum) as f32).collect())
}

/// One pass's parameters.
pub fn blur_params(p: &GpuPlanes, axis: u32, w: &[f32]) -> BlurParams {
    let mut weights = [0.0; 32];
    weights[..w.len()].copy_from_slice(w);
    let len = if axis == 0 { p.width } else { p.height };
    BlurParams {
        width: p.width,
        height: p.height,
        layers: p.layers,
        axis,
        radius: w.len() as u32 - 1,
        runs: len.div_ceil(BLUR_RUN as u32),
        _pad: [0; 2],
        weights,
    }
}

/// Workgroups of one pass: one invocation per run.
pub fn blur_groups(p: &BlurParams) -> Workgroups {
    let lines = if p.axis == 0 { p.height as u64 } else { p.width as u64 };
    Workgroups::for_items(lines * p.layers as u64 * p.runs as u64, BLUR_GROUP)
}

/// Both passes, into a new plane stack.
pub fn blur_gpu(ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, src: &GpuPlanes, sigma: f32) -> Result<GpuPlanes> {
    let tmp = GpuPlanes::zeroed(ctx, src.width, src.height, src.layers)?;
    blur_gpu_via(ctx, enc, src, &tmp, sigma)
}

/// [`blur_gpu`] through a caller's scratch stack of `src`'s size: a run of
/// blurs shares one, which saves a large buffer's allocation and clearing
/// per blur.
pub fn blur_gpu_via(ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, src: &GpuPlanes, tmp: &GpuPlanes, sigma: f32) -> Result<GpuPlanes> {
    if (tmp.width, tmp.height, tmp.layers) != (src.width, src.height, src.layers) {
        bail!(
            "gaussian_blur: the scratch planes are {}x{}x{}, the source {}x{}x{}",
            tmp.width,
            tmp.height,
            tmp.layers,
            src.width,
            src.height,
            src.layers
        );
    }
    let w = gaussian_weights(sigma)?;
    let out = GpuPlanes::zeroed(ctx, src.width, src.height, src.layers)?;
    for (axis, from, to) in [(0, src, tmp), (1, tmp, &out)] {
        let p = blur_params(src, axis, &w);
        ctx.dispatch::<GaussianBlur>(enc, &p, &[&from.buf, &to.buf], blur_groups(&p), None)?;
    }
    Ok(out)
}

pub fn blur_cpu(src: &Planes, sigma: f32) -> Result<Planes> {
    let w = gaussian_weights(sigma)?;
    let r = w.len() as i64 - 1;
    let pass = |inp: &Planes, axis: u32| {
        let mut out = Planes::new(inp.width, inp.height, inp.layers);
        let (wd, ht) = (inp.width as i64, inp.height as i64);
        for l in 0..inp.layers {
            for y in 0..ht {
                for x in 0..wd {
                    let at = |xx: i64, yy: i64| inp.at(l, xx.clamp(0, wd - 1) as u32, yy.clamp(0, ht - 1) as u32);
                    let mut acc = w[0] * inp.at(l, x as u32, y as u32);
                    for k in 1..=r {
                        let (a, b) = if axis == 0 { (at(x - k, y), at(x + k, y)) } else { (at(x, y - k), at(x, y + k)) };
                        acc += w[k as usize] * (a + b);
                    }
                    out.data[((l as i64 * ht + y) * wd + x) as usize] = acc;
                }
            }
        }
        out
    };
    Ok(pass(&pass(src, 0), 1))
}

// ---- downsample2 -----------------------------------------------------------

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct DownParams {
        pub src_width: u32,
        pub src_height: u32,
        pub width: u32,
        pub height: u32,
        pub layers: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: u32,
    }
}

pub struct Downsample2;

impl Kernel for Downsample2 {
    const SPEC: KernelSpec = KernelSpec {
        name: "downsample2",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
    type Params = DownParams;
}

pub fn half(n: u32) -> u32 {
    n.div_ceil(2)
}

pub fn downsample2_gpu(ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, src: &GpuPlanes) -> Result<GpuPlanes> {
    let out = GpuPlanes::zeroed(ctx, half(src.width), half(src.height), src.layers)?;
    let (tiles_x, tiles_per_layer, groups) = out.groups();
    let p = DownParams {
        src_width: src.width,
        src_height: src.height,
        width: out.width,
        height: out.height,
        layers: src.layers,
        tiles_x,
        tiles_per_layer,
        _pad: 0,
    };
    ctx.dispatch::<Downsample2>(enc, &p, &[&src.buf, &out.buf], groups, None)?;
    Ok(out)
}

pub fn downsample2_cpu(src: &Planes) -> Planes {
    let mut out = Planes::new(half(src.width), half(src.height), src.layers);
    for l in 0..src.layers {
        for y in 0..out.height {
            for x in 0..out.width {
                out.data[((l * out.height + y) * out.width + x) as usize] = src.at(l, 2 * x, 2 * y);
            }
        }
    }
    out
}
