// Brute-force nearest and second-nearest neighbours between two sets of
// 128-byte descriptors (32 packed u32 words each). One invocation per query
// descriptor of `a`; the descriptors of `b` come in uniform blocks of BLOCK,
// one dispatch per block, each carrying on the best two of the blocks
// before (all invocations read the same descriptor of `b` at the same time:
// see Access::Uniform). Distances are exact integers (sums of squared byte
// differences, < 2^24, exact in f32), so the GPU and the CPU reference
// (src/sfm/matching.rs) agree bit for bit; ties keep the lower index.
#import dispatch

const BLOCK: u32 = 512u; // descriptors of b per uniform block: 8 vec4<u32> each, 64 KiB

struct Params {
    n_a: u32,
    n_block: u32,  // descriptors in this block
    first: u32,    // index in b of the block's first descriptor
    carry: u32,    // 1: continue from `out`; 0: start afresh
}

// For each query: best index in b (0xffffffff if none), best and second distance.
struct Nearest {
    best: u32,
    d1: u32,
    d2: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<u32>>;
@group(0) @binding(2) var<uniform> block: array<vec4<u32>, 4096>;
@group(0) @binding(3) var<storage, read_write> out: array<Nearest>;

fn bytes(w: u32) -> vec4<f32> {
    return vec4<f32>(unpack4xU8(w));
}

fn ssd(q0: vec4<f32>, q1: vec4<f32>, q2: vec4<f32>, q3: vec4<f32>, v: vec4<u32>) -> f32 {
    let e0 = q0 - bytes(v.x);
    let e1 = q1 - bytes(v.y);
    let e2 = q2 - bytes(v.z);
    let e3 = q3 - bytes(v.w);
    return dot(e0, e0) + dot(e1, e1) + dot(e2, e2) + dot(e3, e3);
}

// The query is unpacked once, and the distance is written out word by word
// with constant indices only: a private array indexed at run time is spilled
// to memory and read lane by lane on llvmpipe (3x slower, measured), where
// constant indices keep it in registers.
@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let q = workgroup_linear(wid, nwg) * 64u + li;
    if q >= params.n_a {
        return;
    }
    let a0 = a[8u * q];
    let a1 = a[8u * q + 1u];
    let a2 = a[8u * q + 2u];
    let a3 = a[8u * q + 3u];
    let a4 = a[8u * q + 4u];
    let a5 = a[8u * q + 5u];
    let a6 = a[8u * q + 6u];
    let a7 = a[8u * q + 7u];
    let qa = array<vec4<f32>, 32>(
        bytes(a0.x), bytes(a0.y), bytes(a0.z), bytes(a0.w),
        bytes(a1.x), bytes(a1.y), bytes(a1.z), bytes(a1.w),
        bytes(a2.x), bytes(a2.y), bytes(a2.z), bytes(a2.w),
        bytes(a3.x), bytes(a3.y), bytes(a3.z), bytes(a3.w),
        bytes(a4.x), bytes(a4.y), bytes(a4.z), bytes(a4.w),
        bytes(a5.x), bytes(a5.y), bytes(a5.z), bytes(a5.w),
        bytes(a6.x), bytes(a6.y), bytes(a6.z), bytes(a6.w),
        bytes(a7.x), bytes(a7.y), bytes(a7.z), bytes(a7.w),
    );
    var best = 0xffffffffu;
    var d1 = 0xffffffffu;
    var d2 = 0xffffffffu;
    if params.carry != 0u {
        let o = out[q];
        best = o.best;
        d1 = o.d1;
        d2 = o.d2;
    }
    for (var t = 0u; t < params.n_block; t++) {
        let b = 8u * t;
        let s = ssd(qa[0], qa[1], qa[2], qa[3], block[b])
            + ssd(qa[4], qa[5], qa[6], qa[7], block[b + 1u])
            + ssd(qa[8], qa[9], qa[10], qa[11], block[b + 2u])
            + ssd(qa[12], qa[13], qa[14], qa[15], block[b + 3u])
            + ssd(qa[16], qa[17], qa[18], qa[19], block[b + 4u])
            + ssd(qa[20], qa[21], qa[22], qa[23], block[b + 5u])
            + ssd(qa[24], qa[25], qa[26], qa[27], block[b + 6u])
            + ssd(qa[28], qa[29], qa[30], qa[31], block[b + 7u]);
        let d = u32(s);
        if d < d1 {
            d2 = d1;
            d1 = d;
            best = params.first + t;
        } else if d < d2 {
            d2 = d;
        }
    }
    out[q] = Nearest(best, d1, d2, 0u);
}
