// Hash encoding, backward, with native float atomics
// (SHADER_FLOAT32_ATOMIC): common/hash_scatter.wgsl with each add an
// atomicAdd on an f32. Not deterministic; training uses
// hash_encode_backward_fixed.wgsl. Host and CPU reference:
// src/geometry/hash_grid.rs.
#import hash_scatter

@group(0) @binding(4) var<storage, read_write> d_table: array<atomic<f32>>;

fn scatter_add(i: u32, v: f32) {
    atomicAdd(&d_table[i], v);
}
