// Bundle adjustment, per-camera sums: one workgroup per camera. Camera c's
// lanes of ba_linearize wrote their partial sums to
// `partials[starts[c]..starts[c + 1]]` (contiguous: the host sorts the
// observations by camera). Thread l sums partials l, l + 64, ..., then a
// tree over the 64 thread sums in workgroup memory: a fixed order, so
// deterministic without atomics.
// Host and CPU twin: src/sfm/bundle/linearize.rs.

#import dispatch
#import ba_layout

const THREADS: u32 = 64u;

struct Params {
    segments: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partials: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> starts: array<u32>;
@group(0) @binding(3) var<storage, read_write> sums: array<vec4<f32>>;

var<workgroup> tree: array<vec4<f32>, THREADS * CAMERA4>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) l: u32) {
    let c = workgroup_linear(wid, nwg);
    // Whole workgroups leave together, so the barriers below stay uniform.
    if c >= params.segments {
        return;
    }
    // Private accumulators (a constant-bound loop LLVM unrolls into
    // registers); workgroup memory only for the tree.
    var acc: array<vec4<f32>, CAMERA4>;
    for (var k = starts[c] + l; k < starts[c + 1u]; k += THREADS) {
        for (var j = 0u; j < CAMERA4; j++) {
            acc[j] += partials[k * CAMERA4 + j];
        }
    }
    for (var j = 0u; j < CAMERA4; j++) {
        tree[l * CAMERA4 + j] = acc[j];
    }
    workgroupBarrier();
    for (var half = THREADS / 2u; half > 0u; half /= 2u) {
        if l < half {
            for (var j = 0u; j < CAMERA4; j++) {
                tree[l * CAMERA4 + j] += tree[(l + half) * CAMERA4 + j];
            }
        }
        workgroupBarrier();
    }
    if l < CAMERA4 {
        sums[c * CAMERA4 + l] = tree[l];
    }
}
