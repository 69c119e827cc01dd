//! The render stage: the textured model of `texture/` (diffuse plus the
//! specular network, as fitted) seen from a pose, as an ERP panorama or a
//! pinhole view, written as PNG.

use super::Context;
use crate::io::save_png;
use crate::scene::camera::{Pinhole, Pose};
use crate::texture::model;
use crate::texture::raster::{self, GpuMesh, Lens};
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::PathBuf;

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// Image to write
    #[arg(short, long, default_value = "render.png")]
    pub output: PathBuf,
    /// Width of an ERP panorama (its height is half)
    #[arg(long, default_value_t = 2048)]
    pub erp_width: u32,
    /// A pinhole view WIDTHxHEIGHT instead of a panorama
    #[arg(long)]
    pub pinhole: Option<String>,
    /// The pinhole view's horizontal field of view, degrees
    #[arg(long, default_value_t = 90.0)]
    pub fov: f64,
    /// Leave out the specular term
    #[arg(long)]
    pub diffuse_only: bool,
    /// Rays per pixel along each side, box-filtered (1 to 4; 1 aliases
    /// the mesh's edges)
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
}

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    /// Every option's range and the image's memory, before any work.
    pub fn validate(&self) -> Result<()> {
        self.lens().map(|_| ())
    }

    /// The lens the options ask for, or why it cannot be.
    pub fn lens(&self) -> Result<Lens> {
        if !(1..=4).contains(&self.supersample) {
            bail!("--supersample {}: give 1 to 4 rays per pixel along each side", self.supersample);
        }
        match &self.pinhole {
            Some(s) => {
                let (w, h) = parse_size(s)?;
                let k = self.supersample;
                if w.max(h) > MAX_SIDE / k {
                    bail!("--pinhole {s}: give at most {} pixels along a side at --supersample {k}", MAX_SIDE / k);
                }
                self.check_memory(&format!("--pinhole {s}"), w, h)?;
                if !(self.fov > 0.0 && self.fov < 180.0) {
                    bail!("--fov {}: give a field of view between 0 and 180 degrees", self.fov);
                }
                Ok(Lens::Pinhole(Pinhole::from_fov(w, h, self.fov.to_radians())))
            }
            None => {
                if self.erp_width < 2 || !self.erp_width.is_multiple_of(2) {
                    bail!("--erp-width {}: give an even width of at least 2", self.erp_width);
                }
                let k = self.supersample;
                if self.erp_width > MAX_SIDE / k {
                    bail!("--erp-width {}: give at most {} pixels at --supersample {k}", self.erp_width, MAX_SIDE / k);
                }
                self.check_memory(&format!("--erp-width {}", self.erp_width), self.erp_width, self.erp_width / 2)?;
                Ok(Lens::Erp { width: self.erp_width })
            }
        }
    }
}

/// The widest image `render` makes, supersampled: its pixel indices stay
/// within u32 and a frame within a few GB.
const MAX_SIDE: u32 = 32768;

impl Options {
    /// The frame, its supersampled twin and the image written, as RGBA f32.
    fn check_memory(&self, what: &str, w: u32, h: u32) -> Result<()> {
        let k = self.supersample as u64;
        let px = w as u64 * h as u64 * (k * k + 2);
        crate::memory::check_host(what, Some(px * 16), "give a smaller image or --supersample")
    }
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("--pinhole {s}: give WIDTHxHEIGHT, such as 1024x768");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// A pose as COLMAP's images.txt writes one: `QW,QX,QY,QZ,TX,TY,TZ`.
pub fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--pose {s}: give seven numbers QW,QX,QY,QZ,TX,TY,TZ ({e})"))?;
    if v.len() != 7 || v.iter().any(|x| !x.is_finite()) {
        bail!("--pose {s}: give seven finite numbers QW,QX,QY,QZ,TX,TY,TZ, not {}", v.len());
    }
    if v[..4].iter().map(|x| x * x).sum::<f64>() < 1e-12 {
        bail!("--pose {s}: the quaternion is zero");
    }
    Ok(Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]))
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub width: u32,
    pub height: u32,
    pub panorama: bool,
    pub faces: usize,
    pub specular: bool,
    pub image: PathBuf,
}

/// Renders the context's `texture/` model from `pose` (cam_from_world).
pub fn run(ctx: &Context, pose: &Pose, o: &Options) -> Result<Report> {
    let lens = o.lens()?;
    let (mesh, face_uv, mut appearance) = model::load(&ctx.out().join("texture"))?;
    if o.diffuse_only {
        appearance.specular = None;
    }
    let g = ctx.gpu()?;
    let gm = GpuMesh::upload(g, &raster::mesh_bvh(&mesh)?)?;
    let footprints = crate::texture::lod::face_footprints(&mesh, &face_uv, appearance.diffuse.width, appearance.diffuse.height)?;
    let img = appearance.render_supersampled(g, &gm, &face_uv, &footprints, pose, &lens, o.supersample)?;
    save_png(&o.output, &img.to_rgba8())?;
    let (width, height) = lens.size();
    let panorama = matches!(lens, Lens::Erp { .. });
    Ok(Report { width, height, panorama, faces: mesh.faces.len(), specular: appearance.specular.is_some(), image: o.output.clone() })
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "{}x{} {} of {} faces{} -> {}",
            self.width,
            self.height,
            if self.panorama { "panorama" } else { "pinhole view" },
            self.faces,
            if self.specular { " with the specular model" } else { "" },
            self.image.display()
        )
    }
}
