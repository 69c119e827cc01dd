// Exclusive prefix sum of u32 words, in place, one block of 1024 words per
// workgroup (256 invocations x 4 words), writing each block's total to
// block_sums. The host scans block_sums the same way and adds them back with
// scan_add.wgsl. Host and CPU reference: src/gpu/scan.rs.
#import dispatch

struct Params {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> block_sums: array<u32>;

const THREADS: u32 = 256u;
const PER_THREAD: u32 = 4u;

var<workgroup> partial: array<u32, 256>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let block = workgroup_linear(wid, nwg);
    let base = block * THREADS * PER_THREAD + li * PER_THREAD;
    var v: array<u32, 4>;
    var own = 0u;
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = base + k;
        if i < params.n {
            v[k] = data[i];
        }
        own += v[k];
    }
    partial[li] = own;
    workgroupBarrier();
    // Hillis-Steele over the 256 partial sums: log2(256) steps.
    for (var off = 1u; off < THREADS; off <<= 1u) {
        var add = 0u;
        if li >= off {
            add = partial[li - off];
        }
        workgroupBarrier();
        partial[li] += add;
        workgroupBarrier();
    }
    var run = partial[li] - own;
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = base + k;
        if i < params.n {
            data[i] = run;
        }
        run += v[k];
    }
    if li == THREADS - 1u {
        block_sums[block] = partial[li];
    }
}
