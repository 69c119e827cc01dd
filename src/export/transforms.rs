//! `OUT/transforms.json` for nerfstudio, `camera_model: EQUIRECTANGULAR`.
//!
//! nerfstudio wants camera-to-world matrices in the OpenGL camera
//! convention (x right, y up, z back); ours is x right, y down, z forward,
//! so the camera's y and z axes are negated. The world frame is left as it
//! is (no axis swap, no recentring): `applied_transform` says so. For
//! equirectangular cameras nerfstudio maps `(x - cx) / fl_x` to the
//! longitude in units of pi, so `fl_x = cx = W / 2` and `fl_y = cy = H / 2`.

use crate::scene::camera::Pose;
use anyhow::Result;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The 4x4 camera-to-world matrix, OpenGL camera axes, by rows.
pub fn c2w_opengl(cam_from_world: &Pose) -> [[f64; 4]; 4] {
    let c2w = cam_from_world.inverse();
    let (r, t) = (c2w.rotation, c2w.translation);
    let mut m = [[0.0; 4]; 4];
    for row in 0..3 {
        m[row] = [r.x_axis[row], -r.y_axis[row], -r.z_axis[row], t[row]];
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    m
}

pub fn write(path: &Path, width: u32, height: u32, frames: &[(PathBuf, Pose)]) -> Result<()> {
    let (w, h) = (width as f64, height as f64);
    let v = json!({
        "camera_model": "EQUIRECTANGULAR",
        "w": width, "h": height,
        "fl_x": w / 2.0, "fl_y": h / 2.0, "cx": w / 2.0, "cy": h / 2.0,
        "applied_transform": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
        "frames": frames.iter().map(|(p, pose)| json!({
            "file_path": p.to_string_lossy(),
            "transform_matrix": c2w_opengl(pose),
        })).collect::<Vec<_>>(),
    });
    crate::io::write_atomic(path, serde_json::to_string_pretty(&v)?.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    #[test]
    fn camera_axes_are_opengl_and_the_centre_is_the_translation() {
        let pose = Pose::from_center(DMat3::from_rotation_y(0.6), DVec3::new(1.0, 2.0, -3.0));
        let m = c2w_opengl(&pose);
        assert!((DVec3::new(m[0][3], m[1][3], m[2][3]) - pose.center()).length() < 1e-12);
        // The view direction (-z in OpenGL) is our +z axis in the world.
        let forward = pose.rotation.transpose() * DVec3::Z;
        let minus_z = -DVec3::new(m[0][2], m[1][2], m[2][2]);
        assert!((forward - minus_z).length() < 1e-12);
        // Up (+y in OpenGL) is our -y.
        let up = pose.rotation.transpose() * DVec3::NEG_Y;
        assert!((up - DVec3::new(m[0][1], m[1][1], m[2][1])).length() < 1e-12);
    }
}
