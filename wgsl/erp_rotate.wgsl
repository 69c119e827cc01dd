// An ERP panorama seen from a turned camera: destination pixel d shows the
// source along `src_from_dst * bearing(d)`. Host and CPU reference:
// src/resample/erp_rotate.rs. Levelling a tilted panorama is one such turn.
#import dispatch
#import erp
#import sample_erp

struct Params {
    src_from_dst: mat3x3<f32>,
    src_desc: RasterDesc,
    dst_desc: RasterDesc,
    masked: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    let dd = params.dst_desc;
    if t.layer >= 1u || t.x >= dd.width || t.y >= dd.height {
        return;
    }
    let ray = erp_bearing(f32(t.x) + 0.5, f32(t.y) + 0.5, f32(dd.width), f32(dd.height));
    let p = erp_project(params.src_from_dst * ray, f32(params.src_desc.width), f32(params.src_desc.height));
    store_dst(t.y * dd.width + t.x, sample_erp(params.src_desc, p, params.masked != 0u));
}
