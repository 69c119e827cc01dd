// Hash encoding, forward: one invocation per (point, level) writes that
// level's HASH_FEATURES interpolated features. Output layout:
// features[(point * levels + level) * HASH_FEATURES + f]. Host and CPU
// reference: src/geometry/hash_grid.rs.
#import dispatch
#import hash_grid

@group(0) @binding(0) var<uniform> params: HashParams;
@group(0) @binding(1) var<storage, read> levels: array<HashLevel>;
@group(0) @binding(2) var<storage, read> positions: array<f32>;
@group(0) @binding(3) var<storage, read> table: array<f32>;
@group(0) @binding(4) var<storage, read_write> features: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n_points * params.levels {
        return;
    }
    let point = i / params.levels;
    let level = i % params.levels;
    let x = vec3<f32>(positions[3u * point], positions[3u * point + 1u], positions[3u * point + 2u]);
    let c = hash_corners(params, levels[level], x);
    var acc = vec2<f32>(0.0);
    for (var k = 0u; k < 8u; k++) {
        let e = c.entry[k] * HASH_FEATURES;
        acc += c.weight[k] * vec2<f32>(table[e], table[e + 1u]);
    }
    features[i * HASH_FEATURES] = acc.x;
    features[i * HASH_FEATURES + 1u] = acc.y;
}
