//! Per-panorama pose corrections learned with the field. Small pose
//! errors, harmless for the poses' AUC, put one view's walls a few
//! centimetres from another's; the field then averages them into a
//! blurred, doubled surface. So each view carries a rigid correction, a
//! turn `E` about its camera centre and a shift `tau`, both in the world
//! frame: its rays start at `c + tau` and go along `E d`, and its prior
//! normals turn with them. The first view stays fixed (it holds the frame)
//! and nothing changes scale.
//!
//! What moves a correction: the priors at each ray's prior surface point
//! `x = c + tau + t E d`. The field should be zero there, and its normal
//! should be the prior's `n = E n0`. The trainer hands over, per drawn
//! ray, the field's value `r` and finite-difference gradient `g` at `x`
//! (which it computes anyway for the |SDF| and normal terms) and its
//! normal; to first order `r` changes by `g . (w x (x - c') + dtau)` for a
//! tangent step `(w, dtau)`. Every `every` steps, each view but the first
//! takes a damped Gauss-Newton step on what it gathered: the depth priors
//! registered onto the field while it forms (point-to-plane ICP against
//! the SDF), the normals weighted in. Least squares on the residuals
//! themselves rather than Adam on the losses' signs: a sign-driven step
//! wanders by its step size, which is the centimetres that matter here.
//!
//! Coarse to fine: corrections move only after the field has formed
//! (`start`), and only points within a window of the zero set count, with
//! Cauchy weights inside it; the window shrinks from `window.0` to
//! `window.1` (a far point is a wrong prior or another surface, not a pose
//! error). All on the host in f64: a 7x7 system a view (`N`).

use super::field::Ray;
use crate::linalg::{exp_so3, solve};
use crate::scene::camera::Pose;
use anyhow::{bail, Result};
use glam::{DMat3, DVec3, Vec3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRefineOptions {
    /// Fraction of the training's steps before the corrections move.
    pub start: f32,
    /// Steps gathered per Gauss-Newton step.
    pub every: usize,
    /// Residual window at the start and at the end, scene units.
    pub window: (f32, f32),
    /// Weight of a normal's residual against a point's: a normal off by
    /// one radian counts as a point this far off, scene units.
    pub normal_scale: f32,
}

impl Default for PoseRefineOptions {
    fn default() -> Self {
        Self { start: 0.5, every: 10, window: (0.2, 0.05), normal_scale: 0.05 }
    }
}

/// Unknowns of a view's step: the tangent (six), and an offset of all its
/// points' residuals. The field's zero set sits a little off the priors'
/// points wherever the rendered depth's bias and the priors' disagree, the
/// same way for every ray of a view; the offset takes that up, so that it
/// does not move the pose.
const N: usize = 7;

/// Fewest points a view needs in a Gauss-Newton step to move.
const MIN_POINTS: usize = 30;
/// Levenberg damping, relative to the normal equations' diagonal: about
/// half a Gauss-Newton step each time, so that the field, which moves
/// too, keeps up and one step's noise is not taken whole.
const DAMPING: f64 = 1.0;
/// Largest move of one step: radians (0.2 degrees), and a fraction of
/// the window.
const MAX_TURN: f64 = 0.0035;
const MAX_SHIFT: f64 = 0.5;

/// One view's correction and the normal equations gathered since its last
/// step. The tangent is (rotation vector, shift), applied on the left:
/// `E <- exp(w) E`.
#[derive(Clone, Debug, PartialEq)]
struct Correction {
    turn: DMat3,
    shift: DVec3,
    h: [[f64; N]; N],
    b: [f64; N],
    points: usize,
}

impl Default for Correction {
    fn default() -> Self {
        Self { turn: DMat3::IDENTITY, shift: DVec3::ZERO, h: [[0.0; N]; N], b: [0.0; N], points: 0 }
    }
}

impl Correction {
    fn gather(&mut self, row: [f64; N], r: f64, w: f64) {
        for i in 0..N {
            self.b[i] += w * row[i] * r;
            for j in 0..N {
                self.h[i][j] += w * row[i] * row[j];
            }
        }
    }

    fn clear(&mut self) {
        (self.h, self.b, self.points) = ([[0.0; N]; N], [0.0; N], 0);
    }

    /// One damped Gauss-Newton step from what was gathered, which it clears.
    fn step(&mut self, window: f64) {
        let (h, b, points) = (self.h, self.b, self.points);
        self.clear();
        if points < MIN_POINTS {
            return;
        }
        let mut a = h;
        let scale = (0..N).map(|i| h[i][i]).fold(0.0, f64::max).max(1e-12);
        // The offset is found afresh each step, undamped, so that none of a
        // view's bias is left to leak into its pose.
        for (i, row) in a.iter_mut().enumerate() {
            row[i] += if i < 6 { DAMPING * h[i][i] } else { 0.0 } + 1e-9 * scale;
        }
        let Some(d) = solve(a, b.map(|v| -v)) else { return };
        let (mut w, mut t) = (DVec3::new(d[0], d[1], d[2]), DVec3::new(d[3], d[4], d[5]));
        if !(w.is_finite() && t.is_finite()) {
            return;
        }
        if w.length() > MAX_TURN {
            w *= MAX_TURN / w.length();
        }
        if t.length() > MAX_SHIFT * window {
            t *= MAX_SHIFT * window / t.length();
        }
        self.turn = exp_so3(w) * self.turn;
        self.shift += t;
    }
}

/// How a point's SDF residual changes with a view's tangent step `(w,
/// dtau)`: `g . (w x offset + dtau)`, `offset` the point less the
/// (corrected) camera centre and `g` the field's gradient there.
pub fn point_row(offset: Vec3, g: Vec3) -> [f64; 6] {
    let (o, g) = (offset.as_dvec3(), g.as_dvec3());
    let w = o.cross(g);
    [w.x, w.y, w.z, g.x, g.y, g.z]
}

/// How the prior normal `n` (corrected) changes with the tangent step:
/// `w x n`, one row per component (no shift term).
pub fn normal_rows(n: Vec3) -> [[f64; 6]; 3] {
    let n = n.as_dvec3();
    std::array::from_fn(|k| {
        // Component k of w x n is w . (n x e_k).
        let c = n.cross(DVec3::AXES[k]);
        [c.x, c.y, c.z, 0.0, 0.0, 0.0]
    })
}

#[derive(Clone, Debug, PartialEq)]
pub struct PoseCorrections {
    pub options: PoseRefineOptions,
    views: Vec<Correction>,
}

impl PoseCorrections {
    pub fn new(views: usize, options: PoseRefineOptions) -> Self {
        Self { options, views: vec![Correction::default(); views] }
    }

    pub fn len(&self) -> usize {
        self.views.len()
    }

    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// Whether the corrections gather and move at `step` of `iterations`.
    pub fn active(&self, step: usize, iterations: usize) -> bool {
        step as f32 >= self.options.start * iterations as f32
    }

    /// The residual window at `step`: from `window.0` where the corrections
    /// start moving to `window.1` at the last step.
    pub fn window(&self, step: usize, iterations: usize) -> f32 {
        let (a, b) = self.options.window;
        let first = self.options.start * iterations as f32;
        let f = ((step as f32 - first) / (iterations as f32 - first).max(1.0)).clamp(0.0, 1.0);
        a + (b - a) * f
    }

    /// `ray` as view `view`'s correction moves it.
    pub fn apply(&self, view: usize, ray: Ray) -> Ray {
        let c = &self.views[view];
        let turn = |v: Vec3| (c.turn * v.as_dvec3()).as_vec3();
        Ray { origin: (ray.origin.as_dvec3() + c.shift).as_vec3(), dir: turn(ray.dir).normalize(), normal: ray.normal.map(turn), ..ray }
    }

    /// Gathers one ray's prior point for view `view`: `offset` from the
    /// corrected camera centre, where the field is `r` with gradient `g`,
    /// and, with a normal prior, the corrected prior normal and the
    /// field's unit normal there. Points outside `window` are left out.
    pub fn add(&mut self, view: usize, offset: Vec3, r: f32, g: Vec3, normal: Option<(Vec3, Vec3)>, window: f32) {
        if !(r.abs() < window && g.is_finite() && offset.is_finite()) {
            return;
        }
        // Cauchy weights, a third of the window as their scale: a point near
        // the window's edge is more likely another surface than this one
        // moved, so it counts a tenth as much.
        let c = window as f64 / 3.0;
        let w = 1.0 / (1.0 + (r as f64 / c).powi(2));
        let cv = &mut self.views[view];
        cv.points += 1;
        let [a, b, c, d, e, f] = point_row(offset, g);
        cv.gather([a, b, c, d, e, f, 1.0], r as f64, w);
        if let Some((n, field)) = normal {
            let s = self.options.normal_scale as f64;
            for (k, [a, b, c, ..]) in normal_rows(n).into_iter().enumerate() {
                cv.gather([a * s, b * s, c * s, 0.0, 0.0, 0.0, 0.0], (n[k] - field[k]) as f64 * s, w);
            }
        }
    }

    /// Every `every` steps from the start, a Gauss-Newton step of each
    /// view but the first.
    pub fn step(&mut self, step: usize, iterations: usize) {
        let first = (self.options.start * iterations as f32).ceil() as usize;
        if !(step + 1 - first.min(step + 1)).is_multiple_of(self.options.every.max(1)) {
            return;
        }
        let window = self.window(step, iterations) as f64;
        for (k, c) in self.views.iter_mut().enumerate() {
            if k == 0 {
                c.clear();
            } else {
                c.step(window);
            }
        }
    }

    /// View `view`'s pose (cam_from_world) with its correction.
    pub fn refine(&self, view: usize, pose: &Pose) -> Pose {
        let c = &self.views[view];
        let rotation = pose.rotation * c.turn.transpose();
        Pose::new(rotation, -(rotation * (pose.center() + c.shift)))
    }

    /// How far view `view` moved: metres (scene units) and degrees.
    pub fn moved(&self, view: usize) -> (f64, f64) {
        let c = &self.views[view];
        let cos = ((c.turn.x_axis.x + c.turn.y_axis.y + c.turn.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
        (c.shift.length(), cos.acos().to_degrees())
    }

    /// The corrections and what they gathered, for a checkpoint.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = (self.views.len() as u64).to_le_bytes().to_vec();
        for c in &self.views {
            let words = c.turn.to_cols_array().into_iter().chain(c.shift.to_array()).chain(c.h.into_iter().flatten()).chain(c.b);
            words.chain([c.points as f64]).for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
        }
        out
    }

    /// Restores what `to_bytes` wrote for as many views; returns the bytes
    /// after it.
    pub fn restore<'a>(&mut self, bytes: &'a [u8]) -> Result<&'a [u8]> {
        const PER_VIEW: usize = 8 * (9 + 3 + N * N + N + 1);
        let n = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize);
        let end = 8 + self.views.len() * PER_VIEW;
        match n {
            None => bail!("the checkpoint is cut short before its pose corrections"),
            Some(n) if n != self.views.len() => {
                bail!("the checkpoint's pose corrections are for {n} views, not the {} posed here", self.views.len())
            }
            Some(_) if bytes.len() < end => bail!("the checkpoint is cut short in its pose corrections"),
            Some(_) => {}
        }
        let mut words = bytes[8..end].chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8")));
        let mut take = |k: usize| -> Vec<f64> { (&mut words).take(k).collect() };
        for c in &mut self.views {
            c.turn = DMat3::from_cols_slice(&take(9));
            c.shift = DVec3::from_slice(&take(3));
            for (row, v) in c.h.iter_mut().zip(take(N * N).chunks(N)) {
                row.copy_from_slice(v);
            }
            c.b.copy_from_slice(&take(N));
            c.points = take(1)[0] as usize;
        }
        Ok(&bytes[end..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: Vec3, d: Vec3, depth: f32, n: Option<Vec3>) -> Ray {
        Ray { origin: o, dir: d.normalize(), colour: [0.0; 3], depth, normal: n, view: Some(1) }
    }

    /// `c` nudged by tangent component `j` by `e`.
    fn nudged(c: &PoseCorrections, j: usize, e: f64) -> PoseCorrections {
        let mut q = c.clone();
        let mut d = [0.0; 6];
        d[j] = e;
        let v = &mut q.views[1];
        v.turn = exp_so3(DVec3::new(d[0], d[1], d[2])) * v.turn;
        v.shift += DVec3::new(d[3], d[4], d[5]);
        q
    }

    #[test]
    fn the_rows_match_finite_differences() {
        let mut p = PoseCorrections::new(2, PoseRefineOptions::default());
        // Away from the identity, so the rows are tested there.
        p.views[1].turn = exp_so3(DVec3::new(0.1, -0.2, 0.05));
        p.views[1].shift = DVec3::new(0.02, 0.1, -0.03);
        let r = ray(Vec3::new(0.5, 1.0, -0.2), Vec3::new(0.3, -0.4, 0.85), 2.0, Some(Vec3::new(0.0, 0.6, 0.8)));
        // A smooth field: f(x) = a . x + |x|^2 / 2, gradient a + x.
        let a = DVec3::new(0.3, -1.2, 0.7);
        let f = |q: &PoseCorrections| {
            let m = q.apply(1, r);
            let x = (m.origin + m.depth * m.dir).as_dvec3();
            (a.dot(x) + 0.5 * x.length_squared(), m.normal.unwrap().as_dvec3())
        };
        let m = p.apply(1, r);
        let x = m.origin + m.depth * m.dir;
        let row = point_row(x - m.origin, (a + x.as_dvec3()).as_vec3());
        let nrows = normal_rows(m.normal.unwrap());
        // The rays are f32: a step well above their rounding.
        let h = 1e-3;
        for j in 0..6 {
            let (up, down) = (f(&nudged(&p, j, h)), f(&nudged(&p, j, -h)));
            let numeric = (up.0 - down.0) / (2.0 * h);
            assert!((numeric - row[j]).abs() < 1e-3 * (1.0 + numeric.abs()), "point, component {j}: {numeric} numeric vs {}", row[j]);
            let dn = (up.1 - down.1) / (2.0 * h);
            for k in 0..3 {
                assert!((dn[k] - nrows[k][j]).abs() < 1e-4, "normal {k}, component {j}: {} numeric vs {}", dn[k], nrows[k][j]);
            }
        }
    }

    /// The box [-1, 1]^3 seen from inside: distance to the nearest wall
    /// (negative inside) and its outward gradient.
    fn box_sdf(x: Vec3) -> (f32, Vec3) {
        let a = (0..3).max_by(|&i, &j| x[i].abs().total_cmp(&x[j].abs())).unwrap();
        (x[a].abs() - 1.0, x[a].signum() * Vec3::AXES[a])
    }

    #[test]
    fn gauss_newton_steps_put_a_shifted_view_back_and_hold_the_first() {
        let options = PoseRefineOptions { start: 0.0, every: 1, window: (0.3, 0.3), normal_scale: 0.05 };
        let mut p = PoseCorrections::new(3, options);
        let (centre, shift, turn) = (Vec3::new(0.2, -0.1, 0.3), DVec3::new(0.04, -0.03, 0.05), exp_so3(DVec3::new(0.01, 0.02, -0.015)));
        let bearings: Vec<Vec3> = (0..200)
            .map(|i| {
                let (a, b) = (i as f32 * 2.399, (i as f32 + 0.5) / 200.0 * 2.0 - 1.0);
                Vec3::new((1.0 - b * b).sqrt() * a.cos(), b, (1.0 - b * b).sqrt() * a.sin())
            })
            .collect();
        for step in 0..20 {
            for view in [0, 1] {
                for d in &bearings {
                    // The true hit, seen from the pose we are told.
                    let t = (0..3).map(|k| (d[k].signum() - centre[k]) / d[k]).filter(|t| *t > 0.0).fold(f32::INFINITY, f32::min);
                    let true_normal = box_sdf(centre + t * *d).1;
                    let told = |u: Vec3| if view == 1 { (turn * u.as_dvec3()).as_vec3() } else { u };
                    let o = if view == 1 { centre + shift.as_vec3() } else { centre };
                    let r = p.apply(view, ray(o, told(*d), t, Some(-told(true_normal))));
                    let x = r.origin + t * r.dir;
                    let (v, g) = box_sdf(x);
                    p.add(view, x - r.origin, v, g, Some((r.normal.unwrap(), -g)), 0.3);
                }
            }
            p.step(step, 20);
        }
        assert_eq!(p.moved(0), (0.0, 0.0), "the first view holds the frame");
        let c = &p.views[1];
        let (left, turned) = ((shift + c.shift).length(), Pose::new(c.turn * turn, DVec3::ZERO).rotation_angle_to(&Pose::default()));
        assert!(left < 1e-3 && turned < 1e-3, "{left} m and {turned} rad left of {} m and 0.027 rad", shift.length());
    }

    #[test]
    fn far_points_and_few_points_move_nothing() {
        let mut p = PoseCorrections::new(2, PoseRefineOptions { start: 0.0, every: 1, ..Default::default() });
        for _ in 0..100 {
            p.add(1, Vec3::X, 0.5, Vec3::X, None, 0.2);
        }
        for _ in 0..MIN_POINTS - 1 {
            p.add(1, Vec3::X, 0.1, Vec3::X, None, 0.2);
        }
        p.step(0, 10);
        assert_eq!(p.moved(1), (0.0, 0.0));
    }

    #[test]
    fn corrections_round_trip_through_bytes() {
        let mut p = PoseCorrections::new(3, PoseRefineOptions::default());
        p.views[2].turn = exp_so3(DVec3::new(0.01, 0.0, -0.02));
        p.views[2].shift = DVec3::new(0.1, 0.2, 0.3);
        p.add(2, Vec3::X, 0.01, Vec3::Y, Some((Vec3::Z, Vec3::X)), 0.2);
        let bytes = p.to_bytes();
        let mut q = PoseCorrections::new(3, PoseRefineOptions::default());
        assert!(q.restore(&bytes).unwrap().is_empty());
        assert_eq!(p, q);
        assert!(PoseCorrections::new(2, PoseRefineOptions::default()).restore(&bytes).is_err());
        assert!(q.restore(&bytes[..bytes.len() - 1]).is_err());
    }

    #[test]
    fn the_window_shrinks_from_the_start() {
        let p = PoseCorrections::new(1, PoseRefineOptions { start: 0.5, window: (0.2, 0.05), ..Default::default() });
        assert!(!p.active(49, 100) && p.active(50, 100));
        assert_eq!(p.window(10, 100), 0.2);
        assert!((p.window(100, 100) - 0.05).abs() < 1e-7);
        assert!((p.window(75, 100) - 0.125).abs() < 1e-6);
    }
}
