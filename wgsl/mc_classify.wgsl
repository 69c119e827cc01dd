// Marching cubes, pass 1 of 3: per grid point, which of its three owned
// edges the level crosses, and the case and triangle count of the cell it
// anchors. Counts go to the scan inputs (vertex and triangle offsets after
// scan_blocks/scan_add). Host and CPU reference:
// src/geometry/marching_cubes.rs.
#import dispatch
#import mc_grid

@group(0) @binding(0) var<uniform> grid: McGrid;
@group(0) @binding(1) var<storage, read> values: array<f32>;
@group(0) @binding(2) var<storage, read> table: array<u32>;
@group(0) @binding(3) var<storage, read_write> info: array<u32>;
@group(0) @binding(4) var<storage, read_write> vertex_counts: array<u32>;
@group(0) @binding(5) var<storage, read_write> triangle_counts: array<u32>;

fn inside(i: u32) -> bool {
    return values[i] < grid.level;
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= grid.n {
        return;
    }
    let p = mc_point(grid, i);
    let d = grid.dims;
    let here = inside(i);
    var flags = 0u;
    if p.x + 1u < d.x && inside(i + 1u) != here {
        flags |= 1u;
    }
    if p.y + 1u < d.y && inside(i + d.x) != here {
        flags |= 2u;
    }
    if p.z + 1u < d.z && inside(i + d.x * d.y) != here {
        flags |= 4u;
    }
    var case_index = 0u;
    var tris = 0u;
    if p.x + 1u < d.x && p.y + 1u < d.y && p.z + 1u < d.z {
        for (var c = 0u; c < 8u; c++) {
            let q = p + vec3<u32>(c & 1u, (c >> 1u) & 1u, (c >> 2u) & 1u);
            if inside(mc_index(grid, q)) {
                case_index |= 1u << c;
            }
        }
        tris = table[case_index * MC_CASE_WORDS];
    }
    info[i] = flags | (case_index << 3u);
    vertex_counts[i] = countOneBits(flags);
    triangle_counts[i] = tris;
}
