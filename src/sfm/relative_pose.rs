//! Non-linear refinement of a relative pose on bearings: Levenberg-Marquardt
//! over the five degrees of freedom (rotation, translation direction),
//! minimising the soft-L1 robustified sine of the angle between each `u2`
//! and the epipolar plane of its `u1`.
//!
//! The linear 8-point solution is degenerate when the points lie near one
//! plane (a floor seen from two panoramas is the common case indoors): the
//! DLT then has a family of solutions, and RANSAC's pick can be degrees off.
//! The five-parameter problem is still well posed there, so refining in it
//! recovers the pose that the linear solver cannot.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

fn residual(rot: &DMat3, t: DVec3, u1: DVec3, u2: DVec3) -> f64 {
    let l = t.cross(*rot * u1); // E u1 = [t]x R u1
    let n = l.length();
    if n < 1e-12 {
        return 0.0;
    }
    u2.dot(l) / n
}

fn apply(p: &Pose, x: &[f64; 5], b1: DVec3, b2: DVec3) -> (DMat3, DVec3) {
    let rot = crate::linalg::exp_so3(DVec3::new(x[0], x[1], x[2])) * p.rotation;
    let t = (p.translation.normalize() + b1 * x[3] + b2 * x[4]).normalize();
    (rot, t)
}

/// Robust cost: sum of 2 s^2 (sqrt(1 + (r/s)^2) - 1), soft-L1 with scale `s`.
fn cost(rot: &DMat3, t: DVec3, u1: &[DVec3], u2: &[DVec3], s: f64) -> f64 {
    u1.iter().zip(u2).map(|(a, b)| residual(rot, t, *a, *b)).map(|r| 2.0 * s * s * ((1.0 + (r / s).powi(2)).sqrt() - 1.0)).sum()
}

/// Refine `pose` (`cam2_from_cam1`, unit translation returned) on the
/// correspondences, with soft-L1 scale `scale_deg`. Returns the input
/// unchanged when there are fewer than 5 correspondences.
pub fn refine(pose: &Pose, u1: &[DVec3], u2: &[DVec3], scale_deg: f64) -> Pose {
    if u1.len() < 5 || pose.translation.length() < 1e-12 {
        return *pose;
    }
    let s = scale_deg.to_radians().sin();
    let mut p = Pose::new(pose.rotation, pose.translation.normalize());
    let mut lambda = 1e-3;
    let mut c = cost(&p.rotation, p.translation, u1, u2, s);
    for _ in 0..30 {
        let b1 = p.translation.any_orthonormal_vector();
        let b2 = p.translation.cross(b1);
        let (mut jtj, mut jtr) = ([[0.0; 5]; 5], [0.0; 5]);
        let h = 1e-7;
        for (a, b) in u1.iter().zip(u2) {
            let r = residual(&p.rotation, p.translation, *a, *b);
            // IRLS weight of soft-L1.
            let w = 1.0 / (1.0 + (r / s).powi(2)).sqrt();
            let mut j = [0.0; 5];
            for (k, jk) in j.iter_mut().enumerate() {
                let mut xp = [0.0; 5];
                xp[k] = h;
                let mut xm = [0.0; 5];
                xm[k] = -h;
                let (rp, tp) = apply(&p, &xp, b1, b2);
                let (rm, tm) = apply(&p, &xm, b1, b2);
                *jk = (residual(&rp, tp, *a, *b) - residual(&rm, tm, *a, *b)) / (2.0 * h);
            }
            for i in 0..5 {
                jtr[i] += w * j[i] * r;
                for k in 0..5 {
                    jtj[i][k] += w * j[i] * j[k];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for (i, row) in a.iter_mut().enumerate() {
                row[i] += lambda * (jtj[i][i] + 1e-12);
            }
            let Some(dx) = crate::linalg::solve(a, jtr.map(|v| -v)) else { break };
            let (rot, t) = apply(&p, &dx, b1, b2);
            let c2 = cost(&rot, t, u1, u2, s);
            if c2 < c {
                let step = dx.iter().map(|v| v * v).sum::<f64>().sqrt();
                p = Pose::new(rot, t);
                lambda = (lambda * 0.3).max(1e-9);
                improved = c - c2 > 1e-12 * c && step > 1e-10;
                c = c2;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refines_a_perturbed_pose_on_a_near_planar_scene() {
        // A floor plane 1.5 m below both cameras, plus a few points off it.
        let truth = Pose::from_center(DMat3::from_rotation_y(0.35), DVec3::new(1.6, 0.02, 0.9));
        let mut pts = vec![];
        for i in 0..15 {
            for k in 0..15 {
                pts.push(DVec3::new(-4.0 + i as f64 * 0.55, 1.5, -4.0 + k as f64 * 0.55));
            }
        }
        pts.extend([DVec3::new(3.0, -0.5, 2.0), DVec3::new(-2.5, 0.2, 3.5), DVec3::new(1.0, -1.0, -3.0)]);
        let u1: Vec<DVec3> = pts.iter().map(|x| x.normalize()).collect();
        let u2: Vec<DVec3> = pts.iter().map(|x| truth.transform(*x).normalize()).collect();
        let start = Pose::new(
            DMat3::from_rotation_x(0.05) * truth.rotation,
            (truth.translation.normalize() + DVec3::new(0.0, 0.1, 0.05)).normalize(),
        );
        let r = refine(&start, &u1, &u2, 0.5);
        assert!(r.rotation_angle_to(&truth) < 1e-6, "{}", r.rotation_angle_to(&truth).to_degrees());
        assert!(r.translation.angle_between(truth.translation.normalize()) < 1e-6);
    }
}
