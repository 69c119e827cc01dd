//! The texture optimisation's kernels against their CPU references
//! (src/texture/ssim.rs, photo.rs, specular.rs): ssim_blur, ssim_map,
//! photo_compose + photo_grad (the loss chain), view_dirs; the chain's
//! gradient against finite differences of the loss in f64; and the whole
//! optimisation on a small room, where it must bring a corrupted texture
//! back towards the truth; the pose gradient (pose_grad.rs) against its
//! reference and finite differences, and the optimisation pulling
//! misplaced panoramas back; the vertex gradient (vertex_grad.rs) against
//! its reference and finite differences, and the optimisation pulling a
//! dented wall back (mesh_refine.rs).
//!
//! Tolerances:
//! * ssim_blur: the same f32 taps in the same order, so within 1e-6 of the
//!   largest input (the shader may fuse a multiply-add).
//! * ssim_map: a quotient of products of values in [0, 1] and stabilisers
//!   of 1e-4: within 1e-4 relative of SSIM and of each coefficient's
//!   largest magnitude in the plane.
//! * the chain: the loss within 1e-5 relative; each gradient within 1e-3
//!   of the largest gradient (blurring sums of products of f32 rounding).
//! * finite differences: central, step 1e-3 in f64 on a loss with L1 kinks
//!   away from the pixels probed; within 2% of the derivative plus 1e-3 of
//!   the largest gradient.
//! * view_dirs: unit vectors from the same f32 arithmetic, within 1e-5.
//! * texture_pose_grad + texture_pose_sum: f32 sums in another order than
//!   the CPU's f64, within 1e-3 of the largest of the gradient's and of the
//!   metric's; the gradient against central differences (1e-5) of the
//!   moved rays' colours in f64, within 2% plus 1e-3 of the largest.
//! * texture_vertex_grad_fixed: per-pixel f32 adds from other arithmetic
//!   than the CPU's, summed exactly in fixed point on both sides: within
//!   1e-3 of the largest vertex's gradient; against central differences
//!   (1e-5 along each vertex's normal) of the colours of the fixed rays
//!   meeting the moved faces in f64, within 2% plus 1e-3 of the largest.

use glam::{DMat3, DVec3, Vec3};
use im360::raster::{pack_rgba8, PixelFormat, Raster};
use im360::scene::camera::{Pinhole, Pose};
use im360::scene::Mesh;
use im360::texture::atlas::{self, AtlasOptions};
use im360::texture::bake::BakeView;
use im360::texture::optimise::{self, Appearance, OptimiseOptions};
use im360::texture::photo::{self, LossWeights};
use im360::texture::raster::{self, Fragment, GpuMesh, Lens};
use im360::texture::sample::{self, Texture};
use im360::texture::{specular, ssim};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn ssim_blur_matches_cpu_on_both_axes() {
    let ctx = ctx();
    let mut r = rng(1);
    // 37 x 23 and 70 x 5 are no multiple of 64; 1 x 1 is all border; a
    // 3-wide image is narrower than the window. Groups of four planes.
    for (w, h, groups) in [(37u32, 23u32, 3u32), (70, 5, 2), (1, 1, 1), (3, 40, 4)] {
        let src: Vec<f32> = (0..(w * h * groups * 4) as usize).map(|_| r.random_range(-1.0..1.0)).collect();
        for axis in [0, 1] {
            let g = ssim::gpu_blur(&ctx, &src, w, h, groups, axis).unwrap();
            let c = ssim::cpu_blur(&src, w, h, groups, axis).unwrap();
            let tol = 1e-6 * max_abs(&src);
            for (i, (a, b)) in g.iter().zip(&c).enumerate() {
                assert!((a - b).abs() <= tol, "{w}x{h}x{groups} axis {axis} value {i}: {a} vs {b}");
            }
        }
    }
    // A constant image keeps its value inside and loses weight at the
    // border (zero padding), by exactly the taps that fall off.
    let one = vec![1.0f32; 30 * 20 * 4];
    let g = ssim::gpu_blur(&ctx, &one, 30, 20, 1, 0).unwrap();
    let wts = ssim::weights();
    assert!((g[ssim::at(2, 10 * 30 + 15, 600)] - 1.0).abs() < 1e-6);
    let edge: f32 = wts[ssim::RADIUS..].iter().sum();
    let e = g[ssim::at(3, 10 * 30, 600)];
    assert!((e - edge).abs() < 1e-6, "{e} vs {edge}");
    assert!((wts.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    assert!(ssim::gpu_blur(&ctx, &[], 0, 0, 3, 0).unwrap().is_empty());
    assert!(ssim::gpu_blur(&ctx, &one, 30, 20, 1, 2).is_err(), "axis 2 must be refused");
    assert!(ssim::gpu_blur(&ctx, &one, 31, 20, 1, 0).is_err(), "a size mismatch must be refused");
}

/// Random rendered and target planes as photo_compose lays them out, with
/// a random loss weight per pixel.
fn random_planes(n: usize, seed: u64) -> Vec<f32> {
    let mut r = rng(seed);
    let mut p = vec![0f32; ssim::packed_len(photo::PLANES, n)];
    for c in 0..3 {
        for i in 0..n {
            let (x, y): (f32, f32) = (r.random_range(0.0..1.0), r.random_range(0.0..1.0));
            for (j, v) in [x, y, x * x, y * y, x * y].into_iter().enumerate() {
                p[ssim::at(5 * c + j, i, n)] = v;
            }
        }
    }
    for i in 0..n {
        p[ssim::at(15, i, n)] = if r.random_bool(0.8) { 1.0 } else { 0.0 };
    }
    p
}

#[test]
fn ssim_map_matches_cpu() {
    let ctx = ctx();
    for (w, h, seed) in [(29u32, 17u32, 2u64), (1, 1, 3), (64, 2, 4)] {
        let n = (w * h) as usize;
        let planes = random_planes(n, seed);
        let stats = ssim::cpu_blur(&ssim::cpu_blur(&planes, w, h, 4, 0).unwrap(), w, h, 4, 1).unwrap();
        let scale = -0.2 / (3.0 * n as f32);
        let (gs, gc) = ssim::gpu_map(&ctx, &stats, &planes, n, scale).unwrap();
        let (cs, cc) = ssim::cpu_map(&stats, &planes, n, scale).unwrap();
        for (i, (a, b)) in gs.iter().zip(&cs).enumerate() {
            assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{w}x{h} SSIM {i}: {a} vs {b}");
            assert!(*b <= 1.0 + 1e-5 && *b >= -1.0 - 1e-5, "SSIM {b} out of [-1, 1]");
        }
        for k in 0..9 {
            let plane = |v: &[f32]| (0..n).map(|i| v[ssim::at(k, i, n)]).collect::<Vec<f32>>();
            let (g, c) = (plane(&gc), plane(&cc));
            let tol = 1e-4 * max_abs(&c) + 1e-12;
            for (i, (a, b)) in g.iter().zip(&c).enumerate() {
                assert!((a - b).abs() <= tol, "{w}x{h} coefficient plane {k} pixel {i}: {a} vs {b}");
            }
        }
        // Windows that do not count carry no gradient.
        for i in (0..n).filter(|&i| planes[ssim::at(15, i, n)] == 0.0) {
            assert!((0..9).all(|k| gc[ssim::at(k, i, n)] == 0.0), "pixel {i} does not count but has coefficients");
        }
    }
    assert!(ssim::gpu_map(&ctx, &[], &[], 0, 1.0).unwrap().0.is_empty());
}

/// A view of `w x h` pixels: fragments (some empty), a target (some
/// masked), and rendered diffuse and specular colours.
struct View {
    frags: Vec<Fragment>,
    target: Vec<u32>,
    diffuse: Vec<f32>,
    spec: Vec<f32>,
}

fn random_view(w: u32, h: u32, seed: u64) -> View {
    let mut r = rng(seed);
    let n = (w * h) as usize;
    let frags = (0..n).map(|_| if r.random_bool(0.1) { Fragment::EMPTY } else { Fragment { face: 0, b1: 0.2, b2: 0.3, t: 1.0 } }).collect();
    // A smooth target, so that SSIM's windows have structure to compare.
    let target = (0..n)
        .map(|i| {
            let (x, y) = ((i as u32 % w) as f32, (i as u32 / w) as f32);
            let a = if r.random_bool(0.08) { 0.0 } else { 1.0 };
            pack_rgba8([0.5 + 0.4 * (0.3 * x).sin(), 0.5 + 0.4 * (0.2 * y).cos(), 0.5 + 0.3 * (0.1 * (x + y)).sin(), a])
        })
        .collect();
    let diffuse = (0..3 * n).map(|_| r.random_range(0.05..0.95)).collect();
    let spec = (0..3 * n).map(|_| r.random_range(-0.05..0.05)).collect();
    View { frags, target, diffuse, spec }
}

#[test]
fn photo_loss_chain_matches_cpu_and_finite_differences() {
    let ctx = ctx();
    let w8 = LossWeights::default();
    for (w, h, seed, with_spec) in [(23u32, 19u32, 5u64, true), (40, 7, 6, false)] {
        let v = random_view(w, h, seed);
        let spec = with_spec.then_some(&v.spec[..]);
        let g = photo::gpu(&ctx, w, h, &v.frags, &v.target, &v.diffuse, spec, &w8).unwrap();
        let c = photo::cpu(w, h, &v.frags, &v.target, &v.diffuse, spec, &w8).unwrap();
        assert!((g.loss - c.loss).abs() <= 1e-5 * c.loss.abs(), "{w}x{h}: loss {} vs {}", g.loss, c.loss);
        let tol = 1e-3 * max_abs(&c.d_rgb);
        for (i, (a, b)) in g.d_rgb.iter().zip(&c.d_rgb).enumerate() {
            assert!((a - b).abs() <= tol, "{w}x{h} gradient {i}: {a} vs {b}");
        }
        // Pixels that do not count get no gradient.
        let valid: Vec<bool> = v.frags.iter().zip(&v.target).map(|(f, &t)| photo::counts(f, t)).collect();
        assert!(valid.iter().any(|&b| !b) && valid.iter().filter(|&&b| b).count() > (w * h / 2) as usize);
        for (i, _) in valid.iter().enumerate().filter(|(_, &b)| !b) {
            assert!(g.d_rgb[3 * i..3 * i + 3].iter().all(|&d| d == 0.0), "pixel {i} does not count");
        }
        // The loss itself in f64, and central differences of it.
        let x: Vec<f64> = (0..v.diffuse.len()).map(|k| v.diffuse[k] as f64 + spec.map_or(0.0, |s| s[k] as f64)).collect();
        let l0 = photo::loss_f64(w, h, &x, &v.target, &valid, &w8);
        assert!((l0 - c.loss).abs() <= 1e-4 * l0, "f64 loss {l0} vs the chain's {}", c.loss);
        let gmax = max_abs(&c.d_rgb) as f64;
        let eps = 1e-3;
        let mut probed = 0;
        for k in (0..x.len()).step_by(37) {
            let i = k / 3;
            let y = im360::raster::unpack_rgba8(v.target[i])[k % 3] as f64;
            if !valid[i] || (x[k] - y).abs() < 2.0 * eps {
                continue;
            }
            let (mut up, mut dn) = (x.clone(), x.clone());
            up[k] += eps;
            dn[k] -= eps;
            let fd =
                (photo::loss_f64(w, h, &up, &v.target, &valid, &w8) - photo::loss_f64(w, h, &dn, &v.target, &valid, &w8)) / (2.0 * eps);
            let an = c.d_rgb[k] as f64;
            assert!((fd - an).abs() <= 0.02 * fd.abs() + 1e-3 * gmax, "{w}x{h} value {k}: finite difference {fd} vs {an}");
            probed += 1;
        }
        assert!(probed > 20, "only {probed} values probed");
    }
    // SSIM alone (no L1) still has a gradient that finite differences
    // confirm: the L1 term cannot be carrying the check above.
    let v = random_view(16, 16, 7);
    let w_ssim = LossWeights { l1: 0.0, ssim: 1.0 };
    let c = photo::cpu(16, 16, &v.frags, &v.target, &v.diffuse, None, &w_ssim).unwrap();
    let valid: Vec<bool> = v.frags.iter().zip(&v.target).map(|(f, &t)| photo::counts(f, t)).collect();
    let x: Vec<f64> = v.diffuse.iter().map(|&d| d as f64).collect();
    let k = (0..x.len()).find(|&k| valid[k / 3] && c.d_rgb[k].abs() > 0.3 * max_abs(&c.d_rgb)).unwrap();
    let (mut up, mut dn) = (x.clone(), x.clone());
    up[k] += 1e-3;
    dn[k] -= 1e-3;
    let fd = (photo::loss_f64(16, 16, &up, &v.target, &valid, &w_ssim) - photo::loss_f64(16, 16, &dn, &v.target, &valid, &w_ssim)) / 2e-3;
    assert!((fd - c.d_rgb[k] as f64).abs() <= 0.02 * fd.abs(), "SSIM only: {fd} vs {}", c.d_rgb[k]);
    // A view where nothing counts has zero loss and gradient.
    let none = vec![Fragment::EMPTY; 64];
    let g = photo::gpu(&ctx, 8, 8, &none, &v.target[..64], &v.diffuse[..192], None, &w8).unwrap();
    assert_eq!(g.loss, 0.0);
    assert!(g.d_rgb.iter().all(|&d| d == 0.0));
    assert!(photo::gpu(&ctx, 8, 8, &none, &v.target[..63], &v.diffuse[..192], None, &w8).is_err());
}

#[test]
fn view_dirs_match_cpu_on_erp_and_pinhole_views() {
    let ctx = ctx();
    let pose = Pose::from_center(DMat3::from_euler(glam::EulerRot::YXZ, 0.7, 0.3, -0.2), DVec3::new(0.3, -0.1, 0.4));
    // An ERP view's rows reach both poles and its columns straddle the seam;
    // 50 x 25 and 13 x 11 are no multiple of 64.
    let lenses = [Lens::Erp { width: 50 }, Lens::Pinhole(Pinhole { width: 13, height: 11, fx: 9.0, fy: 8.0, cx: 6.1, cy: 5.3 })];
    for lens in lenses {
        for (stride, offset) in [(3u32, 0u32), (6, 3), (7, 2)] {
            let g = specular::gpu_view_dirs(&ctx, &pose, &lens, stride, offset).unwrap();
            let c = specular::cpu_view_dirs(&pose, &lens, stride, offset).unwrap();
            assert_eq!(g.len(), c.len());
            for (i, (a, b)) in g.iter().zip(&c).enumerate() {
                assert!((a - b).abs() <= 1e-5, "{lens:?} stride {stride} value {i}: {a} vs {b}");
            }
            let s = stride as usize;
            for px in g.chunks(s) {
                let d = Vec3::from_slice(&px[offset as usize..offset as usize + 3]);
                assert!((d.length() - 1.0).abs() < 1e-5);
                assert!(px.iter().enumerate().all(|(k, &v)| (offset as usize..offset as usize + 3).contains(&k) || v == 0.0));
            }
        }
    }
    // The top row of a panorama looks up (-y, the pole), whatever the column.
    let g = specular::gpu_view_dirs(&ctx, &Pose::IDENTITY, &Lens::Erp { width: 50 }, 3, 0).unwrap();
    assert!(g[1] < -0.99 && g[3 * 49 + 1] < -0.99);
    assert!(specular::gpu_view_dirs(&ctx, &pose, &lenses[0], 4, 2).is_err(), "a direction past the record must be refused");
}

/// A box room 4 x 2.6 x 5 m, seen from inside.
fn box_room() -> Mesh {
    let (lo, hi) = (Vec3::new(-2.0, -1.3, -2.5), Vec3::new(2.0, 1.3, 2.5));
    let c = |i: u32| {
        Vec3::new(if i & 1 == 0 { lo.x } else { hi.x }, if i & 2 == 0 { lo.y } else { hi.y }, if i & 4 == 0 { lo.z } else { hi.z })
    };
    let vertices: Vec<Vec3> = (0..8).map(c).collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    Mesh { vertices, faces: quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect() }
}

fn render_erp(ctx: &im360::gpu::GpuContext, gpu: &GpuMesh, face_uv: &[f32], tex: &Texture, pose: &Pose, width: u32) -> Raster {
    let view = gpu.rasterize(ctx, pose, &Lens::Erp { width }).unwrap();
    let rgb = sample::gpu_forward(ctx, &view.frags, face_uv, tex, 3).unwrap();
    let mut img = Raster::new(width, width / 2, PixelFormat::Rgba8);
    for (i, w) in img.words.iter_mut().enumerate() {
        *w = pack_rgba8([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2], 1.0]);
    }
    img
}

/// `tex` on `mesh` from `pose` with `k x k` rays per pixel, box-filtered.
fn box_filter_render(
    ctx: &im360::gpu::GpuContext,
    gpu: &GpuMesh,
    face_uv: &[f32],
    tex: &Texture,
    pose: &Pose,
    width: u32,
    k: u32,
) -> Raster {
    optimise::box_filter(&render_erp(ctx, gpu, face_uv, tex, pose, width * k), k)
}

fn mean_abs_err(a: &Raster, b: &Raster) -> f64 {
    let px = |w: u32| im360::raster::unpack_rgba8(w);
    let s: f64 = a.words.iter().zip(&b.words).map(|(&x, &y)| (0..3).map(|k| (px(x)[k] - px(y)[k]).abs() as f64).sum::<f64>()).sum();
    s / (3 * a.words.len()) as f64
}

#[test]
fn the_optimisation_brings_a_corrupted_texture_back() {
    let ctx = ctx();
    let mesh = box_room();
    let a = atlas::build(&mesh, &AtlasOptions { max_size: 128, gutter: 2, texel: None }).unwrap();
    let mut truth = Texture::new(a.width, a.height, 3);
    for y in 0..a.height {
        for x in 0..a.width {
            let (u, v) = (x as f32 * 0.4, y as f32 * 0.3);
            let i = 3 * (y * a.width + x) as usize;
            truth.data[i..i + 3].copy_from_slice(&[0.5 + 0.35 * u.sin(), 0.5 + 0.3 * (u + v).cos(), 0.4 + 0.2 * v.sin()]);
        }
    }
    let gpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh).unwrap()).unwrap();
    let fp = im360::texture::lod::face_footprints(&mesh, &a.face_uv, a.width, a.height).unwrap();
    let poses: Vec<Pose> = [(-0.6, 0.0, -0.8), (0.7, 0.2, 0.5), (0.0, -0.3, 1.2)]
        .iter()
        .enumerate()
        .map(|(k, &(x, y, z))| Pose::from_center(DMat3::from_rotation_y(0.9 * k as f64), DVec3::new(x, y, z)))
        .collect();
    let images: Vec<Raster> = poses.iter().map(|p| render_erp(&ctx, &gpu, &a.face_uv, &truth, p, 256)).collect();
    let views: Vec<BakeView> = poses.iter().zip(&images).map(|(p, img)| BakeView { pose: *p, image: img, masked: false }).collect();
    // The initial texture: the truth darkened and noisy.
    let mut r = rng(9);
    let mut init = truth.clone();
    init.data.iter_mut().for_each(|v| *v = 0.7 * *v + r.random_range(-0.1..0.1));
    let held_out = Pose::from_center(DMat3::from_rotation_y(2.0), DVec3::new(0.3, 0.1, -0.2));
    let want = render_erp(&ctx, &gpu, &a.face_uv, &truth, &held_out, 256);
    let before = mean_abs_err(&render_erp(&ctx, &gpu, &a.face_uv, &init, &held_out, 256), &want);
    for spec in [false, true] {
        let o = OptimiseOptions { iterations: 90, size: 48, lr: 2e-2, mlp_lr: 5e-3, specular: spec, log_every: 10, ..Default::default() };
        let optimise::Fitted { appearance: model, history, lod_histogram: lods, view_memory: mem, poses, .. } =
            optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &o, |_, _| {}).unwrap();
        assert_eq!(history.len(), 9);
        assert!(poses.is_none(), "no pose refinement was asked for");
        assert_eq!(lods.len(), o.mip_levels as usize, "a histogram bin per mip level");
        assert!(lods.iter().sum::<usize>() > 0);
        let (first, last) = (history[0].1, history[history.len() - 1].1);
        let img = model.render(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 256 }).unwrap();
        let after = mean_abs_err(&img, &want);
        // A panorama past the binding limit is rendered in bands of rows
        // (1, 7 and 40 of 75; 150 wide, no multiple of the tile): the same
        // image exactly. The widest per-pixel buffer is a fragment, or the
        // specular network's pre-activation gradients.
        let whole = model.render(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 150 }).unwrap();
        let per_pixel = model.specular.as_ref().map_or(16, |(_, cfg, _)| 4 * (cfg.hidden_total() + cfg.output_dim()) as u64).max(16);
        for rows in [1u64, 7, 40] {
            let banded =
                model.render_within(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 150 }, 150 * per_pixel * rows).unwrap();
            assert!(banded.words == whole.words, "specular {spec}: rendered in bands of {rows} rows, the image differs");
        }
        assert!(model.render_within(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 150 }, 150 * per_pixel - 1).is_err());
        assert!(after < 0.5 * before, "specular {spec}: held-out error {before:.4} -> {after:.4}, loss {first:.4} -> {last:.4}");
        assert!(model.specular.is_some() == spec);
        // The same seed gives the same model, bit for bit: the texel
        // gradients are fixed-point scatters. (With float atomics the
        // rounding followed the scheduler, and Adam's normalised step made
        // whole steps of it where K_s's gradient was near zero: up to 403
        // of 44544 texel values came out more than 1e-3 apart.)
        let again = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &o, |_, _| {}).unwrap().appearance;
        let differ = again.diffuse.data.iter().zip(&model.diffuse.data).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
        assert_eq!(differ, 0, "specular {spec}: two runs of one seed differ in {differ} of {} texel values", model.diffuse.data.len());
        assert!(
            again.specular.as_ref().map(|s| (&s.0, &s.2)) == model.specular.as_ref().map(|s| (&s.0, &s.2)),
            "specular {spec}: K_s or weights differ"
        );
        // Every view stays under the default budget. Under a budget of 4
        // views the others are dropped and made again as the schedule comes
        // to them: the same model, bit for bit, for more rasterisation.
        assert_eq!((mem.views, mem.capacity, mem.remade), (18, 18, 0), "three panoramas' cube faces, all kept");
        assert_eq!(mem.bytes_per_view, 48 * 48 * (16 + 4 + 4), "a fragment, a target texel and a level of detail a pixel");
        let tight = OptimiseOptions { view_budget: 4 * mem.bytes_per_view + 1, ..o.clone() };
        let streamed = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &tight, |_, _| {}).unwrap();
        // Five epochs of 18 views, 4 held: at least 14 made again in each,
        // at most one a step.
        assert_eq!(streamed.view_memory.capacity, 4);
        assert!((70..=90).contains(&streamed.view_memory.remade), "90 steps, 4 of 18 views held: {:?}", streamed.view_memory);
        assert!(streamed.appearance.diffuse.data == model.diffuse.data, "specular {spec}: streaming the views changed K_d");
        assert!(
            streamed.appearance.specular.as_ref().map(|s| (&s.0, &s.2)) == model.specular.as_ref().map(|s| (&s.0, &s.2)),
            "specular {spec}: streaming the views changed K_s or the weights"
        );
        assert_eq!(streamed.history, history, "specular {spec}: the losses differ when streamed");
    }
    // A batch of views per step (their gradients summed, the network's
    // through mlp_grad_reduce's accumulation): a third of the steps on
    // three views each do the same work as well.
    let o = OptimiseOptions { iterations: 30, batch: 3, size: 48, lr: 2e-2, mlp_lr: 5e-3, log_every: 10, ..Default::default() };
    let optimise::Fitted { appearance: model, history, .. } =
        optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &o, |_, _| {}).unwrap();
    assert_eq!(history.len(), 3);
    // Streamed with room for one batch only: the same model.
    let one_batch = OptimiseOptions { view_budget: 3 * 48 * 48 * 24, ..o.clone() };
    let streamed = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &one_batch, |_, _| {}).unwrap();
    assert_eq!(streamed.view_memory.capacity, 3);
    assert!(streamed.appearance.diffuse.data == model.diffuse.data && streamed.history == history, "batches of 3, 3 views held");
    let after = mean_abs_err(&model.render(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 256 }).unwrap(), &want);
    assert!(after < 0.5 * before, "batches of 3: held-out error {before:.4} -> {after:.4}");
    // The true texture rendered with 2 x 2 rays per pixel, box-filtered:
    // its fine pattern and the room's corners (where charts meet) alias
    // less, so it is nearer a reference of 4 x 4 rays than one ray is; and
    // 2 x 2 is that reference's own filter at half its rays.
    let exact = Appearance { diffuse: truth.clone(), specular: None, mip_levels: 1 };
    let lens = Lens::Erp { width: 256 };
    let fine = box_filter_render(&ctx, &gpu, &a.face_uv, &truth, &held_out, 256, 4);
    let one = mean_abs_err(&exact.render_supersampled(&ctx, &gpu, &a.face_uv, &fp, &held_out, &lens, 1).unwrap(), &fine);
    let two = mean_abs_err(&exact.render_supersampled(&ctx, &gpu, &a.face_uv, &fp, &held_out, &lens, 2).unwrap(), &fine);
    eprintln!("against 4 x 4 rays: one ray {one:.5}, 2 x 2 {two:.5}");
    assert!(two < 0.7 * one, "2 x 2 rays per pixel: error {two:.5} against {one:.5} with one");
    assert_eq!(exact.render_supersampled(&ctx, &gpu, &a.face_uv, &fp, &held_out, &lens, 2).unwrap().width, 256);
    // Trained on the panoramas' own rows (bands of 8 of their 128 rows, as
    // 48 x 48 asks for about 9) rather than on resampled cube faces.
    assert_eq!(optimise::band_rows(256, 128, 48), 8);
    assert_eq!(optimise::band_rows(1024, 512, 256), 64);
    assert_eq!(optimise::band_rows(1000, 500, 256), 50, "the largest divisor of the height under 65");
    let o = OptimiseOptions { iterations: 30, batch: 4, erp_views: true, size: 48, lr: 2e-2, log_every: 10, ..Default::default() };
    let model = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &o, |_, _| {}).unwrap().appearance;
    let after = mean_abs_err(&model.render(&ctx, &gpu, &a.face_uv, &fp, &held_out, &Lens::Erp { width: 256 }).unwrap(), &want);
    assert!(after < 0.5 * before, "panorama bands: held-out error {before:.4} -> {after:.4}");
    // A budget that cannot hold one batch of views is refused.
    let small = OptimiseOptions { iterations: 5, batch: 3, size: 48, view_budget: 2 * 48 * 48 * 24, ..Default::default() };
    let e = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &small, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("--view-budget-mb") && e.contains("holds 2 training views"), "{e}");
    let bad = OptimiseOptions { batch: 0, ..Default::default() };
    let e = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &bad, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("--batch"), "{e}");
    // Bad options are refused before any work.
    let bad = OptimiseOptions { lr: -1.0, ..Default::default() };
    let e = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &bad, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("--lr"), "{e}");
    // Panoramas masked whole: no pixel counts.
    let hidden: Vec<Raster> =
        images.iter().map(|img| Raster { words: img.words.iter().map(|w| w & 0x00ff_ffff).collect(), ..img.clone() }).collect();
    let blind: Vec<BakeView> = poses.iter().zip(&hidden).map(|(p, img)| BakeView { pose: *p, image: img, masked: true }).collect();
    let o = OptimiseOptions { iterations: 5, size: 16, ..Default::default() };
    let e = optimise::optimise(&ctx, &gpu, &a.face_uv, &fp, &init, &blind, &o, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("no training view"), "{e}");
}

/// A smooth RGB pattern on a `w x h` texture: its lookups have a gradient
/// everywhere, and no two channels the same.
fn smooth_texture(w: u32, h: u32) -> Texture {
    let mut t = Texture::new(w, h, 3);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 * 0.4, y as f32 * 0.3);
            let i = 3 * (y * w + x) as usize;
            t.data[i..i + 3].copy_from_slice(&[0.5 + 0.35 * u.sin(), 0.5 + 0.3 * (u + v).cos(), 0.4 + 0.2 * v.sin()]);
        }
    }
    t
}

/// The gradient tests' scene: `mesh` with its atlas (every uv shifted by
/// `shift` texels), a smooth texture's 3-level chain, the faces' corners,
/// and two views from one pose: a panorama (its seam and poles) and a
/// 37 x 23 pinhole view, no multiple of the workgroup. Each view has its
/// fragments, levels of detail, loss planes of a random render and target
/// (seed `seeds[0]`) and colour gradients in [-1, 1] (seed `seeds[1]`),
/// divided by the pixels where `per_pixel` is 0.
struct GradScene {
    face_uv: Vec<f32>,
    texels: Vec<f32>,
    chain: im360::texture::mip::MipChain,
    geo: Vec<f32>,
    pose: Pose,
    views: Vec<[Vec<f32>; 3]>,
    frags: Vec<Vec<Fragment>>,
}

impl GradScene {
    fn new(ctx: &im360::gpu::GpuContext, mesh: &Mesh, shift: [f32; 2], seeds: [u64; 2], per_pixel: f32) -> Self {
        use im360::texture::mip::{self, MipChain};
        let mut a = atlas::build(mesh, &AtlasOptions { max_size: 128, gutter: 2, texel: None }).unwrap();
        for (k, uv) in a.face_uv.iter_mut().enumerate() {
            *uv += shift[k % 2] / [a.width, a.height][k % 2] as f32;
        }
        let chain = MipChain::new(a.width, a.height, 3, 3);
        let mut texels = smooth_texture(a.width, a.height).data;
        texels.resize(chain.values(), 0.0);
        mip::cpu_build(&chain, &mut texels).unwrap();
        let fp = im360::texture::lod::face_footprints(mesh, &a.face_uv, a.width, a.height).unwrap();
        let gpu_mesh = GpuMesh::upload(ctx, &raster::mesh_bvh(mesh).unwrap()).unwrap();
        let pose = Pose::from_center(DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(0.2), DVec3::new(0.3, 0.2, -0.4));
        let lenses = [Lens::Erp { width: 96 }, Lens::Pinhole(Pinhole::from_fov(37, 23, 1.4))];
        let (mut views, mut frags) = (Vec::new(), Vec::new());
        for (li, lens) in lenses.iter().enumerate() {
            let f = gpu_mesh.rasterize(ctx, &pose, lens).unwrap().frags;
            let n = f.len();
            let lod = im360::texture::lod::gpu(ctx, &f, &fp, &pose, lens).unwrap();
            let view = random_view(n as u32, 1, seeds[0] + li as u64);
            let planes = photo::cpu_compose(&f, &view.target, &view.diffuse, None).unwrap();
            let mut r = rng(seeds[1] + li as u64);
            let scale = if per_pixel == 0.0 { 1.0 / n as f32 } else { per_pixel };
            let d_rgb: Vec<f32> = (0..3 * n).map(|_| scale * r.random_range(-1.0..1.0)).collect();
            views.push([lod, planes, d_rgb]);
            frags.push(f);
        }
        let geo = im360::texture::pose_grad::face_vertices(mesh).unwrap();
        Self { face_uv: a.face_uv, texels, chain, geo, pose, views, frags }
    }

    fn inputs(&self, k: usize) -> im360::texture::pose_grad::ViewInputs<'_> {
        let [lod, planes, d_rgb] = &self.views[k];
        im360::texture::pose_grad::ViewInputs {
            frags: &self.frags[k],
            face_uv: &self.face_uv,
            face_verts: &self.geo,
            texels: &self.texels,
            chain: self.chain,
            lod,
            d_rgb,
            planes,
        }
    }
}

#[test]
fn pose_gradient_matches_cpu_and_finite_differences() {
    use im360::texture::pose_grad::{self, SumOptions, ViewInputs};
    let ctx = ctx();
    let scene = GradScene::new(&ctx, &box_room(), [0.0, 0.0], [30, 40], 1.0);
    let (a, geo, texels, chain, pose) = (&scene.face_uv, &scene.geo, &scene.texels, scene.chain, scene.pose);
    for li in 0..scene.views.len() {
        let v = scene.inputs(li);
        let n = v.frags.len();
        let d_rgb = v.d_rgb;
        for bias in [0.0f32, 1.0] {
            let o = SumOptions { center: pose.center().as_vec3(), lod_bias: bias, l1_scale: 0.8 / (3 * n) as f32, floor: 0.02 };
            let c = pose_grad::cpu(&v, &o).unwrap();
            let g = pose_grad::gpu(&ctx, &v, &o).unwrap();
            // f32 sums in another order: within 1e-3 of the largest of each
            // part (the gradient, the metric).
            for (part, range) in [("gradient", 0..6), ("metric", 6..27)] {
                let big = c[range.clone()].iter().fold(0.0f64, |m, x| m.max(x.abs()));
                assert!(big > 0.0, "lens {li} bias {bias}: the {part} is zero");
                for k in range {
                    assert!((c[k] - g[k]).abs() <= 1e-3 * big, "lens {li} bias {bias} sum {k}: gpu {} vs cpu {}", g[k], c[k]);
                }
            }
            // The metric is a sum of outer products: positive semi-definite.
            let (_, h) = pose_grad::unpack(&c);
            assert!((0..6).all(|i| h[i][i] >= 0.0));
            // Central differences of sum d_rgb . colour, 1e-5 along each
            // generator, in f64: within 2% plus 1e-3 of the largest.
            let loss = |w: DVec3, t: DVec3| -> f64 {
                let moved = pose_grad::cpu_moved(&v, &o, w, t).unwrap();
                moved.iter().zip(d_rgb).map(|(m, d)| m * *d as f64).sum()
            };
            let big = c[..6].iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let eps = 1e-5;
            for (k, &want) in c[..6].iter().enumerate() {
                let e = DVec3::AXES[k % 3] * eps;
                let (plus, minus) =
                    if k < 3 { (loss(e, DVec3::ZERO), loss(-e, DVec3::ZERO)) } else { (loss(DVec3::ZERO, e), loss(DVec3::ZERO, -e)) };
                let fd = (plus - minus) / (2.0 * eps);
                assert!(
                    (fd - want).abs() <= 0.02 * fd.abs() + 1e-3 * big,
                    "lens {li} bias {bias} unknown {k}: analytic {want} vs finite differences {fd}"
                );
            }
        }
    }
    // No pixels: nothing to sum, on either side.
    let empty = ViewInputs { frags: &[], face_uv: a, face_verts: geo, texels, chain, lod: &[], d_rgb: &[], planes: &[] };
    let o = SumOptions { center: Vec3::ZERO, lod_bias: 0.0, l1_scale: 1.0, floor: 0.02 };
    assert_eq!(pose_grad::gpu(&ctx, &empty, &o).unwrap(), [0.0; pose_grad::SUMS]);
    assert_eq!(pose_grad::cpu(&empty, &o).unwrap(), [0.0; pose_grad::SUMS]);
    // A fragment past the faces is refused.
    let bad = [Fragment { face: 99, b1: 0.1, b2: 0.1, t: 1.0 }];
    let planes = vec![0.0; ssim::packed_len(photo::PLANES, 1)];
    let v = ViewInputs { frags: &bad, face_uv: a, face_verts: geo, texels, chain, lod: &[0.0], d_rgb: &[0.0; 3], planes: &planes };
    assert!(pose_grad::gpu(&ctx, &v, &o).unwrap_err().to_string().contains("face 99"));
}

/// `box_room` with each wall cut into `n` x `n` quads: vertices inside
/// the walls, whose normals are the walls'.
fn fine_box_room(n: u32) -> Mesh {
    let coarse = box_room();
    let mut tris = Vec::new();
    for q in coarse.faces.chunks(2) {
        let [a, b, c] = q[0].map(|i| coarse.vertices[i as usize]);
        let d = coarse.vertices[q[1][2] as usize];
        let at = |i: u32, j: u32| {
            let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
            a + (b - a) * u + (d - a) * v + (c - b - d + a) * u * v
        };
        for i in 0..n {
            for j in 0..n {
                let (p, q, r, s) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                tris.extend([[p, q, r], [p, r, s]]);
            }
        }
    }
    Mesh::from_triangles(tris)
}

#[test]
fn vertex_gradient_matches_cpu_and_finite_differences() {
    use im360::texture::pose_grad::ViewInputs;
    use im360::texture::vertex_grad::{self, GradOptions, MeshInputs};
    let ctx = ctx();
    let mesh = fine_box_room(3);
    assert_eq!(mesh.vertices.len(), 56);
    // The charts' corners sit on texel centres, where the bilinear lookup
    // has kinks that finite differences straddle: shifted off them.
    let scene = GradScene::new(&ctx, &mesh, [0.31, 0.17], [50, 60], 0.0);
    let (a, geo, texels, chain, pose) = (&scene.face_uv, &scene.geo, &scene.texels, scene.chain, scene.pose);
    let mi = MeshInputs::new(&mesh).unwrap();
    for li in 0..scene.views.len() {
        let v = scene.inputs(li);
        let n = v.frags.len();
        let d_rgb = v.d_rgb;
        for bias in [0.0f32, 1.0] {
            let o = GradOptions { center: pose.center().as_vec3(), lod_bias: bias, scale: n as f32 };
            let c = vertex_grad::cpu(&v, &mi, &o).unwrap();
            let g = vertex_grad::gpu(&ctx, &v, &mi, &o).unwrap();
            assert_eq!(g, vertex_grad::gpu(&ctx, &v, &mi, &o).unwrap(), "lens {li}: two runs differ");
            let big = c.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(big > 0.0, "lens {li} bias {bias}: the gradient is zero");
            let moving = c.iter().filter(|x| x.abs() > 1e-3 * big).count();
            assert!(moving >= 10, "lens {li} bias {bias}: only {moving} vertices have a gradient");
            for (k, (x, y)) in g.iter().zip(&c).enumerate() {
                assert!((x - y).abs() <= 1e-3 * big, "lens {li} bias {bias} vertex {k}: gpu {x} vs cpu {y}");
            }
            let loss = |off: &[f64]| -> f64 {
                let moved = vertex_grad::cpu_moved(&v, &mi, &o, off).unwrap();
                moved.iter().zip(d_rgb).map(|(m, d)| m * *d as f64).sum()
            };
            let eps = 1e-5;
            for (k, &want) in c.iter().enumerate() {
                let mut off = vec![0.0; mesh.vertices.len()];
                off[k] = eps;
                let plus = loss(&off);
                off[k] = -eps;
                let fd = (plus - loss(&off)) / (2.0 * eps);
                assert!(
                    (fd - want as f64).abs() <= 0.02 * fd.abs() + 1e-3 * big as f64,
                    "lens {li} bias {bias} vertex {k}: analytic {want} vs finite differences {fd}"
                );
            }
        }
    }
    // No pixels; a fragment past the faces; a face past the vertices.
    let empty = ViewInputs { frags: &[], face_uv: a, face_verts: geo, texels, chain, lod: &[], d_rgb: &[], planes: &[] };
    let o = GradOptions { center: Vec3::ZERO, lod_bias: 0.0, scale: 1.0 };
    assert_eq!(vertex_grad::gpu(&ctx, &empty, &mi, &o).unwrap(), vec![0.0; 56]);
    assert_eq!(vertex_grad::cpu(&empty, &mi, &o).unwrap(), vec![0.0; 56]);
    let bad = [Fragment { face: 999, b1: 0.1, b2: 0.1, t: 1.0 }];
    let planes = vec![0.0; ssim::packed_len(photo::PLANES, 1)];
    let v = ViewInputs { frags: &bad, face_uv: a, face_verts: geo, texels, chain, lod: &[0.0], d_rgb: &[0.0; 3], planes: &planes };
    assert!(vertex_grad::gpu(&ctx, &v, &mi, &o).unwrap_err().to_string().contains("face 999"));
    let mut short = mi.clone();
    short.normals.truncate(3 * 50);
    assert!(vertex_grad::gpu(&ctx, &empty, &short, &o).unwrap_err().to_string().contains("vertex 5"));
}

/// The angle between two poses' rotations, degrees, and the distance
/// between their centres.
fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    let m = a.rotation * b.rotation.transpose();
    let cos = ((m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    (cos.acos().to_degrees(), (a.center() - b.center()).length())
}

#[test]
fn the_texture_pulls_misplaced_panoramas_back() {
    use im360::texture::optimise::PoseRefine;
    use im360::texture::pose_grad;
    let ctx = ctx();
    let mesh = box_room();
    let a = atlas::build(&mesh, &AtlasOptions { max_size: 128, gutter: 2, texel: None }).unwrap();
    let truth = smooth_texture(a.width, a.height);
    let gpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh).unwrap()).unwrap();
    let fp = im360::texture::lod::face_footprints(&mesh, &a.face_uv, a.width, a.height).unwrap();
    let geo = pose_grad::face_vertices(&mesh).unwrap();
    let poses: Vec<Pose> = [(-0.6, 0.0, -0.8), (0.7, 0.2, 0.5), (0.0, -0.3, 1.2)]
        .iter()
        .enumerate()
        .map(|(k, &(x, y, z))| Pose::from_center(DMat3::from_rotation_y(0.9 * k as f64), DVec3::new(x, y, z)))
        .collect();
    let images: Vec<Raster> = poses.iter().map(|p| render_erp(&ctx, &gpu, &a.face_uv, &truth, p, 512)).collect();
    // The second and third panoramas off by half a degree and a few
    // centimetres, as an SfM model's are; the first exact.
    let off = |p: &Pose, axis: DVec3, deg: f64, shift: DVec3| {
        let turn = DMat3::from_axis_angle(axis.normalize(), deg.to_radians());
        Pose::from_center(p.rotation * turn.transpose(), p.center() + shift)
    };
    let given = [
        poses[0],
        off(&poses[1], DVec3::new(0.3, 1.0, -0.2), 0.6, DVec3::new(0.03, -0.01, 0.02)),
        off(&poses[2], DVec3::new(-1.0, 0.2, 0.5), 0.5, DVec3::new(-0.02, 0.02, 0.0)),
    ];
    let views: Vec<BakeView> = given.iter().zip(&images).map(|(p, img)| BakeView { pose: *p, image: img, masked: false }).collect();
    let o = OptimiseOptions { iterations: 144, size: 96, lr: 1e-2, specular: false, log_every: 48, ..Default::default() };
    let refine = PoseRefine { until: 0.75, ..Default::default() };
    let fit_with = |r: optimise::Refine| optimise::optimise_posed(&ctx, &gpu, &a.face_uv, &fp, &truth, &views, &o, r, |_, _| {});
    let fit = fit_with(optimise::Refine { poses: Some((&geo, refine)), mesh: None }).unwrap();
    let refined = fit.poses.clone().expect("refined poses");
    assert_eq!(refined.len(), 3);
    for k in 1..3 {
        let (before, after) = (pose_error(&given[k], &poses[k]), pose_error(&refined[k], &poses[k]));
        eprintln!("panorama {k}: {:.3} deg, {:.4} m -> {:.3} deg, {:.4} m", before.0, before.1, after.0, after.1);
        assert!(after.0 < 0.35 * before.0, "panorama {k}: turned {:.3} -> {:.3} degrees from the truth", before.0, after.0);
        assert!(after.1 < 0.3 * before.1, "panorama {k}: {:.4} -> {:.4} m from the truth", before.1, after.1);
    }
    // The exact one moves too (the others pull the texture, which pulls
    // it), but by less than a fifth of a training pixel (0.94 degrees).
    let (t0, c0) = pose_error(&refined[0], &poses[0]);
    assert!(t0 < 0.2 && c0 < 0.01, "the exact panorama moved {t0:.3} degrees, {c0:.4} m");
    // The same inputs give the same poses and texture, bit for bit.
    let again = fit_with(optimise::Refine { poses: Some((&geo, refine)), mesh: None }).unwrap();
    assert!(again.poses == fit.poses && again.appearance.diffuse.data == fit.appearance.diffuse.data);
    // Out-of-range options and a mismatched mesh are refused.
    let bad = PoseRefine { until: 0.0, ..refine };
    let e = fit_with(optimise::Refine { poses: Some((&geo, bad)), mesh: None }).unwrap_err();
    assert!(e.to_string().contains("out of range"), "{e}");
    let e = fit_with(optimise::Refine { poses: Some((&geo[9..], refine)), mesh: None }).unwrap_err();
    assert!(e.to_string().contains("face values"), "{e}");
}

#[test]
fn the_texture_pulls_a_dented_wall_back() {
    use im360::texture::mesh_refine::MeshRefine;
    let ctx = ctx();
    let truth = fine_box_room(8);
    // The +x wall's inside pushed 5 cm into the room; its rim stays.
    let dent = |p: Vec3| p.x == 2.0 && p.y.abs() < 1.29 && p.z.abs() < 2.49;
    let dented: Vec<usize> = (0..truth.vertices.len()).filter(|&i| dent(truth.vertices[i])).collect();
    assert_eq!(dented.len(), 49);
    let mut given = truth.clone();
    for &i in &dented {
        given.vertices[i].x -= 0.05;
    }
    let ta = atlas::build(&truth, &AtlasOptions { max_size: 512, gutter: 2, texel: None }).unwrap();
    let tex = smooth_texture(ta.width, ta.height);
    let tgpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&truth).unwrap()).unwrap();
    let poses: Vec<Pose> = [(-0.6, 0.0, -0.8), (0.7, 0.2, 0.5), (0.0, -0.3, 1.2), (0.9, 0.1, -1.0)]
        .iter()
        .enumerate()
        .map(|(k, &(x, y, z))| Pose::from_center(DMat3::from_rotation_y(0.9 * k as f64), DVec3::new(x, y, z)))
        .collect();
    let images: Vec<Raster> = poses.iter().map(|p| render_erp(&ctx, &tgpu, &ta.face_uv, &tex, p, 1024)).collect();
    let views: Vec<BakeView> = poses.iter().zip(&images).map(|(p, img)| BakeView { pose: *p, image: img, masked: false }).collect();
    let a = atlas::build(&given, &AtlasOptions { max_size: 512, gutter: 2, texel: None }).unwrap();
    let mut init = Texture::new(a.width, a.height, 3);
    init.data.iter_mut().for_each(|v| *v = 0.5);
    let gpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&given).unwrap()).unwrap();
    let fp = im360::texture::lod::face_footprints(&given, &a.face_uv, a.width, a.height).unwrap();
    let o = OptimiseOptions { iterations: 240, size: 128, lr: 2e-2, specular: false, log_every: 40, ..Default::default() };
    // Steps are in mean edge lengths, and this mesh's edges are 56 cm
    // (a marching-cubes mesh's are a few): a smaller step than the default.
    let refine = MeshRefine { lr: 0.05, every: 10, ..Default::default() };
    let fit_with = |r: optimise::Refine| optimise::optimise_posed(&ctx, &gpu, &a.face_uv, &fp, &init, &views, &o, r, |_, _| {});
    let fit = fit_with(optimise::Refine { poses: None, mesh: Some((&given, refine)) }).unwrap();
    let (moved, motion) = fit.mesh.clone().expect("the refined mesh");
    let err = |m: &Mesh| -> f64 { dented.iter().map(|&i| (m.vertices[i].x - 2.0).abs() as f64).sum::<f64>() / dented.len() as f64 };
    let others = |m: &Mesh| -> f32 {
        (0..m.vertices.len()).filter(|i| !dented.contains(i)).map(|i| m.vertices[i].distance(truth.vertices[i])).fold(0.0, f32::max)
    };
    eprintln!("dent {:.4} -> {:.4} m; the rest moved up to {:.4} m; {motion:?}", err(&given), err(&moved), others(&moved));
    assert!(motion.steps > 5, "{motion:?}");
    assert!(err(&moved) < 0.4 * err(&given), "the dent: {:.4} -> {:.4} m", err(&given), err(&moved));
    // The true walls stay within a few centimetres (the box's edges, whose
    // normals are diagonal, move most), and mostly far less.
    let mut rest: Vec<f32> =
        (0..moved.vertices.len()).filter(|i| !dented.contains(i)).map(|i| moved.vertices[i].distance(truth.vertices[i])).collect();
    rest.sort_by(f32::total_cmp);
    assert!(
        others(&moved) < 0.04 && rest[rest.len() / 2] < 0.01,
        "the true walls moved up to {:.4} m, median {:.4}",
        others(&moved),
        rest[rest.len() / 2]
    );
    // The same inputs give the same mesh, bit for bit.
    let again = fit_with(optimise::Refine { poses: None, mesh: Some((&given, refine)) }).unwrap();
    assert_eq!(again.mesh.expect("refined").0.vertices, moved.vertices);
    // Out-of-range options and a mesh of other faces are refused.
    let bad = MeshRefine { from: 0.7, ..refine };
    let e = fit_with(optimise::Refine { poses: None, mesh: Some((&given, bad)) }).unwrap_err();
    assert!(e.to_string().contains("out of range"), "{e}");
    let e = fit_with(optimise::Refine { poses: None, mesh: Some((&box_room(), refine)) }).unwrap_err();
    assert!(e.to_string().contains("faces for"), "{e}");
}
