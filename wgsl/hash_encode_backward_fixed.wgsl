// Hash encoding, backward, deterministic: common/hash_scatter.wgsl with
// each add a 64-bit fixed-point integer add (common/fixed_add.wgsl), so the
// table gradient does not depend on the order the points run in. What
// training uses. Host and CPU reference: src/geometry/hash_grid.rs.
#import fixed_add
#import hash_scatter

// low and high words per value (common/fixed_add.wgsl)
@group(0) @binding(4) var<storage, read_write> fixed_sums: array<atomic<u32>>;

fn scatter_add(i: u32, v: f32) {
    fixed_add(i, v);
}
