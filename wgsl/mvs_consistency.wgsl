// Geometric consistency of multi-view depth maps. One invocation takes one
// pixel of the reference depth map: its point is projected into each
// source, the source's own depth there is lifted back to 3D and seen from
// the reference again. A source agrees when that point returns within
// `angle_tol` of the pixel's bearing and within `rel_tol` of its depth. A
// pixel survives with at least `min_agree` agreeing sources, and its depth
// becomes the mean of its own and the agreeing ones.
// Host and CPU twin: src/geometry/mvs.rs.
#import dispatch
#import erp
#import mvs_source

const MAX_SOURCES: u32 = 8u;

struct Params {
    width: u32,
    height: u32,
    n_src: u32,
    base_ref: u32,
    min_agree: u32,
    n_pixels: u32,
    _pad0: u32,
    _pad1: u32,
    cos_tol: f32, // cos(angle_tol)
    rel_tol: f32,
    _pad2: f32,
    _pad3: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> depths: array<f32>;
@group(0) @binding(2) var<storage, read> sources: array<Source>;
// Per pixel: fused depth (0 where rejected) and the number of agreeing sources.
@group(0) @binding(3) var<storage, read_write> out: array<vec2<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let p = workgroup_linear(wid, nwg) * 64u + li;
    if p >= params.n_pixels {
        return;
    }
    let d = depths[params.base_ref + p];
    if !(d > 0.0) {
        out[p] = vec2<f32>(0.0, 0.0);
        return;
    }
    let wf = f32(params.width);
    let hf = f32(params.height);
    let u = erp_bearing(f32(p % params.width) + 0.5, f32(p / params.width) + 0.5, wf, hf);
    let x = d * u;
    var agree = 0u;
    var sum = d;
    for (var s = 0u; s < min(params.n_src, MAX_SOURCES); s++) {
        let src = sources[s];
        let rt = mat3x3<f32>(src.rot0.xyz, src.rot1.xyz, src.rot2.xyz); // R^T
        let xs = transpose(rt) * x + src.trans.xyz;
        if dot(xs, xs) <= 0.0 {
            continue;
        }
        let px = erp_project(xs, wf, hf);
        let c = min(u32(px.x), params.width - 1u);
        let r = min(u32(px.y), params.height - 1u);
        let ds = depths[src.base + r * params.width + c];
        if !(ds > 0.0) {
            continue;
        }
        let y = ds * erp_bearing(f32(c) + 0.5, f32(r) + 0.5, wf, hf);
        let back = rt * (y - src.trans.xyz);
        let db = length(back);
        if db > 0.0 && dot(back / db, u) >= params.cos_tol && abs(db - d) <= params.rel_tol * d {
            agree++;
            sum += db;
        }
    }
    if agree >= params.min_agree {
        out[p] = vec2<f32>(sum / f32(agree + 1u), f32(agree));
    } else {
        out[p] = vec2<f32>(0.0, f32(agree));
    }
}
