// Network outputs to render samples: the SDF network's first output plus
// the analytic prior (the shape the field starts from: a box of half
// extents `half` with corners rounded by `radius`, a sphere when `half` is
// zero, times `sign`) is each sample's SDF, and the colour
// network's three raw outputs through a sigmoid its colour. Host and CPU
// reference: src/geometry/field.rs.
#import dispatch
#import volsdf

struct Params {
    n: u32,
    prior_sign: f32,
    prior_radius: f32,
    // Outputs per point of the SDF network.
    sdf_outputs: u32,
    prior_centre: vec3<f32>,
    _pad1: u32,
    prior_half: vec3<f32>,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> positions: array<f32>;
@group(0) @binding(2) var<storage, read> outputs: array<f32>;
@group(0) @binding(3) var<storage, read> colour: array<f32>;
@group(0) @binding(4) var<storage, read_write> samples: array<Sample>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let x = vec3<f32>(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u]);
    let q = abs(x - params.prior_centre) - params.prior_half;
    let prior = params.prior_sign * (length(max(q, vec3<f32>(0.0))) + min(max(q.x, max(q.y, q.z)), 0.0) - params.prior_radius);
    samples[i].sdf = outputs[i * params.sdf_outputs] + prior;
    let raw = vec3<f32>(colour[3u * i], colour[3u * i + 1u], colour[3u * i + 2u]);
    samples[i].color = vec4<f32>(1.0 / (1.0 + exp(-raw)), 0.0);
}
