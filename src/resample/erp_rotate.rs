//! `wgsl/erp_rotate.wgsl`: an ERP panorama as a turned camera sees it, at
//! the same size.

use super::{check_masked, sample, tiles, ImageJob, RasterDesc, TILE};
use crate::gpu::{Access, GpuContext, Kernel, KernelSpec};
use crate::raster::Raster;
use crate::scene::camera::Erp;
use anyhow::{bail, Result};
use glam::{DMat3, DVec3};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        /// Columns of `src_from_dst`, padded to vec4 as WGSL's `mat3x3<f32>` is.
        pub src_from_dst: [[f32; 4]; 3],
        pub src_desc: RasterDesc,
        pub dst_desc: RasterDesc,
        pub masked: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: u32,
    }
}

pub struct ErpRotate;

impl Kernel for ErpRotate {
    const SPEC: KernelSpec = KernelSpec {
        name: "erp_rotate",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
    type Params = Params;
}

fn validate(src: &Raster, masked: bool) -> Result<()> {
    check_masked(src, masked)?;
    if src.width == 0 || src.height == 0 {
        bail!("erp_rotate: empty panorama {}x{}", src.width, src.height);
    }
    Ok(())
}

/// `src_from_dst` takes a bearing of the output's camera to the source's:
/// for a camera turned by `Q` (its bearings `Q b`), pass `Q^T`.
pub fn job(ctx: &GpuContext, src: &Raster, src_from_dst: DMat3, masked: bool) -> Result<ImageJob<ErpRotate>> {
    validate(src, masked)?;
    let (tiles_x, tiles_per_layer) = tiles(src.width, src.height);
    let col = |c: DVec3| [c.x as f32, c.y as f32, c.z as f32, 0.0];
    let params = Params {
        src_from_dst: [col(src_from_dst.x_axis), col(src_from_dst.y_axis), col(src_from_dst.z_axis)],
        src_desc: RasterDesc::new(src.width, src.height),
        dst_desc: RasterDesc::new(src.width, src.height),
        masked: masked as u32,
        tiles_x,
        tiles_per_layer,
        _pad: 0,
    };
    ImageJob::new(ctx, params, src, src.width, src.height, 1)
}

pub fn gpu(ctx: &GpuContext, src: &Raster, src_from_dst: DMat3, masked: bool) -> Result<Raster> {
    job(ctx, src, src_from_dst, masked)?.run(ctx)
}

/// CPU reference, single-threaded.
pub fn cpu(src: &Raster, src_from_dst: DMat3, masked: bool) -> Result<Raster> {
    validate(src, masked)?;
    let erp = Erp::new(src.width, src.height);
    let mut out = Raster::new(src.width, src.height, src.format);
    for y in 0..src.height {
        for x in 0..src.width {
            let (px, py) = erp.bearing_to_pixel(src_from_dst * erp.pixel_center_bearing(x, y));
            out.store(x, y, sample::sample_erp(src, px, py, masked));
        }
    }
    Ok(out)
}
