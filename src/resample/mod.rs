//! Resampling kernels between ERP panoramas, cube faces and pinhole views.
//!
//! Each kernel is one module: the WGSL file of the same name in `wgsl/`, its
//! typed host wrapper, and its CPU reference (`cpu`), side by side.
//! All of them share the conventions of `crate::scene::camera` and the pixel
//! layout of `crate::raster`; `sample` holds the CPU twins of
//! `wgsl/common/{pixel,sample_erp}.wgsl`.

pub mod bench_cases;
pub mod cubemap_to_erp;
pub mod erp_downsample;
pub mod erp_rotate;
pub mod erp_to_cubemap;
pub mod erp_to_perspective;
pub mod lum_quads;
pub mod sample;

use crate::gpu::{self, Constants, GpuBuffer, GpuContext, Kernel, Profiler, Workgroups};
use crate::raster::{PixelFormat, Raster};
use anyhow::{bail, Result};

/// `RasterDesc` in `wgsl/common/pixel.wgsl`. The pixel format is not here:
/// it is a pipeline constant (`pixel_constants`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RasterDesc {
    pub width: u32,
    pub height: u32,
    /// `[first row, rows]` of a source bound a band at a time; `[0, 0]`: whole.
    pub band: [u32; 2],
}

/// A nested struct of some kernels' parameters: its own fields are not compared.
impl crate::gpu::uniform::Leaf for RasterDesc {
    const KIND: Option<naga::ScalarKind> = None;
}

impl RasterDesc {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, band: [0; 2] }
    }
}

/// `src` bound in bindings of at most `limit` bytes: its row bands
/// ([`row_bands`]) with their words, or `[0, 0]` (whole) with all of them
/// when it fits. `what` names the kernel in the error.
pub fn banded<'a>(what: &str, src: &'a Raster, limit: u64) -> Result<Vec<([u32; 2], &'a [u32])>> {
    if src.words.len() as u64 * 4 <= limit {
        return Ok(vec![([0, 0], &src.words[..])]);
    }
    let row_words = src.width as u64 * src.format.words_per_pixel() as u64;
    let max_rows = u32::try_from(limit / (4 * row_words)).unwrap_or(u32::MAX);
    if max_rows < 2 {
        bail!("{what}: two rows of a {}-wide panorama pass the GPU's {limit}-byte binding limit", src.width);
    }
    let words = |b: [u32; 2]| &src.words[(b[0] as u64 * row_words) as usize..((b[0] + b[1]) as u64 * row_words) as usize];
    Ok(row_bands(src.height, max_rows).into_iter().map(|b| (b, words(b))).collect())
}

/// Row bands `[first, rows]` of an image of `height` rows, each at most
/// `max_rows` (>= 2), overlapping by one row, as `erp_band_owns` in
/// wgsl/common/sample_erp.wgsl expects.
pub fn row_bands(height: u32, max_rows: u32) -> Vec<[u32; 2]> {
    let max_rows = max_rows.max(2);
    let mut out = Vec::new();
    let mut start = 0;
    loop {
        let n = max_rows.min(height - start);
        out.push([start, n]);
        if start + n >= height {
            return out;
        }
        start += n - 1;
    }
}

/// The `PIXEL_FORMAT` and `PIXEL_CHANNELS` overrides of `wgsl/common/pixel.wgsl`.
pub fn pixel_constants(format: PixelFormat) -> Constants {
    Constants::new(&[("PIXEL_FORMAT", format.code() as f64), ("PIXEL_CHANNELS", format.channels() as f64)])
}

/// Tile kernels run one `TILE x TILE` workgroup per output tile; `TILE` in
/// `wgsl/common/dispatch.wgsl` must agree (the registry checks the shader).
pub const TILE: u32 = 16;

/// Tiles covering `w x h` per layer: `(tiles_x, tiles_per_layer)`.
pub fn tiles(w: u32, h: u32) -> (u32, u32) {
    let tx = w.div_ceil(TILE);
    (tx, tx * h.div_ceil(TILE))
}

/// Masked sampling treats channel 3 as validity, so it needs four channels.
pub fn check_masked(src: &Raster, masked: bool) -> Result<()> {
    if masked && src.format.channels() != 4 {
        bail!("masked resampling needs 4 channels (alpha is the mask), got {}", src.format);
    }
    Ok(())
}

/// One image-to-image dispatch, uploaded and ready to encode (repeatedly, for benchmarks).
pub struct ImageJob<K: Kernel> {
    pub params: K::Params,
    pub src: GpuBuffer,
    pub dst: GpuBuffer,
    pub groups: Workgroups,
    pub constants: Constants,
    pub dst_width: u32,
    pub dst_height: u32,
    pub format: PixelFormat,
}

impl<K: Kernel> ImageJob<K> {
    /// `layers` stacked `dst_width x dst_height` outputs, in `src`'s format.
    pub fn new(ctx: &GpuContext, params: K::Params, src: &Raster, dst_width: u32, dst_height: u32, layers: u32) -> Result<Self> {
        let name = K::SPEC.name;
        let src_buf = gpu::upload_words(ctx, name, &src.words)?;
        let words = dst_width as u64 * dst_height as u64 * layers as u64 * src.format.words_per_pixel() as u64;
        let dst = gpu::buffer::storage_zeroed(ctx, name, words * 4)?;
        let (_, per_layer) = tiles(dst_width, dst_height);
        Ok(Self {
            params,
            src: src_buf,
            dst,
            groups: Workgroups(per_layer as u64 * layers as u64),
            constants: pixel_constants(src.format),
            dst_width,
            dst_height: dst_height * layers,
            format: src.format,
        })
    }

    pub fn encode(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, profiler: Option<&mut Profiler>) -> Result<()> {
        ctx.dispatch_with::<K>(enc, &self.constants, &self.params, &[&self.src, &self.dst], self.groups, profiler)?;
        Ok(())
    }

    pub fn read(&self, ctx: &GpuContext) -> Result<Raster> {
        let words = gpu::readback_words(ctx, &self.dst)?;
        Ok(Raster { width: self.dst_width, height: self.dst_height, format: self.format, words })
    }

    /// Encode, submit, wait and read back.
    pub fn run(&self, ctx: &GpuContext) -> Result<Raster> {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode(ctx, &mut enc, None)?;
        ctx.submit_checked(K::SPEC.name, enc)?;
        self.read(ctx)
    }
}

/// Split `size x 6*size` stacked faces into six rasters.
pub fn split_faces(stacked: &Raster) -> Vec<Raster> {
    let s = stacked.width;
    let per = (s * s * stacked.format.words_per_pixel()) as usize;
    stacked.words.chunks(per).map(|w| Raster { width: s, height: s, format: stacked.format, words: w.to_vec() }).collect()
}

/// Stack six `size x size` faces into one raster (the inverse of `split_faces`).
pub fn stack_faces(faces: &[Raster]) -> Result<Raster> {
    if faces.len() != 6 {
        bail!("a cubemap has 6 faces, got {}", faces.len());
    }
    let (s, format) = (faces[0].width, faces[0].format);
    if faces.iter().any(|f| f.width != s || f.height != s || f.format != format) {
        bail!("cube faces must all be square, of one size and one pixel format");
    }
    Ok(Raster { width: s, height: 6 * s, format, words: faces.iter().flat_map(|f| f.words.iter().copied()).collect() })
}

#[cfg(test)]
mod tests {
    use super::row_bands;

    /// The host's side of `erp_band_owns`: every upper tap row has one
    /// owning band, which also holds the row below it.
    #[test]
    fn row_bands_own_every_row_once_and_hold_its_neighbour() {
        for height in 1..40u32 {
            for max_rows in 2..9u32 {
                let bands = row_bands(height, max_rows);
                assert_eq!(bands[0][0], 0);
                assert!(bands.iter().all(|b| b[1] <= max_rows && b[1] >= 1));
                for r0 in 0..height {
                    let owners: Vec<&[u32; 2]> = bands
                        .iter()
                        .filter(|b| {
                            let end = b[0] + b[1];
                            let owned_end = if end >= height { end } else { end - 1 };
                            r0 >= b[0] && r0 < owned_end
                        })
                        .collect();
                    assert_eq!(owners.len(), 1, "row {r0} of {height} in bands of {max_rows}: {bands:?}");
                    let r1 = (r0 + 1).min(height - 1);
                    assert!(r1 < owners[0][0] + owners[0][1], "row {r1} is not in {:?}", owners[0]);
                }
            }
        }
    }
}
