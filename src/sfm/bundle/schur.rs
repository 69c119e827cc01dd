//! The host half of one Levenberg-Marquardt step: damp the normal
//! equations, eliminate the points (each point's 3x3 block is inverted on
//! its own), solve the reduced camera system
//! `(U - W V^-1 W^T) dc = -(g_c - W V^-1 g_p)` and back-substitute
//! `dp = V^-1 (-g_p - W^T dc)`. Small systems go to faer's dense Cholesky;
//! large ones to conjugate gradients with a block-Jacobi preconditioner on
//! the block-sparse reduced matrix, which is never formed densely.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use super::linearize::{upper, Linearization, Structure, GC, GP, JCC, JPP};
use super::Problem;
use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};
use std::collections::BTreeMap;

type M6 = [[f64; 6]; 6];
/// A 6x3 block as three columns of 6.
type M63 = [[f64; 6]; 3];

/// Increments: per camera (rotation vector, translation), per point.
#[derive(Clone, Debug)]
pub struct Step {
    pub cameras: Vec<[f64; 6]>,
    pub points: Vec<[f64; 3]>,
}

impl Step {
    /// A step that moves one camera and one point by `d` (camera 6, then point 3).
    pub fn single(camera: usize, point: usize, d: &[f64; 9], n_cams: usize, n_points: usize) -> Self {
        let mut s = Step { cameras: vec![[0.0; 6]; n_cams], points: vec![[0.0; 3]; n_points] };
        s.cameras[camera].copy_from_slice(&d[..6]);
        s.points[point].copy_from_slice(&d[6..]);
        s
    }
}

/// `R <- exp(omega) R`, `t <- t + dt`, `X <- X + dX` (the Jacobians' convention).
pub fn apply(p: &Problem, s: &Step) -> Problem {
    let mut q = p.clone();
    for (c, d) in q.cameras.iter_mut().zip(&s.cameras) {
        let w = DVec3::new(d[0], d[1], d[2]);
        *c = Pose::new(crate::linalg::exp_so3(w) * c.rotation, c.translation + DVec3::new(d[3], d[4], d[5]));
    }
    for (x, d) in q.points.iter_mut().zip(&s.points) {
        *x += DVec3::from_array(*d);
    }
    q
}

fn sym6(words: &[f64]) -> M6 {
    let mut m = [[0.0; 6]; 6];
    for i in 0..6 {
        for j in 0..6 {
            m[i][j] = words[upper(6, i, j)];
        }
    }
    m
}

fn sym3(words: &[f64]) -> DMat3 {
    let e = |i, j| words[upper(3, i, j)];
    DMat3::from_cols(DVec3::new(e(0, 0), e(1, 0), e(2, 0)), DVec3::new(e(0, 1), e(1, 1), e(2, 1)), DVec3::new(e(0, 2), e(1, 2), e(2, 2)))
}

/// W (6x3) of an observation from its camera-point block (6x3 by rows), as three columns of 6.
fn w_block(b: &[f64]) -> M63 {
    let mut w = [[0.0; 6]; 3];
    for k in 0..6 {
        for m in 0..3 {
            w[m][k] = b[3 * k + m];
        }
    }
    w
}

/// The reduced camera system, block-sparse over free cameras.
struct Reduced {
    n: usize,
    blocks: BTreeMap<(usize, usize), M6>,
    rhs: Vec<f64>,
}

impl Reduced {
    fn mul(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; x.len()];
        for (&(a, b), m) in &self.blocks {
            for i in 0..6 {
                for j in 0..6 {
                    y[6 * a + i] += m[i][j] * x[6 * b + j];
                    if a != b {
                        y[6 * b + j] += m[i][j] * x[6 * a + i];
                    }
                }
            }
        }
        y
    }

    fn dense(&self) -> Option<Vec<f64>> {
        use faer::prelude::*;
        let n = 6 * self.n;
        let mut m = faer::Mat::<f64>::zeros(n, n);
        for (&(a, b), blk) in &self.blocks {
            for i in 0..6 {
                for j in 0..6 {
                    m[(6 * a + i, 6 * b + j)] = blk[i][j];
                    m[(6 * b + j, 6 * a + i)] = blk[i][j];
                }
            }
        }
        let llt = m.llt(faer::Side::Lower).ok()?;
        let mut rhs = faer::Mat::<f64>::from_fn(n, 1, |i, _| self.rhs[i]);
        llt.solve_in_place(&mut rhs);
        let x: Vec<f64> = (0..n).map(|i| rhs[(i, 0)]).collect();
        x.iter().all(|v| v.is_finite()).then_some(x)
    }

    /// Conjugate gradients preconditioned by the inverse diagonal blocks.
    fn pcg(&self, max_iterations: usize, tolerance: f64) -> Option<Vec<f64>> {
        let n = 6 * self.n;
        let mut precond = vec![];
        for c in 0..self.n {
            let d = self.blocks.get(&(c, c))?;
            let (vals, vecs) = crate::linalg::sym_eigen(d);
            let mut inv = [[0.0; 6]; 6];
            for k in 0..6 {
                if vals[k] <= 0.0 {
                    return None;
                }
                for i in 0..6 {
                    for j in 0..6 {
                        inv[i][j] += vecs[i][k] * vecs[j][k] / vals[k];
                    }
                }
            }
            precond.push(inv);
        }
        let apply_m = |r: &[f64]| {
            let mut z = vec![0.0; n];
            for c in 0..self.n {
                for i in 0..6 {
                    z[6 * c + i] = (0..6).map(|j| precond[c][i][j] * r[6 * c + j]).sum();
                }
            }
            z
        };
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut x = vec![0.0; n];
        let mut r = self.rhs.clone();
        let mut z = apply_m(&r);
        let mut d = z.clone();
        let mut rz = dot(&r, &z);
        let stop = tolerance * dot(&self.rhs, &self.rhs).sqrt();
        for _ in 0..max_iterations {
            if dot(&r, &r).sqrt() <= stop {
                break;
            }
            let ad = self.mul(&d);
            let alpha = rz / dot(&d, &ad);
            if !alpha.is_finite() {
                return None;
            }
            for i in 0..n {
                x[i] += alpha * d[i];
                r[i] -= alpha * ad[i];
            }
            z = apply_m(&r);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                d[i] = z[i] + beta * d[i];
            }
        }
        Some(x)
    }
}

/// The damped step, or `None` when the damped system is not positive definite.
pub fn step(p: &Problem, s: &Structure, lin: &Linearization, lambda: f64, dense_max_cameras: usize) -> Option<Step> {
    let n_cams = p.cameras.len();
    let mut index = vec![usize::MAX; n_cams];
    let mut free = 0;
    for c in 0..n_cams {
        if !p.fixed[c] {
            index[c] = free;
            free += 1;
        }
    }
    let damp = |v: f64| v + lambda * v.max(1e-12);
    let mut red = Reduced { n: free, blocks: BTreeMap::new(), rhs: vec![0.0; 6 * free] };
    for c in 0..n_cams {
        if index[c] == usize::MAX {
            continue;
        }
        let mut u = sym6(&lin.cameras[c][JCC..]);
        for i in 0..6 {
            u[i][i] = damp(u[i][i]);
            red.rhs[6 * index[c] + i] = -lin.cameras[c][GC + i];
        }
        red.blocks.insert((index[c], index[c]), u);
    }
    // Per point: V^-1, and its contributions to the reduced system.
    let mut v_inv = vec![None; p.points.len()];
    for (pt, sums) in lin.points.iter().enumerate() {
        let mut v = sym3(&sums[..]);
        for i in 0..3 {
            v.col_mut(i)[i] = damp(v.col(i)[i]);
        }
        let det = v.determinant();
        if !(det.is_finite() && det > 1e-30) {
            continue;
        }
        let vi = v.inverse();
        v_inv[pt] = Some(vi);
        let gp = DVec3::new(sums[GP - JPP], sums[GP - JPP + 1], sums[GP - JPP + 2]);
        let obs = s.point_observations(pt);
        // W_i V^-1 per observation of a free camera.
        let wv: Vec<(usize, M63, M63)> = obs
            .iter()
            .filter(|&&k| index[p.observations[k as usize].camera] != usize::MAX)
            .map(|&k| {
                let w = w_block(&lin.jcp[k as usize]);
                let mut wvi = [[0.0; 6]; 3];
                for m in 0..3 {
                    for l in 0..3 {
                        for i in 0..6 {
                            wvi[m][i] += w[l][i] * vi.col(m)[l];
                        }
                    }
                }
                (index[p.observations[k as usize].camera], w, wvi)
            })
            .collect();
        for (a, _, wvi) in &wv {
            for i in 0..6 {
                red.rhs[6 * a + i] += (0..3).map(|m| wvi[m][i] * gp[m]).sum::<f64>();
            }
        }
        // Block (a, b), a <= b, gets W_x V^-1 W_y^T over the ordered pairs of
        // observations with those cameras (both orders when a == b).
        for (a, _, wvi) in &wv {
            for (b, wb, _) in &wv {
                if a > b {
                    continue;
                }
                let blk = red.blocks.entry((*a, *b)).or_insert([[0.0; 6]; 6]);
                for i in 0..6 {
                    for j in 0..6 {
                        blk[i][j] -= (0..3).map(|m| wvi[m][i] * wb[m][j]).sum::<f64>();
                    }
                }
            }
        }
    }
    let dc = if free == 0 {
        vec![]
    } else if free <= dense_max_cameras {
        red.dense()?
    } else {
        red.pcg(500, 1e-10)?
    };
    let mut out = Step { cameras: vec![[0.0; 6]; n_cams], points: vec![[0.0; 3]; p.points.len()] };
    for c in 0..n_cams {
        if index[c] != usize::MAX {
            out.cameras[c].copy_from_slice(&dc[6 * index[c]..6 * index[c] + 6]);
        }
    }
    for (pt, vi) in v_inv.iter().enumerate() {
        let Some(vi) = vi else { continue };
        let sums = &lin.points[pt];
        let mut rhs = -DVec3::new(sums[GP - JPP], sums[GP - JPP + 1], sums[GP - JPP + 2]);
        for &k in s.point_observations(pt) {
            let c = p.observations[k as usize].camera;
            if index[c] == usize::MAX {
                continue;
            }
            let w = w_block(&lin.jcp[k as usize]);
            for m in 0..3 {
                rhs[m] -= (0..6).map(|i| w[m][i] * out.cameras[c][i]).sum::<f64>();
            }
        }
        out.points[pt] = (*vi * rhs).to_array();
    }
    Some(out)
}
