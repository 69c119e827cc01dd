//! hash_encode and its three backward scatters, hash_encode_backward_fixed
//! (deterministic fixed point), hash_encode_backward (float atomics) and
//! hash_encode_backward_cas (compare-and-swap), against their CPU
//! references (src/geometry/hash_grid.rs); the backward pass against
//! finite differences of an f64 forward; and the fixed-point scatter's
//! result bit for bit the same whatever the order of the points.
//!
//! Tolerances: the forward pass is the same f32 arithmetic in the same
//! order, so features agree within 1e-6 plus 1e-6 relative (FMA
//! contraction). Backward sums arrive in any order under atomics: each
//! table gradient agrees with the f64 reference within 1e-4 of the sum of
//! the absolute contributions to that entry, plus 1e-7 (the fixed point's
//! rounding is 2^-41 per add, far inside it). Finite differences
//! of a loss that is linear in the table agree within 1e-4 relative.

use glam::Vec3;
use im360::geometry::hash_grid::{self, corners, Bounds, GpuHashGrid, HashGridConfig, Scatter, FEATURES};
use kernels_tests::{ctx, fixed_scatters, rng, scatters};
use rand::Rng;

/// Dense coarse levels and hashed fine ones in a small table.
fn small() -> HashGridConfig {
    HashGridConfig { levels: 6, log2_table: 12, base_resolution: 3, max_resolution: 96 }
}

fn bounds() -> Bounds {
    Bounds { min: Vec3::new(-2.5, -0.2, -1.0), size: Vec3::new(5.0, 2.8, 4.0) }
}

/// Random points in (and a little outside) the bounds, plus its corners.
fn points(n: usize, seed: u64) -> Vec<Vec3> {
    let b = bounds();
    let mut r = rng(seed);
    let mut p: Vec<Vec3> = (0..n)
        .map(|_| b.min + b.size * Vec3::new(r.random_range(-0.05..1.05), r.random_range(-0.05..1.05), r.random_range(-0.05..1.05)))
        .collect();
    for (k, c) in [b.min, b.min + b.size, b.min + b.size * Vec3::new(1.0, 0.0, 0.5)].into_iter().enumerate() {
        if k < p.len() {
            p[k] = c;
        }
    }
    p
}

fn table(cfg: &HashGridConfig, seed: u64) -> Vec<f32> {
    let mut r = rng(seed);
    (0..cfg.table_entries() * FEATURES).map(|_| r.random_range(-1.0..1.0)).collect()
}

#[test]
fn forward_matches_cpu() {
    let ctx = ctx();
    for (cfg, n) in [(small(), 0), (small(), 1), (small(), 65), (small(), 3001), (HashGridConfig::default(), 2000)] {
        let t = table(&cfg, 3);
        let p = points(n, n as u64);
        let g = GpuHashGrid::new(&ctx, cfg, bounds(), &t).unwrap();
        let got = g.encode(&ctx, &p).unwrap();
        let want = hash_grid::encode_cpu(&cfg, &bounds(), &t, &p).unwrap();
        assert_eq!(got.len(), want.len());
        for (k, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-6 + 1e-6 * b.abs(), "{cfg:?} n={n}: feature {k}: {a} vs {b}");
        }
    }
}

fn check_backward(cfg: HashGridConfig, p: &[Vec3], seed: u64) {
    let ctx = ctx();
    let t = table(&cfg, 1);
    let mut r = rng(seed);
    let d: Vec<f32> = (0..p.len() * cfg.output_dim()).map(|_| r.random_range(-1.0..1.0)).collect();
    let abs_d: Vec<f32> = d.iter().map(|x| x.abs()).collect();
    let want = hash_grid::backward_cpu(&cfg, &bounds(), p, &d).unwrap();
    let scale = hash_grid::backward_cpu(&cfg, &bounds(), p, &abs_d).unwrap();
    let g = GpuHashGrid::new(&ctx, cfg, bounds(), &t).unwrap();
    // hash_encode_backward_fixed, hash_encode_backward_fixed64 (one u64
    // atomic; required on lavapipe), hash_encode_backward_cas and
    // hash_encode_backward (float atomics, where the adapter has them).
    let mut tested = vec![];
    for s in scatters(&ctx) {
        let kernel = format!("hash_encode_backward{}", s.suffix());
        let got = g.backward(&ctx, p, &d, s).unwrap();
        assert_eq!(got.len(), want.len());
        for k in 0..got.len() {
            let tol = 1e-4 * scale[k] + 1e-7;
            assert!((got[k] - want[k]).abs() <= tol, "{kernel} n={}: entry {k}: {} vs {} (tol {tol})", p.len(), got[k], want[k]);
        }
        tested.push(kernel);
    }
    assert!(tested.iter().any(|k| k == "hash_encode_backward_fixed"), "{tested:?}");
    if Scatter::deterministic(&ctx) == Scatter::FixedPoint64 {
        assert!(tested.iter().any(|k| k == "hash_encode_backward_fixed64"), "{tested:?}");
    }
}

#[test]
fn backward_matches_cpu_with_every_scatter() {
    for n in [0, 1, 63, 4000] {
        check_backward(small(), &points(n, 7 + n as u64), n as u64);
    }
}

#[test]
fn fixed_point_backward_does_not_depend_on_the_order_of_the_points() {
    let ctx = ctx();
    let cfg = small();
    let g = GpuHashGrid::new(&ctx, cfg, bounds(), &table(&cfg, 1)).unwrap();
    // Points crowded into one corner so that every entry takes many adds.
    let b = bounds();
    let mut r = rng(21);
    let p: Vec<Vec3> = (0..3000).map(|_| b.min + b.size * (0.3 + 0.05 * Vec3::new(r.random(), r.random(), r.random()))).collect();
    let dim = cfg.output_dim();
    let d: Vec<f32> = (0..p.len() * dim).map(|_| r.random_range(-1.0..1.0)).collect();
    let first = g.backward(&ctx, &p, &d, Scatter::FixedPoint).unwrap();
    // The same points and gradients, reversed.
    let rp: Vec<Vec3> = p.iter().rev().copied().collect();
    let rd: Vec<f32> = d.chunks(dim).rev().flatten().copied().collect();
    assert!(first.iter().any(|&v| v.abs() > 1.0), "the test lost its collisions");
    // Both fixed-point scatters (two u32 atomics, one u64 where the adapter
    // has them) leave the same bits, in either order.
    for s in fixed_scatters(&ctx) {
        let second = g.backward(&ctx, &rp, &rd, s).unwrap();
        let differ = first.iter().zip(&second).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "{s:?}: {differ} of {} table gradients changed with the order of the points", first.len());
    }
}

#[test]
fn backward_survives_heavy_contention() {
    // 900 points in one coarse cell: every level's 8 corners take hundreds of adds.
    let b = bounds();
    let mut r = rng(11);
    let p: Vec<Vec3> = (0..900).map(|_| b.min + b.size * (0.5 + 0.01 * Vec3::new(r.random(), r.random(), r.random()))).collect();
    check_backward(small(), &p, 2);
}

/// sum(r * features) in f64, for finite differences.
fn loss_f64(cfg: &HashGridConfig, t: &[f64], p: &[Vec3], r: &[f32]) -> f64 {
    let b = bounds();
    let levels = cfg.levels();
    let mut s = 0.0;
    for (i, x) in p.iter().enumerate() {
        for (l, lv) in levels.iter().enumerate() {
            let (e, w) = corners(&b, lv, *x);
            for k in 0..8 {
                for f in 0..FEATURES {
                    s += r[(i * levels.len() + l) * FEATURES + f] as f64 * w[k] as f64 * t[e[k] as usize * FEATURES + f];
                }
            }
        }
    }
    s
}

#[test]
fn backward_matches_finite_differences() {
    let ctx = ctx();
    let cfg = small();
    let p = points(300, 5);
    let t = table(&cfg, 2);
    let mut rr = rng(8);
    let r: Vec<f32> = (0..p.len() * cfg.output_dim()).map(|_| rr.random_range(-1.0..1.0)).collect();
    let g = GpuHashGrid::new(&ctx, cfg, bounds(), &t).unwrap();
    let grad = g.backward(&ctx, &p, &r, Scatter::FixedPoint).unwrap();
    // Entries that points touch, on every level (dense and hashed).
    let levels = cfg.levels();
    let mut probe = vec![];
    for (l, lv) in levels.iter().enumerate() {
        let (e, _) = corners(&bounds(), lv, p[10 + l]);
        probe.push(e[0] as usize * FEATURES);
        probe.push(e[7] as usize * FEATURES + 1);
    }
    let t64: Vec<f64> = t.iter().map(|&v| v as f64).collect();
    let h = 1e-3;
    for &k in &probe {
        let (mut up, mut down) = (t64.clone(), t64.clone());
        up[k] += h;
        down[k] -= h;
        let fd = (loss_f64(&cfg, &up, &p, &r) - loss_f64(&cfg, &down, &p, &r)) / (2.0 * h);
        assert!(fd.abs() > 1e-3, "entry {k} is not touched");
        assert!((grad[k] as f64 - fd).abs() <= 1e-4 * fd.abs().max(1.0), "entry {k}: GPU {} vs finite difference {fd}", grad[k]);
    }
}
