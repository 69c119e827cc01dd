// Sums mlp_weight_grad.wgsl's per-segment partial gradients in segment
// order (deterministic), one invocation per parameter, onto what
// d_weights holds when `accumulate` is set (a batch of several point sets,
// such as the texture optimisation's views, one after another). Host and CPU
// reference: src/nn/mlp.rs.
#import dispatch

struct Params {
    n_params: u32,
    segments: u32,
    accumulate: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partials: array<f32>;
@group(0) @binding(2) var<storage, read_write> d_weights: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let j = workgroup_linear(wid, nwg) * 64u + li;
    if j >= params.n_params {
        return;
    }
    var s = 0.0;
    for (var k = 0u; k < params.segments; k++) {
        s += partials[k * params.n_params + j];
    }
    if params.accumulate != 0u {
        s = d_weights[j] + s;
    }
    d_weights[j] = s;
}
