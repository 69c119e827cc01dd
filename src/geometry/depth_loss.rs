//! The scale-and-shift-invariant depth loss of MonoSDF, per patch: the
//! rendered depths `r` of a patch of neighbouring rays are fitted to the
//! prior depths `p` by least squares, `(s, t) = argmin sum (s r + t - p)^2`,
//! and the loss is what remains. A monocular network's depth is only right
//! up to such an affine map per image region, so this is the term for
//! imported priors of unknown scale; the built-in priors are metric and
//! use plain L1 as well.
//!
//! The gradient needs no derivative of the fit: at the optimum the partial
//! derivatives in `s` and `t` vanish, so `dL/dr_i = 2 s (s r_i + t - p_i)`.

/// Sum of squared residuals of one patch and its gradient in the rendered
/// depths; `None` when the patch has under 3 rays or its rendered depths
/// are (nearly) constant, so that no scale can be fitted.
pub fn ssi_patch(rendered: &[f32], prior: &[f32]) -> Option<(f64, Vec<f32>)> {
    let n = rendered.len();
    if n < 3 || prior.len() != n {
        return None;
    }
    let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
    let (mr, mp) = (mean(rendered), mean(prior));
    let (mut var, mut cov) = (0.0, 0.0);
    for (&r, &p) in rendered.iter().zip(prior) {
        let dr = r as f64 - mr;
        var += dr * dr;
        cov += dr * (p as f64 - mp);
    }
    // Relative to the depth itself: a flat patch seen head-on varies little
    // in depth, but not by less than a part in a million.
    if var <= 1e-12 * n as f64 * mr.abs().max(1e-3).powi(2) {
        return None;
    }
    let s = cov / var;
    let t = mp - s * mr;
    let mut loss = 0.0;
    let grad = rendered
        .iter()
        .zip(prior)
        .map(|(&r, &p)| {
            let e = s * r as f64 + t - p as f64;
            loss += e * e;
            (2.0 * s * e) as f32
        })
        .collect();
    Some((loss, grad))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_affine_copy_of_the_prior_costs_nothing() {
        let p = [1.0f32, 1.5, 2.2, 3.0, 2.7];
        let r: Vec<f32> = p.iter().map(|x| 0.4 * x - 0.3).collect();
        let (loss, grad) = ssi_patch(&r, &p).unwrap();
        assert!(loss < 1e-10, "{loss}");
        assert!(grad.iter().all(|g| g.abs() < 1e-5));
    }

    #[test]
    fn the_gradient_matches_finite_differences() {
        let p = [1.0f32, 1.6, 2.1, 3.3, 2.5, 1.2];
        let r = [2.0f32, 2.4, 2.2, 3.9, 3.1, 1.5];
        let (_, grad) = ssi_patch(&r, &p).unwrap();
        let h = 1e-3;
        for i in 0..r.len() {
            let mut up = r;
            up[i] += h;
            let mut down = r;
            down[i] -= h;
            let fd = (ssi_patch(&up, &p).unwrap().0 - ssi_patch(&down, &p).unwrap().0) / (2.0 * h as f64);
            assert!((fd - grad[i] as f64).abs() < 1e-3 * (1.0 + fd.abs()), "ray {i}: fd {fd} vs {}", grad[i]);
        }
    }

    #[test]
    fn degenerate_patches_give_nothing() {
        assert!(ssi_patch(&[1.0, 2.0], &[1.0, 2.0]).is_none());
        assert!(ssi_patch(&[2.0; 5], &[1.0, 2.0, 3.0, 4.0, 5.0]).is_none());
        assert!(ssi_patch(&[1.0, 2.0, 3.0], &[1.0, 2.0]).is_none());
    }
}
