// Absolute-pose RANSAC scoring of pose hypotheses (from P3P on the host)
// against every bearing-to-point correspondence: an inlier when the angle
// between the observed bearing u and the direction to the point R X + t is
// under the threshold; the MSAC cost sums min(1 - cos angle, 1 - cos
// threshold), in correspondence order, so scores are deterministic.
//
// Why it is shaped like this (measured on lavapipe, 1024 poses x 4000):
// - All invocations read the same correspondence at the same time. A
//   workgroup per hypothesis with a tree reduction was 4x slower (barriers
//   are expensive on llvmpipe).
// - The correspondences come in uniform blocks of CHUNK, one dispatch per
//   block, each carrying on the sums of the one before (so the order of the
//   sum does not depend on the block size). From a storage buffer the loads
//   were 95% of the time: 133 ms against 12.5 ms (see Access::Uniform).
// - Each invocation scores 8 hypotheses per fetched correspondence: 6.1 ms
//   against 12.5 ms with one. Eight named slots rather than an array: with
//   `array<Acc, 8>` and a loop the kernel took 9.2 ms.
// Host and CPU twin: src/sfm/absolute_pose.rs.

#import dispatch

const CHUNK: u32 = 2048u; // correspondences per block: 2 vec4 each, 64 KiB

struct Params {
    n: u32,          // correspondences in this block
    hypotheses: u32,
    cos_threshold: f32,
    carry: u32,      // 1: add to the scores of the previous block; 0: start at zero
}

// cam_from_world by rows, translation in w.
struct Pose {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
}

struct Score {
    cost: f32,
    inliers: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> corr: array<vec4<f32>, 4096>; // 2 * CHUNK: bearing, then point, per correspondence
@group(0) @binding(2) var<storage, read> poses: array<Pose>;
@group(0) @binding(3) var<storage, read_write> scores: array<Score>;

// One hypothesis being scored: its pose and running sums.
struct Acc {
    p: Pose,
    cost: f32,
    count: u32,
}

// Slot k of invocation g holds hypothesis g + k * part (clamped; `finish` skips the clamped ones).
fn start(g: u32, k: u32, part: u32) -> Acc {
    let h = min(g + k * part, params.hypotheses - 1u);
    var a = Acc(poses[h], 0.0, 0u);
    if params.carry != 0u {
        a.cost = scores[h].cost;
        a.count = scores[h].inliers;
    }
    return a;
}

fn test(a: ptr<function, Acc>, u: vec3<f32>, x: vec3<f32>, cap: f32) {
    let p = (*a).p;
    let d = vec3<f32>(dot(p.r0.xyz, x) + p.r0.w, dot(p.r1.xyz, x) + p.r1.w, dot(p.r2.xyz, x) + p.r2.w);
    let c = dot(d, u) * inverseSqrt(max(dot(d, d), 1e-30));
    let inlier = c > params.cos_threshold;
    (*a).cost += select(cap, 1.0 - c, inlier);
    (*a).count += select(0u, 1u, inlier);
}

fn finish(a: Acc, g: u32, k: u32, part: u32) {
    if g + k * part < params.hypotheses {
        scores[g + k * part] = Score(a.cost, a.count);
    }
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) l: u32) {
    let g = workgroup_linear(wid, nwg) * 64u + l;
    let part = (params.hypotheses + 7u) / 8u;
    if g >= part {
        return;
    }
    let cap = 1.0 - params.cos_threshold;
    var a0 = start(g, 0u, part);
    var a1 = start(g, 1u, part);
    var a2 = start(g, 2u, part);
    var a3 = start(g, 3u, part);
    var a4 = start(g, 4u, part);
    var a5 = start(g, 5u, part);
    var a6 = start(g, 6u, part);
    var a7 = start(g, 7u, part);
    for (var i = 0u; i < params.n; i++) {
        let u = corr[2u * i].xyz;
        let x = corr[2u * i + 1u].xyz;
        test(&a0, u, x, cap);
        test(&a1, u, x, cap);
        test(&a2, u, x, cap);
        test(&a3, u, x, cap);
        test(&a4, u, x, cap);
        test(&a5, u, x, cap);
        test(&a6, u, x, cap);
        test(&a7, u, x, cap);
    }
    finish(a0, g, 0u, part);
    finish(a1, g, 1u, part);
    finish(a2, g, 2u, part);
    finish(a3, g, 3u, part);
    finish(a4, g, 4u, part);
    finish(a5, g, 5u, part);
    finish(a6, g, 6u, part);
    finish(a7, g, 7u, part);
}
