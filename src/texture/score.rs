//! `wgsl/face_view_score.wgsl`: the view selection's data term, the
//! solid-angle-weighted Sobel gradient magnitude over the pixels of a
//! panorama that see each face (TexRecon's GMI), in fixed point. `cpu` is
//! the reference; sums agree with it to a unit per pixel (the shader's
//! `sqrt` and `cos` may round differently).

use super::raster::{Fragment, GpuMesh, Lens};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::raster::{PixelFormat, Raster};
use crate::resample::{sample::erp_wrap, tiles, TILE};
use crate::scene::camera::Pose;
use anyhow::{bail, Result};

/// Fixed-point units per unit of gradient magnitude times steradian-ish weight.
pub const SCORE_SCALE: f32 = 1024.0;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        /// The whole panorama's.
        pub height: u32,
        pub masked: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        /// The band of rows the fragments are (all of them, unbanded).
        pub first: u32,
        pub rows: u32,
        /// The first row of the panorama uploaded.
        pub src_first: u32,
    }
}

pub struct FaceViewScore;

impl Kernel for FaceViewScore {
    const SPEC: KernelSpec = KernelSpec {
        name: "face_view_score",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["frags", "src", "scores"],
    };
    type Params = Params;
}

/// Fragments for the whole panorama.
fn check(frags: &[Fragment], image: &Raster, n_faces: usize) -> Result<()> {
    if check_rows(frags, image, 0, n_faces)? != image.height {
        bail!("face_view_score: {} fragments for a {}x{} panorama", frags.len(), image.width, image.height);
    }
    Ok(())
}

/// Fragments for whole rows from row `first` of the panorama: how many rows.
fn check_rows(frags: &[Fragment], image: &Raster, first: u32, n_faces: usize) -> Result<u32> {
    let (w, h) = (image.width, image.height);
    if image.format != PixelFormat::Rgba8 || w != 2 * h {
        bail!("face_view_score: needs a 2:1 RGBA8 panorama, got {w}x{h} {}", image.format);
    }
    let rows = (frags.len() / w.max(1) as usize) as u32;
    if frags.len() != (rows * w) as usize || first + rows > h {
        bail!("face_view_score: {} fragments are not whole rows from row {first} of a {w}x{h} panorama", frags.len());
    }
    if let Some(f) = frags.iter().find(|f| f.hit() && f.face as usize >= n_faces) {
        bail!("face_view_score: a pixel sees face {} of {n_faces}", f.face);
    }
    Ok(rows)
}

/// CPU reference: the fixed-point score of every face in this view.
pub fn cpu(frags: &[Fragment], image: &Raster, masked: bool, n_faces: usize) -> Result<Vec<u32>> {
    check(frags, image, n_faces)?;
    let (w, h) = (image.width, image.height);
    let lum = |c: i64, r: i64| {
        let (c, r) = erp_wrap(w, h, c, r);
        let p = image.words[(r as u32 * w + c as u32) as usize];
        77 * (p & 0xff) as i32 + 150 * ((p >> 8) & 0xff) as i32 + 29 * ((p >> 16) & 0xff) as i32
    };
    let mut scores = vec![0u32; n_faces];
    for (i, f) in frags.iter().enumerate() {
        if !f.hit() || (masked && (image.words[i] >> 24) < 128) {
            continue;
        }
        let (c, r) = ((i as u32 % w) as i64, (i as u32 / w) as i64);
        let gx = (lum(c + 1, r - 1) + 2 * lum(c + 1, r) + lum(c + 1, r + 1)) - (lum(c - 1, r - 1) + 2 * lum(c - 1, r) + lum(c - 1, r + 1));
        let gy = (lum(c - 1, r + 1) + 2 * lum(c, r + 1) + lum(c + 1, r + 1)) - (lum(c - 1, r - 1) + 2 * lum(c, r - 1) + lum(c + 1, r - 1));
        let (gx, gy) = (gx as f32 / (4.0 * 65280.0), gy as f32 / (4.0 * 65280.0));
        let mag = (gx * gx + gy * gy).sqrt();
        let phi = std::f32::consts::PI * (r as f32 + 0.5) / h as f32 - std::f32::consts::FRAC_PI_2;
        scores[f.face as usize] += (mag * phi.cos() * SCORE_SCALE + 0.5) as u32;
    }
    Ok(scores)
}

/// Record one panorama's scores, added into `scores` (`n_faces` u32).
#[allow(clippy::too_many_arguments)]
pub fn encode(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    image: &Raster,
    masked: bool,
    frags: &wgpu::Buffer,
    pixels: &wgpu::Buffer,
    scores: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    encode_rows(ctx, enc, image, masked, (0, image.height), 0, frags, pixels, scores, prof)
}

/// `encode` for the fragments of rows `first .. first + rows` of `image`,
/// `pixels` holding its rows from `src_first` on.
#[allow(clippy::too_many_arguments)]
fn encode_rows(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    image: &Raster,
    masked: bool,
    (first, rows): (u32, u32),
    src_first: u32,
    frags: &wgpu::Buffer,
    pixels: &wgpu::Buffer,
    scores: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let (tiles_x, tiles_per_layer) = tiles(image.width, rows);
    let p = Params { width: image.width, height: image.height, masked: masked as u32, tiles_x, tiles_per_layer, first, rows, src_first };
    ctx.dispatch::<FaceViewScore>(enc, &p, &[frags, pixels, scores], Workgroups(tiles_per_layer as u64), prof)?;
    Ok(())
}

/// One panorama's scores, with upload and readback.
pub fn gpu(ctx: &GpuContext, frags: &[Fragment], image: &Raster, masked: bool, n_faces: usize) -> Result<Vec<u32>> {
    check(frags, image, n_faces)?;
    let mut scores = vec![0u32; n_faces];
    dispatch_rows(ctx, &mut scores, frags, image, (0, image.height), masked)?;
    Ok(scores)
}

/// Adds to `scores` those of the fragments `frags` of rows `first ..` of
/// `image` (a band of a panorama too large to bind whole: the bands' sums
/// add up to the whole's exactly). Uploads the band's rows and the row on
/// each side its Sobel taps read.
pub fn add_rows(ctx: &GpuContext, scores: &mut [u32], frags: &[Fragment], image: &Raster, first: u32, masked: bool) -> Result<()> {
    let rows = check_rows(frags, image, first, scores.len())?;
    dispatch_rows(ctx, scores, frags, image, (first, rows), masked)
}

/// `add_rows` on checked fragments.
fn dispatch_rows(
    ctx: &GpuContext,
    scores: &mut [u32],
    frags: &[Fragment],
    image: &Raster,
    (first, rows): (u32, u32),
    masked: bool,
) -> Result<()> {
    if rows == 0 {
        return Ok(());
    }
    let (w, h, n_faces) = (image.width, image.height, scores.len());
    let (src_first, src_end) = (first.saturating_sub(1), (first + rows + 1).min(h));
    let fb = gpu::buffer::upload_array(ctx, "score fragments", frags)?;
    let pix = gpu::upload_words(ctx, "score panorama", &image.words[(src_first * w) as usize..(src_end * w) as usize])?;
    let out = gpu::buffer::storage_zeroed(ctx, "face scores", n_faces as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_rows(ctx, &mut enc, image, masked, (first, rows), src_first, &fb, &pix, &out, None)?;
    ctx.submit_checked("face_view_score", enc)?;
    let band: Vec<u32> = gpu::buffer::readback_array(ctx, &out)?;
    scores.iter_mut().zip(band).for_each(|(s, b)| *s = s.wrapping_add(b));
    Ok(())
}

/// A panorama's scores from the pose it was taken at: the mesh rasterised
/// into it and scored, in bands of rows when its fragments (16 bytes a
/// pixel) would pass `limit` bytes (the GPU's binding limit; smaller in
/// tests). Equal to the unbanded scores exactly.
pub fn view_scores(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    pose: &Pose,
    image: &Raster,
    masked: bool,
    n_faces: usize,
    limit: u64,
) -> Result<Vec<u32>> {
    let mut scores = vec![0u32; n_faces];
    let whole = Lens::Erp { width: image.width };
    for (first, band) in whole.row_bands(std::mem::size_of::<Fragment>() as u64, limit)? {
        let frags = mesh.rasterize(ctx, pose, &band)?.frags;
        add_rows(ctx, &mut scores, &frags, image, first, masked)?;
    }
    Ok(scores)
}
