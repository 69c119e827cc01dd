// RANSAC for the essential matrix on bearings: hypothesis h is the
// normalised 8-point solution (src/sfm/essential.rs) of a seeded minimal
// sample of 8 correspondences, scored against every correspondence with the
// truncated (MSAC) squared sine of the symmetric angular epipolar error.
// Host and CPU twin: src/sfm/ransac.rs.
//
// Shaped for lavapipe as well as GPUs (measured, 8192 hypotheses x 500):
// - No private array is indexed by a run-time value. llvmpipe turns those
//   into per-lane loops; the full-pivoting Gauss-Jordan elimination that
//   solved the 8x9 system before took 25.6 ms of the kernel's 157 ms. Now
//   each DLT row is the 3x3 matrix u2 u1^T (the constraint u2^T E u1 = 0
//   is <E, u2 u1^T> = 0), the 8 rows are orthonormalised by modified
//   Gram-Schmidt, and E is the unit basis matrix least in their span with
//   that span projected out, twice: whole-matrix arithmetic only.
// - Two entry points: `generate` writes one hypothesis per invocation, with
//   zero sums; `score` then adds one uniform block of CHUNK correspondences
//   to the sums of 8 hypotheses per invocation, one dispatch per block (see
//   Access::Uniform: storage loads in a loop were most of the time). The
//   sums keep correspondence order whatever the block size. The sampled
//   correspondences come from the storage copy, which any index can reach.
// - The 8 hypotheses of a `score` invocation are named slots s0..s7, not an
//   array, for the same reason as above; one fetched correspondence serves
//   8 tests.
#import dispatch
#import random

const CHUNK: u32 = 2048u; // correspondences per uniform block: 2 vec4 each, 64 KiB
const SLOTS: u32 = 8u;

struct Params {
    n: u32,          // all correspondences (what samples are drawn from)
    first: u32,      // global index of this batch's first hypothesis
    count: u32,      // hypotheses in this batch
    seed: u32,
    s1: f32,         // N1 = diag(s1, s1, k1), N2 = diag(s2, s2, k2)
    k1: f32,
    s2: f32,
    k2: f32,
    threshold2: f32, // squared sine of the inlier angle
    block_n: u32,    // `score`: correspondences in this dispatch's uniform block
    _pad0: u32,
    _pad1: u32,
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
// The same, CHUNK correspondences per dispatch, for scoring.
@group(0) @binding(2) var<uniform> block: array<vec4<f32>, 4096>;
@group(0) @binding(3) var<storage, read_write> out: array<Hypothesis>;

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

// Frobenius inner product.
fn fdot(a: mat3x3<f32>, b: mat3x3<f32>) -> f32 {
    return dot(a[0], b[0]) + dot(a[1], b[1]) + dot(a[2], b[2]);
}

// r with its component along the unit q removed.
fn po(r: mat3x3<f32>, q: mat3x3<f32>) -> mat3x3<f32> {
    return r - q * fdot(r, q);
}

// DLT row k of the sample, normalised coordinates: b a^T (column j is b a_j).
fn dlt(i: u32, d1: vec3<f32>, d2: vec3<f32>) -> mat3x3<f32> {
    let a = bearings[2u * i].xyz * d1;
    let b = bearings[2u * i + 1u].xyz * d2;
    return mat3x3<f32>(b * a.x, b * a.y, b * a.z);
}

// Unit r, and whether r kept at least `floor` of its length (else the
// sample is degenerate: this row lies in the span of the ones before).
fn unit(r: mat3x3<f32>, floor: f32, ok: ptr<function, bool>) -> mat3x3<f32> {
    let l = sqrt(fdot(r, r));
    *ok = *ok && l > floor;
    return r * (1.0 / max(l, 1e-30));
}

// The one-hot 3x3 matrix at the largest entry of d (ties to the first in
// column-major order, as the CPU twin).
fn argmax_one_hot(d: mat3x3<f32>) -> mat3x3<f32> {
    var best = d[0][0];
    var at = 0u;
    at = select(at, 1u, d[0][1] > best);
    best = max(best, d[0][1]);
    at = select(at, 2u, d[0][2] > best);
    best = max(best, d[0][2]);
    at = select(at, 3u, d[1][0] > best);
    best = max(best, d[1][0]);
    at = select(at, 4u, d[1][1] > best);
    best = max(best, d[1][1]);
    at = select(at, 5u, d[1][2] > best);
    best = max(best, d[1][2]);
    at = select(at, 6u, d[2][0] > best);
    best = max(best, d[2][0]);
    at = select(at, 7u, d[2][1] > best);
    best = max(best, d[2][1]);
    at = select(at, 8u, d[2][2] > best);
    return mat3x3<f32>(
        vec3<f32>(f32(at == 0u), f32(at == 1u), f32(at == 2u)),
        vec3<f32>(f32(at == 3u), f32(at == 4u), f32(at == 5u)),
        vec3<f32>(f32(at == 6u), f32(at == 7u), f32(at == 8u)),
    );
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

// Entrywise square.
fn sq(q: mat3x3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(q[0] * q[0], q[1] * q[1], q[2] * q[2]);
}

// x with the span of the orthonormal q0..q7 projected out, one at a time.
fn project_out(x: mat3x3<f32>, q0: mat3x3<f32>, q1: mat3x3<f32>, q2: mat3x3<f32>, q3: mat3x3<f32>, q4: mat3x3<f32>, q5: mat3x3<f32>, q6: mat3x3<f32>, q7: mat3x3<f32>) -> mat3x3<f32> {
    return po(po(po(po(po(po(po(po(x, q0), q1), q2), q3), q4), q5), q6), q7);
}

const DEGENERATE: f32 = 1e-5; // a row keeping less of its length than this lies in the span of the rows before

@compute @workgroup_size(64, 1, 1)
fn generate(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let local = workgroup_linear(wid, nwg) * 64u + li;
    if local >= params.count {
        return;
    }
    var idx: array<u32, 8>;
    sample8(params.first + local, &idx);
    let d1 = vec3<f32>(params.s1, params.s1, params.k1);
    let d2 = vec3<f32>(params.s2, params.s2, params.k2);
    let r0 = dlt(idx[0], d1, d2);
    let r1 = dlt(idx[1], d1, d2);
    let r2 = dlt(idx[2], d1, d2);
    let r3 = dlt(idx[3], d1, d2);
    let r4 = dlt(idx[4], d1, d2);
    let r5 = dlt(idx[5], d1, d2);
    let r6 = dlt(idx[6], d1, d2);
    let r7 = dlt(idx[7], d1, d2);
    // Modified Gram-Schmidt: each row against the unit rows before it, in turn.
    var ok = true;
    let q0 = unit(r0, DEGENERATE * sqrt(fdot(r0, r0)), &ok);
    let q1 = unit(po(r1, q0), DEGENERATE * sqrt(fdot(r1, r1)), &ok);
    let q2 = unit(po(po(r2, q0), q1), DEGENERATE * sqrt(fdot(r2, r2)), &ok);
    let q3 = unit(po(po(po(r3, q0), q1), q2), DEGENERATE * sqrt(fdot(r3, r3)), &ok);
    let q4 = unit(po(po(po(po(r4, q0), q1), q2), q3), DEGENERATE * sqrt(fdot(r4, r4)), &ok);
    let q5 = unit(po(po(po(po(po(r5, q0), q1), q2), q3), q4), DEGENERATE * sqrt(fdot(r5, r5)), &ok);
    let q6 = unit(po(po(po(po(po(po(r6, q0), q1), q2), q3), q4), q5), DEGENERATE * sqrt(fdot(r6, r6)), &ok);
    let q7 = unit(po(po(po(po(po(po(po(r7, q0), q1), q2), q3), q4), q5), q6), DEGENERATE * sqrt(fdot(r7, r7)), &ok);
    if !ok {
        out[local] = Hypothesis(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), 0.0, 0u, 0u, 0u);
        return;
    }
    // The null vector: the basis matrix with the most of itself outside the
    // span (its entry of 1 - sum q_k^2 is largest, at least 1/9), with the
    // span projected out twice ("twice is enough" for Gram-Schmidt in f32).
    let ones = mat3x3<f32>(vec3<f32>(1.0), vec3<f32>(1.0), vec3<f32>(1.0));
    let left = ones - sq(q0) - sq(q1) - sq(q2) - sq(q3) - sq(q4) - sq(q5) - sq(q6) - sq(q7);
    var x = argmax_one_hot(left);
    x = project_out(x, q0, q1, q2, q3, q4, q5, q6, q7);
    x = project_out(x, q0, q1, q2, q3, q4, q5, q6, q7);
    // E[r][c] = x[r][c] d2[r] d1[c]; column c of x is E's column c.
    let e = project_essential(mat3x3<f32>(x[0] * d2 * d1.x, x[1] * d2 * d1.y, x[2] * d2 * d1.z));
    let et = transpose(e);
    out[local] = Hypothesis(vec4<f32>(et[0], 0.0), vec4<f32>(et[1], 0.0), vec4<f32>(et[2], 0.0), 0.0, 0u, 1u, 0u);
}

// A hypothesis being scored: E and its running sums.
struct Slot {
    e: mat3x3<f32>,
    cost: f32,
    inliers: u32,
}

// Slot k of invocation g holds hypothesis g + k * part (clamped to the
// last; `finish` skips the clamped ones).
fn begin(g: u32, k: u32, part: u32) -> Slot {
    let h = out[min(g + k * part, params.count - 1u)];
    // The rows of E are the columns of E^T.
    return Slot(transpose(mat3x3<f32>(h.r0.xyz, h.r1.xyz, h.r2.xyz)), h.cost, h.inliers);
}

fn test(s: ptr<function, Slot>, u1: vec3<f32>, u2: vec3<f32>) {
    let e = (*s).e;
    let l2 = e * u1;
    let l1 = u2 * e; // E^T u2
    let r = dot(u2, l2);
    let n = min(dot(l2, l2), dot(l1, l1));
    let err = select(1.0, min(r * r / n, 1.0), n > 1e-30);
    (*s).cost += min(err, params.threshold2);
    (*s).inliers += select(0u, 1u, err < params.threshold2);
}

// Degenerate samples keep their zero sums.
fn finish(s: Slot, g: u32, k: u32, part: u32) {
    let h = g + k * part;
    if h < params.count && out[h].valid != 0u {
        out[h].cost = s.cost;
        out[h].inliers = s.inliers;
    }
}

@compute @workgroup_size(64, 1, 1)
fn score(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let g = workgroup_linear(wid, nwg) * 64u + li;
    let part = (params.count + SLOTS - 1u) / SLOTS;
    if g >= part {
        return;
    }
    var s0 = begin(g, 0u, part);
    var s1 = begin(g, 1u, part);
    var s2 = begin(g, 2u, part);
    var s3 = begin(g, 3u, part);
    var s4 = begin(g, 4u, part);
    var s5 = begin(g, 5u, part);
    var s6 = begin(g, 6u, part);
    var s7 = begin(g, 7u, part);
    for (var i = 0u; i < params.block_n; i++) {
        let u1 = block[2u * i].xyz;
        let u2 = block[2u * i + 1u].xyz;
        test(&s0, u1, u2);
        test(&s1, u1, u2);
        test(&s2, u1, u2);
        test(&s3, u1, u2);
        test(&s4, u1, u2);
        test(&s5, u1, u2);
        test(&s6, u1, u2);
        test(&s7, u1, u2);
    }
    finish(s0, g, 0u, part);
    finish(s1, g, 1u, part);
    finish(s2, g, 2u, part);
    finish(s3, g, 3u, part);
    finish(s4, g, 4u, part);
    finish(s5, g, 5u, part);
    finish(s6, g, 6u, part);
    finish(s7, g, 7u, part);
}
