//! Each panorama's down from its own vertical edges. Indoors, door frames,
//! wall corners and furniture give many straight vertical edges; in a
//! panorama each lies on a great circle through the vertical vanishing
//! point, so the image gradient across it (a tangent vector, which is the
//! great circle's normal) is perpendicular to the down direction. The
//! down is the direction most nearly perpendicular to the gradients of
//! edge pixels, found by weighted least squares (the smallest eigenvector
//! of their scatter), with a gate that narrows around the estimate so that
//! other edges drop out. Only pixels on straight, one-directional edges
//! take part (structure-tensor coherence): a textured patch's gradients
//! point every way, and those that pass the gate by chance anchor the
//! estimate where it started.
//!
//! Unlike the pairs' rotations (`levelling`), one panorama's estimate does
//! not depend on another's matching: on the rendered homes of
//! `docs/sfm.md`, each panorama turned by its own estimate leaves a median
//! relative tilt of 0.5 to 0.8 degrees over every pair of panoramas, where
//! levelling from the pairs' free fits left 0.9 to 2.0.

use crate::raster::Raster;
use crate::scene::camera::Erp;
use glam::DVec3;

/// Least luminance gradient (per pixel, luminance 0 to 1) of an edge pixel.
const MIN_GRADIENT: f64 = 0.02;
/// Least structure-tensor coherence of an edge pixel.
const MIN_COHERENCE: f64 = 0.9;
/// Pixels further than this from the horizon take no part, degrees: near
/// the poles a pixel's gradient direction is poorly sampled.
const MAX_LATITUDE_DEG: f64 = 60.0;
/// The gate's schedule, degrees: a pixel takes part while its great
/// circle passes within the gate of the current estimate. It stays wider
/// than a tilt: a gate of 1 degree around an estimate that starts level
/// leaves out the very edges that say the camera is tilted, and held a
/// test room 1.3 to 1.8 degrees tilted at level.
const GATES_DEG: [f64; 8] = [8.0, 4.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0];
/// 1-2-1 blurs of the luminance before its derivatives: a near-vertical
/// edge leans by a fraction of a grey level a row, which one pixel's
/// differences of 8-bit values round to zero (a meridian, which pulls
/// the estimate level).
const BLURS: usize = 3;
/// Fewest edge pixels in the last gate for an estimate.
pub const MIN_EDGES: usize = 50;

/// A panorama's down from its vertical edges.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Vertical {
    /// Unit down in the camera's frame (+y for a level camera).
    pub down: DVec3,
    /// Edge pixels within the last gate: how much the estimate rests on.
    pub edges: usize,
}

/// Luminance of an RGBA8 panorama, and whether each pixel is unmasked.
fn luminance(img: &Raster) -> (Vec<f64>, Vec<bool>) {
    let n = img.pixel_count();
    let (mut l, mut keep) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for y in 0..img.height {
        for x in 0..img.width {
            let p = img.fetch(x, y);
            l.push((0..3).map(|c| crate::resample::lum_quads::LUMA[c] * p[c] as f64).sum());
            keep.push(p[3] >= 0.99);
        }
    }
    (l, keep)
}

/// A 1-2-1 blur in both directions, wrapping across the seam, clamped at the poles.
fn blur(a: &[f64], w: usize, h: usize) -> Vec<f64> {
    let mut t = vec![0.0; a.len()];
    for y in 0..h {
        for x in 0..w {
            let r = y * w;
            t[r + x] = 0.25 * (a[r + (x + w - 1) % w] + 2.0 * a[r + x] + a[r + (x + 1) % w]);
        }
    }
    let mut out = vec![0.0; a.len()];
    for y in 0..h {
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            out[y * w + x] = 0.25 * (t[up * w + x] + 2.0 * t[y * w + x] + t[down * w + x]);
        }
    }
    out
}

/// The unit great-circle normals (3D gradient directions) of the edge
/// pixels, and each one's weight.
fn edge_normals(img: &Raster) -> (Vec<DVec3>, Vec<f64>) {
    let (w, h) = (img.width as usize, img.height as usize);
    let (mut lum, keep) = luminance(img);
    for _ in 0..BLURS {
        lum = blur(&lum, w, h);
    }
    let (mut gx, mut gy) = (vec![0.0; w * h], vec![0.0; w * h]);
    for y in 1..h.saturating_sub(1) {
        for x in 0..w {
            let k = y * w + x;
            gx[k] = 0.5 * (lum[y * w + (x + 1) % w] - lum[y * w + (x + w - 1) % w]);
            gy[k] = 0.5 * (lum[k + w] - lum[k - w]);
        }
    }
    let product = |f: &dyn Fn(usize) -> f64| blur(&blur(&(0..w * h).map(f).collect::<Vec<_>>(), w, h), w, h);
    let jxx = product(&|k| gx[k] * gx[k]);
    let jyy = product(&|k| gy[k] * gy[k]);
    let jxy = product(&|k| gx[k] * gy[k]);
    let erp = Erp::new(img.width, img.height);
    let max_lat = MAX_LATITUDE_DEG.to_radians();
    let (mut normals, mut weights) = (vec![], vec![]);
    for y in 1..h.saturating_sub(1) {
        let phi = std::f64::consts::PI * (y as f64 + 0.5) / h as f64 - std::f64::consts::FRAC_PI_2;
        if phi.abs() > max_lat {
            continue;
        }
        for x in 0..w {
            let k = y * w + x;
            // What the blurs and differences reach must be unmasked: a
            // mask's border is an edge of its own.
            let reach = BLURS as i64 + 1;
            let clear = (-reach..=reach).all(|dy| {
                let r = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                (-reach..=reach).all(|dx| keep[r * w + (x as i64 + dx).rem_euclid(w as i64) as usize])
            });
            let magnitude = gx[k].hypot(gy[k]);
            if !clear || magnitude < MIN_GRADIENT {
                continue;
            }
            let trace = jxx[k] + jyy[k];
            let spread = ((jxx[k] - jyy[k]).powi(2) + 4.0 * jxy[k] * jxy[k]).sqrt();
            if trace <= 1e-12 || spread / trace < MIN_COHERENCE {
                continue;
            }
            let (theta, _) = erp.pixel_to_angles(x as f64 + 0.5, y as f64 + 0.5);
            // Gradient per radian along the two tangent axes.
            let d_theta = gx[k] * w as f64 / std::f64::consts::TAU / phi.cos();
            let d_phi = gy[k] * h as f64 / std::f64::consts::PI;
            let east = DVec3::new(theta.cos(), 0.0, -theta.sin());
            let south = DVec3::new(-theta.sin() * phi.sin(), phi.cos(), -theta.cos() * phi.sin());
            let g = east * d_theta + south * d_phi;
            normals.push(g.normalize());
            weights.push(magnitude * phi.cos());
        }
    }
    (normals, weights)
}

/// The down of an RGBA8 panorama (mask in alpha) from its vertical edges,
/// starting from level; `None` with fewer than `MIN_EDGES` edge pixels.
pub fn estimate(img: &Raster) -> Option<Vertical> {
    let (normals, weights) = edge_normals(img);
    let mut down = DVec3::Y;
    let mut edges = 0;
    for gate in GATES_DEG {
        let limit = gate.to_radians().sin();
        let mut m = [[0.0; 3]; 3];
        edges = 0;
        for (n, w) in normals.iter().zip(&weights) {
            if n.dot(down).abs() >= limit {
                continue;
            }
            edges += 1;
            let a = n.to_array();
            for i in 0..3 {
                for j in 0..3 {
                    m[i][j] += w * a[i] * a[j];
                }
            }
        }
        if edges < MIN_EDGES {
            return None;
        }
        let (_, vecs) = crate::linalg::sym_eigen(&m);
        let v = DVec3::from_array(vecs[0]);
        down = if v.y < 0.0 { -v } else { v };
    }
    Some(Vertical { down, edges })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::PixelFormat;
    use glam::DMat3;

    /// A room of vertical stripes (a bright band every 20 degrees of
    /// azimuth) and a horizontal band at the horizon, seen by a camera
    /// tilted by `tilt`: the world's down in the camera's frame is `tilt *
    /// +y`. Rendered with 4x4 samples a pixel, as a camera integrates: an
    /// aliased edge a degree off vertical steps along whole columns.
    fn striped(width: u32, tilt: DMat3) -> Raster {
        let (w, h) = (width, width / 2);
        let erp = Erp::new(w, h);
        let mut r = Raster::new(w, h, PixelFormat::Rgba8);
        for y in 0..h {
            for x in 0..w {
                let mut sum = 0.0;
                for (sx, sy) in (0..16).map(|k| (k % 4, k / 4)) {
                    let px = x as f64 + (sx as f64 + 0.5) / 4.0;
                    let py = y as f64 + (sy as f64 + 0.5) / 4.0;
                    let u = tilt.transpose() * erp.pixel_to_bearing(px, py);
                    let az = u.x.atan2(u.z).to_degrees().rem_euclid(20.0);
                    let stripe = (6.0..12.0).contains(&az);
                    let band = u.y.abs() < 0.05;
                    sum += if stripe {
                        0.8
                    } else if band {
                        0.5
                    } else {
                        0.2
                    };
                }
                let v = sum / 16.0;
                r.store(x, y, [v, v, v, 1.0]);
            }
        }
        r
    }

    #[test]
    fn finds_a_tilted_cameras_down_from_its_vertical_edges() {
        for (axis, deg) in [(DVec3::X, 1.5f64), (DVec3::new(0.6, 0.0, 0.8), 2.5), (DVec3::Z, 0.0)] {
            let tilt = DMat3::from_axis_angle(axis.normalize(), deg.to_radians());
            let v = estimate(&striped(1024, tilt)).expect("edges");
            let truth = tilt * DVec3::Y;
            let err = v.down.angle_between(truth).to_degrees();
            assert!(err < 0.3, "tilt {deg} about {axis}: {err:.3} degrees off");
            assert!(v.edges >= MIN_EDGES);
        }
    }

    #[test]
    fn a_flat_or_masked_panorama_has_no_estimate() {
        let mut flat = Raster::new(256, 128, PixelFormat::Rgba8);
        for y in 0..128 {
            for x in 0..256 {
                flat.store(x, y, [0.5, 0.5, 0.5, 1.0]);
            }
        }
        assert_eq!(estimate(&flat), None);
        let mut masked = striped(256, DMat3::IDENTITY);
        for y in 0..128 {
            for x in 0..256 {
                let p = masked.fetch(x, y);
                masked.store(x, y, [p[0], p[1], p[2], 0.0]);
            }
        }
        assert_eq!(estimate(&masked), None, "masked pixels take no part");
    }
}
