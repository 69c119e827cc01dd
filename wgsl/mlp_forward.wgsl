// MLP forward, one point per invocation: inputs[point][dims[0]] ->
// outputs[point][dims[layers]], and the hidden activations (for the
// backward pass) in hidden[point][sum of hidden widths]. Host and CPU
// reference: src/nn/mlp.rs.
#import dispatch
#import mlp
#import mlp_weights

@group(0) @binding(0) var<uniform> params: MlpParams;
@group(0) @binding(2) var<storage, read> inputs: array<f32>;
@group(0) @binding(3) var<storage, read_write> outputs: array<f32>;
@group(0) @binding(4) var<storage, read_write> hidden: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let pt = workgroup_linear(wid, nwg) * 64u + li;
    if pt >= params.n_points {
        return;
    }
    var a: array<f32, 64>;
    var b: array<f32, 64>;
    let d0 = mlp_dim(params, 0u);
    for (var i = 0u; i < d0; i++) {
        a[i] = inputs[pt * d0 + i];
    }
    let stride = mlp_hidden_total(params);
    var hbase = pt * stride;
    var off = 0u;
    for (var k = 0u; k < params.layers; k++) {
        let din = mlp_dim(params, k);
        let dout = mlp_dim(params, k + 1u);
        let last = k + 1u == params.layers;
        for (var o = 0u; o < dout; o++) {
            var z = mlp_weight(off + dout * din + o);
            for (var i = 0u; i < din; i++) {
                z += mlp_weight(off + o * din + i) * a[i];
            }
            if last {
                outputs[pt * dout + o] = z;
            } else {
                let h = mlp_act(params, z);
                b[o] = h;
                hidden[hbase + o] = h;
            }
        }
        if !last {
            for (var o = 0u; o < dout; o++) {
                a[o] = b[o];
            }
            hbase += dout;
        }
        off += dout * (din + 1u);
    }
}
