//! Procedural materials, evaluated per hit from the world position, so the
//! diffuse appearance of a point is the same from every view. CPU twin of
//! `wgsl/common/materials.wgsl`: the same integer hashes and the same f32
//! operations in the same order, so the two agree to rounding.

use glam::{Vec2, Vec3};

pub const PLAIN: u32 = 0;
pub const WOOD: u32 = 1;
pub const TILES: u32 = 2;
pub const RUG: u32 = 3;
pub const PICTURE: u32 = 4;
pub const EMISSIVE: u32 = 5;

/// `Material` in `wgsl/common/materials.wgsl` (48 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Material {
    pub base: [f32; 3],
    pub kind: u32,
    pub alt: [f32; 3],
    /// Specular strength (0 for matte).
    pub ks: f32,
    /// Pattern scale in metres (plank width, tile size, ...).
    pub scale: f32,
    /// Relative amplitude of the value noise.
    pub noise: f32,
    pub shininess: f32,
    pub seed: u32,
}

impl Material {
    pub fn new(kind: u32, base: [f32; 3], alt: [f32; 3], scale: f32, noise: f32, seed: u32) -> Self {
        Self { base, kind, alt, ks: 0.0, scale, noise, shininess: 1.0, seed }
    }

    pub fn glossy(mut self, ks: f32, shininess: f32) -> Self {
        self.ks = ks;
        self.shininess = shininess;
        self
    }
}

/// PCG-style integer hash to [0, 1).
pub fn hash3(x: i32, y: i32, seed: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h = h.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    h = ((h >> ((h >> 28).wrapping_add(4))) ^ h).wrapping_mul(277_803_737);
    h = (h >> 22) ^ h;
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Smooth value noise in [0, 1).
pub fn value_noise(p: Vec2, seed: u32) -> f32 {
    let i = p.floor();
    let f = p - i;
    let u = f * f * (Vec2::splat(3.0) - 2.0 * f);
    let (ix, iy) = (i.x as i32, i.y as i32);
    let a = hash3(ix, iy, seed);
    let b = hash3(ix + 1, iy, seed);
    let c = hash3(ix, iy + 1, seed);
    let d = hash3(ix + 1, iy + 1, seed);
    let ab = a + (b - a) * u.x;
    let cd = c + (d - c) * u.x;
    ab + (cd - ab) * u.y
}

/// Three octaves, in [0, 1).
pub fn fbm(p: Vec2, seed: u32) -> f32 {
    (value_noise(p, seed) * 0.5714286 + value_noise(p * 2.03, seed + 1) * 0.2857143 + value_noise(p * 4.01, seed + 2) * 0.1428571)
        .min(0.9999999)
}

/// Planar texture coordinates from the dominant axis of the normal.
pub fn surface_uv(p: Vec3, n: Vec3) -> Vec2 {
    let a = n.abs();
    if a.y >= a.x && a.y >= a.z {
        Vec2::new(p.x, p.z)
    } else if a.x >= a.z {
        Vec2::new(p.z, p.y)
    } else {
        Vec2::new(p.x, p.y)
    }
}

/// WGSL's `fract`: `x - floor(x)` (Rust's `f32::fract` truncates instead).
fn fract(x: f32) -> f32 {
    x - x.floor()
}

fn mix(a: Vec3, b: Vec3, t: f32) -> Vec3 {
    a + (b - a) * t
}

/// Diffuse albedo (or emitted radiance, for EMISSIVE) at `p` with normal `n`.
pub fn albedo(m: &Material, p: Vec3, n: Vec3) -> Vec3 {
    let base = Vec3::from_array(m.base);
    let alt = Vec3::from_array(m.alt);
    let uv = surface_uv(p, n) / m.scale;
    let grain = fbm(uv * 4.0, m.seed);
    match m.kind {
        WOOD => {
            // Planks one `scale` wide, 8 long, staggered per row.
            let row = uv.y.floor();
            let along = uv.x / 8.0 + hash3(row as i32, 0, m.seed);
            let plank = along.floor();
            let tone = hash3(row as i32, plank as i32, m.seed + 7);
            let rings = 0.5 + 0.5 * (uv.x * 9.0 + grain * 6.0).sin();
            let mut c = mix(base, alt, 0.35 * tone + 0.25 * rings);
            let fy = uv.y - row;
            let fx = along - plank;
            if fy < 0.04 || fx < 0.005 {
                c *= 0.55;
            }
            c * (1.0 + m.noise * (grain - 0.5))
        }
        TILES => {
            let cell = uv.floor();
            let f = uv - cell;
            if f.x < 0.03 || f.y < 0.03 {
                alt
            } else {
                base * (0.9 + 0.2 * hash3(cell.x as i32, cell.y as i32, m.seed)) * (1.0 + m.noise * (grain - 0.5))
            }
        }
        RUG => {
            let band = fract(uv.x * 3.0);
            let mut c = if band < 0.5 { base } else { alt };
            let dx = (fract(uv.x * 2.0) - 0.5).abs();
            let dy = (fract(uv.y * 2.0) - 0.5).abs();
            if dx + dy < 0.22 {
                c = mix(c, Vec3::new(0.85, 0.75, 0.3), 0.7);
            }
            c * (0.85 + 0.3 * grain)
        }
        PICTURE => {
            // Colourful, feature-rich: warped sinusoids plus strong noise.
            let s = m.seed as f32 * 0.618034;
            let w = fbm(uv * 3.0, m.seed + 3);
            let r = 0.5 + 0.5 * (uv.x * 7.0 + s + w * 5.0).sin();
            let g = 0.5 + 0.5 * (uv.y * 6.0 - s * 1.7 + w * 4.0).sin();
            let b = 0.5 + 0.5 * ((uv.x + uv.y) * 5.0 + s * 2.3).sin();
            mix(Vec3::new(r, g, b), base, 0.15) * (0.6 + 0.8 * value_noise(uv * 12.0, m.seed + 5))
        }
        EMISSIVE => base,
        _ => base * (1.0 + m.noise * (grain - 0.5)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_are_uniform_enough_and_deterministic() {
        let n = 20000;
        let mean: f32 = (0..n).map(|i| hash3(i, -i * 3, 5)).sum::<f32>() / n as f32;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert_eq!(hash3(3, 4, 5), hash3(3, 4, 5));
        assert_ne!(hash3(3, 4, 5), hash3(3, 4, 6));
        for i in 0..1000 {
            let v = fbm(Vec2::new(i as f32 * 0.37, i as f32 * -0.11), 9);
            assert!((0.0..1.0).contains(&v));
        }
    }

    #[test]
    fn plain_walls_are_low_contrast_and_pictures_are_not() {
        let wall = Material::new(PLAIN, [0.8, 0.8, 0.78], [0.0; 3], 0.5, 0.02, 1);
        let pic = Material::new(PICTURE, [0.5; 3], [0.0; 3], 0.3, 0.0, 2);
        let spread = |m: &Material| {
            let v: Vec<f32> =
                (0..400).map(|i| albedo(m, Vec3::new((i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 2.0), Vec3::Z).x).collect();
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
        };
        assert!(spread(&wall) < 0.02, "wall contrast {}", spread(&wall));
        assert!(spread(&pic) > 0.3, "picture contrast {}", spread(&pic));
    }
}
