// One separable pass of a Gaussian blur over stacked f32 planes, clamping
// at the borders. `axis` 0 blurs along x, 1 along y. The normalised weights
// (centre first) come from the host. Host and CPU reference:
// src/sfm/features/planes.rs.
#import dispatch

struct Params {
    width: u32,
    height: u32,
    layers: u32,
    axis: u32,
    radius: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _pad: u32,
    // weights[k] for offsets 0..=radius, four per vec4
    weights: array<vec4<f32>, 8>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

fn weight(k: u32) -> f32 {
    return params.weights[k / 4u][k % 4u];
}

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    let w = params.width;
    let h = params.height;
    if t.layer >= params.layers || t.x >= w || t.y >= h {
        return;
    }
    let base = t.layer * w * h;
    let r = i32(params.radius);
    var acc = weight(0u) * src[base + t.y * w + t.x];
    // The axis test stays outside the tap loops: a branch inside them costs
    // several times over on SIMD drivers that do not hoist it.
    if params.axis == 0u {
        let row = base + t.y * w;
        for (var k = 1; k <= r; k++) {
            let x0 = u32(clamp(i32(t.x) - k, 0, i32(w) - 1));
            let x1 = u32(clamp(i32(t.x) + k, 0, i32(w) - 1));
            acc += weight(u32(k)) * (src[row + x0] + src[row + x1]);
        }
    } else {
        for (var k = 1; k <= r; k++) {
            let y0 = u32(clamp(i32(t.y) - k, 0, i32(h) - 1));
            let y1 = u32(clamp(i32(t.y) + k, 0, i32(h) - 1));
            acc += weight(u32(k)) * (src[base + y0 * w + t.x] + src[base + y1 * w + t.x]);
        }
    }
    dst[base + t.y * w + t.x] = acc;
}
