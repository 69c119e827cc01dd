// The specular network's forward pass at its fixed shape, (K_s, v) (6) ->
// 32 -> 32 -> RGB (3), ReLU, one pixel per invocation: mlp_forward.wgsl's
// arithmetic and layouts (common/mlp.wgsl) with every width a constant, so
// that llvmpipe unrolls the loops and keeps the activations in registers
// rather than in per-lane arrays indexed at run time. The hidden
// activations are stored only for the points kept, and every point's ReLU
// masks (common/specular_net.wgsl).
// Host:
// src/nn/mlp.rs (FIXED_DIMS); CPU reference: geometry::mlp::forward_cpu.
#import dispatch
#import mlp_weights
#import specular_net

@group(0) @binding(0) var<uniform> params: SpecularParams;
@group(0) @binding(2) var<storage, read> inputs: array<f32>;
@group(0) @binding(3) var<storage, read_write> outputs: array<f32>;
@group(0) @binding(4) var<storage, read_write> hidden: array<f32>;
@group(0) @binding(5) var<storage, read_write> masks: array<u32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let pt = workgroup_linear(wid, nwg) * 64u + li;
    if pt >= params.n_points {
        return;
    }
    var x: array<f32, D0>;
    for (var i = 0u; i < D0; i++) {
        x[i] = inputs[pt * D0 + i];
    }
    let keep = kept(pt);
    var m1 = 0u;
    var m2 = 0u;
    var h1: array<f32, H>;
    for (var o = 0u; o < H; o++) {
        var z = mlp_weight(B1 + o);
        for (var i = 0u; i < D0; i++) {
            z += mlp_weight(W1 + o * D0 + i) * x[i];
        }
        h1[o] = max(z, 0.0);
        m1 |= select(0u, 1u << o, h1[o] > 0.0);
        if keep {
            hidden[pt * HS + o] = h1[o];
        }
    }
    var h2: array<f32, H>;
    for (var o = 0u; o < H; o++) {
        var z = mlp_weight(B2 + o);
        for (var i = 0u; i < H; i++) {
            z += mlp_weight(W2 + o * H + i) * h1[i];
        }
        h2[o] = max(z, 0.0);
        m2 |= select(0u, 1u << o, h2[o] > 0.0);
        if keep {
            hidden[pt * HS + H + o] = h2[o];
        }
    }
    masks[pt * MASK_WORDS] = m1;
    masks[pt * MASK_WORDS + 1u] = m2;
    for (var o = 0u; o < D3; o++) {
        var z = mlp_weight(B3 + o);
        for (var i = 0u; i < H; i++) {
            z += mlp_weight(W3 + o * H + i) * h2[i];
        }
        outputs[pt * D3 + o] = z;
    }
}
