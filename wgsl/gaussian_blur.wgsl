// One separable pass of a Gaussian blur over stacked f32 planes, clamping
// at the borders. `axis` 0 blurs along x, 1 along y. The normalised weights
// (centre first) come from the host. Host and CPU reference:
// src/sfm/features/planes.rs.
//
// Each invocation writes a run of SEG outputs along the axis from one
// window of SEG + 2 radius inputs held in a private array, so that every
// input is loaded once per run rather than once per tap: loads, not
// arithmetic, bound this kernel (on lavapipe each one is a per-lane
// gather, and one load per tap ran slower than a single CPU core). The
// window's indices are the same in every lane, so reading it needs no
// gather. Each output sums its taps in the CPU reference's
// order, centre first, then the pairs. SEG is planes.rs's BLUR_RUN (a
// kernels test holds the two equal).
#import dispatch

const SEG: u32 = 32u;
const GROUP: u32 = 64u;
// SEG + 2 * the host's largest radius (planes.rs, MAX_RADIUS).
const WINDOW: u32 = 94u;

struct Params {
    width: u32,
    height: u32,
    layers: u32,
    axis: u32,
    radius: u32,
    // runs along the axis: ceil(axis length / SEG)
    runs: u32,
    _pad0: u32,
    _pad1: u32,
    // weights[k] for offsets 0..=radius, four per vec4
    weights: array<vec4<f32>, 8>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

fn weight(k: u32) -> f32 {
    return params.weights[k / 4u][k % 4u];
}

@compute @workgroup_size(GROUP, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = workgroup_linear(wid, nwg) * GROUP + lid.x;
    let w = params.width;
    let h = params.height;
    let runs = params.runs;
    // Along x, neighbouring lanes take neighbouring runs of one row; along
    // y, neighbouring columns, so that each load is one contiguous row.
    var base: u32;
    var start: u32;
    var len: u32;
    var stride: u32;
    if params.axis == 0u {
        let row = i / runs;
        if row >= params.layers * h {
            return;
        }
        base = row * w;
        start = (i % runs) * SEG;
        len = w;
        stride = 1u;
    } else {
        let x = i % w;
        let rest = i / w;
        let layer = rest / runs;
        if layer >= params.layers {
            return;
        }
        base = layer * w * h + x;
        start = (rest % runs) * SEG;
        len = h;
        stride = w;
    }
    let r = params.radius;
    let first = i32(start) - i32(r);
    let last = i32(len) - 1;
    var win: array<f32, WINDOW>;
    for (var j = 0u; j < SEG + 2u * r; j++) {
        win[j] = src[base + u32(clamp(first + i32(j), 0, last)) * stride];
    }
    let n = min(SEG, len - start);
    for (var o = 0u; o < SEG; o++) {
        let c = o + r;
        var acc = weight(0u) * win[c];
        for (var k = 1u; k <= r; k++) {
            acc += weight(k) * (win[c - k] + win[c + k]);
        }
        if o < n {
            dst[base + (start + o) * stride] = acc;
        }
    }
}
