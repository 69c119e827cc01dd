//! Training views: the rays the neural SDF is fitted to, one per pixel of
//! each posed panorama, either on its six cube faces (the paper's views,
//! 384x384 by default) or on the ERP itself. Each view is also a `Tile`
//! of the `RaySet`, so that the trainer can draw square patches of
//! neighbouring rays for the scale-and-shift-invariant depth loss.
//!
//! Priors are read in one layout, `DIR/depth/<stem>.exr` (distance along
//! the ray) and optionally `DIR/normals/<stem>.exr` (world-space unit
//! normals), each a 2:1 ERP of any size; a ray takes the prior pixel its
//! bearing falls in, so the prior's size need not match the views'.

use super::field::{RaySet, Tile};
use crate::camera::{CubeFace, Erp, Pose, CUBE_FACES};
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::resample::{erp_to_cubemap, split_faces};
use anyhow::{bail, Result};
use glam::{DVec3, Vec3};
use std::path::Path;

/// How a panorama becomes training rays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewKind {
    /// Six `size` x `size` cube faces, resampled from the panorama.
    Cube { size: u32 },
    /// The ERP pixels at `width` (downsampled 2x at a time while wider).
    Erp { width: u32 },
}

/// A prior map: depth per ERP pixel and, optionally, normals.
#[derive(Clone, Debug)]
pub struct PriorImage {
    pub width: u32,
    pub height: u32,
    pub depth: Vec<f32>,
    pub normals: Option<Vec<[f32; 3]>>,
}

impl PriorImage {
    /// `dir/depth/<stem>.exr` and, when present, `dir/normals/<stem>.exr`.
    pub fn load(dir: &Path, stem: &str, name: &str) -> Result<Self> {
        let path = dir.join("depth").join(format!("{stem}.exr"));
        if !path.is_file() {
            bail!("{}: no depth prior for {name} (expected DIR/depth/<image stem>.exr)", path.display());
        }
        let (width, height, depth) = crate::export::exr::read_channel(&path, "Z")?;
        if width != 2 * height || width == 0 {
            bail!("{}: depth is {width}x{height}; it must be a 2:1 ERP", path.display());
        }
        let np = dir.join("normals").join(format!("{stem}.exr"));
        let normals = if np.is_file() {
            let (w, h, v) = crate::export::exr::read_vectors(&np)?;
            if (w, h) != (width, height) {
                bail!("{}: normals are {w}x{h} but the depth is {width}x{height}", np.display());
            }
            Some(v)
        } else {
            None
        };
        Ok(Self { width, height, depth, normals })
    }

    /// The prior along camera-frame bearing `d`: depth (NaN for none) and
    /// normal (NaN for none).
    pub fn along(&self, d: DVec3) -> (f32, [f32; 3]) {
        let (x, y) = Erp::new(self.width, self.height).bearing_to_pixel(d);
        let px = (x.floor() as i64).rem_euclid(self.width as i64) as usize;
        let py = (y.floor() as i64).clamp(0, self.height as i64 - 1) as usize;
        let i = py * self.width as usize + px;
        let v = self.depth[i];
        let depth = if v.is_finite() && v > 0.0 { v } else { f32::NAN };
        let n = self.normals.as_ref().map(|n| n[i]).filter(|n| n.iter().all(|v| v.is_finite()) && Vec3::from(*n).length() > 0.5);
        (depth, n.map_or([f32::NAN; 3], |n| Vec3::from(n).normalize().to_array()))
    }
}

/// Appends the rays of one posed panorama (`img`, alpha is the mask when
/// `masked`) to `set`, one tile per face (or one for the ERP).
pub fn add_panorama(
    ctx: &GpuContext,
    set: &mut RaySet,
    img: &Raster,
    masked: bool,
    pose: &Pose,
    kind: ViewKind,
    prior: Option<&PriorImage>,
) -> Result<()> {
    let centre = pose.center().as_vec3();
    let world_from_cam = pose.rotation.transpose();
    let push = |set: &mut RaySet, tile: &mut Tile, px: [f32; 4], bearing: DVec3| {
        if masked && px[3] < 0.5 {
            tile.rays.push(u32::MAX);
            return;
        }
        tile.rays.push(set.origins.len() as u32);
        set.origins.push(centre);
        set.dirs.push((world_from_cam * bearing).as_vec3().normalize());
        set.colors.push([px[0], px[1], px[2]]);
        if let Some(p) = prior {
            let (d, n) = p.along(bearing);
            set.depths.push(d);
            set.normals.push(n);
        }
    };
    match kind {
        ViewKind::Erp { width } => {
            let small = crate::sfm::matcher::working_image(ctx, img, masked, width)?;
            let erp = Erp::new(small.width, small.height);
            let mut tile = Tile::new(small.width, small.height);
            for y in 0..small.height {
                for x in 0..small.width {
                    push(set, &mut tile, small.fetch(x, y), erp.pixel_center_bearing(x, y));
                }
            }
            set.tiles.push(tile);
        }
        ViewKind::Cube { size } => {
            if size == 0 {
                bail!("cube faces need a positive size");
            }
            // A face spans a quarter of the ERP's width: resample from a
            // panorama no more than 4x the face, so the bilinear taps are
            // not much finer than the face pixels.
            let small = crate::sfm::matcher::working_image(ctx, img, masked, 4 * size)?;
            let faces = split_faces(&erp_to_cubemap::gpu(ctx, &small, size, masked)?);
            for (face, raster) in CUBE_FACES.iter().zip(&faces) {
                let mut tile = Tile::new(size, size);
                for y in 0..size {
                    for x in 0..size {
                        let d = face_bearing(*face, size, x, y);
                        push(set, &mut tile, raster.fetch(x, y), d);
                    }
                }
                set.tiles.push(tile);
            }
        }
    }
    Ok(())
}

/// Camera-frame unit bearing of a face pixel's centre.
pub fn face_bearing(face: CubeFace, size: u32, x: u32, y: u32) -> DVec3 {
    face.pixel_to_dir(size, x as f64 + 0.5, y as f64 + 0.5).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prior(w: u32) -> PriorImage {
        let h = w / 2;
        let erp = Erp::new(w, h);
        // Depth = 1 + theta-dependent term, so the pixel looked up is checkable.
        let depth = (0..w * h).map(|i| 1.0 + erp.pixel_center_bearing(i % w, i / w).x as f32).collect();
        PriorImage { width: w, height: h, depth, normals: None }
    }

    #[test]
    fn a_bearing_reads_the_prior_pixel_it_falls_in() {
        let p = prior(64);
        let erp = Erp::new(64, 32);
        for (x, y) in [(0, 0), (63, 31), (31, 16), (5, 20)] {
            let d = erp.pixel_center_bearing(x, y);
            let (depth, n) = p.along(d);
            assert_eq!(depth, 1.0 + d.x as f32);
            assert!(n[0].is_nan());
        }
        // Across the seam and at the poles.
        assert!(p.along(DVec3::new(-1e-9, 0.0, -1.0)).0.is_finite());
        assert!(p.along(DVec3::NEG_Y).0.is_finite() && p.along(DVec3::Y).0.is_finite());
        let mut holes = p.clone();
        holes.depth.iter_mut().for_each(|d| *d = 0.0);
        assert!(holes.along(DVec3::Z).0.is_nan());
    }

    #[test]
    fn face_bearings_tile_the_sphere() {
        // Every face pixel's bearing falls back on that face and pixel.
        let size = 7;
        for face in CUBE_FACES {
            for y in 0..size {
                for x in 0..size {
                    let d = face_bearing(face, size, x, y);
                    assert!((d.length() - 1.0).abs() < 1e-12);
                    let (f, u, v) = CubeFace::from_dir(size, d);
                    assert_eq!(f, face);
                    assert!((u - (x as f64 + 0.5)).abs() < 1e-9 && (v - (y as f64 + 0.5)).abs() < 1e-9);
                }
            }
        }
    }
}
