// MLP weight gradients, one invocation per parameter: the sum over points
// of d_pre (of the parameter's layer) times the layer's input (or 1 for a
// bias), in point order, so the result is deterministic. Host and CPU
// reference: src/geometry/mlp.rs.
#import dispatch
#import mlp

@group(0) @binding(0) var<uniform> params: MlpParams;
@group(0) @binding(1) var<storage, read> inputs: array<f32>;
@group(0) @binding(2) var<storage, read> hidden: array<f32>;
@group(0) @binding(3) var<storage, read> d_pre: array<f32>;
@group(0) @binding(4) var<storage, read_write> d_weights: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let j = workgroup_linear(wid, nwg) * 64u + li;
    let total = mlp_offset(params, params.layers);
    if j >= total {
        return;
    }
    // Find the parameter's layer k, output o and input i (din = bias).
    var k = 0u;
    var off = 0u;
    var din = mlp_dim(params, 0u);
    var dout = mlp_dim(params, 1u);
    // Offsets of layer k's d_pre and of its input among the hidden activations.
    var pre_at = 0u;
    var in_at = 0u;
    loop {
        din = mlp_dim(params, k);
        dout = mlp_dim(params, k + 1u);
        let size = dout * (din + 1u);
        if j < off + size {
            break;
        }
        off += size;
        if k > 0u {
            in_at += din;
        }
        pre_at += dout;
        k++;
    }
    let local = j - off;
    var o: u32;
    var i: u32;
    if local < dout * din {
        o = local / din;
        i = local % din;
    } else {
        o = local - dout * din;
        i = din;
    }
    let hstride = mlp_hidden_total(params);
    let pstride = hstride + mlp_dim(params, params.layers);
    let d0 = mlp_dim(params, 0u);
    var s = 0.0;
    for (var p = 0u; p < params.n_points; p++) {
        let g = d_pre[p * pstride + pre_at + o];
        var x = 1.0;
        if i < din {
            if k == 0u {
                x = inputs[p * d0 + i];
            } else {
                x = hidden[p * hstride + in_at + i];
            }
        }
        s += g * x;
    }
    d_weights[j] = s;
}
