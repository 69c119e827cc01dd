//! A COLMAP model in memory: cameras, images with their keypoints, and
//! points with their tracks (`export::colmap` reads and writes its text
//! files). Poses are `cam_from_world`.

use crate::scene::camera::Pose;

#[derive(Clone, Debug)]
pub struct ColmapImage {
    pub id: u32,
    pub camera_id: u32,
    pub name: String,
    pub pose: Pose,
    /// Keypoints `(x, y)` in COLMAP's pixel convention (pixel centres at
    /// +0.5), with the index of their 3D point in `ColmapModel::points`.
    pub points2d: Vec<([f64; 2], Option<usize>)>,
}

#[derive(Clone, Debug)]
pub struct ColmapPoint {
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    /// Mean reprojection error in pixels.
    pub error: f64,
    /// `(index into ColmapModel::images, index into its points2d)`.
    pub track: Vec<(usize, usize)>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraModel {
    /// COLMAP's `EQUIRECTANGULAR` (our ERP convention exactly).
    Equirectangular,
    /// `PINHOLE fx fy cx cy`.
    Pinhole { fx: f64, fy: f64, cx: f64, cy: f64 },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub width: u32,
    pub height: u32,
    pub model: CameraModel,
}

impl ColmapCamera {
    pub fn erp(id: u32, width: u32, height: u32) -> Self {
        Self { id, width, height, model: CameraModel::Equirectangular }
    }
}

#[derive(Clone, Debug, Default)]
pub struct ColmapModel {
    pub cameras: Vec<ColmapCamera>,
    pub images: Vec<ColmapImage>,
    /// Written with ids 1, 2, ... in this order.
    pub points: Vec<ColmapPoint>,
}

/// A COLMAP 4.x rig: a reference camera and the other sensors' `cam_from_rig`.
#[derive(Clone, Debug)]
pub struct ColmapRig {
    pub id: u32,
    pub ref_camera: u32,
    pub sensors: Vec<(u32, Pose)>,
}

/// A frame: one capture of a rig, `rig_from_world`, and its images `(camera_id, image_id)`.
#[derive(Clone, Debug)]
pub struct ColmapFrame {
    pub id: u32,
    pub rig_id: u32,
    pub rig_from_world: Pose,
    pub images: Vec<(u32, u32)>,
}
