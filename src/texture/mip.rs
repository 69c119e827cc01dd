//! Mip chains for trilinear lookups: `wgsl/mip_build.wgsl` (each level the
//! 2x2 box filter of its parent) and `wgsl/mip_adjoint.wgsl` (its adjoint,
//! done as a gather so that it needs no atomics and is deterministic). The
//! chain's layout is `wgsl/common/texel.wgsl`'s `mip_level`; `MipChain::level`
//! is its twin, `cpu_build` / `cpu_adjoint` the references.
//!
//! In the optimisation only level 0 is a parameter: the lookups read every
//! level, their backward pass scatters into every level, the adjoint folds
//! the coarser levels' gradients down into level 0, Adam steps level 0,
//! and the build remakes the rest from it.

use super::sample::Texture;
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use anyhow::{bail, Result};
use std::fmt;

/// A level's place in the chain: texels before it, and its size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MipLevel {
    pub offset: u32,
    pub width: u32,
    pub height: u32,
}

/// `levels` levels of `channels` f32 per texel, level 0 `width x height`,
/// each next one half its parent rounded up, one after another.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MipChain {
    pub width: u32,
    pub height: u32,
    pub channels: u32,
    pub levels: u32,
}

impl fmt::Display for MipChain {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}x{}x{} texture of {} levels", self.width, self.height, self.channels, self.levels)
    }
}

impl MipChain {
    /// The chain of `levels` levels on a texture's size, capped at the
    /// level where both sides reach one texel.
    pub fn new(width: u32, height: u32, channels: u32, levels: u32) -> Self {
        Self { width, height, channels, levels: levels.clamp(1, Self::full_levels(width, height)) }
    }

    /// A single level: plain bilinear lookups.
    pub fn single(tex: &Texture) -> Self {
        Self { width: tex.width, height: tex.height, channels: tex.channels, levels: 1 }
    }

    /// Levels down to 1x1.
    pub fn full_levels(width: u32, height: u32) -> u32 {
        let (mut w, mut h, mut n) = (width.max(1), height.max(1), 1);
        while w > 1 || h > 1 {
            w = w.div_ceil(2);
            h = h.div_ceil(2);
            n += 1;
        }
        n
    }

    pub fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.channels == 0 {
            bail!("texture: {}x{} texels of {} channels is empty", self.width, self.height, self.channels);
        }
        if self.levels == 0 || self.levels > Self::full_levels(self.width, self.height) {
            bail!(
                "mip chain: {} levels on {}x{} (1 to {})",
                self.levels,
                self.width,
                self.height,
                Self::full_levels(self.width, self.height)
            );
        }
        Ok(())
    }

    /// The shader's `mip_level`.
    pub fn level(&self, k: u32) -> MipLevel {
        let (mut offset, mut w, mut h) = (0, self.width, self.height);
        for _ in 0..k {
            offset += w * h;
            w = w.div_ceil(2).max(1);
            h = h.div_ceil(2).max(1);
        }
        MipLevel { offset, width: w, height: h }
    }

    /// Texels in all levels.
    pub fn texels(&self) -> usize {
        let l = self.level(self.levels);
        l.offset as usize
    }

    /// f32 values in all levels.
    pub fn values(&self) -> usize {
        self.texels() * self.channels as usize
    }

    /// Level 0's dimensions, as the lookups' encoders take them.
    pub fn dims(&self) -> Texture {
        Texture { width: self.width, height: self.height, channels: self.channels, data: Vec::new() }
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        pub height: u32,
        pub channels: u32,
        pub level: u32,
    }
}

pub struct MipBuild;
pub struct MipAdjoint;

impl Kernel for MipBuild {
    const SPEC: KernelSpec =
        KernelSpec { name: "mip_build", entry: "main", storage: &[Access::ReadWrite], workgroup: None, bindings: &["chain"] };
    type Params = Params;
}

impl Kernel for MipAdjoint {
    const SPEC: KernelSpec =
        KernelSpec { name: "mip_adjoint", entry: "main", storage: &[Access::ReadWrite], workgroup: None, bindings: &["grad"] };
    type Params = Params;
}

fn check_len(chain: &MipChain, len: usize, what: &str) -> Result<()> {
    chain.check()?;
    if len < chain.values() {
        bail!("{what}: {len} values cannot hold a {chain} ({} values)", chain.values());
    }
    Ok(())
}

/// The children of level `k`'s texel `(x, y)` in level `k - 1`, as
/// `mip_build.wgsl` reads them.
fn children(chain: &MipChain, k: u32, x: u32, y: u32) -> [u32; 4] {
    let s = chain.level(k - 1);
    let (x0, x1) = ((2 * x).min(s.width - 1), (2 * x + 1).min(s.width - 1));
    let (y0, y1) = ((2 * y).min(s.height - 1), (2 * y + 1).min(s.height - 1));
    [y0 * s.width + x0, y0 * s.width + x1, y1 * s.width + x0, y1 * s.width + x1].map(|i| s.offset + i)
}

/// CPU reference of the build: levels 1.. of `data` from its level 0.
pub fn cpu_build(chain: &MipChain, data: &mut [f32]) -> Result<()> {
    check_len(chain, data.len(), "mip_build")?;
    let c = chain.channels as usize;
    for k in 1..chain.levels {
        let d = chain.level(k);
        for y in 0..d.height {
            for x in 0..d.width {
                let ch = children(chain, k, x, y);
                let o = (d.offset + y * d.width + x) as usize * c;
                for j in 0..c {
                    let v = |t: u32| data[t as usize * c + j];
                    data[o + j] = 0.25 * (v(ch[0]) + v(ch[1]) + v(ch[2]) + v(ch[3]));
                }
            }
        }
    }
    Ok(())
}

/// CPU reference of the adjoint: each level's gradient pushed down into
/// its children, coarsest first, so that level 0 ends holding the gradient
/// of the whole chain's use. Written as the transpose of `cpu_build` (a
/// scatter), which the shader's gather must equal.
pub fn cpu_adjoint(chain: &MipChain, grad: &mut [f32]) -> Result<()> {
    check_len(chain, grad.len(), "mip_adjoint")?;
    let c = chain.channels as usize;
    for k in (1..chain.levels).rev() {
        let d = chain.level(k);
        for y in 0..d.height {
            for x in 0..d.width {
                let o = (d.offset + y * d.width + x) as usize * c;
                for t in children(chain, k, x, y) {
                    for j in 0..c {
                        grad[t as usize * c + j] += 0.25 * grad[o + j];
                    }
                }
            }
        }
    }
    Ok(())
}

fn params(chain: &MipChain, level: u32) -> Params {
    Params { width: chain.width, height: chain.height, channels: chain.channels, level }
}

/// Record the build of levels 1.. of `chain_buf` from its level 0.
pub fn encode_build(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    chain: &MipChain,
    chain_buf: &wgpu::Buffer,
    mut prof: Option<&mut Profiler>,
) -> Result<()> {
    check_len(chain, (chain_buf.size() / 4) as usize, "mip_build")?;
    for k in 1..chain.levels {
        let l = chain.level(k);
        let g = Workgroups::for_items(l.width as u64 * l.height as u64, 64);
        ctx.dispatch::<MipBuild>(enc, &params(chain, k), &[chain_buf], g, prof.as_deref_mut())?;
    }
    Ok(())
}

/// Record the adjoint: `grad`'s every level folded into its level 0.
pub fn encode_adjoint(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    chain: &MipChain,
    grad: &wgpu::Buffer,
    mut prof: Option<&mut Profiler>,
) -> Result<()> {
    check_len(chain, (grad.size() / 4) as usize, "mip_adjoint")?;
    for k in (0..chain.levels.saturating_sub(1)).rev() {
        let l = chain.level(k);
        let g = Workgroups::for_items(l.width as u64 * l.height as u64, 64);
        ctx.dispatch::<MipAdjoint>(enc, &params(chain, k), &[grad], g, prof.as_deref_mut())?;
    }
    Ok(())
}

/// The chain of `level0` (one level's values) built on the GPU.
pub fn gpu_build(ctx: &GpuContext, chain: &MipChain, level0: &[f32]) -> Result<Vec<f32>> {
    chain.check()?;
    let n0 = chain.width as usize * chain.height as usize * chain.channels as usize;
    if level0.len() != n0 {
        bail!("mip_build: {} values for level 0 of a {chain}", level0.len());
    }
    let mut data = vec![0.0; chain.values()];
    data[..n0].copy_from_slice(level0);
    let b = gpu::buffer::upload_array(ctx, "mip chain", &data)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_build(ctx, &mut enc, chain, &b, None)?;
    ctx.submit_checked("mip_build", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &b)?)
}

/// The adjoint on the GPU: `grad` (every level) with the coarser levels
/// folded into level 0.
pub fn gpu_adjoint(ctx: &GpuContext, chain: &MipChain, grad: &[f32]) -> Result<Vec<f32>> {
    check_len(chain, grad.len(), "mip_adjoint")?;
    let b = gpu::buffer::upload_array(ctx, "mip gradient", grad)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_adjoint(ctx, &mut enc, chain, &b, None)?;
    ctx.submit_checked("mip_adjoint", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &b)?)
}
