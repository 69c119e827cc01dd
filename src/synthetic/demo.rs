//! Small procedural inputs that need no files: the README's demo panorama.
//! (The full synthetic scene generator with ground truth is a later stage.)

use crate::camera::Erp;
use crate::raster::Raster;
use glam::DVec3;

/// A panorama from inside a box room (6 x 2.7 x 8 m, camera 1.5 m up, off
/// centre): checker floor, striped walls, a bright ceiling. Every cube face
/// shows something recognisable, which makes orientation errors obvious.
pub fn demo_room_erp(width: u32) -> Raster {
    let height = (width / 2).max(1);
    let erp = Erp::new(width, height);
    let lo = DVec3::new(-2.5, -1.2, -3.0); // y is down: ceiling at -1.2, floor at +1.5
    let hi = DVec3::new(3.5, 1.5, 5.0);
    let mut img = image::RgbaImage::new(width, height);
    for (c, r, px) in img.enumerate_pixels_mut() {
        let d = erp.pixel_center_bearing(c, r);
        // Distance to the box along d, and which wall.
        let mut best = (f64::INFINITY, 0usize);
        for axis in 0..3 {
            let (dv, l, h) = (d[axis], lo[axis], hi[axis]);
            if dv.abs() > 1e-12 {
                let t = if dv > 0.0 { h / dv } else { l / dv };
                if t < best.0 {
                    best = (t, axis * 2 + (dv > 0.0) as usize);
                }
            }
        }
        let p = d * best.0;
        let rgb: [f64; 3] = match best.1 {
            3 => {
                // floor: 0.5 m checker
                let k = ((p.x * 2.0).floor() + (p.z * 2.0).floor()) as i64;
                if k.rem_euclid(2) == 0 {
                    [0.75, 0.62, 0.45]
                } else {
                    [0.35, 0.25, 0.18]
                }
            }
            2 => [0.95, 0.95, 0.92], // ceiling
            w => {
                let base = [[0.8, 0.3, 0.3], [0.3, 0.7, 0.35], [0.3, 0.4, 0.8], [0.85, 0.75, 0.3]][match w {
                    0 => 0,
                    1 => 1,
                    4 => 2,
                    _ => 3,
                }];
                let along = if w < 2 { p.z } else { p.x };
                let stripe = if (along * 1.5).floor() as i64 % 2 == 0 { 1.0 } else { 0.8 };
                let skirting = if p.y > 1.35 { 0.5 } else { 1.0 };
                base.map(|v| v * stripe * skirting)
            }
        };
        let shade = 1.0 / (1.0 + 0.03 * best.0 * best.0);
        let q = |v: f64| ((v * (0.6 + 0.4 * shade)).clamp(0.0, 1.0) * 255.0).round() as u8;
        px.0 = [q(rgb[0]), q(rgb[1]), q(rgb[2]), 255];
    }
    Raster::from_rgba8(&img)
}

#[cfg(test)]
mod tests {
    #[test]
    fn demo_is_two_to_one_and_not_flat() {
        let r = super::demo_room_erp(64);
        assert_eq!((r.width, r.height), (64, 32));
        let first = r.words[0];
        assert!(r.words.iter().any(|&w| w != first));
    }
}
