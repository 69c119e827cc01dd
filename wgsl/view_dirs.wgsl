// Each pixel's world-space viewing direction (unit, from the camera centre
// through the pixel), written into three slots of a wider record: the
// specular network reads (K_s, direction). ERP or pinhole lens, the
// conventions of raster_mesh.wgsl. Host and CPU reference:
// src/texture/specular.rs.
#import dispatch
#import lens

struct Params {
    world_from_cam: mat3x3<f32>,
    // 0: ERP, 1: pinhole
    lens: u32,
    width: u32,
    height: u32,
    // values per pixel in `out`, and the first of the three written
    stride: u32,
    intrinsics: vec4<f32>,
    offset: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.width * params.height {
        return;
    }
    let x = f32(i % params.width) + 0.5;
    let y = f32(i / params.width) + 0.5;
    let ray = lens_ray(params.lens, params.intrinsics, x, y, params.width, params.height);
    let d = normalize(params.world_from_cam * ray);
    let o = i * params.stride + params.offset;
    out[o] = d.x;
    out[o + 1u] = d.y;
    out[o + 2u] = d.z;
}
