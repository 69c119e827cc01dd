// The data term of the view selection (TexRecon's gradient magnitude
// integral): for each face, the sum over the panorama pixels that see it of
// the luminance's Sobel gradient magnitude, weighted by the pixel's solid
// angle (cos phi), so that a face seen large and sharp scores high. Sums are
// fixed point (SCORE_SCALE per unit) in u32 atomics: integer adds commute,
// so the scores do not depend on the order the pixels run in. Host and CPU
// reference: src/texture/score.rs.
#import dispatch
#import erp

// A panorama too large for one binding is scored a band of rows at a time
// (the per-face sums add): `frags` are rows first .. first + rows, `src`
// holds rows src_first .. (the band and the rows its Sobel taps reach).
struct Params {
    width: u32,
    // the whole panorama's
    height: u32,
    masked: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
    first: u32,
    rows: u32,
    src_first: u32,
}

const SCORE_SCALE: f32 = 1024.0;

@group(0) @binding(0) var<uniform> params: Params;
// this panorama's fragments (raster_mesh at the image's size)
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
// RGBA8 panorama
@group(0) @binding(2) var<storage, read> src: array<u32>;
@group(0) @binding(3) var<storage, read_write> scores: array<atomic<u32>>;

// Luminance in 1/65280 units, exact in integers: (77 r + 150 g + 29 b) of the bytes.
fn lum(c: i32, r: i32) -> i32 {
    let p = src[erp_texel_index(c, r, params.width, params.height) - params.src_first * params.width];
    return 77 * i32(p & 0xffu) + 150 * i32((p >> 8u) & 0xffu) + 29 * i32((p >> 16u) & 0xffu);
}

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let px = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    if px.layer >= 1u || px.x >= params.width || px.y >= params.rows {
        return;
    }
    let face = frags[px.y * params.width + px.x].x;
    let row = params.first + px.y;
    if face == 0xffffffffu || (params.masked != 0u && (src[(row - params.src_first) * params.width + px.x] >> 24u) < 128u) {
        return;
    }
    let c = i32(px.x);
    let r = i32(row);
    let gx = (lum(c + 1, r - 1) + 2 * lum(c + 1, r) + lum(c + 1, r + 1)) - (lum(c - 1, r - 1) + 2 * lum(c - 1, r) + lum(c - 1, r + 1));
    let gy = (lum(c - 1, r + 1) + 2 * lum(c, r + 1) + lum(c + 1, r + 1)) - (lum(c - 1, r - 1) + 2 * lum(c, r - 1) + lum(c + 1, r - 1));
    // |Sobel| / 4 is the gradient per pixel; 65280 is the luminance's unit.
    // (Squared in f32: 4 * 65280 squared overflows an i32.)
    let g = vec2<f32>(f32(gx), f32(gy)) / (4.0 * 65280.0);
    let mag = sqrt(dot(g, g));
    let phi = PI * (f32(row) + 0.5) / f32(params.height) - HALF_PI;
    atomicAdd(&scores[face], u32(mag * cos(phi) * SCORE_SCALE + 0.5));
}
