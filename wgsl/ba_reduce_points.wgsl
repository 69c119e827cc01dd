// Bundle adjustment, per-point sums: one invocation per point sums words
// JPP..COST (point-point block, point gradient, cost) of the observation
// blocks ba_linearize.wgsl wrote, over the point's observations
// `members[starts[p]..starts[p + 1]]`, in that order: a deterministic sum
// without atomics. A point has a handful of observations, so a thread each
// is enough (cameras, with thousands, get a workgroup: ba_reduce_cameras).
// Host and CPU twin: src/sfm/bundle/linearize.rs.

#import dispatch
#import ba_layout

const OFFSET: u32 = JPP4; // vec4s
const WIDTH: u32 = POINT4; // JPP (6), GP (3), COST (1), two zeros

struct Params {
    segments: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> blocks: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> members: array<u32>;
@group(0) @binding(3) var<storage, read> starts: array<u32>;
@group(0) @binding(4) var<storage, read_write> sums: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = workgroup_linear(wid, nwg) * 64u + lid;
    if p >= params.segments {
        return;
    }
    var acc: array<vec4<f32>, WIDTH>;
    for (var j = 0u; j < WIDTH; j++) {
        acc[j] = vec4<f32>(0.0);
    }
    for (var k = starts[p]; k < starts[p + 1u]; k++) {
        let base = members[k] * BLOCK4 + OFFSET;
        for (var j = 0u; j < WIDTH; j++) {
            acc[j] += blocks[base + j];
        }
    }
    for (var j = 0u; j < WIDTH; j++) {
        sums[p * WIDTH + j] = acc[j];
    }
}
