//! A reconstruction as a COLMAP model: its images' keypoints, its points
//! with their colours and errors.

use crate::scene::camera::Erp;
use crate::scene::capture::Capture;
use crate::scene::colmap::{ColmapCamera, ColmapImage, ColmapModel, ColmapPoint};
use crate::sfm::{mapper, tracks, triangulation};
use anyhow::Result;

/// Wall time of the mapper's local (or global) bundle adjustments, summed
/// (each one is in the report's `mapper.adjustments`).
pub(super) fn adjustment_seconds(rec: &mapper::Reconstruction, global: bool) -> f64 {
    rec.stats.adjustments.iter().filter(|r| r.global == global).map(|r| r.seconds).sum()
}

/// Colour each point from the panorama of its first observation, loading
/// one panorama at a time (a Matterport-scale capture does not fit in
/// memory all at once).
pub(super) fn colour_points(model: &mut ColmapModel, cap: &Capture) -> Result<()> {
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

pub(super) struct ModelStats {
    pub observations: usize,
    pub mean_track_length: f64,
    pub mean_error_deg: f64,
    pub median_error_deg: f64,
}

/// The COLMAP model of a reconstruction: each registered image's keypoints
/// are the live observations of triangulated tracks, in track order.
/// Points are uncoloured here (`colour_points`).
pub(super) fn colmap_model(rec: &mapper::Reconstruction, trk: &[tracks::Track], names: &[String], erp: Erp) -> (ColmapModel, ModelStats) {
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
