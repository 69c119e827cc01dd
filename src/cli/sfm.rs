use super::matches::{self, MatchArgs};
use anyhow::{bail, Context, Result};
use im360::export::colmap::{self, ColmapCamera, ColmapImage, ColmapModel, ColmapPoint};
use im360::gpu::{GpuContext, GpuOptions};
use im360::scene::camera::{Erp, Pose};
use im360::scene::capture::Capture;
use im360::sfm::external;
use im360::sfm::mapper::{self, MapperOptions, PairBearings, PairGeometry};
use im360::sfm::{bundle, tracks, triangulation};
use serde_json::json;
use std::time::Instant;

#[derive(clap::Args)]
pub struct SfmArgs {
    #[command(flatten)]
    pub matching: MatchArgs,
    /// Match every pair again even when OUT already holds the matches of
    /// these options, pairs and images (and not from OUT/pair_cache or
    /// OUT/feature_cache: implies --fresh).
    #[arg(long)]
    pub rematch: bool,
    /// Cube face size of the PINHOLE rig export in OUT/sfm/cubemap (0: no export) [default: width / 4].
    #[arg(long)]
    pub cubemap_size: Option<u32>,
}

/// The verified pairs, and how many were left out as pure rotations.
fn load_two_view(path: &std::path::Path, names: &[String]) -> Result<(Vec<PairGeometry>, usize)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let arr = v.as_array().with_context(|| format!("{}: expected a list of pairs", path.display()))?;
    let idx = |n: &serde_json::Value| -> Result<usize> {
        let n = n.as_str().context("image name is not a string")?;
        names.iter().position(|x| x == n).with_context(|| format!("{}: unknown image {n:?}", path.display()))
    };
    let mut out = vec![];
    let mut rotations = 0;
    for p in arr {
        if p["pure_rotation"].as_bool() == Some(true) {
            rotations += 1;
            log::warn!(
                "{} - {}: the cameras only turned (or moved too little), so the pair gives no relative pose to map from",
                p["a"].as_str().unwrap_or("?"),
                p["b"].as_str().unwrap_or("?")
            );
            continue;
        }
        let q: Vec<f64> =
            serde_json::from_value(p["b_from_a"]["qvec_wxyz"].clone()).with_context(|| format!("{}: bad qvec", path.display()))?;
        let t: Vec<f64> = serde_json::from_value(p["b_from_a"]["t"].clone()).with_context(|| format!("{}: bad t", path.display()))?;
        if q.len() != 4 || t.len() != 3 {
            bail!("{}: a pose needs 4 quaternion and 3 translation values", path.display());
        }
        out.push(PairGeometry {
            a: idx(&p["a"])?,
            b: idx(&p["b"])?,
            rel: Pose::from_wxyz([q[0], q[1], q[2], q[3]], [t[0], t[1], t[2]]),
            support: p["support"].as_u64().unwrap_or(0) as usize,
        });
    }
    Ok((out, rotations))
}

pub fn run(gpu: &GpuOptions, a: SfmArgs) -> Result<()> {
    if let Some(s) = a.matching.shard {
        bail!(
            "--shard {}/{}: sharding is for `im360-gpu match`; run the shards with `match`, then `sfm` (or `run`) without --shard",
            s.index,
            s.count
        );
    }
    let out = a.matching.output.clone();
    let cap = Capture::open(&a.matching.capture)?;
    let t0 = Instant::now();
    let levelled = !a.matching.no_upright;
    let (tracks_path, two_view_path) = (out.join("tracks.txt"), out.join("two_view.json"));
    let have = tracks_path.is_file() && two_view_path.is_file();
    if a.rematch || !have || !matches::outputs_current(&a.matching, &cap) {
        if have && !a.rematch {
            log::info!(
                "the matches in {} were made with other options, pairs or images: matching (pairs and features from its caches where they still hold)",
                out.display()
            );
        }
        let mut m = a.matching;
        m.fresh |= a.rematch;
        matches::run(gpu, m)?;
    } else {
        log::info!("reusing the matches in {} (--rematch to redo them)", out.display());
    }
    let t_match = t0.elapsed().as_secs_f64();
    let (first, _) = cap.load(0)?;
    let erp = Erp::new(first.width, first.height);
    let trk = tracks::load(&tracks_path, &cap.names)?;
    let (pairs, rotations) = load_two_view(&two_view_path, &cap.names)?;
    if pairs.is_empty() && rotations > 0 {
        bail!(
            "{}: the only verified pairs ({rotations}) are pure rotations (cameras that turned without moving), which give no depth; \
             capture panoramas from different positions",
            two_view_path.display()
        );
    }
    if pairs.is_empty() {
        bail!(
            "{}: no pair of images was verified, so nothing can be mapped; check the images overlap, or give --pairs",
            two_view_path.display()
        );
    }
    // Wrong pairs in well-connected rooms contradict the loops they close.
    let (pairs, vetoed) = mapper::veto_inconsistent_pairs(&pairs, 5.0);
    for g in &vetoed {
        log::warn!(
            "{} - {}: verified, but its rotation contradicts most loops it closes (a symmetric view matched the wrong way round?); not mapped",
            cap.names[g.a],
            cap.names[g.b]
        );
    }
    let vetoed_names: Vec<[&str; 2]> = vetoed.iter().map(|g| [cap.names[g.a].as_str(), cap.names[g.b].as_str()]).collect();
    let t1 = Instant::now();
    let matches: Vec<PairBearings> = external::load_dir(&out.join("matches"), &cap.names, (erp.width, erp.height))?
        .into_iter()
        .map(|p| PairBearings {
            a: p.a,
            b: p.b,
            matches: p
                .matches
                .iter()
                .map(|m| (erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64), erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64)))
                .collect(),
        })
        .collect();
    let ctx = GpuContext::new(gpu)?;
    let bar = indicatif::ProgressBar::new(cap.names.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("mapping [{bar:30}] {pos}/{len} registered, {elapsed}").unwrap().progress_chars("=> "),
    );
    let mapper_options = MapperOptions { progress: Some(bar.clone()), levelled, ..Default::default() };
    let models = mapper::run_components(cap.names.len(), erp, &trk, &pairs, &matches, &mapper_options, bundle::Backend::Gpu(&ctx))?;
    bar.finish_and_clear();
    let t_map = t1.elapsed().as_secs_f64();
    for m in &models {
        for r in &m.stats.adjustments {
            log::debug!(
                "{} bundle adjustment: {} cameras, {} points, {} observations, {} iterations in {:.3} s",
                if r.global { "global" } else { "local" },
                r.cameras,
                r.points,
                r.observations,
                r.iterations,
                r.seconds
            );
        }
    }
    let Some(rec) = models.first() else {
        bail!("no component of the pair graph could be mapped");
    };
    let t2 = Instant::now();
    // Further components become further models, as COLMAP does: OUT/sfm_components/1, 2, ...
    for (k, m) in models.iter().enumerate().skip(1) {
        let (mut model, _) = colmap_model(m, &trk, &cap.names, erp);
        colour_points(&mut model, &cap)?;
        colmap::write_text(&out.join("sfm_components").join(k.to_string()), &model)?;
    }
    if rec.components.len() > 1 {
        for (k, c) in rec.components.iter().enumerate() {
            let names: Vec<&str> = c.iter().map(|&i| cap.names[i].as_str()).collect();
            log::warn!("pair graph component {} of {}: {} images: {}", k + 1, rec.components.len(), c.len(), names.join(" "));
        }
    }
    let unregistered: Vec<&str> = (0..cap.names.len()).filter(|&i| rec.poses[i].is_none()).map(|i| cap.names[i].as_str()).collect();
    if !unregistered.is_empty() {
        log::warn!(
            "{} images are not in the main model: {}{}",
            unregistered.len(),
            unregistered.join(" "),
            if models.len() > 1 {
                format!(" ({} more models in {})", models.len() - 1, out.join("sfm_components").display())
            } else {
                String::new()
            }
        );
    }
    let (mut model, stats) = colmap_model(rec, &trk, &cap.names, erp);
    colour_points(&mut model, &cap)?;
    colmap::write_text(&out.join("sfm"), &model)?;
    let cloud: Vec<([f32; 3], [u8; 3])> = model.points.iter().map(|p| (p.xyz.map(|v| v as f32), p.rgb)).collect();
    im360::export::ply::write_points(&out.join("sfm").join("points3D.ply"), &cloud)?;
    let frames: Vec<(std::path::PathBuf, im360::scene::camera::Pose)> = model
        .images
        .iter()
        .map(|im| {
            let i = im.id as usize - 1;
            (std::fs::canonicalize(&cap.images[i]).unwrap_or_else(|_| cap.images[i].clone()), im.pose)
        })
        .collect();
    im360::export::transforms::write(&out.join("transforms.json"), erp.width, erp.height, &frames)?;
    let face_size = a.cubemap_size.unwrap_or_else(|| im360::resample::erp_to_cubemap::default_face_size(erp.width));
    if face_size > 0 {
        im360::export::cubemap_rig::write(&out.join("sfm").join("cubemap"), &model, erp, face_size, |name| {
            let i = cap.names.iter().position(|n| n == name).expect("model images come from the capture");
            let (img, masked) = cap.load(i)?;
            im360::resample::erp_to_cubemap::gpu(&ctx, &img, face_size, masked)
        })?;
    }
    let t_write = t2.elapsed().as_secs_f64();
    let deg_to_px = erp.width as f64 / 360.0;
    let summary = json!({
        "images": cap.names.len(), "registered": rec.registered(), "unregistered": unregistered,
        "models": models.iter().map(|m| m.registered()).collect::<Vec<_>>(),
        "components": rec.components.iter().map(|c| c.iter().map(|&i| cap.names[i].clone()).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "points": model.points.len(), "observations": stats.observations, "mean_track_length": stats.mean_track_length,
        "reprojection_error_deg": stats.mean_error_deg, "reprojection_error_px": stats.mean_error_deg * deg_to_px,
        "median_reprojection_error_deg": stats.median_error_deg,
        "mapper": rec.stats, "vetoed_pairs": vetoed_names, "pure_rotation_pairs": rotations,
        // `mapper.from_pairs` by name: the doorways a model was joined across.
        "registered_from_pairs": rec.stats.from_pairs.iter().map(|r| json!({
            "image": cap.names[r.image], "from": cap.names[r.from], "scale_from": r.scale, "support": r.support,
        })).collect::<Vec<_>>(),
        "seconds": {
            "matching": t_match, "mapping": t_map, "writing": t_write,
            "local_adjustments": adjustment_seconds(rec, false), "global_adjustments": adjustment_seconds(rec, true),
        },
    });
    im360::io::write_atomic(&out.join("sfm_report.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    println!(
        "registered {}/{} images, {} points (mean track length {:.2}), reprojection error {:.3} deg ({:.2} px); \
         {} local and {} global bundle adjustments; matching {:.1} s, mapping {:.1} s -> {}",
        rec.registered(),
        cap.names.len(),
        model.points.len(),
        stats.mean_track_length,
        stats.mean_error_deg,
        stats.mean_error_deg * deg_to_px,
        rec.stats.local_adjustments,
        rec.stats.global_adjustments,
        t_match,
        t_map,
        out.join("sfm").display()
    );
    Ok(())
}

/// Wall time of the mapper's local (or global) bundle adjustments, summed
/// (each one is in the report's `mapper.adjustments`).
fn adjustment_seconds(rec: &mapper::Reconstruction, global: bool) -> f64 {
    rec.stats.adjustments.iter().filter(|r| r.global == global).map(|r| r.seconds).sum()
}

/// Colour each point from the panorama of its first observation, loading
/// one panorama at a time (a Matterport-scale capture does not fit in
/// memory all at once).
fn colour_points(model: &mut ColmapModel, cap: &Capture) -> Result<()> {
    let mut by_image: Vec<Vec<(usize, [f64; 2])>> = vec![vec![]; model.images.len()];
    for (k, p) in model.points.iter().enumerate() {
        if let Some(&(i, j)) = p.track.first() {
            by_image[i].push((k, model.images[i].points2d[j].0));
        }
    }
    for (i, todo) in by_image.iter().enumerate() {
        if todo.is_empty() {
            continue;
        }
        let (r, _) = cap.load(model.images[i].id as usize - 1)?;
        for &(k, xy) in todo {
            let (x, y) = ((xy[0].max(0.0) as u32).min(r.width - 1), (xy[1].max(0.0) as u32).min(r.height - 1));
            let v = r.fetch(x, y);
            model.points[k].rgb = [0, 1, 2].map(|c| (v[c].clamp(0.0, 1.0) * 255.0).round() as u8);
        }
    }
    Ok(())
}

struct ModelStats {
    observations: usize,
    mean_track_length: f64,
    mean_error_deg: f64,
    median_error_deg: f64,
}

/// The COLMAP model of a reconstruction: each registered image's keypoints
/// are the live observations of triangulated tracks, in track order.
/// Points are uncoloured here (`colour_points`).
fn colmap_model(rec: &mapper::Reconstruction, trk: &[tracks::Track], names: &[String], erp: Erp) -> (ColmapModel, ModelStats) {
    let registered: Vec<usize> = (0..names.len()).filter(|&i| rec.poses[i].is_some()).collect();
    let mut slot = vec![usize::MAX; names.len()];
    let mut images: Vec<ColmapImage> = registered
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            slot[i] = k;
            ColmapImage { id: i as u32 + 1, camera_id: 1, name: names[i].clone(), pose: rec.poses[i].unwrap(), points2d: vec![] }
        })
        .collect();
    let mut points = vec![];
    let mut errors = vec![];
    for (t, x) in rec.points.iter().enumerate() {
        let Some(x) = x else { continue };
        let obs: Vec<(usize, [f32; 2])> = rec.observations(t, &trk[t]).map(|(_, i, p)| (i, p)).collect();
        if obs.len() < 2 {
            continue;
        }
        let id = points.len();
        let mut track = vec![];
        let mut err = 0.0;
        for (i, p) in &obs {
            let o = triangulation::Observation { pose: rec.poses[*i].unwrap(), bearing: erp.pixel_to_bearing(p[0] as f64, p[1] as f64) };
            let e = triangulation::angular_error_deg(&o, *x);
            errors.push(e);
            err += e;
            let im = &mut images[slot[*i]];
            track.push((slot[*i], im.points2d.len()));
            im.points2d.push(([p[0] as f64, p[1] as f64], Some(id)));
        }
        let px_per_deg = erp.width as f64 / 360.0;
        points.push(ColmapPoint { xyz: x.to_array(), rgb: [0; 3], error: err / obs.len() as f64 * px_per_deg, track });
    }
    let n = errors.len();
    let mean = if n == 0 { 0.0 } else { errors.iter().sum::<f64>() / n as f64 };
    errors.sort_by(|a, b| a.total_cmp(b));
    let stats = ModelStats {
        observations: n,
        mean_track_length: if points.is_empty() { 0.0 } else { n as f64 / points.len() as f64 },
        mean_error_deg: mean,
        median_error_deg: errors.get(n / 2).copied().unwrap_or(0.0),
    };
    (ColmapModel { cameras: vec![ColmapCamera::erp(1, erp.width, erp.height)], images, points }, stats)
}
