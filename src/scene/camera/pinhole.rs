//! Pinhole cameras (COLMAP `PINHOLE`): pixel centres at +0.5, so a centred
//! principal point is `(W/2, H/2)`.

use glam::DVec3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// A centred pinhole with the given horizontal field of view.
    pub fn from_fov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let f = 0.5 * width as f64 / (0.5 * hfov_rad).tan();
        Self { width, height, fx: f, fy: f, cx: 0.5 * width as f64, cy: 0.5 * height as f64 }
    }

    /// Ray direction (z = 1) of continuous pixel coordinates.
    pub fn unproject(&self, x: f64, y: f64) -> DVec3 {
        DVec3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0)
    }

    /// Continuous pixel coordinates of a camera-frame point, or `None` behind the camera.
    pub fn project(&self, p: DVec3) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_round_trip() {
        let cam = Pinhole { width: 640, height: 480, fx: 500.0, fy: 510.0, cx: 321.0, cy: 239.0 };
        for &(x, y) in &[(0.5, 0.5), (639.5, 479.5), (100.25, 300.75)] {
            let (u, v) = cam.project(cam.unproject(x, y) * 3.0).unwrap();
            assert!((u - x).abs() < 1e-9 && (v - y).abs() < 1e-9);
        }
        assert!(cam.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn ninety_degree_fov_has_focal_half_width() {
        let cam = Pinhole::from_fov(512, 512, std::f64::consts::FRAC_PI_2);
        assert!((cam.fx - 256.0).abs() < 1e-9 && cam.cx == 256.0);
    }
}
