//! The posed panoramas the geometry stages work on: poses from `OUT/sfm`
//! (or the capture's `gt.json`), and the box to reconstruct in.

use super::fingerprint;
use crate::export::colmap;
use crate::geometry::hash_grid::Bounds;
use crate::geometry::views::PriorImage;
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

#[derive(Clone)]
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
            id = Self::model_id(&dir)?;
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

    /// These SfM poses as the geometry stage refined them, where it wrote
    /// refined poses from these very ones (`geometry/poses`); otherwise
    /// unchanged. The mesh lies in the refined poses' frame, so what views
    /// it again (the texture) takes them.
    pub fn refined(self, out: &Path, cap: &Capture) -> Result<Self> {
        use super::geometry::poses::{DIR, SOURCE};
        let dir = out.join(DIR);
        let made_from = std::fs::read_to_string(dir.join(SOURCE)).ok();
        if self.model.is_none() || made_from.as_deref() != Some(self.id.as_str()) {
            return Ok(self);
        }
        let m = colmap::read_text(&dir)?;
        let mut poses = Vec::with_capacity(self.poses.len());
        for (i, _) in &self.poses {
            match m.images.iter().find(|im| im.name == cap.names[*i]) {
                Some(im) => poses.push((*i, im.pose)),
                None => bail!("{}: the refined poses lack {}; run `im360-gpu geometry` again", dir.display(), cap.names[*i]),
            }
        }
        let id = fingerprint::files_hash(&["images.txt", SOURCE].map(|f| dir.join(f)).iter().map(|p| p.as_path()).collect::<Vec<_>>())?;
        Ok(Self { poses, id, model: Some(m), ..self })
    }

    /// What identifies the SfM model in `dir`: the hash of its files.
    pub fn model_id(dir: &Path) -> Result<String> {
        fingerprint::files_hash(
            &["cameras.txt", "images.txt", "points3D.txt"].map(|f| dir.join(f)).iter().map(|p| p.as_path()).collect::<Vec<_>>(),
        )
    }

    pub fn source(&self) -> Poses {
        if self.model.is_some() {
            Poses::Sfm
        } else {
            Poses::Gt
        }
    }

    /// The posed cameras that `gt` names too, in `gt`'s order: `(ours, the
    /// truth's)`, for a similarity between the frames.
    pub fn matched_with(&self, cap: &Capture, gt: &GroundTruth) -> Vec<(Pose, Pose)> {
        gt.images.iter().filter_map(|im| self.poses.iter().find(|(i, _)| cap.names[*i] == im.name).map(|(_, p)| (*p, im.pose()))).collect()
    }

    /// The same cameras at `poses` (in this order), such as refined ones.
    pub fn moved_to(&self, poses: &[Pose]) -> Self {
        Self { poses: self.poses.iter().zip(poses).map(|((i, _), p)| (*i, *p)).collect(), ..self.clone() }
    }

    /// These cameras with their bounds shrunk to what the priors in `dir`
    /// see (`seen_box`), never grown; `voxel`: the mesh's cell, the least
    /// room left beyond the box.
    pub fn bounded_by_priors(self, cap: &Capture, dir: &Path, voxel: f32) -> Result<Self> {
        let mut views = Vec::with_capacity(self.poses.len());
        for (i, pose) in &self.poses {
            let prior = PriorImage::load(dir, &Self::stem(cap, *i), &cap.names[*i])?;
            views.push(prior_points(&prior, pose));
        }
        let centres: Vec<Vec3> = self.poses.iter().map(|(_, p)| p.center().as_vec3()).collect();
        let Some((lo, hi)) = seen_box(&views, &centres, 2.0 * voxel) else { return Ok(self) };
        let (slo, shi) = (self.bounds.min, self.bounds.min + self.bounds.size);
        let (lo, hi) = (lo.max(slo), hi.min(shi));
        Ok(Self { bounds: Bounds { min: lo, size: (hi - lo).max(Vec3::splat(voxel)) }, ..self })
    }

    /// The image's file stem, the name of its prior maps.
    pub fn stem(cap: &Capture, i: usize) -> String {
        Path::new(&cap.names[i]).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

/// The cameras' box grown by `margin`, and further to the sparse points'
/// 1st-99th percentiles plus 10% where they reach beyond it (stray points
/// do not blow it up). The points only grow it: they lie on the textured
/// surfaces, and a room's plain walls beyond them still need room.
fn bounds(poses: &[(usize, Pose)], points: &[DVec3], margin: f32) -> Bounds {
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for (_, p) in poses {
        let c = p.center().as_vec3();
        lo = lo.min(c);
        hi = hi.max(c);
    }
    lo -= Vec3::splat(margin);
    hi += Vec3::splat(margin);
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
    }
    Bounds { min: lo, size: hi - lo }
}

/// Share of a view's prior points left out at each end of each axis: the
/// stray depths of a wrong stereo match or a plane stretched too far.
const SEEN_TRIM: f64 = 0.01;
/// How far the box reaches beyond the views' trimmed extents, as a share
/// of each axis's extent (plus the least room given).
const SEEN_PAD: f32 = 0.05;
/// A view's points taken for its extent: every so many of its prior pixels.
const SEEN_STRIDE: usize = 4;

/// Every `SEEN_STRIDE`-th prior point of a view, in the world frame.
fn prior_points(prior: &PriorImage, pose: &Pose) -> Vec<Vec3> {
    let erp = crate::scene::camera::Erp::new(prior.width, prior.height);
    let inv = pose.inverse();
    let w = prior.width as usize;
    prior
        .depth
        .iter()
        .enumerate()
        .step_by(SEEN_STRIDE)
        .filter(|(_, d)| d.is_finite() && **d > 0.0)
        .map(|(p, d)| inv.transform(*d as f64 * erp.pixel_center_bearing((p % w) as u32, (p / w) as u32)).as_vec3())
        .collect()
}

/// The box of what the views see: the union over views of each one's
/// points between their 1st and 99th percentiles per axis, and the
/// cameras, grown by `SEEN_PAD` of its extent plus `least`. A room at the
/// building's end fills much of its own views, where a percentile over all
/// the views' points together would cut it. `None` without points.
fn seen_box(views: &[Vec<Vec3>], centres: &[Vec3], least: f32) -> Option<(Vec3, Vec3)> {
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    let mut any = false;
    for pts in views.iter().filter(|p| !p.is_empty()) {
        any = true;
        for axis in 0..3 {
            let mut v: Vec<f32> = pts.iter().map(|p| p[axis]).collect();
            v.sort_by(f32::total_cmp);
            let trim = (SEEN_TRIM * v.len() as f64) as usize;
            lo[axis] = lo[axis].min(v[trim]);
            hi[axis] = hi[axis].max(v[v.len() - 1 - trim]);
        }
    }
    if !any {
        return None;
    }
    for c in centres {
        lo = lo.min(*c);
        hi = hi.max(*c);
    }
    let pad = SEEN_PAD * (hi - lo) + Vec3::splat(least);
    Some((lo - pad, hi + pad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn points_only_grow_the_cameras_box() {
        let poses = [(0, Pose::from_center(DMat3::IDENTITY, DVec3::ZERO)), (1, Pose::from_center(DMat3::IDENTITY, DVec3::X))];
        let margin = bounds(&poses, &[], 2.0);
        assert_eq!((margin.min, margin.size), (Vec3::new(-2.0, -2.0, -2.0), Vec3::new(5.0, 4.0, 4.0)));
        // Points well inside the margin's box leave it as it is...
        let inside: Vec<DVec3> = (0..100).map(|k| DVec3::new(0.01 * k as f64, 0.5, -0.5)).collect();
        let b = bounds(&poses, &inside, 2.0);
        assert_eq!((b.min, b.size), (margin.min, margin.size));
        // ...and a wall of them beyond it grows it there: to their 99th
        // percentile and 10% of their 1st-99th spread.
        let beyond: Vec<DVec3> = (0..100).map(|k| DVec3::new(0.0, 0.0, 4.0 + 0.01 * k as f64)).collect();
        let b = bounds(&poses, &beyond, 2.0);
        assert_eq!(b.min, margin.min);
        assert!((b.min.z + b.size.z - (4.98 + 0.1 * (4.98 - 4.01))).abs() < 1e-4, "{b:?}");
    }

    #[test]
    fn the_seen_box_is_each_views_trimmed_extent_grown() {
        // A 10 x 4 x 3 room seen by one view, with 50 of its 10 000 points
        // strays far below the floor; a second view sees a room beyond it
        // with 2 000 points, a sixth of all.
        let grid = |x0: f32, x1: f32, n: usize| -> Vec<Vec3> {
            // The two lowest and the two highest of the 100 x values are the ends, 2% of the points each.
            let t = |k: usize| ((k % 100) as f32 - 1.0).clamp(0.0, 97.0) / 97.0;
            (0..n).map(|k| Vec3::new(x0 + (x1 - x0) * t(k), 4.0 * (k / 100 % 10) as f32 / 9.0, 3.0 * (k % 7) as f32 / 6.0)).collect()
        };
        let mut first = grid(0.0, 10.0, 10_000);
        for p in first.iter_mut().take(50) {
            p.z = -5.0;
        }
        let second = grid(10.0, 14.0, 2000);
        let (lo, hi) = seen_box(&[first.clone(), second, vec![]], &[Vec3::new(2.0, 2.0, 1.5)], 0.1).expect("points");
        let pad = 0.05 * Vec3::new(14.0, 4.0, 3.0) + Vec3::splat(0.1);
        assert!((lo - (Vec3::ZERO - pad)).abs().max_element() < 1e-4, "{lo}");
        assert!((hi - (Vec3::new(14.0, 4.0, 3.0) + pad)).abs().max_element() < 1e-4, "{hi}");
        // The strays count where they are more than the trimmed share.
        for p in first.iter_mut().take(200) {
            p.z = -5.0;
        }
        assert!((seen_box(&[first], &[], 0.0).expect("points").0.z - (-5.0 - 0.05 * 8.0)).abs() < 1e-5);
        assert_eq!(seen_box(&[vec![], vec![]], &[Vec3::ZERO], 0.1), None);
    }
}
