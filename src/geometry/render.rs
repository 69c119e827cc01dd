//! Volume rendering of a signed distance field with VolSDF's density
//! (`wgsl/volume_render.wgsl`, `wgsl/volume_render_backward.wgsl`, density in
//! `wgsl/common/volsdf.wgsl`), one ray per invocation over a variable
//! number of samples, with f64 CPU references.
//!
//! VolSDF rather than NeuS because its density is a function of the SDF
//! value alone: the renderer needs no normals, and the eikonal term (on
//! finite-difference normals) stays a separate loss.

use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use anyhow::{bail, Result};

/// One sample along a ray (`Sample` in the WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Sample {
    /// Distance along the ray.
    pub t: f32,
    /// Length of the interval the sample stands for.
    pub delta: f32,
    pub sdf: f32,
    pub _pad: f32,
    /// RGB (the fourth channel is unused).
    pub color: [f32; 4],
}

/// What a ray renders to, or the gradient of a loss with respect to it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RayOut {
    pub color: [f32; 3],
    pub depth: f32,
    pub opacity: f32,
    pub _pad: [f32; 3],
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_rays: u32,
        pub beta: f32,
        pub _pad: [u32; 2],
    }
}

pub struct VolumeRender;
pub struct VolumeRenderBackward;

impl Kernel for VolumeRender {
    const SPEC: KernelSpec = KernelSpec {
        name: "volume_render",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["ranges", "samples", "rays", "weights"],
    };
    type Params = Params;
}

impl Kernel for VolumeRenderBackward {
    const SPEC: KernelSpec = KernelSpec {
        name: "volume_render_backward",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["ranges", "samples", "weights", "d_rays", "d_samples", "d_beta"],
    };
    type Params = Params;
}

/// VolSDF density: the Laplace CDF of `-sdf` with scale `beta`, over `beta`.
pub fn sigma(sdf: f64, beta: f64) -> f64 {
    let x = -sdf;
    let psi = if x <= 0.0 { 0.5 * (x / beta).exp() } else { 1.0 - 0.5 * (-x / beta).exp() };
    psi / beta
}

fn check(ranges: &[[u32; 2]], samples: &[Sample], beta: f32) -> Result<()> {
    if !(beta.is_finite() && beta > 0.0) {
        bail!("volume rendering: beta {beta} must be positive");
    }
    for (r, &[start, count]) in ranges.iter().enumerate() {
        if start as u64 + count as u64 > samples.len() as u64 {
            bail!("volume rendering: ray {r} wants samples {start}..{} of {}", start as u64 + count as u64, samples.len());
        }
    }
    Ok(())
}

/// Rendered rays (f64: colour, depth, opacity) and per-sample weights.
#[derive(Debug)]
pub struct Rendered {
    pub rays: Vec<[f64; 5]>,
    pub weights: Vec<f64>,
    /// Transmittance in front of each sample.
    pub trans: Vec<f64>,
}

/// CPU reference forward.
pub fn forward_cpu(ranges: &[[u32; 2]], samples: &[Sample], beta: f32) -> Result<Rendered> {
    check(ranges, samples, beta)?;
    let mut weights = vec![0f64; samples.len()];
    let mut transmittance = vec![0f64; samples.len()];
    let rays = ranges
        .iter()
        .map(|&[start, count]| {
            let mut trans = 1.0;
            let mut out = [0f64; 5];
            for i in start as usize..(start + count) as usize {
                let s = &samples[i];
                let keep = (-sigma(s.sdf as f64, beta as f64) * s.delta as f64).exp();
                let w = trans * (1.0 - keep);
                weights[i] = w;
                transmittance[i] = trans;
                for (o, c) in out.iter_mut().zip(s.color).take(3) {
                    *o += w * c as f64;
                }
                out[3] += w * s.t as f64;
                out[4] += w;
                trans *= keep;
            }
            out
        })
        .collect();
    Ok(Rendered { rays, weights, trans: transmittance })
}

/// CPU reference backward: per sample (d colour, d sdf) and per ray d beta
/// of `sum(d_rays . rays)`.
pub fn backward_cpu(ranges: &[[u32; 2]], samples: &[Sample], beta: f32, d_rays: &[RayOut]) -> Result<(Vec<[f64; 4]>, Vec<f64>)> {
    let f = forward_cpu(ranges, samples, beta)?;
    if d_rays.len() != ranges.len() {
        bail!("volume rendering: {} ray gradients for {} rays", d_rays.len(), ranges.len());
    }
    let b = beta as f64;
    let mut d_samples = vec![[0f64; 4]; samples.len()];
    let mut d_beta = vec![0f64; ranges.len()];
    for (r, &[start, count]) in ranges.iter().enumerate() {
        let g = &d_rays[r];
        let idx = start as usize..(start + count) as usize;
        let mut suffix = 0.0;
        for i in idx.rev() {
            let s = &samples[i];
            let w = f.weights[i];
            let trans_next = f.trans[i] * (-sigma(s.sdf as f64, b) * s.delta as f64).exp();
            let x = (0..3).map(|c| g.color[c] as f64 * s.color[c] as f64).sum::<f64>() + g.depth as f64 * s.t as f64 + g.opacity as f64;
            let d_sigma = s.delta as f64 * (trans_next * x - suffix);
            let sdf = s.sdf as f64;
            let dsig_ds = -0.5 * (-sdf.abs() / b).exp() / (b * b);
            // Central difference in beta is exact enough for the reference; the
            // closed form lives in the shader and is checked against it.
            let h = 1e-6 * b;
            let dsig_db = (sigma(sdf, b + h) - sigma(sdf, b - h)) / (2.0 * h);
            d_samples[i] = [w * g.color[0] as f64, w * g.color[1] as f64, w * g.color[2] as f64, d_sigma * dsig_ds];
            d_beta[r] += d_sigma * dsig_db;
            suffix += w * x;
        }
    }
    Ok((d_samples, d_beta))
}

/// Rays and samples on the GPU, with the buffers of both passes.
pub struct GpuRays {
    pub n_rays: u32,
    pub ranges: buffer::GpuBuffer,
    pub samples: buffer::GpuBuffer,
    pub rays: buffer::GpuBuffer,
    pub weights: buffer::GpuBuffer,
    pub d_rays: buffer::GpuBuffer,
    pub d_samples: buffer::GpuBuffer,
    pub d_beta: buffer::GpuBuffer,
}

impl GpuRays {
    pub fn new(ctx: &GpuContext, ranges: &[[u32; 2]], samples: &[Sample], beta: f32) -> Result<Self> {
        check(ranges, samples, beta)?;
        let (nr, ns) = (ranges.len() as u64, samples.len() as u64);
        Ok(Self {
            n_rays: nr as u32,
            ranges: buffer::upload_array(ctx, "render ranges", ranges)?,
            samples: buffer::upload_array(ctx, "render samples", samples)?,
            rays: buffer::storage_zeroed(ctx, "render rays", nr * 32)?,
            weights: buffer::storage_zeroed(ctx, "render weights", ns * 8)?,
            d_rays: buffer::storage_zeroed(ctx, "render d_rays", nr * 32)?,
            d_samples: buffer::storage_zeroed(ctx, "render d_samples", ns * 16)?,
            d_beta: buffer::storage_zeroed(ctx, "render d_beta", nr * 4)?,
        })
    }

    fn groups(&self, ctx: &GpuContext) -> Result<Workgroups> {
        Ok(Workgroups::for_items(self.n_rays as u64, ctx.pipeline::<VolumeRender>()?.group_size()))
    }

    pub fn encode_forward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, beta: f32, prof: Option<&mut Profiler>) -> Result<()> {
        let p = Params { n_rays: self.n_rays, beta, _pad: [0; 2] };
        let s: [&wgpu::Buffer; 4] = [&self.ranges, &self.samples, &self.rays, &self.weights];
        ctx.dispatch::<VolumeRender>(enc, &p, &s, self.groups(ctx)?, prof)?;
        Ok(())
    }

    /// After `encode_forward` (it reads the weights).
    pub fn encode_backward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, beta: f32, prof: Option<&mut Profiler>) -> Result<()> {
        let p = Params { n_rays: self.n_rays, beta, _pad: [0; 2] };
        let s: [&wgpu::Buffer; 6] = [&self.ranges, &self.samples, &self.weights, &self.d_rays, &self.d_samples, &self.d_beta];
        ctx.dispatch::<VolumeRenderBackward>(enc, &p, &s, self.groups(ctx)?, prof)?;
        Ok(())
    }
}

/// Both passes with upload and readback: (rays, sample weights, d_samples, d_beta).
pub type GpuRender = (Vec<RayOut>, Vec<f32>, Vec<[f32; 4]>, Vec<f32>);

pub fn gpu(ctx: &GpuContext, ranges: &[[u32; 2]], samples: &[Sample], beta: f32, d_rays: &[RayOut]) -> Result<GpuRender> {
    if d_rays.len() != ranges.len() {
        bail!("volume rendering: {} ray gradients for {} rays", d_rays.len(), ranges.len());
    }
    let g = GpuRays::new(ctx, ranges, samples, beta)?;
    ctx.queue.write_buffer(&g.d_rays, 0, bytemuck::cast_slice(d_rays));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    g.encode_forward(ctx, &mut enc, beta, None)?;
    g.encode_backward(ctx, &mut enc, beta, None)?;
    ctx.submit_checked("volume_render", enc)?;
    Ok((
        buffer::readback_array(ctx, &g.rays)?,
        buffer::readback_array::<[f32; 2]>(ctx, &g.weights)?.into_iter().map(|w| w[0]).collect(),
        buffer::readback_array(ctx, &g.d_samples)?,
        buffer::readback_array(ctx, &g.d_beta)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(n: usize, surface: f32) -> Vec<Sample> {
        (0..n)
            .map(|i| {
                let t = 0.1 + 0.05 * i as f32;
                Sample { t, delta: 0.05, sdf: surface - t, _pad: 0.0, color: [0.2 + 0.01 * i as f32, 0.5, 0.9 - 0.02 * i as f32, 0.0] }
            })
            .collect()
    }

    #[test]
    fn a_wall_renders_opaque_at_its_depth() {
        let s = ray(60, 1.2);
        let f = forward_cpu(&[[0, 60]], &s, 0.01).unwrap();
        let r = f.rays[0];
        assert!(r[4] > 0.999, "opacity {}", r[4]);
        assert!((r[3] - 1.2).abs() < 0.05, "depth {}", r[3]);
    }

    #[test]
    fn cpu_backward_matches_finite_differences() {
        // No sample exactly on the surface, where sigma has a kink in its derivative.
        let mut s = ray(30, 0.9137);
        let ranges = [[0u32, 12], [12, 18], [30, 0]];
        let g = [
            RayOut { color: [0.3, -0.2, 0.5], depth: 0.7, opacity: -0.4, _pad: [0.0; 3] },
            RayOut { color: [-0.1, 0.4, 0.2], depth: -0.3, opacity: 0.6, _pad: [0.0; 3] },
            RayOut { color: [1.0; 3], depth: 1.0, opacity: 1.0, _pad: [0.0; 3] },
        ];
        let beta = 0.1f32;
        let loss = |s: &[Sample], beta: f32| -> f64 {
            let f = forward_cpu(&ranges, s, beta).unwrap();
            f.rays
                .iter()
                .zip(&g)
                .map(|(r, g)| (0..3).map(|c| r[c] * g.color[c] as f64).sum::<f64>() + r[3] * g.depth as f64 + r[4] * g.opacity as f64)
                .sum()
        };
        let (ds, db) = backward_cpu(&ranges, &s, beta, &g).unwrap();
        let h = 1e-3f32;
        for i in 0..30 {
            let orig = s[i];
            s[i].sdf = orig.sdf + h;
            let up = loss(&s, beta);
            s[i].sdf = orig.sdf - h;
            let dn = loss(&s, beta);
            s[i] = orig;
            let fd = (up - dn) / (2.0 * h as f64);
            assert!((fd - ds[i][3]).abs() < 1e-3 * fd.abs().max(0.1), "sample {i}: sdf {fd} vs {}", ds[i][3]);
            s[i].color[1] = orig.color[1] + h;
            let up = loss(&s, beta);
            s[i].color[1] = orig.color[1] - h;
            let dn = loss(&s, beta);
            s[i] = orig;
            let fd = (up - dn) / (2.0 * h as f64);
            assert!((fd - ds[i][1]).abs() < 1e-4, "sample {i}: colour {fd} vs {}", ds[i][1]);
        }
        let hb = 1e-4f32;
        let fd = (loss(&s, beta + hb) - loss(&s, beta - hb)) / (2.0 * hb as f64);
        let total: f64 = db.iter().sum();
        assert!((fd - total).abs() < 1e-3 * fd.abs().max(0.1), "beta {fd} vs {total}");
    }

    #[test]
    fn out_of_range_samples_are_refused() {
        assert!(forward_cpu(&[[5, 10]], &ray(12, 1.0), 0.1).unwrap_err().to_string().contains("ray 0 wants samples 5..15 of 12"));
        assert!(forward_cpu(&[], &[], 0.0).unwrap_err().to_string().contains("beta"));
    }
}
