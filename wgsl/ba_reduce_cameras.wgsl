// Bundle adjustment, per-camera sums: one workgroup per camera. Thread l
// sums observations l, l + 64, ... of the camera's list
// `members[starts[c]..starts[c + 1]]`, then a tree over the 64 partial
// sums in workgroup memory: a fixed order, so deterministic without
// atomics. A camera sees thousands of observations, so one thread per
// camera (as ba_reduce_points does for points) would leave the GPU idle.
// Host and CPU twin: src/sfm/bundle/linearize.rs.

#import dispatch
#import ba_layout

const WIDTH: u32 = CAMERA4; // vec4s, from word JCC = 0 of a block
const THREADS: u32 = 64u;

struct Params {
    segments: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> blocks: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> members: array<u32>;
@group(0) @binding(3) var<storage, read> starts: array<u32>;
@group(0) @binding(4) var<storage, read_write> sums: array<vec4<f32>>;

var<workgroup> partial: array<vec4<f32>, THREADS * WIDTH>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) l: u32) {
    let c = workgroup_linear(wid, nwg);
    // Whole workgroups leave together, so the barriers below stay uniform.
    if c >= params.segments {
        return;
    }
    // Private accumulators (a constant-bound loop LLVM unrolls into
    // registers); workgroup memory only for the tree.
    var acc: array<vec4<f32>, WIDTH>;
    for (var k = starts[c] + l; k < starts[c + 1u]; k += THREADS) {
        let base = members[k] * BLOCK4;
        for (var j = 0u; j < WIDTH; j++) {
            acc[j] += blocks[base + j];
        }
    }
    for (var j = 0u; j < WIDTH; j++) {
        partial[l * WIDTH + j] = acc[j];
    }
    workgroupBarrier();
    for (var half = THREADS / 2u; half > 0u; half /= 2u) {
        if l < half {
            for (var j = 0u; j < WIDTH; j++) {
                partial[l * WIDTH + j] += partial[(l + half) * WIDTH + j];
            }
        }
        workgroupBarrier();
    }
    if l < WIDTH {
        sums[c * WIDTH + l] = partial[l];
    }
}
