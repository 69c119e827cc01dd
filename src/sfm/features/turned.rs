//! Features on cube faces turned about the panorama's vertical axis.
//!
//! The cube faces of two panoramas look along the same directions only when
//! their relative yaw is a multiple of 90 degrees. Otherwise a wall that one
//! panorama sees head-on in a face, the other sees obliquely, and on a wide
//! pair that slant, added to the baseline's, is what descriptors do not
//! survive. Turning one panorama's faces by the relative yaw (modulo 90)
//! brings the two cubes into line; the relative yaw is unknown, so each
//! panorama is described at `TURNS` yaws a quarter of a right angle apart,
//! and a pair matches one panorama's unturned set against each of the
//! other's turned sets (the best is within 11.25 degrees of alignment).
//!
//! A yaw turn of an ERP image is a shift of its columns, exact and
//! resampling-free when the shift is a whole number of pixels; the features
//! of the shifted image are then turned back into the panorama's frame.

use super::{extract_gpu, FeatureOptions, Features};
use crate::gpu::GpuContext;
use crate::raster::Raster;
use anyhow::Result;
use glam::{DMat3, DVec3};

/// Yaws described per panorama: `k / (4 * TURNS)` of a full turn, `k < TURNS`.
pub const TURNS: u32 = 4;

/// Columns that turn a `width`-wide panorama by the `k`-th yaw.
pub fn shift_of(width: u32, k: u32) -> u32 {
    ((width as u64 * k as u64) / (4 * TURNS as u64)) as u32
}

/// `erp` turned by `shift` columns: column `c` of the result is column
/// `c + shift` (modulo the width) of `erp`.
pub fn turn_columns(erp: &Raster, shift: u32) -> Raster {
    if erp.width == 0 {
        return erp.clone();
    }
    let wpp = erp.format.words_per_pixel() as usize;
    let (w, s) = (erp.width as usize, (shift % erp.width) as usize);
    let mut out = erp.clone();
    for (dst, src) in out.words.chunks_exact_mut(w * wpp).zip(erp.words.chunks_exact(w * wpp)) {
        dst[..(w - s) * wpp].copy_from_slice(&src[s * wpp..]);
        dst[(w - s) * wpp..].copy_from_slice(&src[..s * wpp]);
    }
    out
}

/// Features found on a panorama turned by `shift` columns, back in the
/// panorama's own pixels and bearings. `face` and `angle` stay those of the
/// turned cube (matching reads neither).
pub fn unturn(mut f: Features, shift: u32) -> Features {
    let w = f.width as f32;
    let turn = DMat3::from_rotation_y(std::f64::consts::TAU * shift as f64 / f.width as f64);
    for k in &mut f.features {
        k.x = (k.x + shift as f32).rem_euclid(w);
        let b = turn * DVec3::from(k.bearing.map(f64::from));
        k.bearing = b.normalize().as_vec3().to_array();
    }
    f
}

/// `extract_gpu` of `erp` turned by `shift` columns, in the panorama's frame.
pub fn extract_turned_gpu(ctx: &GpuContext, erp: &Raster, masked: bool, o: &FeatureOptions, shift: u32) -> Result<Features> {
    let turned = if shift == 0 { None } else { Some(turn_columns(erp, shift)) };
    Ok(unturn(extract_gpu(ctx, turned.as_ref().unwrap_or(erp), masked, o)?, shift))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::PixelFormat;
    use crate::scene::camera::Erp;

    #[test]
    fn a_turn_by_whole_columns_moves_every_pixel_and_back() {
        let mut r = Raster::new(16, 8, PixelFormat::Rgba8);
        for (k, w) in r.words.iter_mut().enumerate() {
            *w = k as u32;
        }
        let t = turn_columns(&r, 5);
        assert_eq!(t.words[0], r.words[5]);
        assert_eq!(t.words[16 + 11], r.words[16]);
        assert_eq!(turn_columns(&t, 11).words, r.words);
        assert_eq!(turn_columns(&r, 16).words, r.words);
    }

    #[test]
    fn an_unturned_feature_keeps_its_pixel_and_bearing_consistent() {
        let erp = Erp::new(64, 32);
        let (x, y) = (60.25, 9.5);
        let b = erp.pixel_to_bearing(x, y).as_vec3().to_array();
        let f = Features {
            width: 64,
            height: 32,
            features: vec![super::super::Feature {
                x: x as f32,
                y: y as f32,
                bearing: b,
                scale: 1.0,
                angle: 0.0,
                face: 0,
                octave: 0,
                response: 1.0,
            }],
            ..Default::default()
        };
        let u = unturn(f, 12).features[0];
        // Column 60.25 of the turned image is column 72.25 = 8.25 of the panorama.
        assert!((u.x - 8.25).abs() < 1e-4, "{}", u.x);
        let want = erp.pixel_to_bearing(u.x as f64, u.y as f64);
        assert!(DVec3::from(u.bearing.map(f64::from)).angle_between(want) < 1e-5);
    }

    /// A quarter turn maps the cube's side faces onto each other exactly, so
    /// the turned extraction finds the panorama's own features again.
    #[test]
    fn a_quarter_turn_finds_the_same_features() {
        let (w, h) = (256u32, 128u32);
        let mut r = Raster::new(w, h, PixelFormat::Rgba8);
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let blobs: Vec<(f64, f64, f64)> =
            (0..60).map(|_| (rng.random::<f64>() * w as f64, 20.0 + rng.random::<f64>() * 88.0, 1.5 + 3.0 * rng.random::<f64>())).collect();
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.2;
                for &(bx, by, s) in &blobs {
                    let dx = (x as f64 + 0.5 - bx).abs().min(w as f64 - (x as f64 + 0.5 - bx).abs());
                    v += 0.7 * (-(dx * dx + (y as f64 + 0.5 - by).powi(2)) / (2.0 * s * s)).exp();
                }
                let g = (v.min(1.0) * 255.0) as u32;
                r.words[(y * w + x) as usize] = 0xff00_0000 | g << 16 | g << 8 | g;
            }
        }
        let o = FeatureOptions { orientation: super::super::describe::Orientation::Upright, ..Default::default() };
        let plain = super::super::extract_cpu(&r, false, &o).unwrap();
        let turned = unturn(super::super::extract_cpu(&turn_columns(&r, w / 4), false, &o).unwrap(), w / 4);
        assert!(plain.features.len() > 20, "{} features", plain.features.len());
        let near = |f: &super::super::Feature| {
            plain.features.iter().any(|p| DVec3::from(p.bearing.map(f64::from)).angle_between(DVec3::from(f.bearing.map(f64::from))) < 2e-3)
        };
        let found = turned.features.iter().filter(|f| near(f)).count();
        assert!(found as f64 >= 0.95 * turned.features.len() as f64, "{found} of {} found again", turned.features.len());
        let n = (plain.features.len() as f64, turned.features.len() as f64);
        assert!((n.0 - n.1).abs() <= 0.05 * n.0, "{n:?}");
    }

    #[test]
    fn the_yaws_are_a_quarter_of_a_right_angle_apart() {
        assert_eq!((0..TURNS).map(|k| shift_of(1024, k)).collect::<Vec<_>>(), vec![0, 64, 128, 192]);
        assert_eq!(shift_of(1000, 1), 62);
    }
}
