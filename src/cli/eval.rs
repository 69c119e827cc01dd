use anyhow::{bail, Context, Result};
use im360::eval::{geometry, image, pose};
use im360::export::{colmap, ply};
use im360::scene::camera::Pose;
use im360::scene::capture::{self, gt::GroundTruth};
use serde_json::json;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Ground truth: a gt.json, or a capture folder holding one.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// A COLMAP text model folder (cameras.txt, images.txt) to score against --gt.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Rendered images folder, scored against --reference by file name (PSNR, SSIM).
    #[arg(long)]
    images: Option<PathBuf>,
    /// Reference images folder for --images.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// A mesh (PLY) to score against --gt-mesh.
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// The COLMAP model whose frame --mesh is in (for example OUT/sfm): the
    /// mesh is first moved into the ground truth's frame by the similarity
    /// that best maps the model's camera centres onto the true ones (needs --gt).
    #[arg(long, value_name = "MODEL")]
    align: Option<PathBuf>,
    /// Ground-truth mesh (PLY); defaults to mesh_gt.ply beside --gt.
    #[arg(long)]
    gt_mesh: Option<PathBuf>,
    /// Distance threshold for precision/recall/F-score, metres.
    #[arg(long, default_value_t = 0.05)]
    threshold: f32,
    /// Points sampled on each mesh.
    #[arg(long, default_value_t = 200_000)]
    samples: usize,
    /// Write the report here as JSON (it is always printed).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Identical images have infinite PSNR, which JSON cannot hold; reports cap it here.
const PSNR_CAP: f64 = 100.0;

fn gt_path(p: &std::path::Path) -> PathBuf {
    if p.is_dir() {
        p.join("gt.json")
    } else {
        p.to_path_buf()
    }
}

/// Moves `mesh` from the frame of the model in `dir` into the ground
/// truth's, by the similarity between their camera centres; returns what
/// was fitted, with the centres' residual.
fn align_mesh(mesh: &mut im360::scene::Mesh, dir: &std::path::Path, gt: &GroundTruth) -> Result<serde_json::Value> {
    let model = colmap::read_text(dir)?;
    let (mut x, mut y) = (vec![], vec![]);
    for im in &model.images {
        if let Some(g) = gt.images.iter().find(|g| g.name == im.name) {
            x.push(im.pose.center());
            y.push(g.pose().center());
        }
    }
    let Some((s, r, t)) = pose::align_similarity(&x, &y) else {
        bail!(
            "{}: {} of its images are in the ground truth, with distinct centres needed for at least 3; cannot align the mesh",
            dir.display(),
            x.len()
        );
    };
    let rms = (x.iter().zip(&y).map(|(a, b)| (s * (r * *a) + t - *b).length_squared()).sum::<f64>() / x.len() as f64).sqrt();
    for v in &mut mesh.vertices {
        *v = (s * (r * v.as_dvec3()) + t).as_vec3();
    }
    Ok(json!({"model": dir.display().to_string(), "images": x.len(), "scale": s, "rms_centre_error_m": rms}))
}

/// The model's poses against the ground truth: rotation and position
/// errors, AUC, and per room pair where gt.json names rooms.
pub fn score_model(gt_file: &Path, model: &Path) -> Result<serde_json::Value> {
    let gt = GroundTruth::load(gt_file)?;
    let m = colmap::read_text(model)?;
    let est: HashMap<String, Pose> = m.images.iter().map(|i| (i.name.clone(), i.pose)).collect();
    let truth: Vec<(String, Pose)> = gt.images.iter().map(|i| (i.name.clone(), i.pose())).collect();
    let unknown: Vec<&String> = est.keys().filter(|n| !truth.iter().any(|(t, _)| t == *n)).collect();
    if !unknown.is_empty() {
        log::warn!("{} model images are not in {}: {:?}", unknown.len(), gt_file.display(), unknown);
    }
    let r = pose::evaluate(&truth, &est);
    let mut v = serde_json::to_value(&r)?;
    let named: Vec<(String, Pose, Option<String>)> = gt.images.iter().map(|i| (i.name.clone(), i.pose(), i.room.clone())).collect();
    let rooms = pose::by_room_pair(&named, &est);
    if !rooms.is_empty() {
        v["by_room_pair"] = serde_json::to_value(&rooms)?;
    }
    Ok(v)
}

/// Accuracy, completeness and F-score of `mesh` against `gt_mesh`; with
/// `align` (a model folder and its gt.json), the mesh is first moved from
/// the model's frame into the ground truth's.
pub fn score_mesh(
    mesh: &Path,
    gt_mesh: &Path,
    align: Option<(&Path, PathBuf)>,
    samples: usize,
    threshold: f32,
) -> Result<serde_json::Value> {
    let mut pred = ply::read(mesh)?;
    let alignment = match align {
        Some((dir, gt_file)) => Some(align_mesh(&mut pred, dir, &GroundTruth::load(&gt_file)?)?),
        None => None,
    };
    let r = geometry::evaluate(&pred, &ply::read(gt_mesh)?, samples, threshold, 1);
    let mut v = serde_json::to_value(&r)?;
    if let Some(al) = alignment {
        v["alignment"] = al;
    }
    Ok(v)
}

pub fn run(a: EvalArgs) -> Result<()> {
    let mut report = serde_json::Map::new();
    if let Some(model) = &a.model {
        let gt_file = gt_path(a.gt.as_ref().context("--model needs --gt (a gt.json or its capture folder)")?);
        report.insert("poses".into(), score_model(&gt_file, model)?);
    }
    if let Some(dir) = &a.images {
        let refdir = a.reference.as_ref().context("--images needs --reference (the ground-truth images folder)")?;
        let mut rows = vec![];
        let mut names: Vec<PathBuf> =
            std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?.flatten().map(|e| e.path()).collect();
        names.sort();
        for p in names.iter().filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("png" | "jpg" | "jpeg"))) {
            let name = p.file_name().unwrap();
            let r = refdir.join(name);
            let (x, y) = (capture::load_image(p)?, capture::load_image(&r)?);
            let (x, y) = (im360::raster::Raster::from_rgba8(&x), im360::raster::Raster::from_rgba8(&y));
            rows.push(json!({"name": name.to_string_lossy(), "psnr": image::psnr(&x, &y, None)?.min(PSNR_CAP), "ssim": image::ssim(&x, &y, None)?}));
        }
        if rows.is_empty() {
            bail!("{}: no PNG or JPEG images to score", dir.display());
        }
        let mean = |k: &str| rows.iter().map(|r| r[k].as_f64().unwrap_or(f64::NAN)).sum::<f64>() / rows.len() as f64;
        report.insert("images".into(), json!({"count": rows.len(), "psnr": mean("psnr"), "ssim": mean("ssim"), "per_image": rows}));
    }
    if let Some(mesh) = &a.mesh {
        let gt_mesh = match (&a.gt_mesh, &a.gt) {
            (Some(p), _) => p.clone(),
            (None, Some(g)) => gt_path(g).with_file_name("mesh_gt.ply"),
            _ => bail!("--mesh needs --gt-mesh (or --gt beside a mesh_gt.ply)"),
        };
        let align = match &a.align {
            Some(dir) => Some((dir.as_path(), gt_path(a.gt.as_ref().context("--align needs --gt (a gt.json or its capture folder)")?))),
            None => None,
        };
        let v = score_mesh(mesh, &gt_mesh, align, a.samples, a.threshold)?;
        report.insert("geometry".into(), v);
    }
    if report.is_empty() {
        bail!("nothing to evaluate: give --model with --gt, --images with --reference, or --mesh");
    }
    let text = serde_json::to_string_pretty(&serde_json::Value::Object(report))?;
    if let Some(p) = &a.json {
        im360::io::write_atomic(p, text.as_bytes())?;
    }
    println!("{text}");
    Ok(())
}
