//! Image quality: PSNR and SSIM (Wang et al. 2004: 11x11 Gaussian window,
//! sigma 1.5, K1 = 0.01, K2 = 0.03, data range 1, mean over the window
//! positions fully inside the image), optionally restricted to a mask.
//! Colour images are scored per channel (R, G, B) and averaged.

use crate::raster::Raster;
use anyhow::{bail, Result};

/// A single-channel f64 plane.
#[derive(Clone, Debug)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f64>,
}

impl Plane {
    pub fn at(&self, x: usize, y: usize) -> f64 {
        self.data[y * self.width + x]
    }
}

/// The R, G, B planes of a raster, in [0, 1].
pub fn rgb_planes(r: &Raster) -> Vec<Plane> {
    (0..3)
        .map(|c| Plane {
            width: r.width as usize,
            height: r.height as usize,
            data: (0..r.height).flat_map(|y| (0..r.width).map(move |x| (y, x))).map(|(y, x)| r.fetch(x, y)[c] as f64).collect(),
        })
        .collect()
}

fn check(a: &Raster, b: &Raster, mask: Option<&[bool]>) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) {
        bail!("images differ in size: {}x{} and {}x{}", a.width, a.height, b.width, b.height);
    }
    if let Some(m) = mask {
        if m.len() != a.pixel_count() {
            bail!("mask has {} pixels, the images {}", m.len(), a.pixel_count());
        }
    }
    Ok(())
}

/// PSNR in dB over RGB (data range 1); infinite for identical images.
pub fn psnr(a: &Raster, b: &Raster, mask: Option<&[bool]>) -> Result<f64> {
    check(a, b, mask)?;
    let (pa, pb) = (rgb_planes(a), rgb_planes(b));
    let (mut se, mut n) = (0.0, 0usize);
    for i in 0..a.pixel_count() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        for c in 0..3 {
            let d = pa[c].data[i] - pb[c].data[i];
            se += d * d;
        }
        n += 3;
    }
    if n == 0 {
        bail!("the mask keeps no pixels");
    }
    let mse = se / n as f64;
    Ok(if mse == 0.0 { f64::INFINITY } else { -10.0 * mse.log10() })
}

pub const SSIM_WINDOW: usize = 11;
pub const SSIM_SIGMA: f64 = 1.5;

fn gaussian() -> [f64; SSIM_WINDOW] {
    let mut g = [0.0; SSIM_WINDOW];
    let r = (SSIM_WINDOW / 2) as f64;
    for (i, v) in g.iter_mut().enumerate() {
        let x = i as f64 - r;
        *v = (-x * x / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// Separable Gaussian filter, "valid" region: (w - 10) x (h - 10).
fn filter_valid(p: &Plane) -> Plane {
    let g = gaussian();
    let (w, h) = (p.width, p.height);
    let (ow, oh) = (w + 1 - SSIM_WINDOW, h + 1 - SSIM_WINDOW);
    let mut tmp = vec![0.0; ow * h];
    for y in 0..h {
        for x in 0..ow {
            tmp[y * ow + x] = (0..SSIM_WINDOW).map(|k| g[k] * p.data[y * w + x + k]).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..SSIM_WINDOW).map(|k| g[k] * tmp[(y + k) * ow + x]).sum();
        }
    }
    Plane { width: ow, height: oh, data: out }
}

/// The SSIM map of one plane pair, over window centres fully inside.
pub fn ssim_map(a: &Plane, b: &Plane) -> Plane {
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let prod = |f: fn(f64, f64) -> f64| Plane {
        width: a.width,
        height: a.height,
        data: a.data.iter().zip(&b.data).map(|(x, y)| f(*x, *y)).collect(),
    };
    let (ma, mb) = (filter_valid(a), filter_valid(b));
    let (saa, sbb, sab) = (filter_valid(&prod(|x, _| x * x)), filter_valid(&prod(|_, y| y * y)), filter_valid(&prod(|x, y| x * y)));
    let data = (0..ma.data.len())
        .map(|i| {
            let (mx, my) = (ma.data[i], mb.data[i]);
            let vx = saa.data[i] - mx * mx;
            let vy = sbb.data[i] - my * my;
            let cxy = sab.data[i] - mx * my;
            ((2.0 * mx * my + c1) * (2.0 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        })
        .collect();
    Plane { width: ma.width, height: ma.height, data }
}

/// Mean SSIM over RGB. With a mask, only windows centred on kept pixels count.
pub fn ssim(a: &Raster, b: &Raster, mask: Option<&[bool]>) -> Result<f64> {
    check(a, b, mask)?;
    if a.width < SSIM_WINDOW as u32 || a.height < SSIM_WINDOW as u32 {
        bail!("SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels, got {}x{}", a.width, a.height);
    }
    let (pa, pb) = (rgb_planes(a), rgb_planes(b));
    let r = SSIM_WINDOW / 2;
    let mut total = 0.0;
    let mut n = 0usize;
    for c in 0..3 {
        let m = ssim_map(&pa[c], &pb[c]);
        for y in 0..m.height {
            for x in 0..m.width {
                if mask.is_some_and(|k| !k[(y + r) * a.width as usize + x + r]) {
                    continue;
                }
                total += m.at(x, y);
                n += 1;
            }
        }
    }
    if n == 0 {
        bail!("the mask keeps no SSIM window");
    }
    Ok(total / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::PixelFormat;

    /// A deterministic test image, written the same way in the Python check.
    pub fn pattern(w: u32, h: u32, phase: f32) -> Raster {
        let mut r = Raster::new(w, h, PixelFormat::F32 { channels: 3 });
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32, y as f32);
                let v = 0.5 + 0.25 * (0.3 * fx + phase).sin() * (0.2 * fy).cos() + 0.2 * (((x / 4 + y / 4) % 2) as f32 - 0.5);
                r.store(x, y, [v, 0.8 - 0.5 * v, (0.05 * (fx + fy) + phase).sin() * 0.3 + 0.5, 1.0]);
            }
        }
        r
    }

    fn constant(w: u32, h: u32, v: f32) -> Raster {
        let mut r = Raster::new(w, h, PixelFormat::F32 { channels: 3 });
        for y in 0..h {
            for x in 0..w {
                r.store(x, y, [v, v, v, 1.0]);
            }
        }
        r
    }

    #[test]
    fn psnr_of_a_known_offset() {
        let a = constant(20, 10, 0.5);
        let b = constant(20, 10, 0.6);
        assert!((psnr(&a, &b, None).unwrap() - 20.0).abs() < 1e-5, "an offset of 0.1 is 20 dB");
        assert_eq!(psnr(&a, &a, None).unwrap(), f64::INFINITY);
        // The mask restricts the average.
        let mut c = a.clone();
        c.store(0, 0, [1.0, 1.0, 1.0, 1.0]);
        let mut keep = vec![true; 200];
        keep[0] = false;
        assert_eq!(psnr(&a, &c, Some(&keep)).unwrap(), f64::INFINITY);
    }

    #[test]
    fn ssim_of_known_images() {
        let a = pattern(64, 48, 0.0);
        assert!((ssim(&a, &a, None).unwrap() - 1.0).abs() < 1e-12);
        // Constant images: only the luminance term remains.
        let (x, y) = (0.3f64, 0.5f64);
        let want = (2.0 * x * y + 1e-4) / (x * x + y * y + 1e-4);
        let got = ssim(&constant(16, 16, 0.3), &constant(16, 16, 0.5), None).unwrap();
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn ssim_matches_scikit_image_on_a_pattern() {
        // skimage.metrics.structural_similarity(a, b, channel_axis=2, data_range=1,
        // gaussian_weights=True, sigma=1.5, use_sample_covariance=False) on the
        // same `pattern` images, computed with scikit-image 0.26 by tools/ssim_reference.py.
        let a = pattern(64, 48, 0.0);
        let b = pattern(64, 48, 0.7);
        let got = ssim(&a, &b, None).unwrap();
        let reference = SKIMAGE_SSIM_PATTERN;
        assert!((got - reference).abs() < 2e-4, "{got} vs scikit-image {reference}");
        let p = psnr(&a, &b, None).unwrap();
        assert!((p - SKIMAGE_PSNR_PATTERN).abs() < 1e-3, "{p} vs {SKIMAGE_PSNR_PATTERN}");
    }

    const SKIMAGE_SSIM_PATTERN: f64 = 0.88493080;
    const SKIMAGE_PSNR_PATTERN: f64 = 19.92341255;
}
