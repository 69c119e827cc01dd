//! trace_erp (the scene ray tracer) against its CPU reference over the same
//! BVH: colour, distance and normal per pixel, on the tiny preset from its
//! own cameras (rays through the seam and both poles included), plus the
//! empty scene.
//!
//! Tolerances: a ray tracer has discontinuities (triangle edges, shadow
//! boundaries, tile grout) where one ulp decides the outcome, so the bounds
//! are on fractions of pixels: at least 99% of pixels within 2/255 per
//! channel and a mean difference under 0.5/255; at least 99.5% of distances
//! within 1e-4 relative.

use im360::scene::bvh::Bvh;
use im360::scene::camera::Pose;
use im360::synthetic::trace::{self, GpuScene, Render, SceneData};
use im360::synthetic::{cameras, layout, spec::SceneSpec};
use kernels_tests::ctx;

fn compare(what: &str, g: &Render, c: &Render) {
    let n = g.depth.len();
    assert_eq!(n, c.depth.len());
    let (mut close, mut sum) = (0usize, 0f64);
    for i in 0..n {
        let a = im360::raster::unpack_rgba8(g.color.words[i]);
        let b = im360::raster::unpack_rgba8(c.color.words[i]);
        let d = (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0f32, f32::max);
        if d <= 2.0 / 255.0 + 1e-6 {
            close += 1;
        }
        sum += d as f64;
    }
    let frac = close as f64 / n as f64;
    let mean = sum / n as f64 * 255.0;
    assert!(frac >= 0.99 && mean < 0.5, "{what}: colour close on {:.3}% of pixels, mean diff {mean:.3}/255", 100.0 * frac);
    let depth_ok = (0..n).filter(|&i| (g.depth[i] - c.depth[i]).abs() <= 1e-4 * c.depth[i].abs().max(1e-3)).count();
    assert!(depth_ok as f64 >= 0.995 * n as f64, "{what}: distance agrees on {depth_ok}/{n}");
    let normal_ok = (0..n).filter(|&i| (0..3).all(|k| (g.normal[i][k] - c.normal[i][k]).abs() < 1e-4)).count();
    assert!(normal_ok as f64 >= 0.995 * n as f64, "{what}: normal agrees on {normal_ok}/{n}");
}

#[test]
fn trace_erp_matches_cpu_on_the_tiny_scene() {
    let ctx = ctx();
    let spec = SceneSpec::preset("tiny").unwrap();
    let lay = layout::build(&spec).unwrap();
    let bvh = Bvh::build(&lay.tris);
    let views = cameras::place(&spec, &lay, &bvh).unwrap();
    let scene = SceneData { bvh: &bvh, materials: &lay.materials, lights: &lay.lights };
    let gpu = GpuScene::upload(&ctx, &scene).unwrap();
    // Sizes that are not multiples of the 16x16 tile; one and two samples per axis.
    for (k, (view, width, ss)) in [(&views[0], 150u32, 1u32), (&views[3], 98, 2)].into_iter().enumerate() {
        let pose = view.pose();
        let g = gpu.render(&ctx, &pose, width, ss).unwrap();
        let c = trace::cpu(&scene, &pose, width, ss).unwrap();
        if std::env::var_os("IM360_DUMP").is_some() {
            g.color.to_rgba8().save(format!("/tmp/trace_gpu_{k}.png")).unwrap();
        }
        compare(&format!("view {k} at {width}"), &g, &c);
        // Inside a closed room every ray hits something.
        assert!(g.depth.iter().all(|&d| d > 0.0), "a ray escaped the room");
        let lit = g.color.words.iter().filter(|&&w| (w & 0xff) > 40).count();
        assert!(lit > g.color.words.len() / 2, "the room is dark: {lit} lit pixels");
    }
}

#[test]
fn trace_erp_of_an_empty_scene_is_black_with_no_depth() {
    let ctx = ctx();
    let bvh = Bvh::build(&[]);
    let scene = SceneData { bvh: &bvh, materials: &[], lights: &[] };
    let gpu = GpuScene::upload(&ctx, &scene).unwrap();
    let g = gpu.render(&ctx, &Pose::IDENTITY, 34, 1).unwrap();
    let c = trace::cpu(&scene, &Pose::IDENTITY, 34, 1).unwrap();
    assert!(g.depth.iter().all(|&d| d == 0.0) && c.depth.iter().all(|&d| d == 0.0));
    assert_eq!(g.color.words, c.color.words);
    assert!(g.color.words.iter().all(|&w| w == 0xff00_0000));
}
