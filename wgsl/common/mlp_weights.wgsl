// The network's parameters as a uniform block (binding 1 of mlp_forward and
// mlp_backward), copied there from the storage buffer Adam updates
// (src/nn/mlp.rs). Every invocation reads the same weight at the same
// time; from a storage buffer inside a loop, llvmpipe turns each such load
// into a per-lane scalar loop with a branch per lane, and that was 72% of
// the forward pass. The layout is common/mlp.wgsl's, four to a vec4.
const MLP_WEIGHT_VEC4S: u32 = 4096u;

@group(0) @binding(1) var<uniform> mlp_weights: array<vec4<f32>, MLP_WEIGHT_VEC4S>;

fn mlp_weight(j: u32) -> f32 {
    return mlp_weights[j >> 2u][j & 3u];
}
