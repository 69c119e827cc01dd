// Brute-force nearest and second-nearest neighbours between two sets of
// 128-byte descriptors (32 packed u32 words each), as a tiled product: each
// workgroup stages TILE_B descriptors of `b` in workgroup memory and every
// invocation scores its query against all of them. Distances are exact
// integers (squared byte differences summed through dot products), so the
// GPU and the CPU reference (src/sfm/matching.rs) agree bit for bit.
#import dispatch

const WORDS: u32 = 32u;
const TILE_B: u32 = 64u;

struct Params {
    n_a: u32,
    n_b: u32,
    _pad0: u32,
    _pad1: u32,
}

// For each query: best index in b (0xffffffff if none), best and second distance.
struct Nearest {
    best: u32,
    d1: u32,
    d2: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<u32>;
@group(0) @binding(2) var<storage, read> b: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<Nearest>;

var<workgroup> tile: array<u32, 2048>; // TILE_B * WORDS
var<workgroup> tile_norm: array<u32, 64>;

fn norm2(w: u32) -> u32 {
    return dot4U8Packed(w, w);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let q = workgroup_linear(wid, nwg) * 64u + li;
    let valid = q < params.n_a;
    // The query as integer-valued floats: products (<= 255^2) and their sums
    // over 128 bytes (< 2^24) are exact in f32, and f32 dot products are
    // 1.8x faster than dot4U8Packed on lavapipe.
    var qa: array<vec4<f32>, 32>;
    var qn = 0u;
    if valid {
        for (var k = 0u; k < WORDS; k++) {
            let w = a[q * WORDS + k];
            qa[k] = vec4<f32>(unpack4xU8(w));
            qn += norm2(w);
        }
    }
    var best = 0xffffffffu;
    var d1 = 0xffffffffu;
    var d2 = 0xffffffffu;
    for (var base = 0u; base < params.n_b; base += TILE_B) {
        // Stage one tile of b: each invocation loads one descriptor.
        let j = base + li;
        var n = 0u;
        for (var k = 0u; k < WORDS; k++) {
            var w = 0u;
            if j < params.n_b {
                w = b[j * WORDS + k];
            }
            tile[li * WORDS + k] = w;
            n += norm2(w);
        }
        tile_norm[li] = n;
        workgroupBarrier();
        let count = min(TILE_B, params.n_b - base);
        if valid {
            for (var t = 0u; t < count; t++) {
                var abf = 0.0;
                for (var k = 0u; k < WORDS; k++) {
                    abf += dot(qa[k], vec4<f32>(unpack4xU8(tile[t * WORDS + k])));
                }
                let ab = u32(abf);
                // |q - b|^2 = |q|^2 + |b|^2 - 2 q.b, exact in u32.
                let d = qn + tile_norm[t] - 2u * ab;
                if d < d1 {
                    d2 = d1;
                    d1 = d;
                    best = base + t;
                } else if d < d2 {
                    d2 = d;
                }
            }
        }
        workgroupBarrier();
    }
    if valid {
        out[q] = Nearest(best, d1, d2, 0u);
    }
}
