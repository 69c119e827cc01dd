// Bilinear and trilinear texture taps for the texture stage; twin:
// src/texture/sample.rs.
// A texture is `width x height` texels of `channels` f32 each, row-major.
// uv (0, 0) is the top-left corner of texel (0, 0) and (1, 1) the
// bottom-right corner of the last texel, as glTF lays out an image; texel
// centres sit at (i + 0.5) / size, and lookups clamp to the edge. The
// importing kernel declares `face_uv: array<f32>`, six per face: (u, v) of
// its three corners.
#import mip

struct Taps {
    // texel indices (y * width + x) of the four neighbours
    idx: vec4<u32>,
    weight: vec4<f32>,
}

// (u, v) of a fragment's hit on `face` at barycentrics (b1, b2).
fn fragment_uv(face: u32, b1: f32, b2: f32) -> vec2<f32> {
    let k = 6u * face;
    let uv0 = vec2<f32>(face_uv[k], face_uv[k + 1u]);
    let uv1 = vec2<f32>(face_uv[k + 2u], face_uv[k + 3u]);
    let uv2 = vec2<f32>(face_uv[k + 4u], face_uv[k + 5u]);
    return (1.0 - b1 - b2) * uv0 + b1 * uv1 + b2 * uv2;
}

fn bilinear_taps(uv: vec2<f32>, width: u32, height: u32) -> Taps {
    let size = vec2<f32>(f32(width), f32(height));
    // Clamped first, so that a wild uv cannot overflow the integer cast.
    let p = clamp(uv * size - 0.5, vec2<f32>(-1.0), size);
    let base = floor(p);
    let f = p - base;
    let hi = vec2<i32>(i32(width) - 1, i32(height) - 1);
    let i0 = clamp(vec2<i32>(base), vec2<i32>(0), hi);
    let i1 = clamp(vec2<i32>(base) + 1, vec2<i32>(0), hi);
    let w = i32(width);
    let idx = vec4<u32>(u32(i0.y * w + i0.x), u32(i0.y * w + i1.x), u32(i1.y * w + i0.x), u32(i1.y * w + i1.x));
    let weight = vec4<f32>((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    return Taps(idx, weight);
}

// Trilinear taps: bilinear at levels floor(lod) and the next, blended by
// lod's fraction (weights already multiplied in). `levels` 1 is plain
// bilinear and `lod` is then not read; `two` says whether `hi` is used.
struct MipTaps {
    lo: Taps,
    hi: Taps,
    two: bool,
}

fn level_taps(uv: vec2<f32>, width: u32, height: u32, k: u32, scale: f32) -> Taps {
    let l = mip_level(width, height, k);
    var t = bilinear_taps(uv, l.width, l.height);
    t.idx += vec4<u32>(l.offset);
    t.weight *= scale;
    return t;
}

fn mip_taps(uv: vec2<f32>, width: u32, height: u32, levels: u32, lod: f32) -> MipTaps {
    if levels <= 1u {
        return MipTaps(bilinear_taps(uv, width, height), bilinear_taps(uv, width, height), false);
    }
    // `select` keeps a NaN lod at level 0 rather than at an undefined one.
    let l = select(0.0, clamp(lod, 0.0, f32(levels - 1u)), lod >= 0.0);
    let k0 = min(u32(floor(l)), levels - 1u);
    let f = l - f32(k0);
    if k0 + 1u >= levels || f == 0.0 {
        let t = level_taps(uv, width, height, k0, 1.0);
        return MipTaps(t, t, false);
    }
    return MipTaps(level_taps(uv, width, height, k0, 1.0 - f), level_taps(uv, width, height, k0 + 1u, f), true);
}
