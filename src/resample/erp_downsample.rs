//! `wgsl/erp_downsample.wgsl`: one 2x pyramid level of an ERP panorama.
//!
//! A separable tent filter with radius equal to the scale factor: exactly
//! [1 3 3 1]/8 per axis for even sizes. Columns wrap across the seam and rows
//! cross the poles, so the filter sees the sphere's topology. Odd heights
//! round up, and the output stays 2:1 when the input is.

use super::{check_masked, sample, tiles, ImageJob, RasterDesc, TILE};
use crate::gpu::{Access, GpuContext, Kernel, KernelSpec};
use crate::raster::Raster;
use anyhow::{bail, Result};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub src_desc: RasterDesc,
        pub dst_desc: RasterDesc,
        pub scale: [f32; 2],
        pub masked: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: [u32; 3],
    }
}

pub struct ErpDownsample;

impl Kernel for ErpDownsample {
    const SPEC: KernelSpec = KernelSpec {
        name: "erp_downsample",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["src", "dst"],
    };
    type Params = Params;
}

/// Size of the next pyramid level.
pub fn level_size(width: u32, height: u32) -> (u32, u32) {
    let h = height.div_ceil(2).max(1);
    let w = if width == 2 * height { 2 * h } else { width.div_ceil(2).max(1) };
    (w, h)
}

fn validate(src: &Raster, masked: bool) -> Result<()> {
    check_masked(src, masked)?;
    if src.width < 2 || src.height < 1 {
        bail!("erp_downsample: input {}x{} is too small", src.width, src.height);
    }
    Ok(())
}

fn scale(src: &Raster, w: u32, h: u32) -> [f32; 2] {
    [src.width as f32 / w as f32, src.height as f32 / h as f32]
}

pub fn job(ctx: &GpuContext, src: &Raster, masked: bool) -> Result<ImageJob<ErpDownsample>> {
    validate(src, masked)?;
    let (w, h) = level_size(src.width, src.height);
    let (tiles_x, tiles_per_layer) = tiles(w, h);
    let params = Params {
        src_desc: RasterDesc::new(src.width, src.height),
        dst_desc: RasterDesc::new(w, h),
        scale: scale(src, w, h),
        masked: masked as u32,
        tiles_x,
        tiles_per_layer,
        _pad: [0; 3],
    };
    ImageJob::new(ctx, params, src, w, h, 1)
}

/// GPU; a level whose source passes the GPU's binding limit (a panorama
/// past 8192x4096 on lavapipe) is made by the CPU twin instead, so that a
/// capture of any size reaches the working sizes the GPU stages bind.
pub fn gpu(ctx: &GpuContext, src: &Raster, masked: bool) -> Result<Raster> {
    if src.words.len() as u64 * 4 > ctx.max_binding_size() {
        log::debug!("erp_downsample: a {}x{} panorama passes the binding limit; this level on the CPU", src.width, src.height);
        return cpu(src, masked);
    }
    job(ctx, src, masked)?.run(ctx)
}

/// CPU reference, single-threaded; same tap order and f32 accumulation as the shader.
pub fn cpu(src: &Raster, masked: bool) -> Result<Raster> {
    validate(src, masked)?;
    let (w, h) = level_size(src.width, src.height);
    let s = scale(src, w, h);
    debug_assert!(s[0] <= 2.0 && s[1] <= 2.0, "a 2x level never shrinks by more than 2");
    let mut out = Raster::new(w, h, src.format);
    for y in 0..h {
        for x in 0..w {
            let centre = [(x as f32 + 0.5) * s[0], (y as f32 + 0.5) * s[1]];
            // Four taps per axis, as in the shader (0 <= i - lo < 2 * scale <= 4).
            let lo = [(centre[0] - s[0] - 0.5).ceil() as i64, (centre[1] - s[1] - 0.5).ceil() as i64];
            let hi = [lo[0] + 3, lo[1] + 3];
            let mut acc = [0.0f32; 4];
            let mut wsum = 0.0f32;
            for r in lo[1]..=hi[1] {
                let wy = (1.0 - ((r as f32 + 0.5) - centre[1]).abs() / s[1]).max(0.0);
                for c in lo[0]..=hi[0] {
                    let wx = (1.0 - ((c as f32 + 0.5) - centre[0]).abs() / s[0]).max(0.0);
                    let wgt = wx * wy;
                    let v = sample::erp_texel(src, c, r);
                    if masked {
                        for k in 0..3 {
                            acc[k] += v[k] * (wgt * v[3]);
                        }
                        acc[3] += wgt * v[3];
                    } else {
                        for k in 0..4 {
                            acc[k] += v[k] * wgt;
                        }
                    }
                    wsum += wgt;
                }
            }
            let v = if !masked {
                acc.map(|a| a / wsum)
            } else if acc[3] > 0.0 {
                [acc[0] / acc[3], acc[1] / acc[3], acc[2] / acc[3], acc[3] / wsum]
            } else {
                [0.0; 4]
            };
            out.store(x, y, v);
        }
    }
    Ok(out)
}

/// `img` halved until it is no wider than `width` (repeated 2x ERP
/// downsampling, which keeps the mask in alpha): the dense matcher's and
/// the priors' working panoramas.
pub fn to_width(ctx: &GpuContext, img: &Raster, masked: bool, width: u32) -> Result<Raster> {
    let mut r = img.clone();
    while r.width > width && r.width >= 4 {
        r = gpu(ctx, &r, masked)?;
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::PixelFormat;

    #[test]
    fn exact_2x_uses_1331_weights_and_preserves_constants() {
        let mut r = Raster::new(8, 4, PixelFormat::F32 { channels: 1 });
        for y in 0..4 {
            for x in 0..8 {
                r.store(x, y, [0.75, 0.0, 0.0, 0.0]);
            }
        }
        let d = cpu(&r, false).unwrap();
        assert_eq!((d.width, d.height), (4, 2));
        for y in 0..2 {
            for x in 0..4 {
                assert!((d.fetch(x, y)[0] - 0.75).abs() < 1e-6);
            }
        }
        // A bright meridian (columns 3 and 7 = 3 + W/2 meet over the poles,
        // so the taps past the poles see it too): weights 1/8, 3/8, 3/8, 1/8.
        let mut r = Raster::new(8, 4, PixelFormat::F32 { channels: 1 });
        for y in 0..4 {
            r.store(3, y, [8.0, 0.0, 0.0, 0.0]);
            r.store(7, y, [8.0, 0.0, 0.0, 0.0]);
        }
        let d = cpu(&r, false).unwrap();
        assert!((d.fetch(1, 1)[0] - 3.0).abs() < 1e-5, "{}", d.fetch(1, 1)[0]);
        assert!((d.fetch(2, 1)[0] - 1.0).abs() < 1e-5);
        assert!((d.fetch(3, 0)[0] - 3.0).abs() < 1e-5);
        // Only one half of the meridian: the pole taps (1/8 of the weight) miss it.
        for y in 0..4 {
            r.store(7, y, [0.0; 4]);
        }
        assert!((cpu(&r, false).unwrap().fetch(1, 1)[0] - 2.625).abs() < 1e-5);
        assert_eq!(level_size(1026, 513), (514, 257));
    }
}
