//! Incremental mapping on bearings, in COLMAP's order: an initial pair from
//! its verified relative pose, triangulation of the tracks two registered
//! images see, then image after image registered by P3P RANSAC against the
//! triangulated tracks, each followed by triangulation of what it adds.
//!
//! This first version runs on the CPU and has no bundle adjustment yet;
//! each new pose is refined on its own (absolute_pose::refine). Images that
//! cannot be registered are reported, with the components of the pair graph.

use super::absolute_pose::{self, AbsoluteOptions};
use super::tracks::Track;
use super::triangulation::{self, Observation, TriangulationOptions};
use crate::camera::{Erp, Pose};
use glam::DVec3;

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

#[derive(Clone, Debug, Default)]
pub struct MapperOptions {
    pub triangulation: TriangulationOptions,
    pub absolute: AbsoluteOptions,
}

#[derive(Clone, Debug, Default)]
pub struct Reconstruction {
    /// `cam_from_world` per image; `None` for images not registered.
    pub poses: Vec<Option<Pose>>,
    /// Triangulated point per track.
    pub points: Vec<Option<DVec3>>,
    /// Images in the order they were registered.
    pub order: Vec<usize>,
    /// Connected components of the verified pair graph (image indices).
    pub components: Vec<Vec<usize>>,
}

impl Reconstruction {
    pub fn registered(&self) -> usize {
        self.poses.iter().filter(|p| p.is_some()).count()
    }
}

/// Connected components of the pair graph, largest first.
pub fn components(n: usize, pairs: &[PairGeometry]) -> Vec<Vec<usize>> {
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
    for g in pairs {
        let (ra, rb) = (find(&mut parent, g.a), find(&mut parent, g.b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for i in 0..n {
        let r = find(&mut parent, i);
        groups.entry(r).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = groups.into_values().collect();
    out.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    out
}

struct State<'a> {
    erp: Erp,
    tracks: &'a [Track],
    pairs: &'a [PairGeometry],
    matches: &'a [PairBearings],
    /// Tracks observed by each image, with the observation's bearing.
    by_image: Vec<Vec<(usize, DVec3)>>,
    rec: Reconstruction,
    opts: &'a MapperOptions,
}

impl State<'_> {
    fn bearing(&self, p: [f32; 2]) -> DVec3 {
        self.erp.pixel_to_bearing(p[0] as f64, p[1] as f64)
    }

    /// Triangulate the tracks that have no point yet and now have two or more registered views.
    fn triangulate_new(&mut self, image: usize) {
        for &(t, _) in &self.by_image[image] {
            if self.rec.points[t].is_some() {
                continue;
            }
            let obs: Vec<Observation> = self.tracks[t]
                .observations
                .iter()
                .filter_map(|(i, p)| self.rec.poses[*i].map(|pose| Observation { pose, bearing: self.bearing(*p) }))
                .collect();
            if obs.len() >= 2 {
                self.rec.points[t] = triangulation::triangulate(&obs, &self.opts.triangulation).ok();
            }
        }
    }

    /// Register `image` from a verified pair with a registered image: the
    /// rotation and the direction of its centre come from the pair, the
    /// scale from the depths the pair's matches triangulate to (baseline 1)
    /// against the depths the map already has for the same pixels of the
    /// registered image (nearest triangulated observation within 1 degree).
    /// The fallback when too few triangulated tracks reach the image for P3P.
    fn register_from_pair(&mut self, image: usize) -> bool {
        let mut options: Vec<&PairGeometry> = self
            .pairs
            .iter()
            .filter(|g| (g.a == image && self.rec.poses[g.b].is_some()) || (g.b == image && self.rec.poses[g.a].is_some()))
            .collect();
        options.sort_by_key(|g| std::cmp::Reverse(g.support));
        for g in options {
            let (known, rel) = if g.b == image { (g.a, g.rel) } else { (g.b, g.rel.inverse()) };
            // rel: image_from_known with unit baseline.
            let Some(pk) = self.rec.poses[known] else { continue };
            let Some(m) = self.matches.iter().find(|m| (m.a, m.b) == (g.a, g.b)) else { continue };
            let known_obs: Vec<(DVec3, f64)> =
                self.by_image[known].iter().filter_map(|(t, b)| self.rec.points[*t].map(|x| (*b, pk.transform(x).length()))).collect();
            if known_obs.is_empty() {
                continue;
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
            if ratios.len() < 10 {
                continue;
            }
            ratios.sort_by(|x, y| x.total_cmp(y));
            let scale = ratios[ratios.len() / 2];
            let pose = Pose::new(rel.rotation * pk.rotation, rel.rotation * pk.translation + rel.translation * scale);
            self.rec.poses[image] = Some(pose);
            self.rec.order.push(image);
            log::debug!("registered image {image} from its pair with {known} (scale {scale:.3} from {} depths)", ratios.len());
            return true;
        }
        false
    }

    fn register(&mut self, image: usize) -> bool {
        let (u, x): (Vec<DVec3>, Vec<DVec3>) =
            self.by_image[image].iter().filter_map(|(t, b)| self.rec.points[*t].map(|x| (*b, x))).unzip();
        match absolute_pose::estimate(&u, &x, &self.opts.absolute) {
            Some(r) => {
                self.rec.poses[image] = Some(r.pose);
                self.rec.order.push(image);
                true
            }
            None => false,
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
) -> Reconstruction {
    let mut by_image = vec![vec![]; n_images];
    for (t, tr) in tracks.iter().enumerate() {
        for (i, p) in &tr.observations {
            by_image[*i].push((t, erp.pixel_to_bearing(p[0] as f64, p[1] as f64)));
        }
    }
    let rec = Reconstruction {
        poses: vec![None; n_images],
        points: vec![None; tracks.len()],
        order: vec![],
        components: components(n_images, pairs),
    };
    let mut s = State { erp, tracks, pairs, matches, by_image, rec, opts: o };
    let Some(init) = pairs.iter().max_by(|x, y| x.support.cmp(&y.support).then(y.a.cmp(&x.a))) else {
        return s.rec;
    };
    s.rec.poses[init.a] = Some(Pose::IDENTITY);
    s.rec.poses[init.b] = Some(init.rel);
    s.rec.order.extend([init.a, init.b]);
    s.triangulate_new(init.a);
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
        if let Some((image, _)) = next {
            if s.register(image) {
                s.triangulate_new(image);
                failed.clear();
            } else {
                failed.push(image);
            }
            continue;
        }
        // No image sees enough triangulated tracks for P3P: fall back to the
        // verified pairs, best supported first.
        let mut by_support: Vec<(usize, usize)> = pairs
            .iter()
            .filter_map(|g| match (s.rec.poses[g.a].is_some(), s.rec.poses[g.b].is_some()) {
                (true, false) => Some((g.b, g.support)),
                (false, true) => Some((g.a, g.support)),
                _ => None,
            })
            .collect();
        by_support.sort_by(|x, y| y.1.cmp(&x.1).then(x.0.cmp(&y.0)));
        let mut progressed = false;
        for (image, _) in by_support {
            if s.rec.poses[image].is_none() && s.register_from_pair(image) {
                s.triangulate_new(image);
                failed.clear();
                progressed = true;
                break;
            }
        }
        if !progressed {
            break;
        }
    }
    s.rec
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
) -> Vec<Reconstruction> {
    let comps = components(n_images, pairs);
    comps
        .iter()
        .filter(|c| c.len() >= 2)
        .map(|c| {
            let sub: Vec<PairGeometry> = pairs.iter().filter(|p| c.contains(&p.a) && c.contains(&p.b)).copied().collect();
            let mut r = run(n_images, erp, tracks, &sub, matches, o);
            // Registration by P3P may reach images outside the component
            // through tracks; keep them, but report the graph's components.
            r.components = comps.clone();
            r
        })
        .collect()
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
        let rec = run(6, erp, &tracks, &pairs, &[], &MapperOptions::default());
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
        let px = |i: usize, x: DVec3| {
            let (a, b) = erp.bearing_to_pixel(poses[i].transform(x));
            [a as f32, b as f32]
        };
        let tracks: Vec<Track> = pts.iter().map(|x| Track { observations: vec![(0, px(0, *x)), (1, px(1, *x))] }).collect();
        let rel = |a: usize, b: usize| {
            let r = poses[b].compose(&poses[a].inverse());
            Pose::new(r.rotation, r.translation.normalize())
        };
        let pairs =
            vec![PairGeometry { a: 0, b: 1, rel: rel(0, 1), support: 120 }, PairGeometry { a: 1, b: 2, rel: rel(1, 2), support: 60 }];
        let bearing = |i: usize, x: DVec3| poses[i].transform(x).normalize();
        let matches = vec![PairBearings { a: 1, b: 2, matches: pts.iter().map(|x| (bearing(1, *x), bearing(2, *x))).collect() }];
        let rec = run(3, erp, &tracks, &pairs, &matches, &MapperOptions::default());
        assert_eq!(rec.registered(), 3);
        let scale = (poses[1].center() - poses[0].center()).length();
        let p2 = rec.poses[2].unwrap();
        assert!(p2.rotation_angle_to(&poses[2]).to_degrees() < 0.05);
        assert!((p2.center() * scale - poses[2].center()).length() < 0.02 * scale, "{:?}", p2.center() * scale);
        // Without the pair's matches, image 2 cannot be placed.
        let rec = run(3, erp, &tracks, &pairs, &[], &MapperOptions::default());
        assert_eq!(rec.registered(), 2);
    }
}
