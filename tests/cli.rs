//! The command line on good and bad input: every failure is one clear line
//! naming the file, with a non-zero exit, and never a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_im360-gpu"));
    c.env_remove("IM360_WGSL_DIR");
    c
}

mod common;
use common::{small_capture, Scratch};

fn tmp(tag: &str) -> Scratch {
    common::tmp("cli", tag)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The `error: ...` line, checked to be the only one and not a panic.
/// `scene --preset tiny` at `width` into `out`, which must succeed.
fn tiny_scene(out: &Path, width: &str) -> Output {
    let o = bin().args(["scene", "--preset", "tiny", "--width", width, "-o"]).arg(out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

fn error_line(o: &Output) -> String {
    assert!(!o.status.success(), "expected failure, got success; stderr: {}", stderr(o));
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {}", stderr(o));
    let err = stderr(o);
    assert!(!err.contains("panicked"), "panic: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "want one error line: {err}");
    lines[0].to_string()
}

fn write_jpeg(path: &Path, w: u32, h: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8]));
    img.save(path).unwrap();
}

fn cubemap(input: &Path, out: &Path) -> Output {
    bin().arg("cubemap").arg(input).arg("-o").arg(out).output().unwrap()
}

#[test]
fn cubemap_writes_six_faces() {
    let d = tmp("ok");
    let input = d.join("pano.jpg");
    write_jpeg(&input, 128, 64);
    let o = cubemap(&input, &d.join("out"));
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["posx", "negx", "posy", "negy", "posz", "negz"] {
        let face = image::open(d.join("out").join(format!("pano_{f}.png"))).unwrap();
        assert_eq!((face.width(), face.height()), (32, 32));
    }
    // No temporary files are left behind by the atomic writes.
    assert!(std::fs::read_dir(d.join("out")).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains(".tmp")));
}

#[test]
fn cubemap_demo_runs_the_embedded_default() {
    let d = tmp("demo");
    let o = bin().args(["cubemap", "--demo", "-o"]).arg(&d).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(d.join("demo.png").is_file() && d.join("demo_posz.png").is_file());
}

#[test]
fn gpu_and_cpu_reference_write_the_same_faces() {
    let d = tmp("cpu");
    let input = d.join("p.png");
    image::RgbaImage::from_fn(96, 48, |x, y| image::Rgba([(x * 3) as u8, (y * 5) as u8, 90, 255])).save(&input).unwrap();
    let g = bin().arg("cubemap").arg(&input).arg("-o").arg(d.join("g")).output().unwrap();
    let c = bin().arg("cubemap").arg(&input).arg("-o").arg(d.join("c")).arg("--cpu").output().unwrap();
    assert!(g.status.success() && c.status.success());
    let a = image::open(d.join("g/p_negy.png")).unwrap().to_rgba8();
    let b = image::open(d.join("c/p_negy.png")).unwrap().to_rgba8();
    let worst = a.pixels().zip(b.pixels()).flat_map(|(p, q)| (0..4).map(move |i| (p.0[i] as i32 - q.0[i] as i32).abs())).max();
    assert!(worst.unwrap() <= 1, "GPU and CPU faces differ by {worst:?} levels");
}

#[test]
fn not_two_to_one_is_refused() {
    let d = tmp("ratio");
    let input = d.join("square.jpg");
    write_jpeg(&input, 64, 64);
    let e = error_line(&cubemap(&input, &d.join("out")));
    assert!(e.contains("square.jpg") && e.contains("64x64") && e.contains("2:1"), "{e}");
}

#[test]
fn truncated_jpeg_is_refused() {
    let d = tmp("trunc");
    let full = d.join("full.jpg");
    write_jpeg(&full, 256, 128);
    let bytes = std::fs::read(&full).unwrap();
    let input = d.join("cut.jpg");
    std::fs::write(&input, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = error_line(&cubemap(&input, &d.join("out")));
    assert!(e.contains("cut.jpg") && e.contains("truncated"), "{e}");
    // Garbage that is not an image at all.
    let junk = d.join("junk.jpg");
    std::fs::write(&junk, b"this is not a jpeg").unwrap();
    let e = error_line(&cubemap(&junk, &d.join("out")));
    assert!(e.contains("junk.jpg") && e.contains("cannot decode"), "{e}");
}

#[test]
fn missing_file_and_directory_are_refused() {
    let d = tmp("missing");
    let e = error_line(&cubemap(&d.join("nope.jpg"), &d.join("out")));
    assert!(e.contains("nope.jpg") && e.contains("no such file"), "{e}");
    let e = error_line(&cubemap(&d, &d.join("out")));
    assert!(e.contains(d.to_str().unwrap()) && e.contains("is a directory"), "{e}");
}

#[test]
fn unwritable_output_is_refused() {
    let d = tmp("unwritable");
    let input = d.join("p.jpg");
    write_jpeg(&input, 64, 32);
    // A file where the output directory should be.
    let blocker = d.join("blocker");
    std::fs::write(&blocker, b"x").unwrap();
    let e = error_line(&cubemap(&input, &blocker.join("out")));
    assert!(e.contains("blocker") && e.contains("cannot create"), "{e}");
}

#[test]
fn mask_of_the_wrong_size_is_refused() {
    let d = tmp("mask");
    let input = d.join("p.jpg");
    write_jpeg(&input, 64, 32);
    let mask = d.join("m.png");
    image::GrayImage::new(10, 5).save(&mask).unwrap();
    let o = bin().arg("cubemap").arg(&input).arg("-o").arg(d.join("out")).arg("--mask").arg(&mask).output().unwrap();
    let e = error_line(&o);
    assert!(e.contains("m.png") && e.contains("10x5"), "{e}");
}

#[test]
fn shader_syntax_error_in_wgsl_dir_is_one_line_with_file_and_line() {
    let d = tmp("wgsl");
    let wgsl = d.join("wgsl");
    std::fs::create_dir_all(&wgsl).unwrap();
    let good = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/wgsl/erp_to_cubemap.wgsl")).unwrap();
    // Break line 26 (the `let s = params.size;` line) by dropping its semicolon.
    let broken: Vec<String> =
        good.lines().map(|l| if l.trim() == "let s = params.size;" { l.replace(';', "") } else { l.to_string() }).collect();
    let line = good.lines().position(|l| l.trim() == "let s = params.size;").unwrap() + 1;
    std::fs::write(wgsl.join("erp_to_cubemap.wgsl"), broken.join("\n")).unwrap();
    let input = d.join("p.jpg");
    write_jpeg(&input, 64, 32);
    let o = bin().arg("--wgsl-dir").arg(&wgsl).arg("cubemap").arg(&input).arg("-o").arg(d.join("out")).output().unwrap();
    let e = error_line(&o);
    let at = format!("{}:", wgsl.join("erp_to_cubemap.wgsl").display());
    assert!(e.contains(&at), "{e}");
    // The error points at the broken line or the token right after it.
    let reported: usize = e.split(&at).nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert!(reported == line || reported == line + 1, "line {reported}, broke {line}: {e}");
    // The same through the environment variable.
    let o = bin().env("IM360_WGSL_DIR", &wgsl).arg("cubemap").arg(&input).arg("-o").arg(d.join("out")).output().unwrap();
    assert!(error_line(&o).contains(&at));
}

#[test]
fn info_and_bench_json_work() {
    let o = bin().args(["info", "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["limits"]["max_storage_buffer_binding_size"].as_u64().unwrap() > 0);
    let o = bin().args(["bench", "--json", "--shrink", "8", "--reps", "2", "--cpu-reps", "1"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["results"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["kernel"].as_str().unwrap()).collect();
    for k in [
        "erp_to_cubemap",
        "erp_to_perspective",
        "cubemap_to_erp",
        "erp_downsample",
        "erp_rotate",
        "trace_erp",
        "match_descriptors",
        "gaussian_blur",
        "downsample2",
        "gray_from_rgba8",
        "dog_extrema",
        "sift_describe",
        "marching_cubes",
        "scan",
        "hash_encode",
        "hash_encode_backward_cas",
        "mlp_forward",
        "volume_render (+ backward)",
        "adam",
        "field_train_step",
        "mvs_sweep",
        "mvs_consistency",
        "iota",
    ] {
        assert!(names.contains(&k), "{k} missing from bench: {names:?}");
    }
    for r in rows {
        assert!(r["gpu_median_ms"].as_f64().unwrap() > 0.0, "{r}");
        // A whole training step has no CPU twin; its row says so, and has no ratio.
        match r["cpu_median_ms"].as_f64() {
            Some(c) => assert!(c > 0.0, "{r}"),
            None => assert!(r["size"].as_str().unwrap().contains("no CPU twin") && r["speedup"].is_null(), "{r}"),
        }
    }
}

#[test]
fn scene_preset_writes_a_capture_and_eval_scores_it() {
    let d = tmp("scene");
    let out = d.join("tiny");
    let o = tiny_scene(&out, "64");
    assert!(String::from_utf8_lossy(&o.stdout).contains("panoramas"));
    // Two of its views alone: the same poses and pixels, and gt.json and
    // pairs.txt of those two only.
    let two = d.join("two");
    let o =
        bin().args(["scene", "--preset", "tiny", "--width", "64", "--views", "pano_002,pano_005.png", "-o"]).arg(&two).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let (all, some) = (
        im360::scene::capture::gt::GroundTruth::load(&out.join("gt.json")).unwrap(),
        im360::scene::capture::gt::GroundTruth::load(&two.join("gt.json")).unwrap(),
    );
    let names: Vec<&str> = some.images.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, ["pano_002.png", "pano_005.png"]);
    for i in &some.images {
        let full = all.images.iter().find(|j| j.name == i.name).unwrap();
        assert!(full.pose().rotation_angle_to(&i.pose()) < 1e-12 && (full.pose().translation - i.pose().translation).length() < 1e-12);
        let png = |root: &Path| std::fs::read(root.join("images").join(&i.name)).unwrap();
        assert!(png(&out) == png(&two), "{} differs from the full scene's render", i.name);
    }
    assert!(std::fs::read_to_string(two.join("pairs.txt")).unwrap().lines().all(|l| l.split(' ').all(|n| names.contains(&n))));
    // The ground truth as a COLMAP model scores 100 against itself.
    let gt = im360::scene::capture::gt::GroundTruth::load(&out.join("gt.json")).unwrap();
    let model = im360::scene::colmap::ColmapModel {
        cameras: vec![im360::scene::colmap::ColmapCamera::erp(1, 64, 32)],
        images: gt
            .images
            .iter()
            .enumerate()
            .map(|(k, i)| im360::scene::colmap::ColmapImage {
                id: k as u32 + 1,
                camera_id: 1,
                name: i.name.clone(),
                pose: i.pose(),
                points2d: vec![],
            })
            .collect(),
        points: vec![],
    };
    im360::export::colmap::write_text(&d.join("model"), &model).unwrap();
    let o = bin()
        .arg("eval")
        .arg("--gt")
        .arg(&out)
        .arg("--model")
        .arg(d.join("model"))
        .arg("--mesh")
        .arg(out.join("mesh_gt.ply"))
        .args(["--samples", "2000"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["poses"]["auc"][2].as_f64().unwrap().round(), 100.0, "{v}");
    assert_eq!(v["geometry"]["fscore"].as_f64().unwrap(), 1.0, "{v}");
    // A model and its mesh in another frame (a similarity away, as SfM's
    // would be) score the same once --align brings the mesh back.
    let (scale, rot, shift) = (2.5, glam::DMat3::from_rotation_y(0.7), glam::DVec3::new(1.0, -2.0, 0.5));
    let mut moved = model.clone();
    for im in &mut moved.images {
        let r = im.pose.rotation * rot.transpose();
        im.pose = im360::scene::camera::Pose::new(r, scale * im.pose.translation - r * shift);
    }
    im360::export::colmap::write_text(&d.join("moved"), &moved).unwrap();
    let mut mesh = im360::export::ply::read(&out.join("mesh_gt.ply")).unwrap();
    for v in &mut mesh.vertices {
        *v = (scale * (rot * v.as_dvec3()) + shift).as_vec3();
    }
    im360::export::ply::write(&d.join("moved.ply"), &mesh).unwrap();
    let eval_moved = |align: bool| {
        let mut c = bin();
        c.arg("eval").arg("--gt").arg(&out).arg("--mesh").arg(d.join("moved.ply")).args(["--samples", "2000"]);
        if align {
            c.arg("--align").arg(d.join("moved"));
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let v = eval_moved(true);
    assert!(v["geometry"]["fscore"].as_f64().unwrap() > 0.99, "{v}");
    assert!((v["geometry"]["alignment"]["scale"].as_f64().unwrap() - 1.0 / scale).abs() < 1e-6, "{v}");
    assert!(v["geometry"]["alignment"]["rms_centre_error_m"].as_f64().unwrap() < 1e-6, "{v}");
    assert!(eval_moved(false)["geometry"]["fscore"].as_f64().unwrap() < 0.5);
    // Images against themselves: SSIM 1, and PSNR at the report's 100 dB cap.
    let o = bin().arg("eval").arg("--images").arg(out.join("test")).arg("--reference").arg(out.join("test")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!((v["images"]["ssim"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{v}");
    assert_eq!(v["images"]["psnr"].as_f64().unwrap(), 100.0, "{v}");
}

#[test]
fn bad_scene_specs_and_eval_inputs_are_refused() {
    let d = tmp("badscene");
    let e = error_line(&bin().args(["scene", "--preset", "castle", "-o"]).arg(d.join("o")).output().unwrap());
    assert!(e.contains("unknown preset") && e.contains("tiny"), "{e}");
    let e = error_line(&bin().args(["scene", "--preset", "tiny", "--views", "pano_002,pano_99", "-o"]).arg(d.join("o")).output().unwrap());
    assert!(e.contains("no view \"pano_99\"") && e.contains("pano_000"), "{e}");
    let e = error_line(&bin().arg("match").arg(&d).args(["-o"]).arg(d.join("m")).args(["--full-parallax-deg", "nan"]).output().unwrap());
    assert!(e.contains("--full-parallax-deg NaN") && e.contains("finite angle"), "{e}");
    let spec = d.join("s.toml");
    std::fs::write(&spec, "name = 'x'\n[[rooms]]\nname = 'a'\nmin = [0, 0]\nsize = [0.5, 3]\n").unwrap();
    let e = error_line(&bin().arg("scene").arg(&spec).arg("-o").arg(d.join("o")).output().unwrap());
    assert!(e.contains("s.toml") && e.contains("at least 1.2 m"), "{e}");
    std::fs::write(&spec, "name = 'x'\nrooms = 3\n").unwrap();
    let e = error_line(&bin().arg("scene").arg(&spec).arg("-o").arg(d.join("o")).output().unwrap());
    assert!(e.contains("s.toml") && e.contains("invalid scene spec"), "{e}");
    let e = error_line(&bin().arg("eval").arg("--gt").arg(d.join("nope.json")).arg("--model").arg(&d).output().unwrap());
    assert!(e.contains("nope.json") && e.contains("no such file"), "{e}");
    let e = error_line(&bin().arg("eval").output().unwrap());
    assert!(e.contains("nothing to evaluate"), "{e}");
}

#[test]
fn match_and_sfm_commands_write_a_colmap_model_that_eval_and_pycolmap_read() {
    let d = tmp("match");
    let cap = d.join("cap");
    tiny_scene(&cap, "512");
    let o = bin().arg("match").arg(&cap).arg("-o").arg(d.join("m")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("7 images, 10 pairs") && summary.contains("tracks"), "{summary}");
    assert!(d.join("m/tracks.txt").is_file() && d.join("m/pairs_verified.txt").is_file() && d.join("m/match_report.json").is_file());
    // sfm resumes from the match outputs and writes a COLMAP model that eval reads.
    let o = bin().arg("sfm").arg(&cap).arg("-o").arg(d.join("m")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("reusing the matches"), "{}", stderr(&o));
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("m/sfm_report.json")).unwrap()).unwrap();
    assert_eq!(s["matches"], "reused", "{s}");
    let registered = s["registered"].as_u64().unwrap() as usize;
    assert!(registered >= 2, "{s}");
    let o = bin().arg("eval").arg("--gt").arg(&cap).arg("--model").arg(d.join("m/sfm")).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    check_colmap_text(&d.join("m/sfm"), registered, s["points"].as_u64().unwrap() as usize);
    assert!(d.join("m/sfm/points3D.ply").is_file());
    // The cubemap rig: six faces per registered panorama, one frame each, and its images on disk.
    let rig = d.join("m/sfm/cubemap");
    let lines = |f: &str| std::fs::read_to_string(rig.join(f)).unwrap().lines().filter(|l| !l.starts_with('#')).count();
    assert_eq!((lines("cameras.txt"), lines("rigs.txt"), lines("frames.txt")), (6, 1, registered));
    assert_eq!(lines("images.txt"), 2 * 6 * registered);
    assert_eq!(std::fs::read_dir(rig.join("images/posz")).unwrap().count(), registered);
    let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("m/transforms.json")).unwrap()).unwrap();
    assert_eq!(t["camera_model"], "EQUIRECTANGULAR");
    assert_eq!(t["frames"].as_array().unwrap().len(), registered);
    // pycolmap 4.x, where it is installed, loads the model as it is.
    if std::process::Command::new("python3").args(["-c", "import pycolmap"]).output().is_ok_and(|o| o.status.success()) {
        for (model, extra, images) in [("m/sfm", vec![], registered), ("m/sfm/cubemap", vec!["--camera-model", "PINHOLE"], 6 * registered)]
        {
            let o = std::process::Command::new("python3")
                .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tools/check_colmap_model.py"))
                .arg(d.join(model))
                .args(extra)
                .arg("--images")
                .arg(images.to_string())
                .output()
                .unwrap();
            assert!(o.status.success(), "pycolmap, {model}: {}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
        }
    } else {
        eprintln!("pycolmap is not installed: the COLMAP model was checked by format only");
    }
    // Bad requests: one error line naming the cause, exit 1.
    let pairs = d.join("pairs.txt");
    std::fs::write(&pairs, "pano_000.png pano_001.png\npano_000.png nobody.png\n").unwrap();
    let o = bin().arg("match").arg(&cap).arg("-o").arg(d.join("m3")).arg("--pairs").arg(&pairs).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let e = error_line(&o);
    assert!(e.contains("pairs.txt:2") && e.contains("nobody.png"), "{e}");
    let e = error_line(&bin().arg("match").arg(d.join("nothing")).arg("-o").arg(d.join("m5")).output().unwrap());
    assert!(e.contains("not a capture folder"), "{e}");
}

/// The invariants of a COLMAP text model that COLMAP's reader checks: four
/// camera params for EQUIRECTANGULAR (W H W H), two lines per image, and
/// every track entry naming a keypoint that names the point back.
fn check_colmap_text(dir: &std::path::Path, images: usize, points: usize) {
    let cams = std::fs::read_to_string(dir.join("cameras.txt")).unwrap();
    for l in cams.lines().filter(|l| !l.starts_with('#')) {
        let w: Vec<&str> = l.split_whitespace().collect();
        assert_eq!(w[1], "EQUIRECTANGULAR");
        assert_eq!(w.len(), 6, "{l}");
        assert_eq!((w[2], w[3]), (w[4], w[5]));
    }
    let text = std::fs::read_to_string(dir.join("images.txt")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), 2 * images);
    let mut keypoints: std::collections::HashMap<u64, Vec<i64>> = Default::default();
    for pair in lines.chunks(2) {
        let id: u64 = pair[0].split_whitespace().next().unwrap().parse().unwrap();
        let w: Vec<&str> = pair[1].split_whitespace().collect();
        assert_eq!(w.len() % 3, 0);
        keypoints.insert(id, w.chunks(3).map(|c| c[2].parse().unwrap()).collect());
    }
    let text = std::fs::read_to_string(dir.join("points3D.txt")).unwrap();
    let mut n = 0;
    for l in text.lines().filter(|l| !l.starts_with('#')) {
        let w: Vec<&str> = l.split_whitespace().collect();
        let id: i64 = w[0].parse().unwrap();
        let track = &w[8..];
        assert!(track.len() >= 4 && track.len().is_multiple_of(2), "{l}");
        for c in track.chunks(2) {
            let (img, k): (u64, usize) = (c[0].parse().unwrap(), c[1].parse().unwrap());
            assert_eq!(keypoints[&img][k], id, "point {id}: image {img} keypoint {k}");
        }
        n += 1;
    }
    assert_eq!(n, points);
    assert!(n > 0);
}

/// The geometry command's flags reach the stage (the stage itself is
/// tested on the library, `tests/pipeline.rs`), and its errors are one line.
#[test]
fn geometry_command_trains_resumes_and_refuses_bad_numbers() {
    let d = tmp("geometry");
    let cap = d.join("tiny");
    tiny_scene(&cap, "64");
    let out = d.join("out");
    let small = ["--rays", "64", "--samples", "16", "--face-size", "16", "--levels", "4", "--log2-table", "12", "--voxel", "0.1"];
    // `kill_at`: the fault-injection point at which the command kills itself.
    let run_killed = |iterations: &str, extra: &[&str], kill_at: &str| {
        let mut c = bin();
        if !kill_at.is_empty() {
            c.env("IM360_KILL_AT", kill_at);
        }
        c.arg("-v").arg("geometry").arg(&out).arg("--capture").arg(&cap).arg("--gt").args(small);
        c.args(["--iterations", iterations]).args(extra).output().unwrap()
    };
    let run = |iterations: &str, extra: &[&str]| run_killed(iterations, extra, "");
    let priors = ["--priors", cap.to_str().unwrap(), "--checkpoint-every", "2"];
    let o = run("4", &priors);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("after 4 steps"), "{}", String::from_utf8_lossy(&o.stdout));
    // Killed after its fifth step, the same command resumes at the checkpoint of its fourth.
    let killed = run_killed("8", &priors, "geometry.step:5");
    assert!(stderr(&killed).contains("killed at geometry.step:5"), "{}", stderr(&killed));
    let o = run("8", &priors);
    assert!(stderr(&o).contains("resuming from step 4"), "{}", stderr(&o));
    let e = error_line(&run("6", &["--force", "--lr=NaN"]));
    assert!(e.contains("--lr must be a positive number"), "{e}");
    let e = error_line(&bin().arg("geometry").arg(d.join("none")).arg("--capture").arg(&cap).output().unwrap());
    assert!(e.contains("run `im360-gpu sfm` first, or pass --gt"), "{e}");
}

#[test]
fn priors_command_writes_the_priors_and_their_report() {
    let d = tmp("priors");
    let cap = d.join("tiny");
    tiny_scene(&cap, "64");
    let out = d.join("out");
    let o = bin().arg("priors").arg(&out).arg("--capture").arg(&cap).args(["--gt", "--prior-width", "32"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("views at 32x16"), "{}", String::from_utf8_lossy(&o.stdout));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("priors/report.json")).unwrap()).unwrap();
    assert_eq!(report["poses"], "gt", "{report}");
    let e = error_line(&bin().arg("priors").arg(d.join("none")).arg("--capture").arg(&cap).output().unwrap());
    assert!(e.contains("run `im360-gpu sfm` first, or pass --gt"), "{e}");
}

/// The texture and render commands end to end; the GLB passes the Khronos
/// validator where .ci/run (or `npm install --prefix tools gltf-validator`)
/// set it up. The stages themselves are tested on the library.
#[test]
fn texture_and_render_commands_write_a_valid_glb_and_refuse_bad_input() {
    let d = tmp("texture");
    let cap = d.join("tiny");
    tiny_scene(&cap, "64");
    let out = d.join("out");
    let mesh = cap.join("mesh_gt.ply");
    let run = |extra: &[&str]| bin().arg("texture").arg(&out).arg("--capture").arg(&cap).args(extra).output().unwrap();
    let o = run(&["--gt", "--mesh", mesh.to_str().unwrap(), "--atlas-size", "128", "--iterations", "4", "--view-size", "16"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("held-out PSNR"), "{}", String::from_utf8_lossy(&o.stdout));
    let glb_path = out.join("texture/mesh.glb");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    if root.join("tools/node_modules/gltf-validator").is_dir() {
        let v = Command::new("node").arg(root.join("tools/validate_gltf.cjs")).arg(&glb_path).output().unwrap();
        assert!(v.status.success(), "the glTF validator reports errors: {}", String::from_utf8_lossy(&v.stdout));
        let report: serde_json::Value = serde_json::from_slice(&v.stdout).unwrap();
        assert_eq!(report["errors"], 0, "{report}");
    } else {
        eprintln!("gltf-validator is not installed: mesh.glb is checked by the gltf crate only");
    }
    let png = d.join("render.png");
    let r = bin().arg("render").arg(&out).args(["--pose", "1,0,0,0,0,0,0", "--pinhole", "40x30", "-o"]).arg(&png).output().unwrap();
    assert!(r.status.success(), "{}", stderr(&r));
    assert_eq!(image::open(&png).unwrap().width(), 40);
    let e = error_line(&bin().arg("render").arg(&out).args(["--pose", "1,0,0"]).output().unwrap());
    assert!(e.contains("seven"), "{e}");
    let e = error_line(&run(&["--gt", "--mesh", mesh.to_str().unwrap(), "--lambda=-1"]));
    assert!(e.contains("--lambda must be zero or positive"), "{e}");
    let e = error_line(&run(&["--gt"]));
    assert!(e.contains("no mesh to texture") && e.contains("geometry"), "{e}");
}

/// A headless browser, where one is installed (.ci/run installs Debian's
/// `chromium` and sets IM360_REQUIRE_BROWSER, so that CI cannot skip it).
fn browser() -> Option<&'static str> {
    let found = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| Command::new(b).arg("--version").output().is_ok_and(|o| o.status.success()));
    if found.is_none() {
        assert!(std::env::var_os("IM360_REQUIRE_BROWSER").is_none(), "IM360_REQUIRE_BROWSER is set but no chromium runs");
        eprintln!("no chromium: report.html is checked as text only");
    }
    found
}

/// report.html is one self-contained file (no scripts, nothing fetched)
/// with the top view, the stages and renders; in a headless browser it
/// renders to a page that is not blank, with the red camera markers drawn.
fn check_report_html(path: &Path, cameras: usize) {
    let html = std::fs::read_to_string(path).unwrap();
    assert!(html.contains("<svg id=\"topview\"") && html.contains("<h2>Stages</h2>"), "{html:.400}");
    assert_eq!(html.matches(r##"fill="#d33a2c""##).count(), cameras, "one marker per camera");
    assert!(html.contains("src=\"data:image/jpeg;base64,"), "renders are inline");
    assert!(!html.contains("<script") && !html.contains("src=\"http") && !html.contains("href="), "not self-contained");
    let Some(b) = browser() else { return };
    let shot = path.with_file_name("screenshot.png");
    let o = Command::new(b)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1000,1200"])
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", path.display()))
        .output()
        .unwrap();
    assert!(shot.is_file(), "{b} wrote no screenshot: {}", stderr(&o));
    let img = image::open(&shot).unwrap().to_rgb8();
    let n = (img.width() * img.height()) as usize;
    let inked = img.pixels().filter(|p| p.0.iter().any(|&c| c < 230)).count();
    let red = img.pixels().filter(|p| p.0[0] > 180 && p.0[1] < 100 && p.0[2] < 90).count();
    let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(inked > n / 50, "blank page: {inked} of {n} pixels inked");
    assert!(red > 20 * cameras, "the camera markers are not drawn: {red} red pixels");
    assert!(colours.len() > 200, "{} colours: the renders are not shown", colours.len());
}

#[test]
fn run_maps_a_generated_capture_skips_what_is_done_and_refuses_bad_configs() {
    let d = tmp("run");
    let out = d.join("out");
    let cfg = d.join("small.toml");
    // Small enough for a test: ground-truth poses (no sfm), a 64-wide
    // capture, a few geometry steps and texture iterations.
    std::fs::write(
        &cfg,
        "[scene]\nwidth = 64\n\n[geometry]\niterations = 6\nrays = 64\nsamples = 16\nface-size = 16\nlog2-table = 12\nvoxel = 0.1\n\n\
         [texture]\niterations = 4\nview-size = 16\natlas-size = 128\nmip-levels = 2\nmax-faces = 400\n",
    )
    .unwrap();
    let run = |extra: &[&str]| {
        bin().args(["run", "--preset", "tiny", "--gt", "--config"]).arg(&cfg).arg("-o").arg(&out).args(extra).output().unwrap()
    };
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["capture/gt.json", "geometry/mesh.ply", "texture/mesh.glb", "texture/appearance.json", "report.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let report = |_: ()| -> serde_json::Value { serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap() };
    let r = report(());
    check_report_html(&out.join("report.html"), 7);
    assert!(r["metrics"]["geometry"]["fscore"].is_number(), "metrics against mesh_gt.ply: {r}");
    assert!(r["stages"].as_array().unwrap().iter().all(|s| s["peak_rss_bytes"].as_u64().is_some_and(|b| b > 1 << 20)), "{r}");
    assert!(
        r["stages"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["start_rss_bytes"].as_u64().is_some_and(|b| b > 1 << 20 && b <= s["peak_rss_bytes"].as_u64().unwrap())),
        "each stage began with some memory resident, and at most its peak: {r}"
    );
    let status: Vec<&str> = r["stages"].as_array().unwrap().iter().map(|s| s["status"].as_str().unwrap()).collect();
    assert_eq!(status, ["ran", "ran", "ran"], "{r}");
    assert_eq!(r["stages"][1]["report"]["iterations"], 6, "the config's geometry flags were not used: {r}");
    assert_eq!(r["stages"][2]["report"]["stages"]["diffuse_specular"]["optimisation"]["mip_levels"], 2, "{r}");
    // The mesh was simplified to the config's face budget before texturing
    // (geometry's own mesh.ply keeps every face).
    let simplified = &r["stages"][2]["report"]["simplified"];
    assert!(simplified["from_faces"].as_u64().unwrap() > 400 && simplified["faces"].as_u64().unwrap() <= 400, "{r}");
    assert_eq!(r["stages"][2]["report"]["faces"], simplified["faces"]);
    assert_eq!(simplified["from_faces"], r["stages"][1]["report"]["faces"]);
    let first = r.clone();
    // Again: everything is there, so nothing runs, and the outputs stay;
    // the report keeps what each stage cost when it ran.
    let before = std::fs::metadata(out.join("texture/mesh.glb")).unwrap().modified().unwrap();
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(());
    assert!(r["stages"].as_array().unwrap().iter().all(|s| s["status"] == "skipped"), "{r}");
    for (now, then) in r["stages"].as_array().unwrap().iter().zip(first["stages"].as_array().unwrap()) {
        assert_eq!(now["measured_in"], "an earlier run", "{r}");
        assert_eq!((&now["seconds"], &now["peak_rss_bytes"]), (&then["seconds"], &then["peak_rss_bytes"]), "{r}");
        assert_eq!(now["start_rss_bytes"], then["start_rss_bytes"], "{r}");
    }
    assert_eq!(std::fs::metadata(out.join("texture/mesh.glb")).unwrap().modified().unwrap(), before);
    // A stage whose outputs are gone is the one redone.
    std::fs::remove_file(out.join("texture/appearance.json")).unwrap();
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let status: Vec<String> = report(())["stages"].as_array().unwrap().iter().map(|s| s["status"].as_str().unwrap().to_string()).collect();
    assert_eq!(status, ["skipped", "skipped", "ran"]);
    // --force redoes every stage, geometry from scratch rather than from its checkpoint.
    let o = run(&["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(());
    assert!(r["stages"].as_array().unwrap().iter().all(|s| s["status"] == "ran"), "{r}");
    // A resumed run whose checkpoint is at the last step trains nothing and reports no loss.
    assert!(r["stages"][1]["report"]["final_color_l1"].is_number(), "geometry resumed under --force: {r}");
    // Bad configs: an unknown flag, a table that is no stage, a flag run
    // sets itself, and not TOML; each named with the file, before any work.
    for (text, want) in [
        ("[texture]\niteratons = 5\n", "iteratons"),
        ("[textures]\niterations = 5\n", "no stage"),
        ("[geometry]\ncapture = \"x\"\n", "sets this itself"),
        ("[geometry\n", "not TOML"),
    ] {
        let bad = d.join("bad.toml");
        std::fs::write(&bad, text).unwrap();
        let o = bin().args(["run", "--preset", "tiny", "--gt", "--config"]).arg(&bad).arg("-o").arg(d.join("bad")).output().unwrap();
        let e = error_line(&o);
        assert!(e.contains("bad.toml") && e.contains(want), "{text:?}: {e}");
        assert!(!d.join("bad/capture").exists(), "{text:?}: work started before the config was checked");
    }
    let e = error_line(&bin().args(["run"]).arg(d.join("nope")).arg("-o").arg(d.join("o2")).output().unwrap());
    assert!(e.contains("no such capture"), "{e}");
}

fn match_capture(cap: &Path, out: &Path, extra: &[&str]) -> Output {
    bin().arg("match").arg(cap).arg("-o").arg(out).args(extra).output().unwrap()
}

#[test]
fn every_command_that_opens_a_capture_refuses_an_empty_or_missing_images_folder() {
    let d = tmp("captures");
    let empty = d.join("empty");
    std::fs::create_dir_all(empty.join("images")).unwrap();
    for stage in ["match", "sfm", "run"] {
        let o = bin().arg(stage).arg(&empty).arg("-o").arg(d.join("o")).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{stage}: {}", stderr(&o));
        let e = error_line(&o);
        assert!(e.contains("images") && e.contains("no JPEG or PNG"), "{stage}: {e}");
    }
    let e = error_line(&bin().arg("sfm").arg(&d).arg("-o").arg(d.join("o")).output().unwrap());
    assert!(e.contains("no images/ folder"), "{e}");
}

#[test]
fn run_refuses_an_output_it_cannot_write() {
    let d = tmp("run-unwritable");
    let cap = small_capture(&d, 2);
    let blocker = d.join("blocker");
    std::fs::write(&blocker, b"x").unwrap();
    let e = error_line(&bin().arg("run").arg(&cap).arg("-o").arg(blocker.join("out")).output().unwrap());
    assert!(e.contains("blocker") && e.contains("cannot create"), "{e}");
    // A read-only output folder (root ignores permissions, so only where they bite).
    let ro = d.join("ro");
    std::fs::create_dir_all(&ro).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(ro.join("probe"), b"x").is_err() {
        let e = error_line(&bin().arg("run").arg(&cap).arg("-o").arg(ro.join("out")).output().unwrap());
        assert!(e.contains("ro") && e.contains("cannot"), "{e}");
    }
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
}

/// Every file under `dir` with its bytes, and every folder (as an empty entry).
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                out.push((p.clone(), vec![]));
                todo.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_refused_or_failed_command_leaves_the_output_folder_as_it_found_it() {
    let d = tmp("tidy");
    let cap = small_capture(&d, 3);
    // A refusal found after the folder would have been made: no folder.
    std::fs::write(d.join("bad_pairs.txt"), "p0.png p1.png\np0.png zebra.png\n").unwrap();
    let out = d.join("m");
    let o = match_capture(&cap, &out, &["--pairs", d.join("bad_pairs.txt").to_str().unwrap()]);
    assert!(error_line(&o).contains("zebra.png"));
    assert!(!out.exists(), "the refused match left {}", out.display());
    // An earlier run's outputs stay as they were, byte for byte, and no folder is added.
    let o = match_capture(&cap, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = tree(&out);
    let o = match_capture(&cap, &out, &["--pairs", d.join("bad_pairs.txt").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(tree(&out) == before, "the refused match changed its output folder");
    let o = bin().arg("texture").arg(&out).arg("--capture").arg(&cap).args(["--gt"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(tree(&out) == before, "the failed texture changed the output folder");
    // A bad render request writes nothing where its image would go.
    let before = tree(&d);
    let o =
        bin().arg("render").arg(&out).args(["--pose", "1,0,0,0,0,0,0", "--erp-width", "3", "-o"]).arg(d.join("x.png")).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(tree(&d) == before, "the refused render wrote into {}", d.display());
}

#[test]
fn a_write_cut_short_by_a_file_size_limit_names_the_file_and_keeps_the_earlier_outputs() {
    let d = tmp("ulimit");
    let cap = d.join("cap");
    let o = bin().args(["scene", "--preset", "tiny", "--width", "64", "--views", "pano_000,pano_001", "-o"]).arg(&cap).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let before = tree(&cap);
    // Again, under a limit of 4 KiB a file: the panoramas do not fit.
    let o = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "ulimit -f 4 && exec {} scene --preset tiny --width 64 --views pano_000,pano_001 -o {}",
            env!("CARGO_BIN_EXE_im360-gpu"),
            cap.display()
        ))
        .env_remove("IM360_WGSL_DIR")
        .output()
        .unwrap();
    let e = error_line(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains(&cap.display().to_string()) && e.contains("cannot write") && e.contains("too large"), "{e}");
    // The outputs stay byte for byte; the fingerprint that vouched for them
    // is withdrawn (the stage had begun to rewrite them), so the next run redoes it.
    let outputs = |t: Vec<(PathBuf, Vec<u8>)>| -> Vec<(PathBuf, Vec<u8>)> {
        t.into_iter().filter(|(p, _)| !p.ends_with("fingerprint.json")).collect()
    };
    assert!(outputs(tree(&cap)) == outputs(before), "the cut write changed the earlier outputs or left a temporary file");
}

#[test]
fn ctrl_c_in_geometry_checkpoints_and_the_same_command_resumes() {
    let d = tmp("ctrl-c");
    let out = d.join("out");
    let config = |iterations: usize| {
        let cfg = d.join(format!("c{iterations}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "[scene]\nwidth = 64\n\n[geometry]\niterations = {iterations}\ncheckpoint-every = 2\nrays = 64\nsamples = 16\nface-size = 16\n\
                 log2-table = 12\nvoxel = 0.1\n\n[texture]\niterations = 2\nview-size = 16\natlas-size = 128\n"
            ),
        )
        .unwrap();
        cfg
    };
    let run = |cfg: &Path| {
        let mut c = bin();
        c.args(["run", "--preset", "tiny", "--gt", "--config"]).arg(cfg).arg("-o").arg(&out);
        c
    };
    // Enough steps that Ctrl-C comes first (a step takes a tenth of a second or more here).
    let mut child = run(&config(60)).stderr(std::process::Stdio::piped()).stdout(std::process::Stdio::null()).spawn().unwrap();
    let ckpt = out.join("geometry/checkpoint.bin");
    let t0 = std::time::Instant::now();
    while !ckpt.is_file() {
        assert!(t0.elapsed().as_secs() < 600, "no checkpoint after 10 minutes");
        assert!(child.try_wait().unwrap().is_none(), "run ended before its first checkpoint");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let k = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(k.success());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {err}"));
    assert!(line.contains("interrupted at step") && line.contains("checkpoint.bin") && line.contains("again to resume"), "{line}");
    assert!(!out.join("geometry/mesh.ply").exists() && !out.join("report.json").exists());
    // The step it stopped at, from "interrupted at step N of ...".
    let step: usize = line.split("at step ").nth(1).and_then(|t| t.split_whitespace().next()).and_then(|n| n.parse().ok()).unwrap();
    assert!(step >= 2, "{line}");
    // The same run again skips the capture and picks geometry up at that step.
    let o = run(&config(60)).output().unwrap();
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains(&format!("resuming from step {step}")), "{err}");
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let status: Vec<&str> = r["stages"].as_array().unwrap().iter().map(|s| s["status"].as_str().unwrap()).collect();
    assert_eq!(status, ["skipped", "ran", "ran"], "{r}");
    assert_eq!(r["stages"][1]["report"]["iterations"], 60, "{r}");
    assert_eq!(r["stages"][1]["report"]["resumed_from_step"], step, "{r}");
}

/// The outputs a finished run is judged by.
const RUN_OUTPUTS: [&str; 6] =
    ["sfm/cameras.txt", "sfm/images.txt", "sfm/points3D.txt", "geometry/mesh.ply", "texture/mesh.glb", "texture/appearance.json"];

#[test]
fn a_run_killed_inside_each_stage_resumes_to_the_outputs_of_an_uninterrupted_one() {
    let d = tmp("kill");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        "[scene]\nwidth = 256\n\n[geometry]\niterations = 6\ncheckpoint-every = 2\nrays = 64\nsamples = 16\nface-size = 16\n\
         log2-table = 12\nvoxel = 0.1\n\n[texture]\niterations = 4\nview-size = 16\natlas-size = 128\nmip-levels = 2\nmax-faces = 400\n",
    )
    .unwrap();
    let run = |out: &Path, kill_at: Option<&str>| {
        let mut c = bin();
        c.args(["run", "--preset", "tiny", "--config"]).arg(&cfg).arg("-o").arg(out);
        if let Some(k) = kill_at {
            c.env("IM360_KILL_AT", k);
        }
        c.output().unwrap()
    };
    let whole = d.join("whole");
    let o = run(&whole, None);
    assert!(o.status.success(), "{}", stderr(&o));
    // One folder, killed (SIGKILL) at a point inside each stage in turn,
    // each run resuming the one before.
    let out = d.join("killed");
    for point in ["match.batch:2", "sfm.register:3", "geometry.step:5", "texture.iteration:2", "write:mesh.glb:1", "write:report.json:1"] {
        let o = run(&out, Some(point));
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(o.status.signal(), Some(9), "{point}: not killed: {}", stderr(&o));
        assert!(stderr(&o).contains(&format!("killed at {point}")), "{point}: {}", stderr(&o));
    }
    let o = run(&out, None);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in RUN_OUTPUTS {
        assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap(), "{f} differs from the uninterrupted run's");
    }
    // The killed writes' temporary files are swept by the next run.
    let left: Vec<PathBuf> = tree(&out).into_iter().map(|(p, _)| p).filter(|p| p.to_string_lossy().contains(".tmp-")).collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn two_match_processes_sharing_one_pair_cache_end_with_the_outputs_of_one() {
    let d = tmp("two-matches");
    let cap = d.join("cap");
    tiny_scene(&cap, "256");
    let solo = d.join("solo");
    assert!(match_capture(&cap, &solo, &[]).status.success());
    let shared = d.join("shared");
    let spawn = || bin().arg("match").arg(&cap).arg("-o").arg(&shared).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let (a, b) = (spawn(), spawn());
    for c in [a, b] {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    for f in ["tracks.txt", "two_view.json", "pairs_verified.txt"] {
        assert!(std::fs::read(solo.join(f)).unwrap() == std::fs::read(shared.join(f)).unwrap(), "{f} differs from a lone process's");
    }
    // The cache holds every pair, readable: a third run takes all of them.
    let o = match_capture(&cap, &shared, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(shared.join("match_report.json")).unwrap()).unwrap();
    assert_eq!(r["reused"]["pairs"], r["pairs"], "{r}");
}

/// Bad shards are refused by the flag's parser; the shards themselves are
/// tested on the library (`tests/pipeline.rs`).
#[test]
fn bad_shard_flags_are_refused() {
    let d = tmp("shards");
    for (args, says) in [(vec!["--shard", "3/3"], "INDEX/COUNT"), (vec!["--shard", "x"], "INDEX/COUNT")] {
        let o = match_capture(&d, &d.join("bad"), &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
}
