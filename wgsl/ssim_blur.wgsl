// One pass of the SSIM window: an 11-tap Gaussian (sigma 1.5) along rows
// (axis 0) or columns (axis 1) of width x height images, four planes to a
// vec4 (common/planes.wgsl), `groups` vec4s per pixel, with zeros past the
// border. Zero padding keeps the blur its own adjoint (the weights are
// symmetric), so the same two passes carry the SSIM gradient back to the
// pixels. Host and CPU reference: src/texture/ssim.rs.
//
// Each invocation writes a run of RUN consecutive pixels along the axis
// from RUN + 10 loads held in registers: on lavapipe a storage load is a
// per-lane scalar loop, and one pixel per invocation (11 loads each) made
// this pass 40% of an optimisation step. The taps are summed in the CPU
// reference's order.
#import dispatch

struct Params {
    width: u32,
    height: u32,
    groups: u32,
    axis: u32,
    // taps -5..5, normalised to sum 1 (the host computes them)
    weights: array<vec4<f32>, 3>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> dst: array<vec4<f32>>;

const RADIUS: i32 = 5;
// Keep in step with RUN in src/texture/ssim.rs (the host's dispatch size).
const RUN: i32 = 8;
const SPAN: i32 = 18; // RUN + 2 * RADIUS

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let w = params.width;
    let h = params.height;
    let along = select(w, h, params.axis == 1u);
    let runs = (along + u32(RUN) - 1u) / u32(RUN);
    // Neighbouring invocations take neighbouring runs of a row, or
    // neighbouring columns of a run of rows, so their loads stay close.
    var run: u32;
    var line: u32;
    var group: u32;
    if params.axis == 0u {
        run = i % runs;
        line = (i / runs) % h;
        group = i / (runs * h);
    } else {
        line = i % w;
        run = (i / w) % runs;
        group = i / (w * runs);
    }
    if group >= params.groups {
        return;
    }
    let base = group * w * h;
    // pixel p along the axis: base + line * w + p (rows), base + p * w + line (columns)
    let first = base + select(line * w, line, params.axis == 1u);
    let step = select(1u, w, params.axis == 1u);
    let start = i32(run) * RUN - RADIUS;
    var win: array<vec4<f32>, SPAN>;
    for (var j = 0; j < SPAN; j++) {
        let p = start + j;
        var v = vec4<f32>(0.0);
        if p >= 0 && p < i32(along) {
            v = src[first + u32(p) * step];
        }
        win[j] = v;
    }
    for (var o = 0; o < RUN; o++) {
        let p = start + RADIUS + o;
        if p >= i32(along) {
            break;
        }
        var s = vec4<f32>(0.0);
        for (var k = 0; k <= 2 * RADIUS; k++) {
            s += params.weights[u32(k) / 4u][u32(k) % 4u] * win[o + k];
        }
        dst[first + u32(p) * step] = s;
    }
}
