// The adjoint of mip_build.wgsl as a gather: each texel of level `level`
// adds its share of its parent's gradient (a quarter, twice that per axis
// where it is an odd edge's only child). One invocation per fine texel and
// no atomics, so the result is deterministic; the host runs it from the
// coarsest level down, so a parent's gradient is whole when it is read.
// Host and CPU reference: src/texture/mip.rs.
#import dispatch
#import mip

struct Params {
    // level 0's size
    width: u32,
    height: u32,
    channels: u32,
    // the level written; its parent is level + 1
    level: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let s = mip_level(params.width, params.height, params.level);
    if i >= s.width * s.height {
        return;
    }
    let d = mip_level(params.width, params.height, params.level + 1u);
    let x = i % s.width;
    let y = i / s.width;
    let px = x / 2u;
    let py = y / 2u;
    // Both of the parent's children on an axis are this texel when the
    // second would fall off the edge.
    let mx = select(1.0, 2.0, 2u * px + 1u >= s.width);
    let my = select(1.0, 2.0, 2u * py + 1u >= s.height);
    let w = 0.25 * mx * my;
    let c = params.channels;
    let p = (d.offset + py * d.width + px) * c;
    for (var k = 0u; k < c; k++) {
        grad[(s.offset + i) * c + k] += w * grad[p + k];
    }
}
