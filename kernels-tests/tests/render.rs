//! volume_render and volume_render_backward against the f64 CPU reference
//! (src/geometry/render.rs), and the GPU gradients against finite
//! differences of the CPU forward.
//!
//! Tolerances: colour, depth, opacity and weights within 2e-5 of
//! max(1, |value|) (f32 products of up to 1000 transmittances); colour
//! gradients within 2e-5; SDF and beta gradients, whose scale is
//! delta / beta^2, within 1e-3 of the largest one on the same ray plus 1e-3
//! relative (a 1/beta^2 factor magnifies f32 rounding of the
//! transmittance; plus 1e-12 for values the GPU flushes to zero as
//! denormals); finite differences within 1e-2 relative. No sample sits
//! exactly on the surface (sigma's derivative has a kink there).

use im360::geometry::render::{self, RayOut, Sample};
use kernels_tests::{ctx, rng};
use rand::Rng;

/// Rays with 0 to `max` samples, each through a surface at a random depth.
fn rays(n: usize, max: u32, seed: u64) -> (Vec<[u32; 2]>, Vec<Sample>, Vec<RayOut>) {
    let mut r = rng(seed);
    let (mut ranges, mut samples, mut grads) = (vec![], vec![], vec![]);
    for k in 0..n {
        let count = if k % 17 == 3 { 0 } else { r.random_range(1..=max) };
        let surface = r.random_range(0.3..4.0f32);
        let start = samples.len() as u32;
        let mut t = r.random_range(0.05..0.2f32);
        for _ in 0..count {
            let delta = r.random_range(0.002..0.05f32);
            let sdf = surface - t + 1e-4;
            samples.push(Sample { t, delta, sdf, _pad: 0.0, color: [r.random(), r.random(), r.random(), 0.0] });
            t += delta;
        }
        ranges.push([start, count]);
        grads.push(RayOut {
            color: [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)],
            depth: r.random_range(-1.0..1.0),
            opacity: r.random_range(-1.0..1.0),
            _pad: [0.0; 3],
        });
    }
    (ranges, samples, grads)
}

#[test]
fn forward_and_backward_match_cpu() {
    let ctx = ctx();
    for (n, max, beta) in [(0, 1, 0.1f32), (1, 1, 0.1), (65, 200, 0.05), (500, 1000, 0.01), (200, 64, 1.0)] {
        let (ranges, samples, grads) = rays(n, max, n as u64 + max as u64);
        let (out, weights, d_samples, d_beta) = render::gpu(&ctx, &ranges, &samples, beta, &grads).unwrap();
        let want = render::forward_cpu(&ranges, &samples, beta).unwrap();
        let (want_d, want_db) = render::backward_cpu(&ranges, &samples, beta, &grads).unwrap();
        let ok = |a: f32, b: f64, tol: f64| (a as f64 - b).abs() <= tol;
        for (r, (o, w)) in out.iter().zip(&want.rays).enumerate() {
            let got = [o.color[0], o.color[1], o.color[2], o.depth, o.opacity];
            for c in 0..5 {
                assert!(ok(got[c], w[c], 2e-5 * w[c].abs().max(1.0)), "n={n} beta={beta}: ray {r} channel {c}: {} vs {}", got[c], w[c]);
            }
        }
        for (i, (a, b)) in weights.iter().zip(&want.weights).enumerate() {
            assert!(ok(*a, *b, 2e-5), "weight {i}: {a} vs {b}");
        }
        for (r, &[start, count]) in ranges.iter().enumerate() {
            let idx = start as usize..(start + count) as usize;
            let big = idx.clone().map(|i| want_d[i][3].abs()).fold(want_db[r].abs(), f64::max);
            for i in idx {
                for c in 0..3 {
                    assert!(ok(d_samples[i][c], want_d[i][c], 2e-5), "sample {i}: colour gradient {c}");
                }
                let tol = 1e-3 * big + 1e-3 * want_d[i][3].abs() + 1e-12;
                assert!(
                    ok(d_samples[i][3], want_d[i][3], tol),
                    "n={n} beta={beta}: sample {i}: sdf gradient {} vs {}",
                    d_samples[i][3],
                    want_d[i][3]
                );
            }
            assert!(
                ok(d_beta[r], want_db[r], 1e-3 * big + 1e-3 * want_db[r].abs() + 1e-12),
                "n={n} beta={beta}: ray {r}: beta gradient {} vs {}",
                d_beta[r],
                want_db[r]
            );
        }
    }
}

#[test]
fn gpu_gradients_match_finite_differences_of_the_cpu_forward() {
    let ctx = ctx();
    let beta = 0.08f32;
    let (ranges, mut samples, grads) = rays(6, 80, 4);
    let (_, _, d_samples, d_beta) = render::gpu(&ctx, &ranges, &samples, beta, &grads).unwrap();
    let loss = |s: &[Sample], beta: f32| -> f64 {
        let f = render::forward_cpu(&ranges, s, beta).unwrap();
        f.rays
            .iter()
            .zip(&grads)
            .map(|(r, g)| (0..3).map(|c| r[c] * g.color[c] as f64).sum::<f64>() + r[3] * g.depth as f64 + r[4] * g.opacity as f64)
            .sum()
    };
    let h = 2e-4f32;
    let mut checked = 0;
    for i in (0..samples.len()).step_by(5) {
        let orig = samples[i];
        samples[i].sdf = orig.sdf + h;
        let up = loss(&samples, beta);
        samples[i].sdf = orig.sdf - h;
        let dn = loss(&samples, beta);
        samples[i] = orig;
        let fd = (up - dn) / (2.0 * h as f64);
        if fd.abs() < 1e-3 {
            continue;
        }
        checked += 1;
        assert!((d_samples[i][3] as f64 - fd).abs() < 1e-2 * fd.abs(), "sample {i}: GPU {} vs finite difference {fd}", d_samples[i][3]);
    }
    assert!(checked >= 5, "only {checked} samples had a gradient");
    let hb = 1e-4f32;
    let fd = (loss(&samples, beta + hb) - loss(&samples, beta - hb)) / (2.0 * hb as f64);
    let total: f64 = d_beta.iter().map(|&x| x as f64).sum();
    assert!((total - fd).abs() < 1e-2 * fd.abs().max(1e-2), "beta: GPU {total} vs finite difference {fd}");
}
