//! `wgsl/erp_to_perspective.wgsl`: any pinhole view rendered from an ERP panorama.

use super::{check_masked, sample, tiles, ImageJob, RasterDesc, TILE};
use crate::gpu::{Access, GpuContext, Kernel, KernelSpec};
use crate::raster::Raster;
use crate::scene::camera::{Erp, Pinhole};
use anyhow::{bail, Result};
use glam::{DMat3, DVec3};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        /// Columns of `pano_from_cam`, padded to vec4 as WGSL's `mat3x3<f32>` is.
        pub pano_from_cam: [[f32; 4]; 3],
        pub src_desc: RasterDesc,
        pub dst_desc: RasterDesc,
        pub intrinsics: [f32; 4],
        pub masked: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: u32,
    }
}

pub struct ErpToPerspective;

impl Kernel for ErpToPerspective {
    const SPEC: KernelSpec = KernelSpec {
        name: "erp_to_perspective",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
    type Params = Params;
}

fn validate(src: &Raster, cam: &Pinhole, masked: bool) -> Result<()> {
    check_masked(src, masked)?;
    if src.width == 0 || src.height == 0 || cam.width == 0 || cam.height == 0 {
        bail!("erp_to_perspective: empty input {}x{} or view {}x{}", src.width, src.height, cam.width, cam.height);
    }
    if !(cam.fx.is_finite() && cam.fy.is_finite() && cam.fx != 0.0 && cam.fy != 0.0) {
        bail!("erp_to_perspective: focal lengths must be finite and non-zero, got fx={} fy={}", cam.fx, cam.fy);
    }
    Ok(())
}

/// `pano_from_cam` rotates view-camera rays into the panorama's frame.
pub fn job(ctx: &GpuContext, src: &Raster, cam: &Pinhole, pano_from_cam: DMat3, masked: bool) -> Result<ImageJob<ErpToPerspective>> {
    validate(src, cam, masked)?;
    let (tiles_x, tiles_per_layer) = tiles(cam.width, cam.height);
    let col = |c: DVec3| [c.x as f32, c.y as f32, c.z as f32, 0.0];
    let params = Params {
        pano_from_cam: [col(pano_from_cam.x_axis), col(pano_from_cam.y_axis), col(pano_from_cam.z_axis)],
        src_desc: RasterDesc::new(src.width, src.height),
        dst_desc: RasterDesc::new(cam.width, cam.height),
        intrinsics: [cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32],
        masked: masked as u32,
        tiles_x,
        tiles_per_layer,
        _pad: 0,
    };
    ImageJob::new(ctx, params, src, cam.width, cam.height, 1)
}

pub fn gpu(ctx: &GpuContext, src: &Raster, cam: &Pinhole, pano_from_cam: DMat3, masked: bool) -> Result<Raster> {
    job(ctx, src, cam, pano_from_cam, masked)?.run(ctx)
}

/// CPU reference, single-threaded.
pub fn cpu(src: &Raster, cam: &Pinhole, pano_from_cam: DMat3, masked: bool) -> Result<Raster> {
    validate(src, cam, masked)?;
    let erp = Erp::new(src.width, src.height);
    let mut out = Raster::new(cam.width, cam.height, src.format);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let d = pano_from_cam * cam.unproject(x as f64 + 0.5, y as f64 + 0.5);
            let (px, py) = erp.bearing_to_pixel(d);
            out.store(x, y, sample::sample_erp(src, px, py, masked));
        }
    }
    Ok(out)
}
