// Render-sample colour gradients back through the sigmoid to the colour
// network's raw outputs. (The SDF gradient goes to the SDF network with the
// geometry features' gradients: colour_inputs_backward.wgsl.) Host and CPU
// reference: src/geometry/field.rs.
#import dispatch

struct Params {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> colour: array<f32>;
@group(0) @binding(2) var<storage, read> d_samples: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> d_colour: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let s = 1.0 / (1.0 + exp(-vec3<f32>(colour[3u * i], colour[3u * i + 1u], colour[3u * i + 2u])));
    let d = d_samples[i].xyz * s * (1.0 - s);
    d_colour[3u * i] = d.x;
    d_colour[3u * i + 1u] = d.y;
    d_colour[3u * i + 2u] = d.z;
}
