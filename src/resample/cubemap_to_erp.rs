//! `wgsl/cubemap_to_erp.wgsl`: an ERP panorama from six stacked cube faces.
//! Bilinear taps beyond one edge of a face are re-projected onto the face
//! they fall on (nearest texel there), so cube edges leave no seams. A tap
//! beyond two edges points past a cube corner, where the face choice is a
//! three-way tie that f32 and f64 would break differently; it takes the mean
//! of its two single-edge neighbours.

use super::{check_masked, sample::blend_taps, tiles, ImageJob, RasterDesc, TILE};
use crate::gpu::{Access, GpuContext, Kernel, KernelSpec};
use crate::raster::Raster;
use crate::scene::camera::{CubeFace, Erp};
use anyhow::{bail, Result};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub src_desc: RasterDesc,
        pub dst_desc: RasterDesc,
        pub size: u32,
        pub masked: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
    }
}

pub struct CubemapToErp;

impl Kernel for CubemapToErp {
    const SPEC: KernelSpec = KernelSpec {
        name: "cubemap_to_erp",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
    type Params = Params;
}

fn validate(faces: &Raster, width: u32, height: u32, masked: bool) -> Result<()> {
    check_masked(faces, masked)?;
    if faces.width == 0 || faces.height != 6 * faces.width {
        bail!("cubemap_to_erp: expected six stacked square faces (size x 6*size), got {}x{}", faces.width, faces.height);
    }
    if width == 0 || height == 0 {
        bail!("cubemap_to_erp: empty output {width}x{height}");
    }
    Ok(())
}

pub fn job(ctx: &GpuContext, faces: &Raster, width: u32, height: u32, masked: bool) -> Result<ImageJob<CubemapToErp>> {
    validate(faces, width, height, masked)?;
    let (tiles_x, tiles_per_layer) = tiles(width, height);
    let params = Params {
        src_desc: RasterDesc::new(faces.width, faces.height),
        dst_desc: RasterDesc::new(width, height),
        size: faces.width,
        masked: masked as u32,
        tiles_x,
        tiles_per_layer,
    };
    ImageJob::new(ctx, params, faces, width, height, 1)
}

pub fn gpu(ctx: &GpuContext, faces: &Raster, width: u32, height: u32, masked: bool) -> Result<Raster> {
    job(ctx, faces, width, height, masked)?.run(ctx)
}

fn cube_texel(faces: &Raster, f: CubeFace, i: i64, j: i64) -> [f32; 4] {
    let s = faces.width as i64;
    let (ci, cj) = (i.clamp(0, s - 1), j.clamp(0, s - 1));
    if ci != i && cj != j {
        let (a, b) = (edge_texel(faces, f, i, cj), edge_texel(faces, f, ci, j));
        return std::array::from_fn(|k| 0.5 * (a[k] + b[k]));
    }
    edge_texel(faces, f, i, j)
}

fn edge_texel(faces: &Raster, f: CubeFace, i: i64, j: i64) -> [f32; 4] {
    let s = faces.width as i64;
    let (mut face, mut ii, mut jj) = (f, i, j);
    if i < 0 || j < 0 || i >= s || j >= s {
        let d = f.pixel_to_dir(faces.width, i as f64 + 0.5, j as f64 + 0.5);
        let (g, x, y) = CubeFace::from_dir(faces.width, d);
        face = g;
        ii = (x.floor() as i64).clamp(0, s - 1);
        jj = (y.floor() as i64).clamp(0, s - 1);
    }
    faces.fetch(ii as u32, (face.index() as i64 * s + jj) as u32)
}

/// CPU reference, single-threaded.
pub fn cpu(faces: &Raster, width: u32, height: u32, masked: bool) -> Result<Raster> {
    validate(faces, width, height, masked)?;
    let erp = Erp::new(width, height);
    let mut out = Raster::new(width, height, faces.format);
    for y in 0..height {
        for x in 0..width {
            let d = erp.pixel_to_bearing(x as f64 + 0.5, y as f64 + 0.5);
            let (f, u, v) = CubeFace::from_dir(faces.width, d);
            let v = blend_taps(u - 0.5, v - 0.5, masked, |i, j| cube_texel(faces, f, i, j));
            out.store(x, y, v);
        }
    }
    Ok(out)
}
