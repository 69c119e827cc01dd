// Pixel access for kernels that declare `src: array<u32>` and `dst: array<u32>`.
// Layout and rounding match src/raster.rs exactly:
//   PIXEL_FORMAT 0: RGBA8, one word per pixel, r | g << 8 | b << 16 | a << 24;
//   PIXEL_FORMAT 1: PIXEL_CHANNELS f32 words per pixel.
// The format is a pipeline constant, set by the host per pipeline variant
// (src/resample/mod.rs, ImageJob), not a uniform: a per-fetch branch on a
// uniform made lavapipe 2.5x slower, while a constant folds away.

#import pack

override PIXEL_FORMAT: u32 = 0u;
override PIXEL_CHANNELS: u32 = 4u;

// A source image may be bound a band of rows at a time, where the whole
// would pass the binding limit: `src` then holds rows [band_start,
// band_start + band_rows) and band_rows > 0 (0: the whole image).
struct RasterDesc {
    width: u32,
    height: u32,
    band_start: u32,
    band_rows: u32,
}

const FORMAT_RGBA8: u32 = 0u;

fn fetch_src(i: u32) -> vec4<f32> {
    if PIXEL_FORMAT == FORMAT_RGBA8 {
        return unpack4x8unorm(src[i]);
    }
    let b = i * PIXEL_CHANNELS;
    var v = vec4<f32>(bitcast<f32>(src[b]), 0.0, 0.0, 0.0);
    if PIXEL_CHANNELS > 1u { v.y = bitcast<f32>(src[b + 1u]); }
    if PIXEL_CHANNELS > 2u { v.z = bitcast<f32>(src[b + 2u]); }
    if PIXEL_CHANNELS > 3u { v.w = bitcast<f32>(src[b + 3u]); }
    return v;
}

fn store_dst(i: u32, v: vec4<f32>) {
    if PIXEL_FORMAT == FORMAT_RGBA8 {
        dst[i] = pack_rgba8(v);
        return;
    }
    let b = i * PIXEL_CHANNELS;
    dst[b] = bitcast<u32>(v.x);
    if PIXEL_CHANNELS > 1u { dst[b + 1u] = bitcast<u32>(v.y); }
    if PIXEL_CHANNELS > 2u { dst[b + 2u] = bitcast<u32>(v.z); }
    if PIXEL_CHANNELS > 3u { dst[b + 3u] = bitcast<u32>(v.w); }
}

// Bilinear blend of four taps with weights w. Masked: alpha is validity, so
// colour is alpha-weighted (premultiplied) and alpha becomes the coverage.
fn blend4(t0: vec4<f32>, t1: vec4<f32>, t2: vec4<f32>, t3: vec4<f32>, w: vec4<f32>, masked: bool) -> vec4<f32> {
    if !masked {
        return t0 * w.x + t1 * w.y + t2 * w.z + t3 * w.w;
    }
    let wa = w * vec4<f32>(t0.w, t1.w, t2.w, t3.w);
    let s = wa.x + wa.y + wa.z + wa.w;
    if s <= 0.0 {
        return vec4<f32>(0.0);
    }
    let rgb = (t0.xyz * wa.x + t1.xyz * wa.y + t2.xyz * wa.z + t3.xyz * wa.w) / s;
    return vec4<f32>(rgb, s);
}
