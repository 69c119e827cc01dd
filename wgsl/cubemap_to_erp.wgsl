// An ERP panorama from six stacked cube faces (the inverse of erp_to_cubemap).
// Host and CPU reference: src/resample/cubemap_to_erp.rs.
// Bilinear taps that fall off one edge of a face are re-projected onto the
// neighbouring face (nearest texel there), so there are no seams along cube
// edges. A tap off two edges at once points past a cube corner, where three
// faces meet and the face choice is a tie; it takes the mean of its two
// single-edge neighbours instead.
#import dispatch
#import erp
#import cube
#import pixel

struct Params {
    src_desc: RasterDesc,
    dst_desc: RasterDesc,
    size: u32,
    masked: u32,
    tiles_x: u32,
    tiles_per_layer: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

fn edge_texel(f: u32, i: i32, j: i32) -> vec4<f32> {
    let s = i32(params.size);
    var face = f;
    var ii = i;
    var jj = j;
    if i < 0 || j < 0 || i >= s || j >= s {
        let d = face_pixel_dir(f, f32(i) + 0.5, f32(j) + 0.5, f32(s));
        let fp = dir_to_face(d, f32(s));
        face = fp.face;
        ii = clamp(i32(floor(fp.p.x)), 0, s - 1);
        jj = clamp(i32(floor(fp.p.y)), 0, s - 1);
    }
    return fetch_src((face * params.size + u32(jj)) * params.size + u32(ii));
}

fn cube_texel(f: u32, i: i32, j: i32) -> vec4<f32> {
    let s = i32(params.size);
    let ci = clamp(i, 0, s - 1);
    let cj = clamp(j, 0, s - 1);
    if ci != i && cj != j {
        return 0.5 * (edge_texel(f, i, cj) + edge_texel(f, ci, j));
    }
    return edge_texel(f, i, j);
}

@compute @workgroup_size(TILE, TILE, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = tile_pixel(wid, nwg, lid, params.tiles_x, params.tiles_per_layer);
    let dd = params.dst_desc;
    if t.layer >= 1u || t.x >= dd.width || t.y >= dd.height {
        return;
    }
    let dir = erp_bearing(f32(t.x) + 0.5, f32(t.y) + 0.5, f32(dd.width), f32(dd.height));
    let fp = dir_to_face(dir, f32(params.size));
    let q = fp.p - vec2<f32>(0.5);
    let q0 = floor(q);
    let w = q - q0;
    let i = i32(q0.x);
    let j = i32(q0.y);
    let wt = vec4<f32>((1.0 - w.x) * (1.0 - w.y), w.x * (1.0 - w.y), (1.0 - w.x) * w.y, w.x * w.y);
    let s = i32(params.size);
    let masked = params.masked != 0u;
    var v: vec4<f32>;
    if i >= 0 && j >= 0 && i + 1 < s && j + 1 < s {
        // Interior: all four taps on this face. Kept apart from the edge path
        // so that SIMD lanes skip it together (3x faster on lavapipe).
        let base = (fp.face * params.size + u32(j)) * params.size + u32(i);
        v = blend4(fetch_src(base), fetch_src(base + 1u), fetch_src(base + params.size), fetch_src(base + params.size + 1u), wt, masked);
    } else {
        v = blend4(cube_texel(fp.face, i, j), cube_texel(fp.face, i + 1, j), cube_texel(fp.face, i, j + 1), cube_texel(fp.face, i + 1, j + 1), wt, masked);
    }
    store_dst(t.y * dd.width + t.x, v);
}
