//! The synthetic capture's ground truth is self-consistent: depth maps and
//! poses from the files on disk agree, across views, to a fraction of a pixel.

use glam::DVec3;
use im360::export::exr;
use im360::gpu::{GpuContext, GpuOptions};
use im360::scene::camera::{Erp, Pose};
use im360::scene::capture::gt::GroundTruth;
use im360::synthetic::generate::{self, Scene};
use im360::synthetic::spec::SceneSpec;
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};

struct View {
    pose: Pose,
    depth: Vec<f32>,
}

fn load(dir: &Path, gt: &GroundTruth) -> (Vec<View>, u32, u32) {
    let mut out = vec![];
    let (mut w, mut h) = (0, 0);
    for im in gt.images.iter().chain(&gt.test) {
        let stem = im.name.trim_end_matches(".png");
        let (dw, dh, depth) = exr::read_channel(&dir.join("depth").join(format!("{stem}.exr")), "Z").unwrap();
        (w, h) = (dw, dh);
        out.push(View { pose: im.pose(), depth });
    }
    (out, w, h)
}

fn point(v: &View, erp: &Erp, c: u32, r: u32) -> DVec3 {
    let d = v.depth[(r * erp.width + c) as usize] as f64;
    v.pose.center() + v.pose.rotation.transpose() * erp.pixel_center_bearing(c, r) * d
}

fn generate_tiny(tag: &str, width: u32) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("im360-scene-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut spec = SceneSpec::preset("tiny").unwrap();
    spec.width = width;
    let ctx = GpuContext::new(&GpuOptions::default()).unwrap();
    let scene = Scene::build(spec).unwrap();
    generate::generate(Some(&ctx), &scene, &dir, |_, _| {}).unwrap();
    dir
}

#[test]
fn depth_and_poses_agree_across_views_within_half_a_pixel() {
    let dir = generate_tiny("consistency", 256);
    let gt = GroundTruth::load(&dir.join("gt.json")).unwrap();
    let (views, w, h) = load(&dir, &gt);
    let erp = Erp::new(w, h);
    assert!(views.iter().all(|v| v.depth.iter().all(|&d| d > 0.0)), "every ray in a closed room hits a surface");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let (mut checked, mut good) = (0usize, 0usize);
    let mut worst = 0.0f64;
    for _ in 0..3000 {
        let i = rng.random_range(0..views.len());
        let (c, r) = (rng.random_range(1..w - 1), rng.random_range(1..h - 1));
        let vi = &views[i];
        // Skip depth edges: the 3x3 neighbourhood must be smooth.
        let d0 = vi.depth[(r * w + c) as usize];
        let smooth = (-1i32..=1).all(|dy| {
            (-1i32..=1).all(|dx| ((vi.depth[((r as i32 + dy) as u32 * w + (c as i32 + dx) as u32) as usize] - d0) / d0).abs() < 0.03)
        });
        if !smooth {
            continue;
        }
        let x = point(vi, &erp, c, r);
        for (j, vj) in views.iter().enumerate() {
            if j == i {
                continue;
            }
            let xc = vj.pose.transform(x);
            let (px, py) = erp.bearing_to_pixel(xc);
            let (c0, r0) = ((px - 0.5).floor(), (py - 0.5).floor());
            if c0 < 0.0 || r0 < 0.0 || c0 as u32 + 1 >= w || r0 as u32 + 1 >= h {
                continue;
            }
            let (c0, r0) = (c0 as u32, r0 as u32);
            let (tx, ty) = (px - 0.5 - c0 as f64, py - 0.5 - r0 as f64);
            let corners = [(c0, r0), (c0 + 1, r0), (c0, r0 + 1), (c0 + 1, r0 + 1)];
            let pts: Vec<DVec3> = corners.iter().map(|&(cc, rr)| point(vj, &erp, cc, rr)).collect();
            // Visible: the other view's depth there is this point's distance.
            if pts.iter().any(|p| (*p - x).length() > 0.05 * xc.length()) {
                continue;
            }
            let y = pts[0] * (1.0 - tx) * (1.0 - ty) + pts[1] * tx * (1.0 - ty) + pts[2] * (1.0 - tx) * ty + pts[3] * tx * ty;
            let a = xc.normalize();
            let b = vj.pose.transform(y).normalize();
            let err_px = a.cross(b).length().atan2(a.dot(b)) * w as f64 / std::f64::consts::TAU;
            checked += 1;
            worst = worst.max(err_px);
            if err_px < 0.5 {
                good += 1;
            }
        }
    }
    eprintln!("reprojections: {checked} checked, {good} within 0.5 px, worst {worst:.4} px");
    assert!(checked > 1000, "only {checked} visible reprojections");
    assert!(good as f64 >= 0.99 * checked as f64, "{good}/{checked} within 0.5 px (worst {worst:.3} px)");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_capture_has_every_artifact_and_the_paper_pairs() {
    let dir = generate_tiny("artifacts", 128);
    for f in ["gt.json", "pairs.txt", "mesh_gt.ply", "scene.json"] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    let gt = GroundTruth::load(&dir.join("gt.json")).unwrap();
    assert!((5..=8).contains(&gt.images.len()) && !gt.test.is_empty());
    for im in &gt.images {
        let img = image::open(dir.join("images").join(&im.name)).unwrap();
        assert_eq!((img.width(), img.height()), (128, 64));
        assert!(dir.join("normals").join(im.name.replace(".png", ".exr")).is_file());
    }
    for im in &gt.test {
        assert!(dir.join("test").join(&im.name).is_file());
    }
    let pairs = std::fs::read_to_string(dir.join("pairs.txt")).unwrap();
    let names: Vec<&str> = gt.images.iter().map(|i| i.name.as_str()).collect();
    for line in pairs.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        assert!(w.len() == 2 && names.contains(&w[0]) && names.contains(&w[1]), "{line}");
    }
    let rooms = |n: &str| gt.images.iter().find(|i| i.name == n).unwrap().room.clone().unwrap();
    let cross = pairs
        .lines()
        .filter(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            rooms(w[0]) != rooms(w[1])
        })
        .count();
    assert_eq!(cross, 1, "one pair links the two rooms through the doorway");
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json")).unwrap()).unwrap();
    let vpm = info["views_per_m2"].as_f64().unwrap();
    assert!((0.15..0.35).contains(&vpm), "views per m² {vpm}");
    let mesh = im360::export::ply::read(&dir.join("mesh_gt.ply")).unwrap();
    assert_eq!(mesh.faces.len() as u64, info["triangles"].as_u64().unwrap());
    // The same spec and seed give the same capture.
    let again = generate_tiny("artifacts-again", 128);
    for f in ["gt.json", "pairs.txt", "mesh_gt.ply", "images/pano_000.png"] {
        assert_eq!(std::fs::read(dir.join(f)).unwrap(), std::fs::read(again.join(f)).unwrap(), "{f} differs between runs");
    }
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(again).unwrap();
}

#[test]
fn ground_truth_evaluates_to_100_through_the_colmap_files() {
    use im360::export::colmap;
    use im360::scene::colmap::{ColmapImage, ColmapModel};
    use std::collections::HashMap;
    let dir = std::env::temp_dir().join(format!("im360-evalgt-{}", std::process::id()));
    let spec = SceneSpec::preset("apartment").unwrap();
    let scene = Scene::build(spec).unwrap();
    let truth: Vec<(String, Pose)> = scene.views.iter().filter(|v| !v.test).map(|v| (v.name.clone(), v.pose())).collect();
    let model = ColmapModel {
        cameras: vec![im360::scene::colmap::ColmapCamera::erp(1, 1024, 512)],
        images: truth
            .iter()
            .enumerate()
            .map(|(k, (n, p))| ColmapImage { id: k as u32 + 1, camera_id: 1, name: n.clone(), pose: *p, points2d: vec![] })
            .collect(),
        points: vec![],
    };
    colmap::write_text(&dir, &model).unwrap();
    let back = colmap::read_text(&dir).unwrap();
    let est: HashMap<String, Pose> = back.images.iter().map(|i| (i.name.clone(), i.pose)).collect();
    let r = im360::eval::pose::evaluate(&truth, &est);
    assert_eq!(r.registered, truth.len());
    assert!(r.auc.iter().all(|&a| (a - 100.0).abs() < 1e-6), "{:?}", r.auc);
    std::fs::remove_dir_all(dir).unwrap();
}
