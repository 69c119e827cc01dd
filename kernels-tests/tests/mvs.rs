//! mvs_sweep and mvs_consistency (and their wgsl/common/mvs_source.wgsl)
//! against their CPU references (src/geometry/mvs.rs), on a textured box
//! room seen from three panoramas
//! (one turned), 90x45: not a multiple of the workgroup, and every pixel
//! of the seam column and the pole rows is swept.
//!
//! Tolerances:
//! * sweep: validity agrees for at least 99% of pixels; where the
//!   reference's peak is distinct (best - second >= 0.05) the depths agree
//!   within a quarter of a step in inverse depth for at least 97% of
//!   pixels and the score within 2e-3 (f32 against f64 taps);
//! * at 192x96 the GPU sweep's distinct peaks (NCC above 0.5) are within
//!   3% of the true depth for at least 70% of them (measured: 74%; the
//!   fronto-parallel patches of a plane sweep smear on the oblique floor
//!   and walls) — the sweep works, not only the twins agree;
//! * consistency: on exact depth maps at least 90% of pixels agree with a
//!   source and GPU and CPU counts agree for at least 99% of pixels, fused depths
//!   within 1e-4 relative (2.5-pixel and 3% tolerances: a source's depth
//!   is read at its nearest pixel centre, another surface point); a region
//!   pushed 10% off is rejected by both;
//! * no sources, an empty range and a masked reference give invalid pixels.

use glam::{DMat3, DVec3};
use im360::geometry::mvs::{self, ConsistencyInput, ConsistencySettings, SweepInput, SweepSettings};
use im360::raster::Raster;
use im360::scene::camera::relative;
use im360::scene::camera::Pose;
use im360::synthetic::demo::textured_box_erp;
use kernels_tests::ctx;

const W: u32 = 90;

fn views() -> Vec<(Raster, Vec<f32>, Pose)> {
    let poses = [
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.3, 0.2, -0.4)),
        Pose::from_center(DMat3::from_rotation_y(0.5) * DMat3::from_rotation_x(0.1), DVec3::new(-0.6, 0.0, 0.5)),
        Pose::from_center(DMat3::from_rotation_y(-1.2), DVec3::new(1.1, -0.3, 0.2)),
    ];
    poses
        .iter()
        .map(|p| {
            let (img, depth) = textured_box_erp(W, p);
            (img, depth, *p)
        })
        .collect()
}

const FAR: f32 = 1.0 / 12.0;
const NEAR: f32 = 1.0 / 0.3;

fn settings() -> SweepSettings {
    SweepSettings { steps: 128, best_k: 2, patch_step: 1.5 * std::f64::consts::TAU / W as f64, min_std: 0.02 }
}

#[test]
fn mvs_sweep_matches_cpu_and_finds_the_walls() {
    let ctx = ctx();
    let v = views();
    let n = (W * W / 2) as usize;
    assert!(!n.is_multiple_of(64));
    let sources: Vec<(&Raster, Pose)> = v[1..].iter().map(|(img, _, p)| (img, relative(&v[0].2, p))).collect();
    let range = vec![[FAR, NEAR]; n];
    let input = SweepInput { reference: &v[0].0, sources: &sources, range: &range };
    let s = settings();
    let g = mvs::sweep_gpu(&ctx, &input, &s).unwrap();
    let c = mvs::sweep_cpu(&input, &s).unwrap();
    assert_eq!((g.len(), c.len()), (n, n));
    let same_valid = g.iter().zip(&c).filter(|(a, b)| a.valid == b.valid).count();
    assert!(same_valid as f64 >= 0.99 * n as f64, "validity agrees on {same_valid}/{n}");
    let step = (NEAR - FAR) / (s.steps - 1) as f32;
    let (mut distinct, mut agree) = (0, 0);
    for (a, b) in g.iter().zip(&c) {
        if b.valid == 0 || b.score - b.second < 0.05 {
            continue;
        }
        distinct += 1;
        if a.valid == 1 && (1.0 / a.depth - 1.0 / b.depth).abs() <= 0.25 * step && (a.score - b.score).abs() <= 2e-3 {
            agree += 1;
        }
    }
    assert!(distinct as f64 >= 0.3 * n as f64, "only {distinct}/{n} distinct peaks");
    assert!(agree as f64 >= 0.97 * distinct as f64, "GPU and CPU agree on {agree}/{distinct}");
}

/// The sweep finds the true depth (not only agrees with its twin): GPU
/// only, at 192x96 where the texture is resolved.
#[test]
fn mvs_sweep_finds_the_true_depth() {
    let ctx = ctx();
    let w = 192;
    let poses = [
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.3, 0.2, -0.4)),
        Pose::from_center(DMat3::from_rotation_y(0.5), DVec3::new(-0.6, 0.0, 0.5)),
        Pose::from_center(DMat3::from_rotation_y(-1.2), DVec3::new(1.1, -0.3, 0.2)),
    ];
    let v: Vec<(Raster, Vec<f32>)> = poses.iter().map(|p| textured_box_erp(w, p)).collect();
    let sources: Vec<(&Raster, Pose)> = (1..3).map(|k| (&v[k].0, relative(&poses[0], &poses[k]))).collect();
    let range = vec![[FAR, NEAR]; (w * w / 2) as usize];
    let s = SweepSettings { steps: 256, best_k: 2, patch_step: 1.5 * std::f64::consts::TAU / w as f64, min_std: 0.02 };
    let g = mvs::sweep_gpu(&ctx, &SweepInput { reference: &v[0].0, sources: &sources, range: &range }, &s).unwrap();
    let distinct: Vec<usize> = (0..g.len()).filter(|&p| g[p].valid == 1 && g[p].score - g[p].second >= 0.05 && g[p].score > 0.5).collect();
    let accurate = distinct.iter().filter(|&&p| (g[p].depth - v[0].1[p]).abs() <= 0.03 * v[0].1[p]).count();
    assert!(distinct.len() as f64 >= 0.3 * g.len() as f64, "{} distinct of {}", distinct.len(), g.len());
    assert!(accurate as f64 >= 0.7 * distinct.len() as f64, "within 3% of the truth on {accurate}/{}", distinct.len());
}

#[test]
fn mvs_sweep_edge_cases_are_invalid() {
    let ctx = ctx();
    let v = views();
    let n = (W * W / 2) as usize;
    let s = settings();
    // No sources.
    let full = vec![[FAR, NEAR]; n];
    let g = mvs::sweep_gpu(&ctx, &SweepInput { reference: &v[0].0, sources: &[], range: &full }, &s).unwrap();
    assert!(g.iter().all(|d| d.valid == 0 && d.depth == 0.0));
    // Empty ranges, and a masked top half of the reference.
    let sources: Vec<(&Raster, Pose)> = v[1..].iter().map(|(img, _, p)| (img, relative(&v[0].2, p))).collect();
    let mut masked = v[0].0.clone();
    for w in &mut masked.words[..n / 2] {
        *w &= 0x00FF_FFFF;
    }
    let mut range = full.clone();
    for r in &mut range[n - 200..] {
        *r = [0.0, 0.0];
    }
    let input = SweepInput { reference: &masked, sources: &sources, range: &range };
    let (g, c) = (mvs::sweep_gpu(&ctx, &input, &s).unwrap(), mvs::sweep_cpu(&input, &s).unwrap());
    for out in [&g, &c] {
        // Rows well inside the masked half (patches reach 2 taps further).
        assert!(out[..n / 2 - 4 * W as usize].iter().all(|d| d.valid == 0));
        assert!(out[n - 200..].iter().all(|d| d.valid == 0));
        assert!(out[n / 2 + 4 * W as usize..n - 200].iter().any(|d| d.valid == 1));
    }
}

#[test]
fn mvs_consistency_matches_cpu_and_rejects_wrong_depths() {
    let ctx = ctx();
    let v = views();
    let n = (W * W / 2) as usize;
    let mut reference = v[0].1.clone();
    // Push a band 10% off.
    for d in &mut reference[1000..1300] {
        *d *= 1.1;
    }
    let sources: Vec<(&[f32], Pose)> = v[1..].iter().map(|(_, d, p)| (d.as_slice(), relative(&v[0].2, p))).collect();
    let s = ConsistencySettings { min_agree: 1, angle_tol: 2.5 * std::f64::consts::TAU / W as f64, rel_tol: 0.03 };
    let input = ConsistencyInput { width: W, height: W / 2, reference: &reference, sources: &sources };
    let g = mvs::consistency_gpu(&ctx, &input, &s).unwrap();
    let c = mvs::consistency_cpu(&input, &s).unwrap();
    let same = g.iter().zip(&c).filter(|(a, b)| a[1] == b[1]).count();
    assert!(same as f64 >= 0.99 * n as f64, "counts agree on {same}/{n}");
    for (a, b) in g.iter().zip(&c) {
        if a[1] == b[1] && b[0] > 0.0 {
            assert!((a[0] - b[0]).abs() <= 1e-4 * b[0], "fused {} vs {}", a[0], b[0]);
        }
    }
    for out in [&g, &c] {
        let off = out[1000..1300].iter().filter(|f| f[0] > 0.0).count();
        assert!(off <= 5, "{off} of the wrong band kept");
        let kept = out.iter().enumerate().filter(|(p, f)| !(1000..1300).contains(p) && f[0] > 0.0).count();
        // Exact maps agree except where a pixel's point falls on an edge in a source.
        assert!(kept as f64 >= 0.9 * (n - 300) as f64, "{kept} of {} exact pixels kept", n - 300);
    }
    // No sources: nothing agrees.
    let none = ConsistencyInput { width: W, height: W / 2, reference: &reference, sources: &[] };
    assert!(mvs::consistency_gpu(&ctx, &none, &s).unwrap().iter().all(|f| f[0] == 0.0));
    let zero = ConsistencySettings { min_agree: 0, ..s };
    let g = mvs::consistency_gpu(&ctx, &none, &zero).unwrap();
    assert!(g.iter().zip(&reference).all(|(f, d)| f[0] == *d));
}
