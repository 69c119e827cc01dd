//! The priors stage: depth and normal priors by multi-view stereo on the
//! posed panoramas (no network), plus the SfM track points as sparse
//! depth. Writes the layout that geometry's imported priors take:
//! `priors/depth/<stem>.exr` (channel `Z`, distance along the ray, 0 where
//! none) and `priors/normals/<stem>.exr` (`R G B`, world-space unit normal
//! facing the camera, zero where none), and `priors/report.json`, with
//! their accuracy where the capture holds true `depth/` and `normals/`
//! (synthetic scenes).

use super::eval::Alignment;
use super::fingerprint::{self, Fingerprint};
use super::posed::{Posed, Poses};
use super::Context;
use crate::export::exr;
use crate::geometry::mvs::{self, DepthAccuracy, MvsOptions, PriorMap, ToTruth};
use crate::geometry::planar::{PlanarOptions, SharedPlaneOptions};
use crate::io::write_atomic;
use crate::scene::camera::Pose;
use crate::scene::capture::gt::GroundTruth;
use crate::scene::capture::Capture;
use crate::scene::colmap::ColmapModel;
use anyhow::{bail, Context as _, Result};
use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// Width of the prior maps (the panoramas are downsampled 2x at a time to at most this)
    #[arg(long = "prior-width", default_value_t = 384)]
    #[serde(rename = "prior-width")]
    pub width: u32,
    /// Neighbouring panoramas each view is matched against (at most 8)
    #[arg(long = "prior-sources", default_value_t = 4)]
    #[serde(rename = "prior-sources")]
    pub sources: usize,
    /// Nearest depth searched, scene units
    #[arg(long = "prior-min-depth", default_value_t = 0.3)]
    #[serde(rename = "prior-min-depth")]
    pub min_depth: f64,
    /// Farthest depth searched; default: the diagonal of the scene's bounds
    #[arg(long = "prior-max-depth")]
    #[serde(rename = "prior-max-depth")]
    pub max_depth: Option<f64>,
    /// Least NCC of a kept depth
    #[arg(long = "prior-min-score", default_value_t = 0.5)]
    #[serde(rename = "prior-min-score")]
    pub min_score: f32,
    /// Leave out the SfM track points as sparse depth
    #[arg(long)]
    pub no_sparse: bool,
    /// Most planes found over all views' points together (floors, ceilings
    /// and walls shared by the views; 0: each view's own planes only)
    #[arg(long = "prior-shared-planes", default_value_t = SharedPlaneOptions::default().max_planes)]
    #[serde(rename = "prior-shared-planes")]
    pub shared_planes: usize,
    /// Do not look for walls along the building's two horizontal axes (a
    /// Manhattan layout); the search also stays off by itself where the
    /// stereo normals do not follow two perpendicular axes
    #[arg(long = "prior-no-manhattan")]
    #[serde(rename = "prior-no-manhattan")]
    pub no_manhattan: bool,
}

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    /// Ranges the stereo matcher and its maps take, before any work.
    pub fn validate(&self) -> Result<()> {
        use super::options::in_range;
        in_range("--prior-width", self.width, 16..=8192, "pixels")?;
        in_range("--prior-sources", self.sources, 1..=8, "neighbouring panoramas")?;
        in_range("--prior-shared-planes", self.shared_planes, 0..=64, "planes")?;
        if !(self.min_depth.is_finite() && self.min_depth > 0.0) {
            bail!("--prior-min-depth {}: give a positive depth", self.min_depth);
        }
        if let Some(d) = self.max_depth.filter(|d| !(d.is_finite() && *d > self.min_depth)) {
            bail!("--prior-max-depth {d}: give a finite depth beyond --prior-min-depth {}", self.min_depth);
        }
        if !(-1.0..=1.0).contains(&self.min_score) {
            bail!("--prior-min-score {}: give an NCC between -1 and 1", self.min_score);
        }
        Ok(())
    }

    fn mvs(&self, posed: &Posed) -> MvsOptions {
        let diag = posed.bounds.size.length() as f64;
        MvsOptions {
            sources: self.sources,
            min_depth: self.min_depth,
            max_depth: self.max_depth.unwrap_or(diag).max(2.0 * self.min_depth),
            min_score: self.min_score,
            planar: Some(PlanarOptions {
                shared: (self.shared_planes > 0).then(|| SharedPlaneOptions {
                    max_planes: self.shared_planes,
                    manhattan: !self.no_manhattan,
                    ..Default::default()
                }),
                ..Default::default()
            }),
            ..Default::default()
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub poses: Poses,
    pub width: u32,
    pub height: u32,
    /// The multi-view stereo's options, as Rust writes them.
    pub options: String,
    pub sparse_pixels: usize,
    /// Over the views with true depth. Under sfm poses the depths are
    /// scaled, and the normals turned, by `alignment` first.
    pub mean_accuracy: Option<DepthAccuracy>,
    /// The similarity from the sfm cameras onto the true ones (by their
    /// centres) that the accuracy was measured after; none under true poses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alignment: Option<Alignment>,
    pub views: Vec<ViewPriors>,
    pub mvs_seconds: f64,
    pub seconds: f64,
    #[serde(skip)]
    pub dir: PathBuf,
}

#[derive(Clone, Debug, Serialize)]
pub struct ViewPriors {
    pub name: String,
    /// The views it was matched against.
    pub sources: Vec<String>,
    pub stereo_pixels: usize,
    pub planar_pixels: usize,
    /// Cleared as below the lowest floor or above the highest ceiling.
    pub outside_pixels: usize,
    pub sparse_pixels: usize,
    pub pixels: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accuracy: Option<DepthAccuracy>,
}

/// The priors of `cap`'s posed panoramas into the context's `priors/`.
pub fn run(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Report> {
    o.validate()?;
    let posed = Posed::load(ctx.out(), cap, poses, 3.0)?;
    make(ctx, cap, &posed, o, &ctx.out().join("priors"))
}

/// What the priors depend on: the capture, these options and the poses.
pub fn fingerprint(ctx: &Context, cap: &Capture, posed: &Posed, o: &Options) -> Fingerprint {
    // The bounds too: they bound the depths searched; and the model's
    // points, which give sparse depths and choose the sources.
    let mut upstream = vec![("poses".to_string(), posed.id.clone()), ("bounds".to_string(), format!("{:?}", posed.bounds))];
    if let Some(m) = &posed.model {
        upstream.push(("model points".to_string(), m.points.len().to_string()));
    }
    Fingerprint::new(ctx, cap, fingerprint::options_hash(o, &[]), upstream.into_iter().collect())
}

/// The priors of every posed view into `dir`.
pub fn make(ctx: &Context, cap: &Capture, posed: &Posed, o: &Options, dir: &Path) -> Result<Report> {
    let started = Instant::now();
    let g = ctx.gpu()?;
    let frame = truth_frame(ctx.out(), cap, posed)?;
    fingerprint(ctx, cap, posed, o).begin(&dir.join(fingerprint::FILE))?;
    for sub in ["depth", "normals"] {
        crate::io::create_dir(&dir.join(sub))?;
    }
    let mut images = vec![];
    for (i, _) in &posed.poses {
        let (img, masked) = cap.load(*i)?;
        images.push(crate::resample::erp_downsample::to_width(g, &img, masked, o.width)?);
    }
    let poses: Vec<Pose> = posed.poses.iter().map(|(_, p)| *p).collect();
    let mo = o.mvs(posed);
    let src = sources(posed, o.sources);
    let bar = ctx.bar(1, "priors {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}]");
    let mut maps = mvs::estimate(g, &images, &poses, &src, &mo, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let mvs_seconds = started.elapsed().as_secs_f64();
    let mut views = vec![];
    for (k, ((i, _), map)) in posed.poses.iter().zip(maps.iter_mut()).enumerate() {
        let stem = Posed::stem(cap, *i);
        let sparse = match (&posed.model, o.no_sparse) {
            (Some(m), false) => add_sparse(map, m, k),
            _ => 0,
        };
        exr::write_depth(&dir.join("depth").join(format!("{stem}.exr")), map.width, map.height, &map.depth)?;
        exr::write_vectors(&dir.join("normals").join(format!("{stem}.exr")), map.width, map.height, &map.normals)?;
        let accuracy = match &frame {
            Some((to, _)) => truth(cap, &stem, map.width, map.height)?.map(|(d, n)| mvs::depth_accuracy(map, &d, n.as_deref(), *to)),
            None => None,
        };
        views.push(ViewPriors {
            name: cap.names[*i].clone(),
            sources: src[k].iter().map(|&j| cap.names[posed.poses[j].0].clone()).collect(),
            stereo_pixels: map.stereo_pixels,
            planar_pixels: map.planar_pixels,
            outside_pixels: map.outside_pixels,
            sparse_pixels: sparse,
            pixels: map.depth.len(),
            accuracy,
        });
    }
    let report = Report {
        poses: posed.source(),
        width: maps.first().map_or(0, |m| m.width),
        height: maps.first().map_or(0, |m| m.height),
        options: format!("{mo:?}"),
        sparse_pixels: views.iter().map(|v| v.sparse_pixels).sum(),
        mean_accuracy: mean_accuracy(&views),
        alignment: frame.and_then(|f| f.1),
        views,
        mvs_seconds,
        seconds: started.elapsed().as_secs_f64(),
        dir: dir.to_path_buf(),
    };
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())
        .with_context(|| format!("{}: cannot write the priors report", dir.display()))?;
    fingerprint(ctx, cap, posed, o).write(&dir.join(fingerprint::FILE))?;
    Ok(report)
}

/// Each figure of the views' accuracy, averaged over the views that have one.
fn mean_accuracy(views: &[ViewPriors]) -> Option<DepthAccuracy> {
    let all: Vec<&DepthAccuracy> = views.iter().filter_map(|v| v.accuracy.as_ref()).collect();
    if all.is_empty() {
        return None;
    }
    let mean = |f: fn(&DepthAccuracy) -> f64| all.iter().map(|a| f(a)).sum::<f64>() / all.len() as f64;
    Some(DepthAccuracy {
        completeness: mean(|a| a.completeness),
        median_abs: mean(|a| a.median_abs),
        mean_rel: mean(|a| a.mean_rel),
        within_5cm: mean(|a| a.within_5cm),
        within_2pct: mean(|a| a.within_2pct),
        normal_median_deg: mean(|a| a.normal_median_deg),
    })
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        let aligned = match &self.alignment {
            Some(a) => format!(" (sfm frame aligned to the truth's: scale {:.3}, cameras {:.3} m rms)", a.scale, a.rms_centre_error_m),
            None => String::new(),
        };
        let acc = match self.mean_accuracy {
            Some(a) => format!(
                "; against the true depth{aligned}: {:.1}% complete, median error {:.3} m, {:.1}% within 5 cm, normals {:.1} deg median",
                100.0 * a.completeness,
                a.median_abs,
                100.0 * a.within_5cm,
                a.normal_median_deg
            ),
            None => String::new(),
        };
        write!(
            f,
            "priors of {} views at {}x{} in {:.0} s{acc} -> {}",
            self.views.len(),
            self.width,
            self.height,
            self.seconds,
            self.dir.display()
        )
    }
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
        let (x, y) = ((xy[0] * scale).floor() as i64, (xy[1] * scale).floor() as i64);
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

/// How the priors' frame maps onto the truth's: the same under true poses;
/// under sfm poses the similarity of the cameras' centres to gt.json's, or
/// `None` (no accuracy) without gt.json or three distinct shared centres.
fn truth_frame(out: &Path, cap: &Capture, posed: &Posed) -> Result<Option<(ToTruth, Option<Alignment>)>> {
    if posed.source() == Poses::Gt {
        return Ok(Some((ToTruth::SAME, None)));
    }
    let path = cap.root.join("gt.json");
    if !path.is_file() {
        return Ok(None);
    }
    let matched = posed.matched_with(cap, &GroundTruth::load(&path)?);
    let (ours, truth): (Vec<DVec3>, Vec<DVec3>) = matched.iter().map(|(o, t)| (o.center(), t.center())).unzip();
    Ok(Alignment::fit(&out.join("sfm"), &ours, &truth).map(|((s, _, _), a)| {
        let to = ToTruth { scale: s as f32, rotation: mean_turn(&matched).as_mat3() };
        (to, Some(a))
    }))
}

/// The turn from our frame into the truth's, averaged over the cameras'
/// own rotations (`R_true^T R_ours` each). The centres' fit leaves the turn
/// about their line open when they lie on one (a corridor); these do not.
fn mean_turn(matched: &[(Pose, Pose)]) -> DMat3 {
    let quats: Vec<DQuat> = matched.iter().map(|(o, t)| DQuat::from_mat3(&(t.rotation.transpose() * o.rotation))).collect();
    let sum = quats.iter().fold(DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0), |acc, q| acc + if q.dot(quats[0]) < 0.0 { -*q } else { *q });
    DMat3::from_quat(sum.normalize())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::colmap::{ColmapCamera, ColmapImage, ColmapPoint};
    use glam::{DMat3, DVec3};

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
        let mut map = PriorMap {
            width: 32,
            height: 16,
            depth: vec![0.0; 512],
            normals: vec![[0.0; 3]; 512],
            stereo_pixels: 0,
            planar_pixels: 0,
            outside_pixels: 0,
        };
        map.depth[2 * 32 + 2] = 7.0; // stereo depth under the second observation
        assert_eq!(add_sparse(&mut map, &m, 0), 1);
        assert!((map.depth[5 * 32 + 10] - 2.0).abs() < 1e-6);
        assert_eq!(map.depth[2 * 32 + 2], 7.0);
    }
}
