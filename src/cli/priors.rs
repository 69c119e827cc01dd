//! `im360-gpu priors OUT --capture CAPTURE`: built-in depth and normal
//! priors by multi-view stereo on the posed panoramas (no network), plus
//! the SfM track points as sparse depth. Writes the prior layout that
//! `geometry --priors` reads: `OUT/priors/depth/<stem>.exr` (channel `Z`,
//! distance along the ray, 0 where none) and `OUT/priors/normals/<stem>.exr`
//! (`R G B`, world-space unit normal facing the camera, zero where none),
//! and `OUT/priors/report.json`, with their accuracy where the capture
//! holds true `depth/` and `normals/` (synthetic scenes).

use super::posed::Posed;
use anyhow::{Context, Result};
use clap::Args;
use im360::export::{colmap::ColmapModel, exr};
use im360::geometry::mvs::{self, DepthAccuracy, MvsOptions, PriorMap};
use im360::geometry::planar::{PlanarOptions, SharedPlaneOptions};
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::write_atomic;
use im360::scene::camera::Pose;
use im360::scene::capture::Capture;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Clone)]
pub struct PriorsArgs {
    /// Output folder of `sfm` (reads OUT/sfm, writes OUT/priors)
    pub out: PathBuf,
    /// The capture the model was made from (its images/)
    #[arg(long)]
    pub capture: PathBuf,
    /// Ground-truth poses from CAPTURE/gt.json instead of OUT/sfm
    #[arg(long)]
    pub gt: bool,
    #[command(flatten)]
    pub settings: PriorSettings,
}

#[derive(Args, Clone, Debug)]
pub struct PriorSettings {
    /// Width of the prior maps (the panoramas are downsampled 2x at a time to at most this)
    #[arg(long = "prior-width", default_value_t = 384)]
    pub width: u32,
    /// Neighbouring panoramas each view is matched against (at most 8)
    #[arg(long = "prior-sources", default_value_t = 4)]
    pub sources: usize,
    /// Nearest depth searched, scene units
    #[arg(long = "prior-min-depth", default_value_t = 0.3)]
    pub min_depth: f64,
    /// Farthest depth searched; default: the diagonal of the scene's bounds
    #[arg(long = "prior-max-depth")]
    pub max_depth: Option<f64>,
    /// Least NCC of a kept depth
    #[arg(long = "prior-min-score", default_value_t = 0.5)]
    pub min_score: f32,
    /// Leave out the SfM track points as sparse depth
    #[arg(long)]
    pub no_sparse: bool,
    /// Most planes found over all views' points together (floors, ceilings
    /// and walls shared by the views; 0: each view's own planes only)
    #[arg(long = "prior-shared-planes", default_value_t = SharedPlaneOptions::default().max_planes)]
    pub shared_planes: usize,
    /// Do not look for walls along the building's two horizontal axes (a
    /// Manhattan layout); the search also stays off by itself where the
    /// stereo normals do not follow two perpendicular axes
    #[arg(long = "prior-no-manhattan")]
    pub no_manhattan: bool,
}

pub fn run(gpu: &GpuOptions, a: PriorsArgs) -> Result<()> {
    let cap = Capture::open(&a.capture)?;
    let posed = Posed::load(&a.out, &cap, a.gt, 3.0)?;
    let ctx = GpuContext::new(gpu)?;
    let dir = a.out.join("priors");
    let summary = compute(&ctx, &cap, &posed, &a.settings, &dir)?;
    println!("{summary}");
    Ok(())
}

/// Each view's sources: the views it shares the most SfM points with, or
/// the nearest ones without a model; never closer than 5 cm (no baseline).
fn sources(posed: &Posed, k: usize) -> Vec<Vec<usize>> {
    let poses: Vec<Pose> = posed.poses.iter().map(|(_, p)| *p).collect();
    let min_baseline = 0.05;
    let Some(m) = posed.model.as_ref().filter(|m| !m.points.is_empty()) else {
        return mvs::nearest_views(&poses, k, min_baseline);
    };
    let n = poses.len();
    let mut shared = vec![vec![0usize; n]; n];
    for p in &m.points {
        for (x, &(a, _)) in p.track.iter().enumerate() {
            for &(b, _) in &p.track[x + 1..] {
                if a != b {
                    shared[a][b] += 1;
                    shared[b][a] += 1;
                }
            }
        }
    }
    let nearest = mvs::nearest_views(&poses, n, min_baseline);
    (0..n)
        .map(|i| {
            // Co-visible views first (by shared points), then the nearest others.
            let mut by_points: Vec<usize> = nearest[i].iter().copied().filter(|&j| shared[i][j] > 0).collect();
            by_points.sort_by_key(|&j| std::cmp::Reverse(shared[i][j]));
            by_points.extend(nearest[i].iter().copied().filter(|&j| shared[i][j] == 0));
            by_points.truncate(k);
            by_points
        })
        .collect()
}

/// Depth of each SfM observation of view `k` at its pixel, where MVS left none.
fn add_sparse(map: &mut PriorMap, m: &ColmapModel, k: usize) -> usize {
    let im = &m.images[k];
    let Some(cam) = m.cameras.iter().find(|c| c.id == im.camera_id) else { return 0 };
    let c = im.pose.center();
    let scale = map.width as f64 / cam.width as f64;
    let mut added = 0;
    for (xy, p) in &im.points2d {
        let Some(p) = p else { continue };
        let (x, y) = ((xy[0] * scale) as i64, (xy[1] * scale) as i64);
        if x < 0 || y < 0 || x >= map.width as i64 || y >= map.height as i64 {
            continue;
        }
        let i = (y as u32 * map.width + x as u32) as usize;
        if map.depth[i] == 0.0 {
            map.depth[i] = glam::DVec3::from_array(m.points[*p].xyz).distance(c) as f32;
            added += 1;
        }
    }
    added
}

/// A truth map at another resolution, sampled at our pixel centres.
fn resample_nearest<T: Copy>(v: &[T], w: u32, h: u32, width: u32, height: u32) -> Vec<T> {
    (0..width * height)
        .map(|p| {
            let (x, y) = (p % width, p / width);
            let (sx, sy) = ((x as u64 * w as u64 + w as u64 / 2) / width as u64, (y as u64 * h as u64 + h as u64 / 2) / height as u64);
            v[(sy * w as u64 + sx) as usize]
        })
        .collect()
}

/// True depth and, where the capture has them, true normals.
type Truth = (Vec<f32>, Option<Vec<[f32; 3]>>);

fn truth(cap: &Capture, stem: &str, width: u32, height: u32) -> Result<Option<Truth>> {
    let dp = cap.root.join("depth").join(format!("{stem}.exr"));
    if !dp.is_file() {
        return Ok(None);
    }
    let (w, h, z) = exr::read_channel(&dp, "Z")?;
    let depth = resample_nearest(&z, w, h, width, height);
    let np = cap.root.join("normals").join(format!("{stem}.exr"));
    let normals = if np.is_file() {
        let (nw, nh, v) = exr::read_vectors(&np)?;
        Some(resample_nearest(&v, nw, nh, width, height))
    } else {
        None
    };
    Ok(Some((depth, normals)))
}

/// Builds the priors of every posed view into `dir`; returns a summary line.
pub fn compute(ctx: &GpuContext, cap: &Capture, posed: &Posed, s: &PriorSettings, dir: &Path) -> Result<String> {
    let started = Instant::now();
    for sub in ["depth", "normals"] {
        im360::io::create_dir(&dir.join(sub))?;
    }
    let mut images = vec![];
    for (i, _) in &posed.poses {
        let (img, masked) = cap.load(*i)?;
        images.push(im360::resample::erp_downsample::to_width(ctx, &img, masked, s.width)?);
    }
    let poses: Vec<Pose> = posed.poses.iter().map(|(_, p)| *p).collect();
    let diag = posed.bounds.size.length() as f64;
    let o = MvsOptions {
        sources: s.sources,
        min_depth: s.min_depth,
        max_depth: s.max_depth.unwrap_or(diag).max(2.0 * s.min_depth),
        min_score: s.min_score,
        planar: Some(PlanarOptions {
            shared: (s.shared_planes > 0).then(|| SharedPlaneOptions {
                max_planes: s.shared_planes,
                manhattan: !s.no_manhattan,
                ..Default::default()
            }),
            ..Default::default()
        }),
        ..Default::default()
    };
    let src = sources(posed, s.sources);
    let bar = ProgressBar::new(1);
    bar.set_style(ProgressStyle::with_template("priors {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}]").expect("template"));
    let mut maps = mvs::estimate(ctx, &images, &poses, &src, &o, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let mvs_s = started.elapsed().as_secs_f64();
    let mut rows = vec![];
    let (mut acc_sum, mut with_truth, mut sparse_total) = (DepthAccuracy::default(), 0usize, 0usize);
    for (k, ((i, _), map)) in posed.poses.iter().zip(maps.iter_mut()).enumerate() {
        let stem = Posed::stem(cap, *i);
        let (dense, planar) = (map.stereo_pixels, map.planar_pixels);
        let sparse = match (&posed.model, s.no_sparse) {
            (Some(m), false) => add_sparse(map, m, k),
            _ => 0,
        };
        sparse_total += sparse;
        exr::write_depth(&dir.join("depth").join(format!("{stem}.exr")), map.width, map.height, &map.depth)?;
        exr::write_vectors(&dir.join("normals").join(format!("{stem}.exr")), map.width, map.height, &map.normals)?;
        let mut row = serde_json::json!({"name": cap.names[*i], "sources": src[k].iter().map(|&j| &cap.names[posed.poses[j].0]).collect::<Vec<_>>(),
            "stereo_pixels": dense, "planar_pixels": planar, "sparse_pixels": sparse, "pixels": map.depth.len()});
        if let Some((d, n)) = truth(cap, &stem, map.width, map.height)? {
            let a = mvs::depth_accuracy(map, &d, n.as_deref());
            row["accuracy"] = serde_json::to_value(a)?;
            acc_sum.completeness += a.completeness;
            acc_sum.median_abs += a.median_abs;
            acc_sum.mean_rel += a.mean_rel;
            acc_sum.within_5cm += a.within_5cm;
            acc_sum.within_2pct += a.within_2pct;
            acc_sum.normal_median_deg += a.normal_median_deg;
            with_truth += 1;
        }
        rows.push(row);
    }
    let mean = |v: f64| v / with_truth.max(1) as f64;
    let mean_acc = (with_truth > 0).then(|| DepthAccuracy {
        completeness: mean(acc_sum.completeness),
        median_abs: mean(acc_sum.median_abs),
        mean_rel: mean(acc_sum.mean_rel),
        within_5cm: mean(acc_sum.within_5cm),
        within_2pct: mean(acc_sum.within_2pct),
        normal_median_deg: mean(acc_sum.normal_median_deg),
    });
    let (w, h) = (maps.first().map_or(0, |m| m.width), maps.first().map_or(0, |m| m.height));
    let report = serde_json::json!({
        "poses": if posed.model.is_some() { "sfm" } else { "gt" },
        "width": w, "height": h,
        "options": format!("{o:?}"),
        "sparse_pixels": sparse_total,
        "mean_accuracy": mean_acc,
        "views": rows,
        "mvs_seconds": mvs_s,
        "seconds": started.elapsed().as_secs_f64(),
    });
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())
        .with_context(|| format!("{}: cannot write the priors report", dir.display()))?;
    let acc = match mean_acc {
        Some(a) => format!(
            "; against the true depth: {:.1}% complete, median error {:.3} m, {:.1}% within 5 cm, normals {:.1} deg median",
            100.0 * a.completeness,
            a.median_abs,
            100.0 * a.within_5cm,
            a.normal_median_deg
        ),
        None => String::new(),
    };
    Ok(format!("priors of {} views at {w}x{h} in {:.0} s{acc} -> {}", maps.len(), started.elapsed().as_secs_f64(), dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};
    use im360::export::colmap::{ColmapCamera, ColmapImage, ColmapPoint};

    #[test]
    fn sparse_depth_lands_on_the_scaled_pixel_and_keeps_stereo_depth() {
        let pose = Pose::from_center(DMat3::IDENTITY, DVec3::new(1.0, 0.0, 0.0));
        let image = ColmapImage {
            id: 1,
            camera_id: 1,
            name: "a.png".into(),
            pose,
            // Pixel (41.5, 20.5) of a 128-wide camera is (10, 5) of a 32-wide map.
            points2d: vec![([41.5, 20.5], Some(0)), ([3.0, 3.0], None), ([9.0, 9.0], Some(1)), ([500.0, 9.0], Some(0))],
        };
        let point = |x: f64| ColmapPoint { xyz: [x, 0.0, 2.0], rgb: [0; 3], error: 0.0, track: vec![(0, 0)] };
        let m = ColmapModel { cameras: vec![ColmapCamera::erp(1, 128, 64)], images: vec![image], points: vec![point(1.0), point(3.0)] };
        let mut map =
            PriorMap { width: 32, height: 16, depth: vec![0.0; 512], normals: vec![[0.0; 3]; 512], stereo_pixels: 0, planar_pixels: 0 };
        map.depth[2 * 32 + 2] = 7.0; // stereo depth under the second observation
        assert_eq!(add_sparse(&mut map, &m, 0), 1);
        assert!((map.depth[5 * 32 + 10] - 2.0).abs() < 1e-6);
        assert_eq!(map.depth[2 * 32 + 2], 7.0);
    }
}
