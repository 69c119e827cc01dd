// The texture stage's rasteriser: per pixel of an ERP or pinhole view, the
// mesh face its centre ray hits first, the hit's barycentrics and its
// distance. Ray casting through the BVH rather than edge functions, because
// an ERP view's triangles have curved edges; for a pinhole view the result is
// the same as a rasteriser's. Host and CPU reference: src/texture/raster.rs.
#import dispatch
#import lens
#import bvh

struct Params {
    world_from_cam: mat3x3<f32>,
    center: vec3<f32>,
    // 0: ERP, 1: pinhole
    lens: u32,
    // fx, fy, cx, cy (pinhole; pixel centres at +0.5)
    intrinsics: vec4<f32>,
    width: u32,
    height: u32,
    n_tris: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var nodes: texture_2d_array<u32>;
@group(0) @binding(2) var tris: texture_2d_array<u32>;
// face (NO_HIT for none), then the bits of b1, b2 and the distance
@group(0) @binding(3) var<storage, read_write> frags: array<vec4<u32>>;

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let px = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    if px.layer >= 1u || px.x >= params.width || px.y >= params.height {
        return;
    }
    let x = f32(px.x) + 0.5;
    let y = f32(px.y) + 0.5;
    let ray = lens_ray(params.lens, params.intrinsics, x, y, params.width, params.height);
    let o = params.center;
    let d = params.world_from_cam * ray;
    let hit = trace(o, d, 1e-4, 1e30, false, params.n_tris);
    var out = vec4<u32>(NO_HIT, 0u, 0u, 0u);
    if hit.tri != NO_HIT {
        // Moller-Trumbore's u and v again, for the winning triangle only.
        let tri = load_tri(hit.tri);
        let p = cross(d, tri.e2);
        let inv = 1.0 / dot(tri.e1, p);
        let s = o - tri.v0;
        let b1 = dot(s, p) * inv;
        let b2 = dot(d, cross(s, tri.e1)) * inv;
        out = vec4<u32>(tri.material, bitcast<u32>(b1), bitcast<u32>(b2), bitcast<u32>(hit.t));
    }
    frags[px.y * params.width + px.x] = out;
}
