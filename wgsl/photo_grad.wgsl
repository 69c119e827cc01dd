// The photometric loss's gradient per pixel and channel, and its value per
// pixel: L = sum over counted pixels p and channels c of
// (w_l1 |x - y| + w_ssim (1 - S)) / (3 * count). The SSIM part arrives as the
// blurred coefficients of ssim_map.wgsl. Pixels that do not count get zero.
// Host and CPU reference: src/texture/photo.rs.
#import dispatch
#import planes

struct Params {
    n_pixels: u32,
    // w_l1 / (3 * count)
    l1_scale: f32,
    // w_ssim / (3 * count)
    ssim_scale: f32,
    _p0: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> planes: array<f32>;
@group(0) @binding(2) var<storage, read> ssim: array<f32>;
@group(0) @binding(3) var<storage, read> bcoef: array<f32>;
// d loss / d rendered colour, three per pixel
@group(0) @binding(4) var<storage, read_write> d_rgb: array<f32>;
@group(0) @binding(5) var<storage, read_write> loss: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let n = params.n_pixels;
    if i >= n {
        return;
    }
    let w = planes[plane_at(15u, i, n)];
    var l = 0.0;
    for (var c = 0u; c < 3u; c++) {
        let x = planes[plane_at(5u * c, i, n)];
        let y = planes[plane_at(5u * c + 1u, i, n)];
        let g = params.l1_scale * sign(x - y) + bcoef[plane_at(3u * c, i, n)] + 2.0 * x * bcoef[plane_at(3u * c + 1u, i, n)]
            + y * bcoef[plane_at(3u * c + 2u, i, n)];
        d_rgb[3u * i + c] = w * g;
        l += params.l1_scale * abs(x - y) + params.ssim_scale * (1.0 - ssim[c * n + i]);
    }
    loss[i] = w * l;
}
