//! The deterministic fixed-point scatters (wgsl/common/fixed_point.wgsl,
//! fixed_add.wgsl with two u32 atomics, fixed_add64.wgsl with one u64,
//! fixed_resolve.wgsl) against their CPU twin
//! (src/gpu/scatter.rs, `fixed_sum`): every point of a hash grid's
//! backward pass sits on a grid vertex, so each add lands in one entry with
//! weight exactly 1 and the GPU's f32 result must equal the CPU's bit for
//! bit, through carries, borrows and sign changes. The fixed-point numbers
//! themselves (rounding, saturation) are checked in the library's unit
//! test.
//!
//! Tolerance: none (exact), except that the resolve's two-term sum may be
//! contracted into an FMA by the driver, which changes no bit here: both
//! terms are exact in f32 for sums below 2^24 units of 2^-16.

use glam::Vec3;
use im360::geometry::hash_grid::{Bounds, GpuHashGrid, HashGridConfig, FEATURES};
use im360::gpu::scatter::fixed_sum;
use kernels_tests::{ctx, fixed_scatters, rng};
use rand::Rng;

#[test]
fn fixed_point_sums_match_cpu_exactly() {
    let ctx = ctx();
    // Two dense levels (3^3 and 5^3 vertices).
    let cfg = HashGridConfig { levels: 2, log2_table: 8, base_resolution: 2, max_resolution: 4 };
    let b = Bounds { min: Vec3::splat(-1.0), size: Vec3::splat(2.0) };
    let g = GpuHashGrid::new(&ctx, cfg, b, &vec![0.0; cfg.table_entries() * FEATURES]).unwrap();
    let mut r = rng(5);
    let magnitudes = [1e-12f32, 3e-7, 0.25, 1.0, 7e3, 1e5];
    // 0 adds, 1, and counts that are not multiples of the workgroup size.
    for n in [0usize, 1, 2, 63, 65, 1000] {
        let p = vec![b.min; n];
        let d: Vec<f32> = (0..n * cfg.output_dim())
            .map(|_| {
                let m = magnitudes[r.random_range(0..magnitudes.len())];
                m * r.random_range(-1.0f32..1.0)
            })
            .collect();
        // Vertex 0 of level l is entry levels[l].offset; the rest get nothing.
        let mut want = vec![0.0f32; cfg.table_entries() * FEATURES];
        for (l, lv) in cfg.levels().iter().enumerate() {
            for f in 0..FEATURES {
                let adds = (0..n).map(|i| d[(i * cfg.levels as usize + l) * FEATURES + f]);
                want[lv.offset as usize * FEATURES + f] = fixed_sum(adds);
            }
        }
        for s in fixed_scatters(&ctx) {
            let got = g.backward(&ctx, &p, &d, s).unwrap();
            assert_eq!(got.len(), want.len());
            for (k, (a, w)) in got.iter().zip(&want).enumerate() {
                assert_eq!(a.to_bits(), w.to_bits(), "{s:?}, {n} adds: value {k}: GPU {a} vs CPU {w}");
            }
        }
    }
    // Sums that cancel to exactly zero and ones that cross zero (the high
    // word's borrow) many times.
    let mut d = vec![];
    for i in 0..300 {
        let v = 0.37 + i as f32 * 1e-3;
        // One point adds v to every slot, the next -v.
        d.extend([v; 4]);
        d.extend([-v; 4]);
    }
    let p = vec![b.min; d.len() / cfg.output_dim()];
    for s in fixed_scatters(&ctx) {
        let got = g.backward(&ctx, &p, &d, s).unwrap();
        assert!(got.iter().all(|&v| v == 0.0), "{s:?}: cancelling adds left {:?}", got.iter().find(|v| **v != 0.0));
    }
}
