// Hash encoding, backward: one invocation per (point, level) scatters
// weight * d_features into the 8 corner entries' gradients. The body that
// the three kernels share: each declares binding 4, the table's gradient,
// and `fn scatter_add(i: u32, v: f32)`, how one value is added into it
// (hash_encode_backward_fixed.wgsl, _backward.wgsl, _backward_cas.wgsl).
// Host and CPU reference: src/geometry/hash_grid.rs.
#import dispatch
#import hash_grid

@group(0) @binding(0) var<uniform> params: HashParams;
@group(0) @binding(1) var<uniform> levels: array<HashLevel, HASH_MAX_LEVELS>;
@group(0) @binding(2) var<storage, read> positions: array<f32>;
@group(0) @binding(3) var<storage, read> d_features: array<vec2<f32>>;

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
        scatter_add(e, c.weight[k] * g.x);
        scatter_add(e + 1u, c.weight[k] * g.y);
    }
}
