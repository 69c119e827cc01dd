//! Scores against ground truth, as `eval` prints them and `run` reports
//! them: a model's poses, a mesh, rendered images.

use crate::eval::geometry::{self, GeometryReport};
use crate::eval::image;
use crate::eval::pose::{self, PoseReport, RoomPairs};
use crate::export::{colmap, ply};
use crate::scene::camera::Pose;
use crate::scene::capture::{self, gt::GroundTruth};
use crate::scene::Mesh;
use anyhow::{bail, Context as _, Result};
use glam::{DMat3, DVec3};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Identical images have infinite PSNR, which JSON cannot hold; reports cap it here.
const PSNR_CAP: f64 = 100.0;

#[derive(Clone, Debug, Serialize)]
pub struct PoseScores {
    #[serde(flatten)]
    pub poses: PoseReport,
    /// Where gt.json names the rooms.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub by_room_pair: Vec<RoomPairs>,
}

#[derive(Clone, Debug, Serialize)]
pub struct MeshScores {
    #[serde(flatten)]
    pub mesh: GeometryReport,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alignment: Option<Alignment>,
}

/// The similarity that moved a model's figures (a mesh, depths) from its
/// frame into the truth's.
#[derive(Clone, Debug, Serialize)]
pub struct Alignment {
    pub model: String,
    pub images: usize,
    pub scale: f64,
    pub rms_centre_error_m: f64,
}

impl Alignment {
    /// The similarity `(s, R, t)` taking the model `dir`'s camera centres
    /// `ours` onto `truth` (`s R x + t`), and its record; `None` without
    /// three distinct centres.
    pub fn fit(dir: &Path, ours: &[DVec3], truth: &[DVec3]) -> Option<((f64, DMat3, DVec3), Self)> {
        let (s, r, t) = pose::align_similarity(ours, truth)?;
        let rms = (ours.iter().zip(truth).map(|(a, b)| (s * (r * *a) + t - *b).length_squared()).sum::<f64>() / ours.len() as f64).sqrt();
        Some(((s, r, t), Self { model: dir.display().to_string(), images: ours.len(), scale: s, rms_centre_error_m: rms }))
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct ImageScores {
    pub count: usize,
    pub psnr: f64,
    pub ssim: f64,
    pub per_image: Vec<ImageScore>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ImageScore {
    pub name: String,
    pub psnr: f64,
    pub ssim: f64,
}

/// `p`, or the gt.json inside it when it is a capture folder.
pub fn gt_path(p: &Path) -> PathBuf {
    if p.is_dir() {
        p.join("gt.json")
    } else {
        p.to_path_buf()
    }
}

/// The model's poses against the ground truth: rotation and position
/// errors, AUC, and per room pair where gt.json names rooms.
pub fn score_model(gt_file: &Path, model: &Path) -> Result<PoseScores> {
    let gt = GroundTruth::load(gt_file)?;
    let m = colmap::read_poses(model)?;
    let est: HashMap<String, Pose> = m.images.iter().map(|i| (i.name.clone(), i.pose)).collect();
    let truth: Vec<(String, Pose)> = gt.images.iter().map(|i| (i.name.clone(), i.pose())).collect();
    let unknown: Vec<&String> = est.keys().filter(|n| !truth.iter().any(|(t, _)| t == *n)).collect();
    if !unknown.is_empty() {
        log::warn!("{} model images are not in {}: {:?}", unknown.len(), gt_file.display(), unknown);
    }
    let named: Vec<(String, Pose, Option<String>)> = gt.images.iter().map(|i| (i.name.clone(), i.pose(), i.room.clone())).collect();
    Ok(PoseScores { poses: pose::evaluate(&truth, &est), by_room_pair: pose::by_room_pair(&named, &est) })
}

/// Moves `mesh` from the frame of the model in `dir` into the ground
/// truth's, by the similarity between their camera centres.
fn align_mesh(mesh: &mut Mesh, dir: &Path, gt: &GroundTruth) -> Result<Alignment> {
    let model = colmap::read_poses(dir)?;
    let (mut x, mut y) = (vec![], vec![]);
    for im in &model.images {
        if let Some(g) = gt.images.iter().find(|g| g.name == im.name) {
            x.push(im.pose.center());
            y.push(g.pose().center());
        }
    }
    let Some(((s, r, t), alignment)) = Alignment::fit(dir, &x, &y) else {
        bail!(
            "{}: {} of its images are in the ground truth, with distinct centres needed for at least 3; cannot align the mesh",
            dir.display(),
            x.len()
        );
    };
    for v in &mut mesh.vertices {
        *v = (s * (r * v.as_dvec3()) + t).as_vec3();
    }
    Ok(alignment)
}

/// Accuracy, completeness and F-score of `mesh` against `gt_mesh`; with
/// `align` (a model folder and its gt.json), the mesh is first moved from
/// the model's frame into the ground truth's.
pub fn score_mesh(mesh: &Path, gt_mesh: &Path, align: Option<(&Path, PathBuf)>, samples: usize, threshold: f32) -> Result<MeshScores> {
    let mut pred = ply::read(mesh)?;
    let alignment = match align {
        Some((dir, gt_file)) => Some(align_mesh(&mut pred, dir, &GroundTruth::load(&gt_file)?)?),
        None => None,
    };
    Ok(MeshScores { mesh: geometry::evaluate(&pred, &ply::read(gt_mesh)?, samples, threshold, 1), alignment })
}

/// Every PNG or JPEG of `dir` against the image of its name in `reference`.
pub fn score_images(dir: &Path, reference: &Path) -> Result<ImageScores> {
    let mut names: Vec<PathBuf> =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?.flatten().map(|e| e.path()).collect();
    names.sort();
    let mut rows = vec![];
    for p in names.iter().filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("png" | "jpg" | "jpeg"))) {
        let name = p.file_name().unwrap();
        let (x, y) = (capture::load_image(p)?, capture::load_image(&reference.join(name))?);
        let (x, y) = (crate::raster::Raster::from_rgba8(&x), crate::raster::Raster::from_rgba8(&y));
        let (psnr, ssim) = (image::psnr(&x, &y, None)?.min(PSNR_CAP), image::ssim(&x, &y, None)?);
        rows.push(ImageScore { name: name.to_string_lossy().into_owned(), psnr, ssim });
    }
    if rows.is_empty() {
        bail!("{}: no PNG or JPEG images to score", dir.display());
    }
    let mean = |f: fn(&ImageScore) -> f64| rows.iter().map(f).sum::<f64>() / rows.len() as f64;
    Ok(ImageScores { count: rows.len(), psnr: mean(|r| r.psnr), ssim: mean(|r| r.ssim), per_image: rows })
}
