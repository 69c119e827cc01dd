// Dense matching along epipolar great circles. One invocation takes one
// query bearing u1 in image 1 and sweeps the arc of its epipolar circle in
// image 2 that a point in front of both cameras can project to: from R u1
// (infinite depth) towards the epipole t (zero depth). At every step it
// scores a 7x7 tangent-plane patch by NCC. The patches are gnomonic (so ERP
// distortion does not bias them), aligned with the epipolar plane in both
// images, and the image-2 patch is scaled by the depth ratio d1/d2 that the
// step implies (fronto-parallel surfaces match exactly).
// Host and CPU twin: src/sfm/dense.rs.
#import dispatch
#import erp
#import patch_ncc
#import pose_job

struct Params {
    width: u32,
    height: u32,
    n_queries: u32,
    max_steps: u32,
    patch_step: f32,   // radians between patch taps in image 1
    sweep_step: f32,   // radians between steps along the arc
    min_std: f32,      // least luminance std of a query patch
    epipole_margin: f32, // radians kept clear of both epipoles
    exclusion: u32,    // steps around the best that the second best ignores
    probe: u32,        // 1: only say which queries a sweep would search (valid) and how far (steps)
    stride: u32,       // 1: score every step; 2: every other step, then the peak's two neighbours
    _pad0: u32,
}

struct DenseMatch {
    dir: vec4<f32>,    // matched bearing in image 2 (xyz); w: its NCC
    second: f32,       // best NCC away from the peak
    alpha: f32,        // angle from R u1 along the arc (radians)
    valid: u32,
    steps: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var images: texture_2d_array<u32>; // luminance quads (common/lum_erp.wgsl)
@group(0) @binding(2) var<storage, read> jobs: array<PoseJob>;
// xyz: the query's bearing in image 1; w: its job's index in `jobs`
@group(0) @binding(3) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<DenseMatch>;

// The image-2 patch's NCC at step `s` of the arc.
fn step_ncc(layer2: u32, s: u32, ru1: vec3<f32>, w: vec3<f32>, n2: vec3<f32>, total: f32, sin_total: f32, pa: ptr<function, array<f32, 49>>) -> f32 {
    let alpha = f32(s) * params.sweep_step;
    let u2 = cos(alpha) * ru1 + sin(alpha) * w;
    let scale = params.patch_step * sin(total - alpha) / sin_total;
    let a2 = normalize(cross(n2, u2));
    return patch_ncc(layer2, params.width, params.height, u2, a2, n2, scale, pa);
}

fn invalid(q: u32) {
    out[q] = DenseMatch(vec4<f32>(0.0), -1.0, 0.0, 0u, 0u);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let q = workgroup_linear(wid, nwg) * 64u + li;
    if q >= params.n_queries {
        return;
    }
    let query = queries[q];
    let ji = u32(max(query.w, 0.0));
    if query.w < 0.0 || ji >= arrayLength(&jobs) {
        invalid(q);
        return;
    }
    let job = jobs[ji];
    let rt = mat3x3<f32>(job.rot0.xyz, job.rot1.xyz, job.rot2.xyz); // R^T (rows as columns)
    let rot = transpose(rt);
    let t = job.trans.xyz;
    let u1 = normalize(query.xyz);
    let c2 = -(rt * t); // centre of camera 2 in camera 1
    let tn = length(t);
    let cr = cross(u1, c2);
    if tn <= 0.0 || length(cr) < sin(params.epipole_margin) * tn {
        invalid(q);
        return;
    }
    let n1 = normalize(cr);
    let a1 = cross(n1, u1);
    // The query patch, normalised to zero mean and unit norm.
    var pa: array<f32, 49>;
    let ss = query_patch(job.layers.x, params.width, params.height, u1, a1, n1, params.patch_step, &pa);
    if ss < 0.0 || sqrt(ss / f32(TAPS)) < params.min_std {
        invalid(q);
        return;
    }
    let ru1 = rot * u1;
    let that = t / tn;
    let total = acos(clamp(dot(ru1, that), -1.0, 1.0));
    let w = normalize(that - dot(that, ru1) * ru1);
    let n2 = rot * n1;
    let sin_total = sin(total);
    let steps = min(params.max_steps, u32(max((total - params.epipole_margin) / params.sweep_step, 0.0)));
    // The host sweeps only the queries a probe found, so that no lane of a
    // SIMD group idles on a flat patch while its neighbours sweep.
    if params.probe == 1u {
        out[q] = DenseMatch(vec4<f32>(0.0), -1.0, 0.0, 1u, steps);
        return;
    }
    var best = -2.0;
    var best_s = 0u;
    var second = -2.0;
    var prev = -2.0;
    var before = -2.0;
    var after = -2.0;
    // A coarse sweep scores every `stride`-th step (all of them when the
    // arc is shorter than a stride).
    let stride = select(params.stride, 1u, steps < params.stride);
    for (var s = stride; s <= steps; s += stride) {
        let ncc = step_ncc(job.layers.y, s, ru1, w, n2, total, sin_total, &pa);
        // Online peak tracking; the twin in src/sfm/dense.rs follows the same rules.
        if s == best_s + stride {
            after = ncc;
        }
        if ncc > best {
            if s > best_s + params.exclusion {
                second = max(second, best);
            }
            best = ncc;
            best_s = s;
            before = prev;
            after = -2.0;
        } else if s > best_s + params.exclusion {
            second = max(second, ncc);
        }
        prev = ncc;
    }
    if best_s == 0u {
        invalid(q);
        return;
    }
    // Stride 2: the coarse peak's fine neighbours. The peak moves to one of
    // them when it scores higher; its own neighbours are then coarse samples.
    if stride == 2u {
        let lo = select(-2.0, step_ncc(job.layers.y, best_s - 1u, ru1, w, n2, total, sin_total, &pa), best_s > 1u);
        let hi = select(-2.0, step_ncc(job.layers.y, best_s + 1u, ru1, w, n2, total, sin_total, &pa), best_s + 1u <= steps);
        if lo > best && lo >= hi {
            after = best;
            best = lo;
            best_s -= 1u;
        } else if hi > best {
            before = best;
            best = hi;
            best_s += 1u;
        } else {
            before = lo;
            after = hi;
        }
    }
    // Parabolic refinement of the peak between its neighbours.
    var delta = 0.0;
    let den = before - 2.0 * best + after;
    if before > -2.0 && after > -2.0 && den < 0.0 {
        delta = clamp(0.5 * (before - after) / den, -0.5, 0.5);
    }
    let alpha = (f32(best_s) + delta) * params.sweep_step;
    let u2 = cos(alpha) * ru1 + sin(alpha) * w;
    out[q] = DenseMatch(vec4<f32>(u2, best), second, alpha, 1u, steps);
}
