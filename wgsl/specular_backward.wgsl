// The specular network's backward pass at its fixed shape (see
// specular_forward.wgsl): from d_outputs and the forward pass's ReLU masks
// (2 loads rather than 64 activations), d_pre for the points kept (common/specular_net.wgsl; the layout
// mlp_weight_grad.wgsl reduces: hidden 1, hidden 2, output) and every
// point's input gradient. mlp_backward.wgsl's arithmetic with constant
// widths. Host: src/nn/mlp.rs (FIXED_DIMS); CPU reference:
// geometry::mlp::backward_cpu.
#import dispatch
#import mlp_weights
#import specular_net

@group(0) @binding(0) var<uniform> params: SpecularParams;
@group(0) @binding(2) var<storage, read> masks: array<u32>;
@group(0) @binding(3) var<storage, read> d_outputs: array<f32>;
@group(0) @binding(4) var<storage, read_write> d_pre: array<f32>;
@group(0) @binding(5) var<storage, read_write> d_inputs: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let pt = workgroup_linear(wid, nwg) * 64u + li;
    if pt >= params.n_points {
        return;
    }
    let m1 = masks[pt * MASK_WORDS];
    let m2 = masks[pt * MASK_WORDS + 1u];
    let keep = kept(pt);
    var g3: array<f32, D3>;
    for (var o = 0u; o < D3; o++) {
        g3[o] = d_outputs[pt * D3 + o];
        if keep {
            d_pre[pt * PS + 2u * H + o] = g3[o];
        }
    }
    var g2: array<f32, H>;
    for (var i = 0u; i < H; i++) {
        var s = 0.0;
        for (var o = 0u; o < D3; o++) {
            s += mlp_weight(W3 + o * H + i) * g3[o];
        }
        g2[i] = select(0.0, s, (m2 & (1u << i)) != 0u);
        if keep {
            d_pre[pt * PS + H + i] = g2[i];
        }
    }
    var g1: array<f32, H>;
    for (var i = 0u; i < H; i++) {
        var s = 0.0;
        for (var o = 0u; o < H; o++) {
            s += mlp_weight(W2 + o * H + i) * g2[o];
        }
        g1[i] = select(0.0, s, (m1 & (1u << i)) != 0u);
        if keep {
            d_pre[pt * PS + i] = g1[i];
        }
    }
    for (var i = 0u; i < D0; i++) {
        var s = 0.0;
        for (var o = 0u; o < H; o++) {
            s += mlp_weight(W1 + o * D0 + i) * g1[o];
        }
        d_inputs[pt * D0 + i] = s;
    }
}
