//! Incremental mapping on bearings, in COLMAP's order: an initial pair from
//! its verified relative pose, triangulation of the tracks two registered
//! images see, then image after image registered by P3P RANSAC against the
//! triangulated tracks. After each registration: triangulation of what the
//! image adds, a local bundle adjustment (the image and its most covisible
//! neighbours, soft-L1) and filtering of observations by angular error;
//! each time the model has grown by a quarter, and at the end, a global
//! bundle adjustment (squared loss, after filtering), filtering again and
//! retriangulation of the tracks that had no point.
//!
//! Images that cannot be registered are reported, with the components of
//! the pair graph.

use super::absolute_pose::{self, AbsoluteOptions};
use super::bundle::{self, BundleOptions, Loss};
use super::tracks::Track;
use super::triangulation::{self, Observation, Rejected, TriangulationOptions};
use crate::scene::camera::{Erp, Pose};
use anyhow::Result;
use glam::DVec3;
use std::collections::{BTreeMap, BTreeSet};

/// A verified pair: `b_from_a` with unit translation, and how many matches support it.
#[derive(Clone, Copy, Debug)]
pub struct PairGeometry {
    pub a: usize,
    pub b: usize,
    pub rel: Pose,
    pub support: usize,
}

/// The verified matches of a pair, as bearings `(in a, in b)`.
#[derive(Clone, Debug, Default)]
pub struct PairBearings {
    pub a: usize,
    pub b: usize,
    pub matches: Vec<(DVec3, DVec3)>,
}

#[derive(Clone, Debug)]
pub struct MapperOptions {
    pub triangulation: TriangulationOptions,
    pub absolute: AbsoluteOptions,
    /// Observations further than this from their point are dropped after
    /// each bundle adjustment, degrees.
    pub filter_error_deg: f64,
    /// Registered images adjusted with each new one (most covisible first).
    pub local_neighbours: usize,
    /// Soft-L1 scale of the local adjustment, degrees.
    pub local_loss_deg: f64,
    pub local: BundleOptions,
    pub global: BundleOptions,
    /// A global adjustment runs when the model has grown by this factor.
    pub global_growth: f64,
    /// Off: no bundle adjustment at all (each pose refined on its own).
    pub bundle_adjust: bool,
    /// The panoramas are levelled (+y is down in every camera): a room
    /// reached through one doorway can take its scale from the floor
    /// (`floor`) when it shares too few points with the map.
    pub levelled: bool,
    /// Advanced to the number of registered images as the mapper goes.
    pub progress: Option<indicatif::ProgressBar>,
}

impl Default for MapperOptions {
    fn default() -> Self {
        Self {
            triangulation: TriangulationOptions::default(),
            absolute: AbsoluteOptions::default(),
            filter_error_deg: 1.0,
            local_neighbours: 6,
            local_loss_deg: 0.5,
            local: BundleOptions { max_iterations: 15, ..Default::default() },
            global: BundleOptions { max_iterations: 40, ..Default::default() },
            global_growth: 1.25,
            bundle_adjust: true,
            levelled: false,
            progress: None,
        }
    }
}

/// What the mapper did, for the report.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct MapperStats {
    pub local_adjustments: usize,
    pub global_adjustments: usize,
    /// Observations dropped by the angular-error filter.
    pub filtered_observations: usize,
    /// Points added by retriangulation after a global adjustment.
    pub retriangulated: usize,
    /// The last global adjustment's summary.
    pub last_global: Option<bundle::Summary>,
    /// Images placed from a pair's relative pose (too few tracks for P3P),
    /// in order, with where each took its scale from. The report writes
    /// it by name (`registered_from_pairs`), so not here by index.
    #[serde(skip)]
    pub from_pairs: Vec<PairRegistration>,
    /// Every bundle adjustment, in the order it ran, with its size and wall time.
    pub adjustments: Vec<AdjustmentRun>,
}

/// One bundle adjustment as it ran, for the report's time breakdown.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct AdjustmentRun {
    pub global: bool,
    pub cameras: usize,
    pub points: usize,
    pub observations: usize,
    pub iterations: usize,
    pub seconds: f64,
}

/// How far (as a ratio, either way) a scale from a few tracks may differ
/// from the floor's before the floor overrules it.
pub const FLOOR_TOLERANCE: f64 = 0.15;

/// Tracks agreeing on a scale that the floor does not overrule.
pub const FLOOR_TRUSTS_POINTS: usize = 20;

/// Where an image placed from a pair took the pair's missing scale from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleSource {
    /// The image's own tracks to triangulated points (`support` of them agree).
    Points,
    /// The floor's height below the registered image (levelled captures).
    Floor,
    /// The floor, where the image's few tracks gave a scale it disagrees
    /// with (`support`: how many tracks agreed on the scale overruled).
    FloorOverPoints,
    /// Depths the pair and the map share (`support` of them).
    Depths,
}

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct PairRegistration {
    pub image: usize,
    /// The registered image of the pair.
    pub from: usize,
    pub scale: ScaleSource,
    pub support: usize,
}

#[derive(Clone, Debug, Default)]
pub struct Reconstruction {
    /// `cam_from_world` per image; `None` for images not registered.
    pub poses: Vec<Option<Pose>>,
    /// Triangulated point per track.
    pub points: Vec<Option<DVec3>>,
    /// Observations `(track, image)` the filters dropped.
    pub rejected: BTreeSet<(usize, usize)>,
    /// Images in the order they were registered.
    pub order: Vec<usize>,
    /// Connected components of the verified pair graph (image indices).
    pub components: Vec<Vec<usize>>,
    pub stats: MapperStats,
}

impl Reconstruction {
    pub fn registered(&self) -> usize {
        self.poses.iter().filter(|p| p.is_some()).count()
    }

    /// The observations of track `t` that count (registered image, not
    /// rejected), as `(index in the track, image, pixel)`.
    pub fn observations<'a>(&'a self, t: usize, track: &'a Track) -> impl Iterator<Item = (usize, usize, [f32; 2])> + 'a {
        track
            .observations
            .iter()
            .enumerate()
            .filter(move |(_, (i, _))| self.poses[*i].is_some() && !self.rejected.contains(&(t, *i)))
            .map(|(k, (i, p))| (k, *i, *p))
    }
}

/// Connected components of the pair graph, largest first.
pub fn components(n: usize, pairs: &[PairGeometry]) -> Vec<Vec<usize>> {
    components_of(n, pairs.iter().map(|g| (g.a, g.b)))
}

/// Connected components of `n` images joined by `edges`, largest first
/// (ties by first image).
pub fn components_of(n: usize, edges: impl IntoIterator<Item = (usize, usize)>) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while p[r] != r {
            r = p[r];
        }
        let mut y = x;
        while p[y] != r {
            let next = p[y];
            p[y] = r;
            y = next;
        }
        r
    }
    for (a, b) in edges {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut groups: BTreeMap<usize, Vec<usize>> = Default::default();
    for i in 0..n {
        let r = find(&mut parent, i);
        groups.entry(r).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = groups.into_values().collect();
    out.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    out
}

/// Pairs whose relative rotation contradicts the loops they close. For
/// each triangle of verified pairs (a, b, c), the rotations compose to the
/// identity when all three are right; a pair is vetoed when more of its
/// triangles fail (by more than `max_deg`) than hold. A wrong pair in a
/// well-connected room (a symmetric view matched the wrong way round) is
/// outvoted by its neighbours; a pair in no triangle (a bridge) cannot be
/// checked this way and is kept. Returns the kept pairs and the vetoed ones.
pub fn veto_inconsistent_pairs(pairs: &[PairGeometry], max_deg: f64) -> (Vec<PairGeometry>, Vec<PairGeometry>) {
    use std::collections::HashMap;
    // b_from_a rotation of every ordered pair.
    let mut rot: HashMap<(usize, usize), glam::DMat3> = HashMap::new();
    for g in pairs {
        rot.insert((g.a, g.b), g.rel.rotation);
        rot.insert((g.b, g.a), g.rel.rotation.transpose());
    }
    let mut neighbours: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
    for g in pairs {
        neighbours.entry(g.a).or_default().insert(g.b);
        neighbours.entry(g.b).or_default().insert(g.a);
    }
    let (mut kept, mut vetoed) = (vec![], vec![]);
    for g in pairs {
        let (mut good, mut bad) = (0, 0);
        let common = neighbours[&g.a].intersection(&neighbours[&g.b]);
        for &c in common {
            // a -> b -> c -> a
            let loop_rot = Pose::new(rot[&(c, g.a)] * rot[&(g.b, c)] * rot[&(g.a, g.b)], DVec3::ZERO);
            let angle = loop_rot.rotation_angle_to(&Pose::IDENTITY).to_degrees();
            if angle <= max_deg {
                good += 1;
            } else {
                bad += 1;
            }
        }
        if bad > good {
            log::debug!("pair {} - {} vetoed: {bad} of its {} loops fail", g.a, g.b, good + bad);
            vetoed.push(*g);
        } else {
            kept.push(*g);
        }
    }
    (kept, vetoed)
}

struct State<'a> {
    tracks: &'a [Track],
    pairs: &'a [PairGeometry],
    matches: &'a [PairBearings],
    /// Bearing of each observation of each track.
    bearings: Vec<Vec<DVec3>>,
    /// `(track, observation index)` per image.
    by_image: Vec<Vec<(usize, usize)>>,
    rec: Reconstruction,
    opts: &'a MapperOptions,
    backend: bundle::Backend<'a>,
}

impl State<'_> {
    fn live_observations(&self, t: usize) -> Vec<(usize, Observation)> {
        self.rec
            .observations(t, &self.tracks[t])
            .map(|(k, i, _)| (i, Observation { pose: self.rec.poses[i].unwrap(), bearing: self.bearings[t][k] }))
            .collect()
    }

    /// Triangulate track `t` from its live observations; when some
    /// observation is too far off, drop the worst and try again.
    fn triangulate_track(&mut self, t: usize) -> bool {
        let mut obs = self.live_observations(t);
        while obs.len() >= 2 {
            let o: Vec<Observation> = obs.iter().map(|x| x.1).collect();
            match triangulation::triangulate(&o, &self.opts.triangulation) {
                Ok(x) => {
                    self.rec.points[t] = Some(x);
                    return true;
                }
                Err(Rejected::LargeError) if obs.len() > 2 => {
                    let x = triangulation::nearest_point(&o).unwrap_or_default();
                    let worst = (0..obs.len())
                        .max_by(|&a, &b| triangulation::angular_error_deg(&o[a], x).total_cmp(&triangulation::angular_error_deg(&o[b], x)))
                        .unwrap();
                    self.rec.rejected.insert((t, obs[worst].0));
                    obs.remove(worst);
                }
                Err(_) => return false,
            }
        }
        false
    }

    /// Triangulate the tracks that have no point yet and are seen by `image`.
    fn triangulate_new(&mut self, image: usize) -> usize {
        let todo: Vec<usize> = self.by_image[image].iter().map(|&(t, _)| t).filter(|&t| self.rec.points[t].is_none()).collect();
        todo.into_iter().filter(|&t| self.triangulate_track(t)).count()
    }

    fn retriangulate_all(&mut self) -> usize {
        let todo: Vec<usize> = (0..self.tracks.len()).filter(|&t| self.rec.points[t].is_none()).collect();
        todo.into_iter().filter(|&t| self.triangulate_track(t)).count()
    }

    /// Drop observations further than the filter threshold from their
    /// point, and points left with fewer than two views or too little
    /// parallax. Returns the observations dropped.
    fn filter(&mut self) -> usize {
        let cos_max = self.opts.filter_error_deg.to_radians().cos();
        let min_angle = self.opts.triangulation.min_angle_deg.to_radians();
        let mut dropped = 0;
        for t in 0..self.tracks.len() {
            let Some(x) = self.rec.points[t] else { continue };
            let obs = self.live_observations(t);
            let mut kept = vec![];
            for (i, o) in obs {
                let d = o.pose.transform(x);
                if d.dot(o.bearing) < cos_max * d.length() {
                    self.rec.rejected.insert((t, i));
                    dropped += 1;
                } else {
                    kept.push(o.pose.center());
                }
            }
            let widest = (0..kept.len())
                .flat_map(|a| (a + 1..kept.len()).map(move |b| (a, b)))
                .map(|(a, b)| (x - kept[a]).angle_between(x - kept[b]))
                .fold(0.0f64, f64::max);
            if kept.len() < 2 || widest < min_angle {
                self.rec.points[t] = None;
            }
        }
        self.rec.stats.filtered_observations += dropped;
        dropped
    }

    /// Bundle adjustment of the `free` images (and every point they see);
    /// other registered images that see those points take part, fixed. The
    /// first registered image is always fixed: it holds the frame.
    fn adjust(&mut self, free: &BTreeSet<usize>, o: &BundleOptions, global: bool) -> Result<Option<bundle::Summary>> {
        let mut point_of: BTreeMap<usize, usize> = BTreeMap::new();
        for &img in free {
            for &(t, _) in &self.by_image[img] {
                if self.rec.points[t].is_some() && !self.rec.rejected.contains(&(t, img)) {
                    let next = point_of.len();
                    point_of.entry(t).or_insert(next);
                }
            }
        }
        // Renumber points in track order, for determinism.
        let tracks: Vec<usize> = point_of.keys().copied().collect();
        let mut cam_of: BTreeMap<usize, usize> = BTreeMap::new();
        let mut problem = bundle::Problem::default();
        for (j, &t) in tracks.iter().enumerate() {
            problem.points.push(self.rec.points[t].unwrap());
            for (k, i, _) in self.rec.observations(t, &self.tracks[t]) {
                let pose = self.rec.poses[i].unwrap();
                let c = *cam_of.entry(i).or_insert_with(|| {
                    problem.cameras.push(pose);
                    problem.fixed.push(!free.contains(&i) || self.rec.order.first() == Some(&i));
                    problem.cameras.len() - 1
                });
                problem.observations.push(bundle::Observation::new(c, j, self.bearings[t][k]));
            }
        }
        if problem.observations.is_empty() || problem.fixed.iter().all(|&f| f) {
            return Ok(None);
        }
        let started = std::time::Instant::now();
        let summary = bundle::solve(&mut problem, o, self.backend)?;
        self.rec.stats.adjustments.push(AdjustmentRun {
            global,
            cameras: problem.cameras.len(),
            points: problem.points.len(),
            observations: problem.observations.len(),
            iterations: summary.iterations,
            seconds: started.elapsed().as_secs_f64(),
        });
        for (&img, &c) in &cam_of {
            self.rec.poses[img] = Some(problem.cameras[c]);
        }
        for (j, &t) in tracks.iter().enumerate() {
            self.rec.points[t] = Some(problem.points[j]);
        }
        Ok(Some(summary))
    }

    /// Local adjustment around a newly registered image.
    fn adjust_local(&mut self, image: usize) -> Result<()> {
        let mut shared: BTreeMap<usize, usize> = BTreeMap::new();
        for &(t, _) in &self.by_image[image] {
            if self.rec.points[t].is_none() {
                continue;
            }
            for (_, i, _) in self.rec.observations(t, &self.tracks[t]) {
                if i != image {
                    *shared.entry(i).or_default() += 1;
                }
            }
        }
        let mut by_count: Vec<(usize, usize)> = shared.into_iter().collect();
        by_count.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut free: BTreeSet<usize> = by_count.iter().take(self.opts.local_neighbours).map(|x| x.0).collect();
        free.insert(image);
        let o = BundleOptions { loss: Loss::soft_l1_deg(self.opts.local_loss_deg), ..self.opts.local.clone() };
        if self.adjust(&free, &o, false)?.is_some() {
            self.rec.stats.local_adjustments += 1;
        }
        self.filter();
        Ok(())
    }

    fn adjust_global(&mut self) -> Result<()> {
        self.filter();
        let free: BTreeSet<usize> = (0..self.rec.poses.len()).filter(|&i| self.rec.poses[i].is_some()).collect();
        if let Some(s) = self.adjust(&free, &self.opts.global.clone(), true)? {
            self.rec.stats.global_adjustments += 1;
            self.rec.stats.last_global = Some(s);
        }
        self.filter();
        let n = self.retriangulate_all();
        self.rec.stats.retriangulated += n;
        Ok(())
    }

    /// Register `image` from a verified pair with a registered image: the
    /// rotation and the direction of its centre come from the pair, the
    /// scale from the depths the pair's matches triangulate to (baseline 1)
    /// against the depths the map already has for the same pixels of the
    /// registered image (nearest triangulated observation within 1 degree).
    /// The fallback when too few triangulated tracks reach the image for P3P.
    /// Pairs are tried by support; each takes its scale from its image's
    /// triangulated tracks (`scale_from_points`), else for levelled captures
    /// from the floor (`floor_scale`), else from 10 such depths. When no
    /// pair has any of these, the one with the most depths, down to 5.
    fn register_from_pair(&mut self, image: usize) -> bool {
        let mut options: Vec<&PairGeometry> = self
            .pairs
            .iter()
            .filter(|g| (g.a == image && self.rec.poses[g.b].is_some()) || (g.b == image && self.rec.poses[g.a].is_some()))
            .collect();
        options.sort_by_key(|g| std::cmp::Reverse(g.support));
        let mut fallback: Option<(usize, Pose, usize)> = None;
        for g in options {
            let (known, rel) = if g.b == image { (g.a, g.rel) } else { (g.b, g.rel.inverse()) };
            // The image's own tracks to triangulated points, too few for
            // P3P, fix the one unknown, the scale, exactly.
            if let Some((pose, n, s)) = self.scale_from_points(image, known, &rel) {
                match self.floor_check(image, known, g, &rel, s, n) {
                    Some(floor) => self.place(image, floor, known, ScaleSource::FloorOverPoints, n),
                    None => self.place(image, pose, known, ScaleSource::Points, n),
                }
                return true;
            }
            // Next the floor, which needs no shared point: on `apartment`
            // the nearest-depth association below picked 11 depths at a
            // doorway's edges and halved the scale of half the flat.
            if self.opts.levelled {
                if let Some(scale) = self.floor_scale(known, g, &rel) {
                    let pose = self.pose_from_pair(known, &rel, &[scale]);
                    log::debug!("image {image}: scale {scale:.3} from the floor below image {known}");
                    self.place(image, pose, known, ScaleSource::Floor, 0);
                    return true;
                }
            }
            let Some(ratios) = self.depth_ratios(image, known, g) else { continue };
            if ratios.len() < 10 {
                log::debug!("image {image} from its pair with {known}: {} depths in common", ratios.len());
                if ratios.len() >= 5 && fallback.as_ref().is_none_or(|f| ratios.len() > f.2) {
                    fallback = Some((known, self.pose_from_pair(known, &rel, &ratios), ratios.len()));
                }
                continue;
            }
            let pose = self.pose_from_pair(known, &rel, &ratios);
            self.place(image, pose, known, ScaleSource::Depths, ratios.len());
            return true;
        }
        if let Some((known, pose, n)) = fallback {
            self.place(image, pose, known, ScaleSource::Depths, n);
            return true;
        }
        false
    }

    /// The pose `rel * known` with the baseline that best puts the image's
    /// triangulated tracks on their bearings: each 2D-3D correspondence
    /// whose bearing moves by more than the registration threshold when
    /// the baseline changes by 20% gives one baseline (where its ray passes
    /// closest to its point), the baseline most of them agree with (within
    /// the threshold) wins, refined as their median. `None` with fewer than
    /// 3 in agreement. Also the baseline, in map units.
    fn scale_from_points(&self, image: usize, known: usize, rel: &Pose) -> Option<(Pose, usize, f64)> {
        let pk = self.rec.poses[known]?;
        let rot = rel.rotation * pk.rotation; // image_from_world
        let ck = pk.center();
        // Centre of the image at baseline s: ck + s d.
        let d = -(rot.transpose() * rel.translation);
        let seen: Vec<(DVec3, DVec3)> = self.by_image[image]
            .iter()
            .filter(|(t, _)| !self.rec.rejected.contains(&(*t, image)))
            .filter_map(|&(t, k)| self.rec.points[t].map(|x| (rot.transpose() * self.bearings[t][k], x)))
            .collect();
        let cos_th = self.opts.absolute.threshold_deg.to_radians().cos();
        let bearing_at = |x: DVec3, s: f64| (x - ck - d * s).normalize_or_zero();
        // Each point's own baseline, kept only where it is measurable: a
        // point far away or near the baseline's line (down a corridor) keeps
        // its bearing whatever the baseline, and would agree with any.
        let informative: Vec<((DVec3, DVec3), f64)> = seen
            .iter()
            .filter_map(|(w, x)| {
                let dw = d.cross(*w);
                let den = dw.length_squared();
                let s = (den > 1e-12).then(|| (*x - ck).cross(*w).dot(dw) / den)?;
                let moves = |f: f64| bearing_at(*x, s * f).dot(bearing_at(*x, s)) < cos_th;
                (s > 0.0 && moves(0.8) && moves(1.25)).then_some(((*w, *x), s))
            })
            .collect();
        let estimates: Vec<f64> = informative.iter().map(|p| p.1).collect();
        let agreeing =
            |s: f64| -> Vec<f64> { informative.iter().filter(|((w, x), _)| bearing_at(*x, s).dot(*w) > cos_th).map(|(_, e)| *e).collect() };
        let best = estimates.iter().map(|&s| agreeing(s)).max_by_key(|a| a.len())?;
        if best.len() < 3 {
            log::debug!("image {image} from its pair with {known}: {} of {} points agree on a baseline", best.len(), seen.len());
            return None;
        }
        let mut b = best.clone();
        b.sort_by(|x, y| x.total_cmp(y));
        let s = b[b.len() / 2];
        Some((Pose::new(rot, rel.rotation * pk.translation + rel.translation * s), best.len(), s))
    }

    /// The floor's check of the scale `points` that `n` tracks agreed on
    /// (`scale_from_points`): the pose at the floor's scale when the floor
    /// gives one more than `FLOOR_TOLERANCE` apart (as a ratio, either way)
    /// and fewer than `FLOOR_TRUSTS_POINTS` tracks agreed. Three tracks on a door frame
    /// fix a doorway pair's scale exactly when they are right, and place a
    /// whole room metres off when they are not; the floor, seen from both
    /// sides of the door, is many points.
    fn floor_check(&self, image: usize, known: usize, g: &PairGeometry, rel: &Pose, points: f64, n: usize) -> Option<Pose> {
        if !self.opts.levelled || n >= FLOOR_TRUSTS_POINTS {
            return None;
        }
        let floor = self.floor_scale(known, g, rel)?;
        if (points / floor).ln().abs() <= (1.0 + FLOOR_TOLERANCE).ln() {
            return None;
        }
        log::debug!("image {image}: the floor's scale {floor:.3} overrules the {n} tracks' {points:.3}");
        Some(self.pose_from_pair(known, rel, &[floor]))
    }

    /// The scale of pair `g` (`rel` = `image_from_known`, unit baseline)
    /// in the map: the floor's height below `known` in the map over its
    /// height in the pair's own triangulation (see `floor`).
    fn floor_scale(&self, known: usize, g: &PairGeometry, rel: &Pose) -> Option<f64> {
        let pk = self.rec.poses[known]?;
        let in_map: Vec<f64> = self.by_image[known]
            .iter()
            .filter_map(|&(t, _)| self.rec.points[t].and_then(|x| super::floor::drop_below(pk.transform(x))))
            .collect();
        let m = self.matches.iter().find(|m| (m.a, m.b) == (g.a, g.b))?;
        let in_pair: Vec<f64> = m
            .matches
            .iter()
            .filter_map(|(ua, ub)| {
                let (uk, ui) = if g.a == known { (*ua, *ub) } else { (*ub, *ua) };
                let (dk, di) = super::essential::triangulate_depths(rel, uk, ui)?;
                (dk > 0.0 && di > 0.0).then_some(uk * dk).and_then(super::floor::drop_below)
            })
            .collect();
        let (hm, hp) = (super::floor::height(&in_map), super::floor::height(&in_pair));
        log::debug!("floor below image {known}: {hm:?} in the map ({} drops), {hp:?} in its pair ({} drops)", in_map.len(), in_pair.len());
        Some(hm? / hp?)
    }

    /// Map depth over pair depth for the pair's matches whose bearing in
    /// `known` has a triangulated observation within 1 degree; `None` when
    /// `known` has no triangulated observation or the pair no matches.
    fn depth_ratios(&self, image: usize, known: usize, g: &PairGeometry) -> Option<Vec<f64>> {
        let rel = if g.b == image { g.rel } else { g.rel.inverse() };
        // rel: image_from_known with unit baseline.
        let pk = self.rec.poses[known]?;
        let m = self.matches.iter().find(|m| (m.a, m.b) == (g.a, g.b))?;
        let known_obs: Vec<(DVec3, f64)> = self.by_image[known]
            .iter()
            .filter_map(|&(t, k)| self.rec.points[t].map(|x| (self.bearings[t][k], pk.transform(x).length())))
            .collect();
        if known_obs.is_empty() {
            return None;
        }
        let cos_near = 1f64.to_radians().cos();
        let mut ratios = vec![];
        for (ua, ub) in &m.matches {
            let (uk, ui) = if g.b == image { (*ua, *ub) } else { (*ub, *ua) };
            let Some((dk, _)) = super::essential::triangulate_depths(&rel, uk, ui) else { continue };
            if dk <= 0.0 {
                continue;
            }
            if let Some((_, d_map)) =
                known_obs.iter().filter(|(b, _)| b.dot(uk) > cos_near).max_by(|x, y| x.0.dot(uk).total_cmp(&y.0.dot(uk)))
            {
                ratios.push(d_map / dk);
            }
        }
        ratios.sort_by(|x, y| x.total_cmp(y));
        Some(ratios)
    }

    /// `image_from_world` from `rel` = `image_from_known` (unit baseline)
    /// scaled by the median of `ratios` (sorted, not empty).
    fn pose_from_pair(&self, known: usize, rel: &Pose, ratios: &[f64]) -> Pose {
        let pk = self.rec.poses[known].expect("known image is registered");
        let scale = ratios[ratios.len() / 2];
        Pose::new(rel.rotation * pk.rotation, rel.rotation * pk.translation + rel.translation * scale)
    }

    /// Register `image` at `pose`. Its observations of points the pose does
    /// not explain are dropped, as P3P's outliers are: the few tracks that
    /// cross a doorway are often wrong matches, and with nothing else
    /// fixing the scale, the next bundle adjustment would follow them.
    fn place(&mut self, image: usize, pose: Pose, known: usize, scale: ScaleSource, support: usize) {
        let cos_th = self.opts.absolute.threshold_deg.to_radians().cos();
        for &(t, k) in &self.by_image[image] {
            if let Some(x) = self.rec.points[t] {
                if pose.transform(x).normalize_or_zero().dot(self.bearings[t][k]) < cos_th {
                    self.rec.rejected.insert((t, image));
                }
            }
        }
        self.rec.poses[image] = Some(pose);
        self.rec.order.push(image);
        log::debug!("registered image {image} from its pair with {known} (scale from {scale:?}, support {support})");
        self.rec.stats.from_pairs.push(PairRegistration { image, from: known, scale, support });
    }

    fn register(&mut self, image: usize) -> Result<bool> {
        let seen: Vec<(usize, DVec3, DVec3)> =
            self.by_image[image].iter().filter_map(|&(t, k)| self.rec.points[t].map(|x| (t, self.bearings[t][k], x))).collect();
        let u: Vec<DVec3> = seen.iter().map(|s| s.1).collect();
        let x: Vec<DVec3> = seen.iter().map(|s| s.2).collect();
        match absolute_pose::estimate(&u, &x, &self.opts.absolute, self.backend)? {
            Some(r) => {
                // The pose's outliers are wrong matches (or wrong points): drop them.
                for (s, inlier) in seen.iter().zip(&r.inliers) {
                    if !inlier {
                        self.rec.rejected.insert((s.0, image));
                    }
                }
                self.rec.poses[image] = Some(r.pose);
                self.rec.order.push(image);
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

/// Map one capture. The initial pair is the verified pair with the most
/// support; registration then follows the most triangulated observations.
pub fn run(
    n_images: usize,
    erp: Erp,
    tracks: &[Track],
    pairs: &[PairGeometry],
    matches: &[PairBearings],
    o: &MapperOptions,
    backend: bundle::Backend,
) -> Result<Reconstruction> {
    let mut by_image = vec![vec![]; n_images];
    let mut bearings = Vec::with_capacity(tracks.len());
    for (t, tr) in tracks.iter().enumerate() {
        bearings.push(tr.observations.iter().map(|(_, p)| erp.pixel_to_bearing(p[0] as f64, p[1] as f64)).collect::<Vec<_>>());
        for (k, (i, _)) in tr.observations.iter().enumerate() {
            by_image[*i].push((t, k));
        }
    }
    let rec = Reconstruction {
        poses: vec![None; n_images],
        points: vec![None; tracks.len()],
        components: components(n_images, pairs),
        ..Default::default()
    };
    let mut s = State { tracks, pairs, matches, bearings, by_image, rec, opts: o, backend };
    let Some(init) = pairs.iter().max_by(|x, y| x.support.cmp(&y.support).then(y.a.cmp(&x.a))) else {
        return Ok(s.rec);
    };
    s.rec.poses[init.a] = Some(Pose::IDENTITY);
    s.rec.poses[init.b] = Some(init.rel);
    s.rec.order.extend([init.a, init.b]);
    s.triangulate_new(init.a);
    let mut last_global = 2usize;
    if o.bundle_adjust {
        s.adjust_global()?;
    }
    // Images that failed since the last successful registration: new points
    // may make them registrable, so a success clears the list.
    let mut failed: Vec<usize> = vec![];
    loop {
        // The unregistered image that sees the most triangulated tracks.
        let next = (0..n_images)
            .filter(|&i| s.rec.poses[i].is_none() && !failed.contains(&i))
            .map(|i| (i, s.by_image[i].iter().filter(|(t, _)| s.rec.points[*t].is_some()).count()))
            .filter(|&(_, c)| c >= o.absolute.min_inliers)
            .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)));
        let registered = if let Some((image, _)) = next {
            crate::faults::point("sfm.register");
            if s.register(image)? {
                Some(image)
            } else {
                failed.push(image);
                continue;
            }
        } else {
            // No image sees enough triangulated tracks for P3P: fall back to
            // the verified pairs, best supported first.
            let mut by_support: Vec<(usize, usize)> = pairs
                .iter()
                .filter_map(|g| match (s.rec.poses[g.a].is_some(), s.rec.poses[g.b].is_some()) {
                    (true, false) => Some((g.b, g.support)),
                    (false, true) => Some((g.a, g.support)),
                    _ => None,
                })
                .collect();
            by_support.sort_by(|x, y| y.1.cmp(&x.1).then(x.0.cmp(&y.0)));
            by_support.into_iter().map(|(image, _)| image).find(|&image| s.rec.poses[image].is_none() && s.register_from_pair(image))
        };
        let Some(image) = registered else { break };
        failed.clear();
        if let Some(bar) = &o.progress {
            bar.set_position(s.rec.registered() as u64);
        }
        s.triangulate_new(image);
        if o.bundle_adjust {
            s.adjust_local(image)?;
            let n = s.rec.registered();
            if n as f64 >= o.global_growth * last_global as f64 {
                s.adjust_global()?;
                last_global = n;
            }
        }
    }
    if o.bundle_adjust && s.rec.registered() > last_global {
        s.adjust_global()?;
    }
    if o.bundle_adjust {
        // Retriangulation adds points after the last adjustment: one more pass.
        s.adjust_global()?;
    }
    Ok(s.rec)
}

/// Map every connected component of the pair graph that has a verified
/// pair, largest first: one reconstruction each (nothing is dropped).
pub fn run_components(
    n_images: usize,
    erp: Erp,
    tracks: &[Track],
    pairs: &[PairGeometry],
    matches: &[PairBearings],
    o: &MapperOptions,
    backend: bundle::Backend,
) -> Result<Vec<Reconstruction>> {
    let comps = components(n_images, pairs);
    let mut out = vec![];
    for c in comps.iter().filter(|c| c.len() >= 2) {
        let sub: Vec<PairGeometry> = pairs.iter().filter(|p| c.contains(&p.a) && c.contains(&p.b)).copied().collect();
        let mut r = run(n_images, erp, tracks, &sub, matches, o, backend)?;
        // Registration by P3P may reach images outside the component
        // through tracks; keep them, but report the graph's components.
        r.components = comps.clone();
        out.push(r);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn maps_a_small_synthetic_capture_and_reports_components() {
        // Five panoramas around a cloud of points; every track seen by all.
        let erp = Erp::new(2048, 1024);
        let poses: Vec<Pose> = (0..5)
            .map(|i| Pose::from_center(DMat3::from_rotation_y(i as f64 * 0.7), DVec3::new(i as f64 * 0.6, 0.0, (i as f64 * 1.3).sin())))
            .collect();
        let pts: Vec<DVec3> = (0..300)
            .map(|i| {
                let f = i as f64;
                DVec3::new((f * 1.3).sin() * 4.0 + 1.0, (f * 0.7).cos() * 1.3, (f * 2.9).cos() * 4.0)
            })
            .collect();
        let tracks: Vec<Track> = pts
            .iter()
            .map(|x| Track {
                observations: poses
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let (px, py) = erp.bearing_to_pixel(p.transform(*x));
                        (i, [px as f32, py as f32])
                    })
                    .collect(),
            })
            .collect();
        let rel = |a: usize, b: usize| {
            let r = poses[b].compose(&poses[a].inverse());
            Pose::new(r.rotation, r.translation.normalize())
        };
        let pairs =
            vec![PairGeometry { a: 0, b: 1, rel: rel(0, 1), support: 300 }, PairGeometry { a: 1, b: 2, rel: rel(1, 2), support: 200 }];
        let rec = run(6, erp, &tracks, &pairs, &[], &MapperOptions::default(), bundle::Backend::Cpu).unwrap();
        assert_eq!(rec.registered(), 5, "image 5 has no observations");
        assert_eq!(rec.components.len(), 4); // {0,1,2}, {3}, {4}, {5}
                                             // Up to scale and the first camera, poses match the truth.
        let scale = (poses[1].center() - poses[0].center()).length();
        for i in 0..5 {
            let p = rec.poses[i].unwrap();
            let truth = poses[i].compose(&poses[0].inverse());
            assert!(p.rotation_angle_to(&truth).to_degrees() < 0.05, "image {i}");
            assert!((p.center() * scale - truth.center()).length() < 0.01 * scale, "image {i}");
        }
    }

    /// From true poses: tracks of images 0 and 1 over `seen_01`, the
    /// verified pairs (0, 1) and (1, 2), and the (1, 2) matches over `seen_12`.
    fn chain_of_three(
        erp: Erp,
        poses: &[Pose; 3],
        seen_01: &[DVec3],
        seen_12: &[DVec3],
    ) -> (Vec<Track>, Vec<PairGeometry>, Vec<PairBearings>) {
        let px = |i: usize, x: DVec3| {
            let (a, b) = erp.bearing_to_pixel(poses[i].transform(x));
            [a as f32, b as f32]
        };
        let tracks: Vec<Track> = seen_01.iter().map(|x| Track { observations: vec![(0, px(0, *x)), (1, px(1, *x))] }).collect();
        let rel = |a: usize, b: usize| {
            let r = poses[b].compose(&poses[a].inverse());
            Pose::new(r.rotation, r.translation.normalize())
        };
        let pairs =
            vec![PairGeometry { a: 0, b: 1, rel: rel(0, 1), support: 120 }, PairGeometry { a: 1, b: 2, rel: rel(1, 2), support: 60 }];
        let bearing = |i: usize, x: DVec3| poses[i].transform(x).normalize();
        let matches = vec![PairBearings { a: 1, b: 2, matches: seen_12.iter().map(|x| (bearing(1, *x), bearing(2, *x))).collect() }];
        (tracks, pairs, matches)
    }

    #[test]
    fn registers_from_a_pair_when_no_track_reaches_the_image() {
        // Image 2 shares no track with image 0: only pair (1, 2), whose
        // matches see the same points as the (0, 1) tracks from image 1.
        let erp = Erp::new(2048, 1024);
        let poses = [
            Pose::IDENTITY,
            Pose::from_center(DMat3::from_rotation_y(0.4), DVec3::new(1.2, 0.0, 0.3)),
            Pose::from_center(DMat3::from_rotation_y(-0.9), DVec3::new(2.0, 0.1, 1.9)),
        ];
        let pts: Vec<DVec3> = (0..120)
            .map(|i| {
                let f = i as f64;
                DVec3::new((f * 1.1).sin() * 4.0 + 1.0, (f * 0.5).cos() * 1.2, (f * 2.3).cos() * 4.0 + 1.0)
            })
            .collect();
        let (tracks, pairs, matches) = chain_of_three(erp, &poses, &pts, &pts);
        let rec = run(3, erp, &tracks, &pairs, &matches, &MapperOptions::default(), bundle::Backend::Cpu).unwrap();
        assert_eq!(rec.registered(), 3);
        let scale = (poses[1].center() - poses[0].center()).length();
        let p2 = rec.poses[2].unwrap();
        assert!(p2.rotation_angle_to(&poses[2]).to_degrees() < 0.05);
        assert!((p2.center() * scale - poses[2].center()).length() < 0.02 * scale, "{:?}", p2.center() * scale);
        assert!(matches!(rec.stats.from_pairs.as_slice(), [PairRegistration { image: 2, from: 1, scale: ScaleSource::Depths, .. }]));
        // Without the pair's matches, image 2 cannot be placed.
        let rec = run(3, erp, &tracks, &pairs, &[], &MapperOptions::default(), bundle::Backend::Cpu).unwrap();
        assert_eq!(rec.registered(), 2);
    }

    /// Three panoramas over a floor 1.5 m below: the (0, 1) tracks see a
    /// patch of it behind them, the (1, 2) matches one ahead, none both.
    fn floor_scene() -> (Erp, [Pose; 3], Vec<Track>, Vec<PairGeometry>, Vec<PairBearings>) {
        let erp = Erp::new(2048, 1024);
        let poses = [
            Pose::IDENTITY,
            Pose::from_center(DMat3::from_rotation_y(0.4), DVec3::new(1.2, 0.0, 0.3)),
            Pose::from_center(DMat3::from_rotation_y(-0.9), DVec3::new(1.5, 0.05, 3.0)),
        ];
        let grid = |x0: f64, z0: f64| -> Vec<DVec3> {
            (0..30).map(|k| DVec3::new(x0 + 0.4 * (k % 6) as f64, 1.5, z0 + 0.35 * (k / 6) as f64)).collect()
        };
        let (behind, ahead) = (grid(-0.8, -2.0), grid(0.3, 2.2));
        let (tracks, pairs, matches) = chain_of_three(erp, &poses, &behind, &ahead);
        (erp, poses, tracks, pairs, matches)
    }

    #[test]
    fn a_levelled_image_that_shares_no_point_takes_its_scale_from_the_floor() {
        // Image 2 sees none of the floor the (0, 1) tracks triangulate (no
        // track, no depth within a degree): only the floor's height below
        // image 1 ties its pair (1, 2) to the map.
        let (erp, poses, tracks, pairs, matches) = floor_scene();
        let levelled = MapperOptions { levelled: true, bundle_adjust: false, ..Default::default() };
        let rec = run(3, erp, &tracks, &pairs, &matches, &levelled, bundle::Backend::Cpu).unwrap();
        assert_eq!(rec.registered(), 3);
        let scale = (poses[1].center() - poses[0].center()).length();
        let p2 = rec.poses[2].unwrap();
        assert!((p2.center() * scale - poses[2].center()).length() < 0.02, "{:?}", p2.center() * scale);
        assert!(matches!(rec.stats.from_pairs.as_slice(), [PairRegistration { image: 2, from: 1, scale: ScaleSource::Floor, .. }]));
        // Not levelled: nothing gives the scale.
        let free = MapperOptions { bundle_adjust: false, ..Default::default() };
        assert_eq!(run(3, erp, &tracks, &pairs, &matches, &free, bundle::Backend::Cpu).unwrap().registered(), 2);
    }

    #[test]
    fn the_floor_overrules_a_scale_that_a_few_wrong_tracks_agree_on() {
        // As above, and four tracks reach image 2, seen from where it would
        // stand at 1.6 times its baseline from image 1 (a door frame's
        // mismatches): they agree on that scale, and the floor does not.
        let (erp, poses, mut tracks, pairs, matches) = floor_scene();
        let wrong = Pose::from_center(poses[2].rotation, poses[1].center() + (poses[2].center() - poses[1].center()) * 1.6);
        let px = |p: &Pose, x: DVec3| {
            let (a, b) = erp.bearing_to_pixel(p.transform(x));
            [a as f32, b as f32]
        };
        for x in [DVec3::new(2.5, -0.4, 2.0), DVec3::new(0.4, 0.3, 2.8), DVec3::new(3.0, 0.6, 0.8), DVec3::new(-0.5, -0.6, 1.8)] {
            tracks.push(Track { observations: vec![(0, px(&poses[0], x)), (1, px(&poses[1], x)), (2, px(&wrong, x))] });
        }
        let scale = (poses[1].center() - poses[0].center()).length();
        let placed = |o: &MapperOptions| {
            let rec = run(3, erp, &tracks, &pairs, &matches, o, bundle::Backend::Cpu).unwrap();
            assert_eq!(rec.registered(), 3);
            (rec.poses[2].unwrap().center() * scale, rec.stats.from_pairs[0].scale)
        };
        let (levelled, free) = (
            MapperOptions { levelled: true, bundle_adjust: false, ..Default::default() },
            MapperOptions { bundle_adjust: false, ..Default::default() },
        );
        let (centre, source) = placed(&levelled);
        assert!((centre - poses[2].center()).length() < 0.02, "{centre:?}");
        assert_eq!(source, ScaleSource::FloorOverPoints);
        // Not levelled, there is no floor to check them: the tracks' scale stands.
        let (centre, source) = placed(&free);
        assert!((centre - wrong.center()).length() < 0.05, "{centre:?} against {:?}", wrong.center());
        assert_eq!(source, ScaleSource::Points);
    }

    #[test]
    fn a_pair_that_contradicts_its_loops_is_vetoed() {
        let poses: Vec<Pose> = (0..5)
            .map(|i| Pose::from_center(DMat3::from_rotation_y(i as f64 * 0.6), DVec3::new(i as f64, 0.0, (i * i) as f64 * 0.2)))
            .collect();
        let rel = |a: usize, b: usize| {
            let r = poses[b].compose(&poses[a].inverse());
            PairGeometry { a, b, rel: Pose::new(r.rotation, r.translation.normalize()), support: 100 }
        };
        let mut pairs: Vec<PairGeometry> = vec![];
        for a in 0..5 {
            for b in a + 1..5 {
                pairs.push(rel(a, b));
            }
        }
        // Pair (1, 3) seen the wrong way round: turned by 180 degrees.
        let k = pairs.iter().position(|g| (g.a, g.b) == (1, 3)).unwrap();
        pairs[k].rel.rotation = DMat3::from_rotation_y(std::f64::consts::PI) * pairs[k].rel.rotation;
        let (kept, vetoed) = veto_inconsistent_pairs(&pairs, 3.0);
        assert_eq!(vetoed.len(), 1);
        assert_eq!((vetoed[0].a, vetoed[0].b), (1, 3));
        assert_eq!(kept.len(), pairs.len() - 1);
        // A bridge closes no loop and is kept.
        let (kept, vetoed) = veto_inconsistent_pairs(&[rel(0, 1), rel(1, 2)], 3.0);
        assert_eq!((kept.len(), vetoed.len()), (2, 0));
    }
}
