// Six cube faces from an ERP panorama. Host and CPU reference: src/resample/erp_to_cubemap.rs.
// dst holds the faces stacked in order +X, -X, +Y, -Y, +Z, -Z, each
// `view = size + 2 * margin` pixels square: the face's own pinhole
// (f = size / 2) widened by `margin` pixels on every side (0 for a cubemap).
#import dispatch
#import erp
#import cube
#import sample_erp

struct Params {
    src_desc: RasterDesc,
    dst_desc: RasterDesc,
    size: u32,
    masked: u32,
    tiles_x: u32,
    tiles_per_face: u32,
    margin: u32,
    view: u32,
    // the first face of this dispatch (a banded run goes a face at a time)
    first_face: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_face);
    let s = params.size;
    let n = params.view;
    if t.layer >= 6u || t.x >= n || t.y >= n {
        return;
    }
    let m = f32(params.margin);
    let d = face_pixel_dir(params.first_face + t.layer, f32(t.x) - m + 0.5, f32(t.y) - m + 0.5, f32(s));
    let p = erp_project(d, f32(params.src_desc.width), f32(params.src_desc.height));
    if !erp_band_owns(params.src_desc, p) {
        return;
    }
    let v = sample_erp(params.src_desc, p, params.masked != 0u);
    store_dst((t.layer * n + t.y) * n + t.x, v);
}
