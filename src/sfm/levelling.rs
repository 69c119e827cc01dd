//! Each panorama's down, from the relative rotations of its pairs and
//! its own vertical edges (`sfm::vertical`).
//!
//! A levelled panorama is level only to within a degree or two (a tripod's
//! bubble, a camera's own levelling), and two such tilts put points
//! degrees off an upright pose's epipolar circles, well past the matcher's
//! half-degree threshold. The free relative rotations of well-matched
//! pairs carry the tilts: `down_j = R_ij down_i` for the world's down
//! seen from each camera. Those constraints fix every panorama's down up
//! to one rotation of them all, which the prior `down_i ~ +y` (the camera
//! was levelled) fixes: the mean tilt, which a common turn of every camera
//! cannot tell from level and which leaves relative poses upright.
//!
//! A panorama's vertical edges (`Prior`) take the place of that prior
//! where it has them: they fix its down whether or not its pairs do, and
//! the free fits of wide pairs are a degree or more off.
//!
//! Solved by reweighted linear least squares over the 3n coordinates, a
//! pair's weight falling with its residual (Cauchy, `SCALE_DEG`), a pair
//! further than `MAX_RESIDUAL_DEG` left out, then each down normalised.

use crate::scene::camera::{Erp, Pose};
use crate::scene::matches::PixelMatch;
use crate::sfm::features::Features;
use crate::sfm::matcher::PairResult;
use glam::{DMat3, DVec3};

/// Residual of a pair at which its weight halves, degrees.
pub const SCALE_DEG: f64 = 0.5;
/// A pair further off than this takes no part, degrees.
pub const MAX_RESIDUAL_DEG: f64 = 4.0;
/// Weight of the prior `down_i ~ +y`, as a share of the strongest pair's.
/// It fixes the common turn of each linked set of panoramas (their mean
/// tilt) and a panorama with no pairs, and it pulls a panorama held only
/// by weak pairs towards level (one pair of a tenth the strongest's
/// weight: 17% of the way, and further as the pair's residual grows and
/// its weight falls). On a capture levelled by hand, level is the better
/// guess than one uncertain free fit: at 1e-3 the median relative tilt
/// left on `h3501` rose from 0.72 to 0.88 degrees, and `tiny`'s AUC@5
/// fell from 89.0 to 39.4.
pub const PRIOR_WEIGHT: f64 = 0.02;

/// One pair's constraint: `rel` = `b_from_a` (rotation used), `weight`
/// (its support, for example inliers).
#[derive(Clone, Copy, Debug)]
pub struct Constraint {
    pub a: usize,
    pub b: usize,
    pub rel: Pose,
    pub weight: f64,
}

/// Weight of a panorama's own vertical estimate (`sfm::vertical`) in
/// place of the prior of level, as a share of the strongest pair's, when
/// it rests on `VERTICAL_FULL_EDGES` edge pixels or more (less in
/// proportion).
pub const VERTICAL_WEIGHT: f64 = 1.0;
/// Edge pixels at which a vertical estimate has its full weight.
pub const VERTICAL_FULL_EDGES: f64 = 1000.0;

/// What each panorama's down is pulled towards when its pairs do not fix
/// it: its own vertical edges' down, or level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    pub down: DVec3,
    /// Share of the strongest pair's weight.
    pub share: f64,
}

impl Prior {
    /// Level, at `PRIOR_WEIGHT`.
    pub const LEVEL: Prior = Prior { down: DVec3::Y, share: PRIOR_WEIGHT };

    /// A vertical estimate's prior, weighted by its edge pixels; level without one.
    pub fn from_vertical(v: Option<&crate::sfm::vertical::Vertical>) -> Self {
        match v {
            Some(v) => {
                Prior { down: v.down, share: (VERTICAL_WEIGHT * v.edges as f64 / VERTICAL_FULL_EDGES).clamp(PRIOR_WEIGHT, VERTICAL_WEIGHT) }
            }
            None => Prior::LEVEL,
        }
    }
}

/// Every panorama's down in its own frame (+y when nothing constrains it).
pub fn downs(n: usize, pairs: &[Constraint]) -> Vec<DVec3> {
    downs_with(&vec![Prior::LEVEL; n], pairs)
}

/// Every panorama's down in its own frame, each pulled towards its `priors` entry.
pub fn downs_with(priors: &[Prior], pairs: &[Constraint]) -> Vec<DVec3> {
    let mut down: Vec<DVec3> = priors.iter().map(|p| p.down).collect();
    let mut weights: Vec<f64> = pairs.iter().map(|p| p.weight).collect();
    for _ in 0..6 {
        down = solve(priors, pairs, &weights);
        for (w, p) in weights.iter_mut().zip(pairs) {
            let r = residual_deg(p, &down);
            *w = if r > MAX_RESIDUAL_DEG { 0.0 } else { p.weight / (1.0 + (r / SCALE_DEG).powi(2)) };
        }
    }
    down
}

/// Angle between `down_b` and `R_ab down_a`, degrees.
pub fn residual_deg(p: &Constraint, down: &[DVec3]) -> f64 {
    (p.rel.rotation * down[p.a]).angle_between(down[p.b]).to_degrees()
}

/// The rotation that takes a camera frame to its levelled one: `down` to
/// +y by the least turn.
pub fn level_from_camera(down: DVec3) -> DMat3 {
    let axis = down.cross(DVec3::Y);
    let s = axis.length();
    if s < 1e-12 {
        // Level, or upside down: any horizontal axis turns it over.
        return if down.y >= 0.0 { DMat3::IDENTITY } else { DMat3::from_rotation_x(std::f64::consts::PI) };
    }
    DMat3::from_axis_angle(axis / s, s.atan2(down.dot(DVec3::Y)))
}

/// The weighted normal equations of `sum w |d_b - R d_a|^2 + sum_i w_i |d_i - prior_i|^2`,
/// solved by Cholesky (the prior makes them positive definite).
fn solve(priors: &[Prior], pairs: &[Constraint], weights: &[f64]) -> Vec<DVec3> {
    use faer::prelude::*;
    let n = priors.len();
    let m = 3 * n;
    let mut a = faer::Mat::<f64>::zeros(m, m);
    let mut b = faer::Mat::<f64>::zeros(m, 1);
    let strongest = pairs.iter().map(|p| p.weight).fold(0.0, f64::max).max(1.0);
    for (i, p) in priors.iter().enumerate() {
        let w = p.share * strongest;
        for k in 0..3 {
            a[(3 * i + k, 3 * i + k)] += w;
            b[(3 * i + k, 0)] += w * p.down.to_array()[k];
        }
    }
    for (p, &w) in pairs.iter().zip(weights) {
        if w <= 0.0 || p.a == p.b {
            continue;
        }
        // The residual d_b - R d_a has the blocks [-R, I] over (d_a, d_b).
        let r = p.rel.rotation;
        for i in 0..3 {
            a[(3 * p.a + i, 3 * p.a + i)] += w;
            a[(3 * p.b + i, 3 * p.b + i)] += w;
            for j in 0..3 {
                let rij = r.col(j)[i];
                a[(3 * p.b + i, 3 * p.a + j)] -= w * rij;
                a[(3 * p.a + j, 3 * p.b + i)] -= w * rij;
            }
        }
    }
    let Ok(llt) = a.llt(faer::Side::Lower) else { return vec![DVec3::Y; n] };
    llt.solve_in_place(&mut b);
    (0..n).map(|i| DVec3::new(b[(3 * i, 0)], b[(3 * i + 1, 0)], b[(3 * i + 2, 0)]).normalize_or(DVec3::Y)).collect()
}

/// Every panorama's turn into its levelled frame (`b_level = turn b`), or
/// none at all.
#[derive(Clone, Debug, Default)]
pub struct Levelling {
    turns: Vec<DMat3>,
}

impl Levelling {
    /// From each panorama's down; no turns at all when every tilt is below
    /// `min_deg` (a capture already level matches exactly as before).
    pub fn from_downs(downs: &[DVec3], min_deg: f64) -> Self {
        if downs.iter().all(|d| d.angle_between(DVec3::Y).to_degrees() < min_deg) {
            return Self::default();
        }
        Self { turns: downs.iter().map(|&d| level_from_camera(d)).collect() }
    }

    pub fn is_none(&self) -> bool {
        self.turns.is_empty()
    }

    /// Panorama `i`'s turn (the identity without levelling).
    pub fn turn(&self, i: usize) -> DMat3 {
        self.turns.get(i).copied().unwrap_or(DMat3::IDENTITY)
    }

    /// Panorama `i`'s tilt, degrees.
    pub fn tilt_deg(&self, i: usize) -> f64 {
        (self.turn(i).transpose() * DVec3::Y).angle_between(DVec3::Y).to_degrees()
    }

    /// What a cache entry of panorama `i` depends on: its turn, as matched.
    pub fn identity(&self, i: usize) -> String {
        if self.is_none() {
            return String::new();
        }
        let t = self.turn(i).to_cols_array();
        format!(", levelled by {:?}", t.map(|v| v as f32))
    }

    /// `f` seen from panorama `i`'s levelled frame: bearings and pixels
    /// turned, descriptors as they were (a turn of a degree or two leaves
    /// them as good as they were).
    pub fn features(&self, i: usize, f: &Features) -> Features {
        let turn = self.turn(i);
        let erp = Erp::new(f.width, f.height);
        let mut out = f.clone();
        for k in &mut out.features {
            let b = turn * DVec3::new(k.bearing[0] as f64, k.bearing[1] as f64, k.bearing[2] as f64);
            let (x, y) = erp.bearing_to_pixel(b);
            (k.x, k.y, k.bearing) = (x as f32, y as f32, b.as_vec3().to_array());
        }
        out
    }

    /// Pair `(i, j)`'s result, matched in levelled frames, in the
    /// panoramas' own frames again: every pose `R, t` becomes
    /// `Tj^T R Ti, Tj^T t`, every pixel is turned back. `width` is the
    /// feature images' width.
    pub fn unlevel(&self, i: usize, j: usize, r: &mut PairResult, width: u32) {
        if self.is_none() {
            return;
        }
        let (ti, tj) = (self.turn(i), self.turn(j));
        let pose = |p: &mut Pose| *p = Pose::new(tj.transpose() * p.rotation * ti, tj.transpose() * p.translation);
        let erp = Erp::new(width, width / 2);
        let back = |t: DMat3, px: [f32; 2]| {
            let (x, y) = erp.bearing_to_pixel(t.transpose() * erp.pixel_to_bearing(px[0] as f64, px[1] as f64));
            [x as f32, y as f32]
        };
        let pixels = |ms: &mut Vec<PixelMatch>| {
            for m in ms {
                (m.a, m.b) = (back(ti, m.a), back(tj, m.b));
            }
        };
        pixels(&mut r.sparse);
        pixels(&mut r.dense);
        if let Some(p) = r.pose.as_mut() {
            pose(p);
        }
        if let Some(g) = r.geometry.as_mut() {
            g.e = tj.transpose() * g.e * ti;
            pose(&mut g.pose);
            g.alternatives.iter_mut().for_each(pose);
        }
        for c in &mut r.candidates {
            pose(&mut c.start);
            if let Some(d) = c.dense.as_mut() {
                pose(&mut d.pose);
                pixels(&mut d.matches);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Cameras tilted by up to 2 degrees, each pair's relative rotation
    /// with 0.2 degrees of noise; a few pairs wrong by a half turn.
    fn capture(n: usize, seed: u64) -> (Vec<DMat3>, Vec<Constraint>) {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let cams: Vec<DMat3> = (0..n)
            .map(|_| {
                let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let tilt = DMat3::from_axis_angle(DVec3::new(az.cos(), 0.0, az.sin()), rng.random_range(1.0f64..2.0).to_radians());
                tilt * DMat3::from_rotation_y(rng.random_range(0.0..std::f64::consts::TAU))
            })
            .collect();
        let mut pairs = vec![];
        for a in 0..n {
            for b in a + 1..n.min(a + 4) {
                let axis = DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
                let noise = DMat3::from_axis_angle(axis, 0.2f64.to_radians());
                let mut rel = noise * cams[b] * cams[a].transpose();
                if (a + b) % 7 == 0 {
                    rel = DMat3::from_axis_angle(DVec3::new(0.3, 1.0, 0.1).normalize(), 3.0) * rel;
                }
                pairs.push(Constraint { a, b, rel: Pose::new(rel, DVec3::X), weight: 100.0 });
            }
        }
        (cams, pairs)
    }

    #[test]
    fn vertical_priors_fix_the_common_turn_and_a_panorama_without_pairs() {
        // The true downs (cams * +y): every panorama has a vertical estimate
        // 0.1 degrees off its own, and panorama 12 has no pairs at all.
        let (cams, pairs) = capture(13, 3);
        let pairs: Vec<Constraint> = pairs.into_iter().filter(|p| p.a != 12 && p.b != 12).collect();
        let off = DMat3::from_axis_angle(DVec3::X, 0.1f64.to_radians());
        let verticals: Vec<crate::sfm::vertical::Vertical> =
            cams.iter().map(|c| crate::sfm::vertical::Vertical { down: off * *c * DVec3::Y, edges: 2000 }).collect();
        let priors: Vec<Prior> = verticals.iter().map(|v| Prior::from_vertical(Some(v))).collect();
        assert!(priors.iter().all(|p| p.share == VERTICAL_WEIGHT), "2000 edges have the full weight");
        let down = downs_with(&priors, &pairs);
        for (k, (d, c)) in down.iter().zip(&cams).enumerate() {
            let err = d.angle_between(*c * DVec3::Y).to_degrees();
            assert!(err < 0.4, "panorama {k}: {err:.3} degrees off its true down");
        }
        assert!(down[12].angle_between(verticals[12].down).to_degrees() < 1e-9, "no pairs: its own estimate");
        // Without an estimate, a panorama without pairs is taken as level.
        let mut level = priors.clone();
        level[12] = Prior::from_vertical(None);
        assert_eq!(level[12], Prior::LEVEL);
        assert!(downs_with(&level, &pairs)[12].angle_between(DVec3::Y) < 1e-9);
        let few = crate::sfm::vertical::Vertical { down: DVec3::Y, edges: 100 };
        assert!((Prior::from_vertical(Some(&few)).share - 0.1 * VERTICAL_WEIGHT).abs() < 1e-12, "weight in proportion to the edges");
    }

    #[test]
    fn relative_tilts_are_recovered_and_wrong_pairs_left_out() {
        let (cams, pairs) = capture(12, 7);
        let down = downs(12, &pairs);
        // The true downs up to the common turn: compare each pair's
        // levelled true rotation, which must be a pure yaw.
        let mut worst: f64 = 0.0;
        let mut before: f64 = 0.0;
        for a in 0..12 {
            for b in a + 1..12 {
                let truth = cams[b] * cams[a].transpose();
                let levelled = level_from_camera(down[b]) * truth * level_from_camera(down[a]).transpose();
                worst = worst.max((levelled * DVec3::Y).angle_between(DVec3::Y).to_degrees());
                before = before.max((truth * DVec3::Y).angle_between(DVec3::Y).to_degrees());
            }
        }
        assert!(before > 2.0, "the cameras are tilted: {before}");
        assert!(worst < 0.5, "levelled pairs still tilt by up to {worst} degrees");
        // The wrong pairs are the ones left with large residuals.
        for p in &pairs {
            let r = residual_deg(p, &down);
            assert_eq!(r > MAX_RESIDUAL_DEG, (p.a + p.b) % 7 == 0, "pair {}-{}: residual {r}", p.a, p.b);
        }
    }

    #[test]
    fn a_pair_matched_level_comes_back_in_its_own_frames() {
        use crate::sfm::features::Feature;
        let downs = [DVec3::new(0.02, 1.0, -0.01).normalize(), DVec3::new(-0.015, 1.0, 0.03).normalize()];
        let lev = Levelling::from_downs(&downs, 0.3);
        assert!((lev.tilt_deg(0) - downs[0].angle_between(DVec3::Y).to_degrees()).abs() < 1e-9);
        let erp = Erp::new(400, 200);
        // Raw cameras: b = R a + t; the same pair seen level.
        let raw = Pose::new(DMat3::from_rotation_y(0.7) * DMat3::from_rotation_x(0.03), DVec3::new(0.6, 0.05, 0.8).normalize());
        let (ti, tj) = (lev.turn(0), lev.turn(1));
        let level = Pose::new(tj * raw.rotation * ti.transpose(), tj * raw.translation);
        let pa = [123.25f32, 141.5];
        let bearing = erp.pixel_to_bearing(pa[0] as f64, pa[1] as f64);
        let f = Features {
            width: 400,
            height: 200,
            features: vec![Feature {
                x: pa[0],
                y: pa[1],
                bearing: bearing.as_vec3().to_array(),
                scale: 2.0,
                angle: 0.0,
                face: 0,
                octave: 0,
                response: 1.0,
            }],
            ..Default::default()
        };
        let fl = lev.features(0, &f).features[0];
        let bl = DVec3::new(fl.bearing[0] as f64, fl.bearing[1] as f64, fl.bearing[2] as f64);
        assert!((ti * bearing).angle_between(bl) < 1e-6);
        let (x, y) = erp.bearing_to_pixel(bl);
        assert!((x as f32 - fl.x).abs() < 1e-3 && (y as f32 - fl.y).abs() < 1e-3);
        let m = PixelMatch { a: [fl.x, fl.y], b: [10.0, 100.0], confidence: 1.0 };
        let mut r = PairResult { sparse: vec![m], pose: Some(level), ..Default::default() };
        lev.unlevel(0, 1, &mut r, 400);
        let back = r.pose.unwrap();
        assert!((back.rotation - raw.rotation).to_cols_array().iter().all(|v| v.abs() < 1e-12));
        assert!(back.translation.distance(raw.translation) < 1e-12);
        assert!((r.sparse[0].a[0] - pa[0]).abs() < 2e-3 && (r.sparse[0].a[1] - pa[1]).abs() < 2e-3, "{:?}", r.sparse[0].a);
    }

    #[test]
    fn a_level_capture_is_left_alone() {
        let lev = Levelling::from_downs(&[DVec3::Y, DVec3::new(0.001, 1.0, 0.0).normalize()], 0.3);
        assert!(lev.is_none());
        assert_eq!(lev.turn(1), DMat3::IDENTITY);
        assert_eq!(lev.identity(1), "");
        let mut r = PairResult { pose: Some(Pose::new(DMat3::from_rotation_y(1.0), DVec3::X)), ..Default::default() };
        let before = r.pose;
        lev.unlevel(0, 1, &mut r, 64);
        assert_eq!(r.pose, before);
    }

    #[test]
    fn no_pairs_leave_every_camera_level() {
        assert_eq!(downs(3, &[]), vec![DVec3::Y; 3]);
        assert!(downs(0, &[]).is_empty());
        assert_eq!(level_from_camera(DVec3::Y), DMat3::IDENTITY);
        assert!((level_from_camera(-DVec3::Y) * -DVec3::Y).angle_between(DVec3::Y) < 1e-12);
        let d = DVec3::new(0.03, 1.0, -0.02).normalize();
        assert!((level_from_camera(d) * d).angle_between(DVec3::Y) < 1e-12);
    }
}
