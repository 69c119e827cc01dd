// Adam (Kingma & Ba), one invocation per four parameters, with bias
// correction folded into the step size by the host. The buffers hold n
// rounded up to four (the host pads them; padding has zero gradients and
// stays zero). vec4 loads: on lavapipe every storage access is a per-lane
// scalar loop, and one parameter per invocation took 1.6x as long.
// Host and CPU reference: src/geometry/adam.rs.
#import dispatch

struct Params {
    n: u32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    // lr * sqrt(1 - beta2^t) / (1 - beta1^t)
    step: f32,
    // Gradients are multiplied by this first (1 / batch size, loss weights).
    grad_scale: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> values: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> grads: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> m: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> v: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if 4u * i >= params.n {
        return;
    }
    let g = grads[i] * params.grad_scale;
    let mi = params.beta1 * m[i] + (1.0 - params.beta1) * g;
    let vi = params.beta2 * v[i] + (1.0 - params.beta2) * g * g;
    m[i] = mi;
    v[i] = vi;
    values[i] -= params.step * mi / (sqrt(vi) + params.eps);
}
