// Hash encoding, backward, deterministic: the same scatter as
// hash_encode_backward.wgsl, each add a 64-bit fixed-point integer add
// (common/fixed_add.wgsl), so the table gradient does not depend on the
// order the points run in. What training uses. Host and CPU reference:
// src/geometry/hash_grid.rs.
#import dispatch
#import fixed_add
#import hash_grid

@group(0) @binding(0) var<uniform> params: HashParams;
@group(0) @binding(1) var<uniform> levels: array<HashLevel, HASH_MAX_LEVELS>;
@group(0) @binding(2) var<storage, read> positions: array<f32>;
@group(0) @binding(3) var<storage, read> d_features: array<vec2<f32>>;
// low and high words per value (common/fixed_add.wgsl)
@group(0) @binding(4) var<storage, read_write> fixed_sums: array<atomic<u32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n_points * params.levels {
        return;
    }
    let point = i / params.levels;
    let level = i % params.levels;
    let x = vec3<f32>(positions[3u * point], positions[3u * point + 1u], positions[3u * point + 2u]);
    let g = d_features[i];
    if all(g == vec2<f32>(0.0)) {
        return;
    }
    let c = hash_corners(params, levels[level], x);
    for (var k = 0u; k < 8u; k++) {
        let e = c.entry[k] * HASH_FEATURES;
        fixed_add(e, c.weight[k] * g.x);
        fixed_add(e + 1u, c.weight[k] * g.y);
    }
}
