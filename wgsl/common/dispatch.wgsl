// Workgroups are numbered linearly. The host folds the count into x and y
// when it exceeds the per-dimension limit (src/gpu/kernel.rs, Workgroups),
// so a kernel must use this, never wid.x alone, and bound-check its items.
fn workgroup_linear(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

// Image kernels map one TILE x TILE workgroup to one tile of one layer
// (src/resample/mod.rs, TILE). 16x16 rather than 8x8: on lavapipe the
// per-workgroup overhead is large enough that this is 1.4x faster, and real
// GPUs are indifferent between 64 and 256 invocations.
const TILE: u32 = 16u;
struct Tile {
    layer: u32,
    x: u32,
    y: u32,
}

fn tile_pixel(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>, tiles_x: u32, tiles_per_layer: u32) -> Tile {
    let wl = workgroup_linear(wid, nwg);
    let t = wl % tiles_per_layer;
    return Tile(wl / tiles_per_layer, (t % tiles_x) * TILE + lid.x, (t / tiles_x) * TILE + lid.y);
}
