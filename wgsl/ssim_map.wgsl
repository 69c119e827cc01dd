// SSIM per pixel and channel from the blurred statistics, and the
// coefficients that carry its gradient back: for window q,
// dS_q / dx_p = g(q - p) * (dS/dmu_x + 2 x_p dS/dE[xx] + y_p dS/dE[xy]),
// so with each coefficient scaled by the loss's weight of q and blurred
// once more, the pixel gradient is Bmu + 2 x Bxx + y Bxy (photo_grad.wgsl).
// Statistics are five planes per channel, E[x], E[y], E[xx], E[yy], E[xy]
// (common/planes.wgsl); plane 15 of `planes` is each pixel's loss weight (0
// or 1). SSIM comes out plane-major, three planes; the coefficients as
// planes 3c + (0, 1, 2) of common/planes.wgsl.
// Host and CPU reference: src/texture/ssim.rs.
#import dispatch
#import planes

struct Params {
    n_pixels: u32,
    c1: f32,
    c2: f32,
    // -(SSIM's loss weight) / (3 * counted pixels)
    coef_scale: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> stats: array<f32>;
@group(0) @binding(2) var<storage, read> planes: array<f32>;
@group(0) @binding(3) var<storage, read_write> ssim: array<f32>;
@group(0) @binding(4) var<storage, read_write> coef: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    let n = params.n_pixels;
    if i >= n {
        return;
    }
    let g = params.coef_scale * planes[plane_at(15u, i, n)];
    for (var c = 0u; c < 3u; c++) {
        let mx = stats[plane_at(5u * c, i, n)];
        let my = stats[plane_at(5u * c + 1u, i, n)];
        let sxx = stats[plane_at(5u * c + 2u, i, n)] - mx * mx;
        let syy = stats[plane_at(5u * c + 3u, i, n)] - my * my;
        let sxy = stats[plane_at(5u * c + 4u, i, n)] - mx * my;
        let n1 = 2.0 * mx * my + params.c1;
        let n2 = 2.0 * sxy + params.c2;
        let d1 = mx * mx + my * my + params.c1;
        let d2 = sxx + syy + params.c2;
        let s = n1 * n2 / (d1 * d2);
        ssim[c * n + i] = s;
        coef[plane_at(3u * c, i, n)] = g * s * (2.0 * my / n1 - 2.0 * my / n2 - 2.0 * mx / d1 + 2.0 * mx / d2);
        coef[plane_at(3u * c + 1u, i, n)] = -g * s / d2;
        coef[plane_at(3u * c + 2u, i, n)] = 2.0 * g * s / n2;
    }
}
