//! `OUT/sfm/cubemap/`: the panorama model as a COLMAP 4.x rig of six
//! 90-degree `PINHOLE` cube faces sharing each panorama's centre, for tools
//! that take pinhole images only (3DGS, nerfstudio, OpenMVS). The +Z face is
//! the rig's reference sensor, so a frame's `rig_from_world` is the
//! panorama's `cam_from_world`; the other faces sit at `face_from_pano`
//! (`CubeFace::rotation`). Keypoints move to the face their bearing falls
//! on, so `points3D.txt` keeps every track.

use super::colmap;
use crate::raster::Raster;
use crate::scene::camera::{CubeFace, Erp, Pose, CUBE_FACES};
use crate::scene::colmap::{CameraModel, ColmapCamera, ColmapFrame, ColmapImage, ColmapModel, ColmapPoint, ColmapRig};
use anyhow::{ensure, Result};
use glam::DVec3;
use std::path::Path;

const REFERENCE: CubeFace = CubeFace::PosZ;

fn camera_id(f: CubeFace) -> u32 {
    f.index() as u32 + 1
}

fn stem(name: &str) -> String {
    Path::new(name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| name.to_string())
}

/// The rig model of a panorama model (faces of `size` pixels).
pub fn rig_model(pano: &ColmapModel, erp: Erp, size: u32) -> (ColmapModel, ColmapRig, Vec<ColmapFrame>) {
    let h = 0.5 * size as f64;
    let cameras = CUBE_FACES
        .iter()
        .map(|f| ColmapCamera { id: camera_id(*f), width: size, height: size, model: CameraModel::Pinhole { fx: h, fy: h, cx: h, cy: h } })
        .collect();
    let mut images = vec![];
    let mut frames = vec![];
    // (pano image index, keypoint index) -> (face image index, face keypoint index)
    let mut moved: Vec<Vec<(usize, usize)>> = vec![];
    for (k, im) in pano.images.iter().enumerate() {
        let first = images.len();
        for f in CUBE_FACES {
            let r = f.rotation();
            images.push(ColmapImage {
                id: (k * 6 + f.index()) as u32 + 1,
                camera_id: camera_id(f),
                name: format!("{}/{}.png", f.name(), stem(&im.name)),
                pose: Pose::new(r * im.pose.rotation, r * im.pose.translation),
                points2d: vec![],
            });
        }
        let mut m = vec![];
        for (xy, p) in &im.points2d {
            let d: DVec3 = erp.pixel_to_bearing(xy[0], xy[1]);
            let (face, x, y) = CubeFace::from_dir(size, d);
            let target = &mut images[first + face.index()];
            m.push((first + face.index(), target.points2d.len()));
            target.points2d.push(([x, y], *p));
        }
        moved.push(m);
        frames.push(ColmapFrame {
            id: k as u32 + 1,
            rig_id: 1,
            rig_from_world: im.pose,
            images: CUBE_FACES.iter().map(|f| (camera_id(*f), (k * 6 + f.index()) as u32 + 1)).collect(),
        });
    }
    let points =
        pano.points.iter().map(|p| ColmapPoint { track: p.track.iter().map(|&(i, j)| moved[i][j]).collect(), ..p.clone() }).collect();
    let rig = ColmapRig {
        id: 1,
        ref_camera: camera_id(REFERENCE),
        sensors: CUBE_FACES.iter().filter(|f| **f != REFERENCE).map(|f| (camera_id(*f), Pose::new(f.rotation(), DVec3::ZERO))).collect(),
    };
    (ColmapModel { cameras, images, points }, rig, frames)
}

/// Write the rig model and its face images: `faces_of(name)` renders one
/// panorama's six faces stacked (`resample::erp_to_cubemap` layout).
pub fn write(dir: &Path, pano: &ColmapModel, erp: Erp, size: u32, mut faces_of: impl FnMut(&str) -> Result<Raster>) -> Result<()> {
    ensure!(size > 0, "cube face size must be positive");
    let (model, rig, frames) = rig_model(pano, erp, size);
    for im in &pano.images {
        let stacked = faces_of(&im.name)?;
        for (f, face) in CUBE_FACES.iter().zip(crate::resample::split_faces(&stacked)) {
            let path = dir.join("images").join(f.name()).join(format!("{}.png", stem(&im.name)));
            crate::io::create_dir(path.parent().unwrap())?;
            crate::io::save_png(&path, &face.to_rgba8())?;
        }
    }
    colmap::write_text(dir, &model)?;
    colmap::write_rigs(dir, &[rig], &frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::camera::Pinhole;
    use glam::DMat3;

    #[test]
    fn faces_see_the_points_where_the_panorama_does() {
        let erp = Erp::new(1024, 512);
        let pose = Pose::from_center(DMat3::from_rotation_y(0.7), DVec3::new(0.3, -0.2, 1.0));
        let pts: Vec<DVec3> =
            (0..60).map(|i| DVec3::new((i as f64 * 1.3).sin() * 4.0, (i as f64 * 0.7).cos() * 3.0, (i as f64 * 2.1).cos() * 4.0)).collect();
        let points2d = pts
            .iter()
            .enumerate()
            .map(|(k, x)| {
                let (px, py) = erp.bearing_to_pixel(pose.transform(*x));
                ([px, py], Some(k))
            })
            .collect();
        let pano = ColmapModel {
            cameras: vec![ColmapCamera::erp(1, 1024, 512)],
            images: vec![ColmapImage { id: 1, camera_id: 1, name: "p.png".into(), pose, points2d }],
            points: pts
                .iter()
                .enumerate()
                .map(|(k, x)| ColmapPoint { xyz: x.to_array(), rgb: [0; 3], error: 0.0, track: vec![(0, k)] })
                .collect(),
        };
        let (m, rig, frames) = rig_model(&pano, erp, 256);
        assert_eq!(m.images.len(), 6);
        assert_eq!(rig.sensors.len(), 5);
        assert_eq!(frames[0].images.len(), 6);
        let cam = Pinhole { width: 256, height: 256, fx: 128.0, fy: 128.0, cx: 128.0, cy: 128.0 };
        for (k, (p, x)) in m.points.iter().zip(&pts).enumerate() {
            let (i, j) = p.track[0];
            let im = &m.images[i];
            let (xy, id) = im.points2d[j];
            assert_eq!(id, Some(k), "the keypoint names its point back");
            // The face camera projects the point onto its keypoint.
            let (u, v) = cam.project(im.pose.transform(*x)).expect("in front of its face");
            assert!((u - xy[0]).abs() < 1e-6 && (v - xy[1]).abs() < 1e-6, "{u} {v} vs {xy:?}");
            // And the face pose is face_from_pano after the frame's pose.
            let f = CUBE_FACES[im.camera_id as usize - 1];
            assert!(im.pose.rotation_angle_to(&Pose::new(f.rotation() * pose.rotation, DVec3::ZERO)) < 1e-12);
        }
    }
}
