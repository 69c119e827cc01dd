// Render-sample gradients back to the SDF network's outputs: d sdf passes
// through (the prior has no parameters), d colour through the sigmoid.
// Host and CPU reference: src/geometry/field.rs.
#import dispatch

struct Params {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> outputs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> d_samples: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> d_outputs: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let s = 1.0 / (1.0 + exp(-outputs[i].yzw));
    let d = d_samples[i];
    d_outputs[i] = vec4<f32>(d.w, d.xyz * s * (1.0 - s));
}
