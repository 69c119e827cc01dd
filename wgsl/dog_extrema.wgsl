// Scale-space extrema of the difference of Gaussians at one level of one
// octave, refined to sub-pixel position (one quadratic step, Lowe 2004),
// filtered by contrast and by the ratio of principal curvatures, and
// appended to `keypoints` through an atomic counter. The order of appends
// is not deterministic; the host sorts them. Host and CPU reference:
// src/sfm/features/detect.rs.
//
// Two entry points: `candidates` lists the pixels that pass the cheap
// contrast and validity test (counter[1] of them), a run of RUN pixels of
// a row per invocation with one atomic per run, and `main` tests and
// refines only those, one per invocation. In one pass over every pixel the
// neighbour tests ran in nearly every SIMD group, for the one or two lanes
// that passed: SIMD drivers, lavapipe's most of all, pay for a group's
// loop while any lane is in it.
#import dispatch
#import keypoint

struct Params {
    width: u32,
    height: u32,
    layers: u32,
    octave: u32,
    // the DoG level (1..=scales) whose extrema are found
    level: u32,
    scales: u32,
    border: u32,
    max_keypoints: u32,
    sigma0: f32,
    contrast: f32,
    edge: f32,
    // `candidates`: runs per row of the interior (inside the border)
    runs: u32,
    // `main`: how many pixels `candidates` listed
    candidates: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// detect.rs's CANDIDATE_RUN (a kernels test holds the two equal)
const RUN: u32 = 32u;

@group(0) @binding(0) var<uniform> params: Params;
// Gaussian levels level-1 .. level+2 of this octave.
@group(0) @binding(1) var<storage, read> g0: array<f32>;
@group(0) @binding(2) var<storage, read> g1: array<f32>;
@group(0) @binding(3) var<storage, read> g2: array<f32>;
@group(0) @binding(4) var<storage, read> g3: array<f32>;
@group(0) @binding(5) var<storage, read> valid: array<f32>;
@group(0) @binding(6) var<storage, read_write> keypoints: array<Keypoint>;
// [0]: keypoints appended, [1]: candidates listed
@group(0) @binding(7) var<storage, read_write> counter: array<atomic<u32>>;
// pixel indices, one per candidate
@group(0) @binding(8) var<storage, read_write> cand: array<u32>;

// `valid` is a blurred validity mask: a keypoint needs its neighbourhood
// valid, not just its own pixel, or mask borders (a tripod) become features.
const VALID_MIN: f32 = 0.999;

// DoG below, at and above the level, at pixel index i. Separate functions,
// never one selected by a loop variable: a branch between buffers inside the
// neighbourhood loop made this kernel 7x slower on lavapipe.
fn d0(i: u32) -> f32 {
    return g1[i] - g0[i];
}

fn d1(i: u32) -> f32 {
    return g2[i] - g1[i];
}

fn d2(i: u32) -> f32 {
    return g3[i] - g2[i];
}

fn passes(i: u32) -> bool {
    return abs(d1(i)) >= 0.5 * params.contrast && valid[i] >= VALID_MIN;
}

@compute @workgroup_size(64, 1, 1)
fn candidates(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let item = workgroup_linear(wid, nwg) * 64u + li;
    let w = params.width;
    let h = params.height;
    let b = params.border;
    let rows = h - 2u * b;
    let row = item / params.runs;
    if row >= params.layers * rows {
        return;
    }
    let x0 = b + (item % params.runs) * RUN;
    let n = min(RUN, w - b - x0);
    let base = ((row / rows) * h + b + row % rows) * w + x0;
    var bits = 0u;
    for (var k = 0u; k < n; k++) {
        if passes(base + k) {
            bits |= 1u << k;
        }
    }
    if bits == 0u {
        return;
    }
    var at = atomicAdd(&counter[1], countOneBits(bits));
    for (var k = 0u; k < n; k++) {
        if (bits & (1u << k)) != 0u {
            cand[at] = base + k;
            at++;
        }
    }
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let item = workgroup_linear(wid, nwg) * 64u + li;
    if item >= params.candidates {
        return;
    }
    let i = cand[item];
    let w = params.width;
    let h = params.height;
    let t = Tile(i / (w * h), i % w, (i / w) % h);
    let v = d1(i);
    // The level's own neighbours first, then the levels below and above,
    // leaving as soon as neither extremum is possible: nearly every pixel
    // fails within the first few comparisons.
    // The first neighbour decides which of the two the pixel can be.
    let wi = i32(w);
    let first = d1(u32(i32(i) - wi - 1));
    if !(v > first) && !(v < first) {
        return;
    }
    let is_max = v > first;
    for (var k = 1; k < 9; k++) {
        if k == 4 {
            continue;
        }
        let j = u32(i32(i) + (k / 3 - 1) * wi + (k % 3 - 1));
        let b = d1(j);
        if (is_max && !(v > b)) || (!is_max && !(v < b)) {
            return;
        }
    }
    for (var k = 0; k < 9; k++) {
        let j = u32(i32(i) + (k / 3 - 1) * wi + (k % 3 - 1));
        let a = d0(j);
        let c = d2(j);
        if (is_max && !(v > a && v > c)) || (!is_max && !(v < a && v < c)) {
            return;
        }
    }
    let iw = w;
    let dx = 0.5 * (d1(i + 1u) - d1(i - 1u));
    let dy = 0.5 * (d1(i + iw) - d1(i - iw));
    let ds = 0.5 * (d2(i) - d0(i));
    let dxx = d1(i + 1u) + d1(i - 1u) - 2.0 * v;
    let dyy = d1(i + iw) + d1(i - iw) - 2.0 * v;
    let dss = d2(i) + d0(i) - 2.0 * v;
    let dxy = 0.25 * (d1(i + iw + 1u) - d1(i + iw - 1u) - d1(i - iw + 1u) + d1(i - iw - 1u));
    let dxs = 0.25 * (d2(i + 1u) - d2(i - 1u) - d0(i + 1u) + d0(i - 1u));
    let dys = 0.25 * (d2(i + iw) - d2(i - iw) - d0(i + iw) + d0(i - iw));
    // Solve H off = -g by Cramer's rule.
    let det = dxx * (dyy * dss - dys * dys) - dxy * (dxy * dss - dys * dxs) + dxs * (dxy * dys - dyy * dxs);
    if abs(det) < 1e-12 {
        return;
    }
    let ox = -(dx * (dyy * dss - dys * dys) - dxy * (dy * dss - dys * ds) + dxs * (dy * dys - dyy * ds)) / det;
    let oy = -(dxx * (dy * dss - dys * ds) - dx * (dxy * dss - dys * dxs) + dxs * (dxy * ds - dy * dxs)) / det;
    let os = -(dxx * (dyy * ds - dy * dys) - dxy * (dxy * ds - dy * dxs) + dx * (dxy * dys - dyy * dxs)) / det;
    if abs(ox) > 0.6 || abs(oy) > 0.6 || abs(os) > 0.6 {
        return;
    }
    let response = v + 0.5 * (dx * ox + dy * oy + ds * os);
    if abs(response) < params.contrast {
        return;
    }
    let tr = dxx + dyy;
    let det2 = dxx * dyy - dxy * dxy;
    let e = params.edge;
    if det2 <= 0.0 || tr * tr * e >= (e + 1.0) * (e + 1.0) * det2 {
        return;
    }
    let k = atomicAdd(&counter[0], 1u);
    if k >= params.max_keypoints {
        return;
    }
    let sigma = params.sigma0 * exp2((f32(params.level) + os) / f32(params.scales));
    keypoints[k] = Keypoint(f32(t.x) + ox, f32(t.y) + oy, sigma, response, t.layer, params.octave, params.level, 0u);
}
