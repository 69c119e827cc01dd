// RGBA8 to f32 luminance (Rec. 601 weights, as SIFT implementations use),
// and validity from alpha (> 0.5). Host and CPU reference:
// src/sfm/features/planes.rs.
#import dispatch

struct Params {
    width: u32,
    height: u32,
    layers: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> gray: array<f32>;
@group(0) @binding(3) var<storage, read_write> valid: array<f32>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    if t.layer >= params.layers || t.x >= params.width || t.y >= params.height {
        return;
    }
    let i = (t.layer * params.height + t.y) * params.width + t.x;
    let c = unpack4x8unorm(src[i]);
    gray[i] = 0.299 * c.x + 0.587 * c.y + 0.114 * c.z;
    valid[i] = select(0.0, 1.0, c.w > 0.5);
}
