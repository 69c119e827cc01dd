// Adam (Kingma & Ba), one invocation per four parameters, with bias
// correction folded into the step size by the host. The buffers hold n
// rounded up to four (the host pads them; padding has zero gradients and
// stays zero). vec4 loads: on lavapipe every storage access is a per-lane
// scalar loop, and one parameter per invocation took 1.6x as long.
// Host and CPU reference: src/nn/adam.rs. The including kernel
// declares `params`, `values`, `m` and `v`; adam.wgsl reads f32 gradients,
// adam_fixed.wgsl a fixed-point scatter's sums.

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

// Parameters 4i .. 4i + 3, from their (unscaled) gradient g.
fn adam_apply(i: u32, g_raw: vec4<f32>) {
    let g = g_raw * params.grad_scale;
    let mi = params.beta1 * m[i] + (1.0 - params.beta1) * g;
    let vi = params.beta2 * v[i] + (1.0 - params.beta2) * g * g;
    m[i] = mi;
    v[i] = vi;
    values[i] -= params.step * mi / (sqrt(vi) + params.eps);
}
