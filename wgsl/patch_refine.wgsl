// 2D refinement of matches: for each match (u1 in image 1, u2 in image 2),
// score the 7x7 tangent-plane patch of u1 against patches around u2 on a
// (2S+1)^2 grid of sub-pixel offsets, and move u2 to the best one (with a
// parabolic fit per axis). Patches are framed as in dense_epipolar.wgsl:
// aligned with the epipolar plane of `rel`, the image-2 patch scaled by the
// depth ratio of the triangulated point. Because the search leaves the
// epipolar circle, refined matches carry information about the pose, which
// is what lets the host re-estimate it. Host and CPU twin: src/sfm/dense.rs.
#import dispatch
#import erp
#import patch_ncc
#import pose_job


struct Params {
    width: u32,
    height: u32,
    n: u32,
    search: i32,      // S: offsets -S..S on each axis
    patch_step: f32,  // radians between patch taps in image 1
    offset_step: f32, // radians between search offsets
    _pad0: u32,
    _pad1: u32,
}

struct Refined {
    dir: vec4<f32>, // refined u2 (xyz); w: its NCC
    shift: vec2<f32>, // offset from the input u2 along (a2, n2), radians
    valid: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var images: texture_2d_array<u32>; // luminance quads (common/lum_erp.wgsl)
@group(0) @binding(2) var<storage, read> jobs: array<PoseJob>;
// 2i: u1 (xyz) and its job's index in `jobs` (w), 2i+1: u2 (xyz)
@group(0) @binding(3) var<storage, read> pairs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<Refined>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let q = workgroup_linear(wid, nwg) * 64u + li;
    if q >= params.n {
        return;
    }
    let first = pairs[2u * q];
    let u2 = normalize(pairs[2u * q + 1u].xyz);
    let ji = u32(max(first.w, 0.0));
    if first.w < 0.0 || ji >= arrayLength(&jobs) {
        out[q] = Refined(vec4<f32>(u2, -1.0), vec2<f32>(0.0), 0u, 0u);
        return;
    }
    let job = jobs[ji];
    let rt = mat3x3<f32>(job.rot0.xyz, job.rot1.xyz, job.rot2.xyz);
    let rot = transpose(rt);
    let t = job.trans.xyz;
    let u1 = normalize(first.xyz);
    let c2 = -(rt * t);
    let cr = cross(u1, c2);
    let ru1 = rot * u1;
    // Depths along both rays of the point nearest to both (d1 R u1 + t ~ d2 u2).
    let aa = dot(ru1, ru1);
    let ab = dot(ru1, u2);
    let det = aa - ab * ab;
    let d1 = (ab * dot(u2, t) - dot(ru1, t)) / det;
    let d2 = (aa * dot(u2, t) - ab * dot(ru1, t)) / det;
    if length(cr) < 1e-6 || det < 1e-9 || d1 <= 0.0 || d2 <= 0.0 {
        out[q] = Refined(vec4<f32>(u2, -1.0), vec2<f32>(0.0), 0u, 0u);
        return;
    }
    let n1 = normalize(cr);
    let a1 = cross(n1, u1);
    let n2 = rot * n1;
    let a2 = normalize(cross(n2, u2));
    let scale = params.patch_step * d1 / d2;
    var pa: array<f32, 49>;
    if query_patch(job.layers.x, params.width, params.height, u1, a1, n1, params.patch_step, &pa) < 1e-10 {
        out[q] = Refined(vec4<f32>(u2, -1.0), vec2<f32>(0.0), 0u, 0u);
        return;
    }
    // NCC on the offset grid, kept for the parabolic fit around the best.
    var scores: array<f32, 169>; // (2S+1)^2 for S <= 6
    let side = 2 * params.search + 1;
    var best = -2.0;
    var bx = 0;
    var by = 0;
    for (var oy = -params.search; oy <= params.search; oy++) {
        for (var ox = -params.search; ox <= params.search; ox++) {
            let c = u2 + (f32(ox) * a2 + f32(oy) * n2) * params.offset_step;
            let ncc = patch_ncc(job.layers.y, params.width, params.height, c, a2, n2, scale, &pa);
            scores[u32((oy + params.search) * side + ox + params.search)] = ncc;
            if ncc > best {
                best = ncc;
                bx = ox;
                by = oy;
            }
        }
    }
    // A peak on the border of the search window is not a peak.
    if abs(bx) == params.search || abs(by) == params.search || best <= -1.0 {
        out[q] = Refined(vec4<f32>(u2, best), vec2<f32>(0.0), 0u, 0u);
        return;
    }
    let at = u32((by + params.search) * side + bx + params.search);
    let l = scores[at - 1u];
    let r = scores[at + 1u];
    let d = scores[at - u32(side)];
    let uu = scores[at + u32(side)];
    var fx = 0.0;
    var fy = 0.0;
    let dx = l - 2.0 * best + r;
    let dy = d - 2.0 * best + uu;
    if dx < 0.0 {
        fx = clamp(0.5 * (l - r) / dx, -0.5, 0.5);
    }
    if dy < 0.0 {
        fy = clamp(0.5 * (d - uu) / dy, -0.5, 0.5);
    }
    let shift = vec2<f32>(f32(bx) + fx, f32(by) + fy) * params.offset_step;
    let refined = normalize(u2 + shift.x * a2 + shift.y * n2);
    out[q] = Refined(vec4<f32>(refined, best), shift, 1u, 0u);
}
