//! `wgsl/erp_to_cubemap.wgsl`: six cube faces from an ERP panorama.
//! Output: the faces stacked `size x 6*size` in `CUBE_FACES` order.

use super::{check_masked, sample, tiles, ImageJob, RasterDesc, TILE};
use crate::camera::{Erp, CUBE_FACES};
use crate::gpu::{Access, GpuContext, Kernel, KernelSpec};
use crate::raster::Raster;
use anyhow::{bail, Result};

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub src_desc: RasterDesc,
    pub dst_desc: RasterDesc,
    pub size: u32,
    pub masked: u32,
    pub tiles_x: u32,
    pub tiles_per_face: u32,
    pub margin: u32,
    pub view: u32,
    pub _pad: [u32; 2],
}

pub struct ErpToCubemap;

impl Kernel for ErpToCubemap {
    const SPEC: KernelSpec =
        KernelSpec { name: "erp_to_cubemap", entry: "main", storage: &[Access::Read, Access::ReadWrite], workgroup: Some([TILE, TILE, 1]) };
    type Params = Params;
}

fn validate(src: &Raster, size: u32, masked: bool) -> Result<()> {
    check_masked(src, masked)?;
    if size == 0 || src.width == 0 || src.height == 0 {
        bail!("erp_to_cubemap: empty input ({}x{}) or face size {size}", src.width, src.height);
    }
    Ok(())
}

pub fn job(ctx: &GpuContext, src: &Raster, size: u32, masked: bool) -> Result<ImageJob<ErpToCubemap>> {
    job_with_margin(ctx, src, size, 0, masked)
}

/// Faces widened by `margin` pixels on every side (same focal length), for
/// filters that need support across face edges. Output: 6 stacked
/// `(size + 2 margin)`-pixel squares.
pub fn job_with_margin(ctx: &GpuContext, src: &Raster, size: u32, margin: u32, masked: bool) -> Result<ImageJob<ErpToCubemap>> {
    validate(src, size, masked)?;
    let view = size + 2 * margin;
    let (tiles_x, tiles_per_face) = tiles(view, view);
    let params = Params {
        src_desc: RasterDesc::new(src.width, src.height),
        dst_desc: RasterDesc::new(view, 6 * view),
        size,
        masked: masked as u32,
        tiles_x,
        tiles_per_face,
        margin,
        view,
        _pad: [0; 2],
    };
    ImageJob::new(ctx, params, src, view, view, 6)
}

/// GPU: the six faces stacked.
pub fn gpu(ctx: &GpuContext, src: &Raster, size: u32, masked: bool) -> Result<Raster> {
    job(ctx, src, size, masked)?.run(ctx)
}

/// CPU reference, single-threaded.
pub fn cpu(src: &Raster, size: u32, masked: bool) -> Result<Raster> {
    cpu_with_margin(src, size, 0, masked)
}

/// CPU reference of `job_with_margin`.
pub fn cpu_with_margin(src: &Raster, size: u32, margin: u32, masked: bool) -> Result<Raster> {
    validate(src, size, masked)?;
    let erp = Erp::new(src.width, src.height);
    let view = size + 2 * margin;
    let m = margin as f64;
    let mut out = Raster::new(view, 6 * view, src.format);
    for face in CUBE_FACES {
        for y in 0..view {
            for x in 0..view {
                let d = face.pixel_to_dir(size, x as f64 - m + 0.5, y as f64 - m + 0.5);
                let (px, py) = erp.bearing_to_pixel(d);
                out.store(x, face.index() as u32 * view + y, sample::sample_erp(src, px, py, masked));
            }
        }
    }
    Ok(out)
}

/// The natural face size of an ERP image: a 90-degree face spans a quarter of its width.
pub fn default_face_size(erp_width: u32) -> u32 {
    (erp_width / 4).max(1)
}
