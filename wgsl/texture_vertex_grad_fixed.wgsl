// How the texture's photometric loss changes as the mesh's vertices move
// along their normals: per pixel, the loss's colour gradient through K_d's
// lookup as the fragment's ray meets the moved face (common/hit_slide.wgsl),
// added into each of the face's corners as a fixed-point integer
// (common/fixed_add.wgsl), so the sums do not depend on the order the
// pixels run in. Host and CPU reference: src/texture/vertex_grad.rs.
//
// Moving corner j by x leaves the ray and moves its hit, relative to the
// face, by -b_j x (b_j its barycentric weight), slid back onto the plane
// along the ray. The visibility does not move (no gradient at silhouettes,
// as with the pose gradient), nor the level of detail.
#import dispatch
#import hit_slide
#import planes
#import fixed_add

struct Params {
    n_pixels: u32,
    // level 0 of the diffuse texture
    width: u32,
    height: u32,
    levels: u32,
    center: vec3<f32>,
    lod_bias: f32,
    // what the sums hold is scale times the gradient (the loss's pixel
    // gradients are small; this keeps them above the fixed point's step)
    scale: f32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> face_uv: array<f32>;
@group(0) @binding(3) var<storage, read> face_verts: array<f32>;
@group(0) @binding(4) var<storage, read> texels: array<f32>;
@group(0) @binding(5) var<storage, read> lod: array<f32>;
// the loss's gradient to the rendered colours, three per pixel
@group(0) @binding(6) var<storage, read> d_rgb: array<f32>;
// photo_compose's planes: a pixel counts where its weight (15) is positive
@group(0) @binding(7) var<storage, read> planes: array<f32>;
// three vertex indices per face, then three floats per vertex: its unit
// normal, the direction it moves along
@group(0) @binding(8) var<storage, read> face_ids: array<u32>;
@group(0) @binding(9) var<storage, read> normals: array<f32>;
// low and high words per vertex (common/fixed_add.wgsl)
@group(0) @binding(10) var<storage, read_write> fixed_sums: array<atomic<u32>>;

fn normal(v: u32) -> vec3<f32> {
    return vec3<f32>(normals[3u * v], normals[3u * v + 1u], normals[3u * v + 2u]);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let n = params.n_pixels;
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= n {
        return;
    }
    let f = frags[i];
    if f.x == 0xffffffffu || !(planes[plane_at(15u, i, n)] > 0.0) {
        return;
    }
    let b1 = bitcast<f32>(f.y);
    let b2 = bitcast<f32>(f.z);
    let h = hit_slide(i, f.x, b1, b2);
    if !h.ok {
        return;
    }
    let dl = vec3<f32>(d_rgb[3u * i], d_rgb[3u * i + 1u], d_rgb[3u * i + 2u]);
    // dL/dx for a motion x of the hit.
    let r = vec3<f32>(
        dot(dl, column(h.slide, h.grad, vec3<f32>(1.0, 0.0, 0.0))),
        dot(dl, column(h.slide, h.grad, vec3<f32>(0.0, 1.0, 0.0))),
        dot(dl, column(h.slide, h.grad, vec3<f32>(0.0, 0.0, 1.0))),
    );
    let b = array<f32, 3>(1.0 - b1 - b2, b1, b2);
    for (var k = 0u; k < 3u; k++) {
        let v = face_ids[3u * f.x + k];
        fixed_add(v, -params.scale * b[k] * dot(r, normal(v)));
    }
}
