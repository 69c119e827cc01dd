//! The view-dependent half of the appearance model: a specular feature
//! texture K_s (three channels, zero at the start) and a small network
//! f_s(K_s, v) -> specular RGB evaluated per pixel, with v the world-space
//! viewing direction (IM360, eq. 5). The network runs on the geometry
//! stage's MLP kernels (`nn::mlp`); this module holds its shape and
//! `wgsl/view_dirs.wgsl`, which writes v into the network's inputs beside
//! the K_s lookup (`sample.rs` with a stride), with `cpu_view_dirs` its
//! reference.

use super::raster::Lens;
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::nn::mlp::{Activation, MlpConfig};
use crate::scene::camera::Pose;
use anyhow::{bail, Result};
use glam::Mat3;

/// Channels of K_s.
pub const FEATURES: usize = 3;
/// The network's inputs per pixel: K_s, then the direction.
pub const INPUTS: usize = FEATURES + 3;

/// `(K_s, v)` -> `hidden_layers` ReLU layers of `hidden` units -> RGB.
/// IM360's is two layers of 32.
pub fn network(hidden: usize, hidden_layers: usize) -> MlpConfig {
    let mut dims = vec![INPUTS];
    dims.extend(std::iter::repeat_n(hidden, hidden_layers));
    dims.push(3);
    MlpConfig { dims, activation: Activation::Relu }
}

/// Kaiming-uniform weights from `seed`, with the output layer zero: the
/// specular term starts at zero, so the optimisation starts from the
/// initial texture's image exactly, and the output layer's gradient (the
/// hidden activations of the directions) is what wakes the rest.
pub fn init_weights(cfg: &MlpConfig, seed: u64) -> Vec<f32> {
    let mut w = cfg.init(seed);
    let last = cfg.dims[cfg.dims.len() - 2];
    let n_last = 3 * (last + 1);
    let len = w.len();
    w[len - n_last..].iter_mut().for_each(|v| *v = 0.0);
    w
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub world_from_cam: [[f32; 4]; 3],
        pub lens: u32,
        pub width: u32,
        pub height: u32,
        pub stride: u32,
        pub intrinsics: [f32; 4],
        pub offset: u32,
        pub _pad: [u32; 3],
    }
}

pub struct ViewDirs;

impl Kernel for ViewDirs {
    const SPEC: KernelSpec =
        KernelSpec { name: "view_dirs", entry: "main", storage: &[Access::ReadWrite], workgroup: None, bindings: &["out"] };
    type Params = Params;
}

fn params(pose: &Pose, lens: &Lens, stride: u32, offset: u32) -> Result<Params> {
    lens.check()?;
    if offset + 3 > stride {
        bail!("view_dirs: three values at offset {offset} do not fit a record of {stride}");
    }
    let (width, height) = lens.size();
    let (world_from_cam, code, intrinsics) = lens.shader_params(pose);
    Ok(Params { world_from_cam, lens: code, width, height, stride, intrinsics, offset, _pad: [0; 3] })
}

/// CPU reference: `stride` values per pixel, the direction at `offset`,
/// the rest zero.
pub fn cpu_view_dirs(pose: &Pose, lens: &Lens, stride: u32, offset: u32) -> Result<Vec<f32>> {
    params(pose, lens, stride, offset)?;
    let (width, height) = lens.size();
    let wc: Mat3 = pose.rotation.transpose().as_mat3();
    let s = stride as usize;
    let mut out = vec![0f32; width as usize * height as usize * s];
    for y in 0..height {
        for x in 0..width {
            let d = (wc * lens.ray(x, y)).normalize();
            let o = (y * width + x) as usize * s + offset as usize;
            out[o..o + 3].copy_from_slice(&d.to_array());
        }
    }
    Ok(out)
}

/// Record the directions of `pose`'s pixels into `out`.
#[allow(clippy::too_many_arguments)]
pub fn encode_view_dirs(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    pose: &Pose,
    lens: &Lens,
    out: &wgpu::Buffer,
    stride: u32,
    offset: u32,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let p = params(pose, lens, stride, offset)?;
    let n = p.width as u64 * p.height as u64;
    if out.size() < n * stride as u64 * 4 {
        bail!("view_dirs: {n} pixels of {stride} values do not fit {} bytes", out.size());
    }
    ctx.dispatch::<ViewDirs>(enc, &p, &[out], Workgroups::for_items(n, 64), prof)?;
    Ok(())
}

/// `view_dirs` with readback.
pub fn gpu_view_dirs(ctx: &GpuContext, pose: &Pose, lens: &Lens, stride: u32, offset: u32) -> Result<Vec<f32>> {
    params(pose, lens, stride, offset)?;
    let (w, h) = lens.size();
    let out = gpu::buffer::storage_zeroed(ctx, "view dirs", w as u64 * h as u64 * stride as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_view_dirs(ctx, &mut enc, pose, lens, &out, stride, offset, None)?;
    ctx.submit_checked("view_dirs", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &out)?)
}
