//! CPU twins of `wgsl/common/pixel.wgsl` (`blend4`) and
//! `wgsl/common/sample_erp.wgsl`. Coordinates arrive in f64 from
//! `crate::scene::camera`; weights and blends are f32, in the shader's order.

use crate::raster::Raster;

/// Texel `(c, r)` of an ERP raster, wrapping across the seam and over the poles.
pub fn erp_texel(src: &Raster, c: i64, r: i64) -> [f32; 4] {
    let (c, r) = erp_wrap(src.width, src.height, c, r);
    src.fetch(c as u32, r as u32)
}

/// Where texel `(c, r)` of a `width` x `height` ERP lies inside the image
/// (`erp_texel_index` in `wgsl/common/erp.wgsl`): a row past a pole is the
/// mirrored row half a turn away, and columns wrap across the seam.
#[inline]
pub fn erp_wrap(width: u32, height: u32, c: i64, r: i64) -> (i64, i64) {
    let (w, h) = (width as i64, height as i64);
    let (mut c, mut r) = (c, r);
    if r < 0 {
        r = -1 - r;
        c += w / 2;
    } else if r >= h {
        r = 2 * h - 1 - r;
        c += w / 2;
    }
    (c.rem_euclid(w), r.clamp(0, h - 1))
}

/// Bilinear weights of the four taps around `(fx, fy)` (already minus 0.5).
pub fn bilinear(fx: f64, fy: f64) -> ((i64, i64), [f32; 4]) {
    let (x0, y0) = (fx.floor(), fy.floor());
    let (tx, ty) = ((fx - x0) as f32, (fy - y0) as f32);
    let w = [(1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty];
    ((x0 as i64, y0 as i64), w)
}

pub fn blend4(t: [[f32; 4]; 4], w: [f32; 4], masked: bool) -> [f32; 4] {
    let mut out = [0.0f32; 4];
    if !masked {
        for c in 0..4 {
            out[c] = t[0][c] * w[0] + t[1][c] * w[1] + t[2][c] * w[2] + t[3][c] * w[3];
        }
        return out;
    }
    let wa = [w[0] * t[0][3], w[1] * t[1][3], w[2] * t[2][3], w[3] * t[3][3]];
    let s = wa[0] + wa[1] + wa[2] + wa[3];
    if s <= 0.0 {
        return out;
    }
    for c in 0..3 {
        out[c] = (t[0][c] * wa[0] + t[1][c] * wa[1] + t[2][c] * wa[2] + t[3][c] * wa[3]) / s;
    }
    out[3] = s;
    out
}

/// Bilinear blend around `(fx, fy)` (pixel coordinates minus 0.5), with
/// texels from `texel(col, row)`, which owns the wrapping rules.
pub fn blend_taps(fx: f64, fy: f64, masked: bool, texel: impl Fn(i64, i64) -> [f32; 4]) -> [f32; 4] {
    let ((c, r), w) = bilinear(fx, fy);
    blend4([texel(c, r), texel(c + 1, r), texel(c, r + 1), texel(c + 1, r + 1)], w, masked)
}

/// Bilinear sample at continuous pixel coordinates `(x, y)`.
pub fn sample_erp(src: &Raster, x: f64, y: f64, masked: bool) -> [f32; 4] {
    blend_taps(x - 0.5, y - 0.5, masked, |c, r| erp_texel(src, c, r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::PixelFormat;

    fn ramp(w: u32, h: u32) -> Raster {
        let mut r = Raster::new(w, h, PixelFormat::F32 { channels: 1 });
        for y in 0..h {
            for x in 0..w {
                r.store(x, y, [(y * w + x) as f32, 0.0, 0.0, 0.0]);
            }
        }
        r
    }

    #[test]
    fn seam_wraps_and_poles_cross_half_a_turn() {
        let r = ramp(8, 4);
        assert_eq!(erp_texel(&r, -1, 0)[0], 7.0);
        assert_eq!(erp_texel(&r, 8, 1)[0], 8.0);
        // Above row 0 at column 1 is row 0 at column 5.
        assert_eq!(erp_texel(&r, 1, -1)[0], 5.0);
        assert_eq!(erp_texel(&r, 6, 4)[0], 3.0 * 8.0 + 2.0);
    }

    #[test]
    fn sampling_at_a_pixel_centre_returns_the_pixel() {
        let r = ramp(8, 4);
        assert_eq!(sample_erp(&r, 3.5, 2.5, false)[0], 19.0);
        // Midway across the seam: mean of the last and first columns.
        assert_eq!(sample_erp(&r, 0.0, 0.5, false)[0], 3.5);
    }

    #[test]
    fn masked_blend_ignores_invalid_taps() {
        let t = [[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 9.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.0; 4]];
        let v = blend4(t, [0.25; 4], true);
        assert_eq!(v, [1.0, 1.0, 1.0, 0.5]);
        assert_eq!(blend4([[5.0, 5.0, 5.0, 0.0]; 4], [0.25; 4], true), [0.0; 4]);
    }
}
