//! Training views: the rays the neural SDF is fitted to, one per pixel of
//! each posed panorama, either on its six cube faces (the paper's views,
//! 384x384 by default) or on the ERP itself. Each view is also a `Tile`
//! of the `PanoramaRays`, so that the trainer can draw square patches of
//! neighbouring rays for the scale-and-shift-invariant depth loss.
//!
//! Priors are read in one layout, `DIR/depth/<stem>.exr` (distance along
//! the ray) and optionally `DIR/normals/<stem>.exr` (world-space unit
//! normals), each a 2:1 ERP of any size; a ray takes the prior pixel its
//! bearing falls in, so the prior's size need not match the views'.

use super::field::{Ray, Rays, Tile};
use crate::gpu::GpuContext;
use crate::raster::{unpack_rgba8, PixelFormat, Raster};
use crate::resample::{erp_to_cubemap, split_faces};
use crate::scene::camera::{CubeFace, Erp, Pose, CUBE_FACES};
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

/// The rays of posed panoramas: per ray the pixel it comes from and its
/// RGBA8 colour, and per pixel its ray in the tile, 12 bytes in all. Its
/// origin, direction and priors are looked up from its view when a batch
/// draws it, with the arithmetic that would have stored them, so they are
/// the same bits. A 64-panorama building's 48.7 M rays take 0.58 GB here
/// instead of 2.7 GB stored one by one (56 bytes a ray). The views keep
/// their prior images (16 bytes a prior pixel), which is less than the
/// per-ray priors while the priors are no larger than the views.
#[derive(Clone, Debug, Default)]
pub struct PanoramaRays {
    views: Vec<PanoramaView>,
    /// Per tile, in ray order: where its rays come from.
    tile_views: Vec<TileView>,
    tiles: Vec<Tile>,
    /// Per ray: its pixel's index in its tile (row-major).
    pixels: Vec<u32>,
    colours: Vec<u32>,
    expected_views: usize,
}

#[derive(Clone, Copy, Debug)]
struct TileView {
    first_ray: u32,
    view: u32,
    /// `None` for an ERP view.
    face: Option<CubeFace>,
}

#[derive(Clone, Debug)]
struct PanoramaView {
    centre: Vec3,
    world_from_cam: glam::DMat3,
    prior: Option<PriorImage>,
}

impl PanoramaRays {
    /// Rays for `panoramas` views: once the first is in, room for the
    /// others like it is reserved, so that the arrays are not grown by
    /// doubling (which would leave up to half of them unused).
    pub fn new(panoramas: usize) -> Self {
        Self { expected_views: panoramas, ..Default::default() }
    }

    /// Appends the rays of one posed panorama (`img`, alpha is the mask when
    /// `masked`), one tile per face (or one for the ERP).
    pub fn add_panorama(
        &mut self,
        ctx: &GpuContext,
        img: &Raster,
        masked: bool,
        pose: &Pose,
        kind: ViewKind,
        prior: Option<PriorImage>,
    ) -> Result<()> {
        if kind == (ViewKind::Cube { size: 0 }) {
            bail!("cube faces need a positive size");
        }
        let view = self.push_view(pose, prior);
        match kind {
            ViewKind::Erp { width } => {
                let small = crate::resample::erp_downsample::to_width(ctx, img, masked, width)?;
                self.add_tile(view, None, &small, masked)?;
            }
            ViewKind::Cube { size } => {
                // A face spans a quarter of the ERP's width: resample from a
                // panorama no more than 4x the face, so the bilinear taps are
                // not much finer than the face pixels.
                let small = crate::resample::erp_downsample::to_width(ctx, img, masked, 4 * size)?;
                let faces = split_faces(&erp_to_cubemap::gpu(ctx, &small, size, masked)?);
                for (face, raster) in CUBE_FACES.iter().zip(&faces) {
                    self.add_tile(view, Some(*face), raster, masked)?;
                }
            }
        }
        if self.views.len() == 1 {
            // An estimate: a failure only means growing as usual.
            let more = self.expected_views.saturating_sub(1).saturating_mul(self.pixels.len());
            let _ = self.pixels.try_reserve_exact(more);
            let _ = self.colours.try_reserve_exact(more);
        }
        Ok(())
    }

    fn push_view(&mut self, pose: &Pose, prior: Option<PriorImage>) -> u32 {
        self.views.push(PanoramaView { centre: pose.center().as_vec3(), world_from_cam: pose.rotation.transpose(), prior });
        self.views.len() as u32 - 1
    }

    fn add_tile(&mut self, view: u32, face: Option<CubeFace>, raster: &Raster, masked: bool) -> Result<()> {
        if raster.format != PixelFormat::Rgba8 {
            bail!("training views are RGBA8 rasters, not {:?}", raster.format);
        }
        // u32::MAX marks a masked pixel in the tiles.
        if self.pixels.len() + raster.words.len() >= u32::MAX as usize {
            bail!("training: {} rays or more; use fewer or smaller views (--face-size, --ray-width)", u32::MAX);
        }
        let first = self.pixels.len() as u32;
        let mut tile = Tile::new(raster.width, raster.height);
        for (i, &word) in raster.words.iter().enumerate() {
            if masked && unpack_rgba8(word)[3] < 0.5 {
                tile.rays.push(u32::MAX);
                continue;
            }
            tile.rays.push(self.pixels.len() as u32);
            self.pixels.push(i as u32);
            self.colours.push(word);
        }
        self.tile_views.push(TileView { first_ray: first, view, face });
        self.tiles.push(tile);
        Ok(())
    }

    /// Camera-frame bearing of ray `k`, and its view's index.
    fn bearing(&self, k: usize) -> (DVec3, u32) {
        let t = self.tile_views.partition_point(|tv| tv.first_ray as usize <= k) - 1;
        let tv = self.tile_views[t];
        let tile = &self.tiles[t];
        let (x, y) = (self.pixels[k] % tile.width, self.pixels[k] / tile.width);
        let d = match tv.face {
            Some(face) => face_bearing(face, tile.width, x, y),
            None => Erp::new(tile.width, tile.height).pixel_center_bearing(x, y),
        };
        (d, tv.view)
    }
}

impl Rays for PanoramaRays {
    fn len(&self) -> usize {
        self.pixels.len()
    }

    fn ray(&self, k: usize) -> Ray {
        let (bearing, view) = self.bearing(k);
        let v = &self.views[view as usize];
        let [r, g, b, _] = unpack_rgba8(self.colours[k]);
        let (depth, normal) = v.prior.as_ref().map_or((f32::NAN, None), |p| {
            let (d, n) = p.along(bearing);
            (d, n[0].is_finite().then(|| Vec3::from(n)))
        });
        let dir = (v.world_from_cam * bearing).as_vec3().normalize();
        Ray { origin: v.centre, dir, colour: [r, g, b], depth, normal, view: Some(view) }
    }

    fn tiles(&self) -> &[Tile] {
        &self.tiles
    }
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
    fn a_panorama_ray_is_what_its_pixel_and_view_give() {
        let mut p = prior(16);
        p.normals = Some((0..16 * 8).map(|i| if i % 5 == 0 { [f32::NAN; 3] } else { [0.0, 1.0, 0.0] }).collect());
        let pose = Pose {
            rotation: glam::DMat3::from_rotation_y(0.7) * glam::DMat3::from_rotation_x(0.1),
            translation: DVec3::new(0.3, -1.0, 2.0),
        };
        let (erp, face) = (Raster::new(8, 4, PixelFormat::Rgba8), Raster::new(3, 3, PixelFormat::Rgba8));
        let paint = |mut r: Raster| {
            // Every seventh pixel masked; colours from the index.
            r.words
                .iter_mut()
                .enumerate()
                .for_each(|(i, w)| *w = u32::from_le_bytes([i as u8, 3 * i as u8, 255 - i as u8, if i % 7 == 3 { 0 } else { 255 }]));
            r
        };
        let (erp, face) = (paint(erp), paint(face));
        let other = Pose { rotation: glam::DMat3::from_rotation_z(-0.4), translation: DVec3::new(-2.0, 0.5, 0.0) };
        let hidden = Raster::new(3, 3, PixelFormat::Rgba8); // alpha 0: no rays
        let mut set = PanoramaRays::default();
        let v = set.push_view(&pose, Some(p.clone()));
        set.add_tile(v, None, &erp, true).unwrap();
        set.add_tile(v, Some(CubeFace::PosX), &hidden, true).unwrap();
        set.add_tile(v, Some(CubeFace::NegZ), &face, true).unwrap();
        let w = set.push_view(&other, None);
        set.add_tile(w, Some(CubeFace::PosY), &face, false).unwrap();
        set.add_tile(w, Some(CubeFace::NegY), &hidden, true).unwrap();
        let mut expected = vec![];
        let views = [
            (&erp, None, &pose, Some(&p), true),
            (&face, Some(CubeFace::NegZ), &pose, Some(&p), true),
            (&face, Some(CubeFace::PosY), &other, None, false),
        ];
        for (raster, face, pose, prior, masked) in views {
            for y in 0..raster.height {
                for x in 0..raster.width {
                    let px = raster.fetch(x, y);
                    if masked && px[3] < 0.5 {
                        continue;
                    }
                    let b = face.map_or_else(
                        || Erp::new(raster.width, raster.height).pixel_center_bearing(x, y),
                        |f| face_bearing(f, raster.width, x, y),
                    );
                    let (depth, n) = prior.map_or((f32::NAN, [f32::NAN; 3]), |p| p.along(b));
                    expected.push((px, pose.center().as_vec3(), (pose.rotation.transpose() * b).as_vec3().normalize(), depth, n));
                }
            }
        }
        assert_eq!(set.len(), expected.len());
        assert_eq!(set.tiles().len(), 5);
        assert_eq!(set.tiles()[0].rays.iter().filter(|&&r| r == u32::MAX).count(), 5, "32 pixels, every seventh from the fourth masked");
        assert!(set.tiles()[1].rays.iter().chain(&set.tiles()[4].rays).all(|&r| r == u32::MAX));
        for (t, tile) in set.tiles().iter().enumerate() {
            for (i, &k) in tile.rays.iter().enumerate().filter(|(_, &k)| k != u32::MAX) {
                assert_eq!(set.pixels[k as usize] as usize, i, "tile {t}, pixel {i}");
            }
        }
        for (k, (px, origin, dir, depth, n)) in expected.into_iter().enumerate() {
            let r = set.ray(k);
            assert_eq!(r.origin, origin, "ray {k}");
            assert_eq!(r.colour, [px[0], px[1], px[2]], "ray {k}");
            assert_eq!(r.dir, dir, "ray {k}");
            assert_eq!(r.depth.to_bits(), depth.to_bits(), "ray {k}");
            assert_eq!(r.normal, n[0].is_finite().then(|| Vec3::from(n)), "ray {k}");
            assert_eq!(r.view, Some(u32::from(k >= set.tile_views[3].first_ray as usize)), "ray {k}");
        }
        // Tiles map pixels back to those rays.
        let t = &set.tiles()[1];
        assert!(t.rays.iter().filter(|&&r| r != u32::MAX).all(|&r| set.bearing(r as usize).0.z < 0.0), "the -Z face");
        assert!(set.add_tile(w, None, &Raster::new(2, 1, PixelFormat::F32 { channels: 4 }), false).is_err());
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
