// Marching cubes, pass 2 of 3: each grid point writes the vertices on its
// crossed edges (+x, then +y, then +z) at its scanned offset, so every edge
// has exactly one vertex and neighbouring cells share it. Host and CPU
// reference: src/geometry/marching_cubes.rs.
#import dispatch
#import mc_grid

@group(0) @binding(0) var<uniform> grid: McGrid;
@group(0) @binding(1) var<storage, read> values: array<f32>;
@group(0) @binding(2) var<storage, read> info: array<u32>;
@group(0) @binding(3) var<storage, read> vertex_offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> positions: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= grid.n {
        return;
    }
    let flags = mc_flags(info[i]);
    if flags == 0u {
        return;
    }
    let local = mc_point(grid, i);
    let p = vec3<f32>(vec3<u32>(local.x, local.y, local.z + grid.z0));
    let f0 = values[i];
    let steps = array<u32, 3>(1u, grid.dims.x, grid.dims.x * grid.dims.y);
    var out = vertex_offsets[i];
    for (var a = 0u; a < 3u; a++) {
        if (flags & (1u << a)) == 0u {
            continue;
        }
        let f1 = values[i + steps[a]];
        // f0 and f1 straddle the level, so the denominator is never zero.
        let t = clamp((grid.level - f0) / (f1 - f0), 0.0, 1.0);
        var q = p;
        q[a] += t;
        let x = grid.origin + grid.spacing * q;
        positions[3u * out] = x.x;
        positions[3u * out + 1u] = x.y;
        positions[3u * out + 2u] = x.z;
        out += 1u;
    }
}
