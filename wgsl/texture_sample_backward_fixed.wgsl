// Texture lookup, backward, deterministic: common/texel_scatter.wgsl with
// each add a 64-bit fixed-point integer add (common/fixed_add.wgsl), so the
// gradient does not depend on the order the fragments run in. What
// training uses; fixed_resolve.wgsl then gives the f32 gradient to
// mip_adjoint.wgsl. Host and CPU reference: src/texture/sample.rs.
#import fixed_add
#import texel_scatter

// low and high words per value (common/fixed_add.wgsl)
@group(0) @binding(4) var<storage, read_write> fixed_sums: array<atomic<u32>>;

fn scatter_add(i: u32, v: f32) {
    fixed_add(i, v);
}
