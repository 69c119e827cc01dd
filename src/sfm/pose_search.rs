//! Pose search for a pair whose sparse matches gave no pose. Two levelled
//! panoramas differ by a yaw and a direction of translation on the
//! horizon (a small tilt aside): two angles. A wide pair's descriptor
//! matches hold a few true ones among many wrong ones, too few for RANSAC
//! or the upright scan, but any two true ones make its pose: the
//! hypotheses are the poses that pairs of matches make (`seeded`), and
//! each gets the dense matcher's sweep and left-right check on
//! low-resolution panoramas, scored by how many queries return to
//! themselves, weighted by parallax (`seeded_peaks`). When no two matches
//! make a pose, a coarse grid of the two angles is searched instead, and
//! its best distinct peaks again on a finer grid at a higher resolution
//! (`search`). The peaks are candidates only: the caller verifies them
//! with the dense matcher at its working size.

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
    /// Distinct peaks kept: of the seeded hypotheses, or of the coarse grid
    /// (each searched again on the fine grid).
    pub peaks: usize,
    /// Two peaks closer than this in yaw and in azimuth are one, degrees.
    pub separation_deg: f64,
    /// Query spacing of the sweeps, in pixels of each level.
    pub grid: u32,
    /// Hypotheses per batch of dispatches (bounds the buffers' size).
    pub batch: usize,
    /// The hypotheses that pairs of sparse matches make (`seeded`).
    pub seed: SeedOptions,
    /// Width of the panoramas those are scored on: at 128 a door is a few
    /// pixels wide (`h3506c`'s corridor-bedroom doorway ranked 52nd of the
    /// coarse grid there, 7th at 256).
    pub seeded_width: u32,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self {
            coarse_width: 128,
            coarse_step_deg: 6.0,
            fine_width: 256,
            peaks: 6,
            separation_deg: 15.0,
            grid: 4,
            batch: 512,
            seed: SeedOptions::default(),
            seeded_width: 256,
        }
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

/// Settings of the hypotheses that pairs of sparse matches make.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeedOptions {
    /// Yaw step of the scan, degrees.
    pub yaw_step_deg: f64,
    /// A match explains a hypothesis within this epipolar angle, degrees.
    pub threshold_deg: f64,
    /// Most elevation of the baseline: both cameras stand on one floor at
    /// nearly one height, degrees.
    pub max_elevation_deg: f64,
    /// Fewest matches that explain a hypothesis (its own two included).
    pub min_support: usize,
    /// Bin of yaw and of azimuth in which only the best hypothesis is kept, degrees.
    pub bin_deg: f64,
    /// At most this many hypotheses, most explained first.
    pub max_hypotheses: usize,
    /// Only the first this many matches make hypotheses (the cost grows
    /// with the square of their number, times the matches); every match
    /// still explains them.
    pub max_seeds: usize,
}

impl Default for SeedOptions {
    fn default() -> Self {
        Self {
            yaw_step_deg: 1.0,
            threshold_deg: 1.0,
            max_elevation_deg: 10.0,
            min_support: 3,
            bin_deg: 2.0,
            max_hypotheses: 256,
            max_seeds: 120,
        }
    }
}

/// The `(yaw, azimuth)` of the upright poses that pairs of sparse matches
/// `u1[k] <-> u2[k]` make, most explained first, with how many matches
/// explain each. At each yaw a pair of matches fixes the translation as
/// the line common to their epipolar planes; a pair whose baseline climbs
/// more than `max_elevation_deg` is no pose between panoramas on one floor,
/// and the others are kept as their yaw and azimuth, on the horizon. A
/// wide or doorway pair has only two to eight true matches among fifty to
/// a hundred, too few for the upright scan's ten, but any two of them make
/// its pose, before the cut to `max_hypotheses`: wrong matches near the
/// horizon, or with little parallax at a yaw, explain many chance poses
/// too, and with a hundred matches the true one can rank below the cut.
pub fn seeded(u1: &[DVec3], u2: &[DVec3], o: &SeedOptions) -> Vec<(f64, f64, usize)> {
    debug_assert!(o.yaw_step_deg > 0.0 && o.bin_deg > 0.0);
    let n = u1.len().min(u2.len());
    let th2 = crate::scene::camera::epipolar::sin2_threshold(o.threshold_deg);
    let max_y = o.max_elevation_deg.to_radians().sin();
    let bins = (360.0 / o.bin_deg).round().max(1.0) as usize;
    let bin = |deg: f64| (deg / o.bin_deg) as usize % bins;
    let mut best: std::collections::BTreeMap<(usize, usize), (usize, f64, f64)> = Default::default();
    let steps = (360.0 / o.yaw_step_deg).round().max(1.0) as usize;
    let seeds = n.min(o.max_seeds);
    for k in 0..steps {
        let yaw = k as f64 * 360.0 / steps as f64;
        let rot = DMat3::from_rotation_y(yaw.to_radians());
        let planes: Vec<DVec3> = (0..seeds).map(|m| (rot * u1[m]).cross(u2[m])).collect();
        for i in 0..seeds {
            for j in i + 1..seeds {
                let t = planes[i].cross(planes[j]);
                if t.length_squared() < 1e-18 {
                    continue;
                }
                let t = t.normalize();
                if t.y.abs() > max_y {
                    continue;
                }
                let pose = Pose::new(rot, t);
                let e = crate::scene::camera::epipolar::essential(&pose);
                let explains = |m: &usize| crate::scene::camera::epipolar::sin2_error(&e, u1[*m], u2[*m]) < th2;
                // Counted first: most pairs of matches make a chance pose that few explain.
                if (0..n).filter(explains).count() < o.min_support {
                    continue;
                }
                let explained: Vec<usize> = (0..n).filter(explains).collect();
                let (_, az) = angles_of(&signed(pose, &explained, u1, u2));
                let slot = best.entry((bin(yaw), bin(az))).or_insert((0, yaw, az));
                if explained.len() > slot.0 {
                    *slot = (explained.len(), yaw, az);
                }
            }
        }
    }
    let mut out: Vec<(f64, f64, usize)> = best.into_values().map(|(c, y, a)| (y, a, c)).collect();
    // Most explained first; ties in the bins' order, so the list is deterministic.
    out.sort_by_key(|x| std::cmp::Reverse(x.2));
    out.truncate(o.max_hypotheses);
    out
}

/// `pose` or its translation reversed, whichever puts more of the
/// `explained` matches in front of both cameras.
fn signed(pose: Pose, explained: &[usize], u1: &[DVec3], u2: &[DVec3]) -> Pose {
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = explained.iter().map(|&m| (u1[m], u2[m])).unzip();
    let minus = Pose::new(pose.rotation, -pose.translation);
    let in_front = |p: &Pose| super::essential::count_in_front(p, &a, &b);
    if in_front(&minus) > in_front(&pose) {
        minus
    } else {
        pose
    }
}

/// The distinct peaks, best first, of the hypotheses that a pair's sparse
/// matches make (`seeded`), scored by dense sweeps of `a` and `b` (working
/// panoramas, turned level) brought to `o.seeded_width`; empty when no
/// hypothesis has `o.seed.min_support`, or none scores.
pub fn seeded_peaks(
    ctx: &GpuContext,
    (a, b): (&Raster, &Raster),
    u1: &[DVec3],
    u2: &[DVec3],
    d: &DenseOptions,
    o: &SearchOptions,
    full_parallax_deg: f64,
) -> Result<Vec<Scored>> {
    let _span = crate::timing::span("pose_search.seeded");
    let hypotheses: Vec<(f64, f64)> = seeded(u1, u2, &o.seed).iter().map(|h| (h.0, h.1)).collect();
    if hypotheses.is_empty() {
        return Ok(vec![]);
    }
    let (la, lb) = at_width(ctx, (a, b), o.seeded_width)?;
    let w = Working::new(ctx, &[&la, &lb], &level_options(d, o))?;
    let scored = score(&w, &hypotheses, d, o, full_parallax_deg)?;
    Ok(peaks(&scored, o.peaks, o.separation_deg))
}

/// The pair's panoramas of a search level, brought to `width`.
fn at_width(ctx: &GpuContext, (a, b): (&Raster, &Raster), width: u32) -> Result<(Raster, Raster)> {
    let to = |r: &Raster| crate::resample::erp_downsample::to_width(ctx, r, true, width);
    Ok((to(a)?, to(b)?))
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
    let level = |width: u32| at_width(ctx, (a, b), width);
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

    /// `truth` bearings of points in a room seen from the identity and from
    /// `rel`, then `outliers` random pairs of bearings.
    fn matches(rel: &Pose, truth: usize, outliers: usize, seed: u32) -> (Vec<DVec3>, Vec<DVec3>) {
        let r = |k: u32| (crate::random::pcg_hash(seed ^ crate::random::pcg_hash(k)) as f64 / u32::MAX as f64) * 2.0 - 1.0;
        let (mut u1, mut u2) = (vec![], vec![]);
        for k in 0..truth as u32 {
            // Walls, floor and ceiling of a room around both cameras.
            let x = DVec3::new(4.0 * r(3 * k), 1.4 * r(3 * k + 1), 4.0 * r(3 * k + 2));
            u1.push(x.normalize());
            u2.push(rel.transform(x).normalize());
        }
        for k in 0..outliers as u32 {
            let b = |o: u32| DVec3::new(r(1000 + 6 * k + o), 0.5 * r(1001 + 6 * k + o), r(1002 + 6 * k + o)).normalize();
            u1.push(b(0));
            u2.push(b(3));
        }
        (u1, u2)
    }

    #[test]
    fn four_true_matches_among_sixty_make_the_pose_and_a_climbing_baseline_none() {
        let o = SeedOptions::default();
        for (yaw, az) in [(230.0, 171.0), (3.0, 359.0), (120.0, 45.0), (359.0, 2.0)] {
            let rel = hypothesis(yaw, az);
            let (u1, u2) = matches(&rel, 4, 56, yaw as u32);
            let h = seeded(&u1, &u2, &o);
            // Near the truth: the best of a bin may take in a stray match or
            // two and lie a bin or two off; dense matching refines it.
            let near = h.iter().find(|x| circle_gap(x.0, yaw) <= 3.0 && circle_gap(x.1, az) <= 6.0);
            assert!(near.is_some_and(|x| x.2 >= 4), "yaw {yaw} az {az}: {:?}", &h[..h.len().min(5)]);
            assert!(h.len() <= o.max_hypotheses);
            assert!(h.windows(2).all(|w| w[0].2 >= w[1].2), "most explained first");
            assert_eq!(h, seeded(&u1, &u2, &o), "the same matches give the same list");
        }
        // A baseline that climbs 30 degrees is no pose of one floor; allowed
        // to climb 40, its six matches make it.
        let c = DVec3::new(0.0, 30f64.to_radians().tan(), 1.0);
        let rel = Pose::from_center(DMat3::from_rotation_y(20f64.to_radians()), c);
        let (u1, u2) = matches(&rel, 6, 0, 7);
        assert!(seeded(&u1, &u2, &o).iter().all(|x| x.2 < 6), "{:?}", seeded(&u1, &u2, &o));
        let steep = seeded(&u1, &u2, &SeedOptions { max_elevation_deg: 40.0, ..o });
        assert!(steep.first().is_some_and(|x| x.2 == 6 && circle_gap(x.0, 20.0) <= 1.0), "{steep:?}");
        assert!(seeded(&[], &[], &o).is_empty());
        assert!(seeded(&u1[..1], &u2[..1], &o).is_empty());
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
