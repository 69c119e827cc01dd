// Every second pixel of stacked f32 planes: the next SIFT octave starts from
// a level blurred to twice the base scale, so no further filtering is needed.
// Host and CPU reference: src/sfm/features/planes.rs.
#import dispatch

struct Params {
    src_width: u32,
    src_height: u32,
    width: u32,
    height: u32,
    layers: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    if t.layer >= params.layers || t.x >= params.width || t.y >= params.height {
        return;
    }
    let s = src[(t.layer * params.src_height + 2u * t.y) * params.src_width + 2u * t.x];
    dst[(t.layer * params.height + t.y) * params.width + t.x] = s;
}
