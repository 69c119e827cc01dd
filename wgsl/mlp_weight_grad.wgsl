// MLP weight gradients, one invocation per (segment of points, parameter):
// the sum over the segment's points of d_pre (of the parameter's layer)
// times the layer's input (or 1 for a bias), in point order. Consecutive
// invocations are consecutive parameters, so they read one point's inputs
// side by side. mlp_grad_reduce.wgsl sums the segments in order: the result
// is deterministic, with no atomics. (A 16 x 16 tiled product staged in
// workgroup memory was 1.7x slower on lavapipe, where barriers are dear.)
// Host and CPU reference: src/geometry/mlp.rs.
#import dispatch
#import mlp

struct GradParams {
    net: MlpParams,
    // Points per segment.
    segment: u32,
    segments: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: GradParams;
@group(0) @binding(1) var<storage, read> inputs: array<f32>;
@group(0) @binding(2) var<storage, read> hidden: array<f32>;
@group(0) @binding(3) var<storage, read> d_pre: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let net = params.net;
    let total = mlp_offset(net, net.layers);
    let item = workgroup_linear(wid, nwg) * 64u + li;
    if item >= total * params.segments {
        return;
    }
    let seg = item / total;
    let j = item % total;
    // The parameter's layer k, output o and input i (din = bias).
    var k = 0u;
    var off = 0u;
    var din = mlp_dim(net, 0u);
    var dout = mlp_dim(net, 1u);
    // Offsets of layer k's d_pre and of its input among the hidden activations.
    var pre_at = 0u;
    var in_at = 0u;
    loop {
        din = mlp_dim(net, k);
        dout = mlp_dim(net, k + 1u);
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
    let hstride = mlp_hidden_total(net);
    let pstride = hstride + mlp_dim(net, net.layers);
    let d0 = mlp_dim(net, 0u);
    let p_end = min((seg + 1u) * params.segment, net.n_points);
    var s = 0.0;
    for (var p = seg * params.segment; p < p_end; p++) {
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
    partials[seg * total + j] = s;
}
