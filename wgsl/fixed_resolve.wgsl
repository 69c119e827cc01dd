// The fixed-point sums of a deterministic scatter (common/fixed_point.wgsl)
// as f32, for the optimiser or the next backward kernel. One invocation per
// value. Host and CPU reference: src/gpu/scatter.rs.
#import dispatch
#import fixed_point

struct Params {
    n: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// low and high words per value
@group(0) @binding(1) var<storage, read> sums: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read_write> values: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    values[i] = fixed_decode(sums[i]);
}
