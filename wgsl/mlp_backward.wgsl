// MLP backward, one point per invocation: from d_outputs and the stored
// hidden activations, each layer's pre-activation gradient
// d_pre[point][sum of widths after the input] (mlp_weight_grad.wgsl reduces
// them into weight gradients) and the input gradient d_inputs[point][dims[0]].
// Host and CPU reference: src/nn/mlp.rs.
#import dispatch
#import mlp
#import mlp_weights

@group(0) @binding(0) var<uniform> params: MlpParams;
@group(0) @binding(2) var<storage, read> hidden: array<f32>;
@group(0) @binding(3) var<storage, read> d_outputs: array<f32>;
@group(0) @binding(4) var<storage, read_write> d_pre: array<f32>;
@group(0) @binding(5) var<storage, read_write> d_inputs: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let pt = workgroup_linear(wid, nwg) * 64u + li;
    if pt >= params.n_points {
        return;
    }
    let hstride = mlp_hidden_total(params);
    let pstride = hstride + mlp_dim(params, params.layers);
    // g holds the current layer's d_pre; layers are walked from the last.
    var g: array<f32, 64>;
    var next: array<f32, 64>;
    let dl = mlp_dim(params, params.layers);
    for (var o = 0u; o < dl; o++) {
        g[o] = d_outputs[pt * dl + o];
        d_pre[pt * pstride + hstride + o] = g[o];
    }
    var hend = hstride;
    for (var kk = params.layers; kk > 0u; kk--) {
        let k = kk - 1u;
        let din = mlp_dim(params, k);
        let dout = mlp_dim(params, k + 1u);
        let off = mlp_offset(params, k);
        // Gradient with respect to this layer's input.
        for (var i = 0u; i < din; i++) {
            var s = 0.0;
            for (var o = 0u; o < dout; o++) {
                s += mlp_weight(off + o * din + i) * g[o];
            }
            next[i] = s;
        }
        if k == 0u {
            for (var i = 0u; i < din; i++) {
                d_inputs[pt * din + i] = next[i];
            }
        } else {
            // The input is hidden layer k - 1 (width din), stored just before hend.
            let hstart = hend - din;
            for (var i = 0u; i < din; i++) {
                let h = hidden[pt * hstride + hstart + i];
                g[i] = next[i] * mlp_act_grad(params, h);
                d_pre[pt * pstride + hstart + i] = g[i];
            }
            hend = hstart;
        }
    }
}
