// The sample grid of marching cubes (src/geometry/marching_cubes.rs): point
// (x, y, z) is word x + nx * (y + ny * z); the cell with that point as its
// lowest corner has the same index. Corner c of a cell is at offset
// (c & 1, (c >> 1) & 1, (c >> 2) & 1) and the table (mc_table.rs) stores,
// per case, a count and then up to MC_MAX_TRIANGLES edge triples.
struct McGrid {
    dims: vec3<u32>,
    n: u32,
    origin: vec3<f32>,
    spacing: f32,
    level: f32,
    // Layer of the whole grid where this slab starts (positions use it).
    z0: u32,
    _pad1: u32,
    _pad2: u32,
}

const MC_MAX_TRIANGLES: u32 = 12u;
const MC_CASE_WORDS: u32 = 37u;

// Point info word: bits 0..2 flag the crossed edges owned by the point
// (+x, +y, +z), bits 3..10 hold the case of the cell it anchors (0 when it
// anchors none).
fn mc_flags(info: u32) -> u32 {
    return info & 7u;
}

fn mc_case(info: u32) -> u32 {
    return (info >> 3u) & 255u;
}

fn mc_point(g: McGrid, i: u32) -> vec3<u32> {
    let nx = g.dims.x;
    let ny = g.dims.y;
    return vec3<u32>(i % nx, (i / nx) % ny, i / (nx * ny));
}

fn mc_index(g: McGrid, p: vec3<u32>) -> u32 {
    return p.x + g.dims.x * (p.y + g.dims.y * p.z);
}
