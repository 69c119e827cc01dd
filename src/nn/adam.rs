//! Adam on the GPU (`wgsl/adam.wgsl`, and `wgsl/adam_fixed.wgsl` reading a
//! fixed-point scatter's sums; the update is `wgsl/common/adam.wgsl`), one
//! invocation per four parameters,
//! for the hash table and the networks, with its CPU reference. Parameter
//! and gradient buffers must hold `padded(n)` values (`GpuAdam` pads its
//! moments itself).
//!
//! Bias correction is folded into the step the host passes:
//! `step = lr * sqrt(1 - beta2^t) / (1 - beta1^t)` and
//! `eps_hat = eps * sqrt(1 - beta2^t)`, which is Adam's update exactly.

use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, ScatterTarget, Workgroups};
use anyhow::{bail, Result};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamOptions {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamOptions {
    fn default() -> Self {
        Self { lr: 1e-2, beta1: 0.9, beta2: 0.99, eps: 1e-15 }
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n: u32,
        pub beta1: f32,
        pub beta2: f32,
        pub eps: f32,
        pub step: f32,
        pub grad_scale: f32,
        pub _pad: [u32; 2],
    }
}

pub struct Adam;

impl Kernel for Adam {
    const SPEC: KernelSpec = KernelSpec {
        name: "adam",
        entry: "main",
        storage: &[Access::ReadWrite, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["values", "grads", "m", "v"],
    };
    type Params = Params;
}

pub struct AdamFixed;

impl Kernel for AdamFixed {
    const SPEC: KernelSpec = KernelSpec {
        name: "adam_fixed",
        entry: "main",
        storage: &[Access::ReadWrite, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["values", "sums", "m", "v"],
    };
    type Params = Params;
}

/// `n` parameters rounded up to the kernel's vec4s: what every buffer it
/// binds must hold.
pub fn padded(n: usize) -> usize {
    n.next_multiple_of(4)
}

/// `values` with zeros up to `padded(values.len())`.
pub fn pad(values: &[f32]) -> Vec<f32> {
    let mut v = values.to_vec();
    v.resize(padded(values.len()), 0.0);
    v
}

/// Step `t` (from 1) of Adam's bias-corrected update as kernel parameters.
pub fn params(o: &AdamOptions, n: u32, t: u32, grad_scale: f32) -> Params {
    let (b1t, b2t) = (1.0 - (o.beta1 as f64).powi(t as i32), 1.0 - (o.beta2 as f64).powi(t as i32));
    Params {
        n,
        beta1: o.beta1,
        beta2: o.beta2,
        eps: (o.eps as f64 * b2t.sqrt()) as f32,
        step: (o.lr as f64 * b2t.sqrt() / b1t) as f32,
        grad_scale,
        _pad: [0; 2],
    }
}

/// Parameters with their two moment buffers.
pub struct GpuAdam {
    pub options: AdamOptions,
    pub t: u32,
    m: buffer::GpuBuffer,
    v: buffer::GpuBuffer,
    n: u32,
}

impl GpuAdam {
    pub fn new(ctx: &GpuContext, options: AdamOptions, n: usize) -> Result<Self> {
        if !(options.lr > 0.0 && (0.0..1.0).contains(&options.beta1) && (0.0..1.0).contains(&options.beta2)) {
            bail!("adam: lr {} must be positive and betas {} {} in [0, 1)", options.lr, options.beta1, options.beta2);
        }
        Ok(Self {
            options,
            t: 0,
            m: buffer::storage_zeroed(ctx, "adam m", padded(n) as u64 * 4)?,
            v: buffer::storage_zeroed(ctx, "adam v", padded(n) as u64 * 4)?,
            n: n as u32,
        })
    }

    /// Record one step on `values` from `grads` (times `grad_scale`).
    pub fn encode_step(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        values: &wgpu::Buffer,
        grads: &wgpu::Buffer,
        grad_scale: f32,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let need = padded(self.n as usize) as u64 * 4;
        if grads.size() < need && self.n > 0 {
            bail!("adam: {} parameters need buffers of {need} bytes, not {} and {}", self.n, values.size(), grads.size());
        }
        self.encode::<Adam>(ctx, enc, values, grads, grad_scale, prof)
    }

    /// Record one step from a scatter's gradient: a fixed-point one's sums
    /// are decoded in the step itself (no resolve pass), a float one's
    /// values read as `encode_step` does.
    pub fn encode_step_scattered(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        values: &wgpu::Buffer,
        grads: &ScatterTarget,
        grad_scale: f32,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let Some(sums) = grads.sums() else {
            return self.encode_step(ctx, enc, values, grads.values()?, grad_scale, prof);
        };
        let need = padded(self.n as usize) as u64 * 4;
        if sums.size < 2 * need && self.n > 0 {
            bail!(
                "adam: {} parameters need {need} bytes of values and twice that of sums, not {} and {}",
                self.n,
                values.size(),
                sums.size
            );
        }
        self.encode::<AdamFixed>(ctx, enc, values, sums, grad_scale, prof)
    }

    /// The step both kernels share: `K` binds values, gradients, m and v.
    fn encode<K: Kernel<Params = Params>>(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        values: &wgpu::Buffer,
        grads: &wgpu::Buffer,
        grad_scale: f32,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        if self.n == 0 {
            self.t += 1;
            return Ok(());
        }
        let need = padded(self.n as usize) as u64 * 4;
        if values.size() < need {
            bail!("adam: {} parameters need buffers of {need} bytes, not {} and {}", self.n, values.size(), grads.size());
        }
        self.t += 1;
        let p = params(&self.options, self.n, self.t, grad_scale);
        let groups = Workgroups::for_items(padded(self.n as usize) as u64 / 4, ctx.pipeline::<K>()?.group_size());
        ctx.dispatch::<K>(enc, &p, &[values, grads, &self.m, &self.v], groups, prof)?;
        Ok(())
    }
}

impl GpuAdam {
    /// Step count and both moments (for checkpoints).
    pub fn state(&self, ctx: &GpuContext) -> Result<(u32, Vec<f32>, Vec<f32>)> {
        let n = self.n as usize;
        let read = |b| buffer::readback_array::<f32>(ctx, b).map(|v| v[..n].to_vec());
        Ok((self.t, read(&self.m)?, read(&self.v)?))
    }

    /// Restore what `state` returned.
    pub fn restore(&mut self, ctx: &GpuContext, t: u32, m: &[f32], v: &[f32]) -> Result<()> {
        if m.len() != self.n as usize || v.len() != self.n as usize {
            bail!("adam: a state of {} and {} moments for {} parameters", m.len(), v.len(), self.n);
        }
        ctx.queue.write_buffer(&self.m, 0, bytemuck::cast_slice(m));
        ctx.queue.write_buffer(&self.v, 0, bytemuck::cast_slice(v));
        self.t = t;
        Ok(())
    }
}

/// CPU reference: the same update in f32 on the host.
pub fn step_cpu(p: &Params, values: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32]) {
    for i in 0..values.len() {
        let g = grads[i] * p.grad_scale;
        m[i] = p.beta1 * m[i] + (1.0 - p.beta1) * g;
        v[i] = p.beta2 * v[i] + (1.0 - p.beta2) * g * g;
        values[i] -= p.step * m[i] / (v[i].sqrt() + p.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folded_bias_correction_is_adams_update() {
        let o = AdamOptions { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8 };
        let (mut x, mut m, mut v) = (vec![1.0f32], vec![0.0f32], vec![0.0f32]);
        let (mut xr, mut mr, mut vr) = (1.0f64, 0.0f64, 0.0f64);
        for t in 1..=20 {
            let g = 2.0 * x[0];
            step_cpu(&params(&o, 1, t, 1.0), &mut x, &[g], &mut m, &mut v);
            let gr = 2.0 * xr;
            mr = 0.9 * mr + 0.1 * gr;
            vr = 0.999 * vr + 0.001 * gr * gr;
            let (mh, vh) = (mr / (1.0 - 0.9f64.powi(t as i32)), vr / (1.0 - 0.999f64.powi(t as i32)));
            xr -= 0.1 * mh / (vh.sqrt() + 1e-8);
            assert!((x[0] as f64 - xr).abs() < 1e-5, "step {t}: {} vs {xr}", x[0]);
        }
        // It minimises x^2.
        assert!(x[0].abs() < 0.5);
    }
}
