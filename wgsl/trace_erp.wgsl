// Renders one ERP panorama of a triangle scene: BVH ray casts, procedural
// materials, direct light from point lights with shadow rays, a Blinn-Phong
// specular term, and supersampling. Also writes the centre ray's distance
// and world normal. Host and CPU reference: src/synthetic/trace.rs.
#import dispatch
#import erp
#import bvh
#import materials
#import pack

struct Light {
    pos: vec3<f32>,
    _p0: u32,
    intensity: vec3<f32>,
    _p1: u32,
}

struct Params {
    world_from_cam: mat3x3<f32>,
    center: vec3<f32>,
    n_lights: u32,
    width: u32,
    height: u32,
    supersample: u32,
    n_tris: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    ambient: f32,
    exposure: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var nodes: texture_2d_array<u32>;
@group(0) @binding(2) var tris: texture_2d_array<u32>;
@group(0) @binding(3) var<storage, read> materials: array<Material>;
@group(0) @binding(4) var<storage, read> lights: array<Light>;
@group(0) @binding(5) var<storage, read_write> color: array<u32>;
@group(0) @binding(6) var<storage, read_write> depth: array<f32>;
@group(0) @binding(7) var<storage, read_write> normal: array<f32>;

// Lights whose unshadowed irradiance falls below this are skipped.
const LIGHT_CUTOFF: f32 = 0.03;

fn oriented_normal(tri: Tri, d: vec3<f32>) -> vec3<f32> {
    let n = normalize(cross(tri.e1, tri.e2));
    return select(n, -n, dot(n, d) > 0.0);
}

fn shade(o: vec3<f32>, d: vec3<f32>) -> vec3<f32> {
    let hit = trace(o, d, 1e-4, 1e30, false, params.n_tris);
    if hit.tri == NO_HIT {
        return vec3<f32>(0.0);
    }
    let tri = load_tri(hit.tri);
    let p = o + d * hit.t;
    let n = oriented_normal(tri, d);
    let m = materials[tri.material];
    let a = albedo(m, p, n);
    if m.kind == MAT_EMISSIVE {
        return a;
    }
    var c = a * params.ambient;
    let pe = p + n * 1e-3;
    for (var i = 0u; i < params.n_lights; i++) {
        let light = lights[i];
        let to_l = light.pos - pe;
        let dist2 = dot(to_l, to_l);
        let dist = sqrt(dist2);
        let l = to_l / dist;
        let ndl = dot(n, l);
        let strength = max(max(light.intensity.x, light.intensity.y), light.intensity.z) / dist2;
        if ndl <= 0.0 || strength < LIGHT_CUTOFF {
            continue;
        }
        if trace(pe, l, 1e-4, dist - 1e-3, true, params.n_tris).tri != NO_HIT {
            continue;
        }
        var contrib = a * ndl;
        if m.ks > 0.0 {
            let h = normalize(l - d);
            contrib += vec3<f32>(m.ks * pow(max(dot(n, h), 0.0), m.shininess));
        }
        c += light.intensity * contrib / dist2;
    }
    return c;
}

fn tonemap(c: vec3<f32>) -> vec3<f32> {
    return pow(vec3<f32>(1.0) - exp(-c * params.exposure), vec3<f32>(1.0 / 2.2));
}

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    if t.layer >= 1u || t.x >= params.width || t.y >= params.height {
        return;
    }
    let w = f32(params.width);
    let h = f32(params.height);
    let s = params.supersample;
    var acc = vec3<f32>(0.0);
    for (var sy = 0u; sy < s; sy++) {
        for (var sx = 0u; sx < s; sx++) {
            let x = f32(t.x) + (f32(sx) + 0.5) / f32(s);
            let y = f32(t.y) + (f32(sy) + 0.5) / f32(s);
            let d = params.world_from_cam * erp_bearing(x, y, w, h);
            acc += shade(params.center, d);
        }
    }
    let i = t.y * params.width + t.x;
    color[i] = pack_rgba8(vec4<f32>(tonemap(acc / f32(s * s)), 1.0));
    let d = params.world_from_cam * erp_bearing(f32(t.x) + 0.5, f32(t.y) + 0.5, w, h);
    let hit = trace(params.center, d, 1e-4, 1e30, false, params.n_tris);
    var dist = 0.0;
    var nrm = vec3<f32>(0.0);
    if hit.tri != NO_HIT {
        dist = hit.t;
        nrm = oriented_normal(load_tri(hit.tri), d);
    }
    depth[i] = dist;
    normal[3u * i] = nrm.x;
    normal[3u * i + 1u] = nrm.y;
    normal[3u * i + 2u] = nrm.z;
}
