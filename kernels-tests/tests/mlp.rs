//! mlp_forward, mlp_backward (and their fixed-shape twins for the specular
//! network, specular_forward and specular_backward), mlp_weight_grad and
//! mlp_grad_reduce against
//! the CPU references (src/nn/mlp.rs), the GPU gradients against finite
//! differences of the CPU forward, and adam and adam_fixed (gradients from
//! fixed-point sums) against their CPU twin
//! (src/nn/adam.rs).
//!
//! Tolerances: outputs and input gradients within 1e-4 of max(1, |value|)
//! (f32 dot products of at most 64 terms); weight gradients, summed over
//! up to 2000 points in f32, within 1e-4 of the largest weight gradient plus
//! 1e-4 relative; finite differences within 2e-3 relative (the forward is
//! smooth for softplus; ReLU inputs are kept away from kinks by the check
//! below). mlp_grad_reduce adds the same f32 values in the same order as
//! its CPU twin: bit-exact. Adam is the same f32 arithmetic: 1e-6 relative.

use im360::gpu::buffer;
use im360::gpu::scatter::{self, Scatter, ScatterTarget};
use im360::nn::adam::{self, AdamOptions, GpuAdam};
use im360::nn::mlp::{self, Activation, MlpConfig};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn configs() -> Vec<MlpConfig> {
    vec![
        // The SDF network's shape: 16 levels x 2 features + position in, SDF + 15 features out.
        MlpConfig { dims: vec![35, 64, 16], activation: Activation::Softplus { beta: 100.0 } },
        MlpConfig { dims: vec![24, 64, 64, 3], activation: Activation::Relu },
        // Deep and wide, near the 16384 parameters the kernels' uniform block holds.
        MlpConfig { dims: vec![64, 64, 64, 64, 39], activation: Activation::Softplus { beta: 2.0 } },
        MlpConfig { dims: vec![1, 1], activation: Activation::Relu },
        // The specular network: its own fixed-shape kernels.
        MlpConfig { dims: vec![6, 32, 32, 3], activation: Activation::Relu },
    ]
}

fn random(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut r = rng(seed);
    (0..n).map(|_| r.random_range(-scale..scale)).collect()
}

fn close(a: f32, b: f64, tol: f64) -> bool {
    (a as f64 - b).abs() <= tol
}

#[test]
fn forward_and_backward_match_cpu() {
    let ctx = ctx();
    for cfg in configs() {
        for n in [0usize, 1, 65, 2000] {
            let w = cfg.init(n as u64 + 1);
            let x = random(n * cfg.input_dim(), 2, 1.0);
            let d = random(n * cfg.output_dim(), 3, 1.0);
            let (out, dw, dx) = mlp::gpu(&ctx, &cfg, &w, &x, &d).unwrap();
            let (want, trace) = mlp::forward_cpu(&cfg, &w, &x).unwrap();
            let (want_dw, want_dx) = mlp::backward_cpu(&cfg, &w, &trace, &d).unwrap();
            assert_eq!(out.len(), want.len());
            for (k, (a, b)) in out.iter().zip(&want).enumerate() {
                assert!(close(*a, *b, 1e-4 * b.abs().max(1.0)), "{:?} n={n}: output {k}: {a} vs {b}", cfg.dims);
            }
            for (k, (a, b)) in dx.iter().zip(&want_dx).enumerate() {
                assert!(close(*a, *b, 1e-4 * b.abs().max(1.0)), "{:?} n={n}: input gradient {k}: {a} vs {b}", cfg.dims);
            }
            let big = want_dw.iter().fold(0f64, |m, v| m.max(v.abs()));
            assert_eq!(dw.len(), want_dw.len());
            for (k, (a, b)) in dw.iter().zip(&want_dw).enumerate() {
                assert!(close(*a, *b, 1e-4 * big + 1e-4 * b.abs()), "{:?} n={n}: weight gradient {k}: {a} vs {b}", cfg.dims);
            }
        }
    }
}

#[test]
fn sampled_weight_gradients_sum_every_kth_point() {
    // The specular network's shape; 2500 points at strides that do and do
    // not divide them, with a partial last segment (1024 per segment).
    let ctx = ctx();
    let cfg = MlpConfig { dims: vec![6, 32, 32, 3], activation: Activation::Relu };
    let n = 2500;
    let w = cfg.init(4);
    let x = random(n * 6, 6, 1.0);
    let d = random(n * 3, 7, 1.0);
    let (_, full_dx) = {
        let (_, tr) = mlp::forward_cpu(&cfg, &w, &x).unwrap();
        mlp::backward_cpu(&cfg, &w, &tr, &d).unwrap()
    };
    for k in [1usize, 3, 8] {
        let (_, dw, dx) = mlp::gpu_sampled(&ctx, &cfg, &w, &x, &d, k as u32).unwrap();
        // The CPU reference on the subsample alone.
        let xs: Vec<f32> = (0..n).step_by(k).flat_map(|p| x[6 * p..6 * p + 6].to_vec()).collect();
        let ds: Vec<f32> = (0..n).step_by(k).flat_map(|p| d[3 * p..3 * p + 3].to_vec()).collect();
        let (_, tr) = mlp::forward_cpu(&cfg, &w, &xs).unwrap();
        let (want_dw, _) = mlp::backward_cpu(&cfg, &w, &tr, &ds).unwrap();
        let big = want_dw.iter().fold(0f64, |m, v| m.max(v.abs()));
        for (j, (a, b)) in dw.iter().zip(&want_dw).enumerate() {
            assert!(close(*a, *b, 1e-4 * big + 1e-4 * b.abs()), "stride {k}: weight gradient {j}: {a} vs {b}");
        }
        // Input gradients stay every point's.
        for (j, (a, b)) in dx.iter().zip(&full_dx).enumerate() {
            assert!(close(*a, *b, 1e-4 * b.abs().max(1.0)), "stride {k}: input gradient {j}: {a} vs {b}");
        }
    }
    assert!(mlp::gpu_sampled(&ctx, &cfg, &w, &x, &d, 0).is_err());
}

#[test]
fn gpu_gradients_match_finite_differences_of_the_cpu_forward() {
    let ctx = ctx();
    for cfg in [configs()[0].clone(), MlpConfig { dims: vec![6, 32, 32, 4], activation: Activation::Softplus { beta: 4.0 } }] {
        let n = 40;
        let w = cfg.init(9);
        let x = random(n * cfg.input_dim(), 4, 1.0);
        let r = random(n * cfg.output_dim(), 5, 1.0);
        let loss = |w: &[f32], x: &[f32]| -> f64 {
            let (o, _) = mlp::forward_cpu(&cfg, w, x).unwrap();
            o.iter().zip(&r).map(|(a, &b)| a * b as f64).sum()
        };
        let (_, dw, dx) = mlp::gpu(&ctx, &cfg, &w, &x, &r).unwrap();
        let h = 1e-3f32;
        let fd = |j: usize, of_weights: bool| {
            let (mut up, mut dn) = if of_weights { (w.clone(), w.clone()) } else { (x.clone(), x.clone()) };
            up[j] += h;
            dn[j] -= h;
            let (lu, ld) = if of_weights { (loss(&up, &x), loss(&dn, &x)) } else { (loss(&w, &up), loss(&w, &dn)) };
            (lu - ld) / (2.0 * h as f64)
        };
        for j in (0..w.len()).step_by(w.len() / 37 + 1).chain([w.len() - 1]) {
            let f = fd(j, true);
            assert!(close(dw[j], f, 2e-3 * f.abs().max(1.0)), "{:?}: weight {j}: GPU {} vs finite difference {f}", cfg.dims, dw[j]);
        }
        for j in (0..x.len()).step_by(7) {
            let f = fd(j, false);
            assert!(close(dx[j], f, 2e-3 * f.abs().max(1.0)), "{:?}: input {j}: GPU {} vs finite difference {f}", cfg.dims, dx[j]);
        }
    }
}

#[test]
fn adam_matches_cpu() {
    let ctx = ctx();
    for n in [0usize, 1, 63, 1000, 1001] {
        let o = AdamOptions { lr: 0.05, ..Default::default() };
        let mut values = random(n, 1, 1.0);
        // The kernel works in vec4s: buffers hold n rounded up to four, the padding zero.
        let vbuf = buffer::upload_array(&ctx, "values", &adam::pad(&values)).unwrap();
        let mut opt = GpuAdam::new(&ctx, o, n).unwrap();
        let (mut m, mut v) = (vec![0f32; n], vec![0f32; n]);
        if n % 4 != 0 {
            let short = buffer::upload_array(&ctx, "grads", &random(n, 9, 1.0)).unwrap();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            let e = opt.encode_step(&ctx, &mut enc, &vbuf, &short, 0.5, None).unwrap_err().to_string();
            assert!(e.contains("need buffers of"), "{e}");
        }
        for t in 1..=5u32 {
            let g = random(n, 10 + t as u64, 2.0);
            let gbuf = buffer::upload_array(&ctx, "grads", &adam::pad(&g)).unwrap();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            opt.encode_step(&ctx, &mut enc, &vbuf, &gbuf, 0.5, None).unwrap();
            ctx.submit_checked("adam", enc).unwrap();
            adam::step_cpu(&adam::params(&o, n as u32, t, 0.5), &mut values, &g, &mut m, &mut v);
        }
        // adam_fixed: the gradient as a fixed-point scatter's sums, decoded
        // in the step (the CPU decodes with fixed_decode).
        // Step 8 reads a sums-only target (as geometry training does), which
        // has no f32 values to resolve into.
        let (len, bytes) = (adam::padded(n) as u32, adam::padded(n) as u64 * 4);
        let with_values = ScatterTarget::new(&ctx, "grads", len, bytes, Scatter::FixedPoint).unwrap();
        let sums_only = ScatterTarget::sums_only(&ctx, "grads", len, bytes, Scatter::deterministic(&ctx)).unwrap();
        assert!(sums_only.values().is_err());
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        assert!(sums_only.encode_resolve(&ctx, &mut enc, None).is_err(), "resolving needs values");
        for t in 6..=8u32 {
            let fixed = if t < 8 { &with_values } else { &sums_only };
            let g = random(n, 10 + t as u64, 2.0);
            let sums: Vec<u64> = g.iter().map(|&x| scatter::fixed_encode(x)).collect();
            fixed.write_sums(&ctx, &sums).unwrap();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            opt.encode_step_scattered(&ctx, &mut enc, &vbuf, fixed, 0.5, None).unwrap();
            ctx.submit_checked("adam_fixed", enc).unwrap();
            let decoded: Vec<f32> = sums.iter().map(|&s| scatter::fixed_decode(s)).collect();
            adam::step_cpu(&adam::params(&o, n as u32, t, 0.5), &mut values, &decoded, &mut m, &mut v);
        }
        let got: Vec<f32> = buffer::readback_array(&ctx, &vbuf).unwrap();
        assert!(got[n..].iter().all(|&x| x == 0.0), "n={n}: the padding moved: {:?}", &got[n..]);
        let (_, gm, gv) = opt.state(&ctx).unwrap();
        assert!(gm.len() == n && gv.len() == n);
        for (k, (a, b)) in got.iter().zip(&values).enumerate() {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "n={n}: value {k}: {a} vs {b}");
        }
    }
}

#[test]
fn grad_reduce_matches_cpu_exactly() {
    let ctx = ctx();
    // 0 segments (an empty batch), one, and counts with awkward sizes, each
    // overwriting and adding onto earlier gradients (a batch of views).
    for (n_params, segments) in [(1usize, 0usize), (1, 1), (65, 3), (3344, 37), (4160, 2)] {
        let partials = random(n_params * segments, (n_params + segments) as u64, 10.0);
        let earlier = random(n_params, 7 + n_params as u64, 3.0);
        for onto in [None, Some(&earlier[..])] {
            let got = mlp::grad_reduce_gpu(&ctx, &partials, n_params, segments, onto).unwrap();
            let want = mlp::grad_reduce_cpu(&partials, n_params, segments, onto);
            assert_eq!(got, want, "{n_params} parameters, {segments} segments, adding: {}", onto.is_some());
        }
    }
    assert!(mlp::grad_reduce_gpu(&ctx, &[0.0; 5], 2, 2, None).unwrap_err().to_string().contains("5 partial gradients"));
    assert!(mlp::grad_reduce_gpu(&ctx, &[0.0; 4], 2, 2, Some(&[0.0; 3])).unwrap_err().to_string().contains("3 gradients to add"));
}
