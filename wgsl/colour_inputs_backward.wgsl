// Gradients back to the SDF network's outputs per sample: the SDF's from
// the render sample, the geometry features' from the colour network's input
// gradients (the view direction's are dropped: it has no parameters).
// Host and CPU reference: src/geometry/field.rs.
#import dispatch

struct Params {
    n: u32,
    sdf_outputs: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// Per sample: d colour (xyz), d sdf (w).
@group(0) @binding(1) var<storage, read> d_samples: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> d_inputs: array<f32>;
@group(0) @binding(3) var<storage, read_write> d_outputs: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let so = params.sdf_outputs;
    let ci = so + 2u;
    d_outputs[i * so] = d_samples[i].w;
    for (var k = 1u; k < so; k++) {
        d_outputs[i * so + k] = d_inputs[i * ci + 2u + k];
    }
}
