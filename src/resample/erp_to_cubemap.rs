//! `wgsl/erp_to_cubemap.wgsl`: six cube faces from an ERP panorama.
//! Output: the faces stacked `size x 6*size` in `CUBE_FACES` order.

use super::{check_masked, sample, tiles, ImageJob, RasterDesc, TILE};
use crate::gpu::{self, Access, GpuBuffer, GpuContext, Kernel, KernelSpec, Workgroups};
use crate::raster::Raster;
use crate::scene::camera::{Erp, CUBE_FACES};
use anyhow::{bail, Result};

crate::uniform! {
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
        pub first_face: u32,
        pub _pad: u32,
    }
}

pub struct ErpToCubemap;

impl Kernel for ErpToCubemap {
    const SPEC: KernelSpec = KernelSpec {
        name: "erp_to_cubemap",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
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
    ImageJob::new(ctx, job_params(src, size, margin, masked), src, view, view, 6)
}

fn job_params(src: &Raster, size: u32, margin: u32, masked: bool) -> Params {
    let view = size + 2 * margin;
    let (tiles_x, tiles_per_face) = tiles(view, view);
    Params {
        src_desc: RasterDesc::new(src.width, src.height),
        dst_desc: RasterDesc::new(view, 6 * view),
        size,
        masked: masked as u32,
        tiles_x,
        tiles_per_face,
        margin,
        view,
        first_face: 0,
        _pad: 0,
    }
}

/// GPU: the six faces stacked. A panorama or faces past the GPU's binding
/// limit go a face and a band of the panorama's rows at a time.
pub fn gpu(ctx: &GpuContext, src: &Raster, size: u32, masked: bool) -> Result<Raster> {
    gpu_within(ctx, src, size, masked, ctx.max_binding_size())
}

/// [`gpu`] with bindings of at most `limit` bytes (tests force the bands with a small one).
pub fn gpu_within(ctx: &GpuContext, src: &Raster, size: u32, masked: bool, limit: u64) -> Result<Raster> {
    validate(src, size, masked)?;
    let wpp = src.format.words_per_pixel() as u64;
    let face_words = size as u64 * size as u64 * wpp;
    if src.words.len() as u64 * 4 <= limit && 6 * face_words * 4 <= limit {
        return job(ctx, src, size, masked)?.run(ctx);
    }
    if face_words * 4 > limit {
        bail!(
            "erp_to_cubemap: one {size}x{size} face ({} MiB) passes the GPU's {} MiB binding limit; use smaller faces",
            (face_words * 4) >> 20,
            limit >> 20
        );
    }
    let bands: Vec<([u32; 2], GpuBuffer)> = super::banded("erp_to_cubemap", src, limit)?
        .into_iter()
        .map(|(b, words)| Ok((b, gpu::upload_words(ctx, "erp_to_cubemap band", words)?)))
        .collect::<Result<_>>()?;
    let mut params = job_params(src, size, 0, masked);
    let constants = super::pixel_constants(src.format);
    let mut out = Raster::new(size, 6 * size, src.format);
    for face in 0..6u32 {
        let dst = gpu::buffer::storage_zeroed(ctx, "erp_to_cubemap face", face_words * 4)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        for (band, buf) in &bands {
            params.src_desc.band = *band;
            params.first_face = face;
            ctx.dispatch_with::<ErpToCubemap>(&mut enc, &constants, &params, &[buf, &dst], Workgroups(params.tiles_per_face as u64), None)?;
        }
        ctx.submit_checked("erp_to_cubemap", enc)?;
        let words = gpu::readback_words(ctx, &dst)?;
        out.words[(face as u64 * face_words) as usize..((face as u64 + 1) * face_words) as usize].copy_from_slice(&words);
    }
    Ok(out)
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
