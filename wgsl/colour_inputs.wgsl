// The colour network's inputs per sample: the ray's unit view direction,
// then the SDF network's geometry features (its outputs after the SDF).
// Host and CPU reference: src/geometry/field.rs.
#import dispatch

struct Params {
    n: u32,
    // Outputs per point of the SDF network (the SDF, then the features).
    sdf_outputs: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> dirs: array<f32>;
@group(0) @binding(2) var<storage, read> outputs: array<f32>;
@group(0) @binding(3) var<storage, read_write> inputs: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let so = params.sdf_outputs;
    // 3 direction components + (so - 1) features.
    let ci = so + 2u;
    for (var k = 0u; k < 3u; k++) {
        inputs[i * ci + k] = dirs[3u * i + k];
    }
    for (var k = 1u; k < so; k++) {
        inputs[i * ci + 2u + k] = outputs[i * so + k];
    }
}
