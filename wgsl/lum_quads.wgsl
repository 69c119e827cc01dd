// Luminance quads: for every bilinear footprint of an RGBA8 ERP panorama,
// the luminance and alpha of its four texels, 16 bits each, in one vec4.
// The patch matchers (wgsl/common/lum_erp.wgsl) then fetch one texel per
// bilinear sample instead of four words. The host copies the quads into a
// texture, one layer per panorama, so rows here are `pitch` quads apart
// (wgpu copies rows at multiples of 256 bytes).
//
// Quad (c, r) of an image, r in -1..h-1 (stored at row r + 1, so h + 1
// rows per image), holds texels (c, r), (c + 1, r), (c, r + 1),
// (c + 1, r + 1), each through the sphere's topology (erp_texel_index):
//   x = lum of the top pair, y = lum of the bottom pair (pack2x16unorm),
//   z = alpha of the top pair, w = alpha of the bottom pair.
// Host and CPU twin: src/resample/lum_quads.rs.
#import dispatch
#import erp

const LUMA: vec3<f32> = vec3<f32>(0.299, 0.587, 0.114);

struct Params {
    width: u32,
    height: u32,
    images: u32,  // panoramas one after another in `src`, width * height words each
    pitch: u32,   // quads from one row to the next in `quads` (>= width)
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> quads: array<vec4<u32>>;

fn lum_alpha(base: u32, c: i32, r: i32) -> vec2<f32> {
    let p = unpack4x8unorm(src[base + erp_texel_index(c, r, params.width, params.height)]);
    return vec2<f32>(dot(p.rgb, LUMA), p.a);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let per_image = params.width * (params.height + 1u);
    if i >= params.images * per_image {
        return;
    }
    let image = i / per_image;
    let k = i % per_image;
    let c = i32(k % params.width);
    let r = i32(k / params.width) - 1;
    let base = image * params.width * params.height;
    let at = (image * (params.height + 1u) + u32(r + 1)) * params.pitch + u32(c);
    let a = lum_alpha(base, c, r);
    let b = lum_alpha(base, c + 1, r);
    let d = lum_alpha(base, c, r + 1);
    let e = lum_alpha(base, c + 1, r + 1);
    quads[at] = vec4<u32>(
        pack2x16unorm(vec2<f32>(a.x, b.x)),
        pack2x16unorm(vec2<f32>(d.x, e.x)),
        pack2x16unorm(vec2<f32>(a.y, b.y)),
        pack2x16unorm(vec2<f32>(d.y, e.y)),
    );
}
