// Absolute-pose RANSAC scoring: one invocation per pose hypothesis (from
// P3P on the host) scores every bearing-to-point correspondence: an inlier
// when the angle between the observed bearing u and the direction to the
// point R X + t is under the threshold; the MSAC cost sums
// min(1 - cos angle, 1 - cos threshold), in correspondence order, so scores
// are deterministic. All invocations read the same correspondence at the
// same time, which keeps it in cache; a workgroup per hypothesis with a
// tree reduction was 4x slower on lavapipe (barriers are expensive there).
// Host and CPU twin: src/sfm/absolute_pose.rs.

#import dispatch

struct Params {
    n: u32,          // correspondences
    hypotheses: u32,
    cos_threshold: f32,
    _pad: u32,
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
@group(0) @binding(1) var<storage, read> corr: array<vec4<f32>>; // bearing, then point, per correspondence
@group(0) @binding(2) var<storage, read> poses: array<Pose>;
@group(0) @binding(3) var<storage, read_write> scores: array<Score>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) l: u32) {
    let h = workgroup_linear(wid, nwg) * 64u + l;
    if h >= params.hypotheses {
        return;
    }
    let p = poses[h];
    let cap = 1.0 - params.cos_threshold;
    var cost = 0.0;
    var count = 0u;
    for (var i = 0u; i < params.n; i++) {
        let u = corr[2u * i].xyz;
        let x = corr[2u * i + 1u].xyz;
        let d = vec3<f32>(dot(p.r0.xyz, x) + p.r0.w, dot(p.r1.xyz, x) + p.r1.w, dot(p.r2.xyz, x) + p.r2.w);
        let c = dot(d, u) * inverseSqrt(max(dot(d, d), 1e-30));
        let inlier = c > params.cos_threshold;
        cost += select(cap, 1.0 - c, inlier);
        count += select(0u, 1u, inlier);
    }
    scores[h] = Score(cost, count);
}
