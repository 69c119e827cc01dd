// Adds texture_pose_grad.wgsl's per-workgroup sums into one panorama's
// slot of the pose accumulators, in a fixed order (one invocation per sum,
// the groups in turn), so that the same inputs give the same bits. Host and
// CPU reference: src/texture/pose_grad.rs.

struct Params {
    groups: u32,
    slot: u32,
    _p0: u32,
    _p1: u32,
}

const SUMS: u32 = 27u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partials: array<f32>;
@group(0) @binding(2) var<storage, read_write> accum: array<f32>;

@compute @workgroup_size(32, 1, 1)
fn main(@builtin(local_invocation_index) li: u32) {
    if li >= SUMS {
        return;
    }
    var s = 0.0;
    for (var g = 0u; g < params.groups; g++) {
        s += partials[g * SUMS + li];
    }
    accum[params.slot * SUMS + li] += s;
}
