// Hash encoding, backward, deterministic, with 64-bit atomics:
// common/hash_scatter.wgsl with each add one u64 atomic add of a
// fixed-point integer (common/fixed_add64.wgsl). The same bits as
// hash_encode_backward_fixed.wgsl; what training uses where the adapter has
// SHADER_INT64_ATOMIC_ALL_OPS. Host and CPU reference: src/geometry/hash_grid.rs.
#import fixed_add64
#import hash_scatter

// one u64 per value, the same bytes as fixed_add's low and high words
@group(0) @binding(4) var<storage, read_write> fixed_sums: array<atomic<u64>>;

fn scatter_add(i: u32, v: f32) {
    fixed_add(i, v);
}
