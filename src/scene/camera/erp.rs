//! Equirectangular (ERP) projection, identical to COLMAP's `EQUIRECTANGULAR`.

use glam::DVec3;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// An ERP image geometry. `width` must be `2 * height` for real panoramas,
/// but the maths below is valid for any size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Erp {
    pub width: u32,
    pub height: u32,
}

impl Erp {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height }
    }

    /// `(theta, phi)` of continuous pixel coordinates (pixel centres at +0.5).
    pub fn pixel_to_angles(&self, x: f64, y: f64) -> (f64, f64) {
        let theta = TAU * x / self.width as f64 - PI;
        let phi = PI * y / self.height as f64 - FRAC_PI_2;
        (theta, phi)
    }

    /// Unit bearing of continuous pixel coordinates.
    pub fn pixel_to_bearing(&self, x: f64, y: f64) -> DVec3 {
        let (theta, phi) = self.pixel_to_angles(x, y);
        angles_to_bearing(theta, phi)
    }

    /// Unit bearing of the centre of pixel `(col, row)`.
    pub fn pixel_center_bearing(&self, col: u32, row: u32) -> DVec3 {
        self.pixel_to_bearing(col as f64 + 0.5, row as f64 + 0.5)
    }

    /// Continuous pixel coordinates of a direction (need not be unit length).
    /// `x` lies in `[0, W)`: the seam at theta = +-pi maps to x = 0.
    pub fn bearing_to_pixel(&self, d: DVec3) -> (f64, f64) {
        let (theta, phi) = bearing_to_angles(d);
        let mut x = (theta + PI) * self.width as f64 / TAU;
        if x >= self.width as f64 {
            x -= self.width as f64;
        }
        let y = (phi + FRAC_PI_2) * self.height as f64 / PI;
        (x, y)
    }
}

/// `erp_bearing` of `wgsl/common/erp.wgsl` with the same f32 operations, for
/// the CPU twins of kernels that cast rays per ERP pixel (continuous pixel
/// coordinates in a `w x h` image).
pub fn bearing_f32(x: f32, y: f32, w: f32, h: f32) -> glam::Vec3 {
    use std::f32::consts::{FRAC_PI_2, PI, TAU};
    let theta = TAU * x / w - PI;
    let phi = PI * y / h - FRAC_PI_2;
    let cp = phi.cos();
    glam::Vec3::new(theta.sin() * cp, phi.sin(), theta.cos() * cp)
}

pub fn angles_to_bearing(theta: f64, phi: f64) -> DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    DVec3::new(st * cp, sp, ct * cp)
}

/// `(theta, phi)` of a direction; theta in (-pi, pi], phi in [-pi/2, pi/2].
/// `atan2` for phi keeps full precision near the poles, where `asin` does not.
/// Exactly at a pole theta is 0, as in `wgsl/common/erp.wgsl`.
pub fn bearing_to_angles(d: DVec3) -> (f64, f64) {
    let theta = if d.x == 0.0 && d.z == 0.0 { 0.0 } else { d.x.atan2(d.z) };
    let phi = d.y.atan2((d.x * d.x + d.z * d.z).sqrt());
    (theta, phi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_column_looks_forward_and_top_row_looks_up() {
        let erp = Erp::new(2048, 1024);
        let d = erp.pixel_to_bearing(1024.0, 512.0);
        assert!((d - DVec3::Z).length() < 1e-12, "{d}");
        let up = erp.pixel_to_bearing(1024.0, 0.0);
        assert!((up - DVec3::NEG_Y).length() < 1e-12, "{up}");
        let right = erp.pixel_to_bearing(1536.0, 512.0);
        assert!((right - DVec3::X).length() < 1e-12, "{right}");
    }

    #[test]
    fn round_trip_every_pixel_of_small_images_including_seam_and_poles() {
        for &(w, h) in &[(2048u32, 1024u32), (64, 32), (34, 17), (6, 3)] {
            let erp = Erp::new(w, h);
            for r in 0..h {
                for c in 0..w {
                    let (x0, y0) = (c as f64 + 0.5, r as f64 + 0.5);
                    let (x, y) = erp.bearing_to_pixel(erp.pixel_to_bearing(x0, y0));
                    assert!((x - x0).abs() < 1e-4 && (y - y0).abs() < 1e-4, "{w}x{h} ({c},{r}) -> ({x},{y})");
                }
            }
        }
    }

    #[test]
    fn seam_wraps_to_zero_and_poles_are_exact() {
        let erp = Erp::new(2048, 1024);
        // Exactly behind the camera: theta = pi, on the seam.
        let (x, _) = erp.bearing_to_pixel(DVec3::new(0.0, 0.0, -1.0));
        assert!(x.abs() < 1e-9, "{x}");
        // Just either side of the seam.
        let (xl, _) = erp.bearing_to_pixel(DVec3::new(-1e-9, 0.0, -1.0));
        let (xr, _) = erp.bearing_to_pixel(DVec3::new(1e-9, 0.0, -1.0));
        assert!(xl < 1e-3 && (xr - 2048.0).abs() < 1e-3, "{xl} {xr}");
        let (_, y) = erp.bearing_to_pixel(DVec3::NEG_Y);
        assert_eq!(y, 0.0);
        let (_, y) = erp.bearing_to_pixel(DVec3::Y * 3.0);
        assert_eq!(y, 1024.0);
        // Near-pole pixel centres round-trip in both coordinates.
        let (x, y) = erp.bearing_to_pixel(erp.pixel_center_bearing(7, 0));
        assert!((x - 7.5).abs() < 1e-6 && (y - 0.5).abs() < 1e-9);
    }

    proptest::proptest! {
        #[test]
        fn any_direction_round_trips(x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0, w in 2u32..4096) {
            let d = DVec3::new(x, y, z);
            proptest::prop_assume!(d.length() > 1e-3);
            let erp = Erp::new(2 * w, w);
            let (px, py) = erp.bearing_to_pixel(d);
            proptest::prop_assert!((0.0..2.0 * w as f64).contains(&px) && (0.0..=w as f64).contains(&py));
            let back = erp.pixel_to_bearing(px, py);
            proptest::prop_assert!((back - d.normalize()).length() < 1e-9);
        }
    }
}
