//! SIFT-style features on cube faces, mapped back to the panorama.
//!
//! Each panorama becomes six pinhole views with the cube faces' focal length
//! but a wider field (a margin on every side; `erp_to_cubemap` with a margin), so that keypoints near a
//! face's edge have their whole support in one image. A keypoint is kept
//! only by the face that owns its direction (the cube face it falls on),
//! which removes the duplicates of the overlaps exactly. Masks (alpha 0)
//! are blurred into a validity map, so features never sit on mask borders.
//!
//! Kernels: `planes` (grey, Gaussian blur, downsampling), `detect` (DoG
//! extrema), `describe` (orientation and RootSIFT).

pub mod describe;
pub mod detect;
pub mod planes;
pub mod turned;

use crate::gpu::GpuContext;
use crate::raster::{PixelFormat, Raster};
use crate::resample::erp_to_cubemap;
use crate::scene::camera::{CubeFace, Erp, Pinhole};
use crate::sfm::matching::Descriptors;
use anyhow::{bail, Result};
use describe::NO_ANGLE;
use detect::{DetectOptions, Keypoint};
use planes::{GpuPlanes, Planes};

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Feature {
    /// Continuous ERP pixel coordinates (DESIGN.md convention).
    pub x: f32,
    pub y: f32,
    /// Unit bearing in the panorama's camera frame.
    pub bearing: [f32; 3],
    /// Scale in ERP pixels (approximate away from the face centre).
    pub scale: f32,
    /// Orientation in the face image, radians.
    pub angle: f32,
    pub face: u8,
    pub octave: u8,
    pub response: f32,
}

#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Features {
    pub width: u32,
    pub height: u32,
    pub features: Vec<Feature>,
    pub descriptors: Descriptors,
}

#[derive(Clone, Copy, Debug)]
pub struct FeatureOptions {
    /// Cube face size in pixels [default: ERP width / pi, the panorama's own
    /// resolution at the face centre].
    pub face_size: Option<u32>,
    /// Extra field on each side of a face, as a fraction of the face size.
    pub margin: f32,
    pub detect: DetectOptions,
    /// Stop when an octave's face would be smaller than this.
    pub min_octave_size: u32,
    /// Start one octave finer (faces rendered at twice the size), as SIFT
    /// does by doubling the image: most small, repeatable features live there.
    pub upsample: bool,
    pub orientation: describe::Orientation,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self {
            face_size: None,
            margin: 0.125,
            detect: DetectOptions::default(),
            min_octave_size: 24,
            upsample: false,
            orientation: describe::Orientation::Dominant,
        }
    }
}

/// The face views' geometry as rendered: face size, margin and view camera
/// (doubled when upsampling).
fn views(erp: &Raster, o: &FeatureOptions) -> Result<(u32, u32, Pinhole)> {
    if erp.format != PixelFormat::Rgba8 {
        bail!("features: panoramas must be RGBA8, got {}", erp.format);
    }
    if erp.width < 16 || erp.width != 2 * erp.height {
        bail!("features: a {}x{} image is not a 2:1 panorama of at least 16x8", erp.width, erp.height);
    }
    let s = o.face_size.unwrap_or((erp.width as f32 / std::f32::consts::PI).round() as u32).max(8);
    let m = (s as f32 * o.margin).round() as u32;
    let (s, m) = if o.upsample { (2 * s, 2 * m) } else { (s, m) };
    let v = s + 2 * m;
    let h = 0.5 * s as f64;
    Ok((s, m, Pinhole { width: v, height: v, fx: h, fy: h, cx: 0.5 * v as f64, cy: 0.5 * v as f64 }))
}

/// Blur from the views' own blur (0.5 px, or 1 px when upsampled) to sigma0.
fn initial_blur(o: &FeatureOptions) -> f32 {
    let own: f32 = if o.upsample { 1.0 } else { 0.5 };
    (o.detect.sigma0.powi(2) - own * own).sqrt()
}

fn octaves(view: u32, o: &FeatureOptions) -> u32 {
    let mut n = 0;
    let mut size = view;
    while size >= o.min_octave_size.max(8) && n < 8 {
        n += 1;
        size = size.div_ceil(2);
    }
    n.max(1)
}

/// Keypoints of face views, with their two orientations and descriptors, to panorama features.
fn to_panorama(erp: &Raster, s: u32, m: u32, found: Vec<(Keypoint, describe::Described)>) -> Features {
    let e = Erp::new(erp.width, erp.height);
    let mut out = Features { width: erp.width, height: erp.height, ..Default::default() };
    for (k, d) in found {
        let scale = (1u32 << k.octave) as f32;
        let (xf, yf) = (k.x * scale + 0.5 - m as f32, k.y * scale + 0.5 - m as f32);
        let face = CubeFace::from_index(k.layer as usize);
        let dir = face.pixel_to_dir(s, xf as f64, yf as f64);
        if CubeFace::from_dir(s, dir).0 != face {
            continue;
        }
        let (x, y) = e.bearing_to_pixel(dir);
        let b = dir.normalize().as_vec3().to_array();
        for slot in 0..2 {
            let angle = d.angles[slot];
            if angle == NO_ANGLE {
                continue;
            }
            out.features.push(Feature {
                x: x as f32,
                y: y as f32,
                bearing: b,
                // Render pixels to ERP pixels at the face centre: (W / 2 pi) / (s / 2).
                scale: k.sigma * scale * erp.width as f32 / (std::f32::consts::PI * s as f32),
                angle,
                face: k.layer as u8,
                octave: k.octave as u8,
                response: k.response,
            });
            out.descriptors.bytes.extend_from_slice(&d.descriptors[slot * 128..(slot + 1) * 128]);
        }
    }
    out
}

/// Split a per-level `Described` into one entry per keypoint.
fn per_keypoint(kps: Vec<Keypoint>, d: describe::Described) -> Vec<(Keypoint, describe::Described)> {
    kps.into_iter()
        .enumerate()
        .map(|(i, k)| {
            (
                k,
                describe::Described {
                    angles: d.angles[2 * i..2 * i + 2].to_vec(),
                    descriptors: d.descriptors[256 * i..256 * (i + 1)].to_vec(),
                },
            )
        })
        .collect()
}

fn opaque(erp: &Raster) -> bool {
    erp.words.iter().all(|w| w >> 24 == 0xff)
}

/// Features of a panorama (alpha is the mask when `masked`), on the GPU.
pub fn extract_gpu(ctx: &GpuContext, erp: &Raster, masked: bool, o: &FeatureOptions) -> Result<Features> {
    let (s, m, cam) = views(erp, o)?;
    let views_span = crate::timing::span("features.views");
    // All six widened faces in one dispatch, kept on the GPU.
    let faces = erp_to_cubemap::job_with_margin(ctx, erp, s, m, masked)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    faces.encode(ctx, &mut enc, None)?;
    let (gray, valid) = planes::gray_gpu(ctx, &mut enc, &faces.dst, cam.width, cam.height, 6)?;
    let tmp = GpuPlanes::zeroed(ctx, cam.width, cam.height, 6)?;
    let mut level0 = planes::blur_gpu_via(ctx, &mut enc, &gray, &tmp, initial_blur(o))?;
    // An opaque, unmasked panorama is valid everywhere, blurred or not
    // (the blurred ones stay within rounding of one, far above VALID_MIN).
    let mut valid_o = if masked || !opaque(erp) { planes::blur_gpu_via(ctx, &mut enc, &valid, &tmp, 2.0)? } else { valid };
    ctx.submit_checked("feature views", enc)?;
    drop(views_span);
    let mut found = vec![];
    for oct in 0..octaves(cam.width, o) {
        let levels = crate::timing::time("features.blur", || detect::octave_gpu(ctx, level0, &o.detect))?;
        for lv in 1..=o.detect.scales as usize {
            let detect_span = crate::timing::span("features.detect");
            let kps = detect::detect_gpu(
                ctx,
                [&levels[lv - 1], &levels[lv], &levels[lv + 1], &levels[lv + 2]],
                &valid_o,
                oct,
                lv as u32,
                &o.detect,
            )?;
            drop(detect_span);
            let d = crate::timing::time("features.describe", || describe::describe_gpu(ctx, &levels[lv], &kps, o.orientation))?;
            found.extend(per_keypoint(kps, d));
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        level0 = planes::downsample2_gpu(ctx, &mut enc, &levels[o.detect.scales as usize])?;
        valid_o = planes::downsample2_gpu(ctx, &mut enc, &valid_o)?;
        ctx.submit_checked("next octave", enc)?;
    }
    Ok(to_panorama(erp, s, m, found))
}

/// CPU reference of `extract_gpu` (single-threaded; slow on large panoramas).
pub fn extract_cpu(erp: &Raster, masked: bool, o: &FeatureOptions) -> Result<Features> {
    let (s, m, cam) = views(erp, o)?;
    let faces = erp_to_cubemap::cpu_with_margin(erp, s, m, masked)?;
    let (gray, valid) = planes::gray_cpu(&faces.words, cam.width, cam.height, 6);
    let mut level0: Planes = planes::blur_cpu(&gray, initial_blur(o))?;
    let mut valid_o = planes::blur_cpu(&valid, 2.0)?;
    let mut found = vec![];
    for oct in 0..octaves(cam.width, o) {
        let levels = detect::octave_cpu(level0, &o.detect)?;
        for lv in 1..=o.detect.scales as usize {
            let kps =
                detect::detect_cpu([&levels[lv - 1], &levels[lv], &levels[lv + 1], &levels[lv + 2]], &valid_o, oct, lv as u32, &o.detect);
            let d = describe::describe_cpu(&levels[lv], &kps, o.orientation);
            found.extend(per_keypoint(kps, d));
        }
        level0 = planes::downsample2_cpu(&levels[o.detect.scales as usize]);
        valid_o = planes::downsample2_cpu(&valid_o);
    }
    Ok(to_panorama(erp, s, m, found))
}
