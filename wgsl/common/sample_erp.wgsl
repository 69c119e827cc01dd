// Bilinear ERP sampling with the right topology: columns wrap across the
// seam, and a row past a pole is the edge row half a turn away.
// Twin: src/resample/sample.rs.
#import pixel
#import erp

// Bands overlap by one row (the bilinear footprint less one), and a sample
// belongs to the band that holds its upper tap row without being that
// band's overlap row (the last band keeps its last row): every sample has
// exactly one owner, whose band holds both its tap rows, so a banded pass
// writes what the unbanded one does, bit for bit. Twin: sample::band_owns.
fn erp_band_owns(d: RasterDesc, p: vec2<f32>) -> bool {
    if d.band_rows == 0u {
        return true;
    }
    let r0 = u32(clamp(i32(floor(p.y - 0.5)), 0, i32(d.height) - 1));
    let end = d.band_start + d.band_rows;
    let owned_end = select(end - 1u, end, end >= d.height);
    return r0 >= d.band_start && r0 < owned_end;
}

fn erp_texel(d: RasterDesc, c: i32, r: i32) -> vec4<f32> {
    return fetch_src(erp_texel_index(c, r, d.width, d.height));
}

// `p` in continuous pixel coordinates with x in [0, W] and y in [0, H], as
// erp_project returns them. The four taps share their wrapped columns and
// rows, so the topology is resolved once per sample, not once per tap.
fn sample_erp(d: RasterDesc, p: vec2<f32>, masked: bool) -> vec4<f32> {
    let f = p - vec2<f32>(0.5);
    let f0 = floor(f);
    let t = f - f0;
    let w = i32(d.width);
    let h = i32(d.height);
    let half = w / 2;
    var c0 = i32(f0.x);
    c0 = select(c0, c0 + w, c0 < 0);
    c0 = select(c0, c0 - w, c0 >= w);
    var c1 = select(c0 + 1, 0, c0 + 1 >= w);
    let r = i32(f0.y);
    // Rows past a pole are the edge row half a turn away.
    var c0a = c0;
    var c1a = c1;
    var c0b = c0;
    var c1b = c1;
    let r0 = select(r, 0, r < 0);
    let r1 = select(r + 1, h - 1, r + 1 >= h);
    if r < 0 {
        c0a = select(c0 + half, c0 + half - w, c0 + half >= w);
        c1a = select(c1 + half, c1 + half - w, c1 + half >= w);
    }
    if r + 1 >= h {
        c0b = select(c0 + half, c0 + half - w, c0 + half >= w);
        c1b = select(c1 + half, c1 + half - w, c1 + half >= w);
    }
    let row0 = (u32(r0) - d.band_start) * d.width;
    let row1 = (u32(r1) - d.band_start) * d.width;
    let wt = vec4<f32>((1.0 - t.x) * (1.0 - t.y), t.x * (1.0 - t.y), (1.0 - t.x) * t.y, t.x * t.y);
    return blend4(
        fetch_src(row0 + u32(c0a)),
        fetch_src(row0 + u32(c1a)),
        fetch_src(row1 + u32(c0b)),
        fetch_src(row1 + u32(c1b)),
        wt,
        masked,
    );
}
