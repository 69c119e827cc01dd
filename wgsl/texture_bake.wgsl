// Texture baking from one panorama: each texel whose face was given this
// view (by the view selection) takes the panorama's colour where its
// surface point projects, with the mask's coverage in alpha, unless the
// mesh hides the point from the view (a shadow ray through the BVH) or an
// earlier pass wrote it. The texel's point comes from its face and
// barycentrics in the atlas. Host and CPU reference: src/texture/bake.rs.
#import dispatch
#import erp
#import sample_erp
#import bvh

struct Params {
    // cam_from_world rows: (R row k, t_k), as Pose::gpu_rows
    pose: array<vec4<f32>, 3>,
    center: vec3<f32>,
    n_tris: u32,
    src_desc: RasterDesc,
    n_texels: u32,
    view: u32,
    masked: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// face (0xffffffff: none), then the bits of b1 and b2, and a spare word
@group(0) @binding(1) var<storage, read> texel_frags: array<vec4<u32>>;
// three vertex indices per face
@group(0) @binding(2) var<storage, read> faces: array<u32>;
// x, y, z per vertex
@group(0) @binding(3) var<storage, read> vertices: array<f32>;
// the view each face takes its colour from
@group(0) @binding(4) var<storage, read> labels: array<u32>;
@group(0) @binding(5) var nodes: texture_2d_array<u32>;
@group(0) @binding(6) var tris: texture_2d_array<u32>;
@group(0) @binding(7) var<storage, read> src: array<u32>;
// r, g, b, coverage per texel, as f32 bits; texels of other views, and
// texels with a coverage already, are left as they are
@group(0) @binding(8) var<storage, read_write> dst: array<u32>;

fn vertex(i: u32) -> vec3<f32> {
    return vec3<f32>(vertices[3u * i], vertices[3u * i + 1u], vertices[3u * i + 2u]);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n_texels {
        return;
    }
    let f = texel_frags[i];
    if f.x == 0xffffffffu || labels[f.x] != params.view || dst[4u * i + 3u] != 0u {
        return;
    }
    let b1 = bitcast<f32>(f.y);
    let b2 = bitcast<f32>(f.z);
    let p = (1.0 - b1 - b2) * vertex(faces[3u * f.x]) + b1 * vertex(faces[3u * f.x + 1u]) + b2 * vertex(faces[3u * f.x + 2u]);
    let q = vec4<f32>(p, 1.0);
    let c = vec3<f32>(dot(params.pose[0], q), dot(params.pose[1], q), dot(params.pose[2], q));
    let d = params.src_desc;
    let px = erp_project(c, f32(d.width), f32(d.height));
    // A panorama bound in row bands: another band's texel (before the
    // shadow ray, which each band would otherwise trace again).
    if !erp_band_owns(d, px) {
        return;
    }
    // Hidden: something lies between the camera and the point (the last
    // millimetre, and 0.1%, spared for the point's own face).
    let to_p = p - params.center;
    let dist = length(to_p);
    if trace(params.center, to_p / dist, 1e-4, dist * 0.999 - 1e-3, true, params.n_tris).tri != NO_HIT {
        return;
    }
    let s = sample_erp(d, px, params.masked != 0u);
    let a = select(1.0, s.w, params.masked != 0u);
    dst[4u * i] = bitcast<u32>(s.x);
    dst[4u * i + 1u] = bitcast<u32>(s.y);
    dst[4u * i + 2u] = bitcast<u32>(s.z);
    dst[4u * i + 3u] = bitcast<u32>(a);
}
