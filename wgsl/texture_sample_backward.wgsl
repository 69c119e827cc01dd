// Texture lookup, backward, with float atomics (SHADER_FLOAT32_ATOMIC):
// common/texel_scatter.wgsl with each add an atomicAdd on an f32. Not
// deterministic (the adds round in scheduler order); training uses
// texture_sample_backward_fixed.wgsl. Host and CPU reference:
// src/texture/sample.rs.
#import texel_scatter

@group(0) @binding(4) var<storage, read_write> d_texels: array<atomic<f32>>;

fn scatter_add(i: u32, v: f32) {
    atomicAdd(&d_texels[i], v);
}
