// VLAD (Jegou et al. 2010) of one image: workgroup k sums, per dimension,
// the residuals to centroid k of the descriptors assigned to it (the host
// lists them word by word: `members[starts[k]..starts[k + 1]]`, so the
// work is one pass over the descriptors, not one per word), applies the
// signed square root (power normalisation), and L2-normalises the block
// (intra-normalisation, Arandjelovic & Zisserman 2013). Descriptors and
// centroids are 128 bytes packed in 32 words. Host and CPU twin:
// src/sfm/retrieval.rs.

#import dispatch

const DIMS: u32 = 128u;

struct Params {
    n: u32,        // descriptors
    clusters: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> desc: array<u32>;
@group(0) @binding(2) var<storage, read> members: array<u32>;
@group(0) @binding(3) var<storage, read> starts: array<u32>;
@group(0) @binding(4) var<storage, read> centroids: array<u32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

var<workgroup> partial: array<f32, 128>;

fn byte_of(w: u32, d: u32) -> f32 {
    return f32((w >> (8u * (d % 4u))) & 0xffu);
}

@compute @workgroup_size(128, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) d: u32) {
    let k = workgroup_linear(wid, nwg);
    // Whole workgroups leave together, so the barriers below stay uniform.
    if k >= params.clusters {
        return;
    }
    let c = byte_of(centroids[k * 32u + d / 4u], d);
    var sum = 0.0;
    for (var m = starts[k]; m < starts[k + 1u]; m++) {
        // Integer residuals: the sum is exact in f32 below 2^24.
        sum += byte_of(desc[members[m] * 32u + d / 4u], d) - c;
    }
    let v = sign(sum) * sqrt(abs(sum));
    partial[d] = v * v;
    workgroupBarrier();
    for (var s = 64u; s > 0u; s >>= 1u) {
        if d < s {
            partial[d] += partial[d + s];
        }
        workgroupBarrier();
    }
    let norm = sqrt(partial[0]);
    out[k * DIMS + d] = select(0.0, v / norm, norm > 0.0);
}
