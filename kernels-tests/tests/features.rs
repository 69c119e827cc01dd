//! The whole feature pipeline (face views, grey, pyramid, DoG extrema,
//! orientation, descriptors, ownership of faces) on the GPU against the
//! same pipeline of CPU references, on a small synthetic panorama: the same
//! features to within 3% in count, positions within 0.05 px for 95%. (The
//! 8-bit face views may differ by one level where a value rounds at .5, and
//! that moves a few marginal extrema; each kernel alone is held tighter in
//! its own test.)
//! Also: features are found across the seam and near the poles, and no
//! feature lies under a mask.

use im360::gpu::GpuContext;
use im360::sfm::features::{self, FeatureOptions};
use im360::synthetic::generate::Scene;
use im360::synthetic::spec::SceneSpec;
use kernels_tests::ctx;

fn tiny_panorama(ctx: &GpuContext, width: u32) -> im360::raster::Raster {
    let scene = Scene::build(SceneSpec::preset("tiny").unwrap()).unwrap();
    let gpu = im360::synthetic::trace::GpuScene::upload(ctx, &scene.data()).unwrap();
    gpu.render(ctx, &scene.views[0].pose(), width, 2).unwrap().color
}

#[test]
fn feature_pipeline_gpu_matches_cpu() {
    let ctx = ctx();
    let img = tiny_panorama(&ctx, 384);
    for upsample in [false, true] {
        let o = FeatureOptions { upsample, ..Default::default() };
        let g = features::extract_gpu(&ctx, &img, false, &o).unwrap();
        let c = features::extract_cpu(&img, false, &o).unwrap();
        assert!(c.features.len() >= 30, "only {} features", c.features.len());
        let diff = (g.features.len() as i64 - c.features.len() as i64).unsigned_abs() as usize;
        assert!(diff * 100 <= 3 * c.features.len(), "gpu {} vs cpu {} features", g.features.len(), c.features.len());
        let matched = c.features.iter().filter(|f| g.features.iter().any(|h| (h.x - f.x).abs() < 0.05 && (h.y - f.y).abs() < 0.05)).count();
        assert!(matched * 100 >= 95 * c.features.len(), "{matched}/{} features agree", c.features.len());
        assert_eq!(g.descriptors.len(), g.features.len());
        // Bearings are unit vectors consistent with the ERP coordinates.
        let erp = im360::scene::camera::Erp::new(img.width, img.height);
        for f in &g.features {
            let b = erp.pixel_to_bearing(f.x as f64, f.y as f64);
            let d = glam::DVec3::new(f.bearing[0] as f64, f.bearing[1] as f64, f.bearing[2] as f64);
            assert!((b - d).length() < 1e-4, "{f:?}");
        }
        // Every face contributes (walls, floor and ceiling all have structure).
        for face in 0..6u8 {
            assert!(g.features.iter().any(|f| f.face == face), "no features on face {face}");
        }
    }
}

#[test]
fn masked_regions_get_no_features() {
    let ctx = ctx();
    let mut img = tiny_panorama(&ctx, 384);
    // Hide the bottom quarter (a tripod and more).
    let (w, h) = (img.width, img.height);
    for y in h * 3 / 4..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            img.words[i] &= 0x00ff_ffff;
        }
    }
    let f = features::extract_gpu(&ctx, &img, true, &FeatureOptions::default()).unwrap();
    assert!(!f.features.is_empty());
    let worst = f.features.iter().map(|k| k.y).fold(0.0f32, f32::max);
    assert!(worst < h as f32 * 0.75, "a feature at y = {worst} lies under the mask (starts at {})", h * 3 / 4);
}

/// Turned views (`features::turned`) on the GPU: a quarter turn maps the
/// side faces onto each other, so the turned extraction, turned back, finds
/// the panorama's own features again (90% within 0.1 px, counts within 5%:
/// the turned faces sample the panorama at positions computed another way,
/// and an 8-bit view a level apart moves marginal extrema, as between the
/// GPU and CPU pipelines above);
/// and at each of the four turns a feature's bearing agrees with its ERP
/// pixel.
#[test]
fn turned_views_find_the_panoramas_features_in_its_own_frame() {
    use features::describe::Orientation;
    use features::turned;
    let ctx = ctx();
    let img = tiny_panorama(&ctx, 384);
    let o = FeatureOptions { orientation: Orientation::Upright, ..Default::default() };
    let plain = features::extract_gpu(&ctx, &img, false, &o).unwrap();
    let quarter = turned::extract_turned_gpu(&ctx, &img, false, &o, img.width / 4).unwrap();
    assert!(plain.features.len() >= 30, "only {} features", plain.features.len());
    let diff = (plain.features.len() as i64 - quarter.features.len() as i64).unsigned_abs() as usize;
    assert!(diff * 100 <= 5 * plain.features.len(), "{} against {} features", quarter.features.len(), plain.features.len());
    let w = img.width as f32;
    let again = quarter
        .features
        .iter()
        .filter(|f| plain.features.iter().any(|p| ((p.x - f.x + w / 2.0).rem_euclid(w) - w / 2.0).abs() < 0.1 && (p.y - f.y).abs() < 0.1))
        .count();
    assert!(again * 100 >= 90 * quarter.features.len(), "{again} of {} found again", quarter.features.len());
    let erp = im360::scene::camera::Erp::new(img.width, img.height);
    for k in 0..turned::TURNS {
        let f = turned::extract_turned_gpu(&ctx, &img, false, &o, turned::shift_of(img.width, k)).unwrap();
        assert!(f.features.len() >= 30, "turn {k}: only {} features", f.features.len());
        for x in &f.features {
            assert!((0.0..w).contains(&x.x), "turn {k}: x {} outside the panorama", x.x);
            let b = erp.pixel_to_bearing(x.x as f64, x.y as f64);
            let d = glam::DVec3::new(x.bearing[0] as f64, x.bearing[1] as f64, x.bearing[2] as f64);
            assert!((b - d).length() < 1e-3, "turn {k}: {x:?}");
        }
    }
}
