// The rendered image of one view and what SSIM blurs: per pixel, diffuse
// plus (optionally) specular colour, and per channel the planes x, y, xx, yy,
// xy (five per channel, four to a vec4: common/planes.wgsl) with the target y; plane 15 is the
// pixel's loss weight, 1 where it sees the mesh and the target is not
// masked. Pixels that do not count take the target's value, so they add
// nothing to L1 and look perfect to the SSIM windows around them. Host and
// CPU reference: src/texture/photo.rs.
#import dispatch
#import planes

struct Params {
    n_pixels: u32,
    specular: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> frags: array<vec4<u32>>;
// RGBA8, alpha under 128 masked
@group(0) @binding(2) var<storage, read> target_px: array<u32>;
@group(0) @binding(3) var<storage, read> diffuse: array<f32>;
@group(0) @binding(4) var<storage, read> spec: array<f32>;
@group(0) @binding(5) var<storage, read_write> planes: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let n = params.n_pixels;
    if i >= n {
        return;
    }
    let t = unpack4x8unorm(target_px[i]);
    let valid = frags[i].x != 0xffffffffu && t.w >= 0.5;
    for (var c = 0u; c < 3u; c++) {
        let y = t[c];
        var x = y;
        if valid {
            x = diffuse[3u * i + c];
            if params.specular != 0u {
                x += spec[3u * i + c];
            }
        }
        planes[plane_at(5u * c, i, n)] = x;
        planes[plane_at(5u * c + 1u, i, n)] = y;
        planes[plane_at(5u * c + 2u, i, n)] = x * x;
        planes[plane_at(5u * c + 3u, i, n)] = y * y;
        planes[plane_at(5u * c + 4u, i, n)] = x * y;
    }
    planes[plane_at(15u, i, n)] = select(0.0, 1.0, valid);
}
