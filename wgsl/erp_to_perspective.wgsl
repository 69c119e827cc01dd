// A pinhole view rendered from an ERP panorama. Host and CPU reference:
// src/resample/erp_to_perspective.rs. `pano_from_cam` rotates view rays into
// the panorama's camera frame.
#import dispatch
#import erp
#import sample_erp

struct Params {
    pano_from_cam: mat3x3<f32>,
    src_desc: RasterDesc,
    dst_desc: RasterDesc,
    // fx, fy, cx, cy (pixel centres at +0.5)
    intrinsics: vec4<f32>,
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
    let k = params.intrinsics;
    let ray = vec3<f32>((f32(t.x) + 0.5 - k.z) / k.x, (f32(t.y) + 0.5 - k.w) / k.y, 1.0);
    let p = erp_project(params.pano_from_cam * ray, f32(params.src_desc.width), f32(params.src_desc.height));
    store_dst(t.y * dd.width + t.x, sample_erp(params.src_desc, p, params.masked != 0u));
}
