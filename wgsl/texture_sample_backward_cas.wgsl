// Texture lookup, backward, for adapters without float atomics:
// common/texel_scatter.wgsl with each add a compare-and-swap loop on the
// f32's bits (common/cas_add.wgsl). Host and CPU reference:
// src/texture/sample.rs.
#import cas_add
#import texel_scatter

// f32 bits
@group(0) @binding(4) var<storage, read_write> cas_sums: array<atomic<u32>>;

fn scatter_add(i: u32, v: f32) {
    cas_add(i, v);
}
