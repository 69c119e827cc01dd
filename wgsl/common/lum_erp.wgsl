// Bilinear luminance sampling of ERP panoramas for the patch matchers. A
// kernel that imports this declares `images: array<vec4<u32>>`: the
// luminance quads of wgsl/lum_quads.wgsl, built by
// `resample::lum_quads::upload` from panoramas one after another. Hosts
// give a panorama as its first texel in that sequence of RGBA8 panoramas
// (image index times width * height); `quads_base` turns that into where
// its quads start (image index times width * (height + 1)), once per patch,
// since a per-lane integer division on every tap is slow on CPUs.
// Twin: `sample_lum` in src/sfm/dense.rs.
#import erp

fn quads_base(base: u32, width: u32, height: u32) -> u32 {
    return (base / (width * height)) * width * (height + 1u);
}

// Bilinear luminance and coverage in direction d of the panorama whose
// quads start at `first`: one fetch.
fn sample_lum(first: u32, width: u32, height: u32, d: vec3<f32>) -> vec2<f32> {
    let p = erp_project(d, f32(width), f32(height)) - vec2<f32>(0.5);
    let f0 = floor(p);
    let t = p - f0;
    let w = i32(width);
    var c = i32(f0.x);
    c = select(c, c + w, c < 0);
    c = select(c, c - w, c >= w);
    let r = clamp(i32(f0.y), -1, i32(height) - 1);
    let q = images[first + u32(r + 1) * width + u32(c)];
    let top = unpack2x16unorm(q.x);
    let bottom = unpack2x16unorm(q.y);
    let alpha_top = unpack2x16unorm(q.z);
    let alpha_bottom = unpack2x16unorm(q.w);
    let lum = mix(mix(top.x, top.y, t.x), mix(bottom.x, bottom.y, t.x), t.y);
    let alpha = mix(mix(alpha_top.x, alpha_top.y, t.x), mix(alpha_bottom.x, alpha_bottom.y, t.x), t.y);
    return vec2<f32>(lum, alpha);
}
