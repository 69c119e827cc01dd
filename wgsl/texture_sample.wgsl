// Texture lookup per fragment: the hit's uv, then a bilinear sample of every
// channel, or a trilinear one across a mip chain at the fragment's level of
// detail (nvdiffrast's `interpolate` and `texture`). Pixels that see no face
// get zeros. Host and CPU reference: src/texture/sample.rs.
#import dispatch
#import texel

struct Params {
    n_pixels: u32,
    width: u32,
    height: u32,
    channels: u32,
    // values per fragment in out / d_out, the channels first
    stride: u32,
    // mip levels in `texels` / `d_texels` (texel.wgsl's chain); 1: bilinear
    levels: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> face_uv: array<f32>;
@group(0) @binding(3) var<storage, read> texels: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
// level of detail per fragment (texture_lod.wgsl), read when levels > 1
@group(0) @binding(5) var<storage, read> lod: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n_pixels {
        return;
    }
    let f = frags[i];
    let c = params.channels;
    if f.x == 0xffffffffu {
        for (var k = 0u; k < c; k++) {
            out[i * params.stride + k] = 0.0;
        }
        return;
    }
    var l = 0.0;
    if params.levels > 1u {
        l = lod[i];
    }
    let m = mip_taps(fragment_uv(f.x, bitcast<f32>(f.y), bitcast<f32>(f.z)), params.width, params.height, params.levels, l);
    let t = m.lo;
    let h = m.hi;
    for (var k = 0u; k < c; k++) {
        var v = t.weight.x * texels[t.idx.x * c + k] + t.weight.y * texels[t.idx.y * c + k]
            + t.weight.z * texels[t.idx.z * c + k] + t.weight.w * texels[t.idx.w * c + k];
        if m.two {
            v += h.weight.x * texels[h.idx.x * c + k] + h.weight.y * texels[h.idx.y * c + k]
                + h.weight.z * texels[h.idx.z * c + k] + h.weight.w * texels[h.idx.w * c + k];
        }
        out[i * params.stride + k] = v;
    }
}
