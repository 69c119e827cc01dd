//! Small dense linear algebra on the host (the estimators, bundle
//! adjustment, the geometry's plane fits): a cyclic Jacobi
//! eigensolver for symmetric matrices (the 9x9 normal matrix of the 8-point
//! algorithm, and 3x3 Gram matrices for SVDs). Jacobi is slow for big
//! matrices but exact to working precision, deterministic, and has no
//! dependencies, which is all these sizes need.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use glam::{DMat3, DVec3};

/// Eigen-decomposition of a symmetric `N x N` matrix: eigenvalues ascending,
/// with the matching unit eigenvectors as `vectors[k]`.
pub fn sym_eigen<const N: usize>(m: &[[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut a = *m;
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let off: f64 = (0..N).flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| a[i][j] * a[i][j]).sum();
        let scale: f64 = (0..N).map(|i| a[i][i] * a[i][i]).sum::<f64>().max(1e-300);
        if off <= 1e-30 * scale {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                // Rotation that zeroes a[p][q] (Golub & Van Loan 8.4.2).
                let tau = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = tau.signum() / (tau.abs() + (1.0 + tau * tau).sqrt());
                let t = if tau == 0.0 { 1.0 } else { t };
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..N).collect();
    order.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let mut values = [0.0; N];
    let mut vectors = [[0.0; N]; N];
    for (k, &i) in order.iter().enumerate() {
        values[k] = a[i][i];
        for r in 0..N {
            vectors[k][r] = v[r][i];
        }
    }
    (values, vectors)
}

/// Solve the square system `a x = b` by Gaussian elimination with partial
/// pivoting; `None` when it is singular.
pub fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for p in 0..N {
        let r = (p..N).max_by(|&i, &j| a[i][p].abs().total_cmp(&a[j][p].abs()))?;
        if a[r][p].abs() < 1e-300 {
            return None;
        }
        a.swap(p, r);
        b.swap(p, r);
        for i in p + 1..N {
            let f = a[i][p] / a[p][p];
            for j in p..N {
                a[i][j] -= f * a[p][j];
            }
            b[i] -= f * b[p];
        }
    }
    let mut x = [0.0; N];
    for p in (0..N).rev() {
        let s: f64 = (p + 1..N).map(|j| a[p][j] * x[j]).sum();
        x[p] = (b[p] - s) / a[p][p];
    }
    Some(x)
}

/// Real roots, ascending, of the polynomial `c[0] + c[1] x + ... + c[n] x^n`.
/// Roots of a polynomial are separated by those of its derivative, so each
/// bracket between consecutive critical points (and the Cauchy bound) holds
/// at most one root, found by bisection. Double roots that touch zero
/// without a sign change are found when they are critical points.
pub fn real_roots(c: &[f64]) -> Vec<f64> {
    let mut c: Vec<f64> = c.to_vec();
    while c.len() > 1 && c.last().is_some_and(|v| v.abs() < 1e-300) {
        c.pop();
    }
    let n = c.len() - 1;
    if n == 0 {
        return vec![];
    }
    if n == 1 {
        return vec![-c[0] / c[1]];
    }
    let eval = |x: f64| c.iter().rev().fold(0.0, |acc, &a| acc * x + a);
    let lead = c[n];
    let bound = 1.0 + c[..n].iter().map(|a| (a / lead).abs()).fold(0.0, f64::max);
    let deriv: Vec<f64> = (1..=n).map(|k| c[k] * k as f64).collect();
    let mut knots = vec![-bound];
    knots.extend(real_roots(&deriv).into_iter().filter(|x| x.abs() < bound));
    knots.push(bound);
    let scale = c.iter().map(|a| a.abs()).fold(0.0, f64::max);
    let mut roots = vec![];
    for w in knots.windows(2) {
        let (mut lo, mut hi) = (w[0], w[1]);
        let (flo, fhi) = (eval(lo), eval(hi));
        if flo.abs() <= 1e-14 * scale {
            if roots.last().is_none_or(|r: &f64| (lo - r).abs() > 1e-12 * (1.0 + lo.abs())) {
                roots.push(lo);
            }
            continue;
        }
        if flo.signum() == fhi.signum() {
            continue;
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if eval(mid).signum() == flo.signum() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        roots.push(0.5 * (lo + hi));
    }
    roots
}

/// The rotation of axis-angle vector `w` (the exponential map of SO(3)).
pub fn exp_so3(w: DVec3) -> DMat3 {
    let a = w.length();
    if a < 1e-15 {
        DMat3::IDENTITY
    } else {
        DMat3::from_axis_angle(w / a, a)
    }
}

/// SVD of a 3x3 matrix, `m = U diag(s) V^T`, singular values descending,
/// with `U` and `V` proper rotations (a negative determinant is moved into
/// the sign of the smallest singular value).
pub fn svd3(m: &DMat3) -> (DMat3, DVec3, DMat3) {
    let g = m.transpose() * *m;
    let arr = [[g.x_axis.x, g.y_axis.x, g.z_axis.x], [g.x_axis.y, g.y_axis.y, g.z_axis.y], [g.x_axis.z, g.y_axis.z, g.z_axis.z]];
    let (_, vecs) = sym_eigen(&arr);
    let v_cols: Vec<DVec3> = (0..3).rev().map(|k| DVec3::from_array(vecs[k])).collect();
    // V is built right-handed, so only the sign of the third singular value
    // can absorb a negative determinant of `m`.
    let v = DMat3::from_cols(v_cols[0], v_cols[1], v_cols[0].cross(v_cols[1]));
    let u0 = (*m * v.x_axis).normalize_or(DVec3::X);
    let u1 = *m * v.y_axis;
    let u1 = (u1 - u0 * u0.dot(u1)).normalize_or(u0.any_orthonormal_vector());
    let u = DMat3::from_cols(u0, u1, u0.cross(u1));
    let sv = DVec3::new(u0.dot(*m * v.x_axis), u1.dot(*m * v.y_axis), u.z_axis.dot(*m * v.z_axis));
    (u, sv, v)
}

/// The rotation `R` maximising `trace(R^T M)` for a cross-covariance
/// `M = sum b a^T` (Kabsch): the best `b ~ R a`, a proper rotation even
/// when the best orthogonal matrix is a reflection. `None` when degenerate.
pub fn rotation_from_covariance(m: &DMat3) -> Option<DMat3> {
    let (u, _, v) = svd3(m);
    let mut r = u * v.transpose();
    if r.determinant() < 0.0 {
        r = u * DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)) * v.transpose();
    }
    r.is_finite().then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_reconstructs_a_symmetric_matrix() {
        let m = [[4.0, 1.0, -2.0, 0.5], [1.0, 3.0, 0.0, 1.0], [-2.0, 0.0, 5.0, -1.0], [0.5, 1.0, -1.0, 2.0]];
        let (vals, vecs) = sym_eigen(&m);
        assert!(vals.windows(2).all(|w| w[0] <= w[1]));
        for k in 0..4 {
            for r in 0..4 {
                let mv: f64 = (0..4).map(|c| m[r][c] * vecs[k][c]).sum();
                assert!((mv - vals[k] * vecs[k][r]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn solves_and_finds_polynomial_roots() {
        let x = solve([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]], [3.0, 5.0, 5.0]).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12 && (x[2] - 1.0).abs() < 1e-12);
        assert!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]).is_none());
        // (x - 1)(x + 2)(x - 3)(x - 0.5) = x^4 - 2.5x^3 - 4x^2 + 8.5x - 3
        let r = real_roots(&[-3.0, 8.5, -4.0, -2.5, 1.0]);
        assert_eq!(r.len(), 4);
        for (a, b) in r.iter().zip([-2.0, 0.5, 1.0, 3.0]) {
            assert!((a - b).abs() < 1e-9, "{r:?}");
        }
        assert!(real_roots(&[1.0, 0.0, 1.0]).is_empty());
        let d = real_roots(&[1.0, -2.0, 1.0]); // (x - 1)^2
        assert!(d.len() == 1 && (d[0] - 1.0).abs() < 1e-6, "{d:?}");
    }

    #[test]
    fn svd3_reconstructs_with_rotations() {
        for m in [
            DMat3::from_cols_array(&[1.0, 2.0, 3.0, -1.0, 0.5, 2.0, 4.0, 0.0, -2.0]),
            DMat3::from_cols_array(&[0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            DMat3::from_cols_array(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0]),
        ] {
            let (u, s, v) = svd3(&m);
            let back = u * DMat3::from_diagonal(s) * v.transpose();
            assert!((back - m).abs_diff_eq(DMat3::ZERO, 1e-9), "{m:?} -> {back:?}");
            assert!((u.determinant() - 1.0).abs() < 1e-9 && (v.determinant() - 1.0).abs() < 1e-9);
            assert!(s.x >= s.y && s.y >= s.z.abs() - 1e-12);
        }
    }
}
