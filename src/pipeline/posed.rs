//! The posed panoramas the geometry stages work on: poses from `OUT/sfm`
//! (or the capture's `gt.json`), and the box to reconstruct in.

use super::fingerprint;
use crate::export::colmap;
use crate::geometry::hash_grid::Bounds;
use crate::scene::camera::Pose;
use crate::scene::capture::gt::GroundTruth;
use crate::scene::capture::Capture;
use crate::scene::colmap::ColmapModel;
use anyhow::{bail, Context, Result};
use glam::{DVec3, Vec3};
use std::path::Path;

/// Where the stages after sfm take the cameras' poses from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Poses {
    /// The model in the output folder's `sfm/`.
    Sfm,
    /// The capture's `gt.json` (for evaluating the later stages alone).
    Gt,
}

pub struct Posed {
    /// (index into the capture's images, cam_from_world).
    pub poses: Vec<(usize, Pose)>,
    pub bounds: Bounds,
    /// The SfM model, when the poses come from one.
    pub model: Option<ColmapModel>,
    /// The hash of the files the poses were read from (the model's, or
    /// `gt.json`): what the later stages' fingerprints record.
    pub id: String,
}

impl Posed {
    pub fn load(out: &Path, cap: &Capture, source: Poses, margin: f32) -> Result<Self> {
        let mut poses = vec![];
        let mut model = None;
        let id;
        if source == Poses::Gt {
            let path = cap.root.join("gt.json");
            let gt = GroundTruth::load(&path)?;
            id = fingerprint::files_hash(&[&path])?;
            for im in &gt.images {
                if let Some(i) = cap.names.iter().position(|n| *n == im.name) {
                    poses.push((i, im.pose()));
                }
            }
        } else {
            let dir = out.join("sfm");
            let m = colmap::read_text(&dir).with_context(|| format!("{}: run `im360-gpu sfm` first, or pass --gt", dir.display()))?;
            fingerprint::check_capture(
                &dir.join(fingerprint::FILE),
                cap,
                "the model was",
                "run `im360-gpu sfm` on this capture, or give another output folder",
            )?;
            id = fingerprint::files_hash(
                &["cameras.txt", "images.txt", "points3D.txt"].map(|f| dir.join(f)).iter().map(|p| p.as_path()).collect::<Vec<_>>(),
            )?;
            for im in &m.images {
                match cap.names.iter().position(|n| *n == im.name) {
                    Some(i) => poses.push((i, im.pose)),
                    None => bail!("{}: image {} is not in {}", dir.display(), im.name, cap.root.display()),
                }
            }
            model = Some(m);
        }
        if poses.is_empty() {
            bail!("no posed images: the model and {} share no image names", cap.root.display());
        }
        let points: Vec<DVec3> = model.iter().flat_map(|m| m.points.iter().map(|p| DVec3::from_array(p.xyz))).collect();
        let bounds = bounds(&poses, &points, margin);
        Ok(Self { poses, bounds, model, id })
    }

    pub fn source(&self) -> Poses {
        if self.model.is_some() {
            Poses::Sfm
        } else {
            Poses::Gt
        }
    }

    /// The image's file stem, the name of its prior maps.
    pub fn stem(cap: &Capture, i: usize) -> String {
        Path::new(&cap.names[i]).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

/// The cameras' box, grown to the sparse points' 1st-99th percentiles plus
/// 10% (stray points do not blow it up), or by `margin` without points.
fn bounds(poses: &[(usize, Pose)], points: &[DVec3], margin: f32) -> Bounds {
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for (_, p) in poses {
        let c = p.center().as_vec3();
        lo = lo.min(c);
        hi = hi.max(c);
    }
    if points.len() >= 50 {
        let pct = |axis: usize| {
            let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            (v[v.len() / 100] as f32, v[v.len() - 1 - v.len() / 100] as f32)
        };
        for axis in 0..3 {
            let (a0, a1) = pct(axis);
            let pad = 0.1 * (a1 - a0);
            lo[axis] = lo[axis].min(a0 - pad);
            hi[axis] = hi[axis].max(a1 + pad);
        }
    } else {
        lo -= Vec3::splat(margin);
        hi += Vec3::splat(margin);
    }
    Bounds { min: lo, size: hi - lo }
}
