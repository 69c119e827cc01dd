// Multiresolution hash encoding (Mueller et al. 2022), shared by
// hash_encode.wgsl and its two backward kernels. Host, layout and CPU
// reference: src/geometry/hash_grid.rs.
//
// Level l has `resolution` cells per axis over the normalised bounds, so
// (resolution + 1)^3 grid points; they index the level's `size` table
// entries directly when they fit and through the spatial hash otherwise.
// Each entry holds HASH_FEATURES f32 features; levels are concatenated.
struct HashParams {
    n_points: u32,
    levels: u32,
    _pad0: u32,
    _pad1: u32,
    bbox_min: vec3<f32>,
    _pad2: u32,
    bbox_size: vec3<f32>,
    _pad3: u32,
}

struct HashLevel {
    resolution: u32,
    // First entry of the level in the table.
    offset: u32,
    // Entries of the level: a power of two when hashed.
    size: u32,
    hashed: u32,
}

// Features per entry: the kernels read and write an entry as one vec2
// (one load where two scalar ones cost twice as much on lavapipe).
const HASH_FEATURES: u32 = 2u;

// The level table is a uniform block of this many (HashGridConfig::check):
// every invocation of a dispatch walks it.
const HASH_MAX_LEVELS: u32 = 32u;

// The 8 corners of the cell holding x at one level: table entries and
// trilinear weights.
struct HashCorners {
    entry: array<u32, 8>,
    weight: array<f32, 8>,
}

fn hash_corners(p: HashParams, lv: HashLevel, x: vec3<f32>) -> HashCorners {
    let unit = clamp((x - p.bbox_min) / p.bbox_size, vec3<f32>(0.0), vec3<f32>(1.0));
    let res = f32(lv.resolution);
    let s = unit * res;
    let cell = min(vec3<u32>(floor(s)), vec3<u32>(lv.resolution - 1u));
    let f = s - vec3<f32>(cell);
    var out: HashCorners;
    let side = lv.resolution + 1u;
    for (var c = 0u; c < 8u; c++) {
        let d = vec3<u32>(c & 1u, (c >> 1u) & 1u, (c >> 2u) & 1u);
        let g = cell + d;
        var idx: u32;
        if lv.hashed == 0u {
            idx = g.x + side * (g.y + side * g.z);
        } else {
            idx = (g.x ^ (g.y * 2654435761u) ^ (g.z * 805459861u)) & (lv.size - 1u);
        }
        out.entry[c] = lv.offset + idx;
        let wx = select(1.0 - f.x, f.x, d.x == 1u);
        let wy = select(1.0 - f.y, f.y, d.y == 1u);
        let wz = select(1.0 - f.z, f.z, d.z == 1u);
        out.weight[c] = wx * wy * wz;
    }
    return out;
}
