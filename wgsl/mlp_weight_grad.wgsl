// MLP weight gradients, one invocation per (segment of points, block of
// BO outputs x BI inputs of one layer): the sums over the segment's points
// of d_pre (of the block's layer) times the layer's input (1 for the bias
// column, i = din), in point order. A block reads BO + BI values per point
// for BO * BI products: on llvmpipe every storage load in a loop is a
// per-lane scalar loop, and one parameter per invocation (two loads per
// product) took four times as long. (A 16 x 16 tile staged
// in workgroup memory was slower still: barriers are dear there.)
// mlp_grad_reduce.wgsl sums the segments in order: the result is
// deterministic, with no atomics. Host and CPU reference:
// src/nn/mlp.rs.
//
// With a point stride k > 1 the sums run over every k-th point only (the
// segments over those): an estimate of the full sum over k, for batches
// so large that a subsample of them fixes a small network's gradient (the
// texture optimisation's specular network sees every pixel of a view).
#import dispatch
#import mlp

struct GradParams {
    net: MlpParams,
    // Points per segment.
    segment: u32,
    segments: u32,
    // Every point_stride-th point is summed (0 or 1: all of them).
    point_stride: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: GradParams;
@group(0) @binding(1) var<storage, read> inputs: array<f32>;
@group(0) @binding(2) var<storage, read> hidden: array<f32>;
@group(0) @binding(3) var<storage, read> d_pre: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

const BO: u32 = 8u;
const BI: u32 = 8u;

// Blocks of layer k: output rows by input columns (the bias is column din).
fn blocks_of(net: MlpParams, k: u32) -> vec2<u32> {
    return vec2((mlp_dim(net, k + 1u) + BO - 1u) / BO, (mlp_dim(net, k) + BI) / BI);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let net = params.net;
    var total = 0u;
    for (var k = 0u; k < net.layers; k++) {
        let b = blocks_of(net, k);
        total += b.x * b.y;
    }
    let item = workgroup_linear(wid, nwg) * 64u + li;
    if item >= total * params.segments {
        return;
    }
    let seg = item / total;
    var blk = item % total;
    // The block's layer k, with its parameter offset and the offsets of
    // its d_pre and of its input among the hidden activations.
    var k = 0u;
    var off = 0u;
    var pre_at = 0u;
    var in_at = 0u;
    loop {
        let b = blocks_of(net, k);
        if blk < b.x * b.y {
            break;
        }
        blk -= b.x * b.y;
        off += mlp_dim(net, k + 1u) * (mlp_dim(net, k) + 1u);
        if k > 0u {
            in_at += mlp_dim(net, k);
        }
        pre_at += mlp_dim(net, k + 1u);
        k++;
    }
    let din = mlp_dim(net, k);
    let dout = mlp_dim(net, k + 1u);
    let cols = blocks_of(net, k).y;
    let o0 = (blk / cols) * BO;
    let i0 = (blk % cols) * BI;
    let no = min(BO, dout - o0);
    let ni = min(BI, din + 1u - i0);
    let hstride = mlp_hidden_total(net);
    let pstride = hstride + mlp_dim(net, net.layers);
    let d0 = mlp_dim(net, 0u);
    let ps = max(params.point_stride, 1u);
    let q_end = min((seg + 1u) * params.segment, (net.n_points + ps - 1u) / ps);
    var s: array<array<f32, BI>, BO>;
    for (var q = seg * params.segment; q < q_end; q++) {
        let p = q * ps;
        var g: array<f32, BO>;
        var x: array<f32, BI>;
        for (var a = 0u; a < BO; a++) {
            g[a] = select(0.0, d_pre[p * pstride + pre_at + o0 + a], a < no);
        }
        for (var b = 0u; b < BI; b++) {
            let i = i0 + b;
            var v = select(0.0, 1.0, i == din);
            if i < din {
                if k == 0u {
                    v = inputs[p * d0 + i];
                } else {
                    v = hidden[p * hstride + in_at + i];
                }
            }
            x[b] = v;
        }
        for (var a = 0u; a < BO; a++) {
            for (var b = 0u; b < BI; b++) {
                s[a][b] += g[a] * x[b];
            }
        }
    }
    let total_params = mlp_offset(net, net.layers);
    for (var a = 0u; a < no; a++) {
        for (var b = 0u; b < ni; b++) {
            let i = i0 + b;
            let j = select(off + (o0 + a) * din + i, off + dout * din + o0 + a, i == din);
            partials[seg * total_params + j] = s[a][b];
        }
    }
}
