// The atomic add of common/fixed_point.wgsl's numbers. The including kernel
// declares `fixed_sums: array<atomic<u32>>`, two words per value, low then
// high: side by side, so an add touches one cache line. (Two buffers, one
// per word, made the hash table's scatter 2.4x slower on lavapipe: its
// random entries then cost two cache misses each.)
#import fixed_point

// fixed_sums[value i] += v.
fn fixed_add(i: u32, v: f32) {
    let w = fixed_encode(v);
    if w.x == 0u && w.y == 0u {
        return;
    }
    let old = atomicAdd(&fixed_sums[2u * i], w.x);
    // The low word wrapped exactly when old + w.x (mod 2^32) fell below old.
    let carry = select(0u, 1u, old + w.x < old);
    // Often nothing to add: a small positive v that does not wrap the low
    // word, or a small negative one (high word ~0) that does.
    let h = w.y + carry;
    if h != 0u {
        atomicAdd(&fixed_sums[2u * i + 1u], h);
    }
}
