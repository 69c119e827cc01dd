// Field outputs to render samples: the SDF network's outputs
// (sdf, r, g, b raw) plus the analytic prior (a sphere the field starts
// from: sign * (|x - centre| - radius)) become each sample's SDF and
// sigmoid colour. Host and CPU reference: src/geometry/field.rs.
#import dispatch
#import volsdf

struct Params {
    n: u32,
    prior_sign: f32,
    prior_radius: f32,
    _pad0: u32,
    prior_centre: vec3<f32>,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> positions: array<f32>;
@group(0) @binding(2) var<storage, read> outputs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> samples: array<Sample>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    let x = vec3<f32>(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u]);
    let o = outputs[i];
    let prior = params.prior_sign * (length(x - params.prior_centre) - params.prior_radius);
    samples[i].sdf = o.x + prior;
    samples[i].color = vec4<f32>(1.0 / (1.0 + exp(-o.yzw)), 0.0);
}
