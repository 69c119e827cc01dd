// Marching cubes, pass 3 of 3: each cell writes its triangles at its scanned
// offset, naming each vertex by the grid point that owns its edge (the
// edge's lower corner) and the edge's rank among that point's crossed
// edges. Host and CPU reference: src/geometry/marching_cubes.rs.
#import dispatch
#import mc_grid

@group(0) @binding(0) var<uniform> grid: McGrid;
@group(0) @binding(1) var<storage, read> table: array<u32>;
@group(0) @binding(2) var<storage, read> info: array<u32>;
@group(0) @binding(3) var<storage, read> vertex_offsets: array<u32>;
@group(0) @binding(4) var<storage, read> triangle_offsets: array<u32>;
@group(0) @binding(5) var<storage, read_write> triangles: array<u32>;

// Edge e of a cell: its lower corner and its axis (mc_table.rs, EDGES).
fn edge_corner(e: u32) -> u32 {
    let corners = array<u32, 12>(0u, 0u, 0u, 1u, 1u, 2u, 2u, 3u, 4u, 4u, 5u, 6u);
    return corners[e];
}

fn edge_axis(e: u32) -> u32 {
    let axes = array<u32, 12>(0u, 1u, 2u, 1u, 2u, 0u, 2u, 2u, 0u, 1u, 1u, 0u);
    return axes[e];
}

fn edge_vertex(cell: vec3<u32>, e: u32) -> u32 {
    let c = edge_corner(e);
    let owner = mc_index(grid, cell + vec3<u32>(c & 1u, (c >> 1u) & 1u, (c >> 2u) & 1u));
    let a = edge_axis(e);
    let below = mc_flags(info[owner]) & ((1u << a) - 1u);
    return vertex_offsets[owner] + countOneBits(below);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= grid.n {
        return;
    }
    let case_index = mc_case(info[i]);
    let base = case_index * MC_CASE_WORDS;
    let count = table[base];
    if count == 0u {
        return;
    }
    let cell = mc_point(grid, i);
    var out = triangle_offsets[i];
    for (var k = 0u; k < count; k++) {
        for (var j = 0u; j < 3u; j++) {
            triangles[3u * (out + k) + j] = edge_vertex(cell, table[base + 1u + 3u * k + j]);
        }
    }
}
