//! Small fully connected networks on the GPU, one point per invocation:
//! `wgsl/mlp_forward.wgsl`, `wgsl/mlp_backward.wgsl` (per-point gradients of
//! the pre-activations and the inputs), `wgsl/mlp_weight_grad.wgsl` (the
//! weight gradients, per segment of the points and block of parameters) and
//! `wgsl/mlp_grad_reduce.wgsl` (the segments summed in order: deterministic,
//! no atomics), with CPU references in f64. The layer layout is
//! `wgsl/common/mlp.wgsl`.
//!
//! Widths are at most 64 (`MAX_WIDTH`), and the parameters at most 16384
//! (`MAX_PARAMS`, a 64 KiB uniform block): the SDF network (hash features plus
//! position in, 64 hidden, SDF plus a feature vector out) and the colour
//! network are that small, which is what makes one point per invocation,
//! with the activations in registers, the right shape.

use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use anyhow::{bail, Result};

pub const MAX_WIDTH: usize = 64;
/// At most this many parameters: the uniform block the forward and backward
/// kernels read them from (`wgsl/common/mlp_weights.wgsl`) is 64 KiB.
pub const MAX_PARAMS: usize = 4 * 4096;
/// At most this many layers (`dims` has one more entry).
pub const MAX_LAYERS: usize = 7;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    Relu,
    /// `log(1 + exp(beta z)) / beta`: smooth, as an SDF network's needs to be.
    Softplus {
        beta: f32,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct MlpConfig {
    /// Widths from input to output.
    pub dims: Vec<usize>,
    pub activation: Activation,
}

impl MlpConfig {
    pub fn check(&self) -> Result<()> {
        if self.dims.len() < 2 || self.dims.len() > MAX_LAYERS + 1 {
            bail!("mlp: {} widths; give 2 to {} (input, hidden..., output)", self.dims.len(), MAX_LAYERS + 1);
        }
        if let Some(w) = self.dims.iter().find(|&&w| w == 0 || w > MAX_WIDTH) {
            bail!("mlp: width {w}; widths must be 1 to {MAX_WIDTH}");
        }
        if self.param_count() > MAX_PARAMS {
            bail!("mlp: {} parameters in {:?}; at most {MAX_PARAMS} fit the kernels' uniform block", self.param_count(), self.dims);
        }
        if let Activation::Softplus { beta } = self.activation {
            if !(beta.is_finite() && beta > 0.0) {
                bail!("mlp: softplus beta {beta} must be positive");
            }
        }
        Ok(())
    }

    pub fn layers(&self) -> usize {
        self.dims.len() - 1
    }

    pub fn param_count(&self) -> usize {
        self.dims.windows(2).map(|w| w[1] * (w[0] + 1)).sum()
    }

    /// The blocks `mlp_weight_grad` gives one invocation each (per segment):
    /// `GRAD_BLOCK` outputs by inputs of one layer, the bias a last input.
    pub fn weight_grad_blocks(&self) -> usize {
        let (bo, bi) = GRAD_BLOCK;
        self.dims.windows(2).map(|w| w[1].div_ceil(bo) * (w[0] + 1).div_ceil(bi)).sum()
    }

    /// Hidden activations stored per point.
    pub fn hidden_total(&self) -> usize {
        self.dims[1..self.dims.len() - 1].iter().sum()
    }

    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.dims.last().expect("checked")
    }

    /// Kaiming-uniform weights and zero biases, from a seed.
    pub fn init(&self, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut p = Vec::with_capacity(self.param_count());
        for w in self.dims.windows(2) {
            let bound = (6.0 / w[0] as f32).sqrt();
            p.extend((0..w[0] * w[1]).map(|_| r.random_range(-bound..bound)));
            p.extend(std::iter::repeat_n(0.0, w[1]));
        }
        p
    }

    fn params(&self, n: u32) -> Params {
        let mut dims = [0u32; 8];
        for (d, &w) in dims.iter_mut().zip(&self.dims) {
            *d = w as u32;
        }
        let (activation, beta) = match self.activation {
            Activation::Relu => (0, 1.0),
            Activation::Softplus { beta } => (1, beta),
        };
        Params { n_points: n, layers: self.layers() as u32, activation, beta, dims }
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_points: u32,
        pub layers: u32,
        pub activation: u32,
        pub beta: f32,
        pub dims: [u32; 8],
    }
}

pub struct MlpForward;
pub struct MlpBackward;
pub struct MlpWeightGrad;
pub struct MlpGradReduce;

/// Points per segment of the weight-gradient sums (segments run in
/// parallel; their partial sums are added in order).
pub const SEGMENT: usize = 1024;

/// (outputs, inputs) of one `mlp_weight_grad` block: its `BO` and `BI`.
pub const GRAD_BLOCK: (usize, usize) = (8, 8);

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GradParams {
        pub net: Params,
        pub segment: u32,
        pub segments: u32,
        /// Every `point_stride`-th point is summed (0 or 1: all).
        pub point_stride: u32,
        pub _pad: u32,
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ReduceParams {
        pub n_params: u32,
        pub segments: u32,
        /// Non-zero: add the sums to `d_weights` rather than overwrite it.
        pub accumulate: u32,
        pub _pad: u32,
    }
}

impl Kernel for MlpForward {
    const SPEC: KernelSpec = KernelSpec {
        name: "mlp_forward",
        entry: "main",
        storage: &[Access::Uniform, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["mlp_weights", "inputs", "outputs", "hidden"],
    };
    type Params = Params;
}

/// The texture optimisation's specular network, `(K_s, v)` -> 32 -> 32 ->
/// RGB with ReLU, evaluated for every pixel of a view: it has kernels of
/// its own at that fixed shape (`wgsl/specular_forward.wgsl`,
/// `wgsl/specular_backward.wgsl`), which `encode_forward` and
/// `encode_backward` pick for it. With constant widths llvmpipe unrolls the
/// loops and keeps activations in registers.
pub const FIXED_DIMS: [usize; 4] = [6, 32, 32, 3];

/// u32 words of ReLU mask bits per point of the fixed-shape kernels (64
/// hidden units).
pub const MASK_WORDS: usize = 2;

fn fixed_shape(cfg: &MlpConfig) -> bool {
    cfg.activation == Activation::Relu && cfg.dims == FIXED_DIMS
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct FixedParams {
        pub n_points: u32,
        /// Activations and pre-activation gradients are stored for every
        /// `point_stride`-th point only (0 or 1: all), the points the sampled
        /// weight gradient reads.
        pub point_stride: u32,
        pub _pad: [u32; 2],
    }
}

pub struct SpecularForward;
pub struct SpecularBackward;

impl Kernel for SpecularForward {
    const SPEC: KernelSpec = KernelSpec {
        name: "specular_forward",
        entry: "main",
        storage: &[Access::Uniform, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["mlp_weights", "inputs", "outputs", "hidden", "masks"],
    };
    type Params = FixedParams;
}

impl Kernel for SpecularBackward {
    const SPEC: KernelSpec = KernelSpec {
        name: "specular_backward",
        bindings: &["mlp_weights", "masks", "d_outputs", "d_pre", "d_inputs"],
        ..MlpBackward::SPEC
    };
    type Params = FixedParams;
}

impl Kernel for MlpBackward {
    const SPEC: KernelSpec = KernelSpec {
        name: "mlp_backward",
        entry: "main",
        storage: &[Access::Uniform, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["mlp_weights", "hidden", "d_outputs", "d_pre", "d_inputs"],
    };
    type Params = Params;
}

impl Kernel for MlpWeightGrad {
    const SPEC: KernelSpec = KernelSpec {
        name: "mlp_weight_grad",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["inputs", "hidden", "d_pre", "partials"],
    };
    type Params = GradParams;
}

impl Kernel for MlpGradReduce {
    const SPEC: KernelSpec = KernelSpec {
        name: "mlp_grad_reduce",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["partials", "d_weights"],
    };
    type Params = ReduceParams;
}

fn act(a: Activation, z: f64) -> f64 {
    match a {
        Activation::Relu => z.max(0.0),
        Activation::Softplus { beta } => {
            let bz = beta as f64 * z;
            (bz.max(0.0) + (-bz.abs()).exp().ln_1p()) / beta as f64
        }
    }
}

fn act_grad(a: Activation, z: f64) -> f64 {
    match a {
        Activation::Relu => (z > 0.0) as u8 as f64,
        Activation::Softplus { beta } => 1.0 / (1.0 + (-(beta as f64) * z).exp()),
    }
}

/// What the CPU forward keeps for the backward pass: every layer's
/// pre-activation and input.
#[derive(Debug)]
pub struct Trace {
    /// Per point, per layer: (input, pre-activation).
    layers: Vec<Vec<(Vec<f64>, Vec<f64>)>>,
}

/// CPU reference forward in f64: outputs `[point][output_dim]`.
pub fn forward_cpu(cfg: &MlpConfig, weights: &[f32], inputs: &[f32]) -> Result<(Vec<f64>, Trace)> {
    check(cfg, weights, inputs)?;
    let n = inputs.len() / cfg.input_dim();
    let mut out = Vec::with_capacity(n * cfg.output_dim());
    let mut trace = Trace { layers: Vec::with_capacity(n) };
    for p in 0..n {
        let mut a: Vec<f64> = inputs[p * cfg.input_dim()..(p + 1) * cfg.input_dim()].iter().map(|&x| x as f64).collect();
        let mut off = 0;
        let mut per = vec![];
        for (k, w) in cfg.dims.windows(2).enumerate() {
            let (din, dout) = (w[0], w[1]);
            let z: Vec<f64> = (0..dout)
                .map(|o| {
                    let row = &weights[off + o * din..off + (o + 1) * din];
                    weights[off + dout * din + o] as f64 + row.iter().zip(&a).map(|(&wi, &x)| wi as f64 * x).sum::<f64>()
                })
                .collect();
            off += dout * (din + 1);
            let last = k + 1 == cfg.layers();
            let next = if last { z.clone() } else { z.iter().map(|&v| act(cfg.activation, v)).collect() };
            per.push((std::mem::replace(&mut a, next), z));
        }
        out.extend_from_slice(&a);
        trace.layers.push(per);
    }
    Ok((out, trace))
}

/// CPU reference backward in f64: (weight gradients, input gradients) of
/// `sum(d_outputs * outputs)`.
pub fn backward_cpu(cfg: &MlpConfig, weights: &[f32], trace: &Trace, d_outputs: &[f32]) -> Result<(Vec<f64>, Vec<f64>)> {
    let n = trace.layers.len();
    if d_outputs.len() != n * cfg.output_dim() {
        bail!("mlp: {} output gradients for {n} points of {}", d_outputs.len(), cfg.output_dim());
    }
    let offsets: Vec<usize> = cfg
        .dims
        .windows(2)
        .scan(0, |o, w| {
            let at = *o;
            *o += w[1] * (w[0] + 1);
            Some(at)
        })
        .collect();
    let mut dw = vec![0f64; cfg.param_count()];
    let mut dx = Vec::with_capacity(n * cfg.input_dim());
    for (p, per) in trace.layers.iter().enumerate() {
        let mut g: Vec<f64> = d_outputs[p * cfg.output_dim()..(p + 1) * cfg.output_dim()].iter().map(|&x| x as f64).collect();
        for k in (0..cfg.layers()).rev() {
            let (din, dout, off) = (cfg.dims[k], cfg.dims[k + 1], offsets[k]);
            let (input, _) = &per[k];
            for o in 0..dout {
                for i in 0..din {
                    dw[off + o * din + i] += g[o] * input[i];
                }
                dw[off + dout * din + o] += g[o];
            }
            let mut next: Vec<f64> = (0..din).map(|i| (0..dout).map(|o| weights[off + o * din + i] as f64 * g[o]).sum()).collect();
            if k > 0 {
                let z_prev = &per[k - 1].1;
                for (x, &z) in next.iter_mut().zip(z_prev) {
                    *x *= act_grad(cfg.activation, z);
                }
            }
            g = next;
        }
        dx.extend_from_slice(&g);
    }
    Ok((dw, dx))
}

fn check(cfg: &MlpConfig, weights: &[f32], inputs: &[f32]) -> Result<()> {
    cfg.check()?;
    if weights.len() != cfg.param_count() {
        bail!("mlp: {} parameters given, the network {:?} has {}", weights.len(), cfg.dims, cfg.param_count());
    }
    if !inputs.len().is_multiple_of(cfg.input_dim()) {
        bail!("mlp: {} input values are not a whole number of {}-wide points", inputs.len(), cfg.input_dim());
    }
    Ok(())
}

/// Buffers of one batch on the GPU: inputs, outputs and what the backward
/// pass needs.
pub struct GpuBatch {
    pub n: u32,
    /// The weights as the kernels read them: a uniform copy of the storage
    /// buffer the optimiser updates, refreshed by each pass.
    pub weights: buffer::GpuBuffer,
    pub inputs: buffer::GpuBuffer,
    pub outputs: buffer::GpuBuffer,
    pub hidden: buffer::GpuBuffer,
    pub d_outputs: buffer::GpuBuffer,
    pub d_pre: buffer::GpuBuffer,
    pub d_inputs: buffer::GpuBuffer,
    pub d_weights: buffer::GpuBuffer,
    /// Per-segment partial weight gradients.
    pub partials: buffer::GpuBuffer,
    /// The specular network's ReLU masks, a bit per hidden unit
    /// (`MASK_WORDS` per point; one word for other networks, unused).
    pub masks: buffer::GpuBuffer,
}

impl GpuBatch {
    pub fn new(ctx: &GpuContext, cfg: &MlpConfig, n: usize) -> Result<Self> {
        cfg.check()?;
        let z = |label: &str, words: usize| buffer::storage_zeroed(ctx, label, (words * 4) as u64);
        Ok(Self {
            n: n as u32,
            weights: buffer::upload_uniform(ctx, "mlp weights (uniform)", &[], (MAX_PARAMS * 4) as u64)?,
            inputs: z("mlp inputs", n * cfg.input_dim())?,
            outputs: z("mlp outputs", n * cfg.output_dim())?,
            hidden: z("mlp hidden", n * cfg.hidden_total())?,
            d_outputs: z("mlp d_outputs", n * cfg.output_dim())?,
            d_pre: z("mlp d_pre", n * (cfg.hidden_total() + cfg.output_dim()))?,
            d_inputs: z("mlp d_inputs", n * cfg.input_dim())?,
            // Padded to whole vec4s for Adam.
            d_weights: z("mlp d_weights", super::adam::padded(cfg.param_count()))?,
            partials: z("mlp partial gradients", n.div_ceil(SEGMENT) * cfg.param_count())?,
            masks: z("mlp relu masks", if fixed_shape(cfg) { n * MASK_WORDS } else { 1 })?,
        })
    }
}

fn groups(ctx: &GpuContext, items: usize) -> Result<Workgroups> {
    Ok(Workgroups::for_items(items as u64, ctx.pipeline::<MlpForward>()?.group_size()))
}

/// Copy `weights` into the batch's uniform block (a few KiB: cheaper than
/// the loads it saves many times over).
fn stage_weights(enc: &mut wgpu::CommandEncoder, cfg: &MlpConfig, weights: &wgpu::Buffer, batch: &GpuBatch) -> Result<()> {
    let bytes = (cfg.param_count() * 4) as u64;
    if weights.size() < bytes {
        bail!("mlp: a weight buffer of {} bytes for the {bytes} of {:?}", weights.size(), cfg.dims);
    }
    enc.copy_buffer_to_buffer(weights, 0, &batch.weights, 0, bytes);
    Ok(())
}

/// Record the forward pass of `batch` with `weights`.
pub fn encode_forward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    cfg: &MlpConfig,
    weights: &wgpu::Buffer,
    batch: &GpuBatch,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    encode_forward_sampled(ctx, enc, cfg, weights, batch, 1, prof)
}

/// `encode_forward` for an `encode_backward_sampled` of the same
/// `point_stride`: the specular network's kernels store its activations
/// for the points that pass sums only (the others' are not needed).
pub fn encode_forward_sampled(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    cfg: &MlpConfig,
    weights: &wgpu::Buffer,
    batch: &GpuBatch,
    point_stride: u32,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    stage_weights(enc, cfg, weights, batch)?;
    if fixed_shape(cfg) {
        let fp = FixedParams { n_points: batch.n, point_stride, _pad: [0; 2] };
        let s: [&wgpu::Buffer; 5] = [&batch.weights, &batch.inputs, &batch.outputs, &batch.hidden, &batch.masks];
        ctx.dispatch::<SpecularForward>(enc, &fp, &s, groups(ctx, batch.n as usize)?, prof)?;
    } else {
        let s: [&wgpu::Buffer; 4] = [&batch.weights, &batch.inputs, &batch.outputs, &batch.hidden];
        ctx.dispatch::<MlpForward>(enc, &cfg.params(batch.n), &s, groups(ctx, batch.n as usize)?, prof)?;
    }
    Ok(())
}

/// Record the backward pass (after the forward one): `d_inputs` and
/// `d_weights` (overwritten) from `d_outputs`.
pub fn encode_backward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    cfg: &MlpConfig,
    weights: &wgpu::Buffer,
    batch: &GpuBatch,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    encode_backward_sampled(ctx, enc, cfg, weights, batch, 1, false, prof)
}

/// `encode_backward` with the weight gradients summed over every
/// `point_stride`-th point only (`d_inputs` is still every point's):
/// `point_stride` times it estimates the full sum. With `accumulate` the
/// weight gradients are added to what `d_weights` holds (a batch of point
/// sets run one after another through the same `batch`).
#[allow(clippy::too_many_arguments)]
pub fn encode_backward_sampled(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    cfg: &MlpConfig,
    weights: &wgpu::Buffer,
    batch: &GpuBatch,
    point_stride: u32,
    accumulate: bool,
    mut prof: Option<&mut Profiler>,
) -> Result<()> {
    if point_stride == 0 {
        bail!("mlp: a point stride of 0");
    }
    stage_weights(enc, cfg, weights, batch)?;
    let p = cfg.params(batch.n);
    if fixed_shape(cfg) {
        // It reads the forward pass's ReLU masks (see
        // wgsl/specular_backward.wgsl).
        let s: [&wgpu::Buffer; 5] = [&batch.weights, &batch.masks, &batch.d_outputs, &batch.d_pre, &batch.d_inputs];
        let fp = FixedParams { n_points: batch.n, point_stride, _pad: [0; 2] };
        ctx.dispatch::<SpecularBackward>(enc, &fp, &s, groups(ctx, batch.n as usize)?, prof.as_deref_mut())?;
    } else {
        let s: [&wgpu::Buffer; 5] = [&batch.weights, &batch.hidden, &batch.d_outputs, &batch.d_pre, &batch.d_inputs];
        ctx.dispatch::<MlpBackward>(enc, &p, &s, groups(ctx, batch.n as usize)?, prof.as_deref_mut())?;
    }
    let segments = (batch.n as usize).div_ceil(point_stride as usize).div_ceil(SEGMENT);
    let s: [&wgpu::Buffer; 4] = [&batch.inputs, &batch.hidden, &batch.d_pre, &batch.partials];
    let gp = GradParams { net: p, segment: SEGMENT as u32, segments: segments as u32, point_stride, _pad: 0 };
    ctx.dispatch::<MlpWeightGrad>(enc, &gp, &s, groups(ctx, segments * cfg.weight_grad_blocks())?, prof.as_deref_mut())?;
    let rp = ReduceParams { n_params: cfg.param_count() as u32, segments: segments as u32, accumulate: accumulate as u32, _pad: 0 };
    ctx.dispatch::<MlpGradReduce>(enc, &rp, &[&batch.partials, &batch.d_weights], groups(ctx, cfg.param_count())?, prof)?;
    Ok(())
}

/// `mlp_grad_reduce` on its own: `partials[segment][param]` summed over
/// segments in order, onto `onto` where it is given (one value per
/// parameter; `None` overwrites).
pub fn grad_reduce_gpu(ctx: &GpuContext, partials: &[f32], n_params: usize, segments: usize, onto: Option<&[f32]>) -> Result<Vec<f32>> {
    if partials.len() != n_params * segments {
        bail!("mlp: {} partial gradients for {segments} segments of {n_params}", partials.len());
    }
    let p = buffer::upload_array(ctx, "mlp partials", partials)?;
    let out = match onto {
        Some(a) if a.len() != n_params => bail!("mlp: {} gradients to add to for {n_params} parameters", a.len()),
        Some(a) if n_params > 0 => buffer::upload_array(ctx, "mlp d_weights", a)?,
        _ => buffer::storage_zeroed(ctx, "mlp d_weights", (n_params.max(1) * 4) as u64)?,
    };
    let rp = ReduceParams { n_params: n_params as u32, segments: segments as u32, accumulate: onto.is_some() as u32, _pad: 0 };
    ctx.run::<MlpGradReduce>(&rp, &[&p, &out], groups(ctx, n_params)?)?;
    let mut v: Vec<f32> = buffer::readback_array(ctx, &out)?;
    v.truncate(n_params);
    Ok(v)
}

/// CPU reference of `mlp_grad_reduce`: the same f32 sums in the same order,
/// added to `onto` last, as the shader adds them.
pub fn grad_reduce_cpu(partials: &[f32], n_params: usize, segments: usize, onto: Option<&[f32]>) -> Vec<f32> {
    (0..n_params)
        .map(|j| {
            let s = (0..segments).fold(0f32, |s, k| s + partials[k * n_params + j]);
            onto.map_or(s, |a| a[j] + s)
        })
        .collect()
}

/// Forward and backward with upload and readback: (outputs, weight
/// gradients, input gradients) of `sum(d_outputs * outputs)`.
pub fn gpu(
    ctx: &GpuContext,
    cfg: &MlpConfig,
    weights: &[f32],
    inputs: &[f32],
    d_outputs: &[f32],
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    gpu_sampled(ctx, cfg, weights, inputs, d_outputs, 1)
}

/// `gpu` with the weight gradients over every `point_stride`-th point.
pub fn gpu_sampled(
    ctx: &GpuContext,
    cfg: &MlpConfig,
    weights: &[f32],
    inputs: &[f32],
    d_outputs: &[f32],
    point_stride: u32,
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    check(cfg, weights, inputs)?;
    let n = inputs.len() / cfg.input_dim();
    if d_outputs.len() != n * cfg.output_dim() {
        bail!("mlp: {} output gradients for {n} points of {}", d_outputs.len(), cfg.output_dim());
    }
    let w = buffer::upload_array(ctx, "mlp weights", weights)?;
    let batch = GpuBatch::new(ctx, cfg, n)?;
    ctx.queue.write_buffer(&batch.inputs, 0, bytemuck::cast_slice(inputs));
    ctx.queue.write_buffer(&batch.d_outputs, 0, bytemuck::cast_slice(d_outputs));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_forward_sampled(ctx, &mut enc, cfg, &w, &batch, point_stride, None)?;
    encode_backward_sampled(ctx, &mut enc, cfg, &w, &batch, point_stride, false, None)?;
    ctx.submit_checked("mlp", enc)?;
    let read = |b| buffer::readback_array::<f32>(ctx, b);
    let mut dw = read(&batch.d_weights)?;
    dw.truncate(cfg.param_count());
    Ok((read(&batch.outputs)?, dw, read(&batch.d_inputs)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_backward_matches_finite_differences() {
        for activation in [Activation::Relu, Activation::Softplus { beta: 10.0 }] {
            let cfg = MlpConfig { dims: vec![3, 5, 4, 2], activation };
            let w = cfg.init(3);
            let x: Vec<f32> = (0..12).map(|i| ((i as f32) * 0.73).sin()).collect();
            let r = [0.3f32, -1.1, 0.7, 0.2, -0.4, 0.9, 1.3, -0.6];
            let loss = |w: &[f32], x: &[f32]| -> f64 {
                let (o, _) = forward_cpu(&cfg, w, x).unwrap();
                o.iter().zip(&r).map(|(a, &b)| a * b as f64).sum()
            };
            let (_, tr) = forward_cpu(&cfg, &w, &x).unwrap();
            let (dw, dx) = backward_cpu(&cfg, &w, &tr, &r).unwrap();
            let h = 1e-3f32;
            for j in (0..w.len()).step_by(3) {
                let (mut up, mut dn) = (w.clone(), w.clone());
                up[j] += h;
                dn[j] -= h;
                let fd = (loss(&up, &x) - loss(&dn, &x)) / (2.0 * h as f64);
                assert!((fd - dw[j]).abs() < 2e-3 * fd.abs().max(1.0), "{activation:?} weight {j}: {fd} vs {}", dw[j]);
            }
            for j in 0..x.len() {
                let (mut up, mut dn) = (x.clone(), x.clone());
                up[j] += h;
                dn[j] -= h;
                let fd = (loss(&w, &up) - loss(&w, &dn)) / (2.0 * h as f64);
                assert!((fd - dx[j]).abs() < 2e-3 * fd.abs().max(1.0), "{activation:?} input {j}: {fd} vs {}", dx[j]);
            }
        }
    }

    #[test]
    fn bad_shapes_are_refused() {
        let cfg = MlpConfig { dims: vec![3, 65, 1], activation: Activation::Relu };
        assert!(cfg.check().unwrap_err().to_string().contains("width 65"));
        let cfg = MlpConfig { dims: vec![64, 64, 64, 64, 64], activation: Activation::Relu };
        assert!(cfg.check().unwrap_err().to_string().contains("16640 parameters"));
        let cfg = MlpConfig { dims: vec![3, 4, 1], activation: Activation::Relu };
        assert!(forward_cpu(&cfg, &[0.0; 3], &[0.0; 3]).unwrap_err().to_string().contains("parameters"));
        assert!(forward_cpu(&cfg, &cfg.init(0), &[0.0; 4]).unwrap_err().to_string().contains("whole number"));
    }
}
