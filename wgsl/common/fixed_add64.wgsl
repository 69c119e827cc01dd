// common/fixed_add.wgsl's add in one 64-bit atomic, for adapters with
// SHADER_INT64_ATOMIC_ALL_OPS. The including kernel declares
// `fixed_sums: array<atomic<u64>>`: the same bytes as fixed_add's two u32
// words per value (little-endian, low word first), so fixed_resolve.wgsl and
// adam_fixed.wgsl read either, and both adds leave the same bits. On
// lavapipe the one add is about twice as fast as the two with their carry.
#import fixed_point

// fixed_sums[value i] += v.
fn fixed_add(i: u32, v: f32) {
    let w = fixed_encode(v);
    if w.x == 0u && w.y == 0u {
        return;
    }
    atomicAdd(&fixed_sums[i], u64(w.x) | (u64(w.y) << 32u));
}
