// How the texture's photometric loss changes with a panorama's pose: per
// pixel, the Jacobian of its rendered diffuse colour with respect to a
// rigid correction of the panorama (a turn w about its centre and a shift
// tau, world frame: rays start at c + tau along exp(w) d), and from it the
// loss gradient g = sum d_rgb . J and an IRLS metric of the L1 term,
// H = sum l1_scale / max(|r|, floor) J^T J. Each workgroup writes its sums
// (6 of g, 21 of H's upper triangle) to `partials`; texture_pose_sum.wgsl
// adds them up. Host and CPU reference: src/texture/pose_grad.rs.
//
// The fragment's face and hit stay; what moves is where the ray meets that
// face's plane, and so the uv and the texel lookup. The visibility does not
// move (no gradient at silhouettes, as nvdiffrast's rasterise without its
// antialiasing pass).
#import dispatch
#import hit_slide
#import planes

struct Params {
    n_pixels: u32,
    // level 0 of the diffuse texture
    width: u32,
    height: u32,
    levels: u32,
    center: vec3<f32>,
    // added to each pixel's level of detail: a coarser texture's gradient
    // reaches farther (coarse to fine)
    lod_bias: f32,
    l1_scale: f32,
    // residuals under this count as this (an L1 IRLS weight's floor)
    floor: f32,
    _p0: u32,
    _p1: u32,
}

const SUMS: u32 = 27u;
const GROUP: u32 = 64u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
// six per face, (u, v) of its corners (texel.wgsl)
@group(0) @binding(2) var<storage, read> face_uv: array<f32>;
// nine per face: v0, e1 = v1 - v0, e2 = v2 - v0 (world)
@group(0) @binding(3) var<storage, read> face_verts: array<f32>;
@group(0) @binding(4) var<storage, read> texels: array<f32>;
@group(0) @binding(5) var<storage, read> lod: array<f32>;
// the loss's gradient to the rendered colours, three per pixel
@group(0) @binding(6) var<storage, read> d_rgb: array<f32>;
// photo_compose's planes: the render (x), the target (y), the weight (15)
@group(0) @binding(7) var<storage, read> planes: array<f32>;
@group(0) @binding(8) var<storage, read_write> partials: array<f32>;

var<workgroup> sums: array<f32, 1728>;

// What one pixel adds: the Jacobian's six columns over the channels, the
// loss's colour gradient and the L1 term's weights.
struct Pixel {
    j0: vec3<f32>,
    j1: vec3<f32>,
    j2: vec3<f32>,
    j3: vec3<f32>,
    j4: vec3<f32>,
    j5: vec3<f32>,
    dl: vec3<f32>,
    w: vec3<f32>,
}

fn pixel(i: u32, face: u32, b1: f32, b2: f32) -> Pixel {
    let n = params.n_pixels;
    let z = vec3<f32>(0.0);
    var out = Pixel(z, z, z, z, z, z, z, z);
    let h = hit_slide(i, face, b1, b2);
    if !h.ok {
        return out;
    }
    let s = h.slide;
    let g = h.grad;
    let q = h.q;
    // The turns about the axes (e_k x q), then the shifts (e_k).
    out.j0 = column(s, g, vec3<f32>(0.0, -q.z, q.y));
    out.j1 = column(s, g, vec3<f32>(q.z, 0.0, -q.x));
    out.j2 = column(s, g, vec3<f32>(-q.y, q.x, 0.0));
    out.j3 = column(s, g, vec3<f32>(1.0, 0.0, 0.0));
    out.j4 = column(s, g, vec3<f32>(0.0, 1.0, 0.0));
    out.j5 = column(s, g, vec3<f32>(0.0, 0.0, 1.0));
    let x = vec3<f32>(planes[plane_at(0u, i, n)], planes[plane_at(5u, i, n)], planes[plane_at(10u, i, n)]);
    let y = vec3<f32>(planes[plane_at(1u, i, n)], planes[plane_at(6u, i, n)], planes[plane_at(11u, i, n)]);
    out.w = params.l1_scale / max(abs(x - y), vec3<f32>(params.floor));
    out.dl = vec3<f32>(d_rgb[3u * i], d_rgb[3u * i + 1u], d_rgb[3u * i + 2u]);
    return out;
}

// Pixels per invocation, summed in registers before the workgroup's sums:
// the shared-memory sums cost as much as a pixel's own work.
const PER: u32 = 4u;

// The pixel's terms added to acc: the gradient's six, then H's upper
// triangle row by row (sum over the channels of w J_a J_b).
fn add(acc: ptr<function, array<f32, 27>>, p: Pixel) {
    (*acc)[0] += dot(p.dl, p.j0);
    (*acc)[1] += dot(p.dl, p.j1);
    (*acc)[2] += dot(p.dl, p.j2);
    (*acc)[3] += dot(p.dl, p.j3);
    (*acc)[4] += dot(p.dl, p.j4);
    (*acc)[5] += dot(p.dl, p.j5);
    let w0 = p.w * p.j0;
    let w1 = p.w * p.j1;
    let w2 = p.w * p.j2;
    let w3 = p.w * p.j3;
    let w4 = p.w * p.j4;
    let w5 = p.w * p.j5;
    (*acc)[6] += dot(w0, p.j0);
    (*acc)[7] += dot(w0, p.j1);
    (*acc)[8] += dot(w0, p.j2);
    (*acc)[9] += dot(w0, p.j3);
    (*acc)[10] += dot(w0, p.j4);
    (*acc)[11] += dot(w0, p.j5);
    (*acc)[12] += dot(w1, p.j1);
    (*acc)[13] += dot(w1, p.j2);
    (*acc)[14] += dot(w1, p.j3);
    (*acc)[15] += dot(w1, p.j4);
    (*acc)[16] += dot(w1, p.j5);
    (*acc)[17] += dot(w2, p.j2);
    (*acc)[18] += dot(w2, p.j3);
    (*acc)[19] += dot(w2, p.j4);
    (*acc)[20] += dot(w2, p.j5);
    (*acc)[21] += dot(w3, p.j3);
    (*acc)[22] += dot(w3, p.j4);
    (*acc)[23] += dot(w3, p.j5);
    (*acc)[24] += dot(w4, p.j4);
    (*acc)[25] += dot(w4, p.j5);
    (*acc)[26] += dot(w5, p.j5);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let group = workgroup_linear(wid, nwg);
    let n = params.n_pixels;
    // The host may fold the groups into more than it asked for.
    if group * GROUP * PER >= n {
        return;
    }
    var acc: array<f32, 27>;
    for (var k = 0u; k < SUMS; k++) {
        acc[k] = 0.0;
    }
    for (var r = 0u; r < PER; r++) {
        let i = (group * PER + r) * GROUP + li;
        if i < n {
            let f = frags[i];
            if f.x != 0xffffffffu && planes[plane_at(15u, i, n)] > 0.0 {
                add(&acc, pixel(i, f.x, bitcast<f32>(f.y), bitcast<f32>(f.z)));
            }
        }
    }
    for (var k = 0u; k < SUMS; k++) {
        sums[k * GROUP + li] = acc[k];
    }
    workgroupBarrier();
    // One barrier, then each sum's row added by one invocation: on
    // llvmpipe a tree of barriers (27 sums, six levels) cost twice the
    // rest of the kernel.
    if li < SUMS {
        var t = 0.0;
        for (var j = 0u; j < GROUP; j++) {
            t += sums[li * GROUP + j];
        }
        partials[group * SUMS + li] = t;
    }
}
