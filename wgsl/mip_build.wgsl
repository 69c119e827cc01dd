// One level of a mip chain from its parent: each texel the mean of its 2x2
// children, an odd edge's last child counted twice (texel.wgsl's chain).
// The host runs it for levels 1, 2, ... in order. Adjoint:
// mip_adjoint.wgsl. Host and CPU reference: src/texture/mip.rs.
#import dispatch
#import mip

struct Params {
    // level 0's size
    width: u32,
    height: u32,
    channels: u32,
    // the level written (>= 1)
    level: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> chain: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let d = mip_level(params.width, params.height, params.level);
    if i >= d.width * d.height {
        return;
    }
    let s = mip_level(params.width, params.height, params.level - 1u);
    let x = i % d.width;
    let y = i / d.width;
    let x0 = min(2u * x, s.width - 1u);
    let x1 = min(2u * x + 1u, s.width - 1u);
    let y0 = min(2u * y, s.height - 1u);
    let y1 = min(2u * y + 1u, s.height - 1u);
    let c = params.channels;
    let a = (s.offset + y0 * s.width + x0) * c;
    let b = (s.offset + y0 * s.width + x1) * c;
    let e = (s.offset + y1 * s.width + x0) * c;
    let g = (s.offset + y1 * s.width + x1) * c;
    for (var k = 0u; k < c; k++) {
        chain[(d.offset + i) * c + k] = 0.25 * (chain[a + k] + chain[b + k] + chain[e + k] + chain[g + k]);
    }
}
