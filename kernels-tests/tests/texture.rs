//! The texture stage's differentiable rasteriser against its CPU references
//! (src/texture/raster.rs, src/texture/sample.rs): raster_mesh (face,
//! barycentrics and distance per pixel, ERP and pinhole views),
//! texture_sample (bilinear lookup) and texture_sample_backward with all three
//! scatters, plus finite differences of the CPU forward pass; texture_bake
//! (atlas texels from panoramas), and a round trip: a texture rendered into
//! a panorama by raster_mesh and texture_sample, then baked back;
//! face_view_score (the view selection's data term).
//!
//! Tolerances:
//! * raster_mesh: a ray that grazes a shared edge may pick either face on
//!   one ulp, so at least 99.5% of pixels must see the same face; where they
//!   do, barycentrics agree within 1e-4 and distances within 1e-5 relative.
//!   Independently, the hit rebuilt from the barycentrics lies within 1 mm
//!   of the camera's f64 ray at the distance.
//! * texture_sample: same f32 operations, so within 1e-5 absolute on texels
//!   in [0, 1].
//! * backward: float atomics add in any order, so each texel's gradient agrees
//!   with the CPU's within 1e-5 of the sum of its absolute contributions.
//!   The lookup is linear in the texels, so central differences agree
//!   within 1e-3 relative.
//!   The fixed-point scatter gives the same bits with the fragments reversed.
//! * texture_bake: the GPU projects in f32 and the CPU in f64, so a texel's
//!   sample moves by ~1e-4 px; on white-noise panoramas 99% of texels agree
//!   within 1/255 per channel, and every one within 0.1 (or a grazing
//!   shadow ray may decide differently: also within the 1%).
//! * face_view_score: integer luminance and fixed-point sums, so only the
//!   shader's sqrt and cos can differ: each face's score within one unit
//!   per pixel that sees it.
//! * round trip: a smooth texture (16-texel period) resampled twice and
//!   quantised to 8 bits; median error under 0.01 and 95% under 0.03.

use glam::{DVec3, Vec3};
use im360::gpu::Scatter;
use im360::raster::{PixelFormat, Raster};
use im360::scene::camera::{Erp, Pinhole, Pose};
use im360::scene::Mesh;
use im360::texture::atlas::{self, AtlasOptions};
use im360::texture::bake::{self, BakeView, GpuBaker, NO_VIEW};
use im360::texture::raster::{self, Fragment, GpuMesh, Lens, NO_FACE};
use im360::texture::sample::{self, Texture};
use im360::texture::score;
use kernels_tests::{ctx, fixed_scatters, noise, rng, scatters, with_blob_mask};
use rand::Rng;

/// A closed box room seen from inside, with random triangles floating in it.
fn room(seed: u64) -> Mesh {
    let (lo, hi) = (Vec3::new(-2.0, -1.2, -3.0), Vec3::new(2.5, 1.3, 2.8));
    let c = |i: u32| {
        Vec3::new(if i & 1 == 0 { lo.x } else { hi.x }, if i & 2 == 0 { lo.y } else { hi.y }, if i & 4 == 0 { lo.z } else { hi.z })
    };
    let mut vertices: Vec<Vec3> = (0..8).map(c).collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let mut faces: Vec<[u32; 3]> = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    let mut r = rng(seed);
    for _ in 0..40 {
        let a = Vec3::new(r.random_range(-1.5..2.0), r.random_range(-1.0..1.0), r.random_range(-2.5..2.3));
        let n = vertices.len() as u32;
        vertices.push(a);
        for _ in 0..2 {
            vertices.push(a + Vec3::new(r.random_range(-0.6..0.6), r.random_range(-0.6..0.6), r.random_range(-0.6..0.6)));
        }
        faces.push([n, n + 1, n + 2]);
    }
    Mesh { vertices, faces }
}

fn compare_fragments(what: &str, g: &[Fragment], c: &[Fragment]) {
    assert_eq!(g.len(), c.len(), "{what}");
    let same = g.iter().zip(c).filter(|(a, b)| a.face == b.face).count();
    assert!(same as f64 >= 0.995 * g.len() as f64, "{what}: same face on {same}/{}", g.len());
    for (i, (a, b)) in g.iter().zip(c).enumerate().filter(|(_, (a, b))| a.face == b.face && a.hit()) {
        assert!((a.b1 - b.b1).abs() < 1e-4 && (a.b2 - b.b2).abs() < 1e-4, "{what} pixel {i}: {a:?} vs {b:?}");
        assert!((a.t - b.t).abs() <= 1e-5 * b.t.abs().max(1.0), "{what} pixel {i}: {a:?} vs {b:?}");
    }
}

/// The hit the barycentrics name, against the f64 ray of the pixel.
fn check_hits(what: &str, mesh: &Mesh, pose: &Pose, frags: &raster::Fragments, ray: impl Fn(u32, u32) -> DVec3) {
    let centre = pose.center();
    for (i, f) in frags.frags.iter().enumerate() {
        assert!(f.hit(), "{what}: pixel {i} sees nothing inside a closed room");
        assert!(f.b1 >= -1e-5 && f.b2 >= -1e-5 && f.b1 + f.b2 <= 1.0 + 1e-5, "{what} pixel {i}: {f:?}");
        let v = mesh.faces[f.face as usize].map(|k| mesh.vertices[k as usize].as_dvec3());
        let p = (1.0 - f.b1 as f64 - f.b2 as f64) * v[0] + f.b1 as f64 * v[1] + f.b2 as f64 * v[2];
        let (x, y) = (i as u32 % frags.width, i as u32 / frags.width);
        let d = pose.rotation.transpose() * ray(x, y).normalize();
        let q = centre + f.t as f64 * d;
        assert!((p - q).length() < 1e-3, "{what} pixel ({x}, {y}): barycentric point {p} against ray point {q}");
    }
}

#[test]
fn raster_mesh_matches_cpu_on_erp_and_pinhole_views() {
    let ctx = ctx();
    let mesh = room(1);
    let bvh = raster::mesh_bvh(&mesh).unwrap();
    let gpu = GpuMesh::upload(&ctx, &bvh).unwrap();
    let tilted = Pose::from_center(glam::DMat3::from_euler(glam::EulerRot::YXZ, 0.7, 0.3, -0.2), DVec3::new(0.3, -0.1, 0.4));
    // 150 x 75 is no multiple of the 16 x 16 tile; its rows reach both poles
    // and its first and last columns straddle the seam.
    for (k, pose) in [Pose::IDENTITY, tilted].iter().enumerate() {
        let lens = Lens::Erp { width: 150 };
        let g = gpu.rasterize(&ctx, pose, &lens).unwrap();
        let c = raster::cpu(&bvh, pose, &lens).unwrap();
        compare_fragments(&format!("ERP view {k}"), &g.frags, &c.frags);
        let erp = Erp::new(150, 75);
        check_hits(&format!("ERP view {k}"), &mesh, pose, &g, |x, y| erp.pixel_center_bearing(x, y));
        let pin = Pinhole { width: 37, height: 29, fx: 20.0, fy: 22.0, cx: 18.3, cy: 14.1 };
        let lens = Lens::Pinhole(pin);
        let g = gpu.rasterize(&ctx, pose, &lens).unwrap();
        let c = raster::cpu(&bvh, pose, &lens).unwrap();
        compare_fragments(&format!("pinhole view {k}"), &g.frags, &c.frags);
        check_hits(&format!("pinhole view {k}"), &mesh, pose, &g, |x, y| pin.unproject(x as f64 + 0.5, y as f64 + 0.5));
        // The floating triangles are seen, not only the walls.
        let inner = g.frags.iter().filter(|f| f.face >= 12).count();
        assert!(inner > 0, "pinhole view {k} sees no floating triangle");
    }
}

#[test]
fn raster_mesh_of_an_empty_mesh_sees_nothing_and_bad_views_are_refused() {
    let ctx = ctx();
    let bvh = raster::mesh_bvh(&Mesh { vertices: vec![], faces: vec![] }).unwrap();
    let gpu = GpuMesh::upload(&ctx, &bvh).unwrap();
    let g = gpu.rasterize(&ctx, &Pose::IDENTITY, &Lens::Erp { width: 34 }).unwrap();
    assert_eq!(g.frags.len(), 34 * 17);
    assert!(g.frags.iter().all(|f| *f == Fragment::EMPTY), "an empty mesh was hit");
    let e = gpu.rasterize(&ctx, &Pose::IDENTITY, &Lens::Erp { width: 33 }).err().unwrap().to_string();
    assert!(e.contains("must be even"), "{e}");
    let flat = Pinhole { width: 8, height: 8, fx: 0.0, fy: 1.0, cx: 4.0, cy: 4.0 };
    let e = gpu.rasterize(&ctx, &Pose::IDENTITY, &Lens::Pinhole(flat)).err().unwrap().to_string();
    assert!(e.contains("focal lengths"), "{e}");
    let bad = Mesh { vertices: vec![Vec3::ZERO; 2], faces: vec![[0, 1, 2]] };
    let e = raster::mesh_bvh(&bad).err().unwrap().to_string();
    assert!(e.contains("refers to a vertex past"), "{e}");
}

/// Random fragments on `faces` faces (a tenth of them empty) with random
/// corner uvs a little outside [0, 1], so that the edge clamp is exercised.
fn random_inputs(n: usize, faces: usize, tex: (u32, u32, u32), seed: u64) -> (Vec<Fragment>, Vec<f32>, Texture) {
    let mut r = rng(seed);
    let frags = (0..n)
        .map(|_| {
            if r.random_bool(0.1) {
                return Fragment::EMPTY;
            }
            let b1: f32 = r.random_range(0.0..1.0);
            let b2: f32 = r.random_range(0.0..1.0 - b1);
            Fragment { face: r.random_range(0..faces as u32), b1, b2, t: r.random_range(0.5..5.0) }
        })
        .collect();
    let face_uv = (0..6 * faces).map(|_| r.random_range(-0.1f32..1.1)).collect();
    let mut t = Texture::new(tex.0, tex.1, tex.2);
    t.data.iter_mut().for_each(|v| *v = r.random_range(0.0..1.0));
    (frags, face_uv, t)
}

#[test]
fn texture_sample_matches_cpu_and_texel_centres_return_texels() {
    let ctx = ctx();
    // The last case fills the front of wider records, as the specular
    // network's inputs are filled; the slots past the channels stay zero.
    for (seed, dims, n, stride) in
        [(2u64, (37u32, 23u32, 3u32), 1000usize, 3u32), (3, (1, 1, 1), 65, 1), (4, (64, 16, 5), 4097, 5), (8, (19, 7, 3), 777, 6)]
    {
        let (frags, face_uv, tex) = random_inputs(n, 50, dims, seed);
        let g = sample::gpu_forward(&ctx, &frags, &face_uv, &tex, stride).unwrap();
        let c = sample::cpu_forward(&frags, &face_uv, &tex, stride).unwrap();
        assert_eq!(g.len(), n * stride as usize);
        for (i, (a, b)) in g.iter().zip(&c).enumerate() {
            assert!((a - b).abs() <= 1e-5, "{dims:?} value {i}: {a} vs {b}");
        }
        let (c, s) = (dims.2 as usize, stride as usize);
        for (i, f) in frags.iter().enumerate().filter(|(_, f)| !f.hit()) {
            assert!(g[i * s..i * s + c].iter().all(|&v| v == 0.0), "empty fragment {i} {f:?} was given a colour");
        }
        assert!((0..n).all(|i| g[i * s + c..(i + 1) * s].iter().all(|&v| v == 0.0)), "stride {s}: a slot past the channels was written");
        assert!(g.iter().any(|&v| v != 0.0));
    }
    assert!(sample::gpu_forward(&ctx, &[], &[], &Texture::new(2, 2, 3), 2).is_err(), "a stride under the channels must be refused");
    // One face whose three corners sit on texel centres: each returns its texel.
    let (w, h) = (7u32, 5u32);
    let mut tex = Texture::new(w, h, 1);
    for y in 0..h {
        for x in 0..w {
            tex.data[(y * w + x) as usize] = (x + 100 * y) as f32;
        }
    }
    let centre = |x: u32, y: u32| [(x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32];
    let face_uv: Vec<f32> = [centre(0, 0), centre(6, 0), centre(2, 4)].concat();
    let corners = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)].map(|(b1, b2)| Fragment { face: 0, b1, b2, t: 1.0 });
    let g = sample::gpu_forward(&ctx, &corners, &face_uv, &tex, 1).unwrap();
    assert_eq!(g, vec![0.0, 6.0, 402.0]);
    // Empty input, and uvs of a face that does not exist.
    assert!(sample::gpu_forward(&ctx, &[], &face_uv, &tex, 1).unwrap().is_empty());
    let stray = [Fragment { face: 3, ..corners[0] }];
    let e = sample::gpu_forward(&ctx, &stray, &face_uv, &tex, 1).err().unwrap().to_string();
    assert!(e.contains("only 1 faces have uvs"), "{e}");
    assert!(sample::gpu_forward(&ctx, &[], &face_uv, &Texture::new(0, 4, 3), 3).is_err());
}

#[test]
fn texture_sample_backward_matches_cpu_and_finite_differences() {
    let ctx = ctx();
    // Few texels under many fragments, so that atomics collide.
    let (frags, face_uv, tex) = random_inputs(3000, 40, (13, 9, 3), 5);
    let mut r = rng(6);
    let d_out: Vec<f32> = (0..frags.len() * 3).map(|_| r.random_range(-1.0..1.0)).collect();
    let c = sample::cpu_backward(&frags, &face_uv, &tex, &d_out, 3).unwrap();
    // The bound per texel: the sum of its absolute contributions.
    let abs_out: Vec<f32> = d_out.iter().map(|v| v.abs()).collect();
    let bound = sample::cpu_backward(&frags, &face_uv, &tex, &abs_out, 3).unwrap();
    // Every kernel: texture_sample_backward_fixed and
    // texture_sample_backward_fixed64 (deterministic; one u64 atomic,
    // required on lavapipe), texture_sample_backward (float atomics, where
    // the adapter has them) and texture_sample_backward_cas.
    let mut tested = vec![];
    for scatter in scatters(&ctx) {
        let kernel = format!("texture_sample_backward{}", scatter.suffix());
        tested.push(kernel.clone());
        let g = sample::gpu_backward(&ctx, &frags, &face_uv, &tex, &d_out, 3, scatter).unwrap();
        for i in 0..c.len() {
            assert!((g[i] - c[i]).abs() <= 1e-5 * bound[i] + 1e-7, "{kernel} texel value {i}: {} vs {}", g[i], c[i]);
        }
        assert!(bound.iter().any(|&b| b > 10.0), "the test lost its collisions");
        // Gradients read from the front of wider records (the specular
        // network's input gradients): the same texel gradient.
        let wide: Vec<f32> = d_out.chunks(3).flat_map(|g| [g[0], g[1], g[2], 9.0, -9.0]).collect();
        let gw = sample::gpu_backward(&ctx, &frags, &face_uv, &tex, &wide, 5, scatter).unwrap();
        for i in 0..c.len() {
            assert!((gw[i] - c[i]).abs() <= 1e-5 * bound[i] + 1e-7, "{kernel} stride 5, texel value {i}: {} vs {}", gw[i], c[i]);
        }
    }
    if Scatter::deterministic(&ctx) == Scatter::FixedPoint64 {
        assert!(tested.iter().any(|k| k == "texture_sample_backward_fixed64"), "{tested:?}");
    }
    // L = sum(d_out * forward(texels)), in f64.
    let loss = |t: &Texture| -> f64 {
        let out = sample::cpu_forward(&frags, &face_uv, t, 3).unwrap();
        out.iter().zip(&d_out).map(|(a, b)| *a as f64 * *b as f64).sum()
    };
    let eps = 1e-2;
    for k in (0..tex.data.len()).step_by(17) {
        let (mut plus, mut minus) = (tex.clone(), tex.clone());
        plus.data[k] += eps;
        minus.data[k] -= eps;
        let fd = (loss(&plus) - loss(&minus)) / (2.0 * eps as f64);
        assert!((fd - c[k] as f64).abs() <= 1e-3 * fd.abs().max(1.0), "texel value {k}: finite difference {fd} vs {}", c[k]);
    }
    // The fixed-point scatters: the same bits with the fragments reversed.
    let first = sample::gpu_backward(&ctx, &frags, &face_uv, &tex, &d_out, 3, Scatter::FixedPoint).unwrap();
    let rf: Vec<Fragment> = frags.iter().rev().copied().collect();
    let rd: Vec<f32> = d_out.chunks(3).rev().flatten().copied().collect();
    // Both fixed-point scatters (two u32 atomics, one u64) give these bits.
    for scatter in fixed_scatters(&ctx) {
        let second = sample::gpu_backward(&ctx, &rf, &face_uv, &tex, &rd, 3, scatter).unwrap();
        let differ = first.iter().zip(&second).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "{scatter:?}: {differ} of {} texel gradients changed with the order of the fragments", first.len());
    }
    // Nothing to scatter: a zero gradient, no dispatch error.
    for scatter in scatters(&ctx) {
        let g = sample::gpu_backward(&ctx, &[], &face_uv, &tex, &[], 3, scatter).unwrap();
        assert!(g.iter().all(|&v| v == 0.0) && g.len() == tex.data.len(), "{scatter:?}");
        let none = vec![Fragment { face: NO_FACE, ..Fragment::EMPTY }; 5];
        let g = sample::gpu_backward(&ctx, &none, &face_uv, &tex, &[1.0; 15], 3, scatter).unwrap();
        assert!(g.iter().all(|&v| v == 0.0), "{scatter:?}");
    }
}

#[test]
fn texture_bake_matches_cpu_with_masks_occlusion_and_fallbacks() {
    let ctx = ctx();
    let mesh = room(7);
    let bvh = raster::mesh_bvh(&mesh).unwrap();
    let a = atlas::build(&mesh, &AtlasOptions { max_size: 200, gutter: 2, texel: None }).unwrap();
    let frags = a.texel_fragments();
    // Three views, one of them masked; a few faces seen by none.
    let images = [
        noise(96, 48, PixelFormat::Rgba8, 8),
        with_blob_mask(noise(130, 65, PixelFormat::Rgba8, 9), 0.2, 10),
        noise(64, 32, PixelFormat::Rgba8, 11),
    ];
    let poses = [
        Pose::IDENTITY,
        Pose::from_center(glam::DMat3::from_rotation_y(1.0), DVec3::new(0.5, 0.2, -0.3)),
        Pose::from_center(glam::DMat3::from_rotation_x(0.4), DVec3::new(-0.4, 0.0, 1.0)),
    ];
    let views: Vec<BakeView> = (0..3).map(|k| BakeView { pose: poses[k], image: &images[k], masked: k == 1 }).collect();
    let first: Vec<u32> = (0..mesh.faces.len() as u32).map(|f| if f % 11 == 5 { NO_VIEW } else { f % 3 }).collect();
    let second: Vec<u32> = first.iter().map(|&l| if l == NO_VIEW { NO_VIEW } else { (l + 1) % 3 }).collect();
    let passes = vec![first.clone(), second];
    let baker = GpuBaker::new(&ctx, &mesh, &bvh, &frags).unwrap();
    let g = baker.bake(&ctx, &passes, &views).unwrap();
    let c = bake::cpu(&mesh, &bvh, &frags, &passes, &views).unwrap();
    assert_eq!(g.len(), frags.len());
    let mut close = 0;
    for (i, (x, y)) in g.iter().zip(&c).enumerate() {
        let d = (0..4).map(|k| (x[k] - y[k]).abs()).fold(0.0f32, f32::max);
        assert!(d <= 0.1, "texel {i}: {x:?} vs {y:?}");
        close += usize::from(d <= 1.0 / 255.0 + 1e-6);
        let f = frags[i];
        if !f.hit() || first[f.face as usize] == NO_VIEW {
            assert_eq!(*x, [0.0; 4], "texel {i} without a view was written");
        }
    }
    assert!(close as f64 >= 0.99 * g.len() as f64, "{close}/{} texels agree", g.len());
    // Panoramas bound in bands of rows (past the binding limit; forced here
    // with small limits, down to two rows of the widest view) bake the
    // same texels bit for bit.
    for rows in [2u64, 3, 10] {
        let banded = baker.bake_within(&ctx, &passes, &views, rows * 130 * 4).unwrap();
        assert!(banded == g, "bands of {rows} rows differ from the whole panoramas");
    }
    let e = baker.bake_within(&ctx, &passes, &views, 100).unwrap_err().to_string();
    assert!(e.contains("binding limit"), "{e}");
    // The floating triangles hide part of the room from each view: the
    // first pass alone leaves texels the second pass fills.
    let only_first = bake::cpu(&mesh, &bvh, &frags, &passes[..1], &views).unwrap();
    let hidden =
        (0..frags.len()).filter(|&i| frags[i].hit() && first[frags[i].face as usize] != NO_VIEW && only_first[i][3] == 0.0).count();
    let refilled = (0..frags.len()).filter(|&i| only_first[i][3] == 0.0 && c[i][3] > 0.0).count();
    assert!(hidden > 50 && refilled > 0 && refilled <= hidden, "{hidden} texels hidden, {refilled} refilled");
    // A texel the first pass wrote keeps its colour.
    assert!((0..frags.len()).filter(|&i| only_first[i][3] > 0.0).all(|i| only_first[i] == c[i]));
    // Bad labels and images are refused.
    let bad = vec![vec![3u32; mesh.faces.len()]];
    assert!(baker.bake(&ctx, &bad, &views).unwrap_err().to_string().contains("view 3 of 3"));
    let f32_img = Raster::new(8, 4, PixelFormat::F32 { channels: 1 });
    let wrong = [BakeView { pose: Pose::IDENTITY, image: &f32_img, masked: false }];
    assert!(bake::cpu(&mesh, &bvh, &frags, &[vec![0; mesh.faces.len()]], &wrong).unwrap_err().to_string().contains("RGBA8"));
    assert!(baker.bake(&ctx, &[first[1..].to_vec()], &views).is_err());
}

#[test]
fn a_texture_rendered_into_a_panorama_bakes_back() {
    let ctx = ctx();
    let mut mesh = room(0);
    mesh.faces.truncate(12);
    let a = atlas::build(&mesh, &AtlasOptions { max_size: 256, gutter: 2, texel: None }).unwrap();
    let mut tex = Texture::new(a.width, a.height, 3);
    let tau = std::f32::consts::TAU;
    for y in 0..a.height {
        for x in 0..a.width {
            let (u, v) = (x as f32 * tau / 16.0, y as f32 * tau / 16.0);
            let i = 3 * (y * a.width + x) as usize;
            tex.data[i..i + 3].copy_from_slice(&[0.5 + 0.4 * u.sin() * v.cos(), 0.5 + 0.3 * (u + v).cos(), 0.5]);
        }
    }
    // Render: the panorama from inside the room.
    let pose = Pose::from_center(glam::DMat3::from_rotation_y(0.3), DVec3::new(0.2, 0.1, -0.1));
    let gpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh).unwrap()).unwrap();
    let view = gpu.rasterize(&ctx, &pose, &Lens::Erp { width: 1024 }).unwrap();
    let rgb = sample::gpu_forward(&ctx, &view.frags, &a.face_uv, &tex, 3).unwrap();
    let mut pano = Raster::new(1024, 512, PixelFormat::Rgba8);
    for (i, w) in pano.words.iter_mut().enumerate() {
        *w = im360::raster::pack_rgba8([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2], 1.0]);
    }
    // Bake it back, every face from that view.
    let frags = a.texel_fragments();
    let labels = vec![vec![0; mesh.faces.len()]];
    let bvh = raster::mesh_bvh(&mesh).unwrap();
    let baked =
        GpuBaker::new(&ctx, &mesh, &bvh, &frags).unwrap().bake(&ctx, &labels, &[BakeView { pose, image: &pano, masked: false }]).unwrap();
    let mut err: Vec<f32> = frags
        .iter()
        .enumerate()
        .filter(|(_, f)| f.hit() && f.b1 >= 0.0 && f.b2 >= 0.0 && f.b1 + f.b2 <= 1.0)
        .map(|(i, _)| (0..3).map(|k| (baked[i][k] - tex.data[3 * i + k]).abs()).fold(0.0f32, f32::max))
        .collect();
    assert!(err.len() > 1000, "{} texels inside faces", err.len());
    err.sort_by(f32::total_cmp);
    let (median, p95) = (err[err.len() / 2], err[err.len() * 95 / 100]);
    assert!(median < 0.01 && p95 < 0.03, "round trip error: median {median}, 95% {p95}");
}

#[test]
fn face_view_score_matches_cpu_across_the_seam_and_poles() {
    let ctx = ctx();
    let mesh = room(3);
    let gpu = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh).unwrap()).unwrap();
    let pose = Pose::from_center(glam::DMat3::from_rotation_y(2.0), DVec3::new(0.1, 0.3, 0.2));
    // 150 x 75: no multiple of the tile; masked and not.
    for (masked, seed) in [(false, 12u64), (true, 13)] {
        let frags = gpu.rasterize(&ctx, &pose, &Lens::Erp { width: 150 }).unwrap().frags;
        let mut img = noise(150, 75, PixelFormat::Rgba8, seed);
        if masked {
            img = with_blob_mask(img, 0.3, seed);
        } else {
            img.words.iter_mut().for_each(|w| *w |= 0xff00_0000);
        }
        let g = score::gpu(&ctx, &frags, &img, masked, mesh.faces.len()).unwrap();
        let c = score::cpu(&frags, &img, masked, mesh.faces.len()).unwrap();
        let mut pixels = vec![0u32; mesh.faces.len()];
        frags.iter().filter(|f| f.hit()).for_each(|f| pixels[f.face as usize] += 1);
        for f in 0..g.len() {
            assert!(g[f].abs_diff(c[f]) <= pixels[f], "face {f}: {} vs {} over {} pixels", g[f], c[f], pixels[f]);
        }
        assert!(c.iter().filter(|&&s| s > 0).count() > 10, "few faces scored");
        // A panorama past the binding limit goes in bands of rows: the
        // rasterised bands are the whole view's rows, and the scores of
        // the bands add up to the whole's exactly (bands of 1, 2, 7 and 74
        // rows: the poles' and the band edges' Sobel taps included).
        let band = gpu.rasterize(&ctx, &pose, &Lens::ErpRows { width: 150, first: 37, rows: 5 }).unwrap().frags;
        assert!(band == frags[37 * 150..42 * 150], "a band's fragments are not the whole view's rows");
        assert_eq!(score::view_scores(&ctx, &gpu, &pose, &img, masked, mesh.faces.len(), u64::MAX).unwrap(), g);
        for rows in [1u64, 2, 7, 74] {
            let banded = score::view_scores(&ctx, &gpu, &pose, &img, masked, mesh.faces.len(), 150 * 16 * rows).unwrap();
            assert!(banded == g, "scores in bands of {rows} rows differ from the whole panorama's");
        }
        // The walls, seen by the most pixels, score the most.
        let wall_best = c[..12].iter().max().unwrap();
        assert!(c[12..].iter().all(|s| s <= wall_best));
    }
    // A flat image scores nothing.
    let frags = gpu.rasterize(&ctx, &pose, &Lens::Erp { width: 64 }).unwrap().frags;
    let mut flat = Raster::new(64, 32, PixelFormat::Rgba8);
    flat.words.iter_mut().for_each(|w| *w = 0xff80_8080);
    assert!(score::gpu(&ctx, &frags, &flat, false, mesh.faces.len()).unwrap().iter().all(|&s| s == 0));
    assert!(score::gpu(&ctx, &frags[1..], &flat, false, mesh.faces.len()).is_err());
    assert!(gpu.rasterize(&ctx, &pose, &Lens::ErpRows { width: 64, first: 30, rows: 3 }).is_err(), "rows past the panorama");
    let e = score::view_scores(&ctx, &gpu, &pose, &flat, false, mesh.faces.len(), 64 * 16 - 1).unwrap_err().to_string();
    assert!(e.contains("storage binding"), "{e}");
}
