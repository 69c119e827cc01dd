//! Choosing each pair's relative pose among its candidates so that
//! triangles of pairs close. A pair is judged alone by its dense matches,
//! and that favours the wrong pose in a symmetric room: the mirror image of
//! a wide-baseline pair is a near-rotation, whose unwarped patches match
//! far better than the true, strongly foreshortened ones (on `apartment`
//! the corridor pair's mirror pose has 810 dense matches, the true one 145,
//! of which too few agree). A third panorama that sees both settles it:
//! with `a - b` and `a - c` known, only the true `b - c` closes the
//! triangle. This module picks, per triangle, the combination of
//! candidates (or of no pose for a pair) that maximises
//!
//!   sum over pairs of their candidates' support
//!   + `loop_weight` x (closed triangles - open triangles),
//!
//! a block-coordinate ascent over triangles that starts from each pair's
//! own best candidate and accepts a change only when the whole objective
//! grows, so a triangle can restore a pair that dense matching rejected
//! only when that closes more loops than it opens.

use crate::scene::camera::Pose;
use glam::DVec3;
use std::collections::{BTreeMap, BTreeSet};

/// One possible relative pose of a pair, with the evidence for it alone.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// `b_from_a`, unit translation.
    pub pose: Pose,
    /// Support of the pair alone (larger is better, 0 is as good as no pose).
    pub support: f64,
}

#[derive(Clone, Debug)]
pub struct PairChoice {
    pub a: usize,
    pub b: usize,
    pub candidates: Vec<Candidate>,
    /// Index into `candidates`, or `None` for no pose.
    pub chosen: Option<usize>,
}

#[derive(Clone, Copy, Debug)]
pub struct LoopOptions {
    /// Most rotation around a closed triangle, degrees.
    pub max_rotation_deg: f64,
    /// Most angle between a triangle's third baseline and the cone of the
    /// other two, degrees.
    pub max_translation_deg: f64,
    /// What one closed (or open) triangle is worth against the supports.
    pub loop_weight: f64,
    /// Passes over all triangles.
    pub passes: usize,
}

impl Default for LoopOptions {
    fn default() -> Self {
        Self { max_rotation_deg: 5.0, max_translation_deg: 10.0, loop_weight: 20.0, passes: 4 }
    }
}

/// Angle from `x` to the shorter great-circle arc from `p` to `q` (unit vectors).
fn angle_to_arc(x: DVec3, p: DVec3, q: DVec3) -> f64 {
    let n = p.cross(q);
    if n.length() < 1e-9 {
        // Collinear baselines: same direction, or opposite (then any direction of the line fits).
        return if p.dot(q) > 0.0 { x.angle_between(p) } else { 0.0 };
    }
    let n = n.normalize();
    let xp = x - n * x.dot(n);
    let on_arc = xp.length() > 1e-12 && {
        let xp = xp.normalize();
        (p.angle_between(xp) + xp.angle_between(q) - p.angle_between(q)).abs() < 1e-9
    };
    if on_arc {
        x.dot(n).abs().clamp(0.0, 1.0).asin()
    } else {
        x.angle_between(p).min(x.angle_between(q))
    }
}

/// Whether three relative poses close: `ab` is `b_from_a`, `bc` is
/// `c_from_b` and `ac` is `c_from_a`. The rotations must compose to the
/// identity, and `a -> c` must lie between `a -> b` and `b -> c` (three
/// camera centres form a triangle; the scales are unknown but positive).
pub fn closes(ab: &Pose, bc: &Pose, ac: &Pose, o: &LoopOptions) -> bool {
    let around = Pose::new(ac.inverse().rotation * bc.rotation * ab.rotation, DVec3::ZERO);
    if around.rotation_angle_to(&Pose::IDENTITY).to_degrees() > o.max_rotation_deg {
        return false;
    }
    // Baseline directions in camera a: centre of b, of c, and of c from b.
    let dir = |p: &Pose| p.center().normalize_or_zero();
    let d_ab = dir(ab);
    let d_ac = dir(ac);
    let d_bc = ab.inverse().rotation * dir(bc);
    angle_to_arc(d_ac, d_ab, d_bc).to_degrees() <= o.max_translation_deg
}

struct Graph {
    /// Pair index and whether it is stored as `(min, max)` (else reversed).
    index: BTreeMap<(usize, usize), usize>,
    triangles: Vec<[usize; 3]>,
}

impl Graph {
    fn new(pairs: &[PairChoice]) -> Self {
        let mut index = BTreeMap::new();
        let mut neighbours: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
        for (k, p) in pairs.iter().enumerate() {
            if p.a == p.b || p.candidates.is_empty() {
                continue;
            }
            index.insert((p.a.min(p.b), p.a.max(p.b)), k);
            neighbours.entry(p.a).or_default().insert(p.b);
            neighbours.entry(p.b).or_default().insert(p.a);
        }
        let mut triangles = vec![];
        for (&i, ni) in &neighbours {
            for &j in ni.range(i + 1..) {
                for &k in neighbours[&j].range(j + 1..) {
                    if ni.contains(&k) {
                        triangles.push([i, j, k]);
                    }
                }
            }
        }
        Self { index, triangles }
    }

    /// `y_from_x` of the chosen candidate of pair `(x, y)`, either way round.
    fn pose(&self, pairs: &[PairChoice], choice: &[Option<usize>], x: usize, y: usize) -> Option<Pose> {
        let k = self.index[&(x.min(y), x.max(y))];
        let p = pairs[k].candidates[choice[k]?].pose;
        Some(if pairs[k].a == x { p } else { p.inverse() })
    }

    /// +1 closed, -1 open, 0 when a pair of it has no pose.
    fn triangle_term(&self, pairs: &[PairChoice], choice: &[Option<usize>], t: &[usize; 3], o: &LoopOptions) -> f64 {
        let [i, j, k] = *t;
        let (Some(ij), Some(jk), Some(ik)) =
            (self.pose(pairs, choice, i, j), self.pose(pairs, choice, j, k), self.pose(pairs, choice, i, k))
        else {
            return 0.0;
        };
        if closes(&ij, &jk, &ik, o) {
            1.0
        } else {
            -1.0
        }
    }

    fn objective(&self, pairs: &[PairChoice], choice: &[Option<usize>], o: &LoopOptions) -> f64 {
        let unary: f64 = pairs.iter().zip(choice).map(|(p, c)| c.map_or(0.0, |k| p.candidates[k].support)).sum();
        unary + o.loop_weight * self.triangles.iter().map(|t| self.triangle_term(pairs, choice, t, o)).sum::<f64>()
    }
}

/// Re-choose every pair's candidate for loop consistency (see the module
/// comment). Returns how many pairs changed. Deterministic: triangles and
/// combinations are visited in a fixed order, and ties keep the current
/// choice.
pub fn choose(pairs: &mut [PairChoice], o: &LoopOptions) -> usize {
    let g = Graph::new(pairs);
    let start: Vec<Option<usize>> = pairs.iter().map(|p| p.chosen).collect();
    let mut choice = start.clone();
    let mut best = g.objective(pairs, &choice, o);
    for _ in 0..o.passes {
        let mut improved = false;
        for t in &g.triangles {
            let ks = [g.index[&(t[0], t[1])], g.index[&(t[1], t[2])], g.index[&(t[0], t[2])]];
            let options =
                |k: usize| -> Vec<Option<usize>> { std::iter::once(None).chain((0..pairs[k].candidates.len()).map(Some)).collect() };
            let (o0, o1, o2) = (options(ks[0]), options(ks[1]), options(ks[2]));
            let mut trial = choice.clone();
            for c0 in &o0 {
                for c1 in &o1 {
                    for c2 in &o2 {
                        (trial[ks[0]], trial[ks[1]], trial[ks[2]]) = (*c0, *c1, *c2);
                        let v = g.objective(pairs, &trial, o);
                        if v > best + 1e-9 {
                            best = v;
                            choice.clone_from(&trial);
                            improved = true;
                        }
                    }
                }
            }
        }
        if !improved {
            break;
        }
    }
    let mut changed = 0;
    for (p, (c, s)) in pairs.iter_mut().zip(choice.iter().zip(&start)) {
        if c != s {
            log::debug!("pair {} - {}: candidate {:?} -> {:?} to close loops", p.a, p.b, s, c);
            changed += 1;
        }
        p.chosen = *c;
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    fn cams() -> Vec<Pose> {
        vec![
            Pose::from_center(DMat3::from_rotation_y(0.3), DVec3::new(0.0, 0.0, 0.0)),
            Pose::from_center(DMat3::from_rotation_y(1.9), DVec3::new(0.2, 0.0, 1.4)),
            Pose::from_center(DMat3::from_rotation_y(-2.2), DVec3::new(0.1, 0.05, 5.0)),
            Pose::from_center(DMat3::from_rotation_y(0.8), DVec3::new(2.0, 0.0, 3.0)),
        ]
    }

    fn rel(c: &[Pose], a: usize, b: usize) -> Pose {
        let p = c[b].compose(&c[a].inverse());
        Pose::new(p.rotation, p.translation.normalize())
    }

    /// The mirror image of `b_from_a`: b turned half round, the baseline reversed.
    fn mirror(p: &Pose) -> Pose {
        Pose::new(DMat3::from_rotation_y(std::f64::consts::PI) * p.rotation, -p.translation)
    }

    #[test]
    fn true_triangles_close_and_mirrored_ones_do_not() {
        let c = cams();
        let o = LoopOptions::default();
        assert!(closes(&rel(&c, 0, 1), &rel(&c, 1, 2), &rel(&c, 0, 2), &o));
        assert!(closes(&rel(&c, 1, 3), &rel(&c, 3, 2), &rel(&c, 1, 2), &o));
        assert!(!closes(&rel(&c, 0, 1), &mirror(&rel(&c, 1, 2)), &rel(&c, 0, 2), &o));
        // Right rotations, a baseline pointing the wrong way.
        let t = rel(&c, 0, 2);
        assert!(!closes(&rel(&c, 0, 1), &rel(&c, 1, 2), &Pose::new(t.rotation, -t.translation), &o));
        assert!(angle_to_arc(DVec3::Z, DVec3::X, DVec3::Y) > 1.5);
        assert!(angle_to_arc(DVec3::new(1.0, 1.0, 0.0).normalize(), DVec3::X, DVec3::Y) < 1e-12);
    }

    #[test]
    fn a_triangle_restores_the_true_pose_that_lost_alone() {
        let c = cams();
        let cand = |p: Pose, s: f64| Candidate { pose: p, support: s };
        let mut pairs = vec![
            PairChoice { a: 0, b: 1, candidates: vec![cand(rel(&c, 0, 1), 6.5)], chosen: Some(0) },
            // Rejected alone: no pose chosen, its one candidate weakly supported.
            PairChoice { a: 0, b: 2, candidates: vec![cand(rel(&c, 0, 2), 1.2)], chosen: None },
            // The mirror won alone by its dense matches.
            PairChoice { a: 1, b: 2, candidates: vec![cand(mirror(&rel(&c, 1, 2)), 6.7), cand(rel(&c, 1, 2), 1.5)], chosen: Some(0) },
        ];
        assert_eq!(choose(&mut pairs, &LoopOptions::default()), 2);
        assert_eq!(pairs.iter().map(|p| p.chosen).collect::<Vec<_>>(), vec![Some(0), Some(0), Some(1)]);
        // Nothing to change a second time.
        assert_eq!(choose(&mut pairs, &LoopOptions::default()), 0);
    }

    #[test]
    fn pairs_outside_triangles_keep_their_choice() {
        let c = cams();
        let mut pairs = vec![
            PairChoice { a: 0, b: 1, candidates: vec![Candidate { pose: mirror(&rel(&c, 0, 1)), support: 3.0 }], chosen: Some(0) },
            PairChoice { a: 1, b: 3, candidates: vec![Candidate { pose: rel(&c, 1, 3), support: 3.0 }], chosen: Some(0) },
            PairChoice { a: 2, b: 3, candidates: vec![], chosen: None },
        ];
        assert_eq!(choose(&mut pairs, &LoopOptions::default()), 0);
        assert_eq!(pairs[0].chosen, Some(0));
    }

    #[test]
    fn a_pair_that_opens_every_loop_is_dropped() {
        let c = cams();
        let cand = |p: Pose| Candidate { pose: p, support: 5.0 };
        let mut pairs = vec![
            PairChoice { a: 0, b: 1, candidates: vec![cand(rel(&c, 0, 1))], chosen: Some(0) },
            PairChoice { a: 0, b: 2, candidates: vec![cand(rel(&c, 0, 2))], chosen: Some(0) },
            PairChoice { a: 1, b: 3, candidates: vec![cand(rel(&c, 1, 3))], chosen: Some(0) },
            PairChoice { a: 2, b: 3, candidates: vec![cand(rel(&c, 2, 3))], chosen: Some(0) },
            // Wrong, in two triangles (0-1-2 and 1-2-3), with no alternative.
            PairChoice { a: 1, b: 2, candidates: vec![cand(mirror(&rel(&c, 1, 2)))], chosen: Some(0) },
        ];
        assert_eq!(choose(&mut pairs, &LoopOptions::default()), 1);
        assert_eq!(pairs[4].chosen, None);
        assert!(pairs[..4].iter().all(|p| p.chosen == Some(0)));
    }
}
