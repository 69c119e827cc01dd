// RANSAC for the essential matrix on bearings: one invocation generates one
// hypothesis from a seeded minimal sample of 8 correspondences (normalised
// 8-point, src/sfm/essential.rs) and scores it against every
// correspondence with the truncated (MSAC) squared sine of the symmetric
// angular epipolar error. Host and CPU twin: src/sfm/ransac.rs.
#import dispatch
#import random

struct Params {
    n: u32,          // correspondences
    first: u32,      // global index of this batch's first hypothesis
    count: u32,      // hypotheses in this batch
    seed: u32,
    s1: f32,         // N1 = diag(s1, s1, k1), N2 = diag(s2, s2, k2)
    k1: f32,
    s2: f32,
    k2: f32,
    threshold2: f32, // squared sine of the inlier angle
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// E as three rows; cost is the MSAC sum; valid is 0 for degenerate samples.
struct Hypothesis {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    cost: f32,
    inliers: u32,
    valid: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// Interleaved unit bearings: 2i is u1_i, 2i+1 is u2_i (w unused).
@group(0) @binding(1) var<storage, read> bearings: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> out: array<Hypothesis>;

// Distinct indices drawn with linear probing past collisions (n >= 8).
fn sample8(h: u32, idx: ptr<function, array<u32, 8>>) {
    for (var k = 0u; k < 8u; k++) {
        var c = pcg_hash(params.seed ^ pcg_hash(h * 8u + k)) % params.n;
        for (var probe = 0u; probe < 8u; probe++) {
            var dup = false;
            for (var j = 0u; j < k; j++) {
                dup = dup || ((*idx)[j] == c);
            }
            if !dup {
                break;
            }
            c = (c + 1u) % params.n;
        }
        (*idx)[k] = c;
    }
}

// Null vector of the 8x9 system by Gauss-Jordan with full pivoting, so that
// no entry of E is assumed non-zero (with R = I the diagonal of E is zero).
fn null_vector(m: ptr<function, array<f32, 72>>, x: ptr<function, array<f32, 9>>) -> bool {
    var perm: array<u32, 9>;
    for (var c = 0u; c < 9u; c++) {
        perm[c] = c;
    }
    var scale = 0.0;
    for (var i = 0u; i < 72u; i++) {
        scale = max(scale, abs((*m)[i]));
    }
    for (var p = 0u; p < 8u; p++) {
        var br = p;
        var bc = p;
        var bv = -1.0;
        for (var r = p; r < 8u; r++) {
            for (var c = p; c < 9u; c++) {
                let v = abs((*m)[r * 9u + perm[c]]);
                if v > bv {
                    bv = v;
                    br = r;
                    bc = c;
                }
            }
        }
        if bv <= 1e-6 * scale {
            return false;
        }
        for (var c = 0u; c < 9u; c++) {
            let t = (*m)[p * 9u + c];
            (*m)[p * 9u + c] = (*m)[br * 9u + c];
            (*m)[br * 9u + c] = t;
        }
        let tp = perm[p];
        perm[p] = perm[bc];
        perm[bc] = tp;
        let inv = 1.0 / (*m)[p * 9u + perm[p]];
        for (var c = 0u; c < 9u; c++) {
            (*m)[p * 9u + c] *= inv;
        }
        for (var r = 0u; r < 8u; r++) {
            if r != p {
                let f = (*m)[r * 9u + perm[p]];
                for (var c = 0u; c < 9u; c++) {
                    (*m)[r * 9u + c] -= f * (*m)[p * 9u + c];
                }
            }
        }
    }
    let free = perm[8];
    var norm = 1.0;
    (*x)[free] = 1.0;
    for (var p = 0u; p < 8u; p++) {
        let v = -(*m)[p * 9u + free];
        (*x)[perm[p]] = v;
        norm += v * v;
    }
    let s = inverseSqrt(norm);
    for (var i = 0u; i < 9u; i++) {
        (*x)[i] *= s;
    }
    return true;
}

// One Jacobi rotation zeroing a[p][q] of a symmetric 3x3, accumulated into v.
fn jacobi_rotate(a: ptr<function, array<f32, 9>>, v: ptr<function, array<f32, 9>>, p: u32, q: u32) {
    let apq = (*a)[p * 3u + q];
    if abs(apq) < 1e-30 {
        return;
    }
    let tau = ((*a)[q * 3u + q] - (*a)[p * 3u + p]) / (2.0 * apq);
    let t = select(-1.0, 1.0, tau >= 0.0) / (abs(tau) + sqrt(1.0 + tau * tau));
    let c = inverseSqrt(1.0 + t * t);
    let s = t * c;
    for (var k = 0u; k < 3u; k++) {
        let akp = (*a)[k * 3u + p];
        let akq = (*a)[k * 3u + q];
        (*a)[k * 3u + p] = c * akp - s * akq;
        (*a)[k * 3u + q] = s * akp + c * akq;
    }
    for (var k = 0u; k < 3u; k++) {
        let apk = (*a)[p * 3u + k];
        let aqk = (*a)[q * 3u + k];
        (*a)[p * 3u + k] = c * apk - s * aqk;
        (*a)[q * 3u + k] = s * apk + c * aqk;
    }
    for (var k = 0u; k < 3u; k++) {
        let vkp = (*v)[k * 3u + p];
        let vkq = (*v)[k * 3u + q];
        (*v)[k * 3u + p] = c * vkp - s * vkq;
        (*v)[k * 3u + q] = s * vkp + c * vkq;
    }
}

// The nearest essential matrix U diag(1,1,0) V^T / sqrt(2), from the
// eigenvectors of E^T E: the two largest give V's columns, U's follow as
// E v / |E v| (Gram-Schmidt against rounding).
fn project_essential(e: mat3x3<f32>) -> mat3x3<f32> {
    let g = transpose(e) * e;
    var a = array<f32, 9>(g[0][0], g[1][0], g[2][0], g[0][1], g[1][1], g[2][1], g[0][2], g[1][2], g[2][2]);
    var v = array<f32, 9>(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    for (var sweep = 0u; sweep < 8u; sweep++) {
        jacobi_rotate(&a, &v, 0u, 1u);
        jacobi_rotate(&a, &v, 0u, 2u);
        jacobi_rotate(&a, &v, 1u, 2u);
    }
    // Drop the eigenvector of the smallest eigenvalue.
    var lo = 0u;
    if a[4] < a[lo * 4u] {
        lo = 1u;
    }
    if a[8] < a[lo * 4u] {
        lo = 2u;
    }
    let ia = select(0u, 1u, lo == 0u);
    let ib = select(2u, 1u, lo == 2u);
    let va = vec3<f32>(v[ia], v[3u + ia], v[6u + ia]);
    let vb = vec3<f32>(v[ib], v[3u + ib], v[6u + ib]);
    let ua = normalize(e * va);
    let wb = e * vb;
    let ub = normalize(wb - ua * dot(ua, wb));
    // outer(u, v) as a column-major matrix: column j is u * v[j].
    let s = 0.70710678;
    return mat3x3<f32>(
        (ua * va.x + ub * vb.x) * s,
        (ua * va.y + ub * vb.y) * s,
        (ua * va.z + ub * vb.z) * s,
    );
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let local = workgroup_linear(wid, nwg) * 64u + li;
    if local >= params.count {
        return;
    }
    let h = params.first + local;
    var idx: array<u32, 8>;
    sample8(h, &idx);
    let d1 = vec3<f32>(params.s1, params.s1, params.k1);
    let d2 = vec3<f32>(params.s2, params.s2, params.k2);
    var m: array<f32, 72>;
    for (var k = 0u; k < 8u; k++) {
        let a = bearings[2u * idx[k]].xyz * d1;
        let b = bearings[2u * idx[k] + 1u].xyz * d2;
        for (var r = 0u; r < 3u; r++) {
            for (var c = 0u; c < 3u; c++) {
                m[k * 9u + r * 3u + c] = b[r] * a[c];
            }
        }
    }
    var x: array<f32, 9>;
    if !null_vector(&m, &x) {
        out[local] = Hypothesis(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), 0.0, 0u, 0u, 0u);
        return;
    }
    // E[r][c] = x[3r + c] d2[r] d1[c]; WGSL matrices are column-major.
    var e = mat3x3<f32>(
        vec3<f32>(x[0] * d2.x, x[3] * d2.y, x[6] * d2.z) * d1.x,
        vec3<f32>(x[1] * d2.x, x[4] * d2.y, x[7] * d2.z) * d1.y,
        vec3<f32>(x[2] * d2.x, x[5] * d2.y, x[8] * d2.z) * d1.z,
    );
    e = project_essential(e);
    let et = transpose(e);
    var cost = 0.0;
    var inliers = 0u;
    for (var i = 0u; i < params.n; i++) {
        let u1 = bearings[2u * i].xyz;
        let u2 = bearings[2u * i + 1u].xyz;
        let l2 = e * u1;
        let l1 = et * u2;
        let r = dot(u2, l2);
        let n = min(dot(l2, l2), dot(l1, l1));
        let err = select(1.0, min(r * r / n, 1.0), n > 1e-30);
        cost += min(err, params.threshold2);
        inliers += select(0u, 1u, err < params.threshold2);
    }
    out[local] = Hypothesis(vec4<f32>(et[0], 0.0), vec4<f32>(et[1], 0.0), vec4<f32>(et[2], 0.0), cost, inliers, 1u, 0u);
}
