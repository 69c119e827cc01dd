//! Pose search without sparse matches. Two levelled panoramas differ by a
//! yaw and a direction of translation on the horizon (a small tilt aside):
//! two angles. When the descriptor matches of a wide pair give no pose
//! (a few consistent matches among many wrong ones), that space is small
//! enough to search directly: every hypothesis of a coarse grid gets the
//! dense matcher's sweep and left-right check on low-resolution
//! panoramas, scored by how many queries return to themselves, weighted by
//! parallax; the best distinct peaks are then searched again on a finer
//! grid at a higher resolution. The peaks are candidates only: the caller
//! verifies them with the dense matcher at its working size.

use super::dense::{self, DenseOptions, Working};
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::scene::camera::Pose;
use anyhow::Result;
use glam::{DMat3, DVec3};

/// Settings of a search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchOptions {
    /// Width of the coarse grid's panoramas.
    pub coarse_width: u32,
    /// Coarse grid steps of yaw and of the translation's azimuth, degrees.
    pub coarse_step_deg: f64,
    /// Width of the fine search's panoramas.
    pub fine_width: u32,
    /// Distinct coarse peaks searched again on the fine grid.
    pub peaks: usize,
    /// Two peaks closer than this in yaw and in azimuth are one, degrees.
    pub separation_deg: f64,
    /// Query spacing of the sweeps, in pixels of each level.
    pub grid: u32,
    /// Hypotheses per batch of dispatches (bounds the buffers' size).
    pub batch: usize,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self { coarse_width: 128, coarse_step_deg: 6.0, fine_width: 256, peaks: 6, separation_deg: 15.0, grid: 4, batch: 512 }
    }
}

/// A hypothesis and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scored {
    /// `b_from_a`, upright, unit translation.
    pub pose: Pose,
    pub yaw_deg: f64,
    /// Azimuth of b's centre seen from a, degrees.
    pub azimuth_deg: f64,
    /// Left-right consistent sweep matches, weighted by parallax.
    pub score: f64,
}

/// The upright pose that turns by `yaw_deg` about the vertical and has b's
/// centre at `azimuth_deg` on a's horizon.
pub fn hypothesis(yaw_deg: f64, azimuth_deg: f64) -> Pose {
    let c = DVec3::new(azimuth_deg.to_radians().sin(), 0.0, azimuth_deg.to_radians().cos());
    Pose::from_center(DMat3::from_rotation_y(yaw_deg.to_radians()), c)
}

/// The yaw and the azimuth of b's centre of an upright-ish pose, degrees in [0, 360).
pub fn angles_of(pose: &Pose) -> (f64, f64) {
    let yaw = super::upright::yaw_of(&pose.rotation).to_degrees();
    let c = pose.center();
    (yaw.rem_euclid(360.0), c.x.atan2(c.z).to_degrees().rem_euclid(360.0))
}

/// Every `(yaw, azimuth)` of a grid of `step_deg` over both circles.
pub fn grid(step_deg: f64) -> Vec<(f64, f64)> {
    let n = (360.0 / step_deg).round().max(1.0) as usize;
    let step = 360.0 / n as f64;
    (0..n).flat_map(|y| (0..n).map(move |a| (y as f64 * step, a as f64 * step))).collect()
}

/// The sweep options of a search level: the dense matcher's, on a
/// `grid`-spaced query grid.
fn level_options(d: &DenseOptions, o: &SearchOptions) -> DenseOptions {
    DenseOptions { grid: o.grid, sweep_stride: 1, ..*d }
}

/// Score each `(yaw, azimuth)` on `w` (the pair in layers 0 and 1).
pub fn score(w: &Working, angles: &[(f64, f64)], d: &DenseOptions, o: &SearchOptions, full_parallax_deg: f64) -> Result<Vec<Scored>> {
    let lo = level_options(d, o);
    let mut out = Vec::with_capacity(angles.len());
    for chunk in angles.chunks(o.batch.max(1)) {
        let jobs: Vec<(Pose, (u32, u32))> = chunk.iter().map(|&(y, a)| (hypothesis(y, a), (0, 1))).collect();
        for ((&(yaw_deg, azimuth_deg), (pose, _)), m) in chunk.iter().zip(&jobs).zip(w.consistent(&jobs, &lo)?) {
            let score = m.iter().map(|(u1, u2)| dense::parallax_weight(pose, *u1, *u2, full_parallax_deg)).sum();
            out.push(Scored { pose: *pose, yaw_deg, azimuth_deg, score });
        }
    }
    Ok(out)
}

/// Angle between two angles on the circle, degrees.
fn circle_gap(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// At most `n` of `scored`, best first, no two within `separation_deg` in
/// both yaw and azimuth. Ties go to the earlier hypothesis.
pub fn peaks(scored: &[Scored], n: usize, separation_deg: f64) -> Vec<Scored> {
    let mut order: Vec<usize> = (0..scored.len()).collect();
    order.sort_by(|&a, &b| scored[b].score.total_cmp(&scored[a].score).then(a.cmp(&b)));
    let mut out: Vec<Scored> = vec![];
    for k in order {
        if out.len() >= n {
            break;
        }
        let s = scored[k];
        let near =
            |p: &Scored| circle_gap(p.yaw_deg, s.yaw_deg) < separation_deg && circle_gap(p.azimuth_deg, s.azimuth_deg) < separation_deg;
        if s.score > 0.0 && !out.iter().any(near) {
            out.push(s);
        }
    }
    out
}

/// The search of a pair of working panoramas `a` and `b` (RGBA8, one
/// size, mask in alpha): the coarse grid's peaks, each searched again on a
/// grid a third as fine around it at `fine_width`. Best first.
pub fn search(
    ctx: &GpuContext,
    a: &Raster,
    b: &Raster,
    d: &DenseOptions,
    o: &SearchOptions,
    full_parallax_deg: f64,
) -> Result<Vec<Scored>> {
    let _span = crate::timing::span("pose_search.grid");
    let level = |width: u32| -> Result<(Raster, Raster)> {
        let to = |r: &Raster| crate::resample::erp_downsample::to_width(ctx, r, true, width);
        Ok((to(a)?, to(b)?))
    };
    let (ca, cb) = level(o.coarse_width)?;
    let lo = level_options(d, o);
    let coarse = Working::new(ctx, &[&ca, &cb], &lo)?;
    let scored = score(&coarse, &grid(o.coarse_step_deg), d, o, full_parallax_deg)?;
    let found = peaks(&scored, o.peaks, o.separation_deg);
    let (fa, fb) = level(o.fine_width)?;
    let fine = Working::new(ctx, &[&fa, &fb], &lo)?;
    let step = 360.0 / (360.0 / o.coarse_step_deg).round().max(1.0) / 3.0;
    let around: Vec<(f64, f64)> = found
        .iter()
        .flat_map(|p| {
            (-3..=3).flat_map(move |i| {
                (-3..=3)
                    .map(move |j| ((p.yaw_deg + i as f64 * step).rem_euclid(360.0), (p.azimuth_deg + j as f64 * step).rem_euclid(360.0)))
            })
        })
        .collect();
    let refined = score(&fine, &around, d, o, full_parallax_deg)?;
    let mut best: Vec<Scored> = refined
        .chunks(49)
        // The first of equal scores, as `peaks` takes them.
        .map(|c| *c.iter().rev().max_by(|x, y| x.score.total_cmp(&y.score)).expect("49 hypotheses a peak"))
        .collect();
    best.sort_by(|x, y| y.score.total_cmp(&x.score));
    log::debug!(
        "pose search: {} coarse hypotheses, {} peaks, best score {:.1}",
        scored.len(),
        best.len(),
        best.first().map_or(0.0, |p| p.score)
    );
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hypothesis_has_the_yaw_and_the_direction_it_was_made_with() {
        for (y, a) in [(0.0, 0.0), (37.0, 300.0), (359.0, 181.0), (180.0, 90.0)] {
            let p = hypothesis(y, a);
            let (yy, aa) = angles_of(&p);
            assert!(circle_gap(yy, y) < 1e-9 && circle_gap(aa, a) < 1e-9, "{y} {a}: {yy} {aa}");
            assert!(p.tilt() < 1e-12);
            assert!((p.translation.length() - 1.0).abs() < 1e-12);
        }
        assert_eq!(grid(6.0).len(), 3600);
        assert_eq!(grid(360.0), vec![(0.0, 0.0)]);
    }

    #[test]
    fn peaks_are_distinct_and_best_first() {
        let s = |y: f64, a: f64, score: f64| Scored { pose: hypothesis(y, a), yaw_deg: y, azimuth_deg: a, score };
        let all = [s(0.0, 0.0, 5.0), s(6.0, 354.0, 9.0), s(180.0, 0.0, 7.0), s(0.0, 90.0, 7.0), s(90.0, 90.0, 0.0)];
        let p = peaks(&all, 5, 15.0);
        let scores: Vec<f64> = p.iter().map(|x| x.score).collect();
        assert_eq!(scores, vec![9.0, 7.0, 7.0], "the 5 is within 15 degrees of the 9 across the seam; zero scores are no peak");
        assert_eq!((p[1].yaw_deg, p[1].azimuth_deg), (180.0, 0.0), "a tie goes to the earlier");
        assert_eq!(peaks(&all, 1, 15.0).len(), 1);
        assert!(peaks(&[], 3, 15.0).is_empty());
    }
}
