// One pass of the SSIM window: an 11-tap Gaussian (sigma 1.5) along rows
// (axis 0) or columns (axis 1) of width x height images, four planes to a
// vec4 (common/planes.wgsl), `groups` vec4s per pixel, with zeros past the
// border. Zero padding keeps the blur its own adjoint (the weights are
// symmetric), so the same two passes carry the SSIM gradient back to the
// pixels. Host and CPU reference: src/texture/ssim.rs.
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

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let n = params.width * params.height;
    if i >= n * params.groups {
        return;
    }
    let group = i / n;
    let pix = i % n;
    let x = i32(pix % params.width);
    let y = i32(pix / params.width);
    let base = group * n;
    var s = vec4<f32>(0.0);
    for (var k = -RADIUS; k <= RADIUS; k++) {
        let w = params.weights[u32(k + RADIUS) / 4u][u32(k + RADIUS) % 4u];
        if params.axis == 0u {
            let xx = x + k;
            if xx >= 0 && xx < i32(params.width) {
                s += w * src[base + u32(y) * params.width + u32(xx)];
            }
        } else {
            let yy = y + k;
            if yy >= 0 && yy < i32(params.height) {
                s += w * src[base + u32(yy) * params.width + u32(x)];
            }
        }
    }
    dst[i] = s;
}
