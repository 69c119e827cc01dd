// Spherical plane sweep for multi-view depth priors. One invocation takes
// one pixel of the reference panorama and sweeps depth hypotheses, uniform
// in inverse depth over its own range (`range`: the whole scene on the
// coarse pass, a few coarse steps around the coarse winner on the fine one).
// At each depth the 5x5 tangent-plane patch around the pixel's bearing is
// placed on the sphere-tangent (fronto-parallel) plane at that depth, and
// every tap is projected exactly into each source panorama; the depth's
// score is the mean of the `best_k` highest NCCs over the sources (the
// others may be occluded). The best score is refined by a parabola in
// inverse depth.
// Host and CPU twin: src/geometry/mvs.rs.
#import dispatch
#import lum_erp
#import mvs_source

const RADIUS: i32 = 2;
const TAPS: u32 = 25u;
const MAX_SOURCES: u32 = 8u;
const MIN_ALPHA: f32 = 0.99;
// Steps around the peak that the second-best score ignores.
const EXCLUSION: u32 = 2u;

struct Params {
    width: u32,
    height: u32,
    n_src: u32,
    steps: u32,
    base_ref: u32,
    best_k: u32,
    n_pixels: u32,
    _pad0: u32,
    patch_step: f32, // radians between taps
    min_std: f32,    // least luminance std of a reference patch
    _pad1: f32,
    _pad2: f32,
}

struct Depth {
    depth: f32,  // along the bearing; 0 where invalid
    score: f32,  // best aggregated NCC
    second: f32, // best aggregated NCC more than EXCLUSION steps from the peak
    valid: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var images: texture_2d_array<u32>; // luminance quads (common/lum_erp.wgsl)
@group(0) @binding(2) var<storage, read> sources: array<Source>;
@group(0) @binding(3) var<storage, read> range: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<Depth>;

// Tangent axes at u: east and north-ish; any fixed basis would do as long
// as the CPU twin uses the same.
fn tangent_a(u: vec3<f32>) -> vec3<f32> {
    let up = select(vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(1.0, 0.0, 0.0), abs(u.y) > 0.9);
    return normalize(cross(up, u));
}

// NCC of the normalised reference patch `pa` against source `s` at
// depth `d`: tap (i, j) is the point d * (u + (i a + j n) step) in the
// reference camera, seen from the source. -1 where masked or flat.
fn source_ncc(s: u32, ru: vec3<f32>, ra: vec3<f32>, rn: vec3<f32>, d: f32, pa: ptr<function, array<f32, 25>>) -> f32 {
    let src = sources[s];
    let t = src.trans.xyz;
    let first = quads_base(src.base, params.width, params.height);
    let ref_v = sample_lum(first, params.width, params.height, d * ru + t).x;
    var sb = 0.0;
    var sbb = 0.0;
    var sab = 0.0;
    var cov = true;
    var m = 0u;
    for (var j = -RADIUS; j <= RADIUS; j++) {
        for (var i = -RADIUS; i <= RADIUS; i++) {
            let x = d * (ru + (f32(i) * ra + f32(j) * rn) * params.patch_step) + t;
            let v = sample_lum(first, params.width, params.height, x);
            let dv = v.x - ref_v;
            cov = cov && v.y >= MIN_ALPHA;
            sb += dv;
            sbb += dv * dv;
            sab += (*pa)[m] * dv;
            m++;
        }
    }
    let var_b = sbb - sb * sb / f32(TAPS);
    return select(-1.0, sab * inverseSqrt(max(var_b, 1e-20)), cov && var_b > 1e-10);
}

fn invalid(p: u32) {
    out[p] = Depth(0.0, -1.0, -1.0, 0u);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let p = workgroup_linear(wid, nwg) * 64u + li;
    if p >= params.n_pixels {
        return;
    }
    let n_src = min(params.n_src, MAX_SOURCES);
    let k = min(params.best_k, n_src);
    let rg = range[p];
    if n_src == 0u || k == 0u || params.steps == 0u || !(rg.x > 0.0) || !(rg.y >= rg.x) {
        invalid(p);
        return;
    }
    let col = p % params.width;
    let row = p / params.width;
    let u = erp_bearing(f32(col) + 0.5, f32(row) + 0.5, f32(params.width), f32(params.height));
    let a = tangent_a(u);
    let n = cross(u, a);
    var pa: array<f32, 25>;
    var sum = 0.0;
    var covered = true;
    var m = 0u;
    let first = quads_base(params.base_ref, params.width, params.height);
    for (var j = -RADIUS; j <= RADIUS; j++) {
        for (var i = -RADIUS; i <= RADIUS; i++) {
            let v = sample_lum(first, params.width, params.height, u + (f32(i) * a + f32(j) * n) * params.patch_step);
            covered = covered && v.y >= MIN_ALPHA;
            pa[m] = v.x;
            sum += v.x;
            m++;
        }
    }
    let mean = sum / f32(TAPS);
    var ss = 0.0;
    for (var q = 0u; q < TAPS; q++) {
        pa[q] -= mean;
        ss += pa[q] * pa[q];
    }
    if !covered || ss < 1e-10 || sqrt(ss / f32(TAPS)) < params.min_std {
        invalid(p);
        return;
    }
    let inv = inverseSqrt(ss);
    for (var q = 0u; q < TAPS; q++) {
        pa[q] *= inv;
    }
    // The reference axes seen in each source's frame.
    var ru: array<vec3<f32>, 8>;
    var ra: array<vec3<f32>, 8>;
    var rn: array<vec3<f32>, 8>;
    for (var s = 0u; s < n_src; s++) {
        let src = sources[s];
        let rot = transpose(mat3x3<f32>(src.rot0.xyz, src.rot1.xyz, src.rot2.xyz));
        ru[s] = rot * u;
        ra[s] = rot * a;
        rn[s] = rot * n;
    }
    var best = -2.0;
    var best_s = 0u;
    var second = -2.0;
    var prev = -2.0;
    var before = -2.0;
    var after = -2.0;
    let denom = f32(max(params.steps, 2u) - 1u);
    for (var st = 0u; st < params.steps; st++) {
        // From near (rg.y) to far (rg.x).
        let w = select(f32(st) / denom, 0.5, params.steps == 1u);
        let d = 1.0 / mix(rg.y, rg.x, w);
        var top: array<f32, 8>;
        for (var s = 0u; s < n_src; s++) {
            // Insertion into a descending list.
            var v = source_ncc(s, ru[s], ra[s], rn[s], d, &pa);
            for (var q = 0u; q <= s; q++) {
                if q == s {
                    top[q] = v;
                } else if v > top[q] {
                    let tmp = top[q];
                    top[q] = v;
                    v = tmp;
                }
            }
        }
        var score = 0.0;
        for (var q = 0u; q < k; q++) {
            score += top[q];
        }
        score /= f32(k);
        // Online peak tracking, the same rules as dense_epipolar.
        if st == best_s + 1u {
            after = score;
        }
        if score > best {
            if st > best_s + EXCLUSION {
                second = max(second, best);
            }
            best = score;
            best_s = st;
            before = prev;
            after = -2.0;
        } else if st > best_s + EXCLUSION {
            second = max(second, score);
        }
        prev = score;
    }
    var delta = 0.0;
    let den = before - 2.0 * best + after;
    if before > -2.0 && after > -2.0 && den < 0.0 {
        delta = clamp(0.5 * (before - after) / den, -0.5, 0.5);
    }
    let w = select((f32(best_s) + delta) / denom, 0.5, params.steps == 1u);
    out[p] = Depth(1.0 / mix(rg.y, rg.x, w), best, second, 1u);
}
