//! SSIM on the GPU, forward and backward, for the texture optimisation's
//! loss: `wgsl/ssim_blur.wgsl` (one separable pass of the 11-tap Gaussian
//! window, sigma 1.5, zero padding, as pytorch-ssim and nvdiffrec use) and
//! `wgsl/ssim_map.wgsl` (SSIM per pixel and channel from the blurred
//! statistics, with the coefficients of its gradient). Planes are stored
//! four to a vec4 (`at`, `wgsl/common/planes.wgsl`), so that a blur moves
//! four planes per load. `photo.rs` chains
//! them; `cpu_blur` and `cpu_map` are the references, in the shaders' f32
//! operations and order.
//!
//! Why the backward pass is two more blurs: window q's statistics are
//! Gaussian-weighted sums over its pixels, so `dS_q / dx_p` is
//! `g(q - p)` times a per-window coefficient (plus `x_p` and `y_p` times two
//! others), and the sum over the windows q that hold p is the same
//! symmetric, zero-padded blur applied to the coefficient planes.

use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use anyhow::{bail, Result};

/// Taps each side of the window's centre.
pub const RADIUS: usize = 5;
/// Pixels along the axis per `ssim_blur` invocation (RUN in the shader).
pub const RUN: u32 = 8;
pub const SIGMA: f64 = 1.5;
/// SSIM's stabilisers for values in [0, 1]: (0.01)^2 and (0.03)^2.
pub const C1: f32 = 1e-4;
pub const C2: f32 = 9e-4;
/// Statistics per channel: E[x], E[y], E[xx], E[yy], E[xy].
pub const STATS: usize = 5;
/// Gradient coefficients per channel: of E[x], E[xx], E[xy].
pub const COEFS: usize = 3;

/// Index of plane `plane` of pixel `pixel` in an `n`-pixel image: planes
/// four to a vec4, the vec4 groups plane-major.
pub fn at(plane: usize, pixel: usize, n: usize) -> usize {
    (plane / 4) * 4 * n + 4 * pixel + plane % 4
}

/// f32 values that `planes` planes of `n` pixels take: whole vec4 groups.
pub fn packed_len(planes: usize, n: usize) -> usize {
    planes.div_ceil(4) * 4 * n
}

/// The window's taps from -RADIUS to RADIUS, summing to 1.
pub fn weights() -> [f32; 2 * RADIUS + 1] {
    let g: Vec<f64> = (0..=2 * RADIUS).map(|k| (-((k as f64 - RADIUS as f64).powi(2)) / (2.0 * SIGMA * SIGMA)).exp()).collect();
    let s: f64 = g.iter().sum();
    std::array::from_fn(|k| (g[k] / s) as f32)
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct BlurParams {
        pub width: u32,
        pub height: u32,
        /// vec4s per pixel (four planes each).
        pub groups: u32,
        /// 0: along rows, 1: along columns.
        pub axis: u32,
        pub weights: [[f32; 4]; 3],
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct MapParams {
        pub n_pixels: u32,
        pub c1: f32,
        pub c2: f32,
        /// The loss's weight of a counted window's SSIM, negated: SSIM enters
        /// the loss as `w_ssim * (1 - S) / (3 * count)`.
        pub coef_scale: f32,
    }
}

pub struct SsimBlur;
pub struct SsimMap;

impl Kernel for SsimBlur {
    const SPEC: KernelSpec = KernelSpec {
        name: "ssim_blur",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["src", "dst"],
    };
    type Params = BlurParams;
}

impl Kernel for SsimMap {
    const SPEC: KernelSpec = KernelSpec {
        name: "ssim_map",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["stats", "planes", "ssim", "coef"],
    };
    type Params = MapParams;
}

fn blur_params(width: u32, height: u32, groups: u32, axis: u32) -> BlurParams {
    let w = weights();
    let mut packed = [[0f32; 4]; 3];
    for (k, v) in w.iter().enumerate() {
        packed[k / 4][k % 4] = *v;
    }
    BlurParams { width, height, groups, axis, weights: packed }
}

fn check_blur(len: usize, width: u32, height: u32, groups: u32, axis: u32) -> Result<()> {
    if axis > 1 {
        bail!("ssim_blur: axis {axis} is neither rows (0) nor columns (1)");
    }
    if len != width as usize * height as usize * groups as usize * 4 {
        bail!("ssim_blur: {len} values are not {groups} vec4s per pixel of {width}x{height}");
    }
    Ok(())
}

/// CPU reference of one `ssim_blur` pass over `groups` vec4s per pixel.
pub fn cpu_blur(src: &[f32], width: u32, height: u32, groups: u32, axis: u32) -> Result<Vec<f32>> {
    check_blur(src.len(), width, height, groups, axis)?;
    let w = weights();
    let (wd, ht) = (width as i64, height as i64);
    let n = (wd * ht) as usize;
    let mut dst = vec![0f32; src.len()];
    for (i, d) in dst.chunks_exact_mut(4).enumerate() {
        let (base, pix) = ((i / n) * n, (i % n) as i64);
        let (x, y) = (pix % wd, pix / wd);
        let mut s = [0f32; 4];
        for k in -(RADIUS as i64)..=RADIUS as i64 {
            let (xx, yy) = if axis == 0 { (x + k, y) } else { (x, y + k) };
            if (0..wd).contains(&xx) && (0..ht).contains(&yy) {
                let j = 4 * (base + (yy * wd + xx) as usize);
                for (l, sl) in s.iter_mut().enumerate() {
                    *sl += w[(k + RADIUS as i64) as usize] * src[j + l];
                }
            }
        }
        d.copy_from_slice(&s);
    }
    Ok(dst)
}

/// Record one blur pass of `groups` vec4s per pixel from `src` into `dst`.
#[allow(clippy::too_many_arguments)]
pub fn encode_blur(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    width: u32,
    height: u32,
    groups: u32,
    axis: u32,
    src: &wgpu::Buffer,
    dst: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let items = width as u64 * height as u64 * groups as u64;
    if src.size() < items * 16 || dst.size() < items * 16 {
        bail!("ssim_blur: {groups} vec4s per pixel of {width}x{height} need {} bytes, not {} and {}", items * 16, src.size(), dst.size());
    }
    let p = blur_params(width, height, groups, axis);
    let (along, across) = if axis == 0 { (width, height) } else { (height, width) };
    let invocations = along.div_ceil(RUN) as u64 * across as u64 * groups as u64;
    ctx.dispatch::<SsimBlur>(enc, &p, &[src, dst], Workgroups::for_items(invocations, 64), prof)?;
    Ok(())
}

/// `ssim_blur` with upload and readback.
pub fn gpu_blur(ctx: &GpuContext, src: &[f32], width: u32, height: u32, groups: u32, axis: u32) -> Result<Vec<f32>> {
    check_blur(src.len(), width, height, groups, axis)?;
    if src.is_empty() {
        return Ok(Vec::new());
    }
    let s = gpu::buffer::upload_array(ctx, "ssim src", src)?;
    let d = gpu::buffer::storage_zeroed(ctx, "ssim dst", src.len() as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_blur(ctx, &mut enc, width, height, groups, axis, &s, &d, None)?;
    ctx.submit_checked("ssim_blur", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &d)?)
}

fn check_map(stats: &[f32], planes: &[f32], n: usize) -> Result<()> {
    if stats.len() < packed_len(3 * STATS, n) || planes.len() < packed_len(16, n) {
        bail!("ssim_map: {} statistics and {} plane values for {n} pixels", stats.len(), planes.len());
    }
    Ok(())
}

/// CPU reference of `ssim_map`: SSIM (three planes, plane-major) and the
/// gradient coefficients (nine planes, packed as `at`) from `stats`
/// (fifteen blurred planes) and the weight plane of `planes` (its plane 15).
pub fn cpu_map(stats: &[f32], planes: &[f32], n: usize, coef_scale: f32) -> Result<(Vec<f32>, Vec<f32>)> {
    check_map(stats, planes, n)?;
    let (mut ssim, mut coef) = (vec![0f32; 3 * n], vec![0f32; packed_len(3 * COEFS, n)]);
    for i in 0..n {
        let g = coef_scale * planes[at(15, i, n)];
        for c in 0..3 {
            let st = |j: usize| stats[at(STATS * c + j, i, n)];
            let (mx, my) = (st(0), st(1));
            let (sxx, syy, sxy) = (st(2) - mx * mx, st(3) - my * my, st(4) - mx * my);
            let (n1, n2) = (2.0 * mx * my + C1, 2.0 * sxy + C2);
            let (d1, d2) = (mx * mx + my * my + C1, sxx + syy + C2);
            let s = n1 * n2 / (d1 * d2);
            ssim[c * n + i] = s;
            coef[at(COEFS * c, i, n)] = g * s * (2.0 * my / n1 - 2.0 * my / n2 - 2.0 * mx / d1 + 2.0 * mx / d2);
            coef[at(COEFS * c + 1, i, n)] = -g * s / d2;
            coef[at(COEFS * c + 2, i, n)] = 2.0 * g * s / n2;
        }
    }
    Ok((ssim, coef))
}

/// Record `ssim_map`.
#[allow(clippy::too_many_arguments)]
pub fn encode_map(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    n: u32,
    coef_scale: f32,
    stats: &wgpu::Buffer,
    planes: &wgpu::Buffer,
    ssim: &wgpu::Buffer,
    coef: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let p = MapParams { n_pixels: n, c1: C1, c2: C2, coef_scale };
    ctx.dispatch::<SsimMap>(enc, &p, &[stats, planes, ssim, coef], Workgroups::for_items(n as u64, 64), prof)?;
    Ok(())
}

/// `ssim_map` with upload and readback.
pub fn gpu_map(ctx: &GpuContext, stats: &[f32], planes: &[f32], n: usize, coef_scale: f32) -> Result<(Vec<f32>, Vec<f32>)> {
    check_map(stats, planes, n)?;
    if n == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    let sb = gpu::buffer::upload_array(ctx, "ssim stats", stats)?;
    let pb = gpu::buffer::upload_array(ctx, "ssim planes", planes)?;
    let s = gpu::buffer::storage_zeroed(ctx, "ssim", 3 * n as u64 * 4)?;
    let c = gpu::buffer::storage_zeroed(ctx, "ssim coef", packed_len(3 * COEFS, n) as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_map(ctx, &mut enc, n as u32, coef_scale, &sb, &pb, &s, &c, None)?;
    ctx.submit_checked("ssim_map", enc)?;
    Ok((gpu::buffer::readback_array(ctx, &s)?, gpu::buffer::readback_array(ctx, &c)?))
}
