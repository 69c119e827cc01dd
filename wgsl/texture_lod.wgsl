// Level of detail per fragment for trilinear lookups: log2 of the texels a
// pixel's footprint covers, along one side. The footprint is the pixel's
// solid angle spread over the surface at the hit's distance and incidence,
// times the face's texel density, isotropic (the geometric mean of the two
// axes rather than the longer one GPUs take: sharper, at some aliasing at
// grazing angles, where the incidence is also capped). Ray-cast fragments
// carry no screen-space derivatives, so this stands in for nvdiffrast's
// uv derivatives. Host and CPU reference: src/texture/lod.rs.
#import dispatch
#import lens

struct Params {
    world_from_cam: mat3x3<f32>,
    // 0: ERP, 1: pinhole
    lens: u32,
    width: u32,
    height: u32,
    n_faces: u32,
    intrinsics: vec4<f32>,
}

// |cos| of the incidence is clamped here: 16:1 is the most a footprint is
// stretched.
const MIN_COS: f32 = 0.0625;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
// per face: the unit normal, then level-0 texels per square metre
@group(0) @binding(2) var<storage, read> faces: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> lod: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.width * params.height {
        return;
    }
    let f = frags[i];
    if f.x >= params.n_faces {
        lod[i] = 0.0;
        return;
    }
    let x = f32(i % params.width) + 0.5;
    let y = f32(i / params.width) + 0.5;
    let ray = lens_ray(params.lens, params.intrinsics, x, y, params.width, params.height);
    var omega: f32;
    if params.lens == 0u {
        omega = (TAU / f32(params.width)) * (PI / params.intrinsics.y) * sqrt(max(0.0, 1.0 - ray.y * ray.y));
    } else {
        omega = ray.z * ray.z * ray.z / abs(params.intrinsics.x * params.intrinsics.y);
    }
    let face = faces[f.x];
    let cos_i = max(abs(dot(params.world_from_cam * ray, face.xyz)), MIN_COS);
    let t = bitcast<f32>(f.w);
    let texels = omega * t * t * face.w / cos_i;
    lod[i] = 0.5 * log2(max(texels, 1.0));
}
