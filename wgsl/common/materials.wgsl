// Procedural materials from the world position; twin: src/synthetic/materials.rs
// (same hashes, same f32 operations in the same order).

struct Material {
    base: vec3<f32>,
    kind: u32,
    alt: vec3<f32>,
    ks: f32,
    scale: f32,
    noise: f32,
    shininess: f32,
    seed: u32,
}

const MAT_PLAIN: u32 = 0u;
const MAT_WOOD: u32 = 1u;
const MAT_TILES: u32 = 2u;
const MAT_RUG: u32 = 3u;
const MAT_PICTURE: u32 = 4u;
const MAT_EMISSIVE: u32 = 5u;

fn hash3(x: i32, y: i32, seed: u32) -> f32 {
    var h = (u32(x) * 0x8da6b343u) ^ (u32(y) * 0xd8163841u) ^ (seed * 0xcb1ab31fu);
    h = h * 747796405u + 2891336453u;
    h = ((h >> ((h >> 28u) + 4u)) ^ h) * 277803737u;
    h = (h >> 22u) ^ h;
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

fn value_noise(p: vec2<f32>, seed: u32) -> f32 {
    let i = floor(p);
    let f = p - i;
    let u = f * f * (vec2<f32>(3.0) - 2.0 * f);
    let ix = i32(i.x);
    let iy = i32(i.y);
    let a = hash3(ix, iy, seed);
    let b = hash3(ix + 1, iy, seed);
    let c = hash3(ix, iy + 1, seed);
    let d = hash3(ix + 1, iy + 1, seed);
    let ab = a + (b - a) * u.x;
    let cd = c + (d - c) * u.x;
    return ab + (cd - ab) * u.y;
}

fn fbm(p: vec2<f32>, seed: u32) -> f32 {
    return min(value_noise(p, seed) * 0.5714286 + value_noise(p * 2.03, seed + 1u) * 0.2857143 + value_noise(p * 4.01, seed + 2u) * 0.1428571, 0.9999999);
}

fn surface_uv(p: vec3<f32>, n: vec3<f32>) -> vec2<f32> {
    let a = abs(n);
    if a.y >= a.x && a.y >= a.z {
        return vec2<f32>(p.x, p.z);
    } else if a.x >= a.z {
        return vec2<f32>(p.z, p.y);
    }
    return vec2<f32>(p.x, p.y);
}

fn albedo(m: Material, p: vec3<f32>, n: vec3<f32>) -> vec3<f32> {
    let uv = surface_uv(p, n) / m.scale;
    let grain = fbm(uv * 4.0, m.seed);
    switch m.kind {
        case 1u: {
            let row = floor(uv.y);
            let along = uv.x / 8.0 + hash3(i32(row), 0, m.seed);
            let plank = floor(along);
            let tone = hash3(i32(row), i32(plank), m.seed + 7u);
            let rings = 0.5 + 0.5 * sin(uv.x * 9.0 + grain * 6.0);
            var c = mix(m.base, m.alt, 0.35 * tone + 0.25 * rings);
            let fy = uv.y - row;
            let fx = along - plank;
            if fy < 0.04 || fx < 0.005 {
                c *= 0.55;
            }
            return c * (1.0 + m.noise * (grain - 0.5));
        }
        case 2u: {
            let cell = floor(uv);
            let f = uv - cell;
            if f.x < 0.03 || f.y < 0.03 {
                return m.alt;
            }
            return m.base * (0.9 + 0.2 * hash3(i32(cell.x), i32(cell.y), m.seed)) * (1.0 + m.noise * (grain - 0.5));
        }
        case 3u: {
            let band = fract(uv.x * 3.0);
            var c = select(m.alt, m.base, band < 0.5);
            let dx = abs(fract(uv.x * 2.0) - 0.5);
            let dy = abs(fract(uv.y * 2.0) - 0.5);
            if dx + dy < 0.22 {
                c = mix(c, vec3<f32>(0.85, 0.75, 0.3), 0.7);
            }
            return c * (0.85 + 0.3 * grain);
        }
        case 4u: {
            let s = f32(m.seed) * 0.618034;
            let w = fbm(uv * 3.0, m.seed + 3u);
            let r = 0.5 + 0.5 * sin(uv.x * 7.0 + s + w * 5.0);
            let g = 0.5 + 0.5 * sin(uv.y * 6.0 - s * 1.7 + w * 4.0);
            let b = 0.5 + 0.5 * sin((uv.x + uv.y) * 5.0 + s * 2.3);
            return mix(vec3<f32>(r, g, b), m.base, 0.15) * (0.6 + 0.8 * value_noise(uv * 12.0, m.seed + 5u));
        }
        case 5u: {
            return m.base;
        }
        default: {
            return m.base * (1.0 + m.noise * (grain - 0.5));
        }
    }
}
