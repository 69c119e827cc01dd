// Bilinear luminance sampling of ERP panoramas for the patch matchers. A
// kernel that imports this declares `images: texture_2d_array<u32>`: the
// luminance quads of wgsl/lum_quads.wgsl, one layer per panorama, built by
// `resample::lum_quads::upload` from panoramas one after another. The
// pair matchers name a panorama by its layer; `mvs_sweep`'s host gives
// its first texel in that sequence of RGBA8 panoramas (image index times
// width * height), which `quads_base` turns into the layer once per
// patch, since a per-lane integer division on every tap is slow on CPUs.
// A texture, not a storage buffer: on lavapipe a storage load is a loop
// over the lanes with a branch each, a texel fetch a gather.
// Twin: `sample_lum` in src/sfm/dense.rs.
#import erp

fn quads_base(base: u32, width: u32, height: u32) -> u32 {
    return base / (width * height);
}

// Bilinear luminance and coverage in direction d of the panorama whose
// quads are layer `first`: one fetch.
fn sample_lum(first: u32, width: u32, height: u32, d: vec3<f32>) -> vec2<f32> {
    let p = erp_project(d, f32(width), f32(height)) - vec2<f32>(0.5);
    let f0 = floor(p);
    let t = p - f0;
    let w = i32(width);
    var c = i32(f0.x);
    c = select(c, c + w, c < 0);
    c = select(c, c - w, c >= w);
    let r = clamp(i32(f0.y), -1, i32(height) - 1);
    let q = textureLoad(images, vec2<i32>(c, r + 1), first, 0);
    let top = unpack2x16unorm(q.x);
    let bottom = unpack2x16unorm(q.y);
    let alpha_top = unpack2x16unorm(q.z);
    let alpha_bottom = unpack2x16unorm(q.w);
    let lum = mix(mix(top.x, top.y, t.x), mix(bottom.x, bottom.y, t.x), t.y);
    let alpha = mix(mix(alpha_top.x, alpha_top.y, t.x), mix(alpha_bottom.x, alpha_bottom.y, t.x), t.y);
    return vec2<f32>(lum, alpha);
}
