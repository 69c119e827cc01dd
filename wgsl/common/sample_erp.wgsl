// Bilinear ERP sampling with the right topology: columns wrap across the
// seam, and a row past a pole is the edge row half a turn away.
// Twin: src/resample/sample.rs.
#import pixel

fn erp_texel(d: RasterDesc, c: i32, r: i32) -> vec4<f32> {
    let w = i32(d.width);
    let h = i32(d.height);
    var cc = c;
    var rr = r;
    if rr < 0 {
        rr = -1 - rr;
        cc += w / 2;
    } else if rr >= h {
        rr = 2 * h - 1 - rr;
        cc += w / 2;
    }
    cc = ((cc % w) + w) % w;
    return fetch_src(d, u32(rr) * d.width + u32(cc));
}

fn sample_erp(d: RasterDesc, p: vec2<f32>, masked: bool) -> vec4<f32> {
    let f = p - vec2<f32>(0.5);
    let f0 = floor(f);
    let t = f - f0;
    let c = i32(f0.x);
    let r = i32(f0.y);
    let w = vec4<f32>((1.0 - t.x) * (1.0 - t.y), t.x * (1.0 - t.y), (1.0 - t.x) * t.y, t.x * t.y);
    return blend4(erp_texel(d, c, r), erp_texel(d, c + 1, r), erp_texel(d, c, r + 1), erp_texel(d, c + 1, r + 1), w, masked);
}
