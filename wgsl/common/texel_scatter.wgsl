// Texture lookup, backward: each fragment's output gradient scattered to its
// bilinear (or eight trilinear) texels, into every level of a mip chain;
// mip_adjoint.wgsl then gathers the levels down to level 0. The body that
// the three kernels share: each declares binding 4, the gradient, and
// `fn scatter_add(i: u32, v: f32)`, how one value is added into it
// (texture_sample_backward_fixed.wgsl, _backward.wgsl, _backward_cas.wgsl).
// Host and CPU reference: src/texture/sample.rs.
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
@group(0) @binding(3) var<storage, read> d_out: array<f32>;
// level of detail per fragment (texture_lod.wgsl), read when levels > 1
@group(0) @binding(5) var<storage, read> lod: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n_pixels {
        return;
    }
    let f = frags[i];
    if f.x == 0xffffffffu {
        return;
    }
    let c = params.channels;
    var l = 0.0;
    if params.levels > 1u {
        l = lod[i];
    }
    let m = mip_taps(fragment_uv(f.x, bitcast<f32>(f.y), bitcast<f32>(f.z)), params.width, params.height, params.levels, l);
    let t = m.lo;
    for (var k = 0u; k < c; k++) {
        let g = d_out[i * params.stride + k];
        if g == 0.0 {
            continue;
        }
        scatter_add(t.idx.x * c + k, t.weight.x * g);
        scatter_add(t.idx.y * c + k, t.weight.y * g);
        scatter_add(t.idx.z * c + k, t.weight.z * g);
        scatter_add(t.idx.w * c + k, t.weight.w * g);
        if m.two {
            scatter_add(m.hi.idx.x * c + k, m.hi.weight.x * g);
            scatter_add(m.hi.idx.y * c + k, m.hi.weight.y * g);
            scatter_add(m.hi.idx.z * c + k, m.hi.weight.z * g);
            scatter_add(m.hi.idx.w * c + k, m.hi.weight.w * g);
        }
    }
}
