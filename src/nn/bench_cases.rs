//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{result, time_cpu, time_encoded, Bench, BenchCase, BenchResult, Case};
use anyhow::Result;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] =
    &[&Case { kernels: &["mlp", "mlp_forward"], run: mlp }, &Case { kernels: &["adam", "adam_fixed"], run: adam }];

/// `mlp`, `mlp_forward`.
fn mlp(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let (_w, _h) = (b.w, b.h);
    let mut out = Vec::new();
    use crate::nn::mlp::{self, Activation, GpuBatch, MlpConfig};
    let cfg = MlpConfig { dims: vec![35, 64, 16], activation: Activation::Softplus { beta: 100.0 } };
    let n = (1usize << 14) / (k * k) as usize;
    let w = cfg.init(1);
    let x: Vec<f32> = (0..n * cfg.input_dim()).map(|i| ((i as f32) * 0.618).fract() - 0.5).collect();
    let d: Vec<f32> = (0..n * cfg.output_dim()).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
    let wbuf = crate::gpu::buffer::upload_array(ctx, "bench mlp weights", &w)?;
    let batch = GpuBatch::new(ctx, &cfg, n)?;
    ctx.queue.write_buffer(&batch.inputs, 0, bytemuck::cast_slice(&x));
    ctx.queue.write_buffer(&batch.d_outputs, 0, bytemuck::cast_slice(&d));
    let size = format!("{n} points, {:?} softplus", cfg.dims);
    let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| mlp::encode_forward(ctx, enc, &cfg, &wbuf, &batch, Some(prof)))?;
    let c = time_cpu(o.cpu_reps, || mlp::forward_cpu(&cfg, &w, &x).map(drop))?;
    out.push(result("mlp_forward", size.clone(), g, c, n as f64, "Mpoint/s", o));
    let (_, trace) = mlp::forward_cpu(&cfg, &w, &x)?;
    let g = time_encoded(ctx, o.gpu_reps, 3, |enc, prof| mlp::encode_backward(ctx, enc, &cfg, &wbuf, &batch, Some(prof)))?;
    let c = time_cpu(o.cpu_reps, || mlp::backward_cpu(&cfg, &w, &trace, &d).map(drop))?;
    out.push(result("mlp_backward (+ weight_grad, grad_reduce)", size, g, c, n as f64, "Mpoint/s", o));
    Ok(out)
}

/// `adam`, `adam_fixed`.
fn adam(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    use crate::nn::adam::{self, AdamOptions, GpuAdam};
    let n = (1usize << 24) / (k * k) as usize;
    let vals: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.618).fract()).collect();
    let grads: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
    let vbuf = crate::gpu::buffer::upload_array(ctx, "bench adam values", &adam::pad(&vals))?;
    let gbuf = crate::gpu::buffer::upload_array(ctx, "bench adam grads", &adam::pad(&grads))?;
    let mut opt = GpuAdam::new(ctx, AdamOptions::default(), n)?;
    let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| opt.encode_step(ctx, enc, &vbuf, &gbuf, 1.0, Some(prof)))?;
    let (mut v2, mut m, mut vv) = (vals.clone(), vec![0f32; n], vec![0f32; n]);
    let p = adam::params(&AdamOptions::default(), n as u32, 1, 1.0);
    let c = time_cpu(o.cpu_reps, || {
        adam::step_cpu(&p, &mut v2, &grads, &mut m, &mut vv);
        Ok(())
    })?;
    out.push(result("adam", format!("{n} parameters (the default hash table)"), g, c, n as f64, "Mparam/s", o));
    // From fixed-point sums, decoded in the step: what training runs.
    use crate::gpu::{scatter, Scatter, ScatterTarget};
    let fixed = ScatterTarget::new(ctx, "bench adam sums", adam::padded(n) as u32, adam::padded(n) as u64 * 4, Scatter::FixedPoint)?;
    let sums: Vec<u64> = grads.iter().map(|&x| scatter::fixed_encode(x)).collect();
    fixed.write_sums(ctx, &sums)?;
    let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| opt.encode_step_scattered(ctx, enc, &vbuf, &fixed, 1.0, Some(prof)))?;
    let c = time_cpu(o.cpu_reps, || {
        let decoded: Vec<f32> = sums.iter().map(|&s| scatter::fixed_decode(s)).collect();
        adam::step_cpu(&p, &mut v2, &decoded, &mut m, &mut vv);
        Ok(())
    })?;
    out.push(result("adam_fixed", format!("{n} parameters from fixed-point sums"), g, c, n as f64, "Mparam/s", o));
    Ok(out)
}
