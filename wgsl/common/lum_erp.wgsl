// Luminance sampling of RGBA8 ERP panoramas for patch matchers. A kernel
// that imports this declares `images: array<u32>` (panoramas one after
// another, each starting at word `base`). Twin: src/sfm/dense.rs.
#import erp

const LUMA: vec3<f32> = vec3<f32>(0.299, 0.587, 0.114);

// Luminance and alpha of texel (c, r), with the sphere's topology.
fn lum_texel(base: u32, width: u32, height: u32, c: i32, r: i32) -> vec2<f32> {
    let p = unpack4x8unorm(images[base + erp_texel_index(c, r, width, height)]);
    return vec2<f32>(dot(p.rgb, LUMA), p.a);
}

// Bilinear luminance and coverage in direction d.
fn sample_lum(base: u32, width: u32, height: u32, d: vec3<f32>) -> vec2<f32> {
    let p = erp_project(d, f32(width), f32(height)) - vec2<f32>(0.5);
    let f0 = floor(p);
    let t = p - f0;
    let c = i32(f0.x);
    let r = i32(f0.y);
    let a = lum_texel(base, width, height, c, r);
    let b = lum_texel(base, width, height, c + 1, r);
    let cc = lum_texel(base, width, height, c, r + 1);
    let dd = lum_texel(base, width, height, c + 1, r + 1);
    return mix(mix(a, b, t.x), mix(cc, dd, t.x), t.y);
}
