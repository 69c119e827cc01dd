// Bundle adjustment, linearisation: one invocation per RUN consecutive
// observation slots, all of one camera (the host sorts observations by
// camera and pads each camera's run to a multiple of RUN with empty slots).
// Per observation it computes the 2D angular residual in the tangent plane
// of the observed bearing, its Jacobians with respect to the camera (left
// rotation increment, then translation) and the point, the robust weight,
// and writes the point terms and the camera-point block; the camera terms
// are summed in registers over the RUN slots, so that only one partial sum
// per lane is written (ba_reduce_cameras adds those), instead of 7 vec4s
// per observation. Fixed orders throughout, so the result is deterministic.
// Host, CPU twin and conventions: src/sfm/bundle/linearize.rs.
//
// Residual: y = R X + t, d = y / |y|, r = (d . e1, d . e2), with (e1, e2)
// an orthonormal basis of the tangent plane at the observed bearing.
//   dr_k/dy = (e_k - r_k d) / |y|
//   dy/domega = -[R X]x (R <- exp(omega) R), dy/dt = I, dy/dX = R

#import dispatch
#import ba_layout


struct Params {
    lanes: u32,
    soft_l1: u32,    // 0: squared loss, 1: soft-L1 with scale `scale`
    scale: f32,      // radians
    _pad: u32,
}

struct Obs {
    e1: vec3<f32>,
    _pad: u32,
    e2: vec3<f32>,
    point: u32,      // PADDING: an empty slot
}

// cam_from_world by rows, translation in w.
struct Camera {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> obs: array<Obs>;
@group(0) @binding(2) var<storage, read> lane_cameras: array<u32>;
@group(0) @binding(3) var<storage, read> cameras: array<Camera>;
@group(0) @binding(4) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> point_terms: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> jcp: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> camera_partials: array<vec4<f32>>;

// outer(a, b)[col][row] = a[row] * b[col], so m[j][i] = a_i b_j.
fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let lane = workgroup_linear(wid, nwg) * 64u + lid;
    if lane >= params.lanes {
        return;
    }
    let first = lane * RUN;
    let c = cameras[lane_cameras[lane]];
    let tc = vec3<f32>(c.r0.w, c.r1.w, c.r2.w);
    // The camera sums as seven named vec4s: an array would live in scratch
    // memory on lavapipe.
    var s0 = vec4<f32>(0.0);
    var s1 = vec4<f32>(0.0);
    var s2 = vec4<f32>(0.0);
    var s3 = vec4<f32>(0.0);
    var s4 = vec4<f32>(0.0);
    var s5 = vec4<f32>(0.0);
    var s6 = vec4<f32>(0.0);
    for (var k = 0u; k < RUN; k++) {
        let slot = first + k;
        let o = obs[slot];
        if o.point == PADDING {
            continue;
        }
        let x = points[o.point].xyz;
        let a = vec3<f32>(dot(c.r0.xyz, x), dot(c.r1.xyz, x), dot(c.r2.xyz, x)); // R X
        let y = a + tc;
        let len = max(length(y), 1e-12);
        let d = y / len;
        let r = vec2<f32>(dot(d, o.e1), dot(d, o.e2));
        let q = dot(r, r);
        var w = 1.0;
        var cost = q;
        if params.soft_l1 != 0u {
            let scale2 = params.scale * params.scale;
            let root = sqrt(1.0 + q / scale2);
            w = 1.0 / root;
            cost = 2.0 * scale2 * (root - 1.0);
        }
        let jy0 = (o.e1 - r.x * d) / len;
        let jy1 = (o.e2 - r.y * d) / len;
        // Camera rows: (a x jy, jy); point rows: R^T jy. Written out in full:
        // loops over private arrays become scratch memory on lavapipe (3x slower).
        let rw0 = cross(a, jy0);
        let rw1 = cross(a, jy1);
        let jp0 = c.r0.xyz * jy0.x + c.r1.xyz * jy0.y + c.r2.xyz * jy0.z;
        let jp1 = c.r0.xyz * jy1.x + c.r1.xyz * jy1.y + c.r2.xyz * jy1.z;
        // Blocks of J_c^T w J_c = [[A, B], [B^T, C]] and the rest, as outer products.
        let aa = w * (outer(rw0, rw0) + outer(rw1, rw1));
        let ab = w * (outer(rw0, jy0) + outer(rw1, jy1));
        let cc = w * (outer(jy0, jy0) + outer(jy1, jy1));
        let wp = w * (outer(rw0, jp0) + outer(rw1, jp1)); // rotation rows x point
        let tp = w * (outer(jy0, jp0) + outer(jy1, jp1)); // translation rows x point
        let pp = w * (outer(jp0, jp0) + outer(jp1, jp1));
        let abt = transpose(ab); // abt[k] is row k of B
        let gr = w * (rw0 * r.x + rw1 * r.y);
        let gt = w * (jy0 * r.x + jy1 * r.y);
        let gp = w * (jp0 * r.x + jp1 * r.y);
        // J_c^T w J_p by rows (transpose(m)[k] is row k of m).
        let wpt = transpose(wp);
        let tpt = transpose(tp);
        // JCC: the upper triangle of the 6x6 by rows (row k holds columns
        // k..5), then GC, packed four words at a time.
        s0 += vec4<f32>(aa[0][0], aa[1][0], aa[2][0], abt[0].x);
        s1 += vec4<f32>(abt[0].y, abt[0].z, aa[1][1], aa[2][1]);
        s2 += vec4<f32>(abt[1], aa[2][2]);
        s3 += vec4<f32>(abt[2], cc[0][0]);
        s4 += vec4<f32>(cc[1][0], cc[2][0], cc[1][1], cc[2][1]);
        s5 += vec4<f32>(cc[2][2], gr);
        s6 += vec4<f32>(gt, 0.0);
        // JPP, GP, COST. (Written in point-major order instead, so that
        // ba_reduce_points reads contiguous runs, these scattered stores
        // made the pass 40% slower and the reduction no faster.)
        let pb = slot * POINT4;
        point_terms[pb + 0u] = vec4<f32>(pp[0][0], pp[1][0], pp[2][0], pp[1][1]);
        point_terms[pb + 1u] = vec4<f32>(pp[2][1], pp[2][2], gp.x, gp.y);
        point_terms[pb + 2u] = vec4<f32>(gp.z, cost, 0.0, 0.0);
        // JCP.
        let jb = slot * JCP4;
        jcp[jb + 0u] = vec4<f32>(wpt[0], wpt[1].x);
        jcp[jb + 1u] = vec4<f32>(wpt[1].yz, wpt[2].xy);
        jcp[jb + 2u] = vec4<f32>(wpt[2].z, tpt[0]);
        jcp[jb + 3u] = vec4<f32>(tpt[1], tpt[2].x);
        jcp[jb + 4u] = vec4<f32>(tpt[2].yz, 0.0, 0.0);
    }
    let cb = lane * CAMERA4;
    camera_partials[cb + 0u] = s0;
    camera_partials[cb + 1u] = s1;
    camera_partials[cb + 2u] = s2;
    camera_partials[cb + 3u] = s3;
    camera_partials[cb + 4u] = s4;
    camera_partials[cb + 5u] = s5;
    camera_partials[cb + 6u] = s6;
}
