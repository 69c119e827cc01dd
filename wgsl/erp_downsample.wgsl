// One 2x pyramid level of an ERP panorama: a separable tent filter whose
// radius is the scale factor ([1 3 3 1]/8 for an exact 2x), wrapping across
// the seam and crossing the poles. Host and CPU reference: src/resample/erp_downsample.rs.
#import dispatch
#import sample_erp

struct Params {
    src_desc: RasterDesc,
    dst_desc: RasterDesc,
    // src size / dst size, per axis
    scale: vec2<f32>,
    masked: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    let dd = params.dst_desc;
    if t.layer >= 1u || t.x >= dd.width || t.y >= dd.height {
        return;
    }
    let s = params.scale;
    let centre = (vec2<f32>(f32(t.x), f32(t.y)) + 0.5) * s;
    // Taps with positive weight satisfy 0 <= i - lo < 2 * scale <= 4, so a fixed 4x4
    // loop covers it; taps outside get weight 0 and add nothing. Fixed trip
    // counts keep control flow uniform, which SIMD drivers unroll.
    let lo = vec2<i32>(ceil(centre - s - 0.5));
    let masked = params.masked != 0u;
    var acc = vec4<f32>(0.0);
    var wsum = 0.0;
    for (var ky = 0; ky < 4; ky++) {
        let r = lo.y + ky;
        let wy = max(0.0, 1.0 - abs(f32(r) + 0.5 - centre.y) / s.y);
        for (var kx = 0; kx < 4; kx++) {
            let c = lo.x + kx;
            let wx = max(0.0, 1.0 - abs(f32(c) + 0.5 - centre.x) / s.x);
            let w = wx * wy;
            let v = erp_texel(params.src_desc, c, r);
            if masked {
                acc += vec4<f32>(v.xyz * (w * v.w), w * v.w);
            } else {
                acc += v * w;
            }
            wsum += w;
        }
    }
    var out = acc / wsum;
    if masked {
        out = select(vec4<f32>(0.0), vec4<f32>(acc.xyz / acc.w, acc.w / wsum), acc.w > 0.0);
    }
    store_dst(t.y * dd.width + t.x, out);
}
