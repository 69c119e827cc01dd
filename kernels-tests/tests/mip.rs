//! Trilinear lookups against their CPU references (src/texture/mip.rs,
//! lod.rs, sample.rs): mip_build (the chain), mip_adjoint (its transpose,
//! as a gather), texture_lod (the level per fragment), and texture_sample
//! and both backward kernels across a chain.
//!
//! Tolerances:
//! * mip_build: four adds and a multiply in the same order: within 1e-6 on
//!   values in [0, 1].
//! * mip_adjoint: the same sums in the same order as the CPU's gather
//!   would, but the CPU scatters: within 1e-5 relative of the largest
//!   value; and the adjoint identity <build(x), g> = <x, adjoint(g)> within
//!   1e-5 relative in f64 sums of the f32 results.
//! * texture_lod: f32 solid angles, distances and log2 on both sides:
//!   within 1e-4 levels; on a wall of known texel density the level is the
//!   analytic log2(t rho / f) within 0.01.
//! * texture_sample across a chain: within 1e-5 absolute; backward within
//!   1e-5 of each texel's sum of absolute contributions (atomics in any
//!   order); central differences through the build, the lookup and the
//!   adjoint within 1e-3 relative.

use glam::Vec3;
use im360::scene::camera::{Pinhole, Pose};
use im360::scene::Mesh;
use im360::texture::lod;
use im360::texture::mip::{self, MipChain};
use im360::texture::raster::{self, Fragment, GpuMesh, Lens, NO_FACE};
use im360::texture::sample;
use kernels_tests::{ctx, rng, scatters};
use rand::Rng;

fn random_level0(chain: &MipChain, seed: u64) -> Vec<f32> {
    let mut r = rng(seed);
    (0..chain.width as usize * chain.height as usize * chain.channels as usize).map(|_| r.random_range(0.0..1.0)).collect()
}

#[test]
fn mip_chain_layout_halves_rounding_up() {
    let c = MipChain::new(37, 23, 3, 100);
    assert_eq!(c.levels, 7, "37x23 -> 19x12 -> 10x6 -> 5x3 -> 3x2 -> 2x1 -> 1x1");
    let sizes: Vec<(u32, u32)> = (0..c.levels).map(|k| (c.level(k).width, c.level(k).height)).collect();
    assert_eq!(sizes, vec![(37, 23), (19, 12), (10, 6), (5, 3), (3, 2), (2, 1), (1, 1)]);
    assert_eq!(c.level(1).offset, 37 * 23);
    assert_eq!(c.level(2).offset, 37 * 23 + 19 * 12);
    assert_eq!(c.texels(), sizes.iter().map(|(w, h)| (w * h) as usize).sum::<usize>());
    assert_eq!(MipChain::full_levels(1, 1), 1);
    assert_eq!(MipChain::full_levels(2048, 1956), 12);
    assert!(MipChain { width: 4, height: 4, channels: 1, levels: 4 }.check().is_err(), "4x4 has three levels");
    assert!(MipChain { width: 0, height: 4, channels: 1, levels: 1 }.check().is_err());
}

#[test]
fn mip_build_matches_cpu_on_odd_and_even_sizes() {
    let ctx = ctx();
    for (seed, (w, h, c, levels)) in
        [(37u32, 23u32, 3u32, 7u32), (64, 16, 5, 4), (1, 1, 1, 1), (5, 1, 2, 3), (130, 67, 3, 8)].into_iter().enumerate()
    {
        let chain = MipChain::new(w, h, c, levels);
        let l0 = random_level0(&chain, seed as u64);
        let g = mip::gpu_build(&ctx, &chain, &l0).unwrap();
        let mut cpu = l0.clone();
        cpu.resize(chain.values(), 0.0);
        mip::cpu_build(&chain, &mut cpu).unwrap();
        assert_eq!(g.len(), chain.values());
        for (i, (a, b)) in g.iter().zip(&cpu).enumerate() {
            assert!((a - b).abs() <= 1e-6, "{chain} value {i}: {a} vs {b}");
        }
        // A constant texture is the same constant at every level, odd edges included.
        let flat = vec![0.375; l0.len()];
        let g = mip::gpu_build(&ctx, &chain, &flat).unwrap();
        assert!(g.iter().all(|&v| (v - 0.375).abs() < 1e-6), "{chain}: a constant texture changed under the box filter");
    }
    let chain = MipChain::new(8, 8, 3, 2);
    assert!(mip::gpu_build(&ctx, &chain, &[0.0; 5]).is_err(), "a level 0 of the wrong size must be refused");
}

#[test]
fn mip_adjoint_is_the_transpose_of_the_build_and_deterministic() {
    let ctx = ctx();
    for (seed, (w, h, c, levels)) in
        [(37u32, 23u32, 3u32, 7u32), (64, 16, 5, 4), (5, 1, 2, 3), (1, 1, 1, 1), (130, 67, 3, 8)].into_iter().enumerate()
    {
        let chain = MipChain::new(w, h, c, levels);
        let mut r = rng(100 + seed as u64);
        let grad: Vec<f32> = (0..chain.values()).map(|_| r.random_range(-1.0..1.0)).collect();
        let g = mip::gpu_adjoint(&ctx, &chain, &grad).unwrap();
        let mut cpu = grad.clone();
        mip::cpu_adjoint(&chain, &mut cpu).unwrap();
        let scale = cpu.iter().fold(1f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in g.iter().zip(&cpu).enumerate().take(chain.width as usize * chain.height as usize * c as usize) {
            assert!((a - b).abs() <= 1e-5 * scale, "{chain} level-0 value {i}: {a} vs {b}");
        }
        // <build(x), grad> = <x, adjoint(grad)> on level 0.
        let x = random_level0(&chain, 200 + seed as u64);
        let mut bx = x.clone();
        bx.resize(chain.values(), 0.0);
        mip::cpu_build(&chain, &mut bx).unwrap();
        let lhs: f64 = bx.iter().zip(&grad).map(|(a, b)| *a as f64 * *b as f64).sum();
        let rhs: f64 = x.iter().zip(&g).map(|(a, b)| *a as f64 * *b as f64).sum();
        assert!((lhs - rhs).abs() <= 1e-5 * lhs.abs().max(1.0), "{chain}: <Bx, g> {lhs} against <x, B'g> {rhs}");
        let again = mip::gpu_adjoint(&ctx, &chain, &grad).unwrap();
        assert_eq!(again, g, "{chain}: the gather must give the same bits every run");
    }
}

/// A 1 m square wall at z = `z` facing a camera at the origin, its uvs the
/// whole [0, 1]^2 of the texture.
fn wall(z: f32) -> (Mesh, Vec<f32>) {
    let v = [Vec3::new(-0.5, -0.5, z), Vec3::new(0.5, -0.5, z), Vec3::new(0.5, 0.5, z), Vec3::new(-0.5, 0.5, z)];
    let mesh = Mesh { vertices: v.to_vec(), faces: vec![[0, 1, 2], [0, 2, 3]] };
    let face_uv = vec![0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0];
    (mesh, face_uv)
}

#[test]
fn texture_lod_matches_cpu_and_the_analytic_level() {
    let ctx = ctx();
    // Density 1024 texels per metre, f = 64 px: at 1 m a pixel covers 16
    // texels (level 4), at 2 m 32 (level 5).
    let pin = Pinhole::from_fov(128, 128, std::f64::consts::FRAC_PI_2);
    for (z, want) in [(1.0f32, 4.0f32), (2.0, 5.0), (0.01, 0.0)] {
        let (mesh, face_uv) = wall(z);
        let fp = lod::face_footprints(&mesh, &face_uv, 1024, 1024).unwrap();
        assert!((fp[0][3] - 1024.0 * 1024.0).abs() < 1.0, "{:?}", fp[0]);
        let bvh = raster::mesh_bvh(&mesh).unwrap();
        let gm = GpuMesh::upload(&ctx, &bvh).unwrap();
        let lens = Lens::Pinhole(pin);
        let frags = gm.rasterize(&ctx, &Pose::IDENTITY, &lens).unwrap().frags;
        let g = lod::gpu(&ctx, &frags, &fp, &Pose::IDENTITY, &lens).unwrap();
        let c = lod::cpu(&frags, &fp, &Pose::IDENTITY, &lens).unwrap();
        for (i, (a, b)) in g.iter().zip(&c).enumerate() {
            assert!((a - b).abs() <= 1e-4, "wall at {z} m, pixel {i}: {a} vs {b}");
        }
        let centre = 64 * 128 + 64;
        assert!((g[centre] - want).abs() < 0.01, "wall at {z} m: level {} at the centre, want {want}", g[centre]);
    }
    // An ERP view from inside a tilted room, the seam and the poles
    // included, and a pixel that sees nothing or a face past the table.
    let (mesh, face_uv) = wall(1.5);
    let fp = lod::face_footprints(&mesh, &face_uv, 300, 200).unwrap();
    let gm = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh).unwrap()).unwrap();
    let pose = Pose::from_center(glam::DMat3::from_euler(glam::EulerRot::YXZ, 0.4, 0.2, 0.1), glam::DVec3::new(0.1, 0.0, 0.2));
    let lens = Lens::Erp { width: 150 };
    let mut frags = gm.rasterize(&ctx, &pose, &lens).unwrap().frags;
    assert!(frags.iter().any(|f| f.hit()) && frags.iter().any(|f| !f.hit()));
    frags[0] = Fragment { face: 7, b1: 0.2, b2: 0.2, t: 1.0 };
    let g = lod::gpu(&ctx, &frags, &fp, &pose, &lens).unwrap();
    let c = lod::cpu(&frags, &fp, &pose, &lens).unwrap();
    for (i, (a, b)) in g.iter().zip(&c).enumerate() {
        assert!((a - b).abs() <= 1e-4, "ERP pixel {i}: {a} vs {b}");
    }
    assert_eq!(g[0], 0.0, "a face past the footprints gets level 0");
    assert!(frags.iter().zip(&g).all(|(f, &l)| f.face != NO_FACE || l == 0.0));
    assert!(lod::gpu(&ctx, &frags[1..], &fp, &pose, &lens).is_err(), "fragments that do not fill the view must be refused");
}

#[test]
fn trilinear_sample_and_backward_match_cpu_and_finite_differences() {
    let ctx = ctx();
    let mut r = rng(9);
    let faces = 30;
    let chain = MipChain::new(19, 13, 3, 4);
    let n = 2001;
    let frags: Vec<Fragment> = (0..n)
        .map(|_| {
            if r.random_bool(0.1) {
                return Fragment::EMPTY;
            }
            let b1: f32 = r.random_range(0.0..1.0);
            let b2: f32 = r.random_range(0.0..1.0 - b1);
            Fragment { face: r.random_range(0..faces), b1, b2, t: 1.0 }
        })
        .collect();
    let face_uv: Vec<f32> = (0..6 * faces as usize).map(|_| r.random_range(-0.1f32..1.1)).collect();
    // Levels below 0, past the last, whole numbers, and not a number.
    let mut lod: Vec<f32> = (0..n).map(|_| r.random_range(-1.0..4.5)).collect();
    lod[1] = 2.0;
    lod[2] = f32::NAN;
    lod[3] = f32::INFINITY;
    lod[4] = 3.0;
    let mut data = random_level0(&chain, 10);
    data.resize(chain.values(), 0.0);
    mip::cpu_build(&chain, &mut data).unwrap();
    for stride in [3u32, 5] {
        let g = sample::gpu_forward_mip(&ctx, &frags, &face_uv, &chain, &data, &lod, stride).unwrap();
        let c = sample::cpu_forward_mip(&frags, &face_uv, &chain, &data, &lod, stride).unwrap();
        for (i, (a, b)) in g.iter().zip(&c).enumerate() {
            assert!((a - b).abs() <= 1e-5, "stride {stride} value {i}: {a} vs {b}");
        }
    }
    // Level 0 of a one-level chain is the bilinear lookup.
    let single = MipChain::new(19, 13, 3, 1);
    let tex = sample::Texture { width: 19, height: 13, channels: 3, data: data[..19 * 13 * 3].to_vec() };
    assert_eq!(
        sample::cpu_forward_mip(&frags, &face_uv, &single, &tex.data, &[], 3).unwrap(),
        sample::cpu_forward(&frags, &face_uv, &tex, 3).unwrap()
    );
    let d_out: Vec<f32> = (0..n * 3).map(|_| r.random_range(-1.0..1.0)).collect();
    let c = sample::cpu_backward_mip(&frags, &face_uv, &chain, &lod, &d_out, 3).unwrap();
    let abs: Vec<f32> = d_out.iter().map(|v| v.abs()).collect();
    let bound = sample::cpu_backward_mip(&frags, &face_uv, &chain, &lod, &abs, 3).unwrap();
    assert!(bound[chain.level(3).offset as usize * 3..].iter().any(|&b| b > 1.0), "the coarsest level got no gradient");
    for scatter in scatters(&ctx) {
        let g = sample::gpu_backward_mip(&ctx, &frags, &face_uv, &chain, &lod, &d_out, 3, scatter).unwrap();
        for i in 0..c.len() {
            assert!((g[i] - c[i]).abs() <= 1e-5 * bound[i] + 1e-7, "{scatter:?} value {i}: {} vs {}", g[i], c[i]);
        }
    }
    // The whole chain's gradient to level 0: the adjoint of the backward
    // scatter, against central differences of L(level 0) =
    // sum(d_out * lookup(build(level 0))).
    let mut d0 = c.clone();
    mip::cpu_adjoint(&chain, &mut d0).unwrap();
    let gpu_d0 = mip::gpu_adjoint(&ctx, &chain, &c).unwrap();
    let n0 = 19 * 13 * 3;
    let loss = |l0: &[f32]| -> f64 {
        let mut d = l0.to_vec();
        d.resize(chain.values(), 0.0);
        mip::cpu_build(&chain, &mut d).unwrap();
        let out = sample::cpu_forward_mip(&frags, &face_uv, &chain, &d, &lod, 3).unwrap();
        out.iter().zip(&d_out).map(|(a, b)| *a as f64 * *b as f64).sum()
    };
    let eps = 1e-2;
    for k in (0..n0).step_by(7) {
        let (mut plus, mut minus) = (data[..n0].to_vec(), data[..n0].to_vec());
        plus[k] += eps;
        minus[k] -= eps;
        let fd = (loss(&plus) - loss(&minus)) / (2.0 * eps as f64);
        assert!((fd - d0[k] as f64).abs() <= 1e-3 * fd.abs().max(1.0), "texel value {k}: finite difference {fd} vs {}", d0[k]);
        assert!((gpu_d0[k] - d0[k]).abs() <= 1e-4 * d0[k].abs().max(1.0), "texel value {k}: GPU adjoint {} vs {}", gpu_d0[k], d0[k]);
    }
    // Refusals: a level of detail per fragment is needed, and the data must fill the chain.
    assert!(sample::gpu_forward_mip(&ctx, &frags, &face_uv, &chain, &data, &lod[1..], 3).is_err());
    assert!(sample::gpu_forward_mip(&ctx, &frags, &face_uv, &chain, &data[1..], &lod, 3).is_err());
    assert!(sample::gpu_forward_mip(&ctx, &[], &face_uv, &chain, &data, &[], 3).unwrap().is_empty());
}
