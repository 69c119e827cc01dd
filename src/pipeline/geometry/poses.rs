//! Refined poses: the field's written beside the SfM model as
//! `geometry/poses/`, the texture's as `texture/poses/` (COLMAP text, the
//! model's points kept), with how far each panorama moved and, where the
//! capture has `gt.json`, the pose error before and after.
//! `Posed::refined` reads the field's back for the texture.

use crate::eval::pose::{self, PoseReport};
use crate::io::write_atomic;
use crate::pipeline::posed::Posed;
use crate::scene::camera::Pose;
use crate::scene::capture::gt::GroundTruth;
use crate::scene::capture::Capture;
use anyhow::{bail, Context as _, Result};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The folder under the output folder, and the file in it that names the
/// poses it was refined from (written last: without it the folder is not
/// read).
pub const DIR: &str = "geometry/poses";
pub const SOURCE: &str = "source.txt";

#[derive(Clone, Debug, Serialize)]
pub struct Moved {
    pub name: String,
    pub metres: f64,
    pub degrees: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct PoseRefinement {
    /// Where the refined model is.
    pub model: String,
    pub median_metres: f64,
    pub max_metres: f64,
    pub median_degrees: f64,
    pub max_degrees: f64,
    pub per_view: Vec<Moved>,
    /// Against gt.json, where the capture has one.
    pub before: Option<PoseReport>,
    pub after: Option<PoseReport>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// How far `to` is from `from`: its centre (scene units) and its
/// rotation (degrees).
fn moved(from: &Pose, to: &Pose) -> (f64, f64) {
    let m = to.rotation * from.rotation.transpose();
    let cos = ((m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    ((to.center() - from.center()).length(), cos.acos().to_degrees())
}

/// `refined`, the poses of `posed` (in its order) refined, written to
/// `out/dir` (`DIR` for the field's), and the report of how far they moved.
pub fn write(out: &Path, dir: &str, cap: &Capture, posed: &Posed, refined: &[Pose]) -> Result<PoseRefinement> {
    let (rel, dir) = (dir, out.join(dir));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    forget_in(out, rel)?;
    let Some(mut model) = posed.model.clone() else { bail!("only an SfM model's poses are refined, not gt.json's") };
    let by_name: HashMap<&str, Pose> = posed.poses.iter().zip(refined).map(|((i, _), r)| (cap.names[*i].as_str(), *r)).collect();
    for im in &mut model.images {
        if let Some(r) = by_name.get(im.name.as_str()) {
            im.pose = *r;
        }
    }
    crate::export::colmap::write_text(&dir, &model)?;
    write_atomic(&dir.join(SOURCE), posed.id.as_bytes())?;
    let per_view: Vec<Moved> = posed
        .poses
        .iter()
        .zip(refined)
        .map(|((i, from), to)| {
            let (metres, degrees) = moved(from, to);
            Moved { name: cap.names[*i].clone(), metres, degrees }
        })
        .collect();
    let gt_file = cap.root.join("gt.json");
    let (before, after) = match gt_file.is_file().then(|| GroundTruth::load(&gt_file)).transpose()? {
        Some(gt) => {
            let truth: Vec<(String, Pose)> = gt.images.iter().map(|i| (i.name.clone(), i.pose())).collect();
            let named = |poses: &mut dyn Iterator<Item = (usize, Pose)>| -> HashMap<String, Pose> {
                poses.map(|(i, pose)| (cap.names[i].clone(), pose)).collect()
            };
            let before = named(&mut posed.poses.iter().copied());
            let after = named(&mut posed.poses.iter().map(|(i, _)| *i).zip(refined.iter().copied()));
            (Some(pose::evaluate(&truth, &before)), Some(pose::evaluate(&truth, &after)))
        }
        _ => (None, None),
    };
    let metres: Vec<f64> = per_view.iter().map(|m| m.metres).collect();
    let degrees: Vec<f64> = per_view.iter().map(|m| m.degrees).collect();
    Ok(PoseRefinement {
        model: dir.display().to_string(),
        median_metres: median(metres.clone()),
        max_metres: metres.iter().copied().fold(0.0, f64::max),
        median_degrees: median(degrees.clone()),
        max_degrees: degrees.iter().copied().fold(0.0, f64::max),
        per_view,
        before,
        after,
    })
}

/// The folder of the model that `out`'s mesh lies in: the refined poses
/// where they were refined from `out/sfm` as it is now, else `out/sfm`.
pub fn frame(out: &Path) -> PathBuf {
    let (refined, sfm) = (out.join(DIR), out.join("sfm"));
    let made_from = std::fs::read_to_string(refined.join(SOURCE)).ok();
    match (made_from, Posed::model_id(&sfm)) {
        (Some(a), Ok(b)) if a == b => refined,
        _ => sfm,
    }
}

/// Removes `out/DIR`'s marker, so that no refined poses are taken until a
/// run writes them again.
pub fn forget(out: &Path) -> Result<()> {
    forget_in(out, DIR)
}

fn forget_in(out: &Path, dir: &str) -> Result<()> {
    let marker = out.join(dir).join(SOURCE);
    if marker.exists() {
        std::fs::remove_file(&marker).with_context(|| format!("{}: cannot remove", marker.display()))?;
    }
    Ok(())
}
