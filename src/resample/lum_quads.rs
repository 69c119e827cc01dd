//! `wgsl/lum_quads.wgsl`: the luminance quads the patch matchers sample
//! (`wgsl/common/lum_erp.wgsl`): per bilinear footprint of an RGBA8 ERP
//! panorama, the luminance and alpha of its four texels at 16 bits, so a
//! bilinear sample is one fetch. With the CPU twin of one quad's entries
//! (`lum_texel`), which the CPU references of the matchers sample through.

use crate::gpu::{self, Access, GpuBuffer, GpuContext, GpuTexture, Kernel, KernelSpec, Workgroups};
use crate::raster::Raster;
use crate::scene::camera::Erp;
use anyhow::{ensure, Result};
use glam::DVec3;

/// Rec. 601 luma weights (`LUMA` in the kernel).
pub const LUMA: [f64; 3] = [0.299, 0.587, 0.114];

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        pub height: u32,
        pub images: u32,
        /// Quads from one row to the next in the output (`gpu::buffer::texture_row_pitch`).
        pub pitch: u32,
    }
}

pub struct LumQuads;
impl Kernel for LumQuads {
    const SPEC: KernelSpec = KernelSpec {
        name: "lum_quads",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["src", "quads"],
    };
    type Params = Params;
}

/// Quads per panorama: rows -1..h-1 of footprints.
pub fn quads_per_image(width: u32, height: u32) -> u64 {
    width as u64 * (height as u64 + 1)
}

/// The most `width` x `height` panoramas one `upload` takes on this GPU:
/// its texture layers, and the buffers the quads are built in (the
/// panoramas' words and the quads, each one storage binding).
pub fn max_images(ctx: &GpuContext, width: u32, height: u32) -> u32 {
    let quad_bytes = (height as u64 + 1) * gpu::buffer::texture_row_pitch(width) as u64 * 16;
    let word_bytes = width as u64 * height as u64 * 4;
    let binding = ctx.max_binding_size().min(ctx.limits.max_buffer_size);
    let by_buffers = binding / quad_bytes.max(word_bytes).max(1);
    (by_buffers.min(ctx.limits.max_texture_array_layers as u64)) as u32
}

/// The quads of `words`: RGBA8 panoramas of `width` x `height`, one after
/// another, as a texture for kernels importing `lum_erp`, one layer per panorama.
pub fn upload(ctx: &GpuContext, words: &[u32], width: u32, height: u32) -> Result<GpuTexture> {
    let (buf, images) = quads(ctx, words, width, height)?;
    Ok(gpu::buffer::texture_from_buffer(ctx, "luminance quads", &buf, width, height + 1, images)?)
}

/// The quads of `words` in a storage buffer, `height + 1` rows of
/// `gpu::buffer::texture_row_pitch(width)` quads per panorama, and the
/// number of panoramas.
pub fn quads(ctx: &GpuContext, words: &[u32], width: u32, height: u32) -> Result<(GpuBuffer, u32)> {
    let texels = width as usize * height as usize;
    ensure!(
        texels > 0 && !words.is_empty() && words.len().is_multiple_of(texels),
        "luminance quads: {} words are not whole {width}x{height} panoramas",
        words.len()
    );
    let images = (words.len() / texels) as u32;
    let (side, layers) = (ctx.limits.max_texture_dimension_2d, ctx.limits.max_texture_array_layers);
    ensure!(
        width <= side && height < side,
        "luminance quads: {width}x{height} panoramas are larger than this GPU's textures ({side} texels a side); use a smaller working width"
    );
    ensure!(images <= layers, "luminance quads: {images} panoramas at once, and this GPU's textures hold {layers}; use fewer at a time");
    let src = gpu::buffer::upload_words(ctx, "rgba8 panoramas", words)?;
    let pitch = gpu::buffer::texture_row_pitch(width);
    let n = images as u64 * quads_per_image(width, height);
    let out = gpu::buffer::storage_zeroed(ctx, "luminance quads", n / width as u64 * pitch as u64 * 16)?;
    ctx.run::<LumQuads>(&Params { width, height, images, pitch }, &[&src, &out], Workgroups::for_items(n, 64))?;
    Ok((out, images))
}

/// The 16-bit unorm code of `x`, as `pack2x16unorm` rounds it (to nearest;
/// luminance never falls on a half, alpha is a multiple of 257).
fn unorm16(x: f64) -> u32 {
    (x.clamp(0.0, 1.0) * 65535.0 + 0.5) as u32
}

/// Luminance and alpha of texel (c, r) of `img`, through the sphere's
/// topology (`erp_texel_index`), at the 16 bits a quad stores them in.
pub fn lum_texel(img: &Raster, c: i64, r: i64) -> (f64, f64) {
    let (cc, rr) = super::sample::erp_wrap(img.width, img.height, c, r);
    let w = img.width as i64;
    // Multiplications by reciprocals: this is the inner loop of every
    // matcher's CPU reference, and divisions doubled its time.
    let p = img.words[(rr * w + cc) as usize].to_le_bytes().map(|b| b as f64 * (1.0 / 255.0));
    let lum = p[0] * LUMA[0] + p[1] * LUMA[1] + p[2] * LUMA[2];
    (unorm16(lum) as f64 * (1.0 / 65535.0), unorm16(p[3]) as f64 * (1.0 / 65535.0))
}

/// CPU reference of the kernel for one panorama.
pub fn cpu(img: &Raster) -> Vec<[u32; 4]> {
    let (w, h) = (img.width as i64, img.height as i64);
    let pack = |a: f64, b: f64| unorm16(a) | (unorm16(b) << 16);
    (-1..h)
        .flat_map(|r| (0..w).map(move |c| (c, r)))
        .map(|(c, r)| {
            let (a, b, d, e) = (lum_texel(img, c, r), lum_texel(img, c + 1, r), lum_texel(img, c, r + 1), lum_texel(img, c + 1, r + 1));
            [pack(a.0, b.0), pack(d.0, e.0), pack(a.1, b.1), pack(d.1, e.1)]
        })
        .collect()
}

/// Bilinear luminance and coverage of `img` in direction `d` (twin of `wgsl/common/lum_erp.wgsl`), through the 16-bit quads that `lum_texel` gives.
pub fn sample_lum(img: &Raster, erp: &Erp, d: DVec3) -> (f64, f64) {
    let (x, y) = erp.bearing_to_pixel(d);
    let (x, y) = (x - 0.5, y - 0.5);
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let (c, r) = (fx as i64, fy as i64);
    let lerp = |a: (f64, f64), b: (f64, f64), t: f64| (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
    let top = lerp(lum_texel(img, c, r), lum_texel(img, c + 1, r), tx);
    let bot = lerp(lum_texel(img, c, r + 1), lum_texel(img, c + 1, r + 1), tx);
    lerp(top, bot, ty)
}
