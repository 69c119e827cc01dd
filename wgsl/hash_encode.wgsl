// Hash encoding, forward: one invocation per (point, level) writes that
// level's HASH_FEATURES interpolated features. Output layout:
// features[(point * levels + level) * HASH_FEATURES + f]. Host and CPU
// reference: src/geometry/hash_grid.rs.
#import dispatch
#import hash_grid

@group(0) @binding(0) var<uniform> params: HashParams;
@group(0) @binding(1) var<uniform> levels: array<HashLevel, HASH_MAX_LEVELS>;
@group(0) @binding(2) var<storage, read> positions: array<f32>;
@group(0) @binding(3) var<storage, read> table: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read_write> features: array<vec2<f32>>;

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
        acc += c.weight[k] * table[c.entry[k]];
    }
    features[i] = acc;
}
