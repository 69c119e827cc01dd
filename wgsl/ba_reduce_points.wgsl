// Bundle adjustment, per-point sums: one invocation per point sums the
// point terms (JPP, GP, COST) ba_linearize wrote for the point's
// observation slots `members[starts[p]..starts[p + 1]]`, in that order (the
// CPU twin's): a deterministic sum without atomics. A point has a handful of
// observations, so a thread each is enough (cameras, with thousands, get a
// workgroup: ba_reduce_cameras).
// Host and CPU twin: src/sfm/bundle/linearize.rs.

#import dispatch
#import ba_layout

struct Params {
    segments: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> point_terms: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> members: array<u32>;
@group(0) @binding(3) var<storage, read> starts: array<u32>;
@group(0) @binding(4) var<storage, read_write> sums: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = workgroup_linear(wid, nwg) * 64u + lid;
    if p >= params.segments {
        return;
    }
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    for (var k = starts[p]; k < starts[p + 1u]; k++) {
        let base = members[k] * POINT4;
        acc0 += point_terms[base];
        acc1 += point_terms[base + 1u];
        acc2 += point_terms[base + 2u];
    }
    sums[p * POINT4] = acc0;
    sums[p * POINT4 + 1u] = acc1;
    sums[p * POINT4 + 2u] = acc2;
}
