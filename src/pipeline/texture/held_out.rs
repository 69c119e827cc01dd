//! Each model's PSNR and SSIM on the capture's held-out views, and renders
//! for the report.

use super::fit::{Fitted, Scene};
use crate::eval::image::{psnr, ssim};
use crate::gpu::GpuContext;
use crate::io::save_png;
use crate::pipeline::posed::Posed;
use crate::raster::Raster;
use crate::scene::camera::Pose;
use crate::scene::capture::gt::GroundTruth;
use crate::scene::capture::{load_erp, Capture};
use crate::texture::raster::Lens;
use anyhow::{Context as _, Result};
use glam::{DMat3, DVec3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Training views rendered where the capture has no held-out ones.
const TRAINING_RENDERS: usize = 3;

#[derive(Clone, Debug, Serialize)]
pub struct ViewScore {
    pub name: String,
    pub psnr: f64,
    pub ssim: f64,
}

/// A model's means over the held-out views, and each view's scores.
pub(super) struct HeldOut {
    pub psnr: f64,
    pub ssim: f64,
    pub views: Vec<ViewScore>,
}

/// Each model's scores on the held-out views (gt.json's `test`), rendered
/// where ground truth gives their poses; with SfM poses, carried into the
/// model's frame by the similarity that best maps the training cameras'
/// true centres onto the model's (onto the poses it refined, where it
/// refined them). The last model's renders go to `renders/`.
pub(super) fn score(
    g: &GpuContext,
    cap: &Capture,
    posed: &Posed,
    s: &Scene,
    models: &[Fitted],
    supersample: u32,
    dir: &Path,
) -> Result<BTreeMap<String, HeldOut>> {
    let mut out = BTreeMap::new();
    let gt_path = cap.root.join("gt.json");
    if !gt_path.is_file() {
        return Ok(out);
    }
    let gt = GroundTruth::load(&gt_path)?;
    let renders = dir.join("renders");
    for (k, m) in models.iter().enumerate() {
        let own = m.poses.as_ref().map(|p| posed.moved_to(p));
        let Some(views) = views(cap, own.as_ref().unwrap_or(posed), &gt)? else { continue };
        let mut scored = Vec::new();
        let mut own_mesh = None;
        let mesh = m.gpu_mesh(g, s, &mut own_mesh)?;
        for (name, truth, pose) in &views {
            let lens = Lens::Erp { width: truth.width };
            let img = m.appearance.render_supersampled(g, mesh, s.face_uv, s.footprints, pose, &lens, supersample)?;
            let (p, q) = (psnr(&img, truth, None)?, ssim(&img, truth, None)?);
            if k + 1 == models.len() {
                std::fs::create_dir_all(&renders).with_context(|| format!("{}: cannot create", renders.display()))?;
                save_png(&renders.join(name).with_extension("png"), &img.to_rgba8())?;
            }
            scored.push(ViewScore { name: name.clone(), psnr: p, ssim: q });
        }
        if scored.is_empty() {
            continue;
        }
        let mean = |f: fn(&ViewScore) -> f64| scored.iter().map(f).sum::<f64>() / scored.len() as f64;
        out.insert(m.name.to_string(), HeldOut { psnr: mean(|v| v.psnr), ssim: mean(|v| v.ssim), views: scored });
    }
    Ok(out)
}

/// The held-out views with their poses in the model's frame; none when
/// the training cameras cannot be aligned to the truth.
fn views(cap: &Capture, posed: &Posed, gt: &GroundTruth) -> Result<Option<Vec<(String, Raster, Pose)>>> {
    let to_model = if posed.model.is_none() {
        Some((1.0, DMat3::IDENTITY, DVec3::ZERO))
    } else {
        let (ours, truth): (Vec<DVec3>, Vec<DVec3>) = posed.matched_with(cap, gt).iter().map(|(o, t)| (o.center(), t.center())).unzip();
        crate::eval::pose::align_similarity(&truth, &ours)
    };
    let Some((scale, rot_m, shift)) = to_model else { return Ok(None) };
    let mut views = Vec::new();
    for t in &gt.test {
        let path = cap.root.join("test").join(&t.name);
        if !path.is_file() {
            log::warn!("{}: held-out view listed in gt.json is missing; skipped", path.display());
            continue;
        }
        // x_model = s R x_true + t; the camera frame scaled by s, which a
        // panorama does not see.
        let p = t.pose();
        let rot = p.rotation * rot_m.transpose();
        views.push((t.name.clone(), load_erp(&path)?, Pose::new(rot, scale * p.translation - rot * shift)));
    }
    Ok(Some(views))
}

/// A few training views, so that the report shows what the texture looks
/// like where the capture has no held-out views.
pub(super) fn training_renders(
    g: &GpuContext,
    cap: &Capture,
    posed: &Posed,
    s: &Scene,
    model: &Fitted,
    images: &[(Raster, bool)],
    dir: &Path,
) -> Result<()> {
    let mut own_mesh = None;
    let mesh = model.gpu_mesh(g, s, &mut own_mesh)?;
    let k = posed.poses.len();
    let n = TRAINING_RENDERS.min(k);
    let renders = dir.join("renders");
    std::fs::create_dir_all(&renders).with_context(|| format!("{}: cannot create", renders.display()))?;
    for j in (0..n).map(|j| j * k / n) {
        let (i, pose) = &posed.poses[j];
        let img = model.appearance.render(g, mesh, s.face_uv, s.footprints, pose, &Lens::Erp { width: images[j].0.width })?;
        let stem = cap.images[*i].file_stem().and_then(|s| s.to_str()).unwrap_or("view");
        save_png(&renders.join(format!("{stem}.png")), &img.to_rgba8())?;
    }
    Ok(())
}
