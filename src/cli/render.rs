//! `im360-gpu render OUT --pose QW,QX,QY,QZ,TX,TY,TZ`: the textured model of
//! `OUT/texture` (diffuse plus the specular network, as fitted) seen from a
//! pose, as an ERP panorama or a pinhole view, written as PNG.

use anyhow::{bail, Context, Result};
use clap::Args;
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::save_png;
use im360::scene::camera::{Pinhole, Pose};
use im360::texture::model;
use im360::texture::raster::{self, GpuMesh, Lens};
use std::path::PathBuf;

#[derive(Args)]
pub struct RenderArgs {
    /// Output folder of `texture` (reads OUT/texture)
    pub out: PathBuf,
    /// cam_from_world as COLMAP's images.txt writes it: the rotation's
    /// quaternion QW,QX,QY,QZ then the translation TX,TY,TZ
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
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

fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--pose {s}: give seven numbers QW,QX,QY,QZ,TX,TY,TZ"))?;
    if v.len() != 7 || v.iter().any(|x| !x.is_finite()) {
        bail!("--pose {s}: give seven finite numbers QW,QX,QY,QZ,TX,TY,TZ, not {}", v.len());
    }
    if v[..4].iter().map(|x| x * x).sum::<f64>() < 1e-12 {
        bail!("--pose {s}: the quaternion is zero");
    }
    Ok(Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]))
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

pub fn run(gpu: &GpuOptions, a: RenderArgs) -> Result<()> {
    let pose = parse_pose(&a.pose)?;
    let lens = match &a.pinhole {
        Some(s) => {
            let (w, h) = parse_size(s)?;
            if !(a.fov > 0.0 && a.fov < 180.0) {
                bail!("--fov {}: give a field of view between 0 and 180 degrees", a.fov);
            }
            Lens::Pinhole(Pinhole::from_fov(w, h, a.fov.to_radians()))
        }
        None => {
            if a.erp_width < 2 || !a.erp_width.is_multiple_of(2) {
                bail!("--erp-width {}: give an even width of at least 2", a.erp_width);
            }
            Lens::Erp { width: a.erp_width }
        }
    };
    if !(1..=4).contains(&a.supersample) {
        bail!("--supersample {}: give 1 to 4 rays per pixel along each side", a.supersample);
    }
    let dir = a.out.join("texture");
    let (mesh, face_uv, mut appearance) = model::load(&dir)?;
    if a.diffuse_only {
        appearance.specular = None;
    }
    let ctx = GpuContext::new(gpu)?;
    let gm = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh)?)?;
    let footprints = im360::texture::lod::face_footprints(&mesh, &face_uv, appearance.diffuse.width, appearance.diffuse.height)?;
    let img = appearance.render_supersampled(&ctx, &gm, &face_uv, &footprints, &pose, &lens, a.supersample)?;
    save_png(&a.output, &img.to_rgba8())?;
    let (w, h) = lens.size();
    println!(
        "{w}x{h} {} of {} faces{} -> {}",
        if matches!(lens, Lens::Erp { .. }) { "panorama" } else { "pinhole view" },
        mesh.faces.len(),
        if appearance.specular.is_some() { " with the specular model" } else { "" },
        a.output.display()
    );
    Ok(())
}
