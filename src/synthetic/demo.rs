//! Small procedural inputs that need no files: the README's demo panorama.
//! (The full synthetic scene generator with ground truth is a later stage.)

use crate::raster::Raster;
use crate::scene::camera::Erp;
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

const TEXTURED_LO: DVec3 = DVec3::new(-3.0, -1.4, -3.5);
const TEXTURED_HI: DVec3 = DVec3::new(3.0, 1.3, 4.0);

/// Where the ray from `centre` along `dir` meets the walls of the textured box.
pub fn textured_box_hit(centre: DVec3, dir: DVec3) -> DVec3 {
    let d = dir.normalize();
    let mut t = f64::INFINITY;
    for axis in 0..3 {
        if d[axis].abs() > 1e-12 {
            let wall = if d[axis] > 0.0 { TEXTURED_HI[axis] } else { TEXTURED_LO[axis] };
            t = t.min((wall - centre[axis]) / d[axis]);
        }
    }
    centre + d * t
}

/// Grey value noise on a 20 cm lattice, trilinear: texture everywhere, at
/// every scale a patch matcher sees, with no repetition.
fn value_noise(p: DVec3) -> f64 {
    let q = p / 0.2;
    let f = q.floor();
    let t = q - f;
    let h = |i: i64, j: i64, k: i64| {
        let v = crate::random::pcg_hash(
            (i as u32).wrapping_mul(73856093) ^ (j as u32).wrapping_mul(19349663) ^ (k as u32).wrapping_mul(83492791),
        );
        v as f64 / u32::MAX as f64
    };
    let (i, j, k) = (f.x as i64, f.y as i64, f.z as i64);
    let mut v = 0.0;
    for (di, wx) in [(0, 1.0 - t.x), (1, t.x)] {
        for (dj, wy) in [(0, 1.0 - t.y), (1, t.y)] {
            for (dk, wz) in [(0, 1.0 - t.z), (1, t.z)] {
                v += wx * wy * wz * h(i + di, j + dj, k + dk);
            }
        }
    }
    v
}

/// A panorama of camera `pose` (cam_from_world) inside a 6 x 2.7 x 7.5 m box
/// whose walls carry value noise, and its depth (distance along the ray) per
/// pixel. For testing matchers: every pixel is textured and the true
/// correspondence of any pixel is `textured_box_hit`.
pub fn textured_box_erp(width: u32, pose: &crate::scene::camera::Pose) -> (Raster, Vec<f32>) {
    let centre = pose.center();
    let to_world = pose.rotation.transpose();
    let height = (width / 2).max(1);
    let erp = Erp::new(width, height);
    let mut img = Raster::new(width, height, crate::raster::PixelFormat::Rgba8);
    let mut depth = vec![0.0f32; (width * height) as usize];
    for r in 0..height {
        for c in 0..width {
            // 2x2 supersampling against aliasing of the lattice.
            let mut v = 0.0;
            for (sx, sy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                let d = to_world * erp.pixel_to_bearing(c as f64 + sx, r as f64 + sy);
                v += 0.25 * (0.15 + 0.7 * value_noise(textured_box_hit(centre, d)));
            }
            let d = to_world * erp.pixel_center_bearing(c, r);
            let i = (r * width + c) as usize;
            depth[i] = (textured_box_hit(centre, d) - centre).length() as f32;
            let g = (v * 255.0).round().clamp(0.0, 255.0) as u32;
            img.words[i] = g | g << 8 | g << 16 | 0xFF00_0000;
        }
    }
    (img, depth)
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
