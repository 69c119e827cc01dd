// Volume rendering, backward, one ray per invocation: from the gradients of
// a ray's colour, depth and opacity, each sample's colour and SDF gradients
// (d_samples[i] = (d colour, d sdf)) and the ray's share of the gradient of
// beta. With x_i = g_color . c_i + g_depth t_i + g_opacity and
// A_i = sum_{j > i} w_j x_j, the derivative with respect to sigma_i is
// delta_i (T_{i+1} x_i - A_i), with T_{i+1} = T_i exp(-sigma_i delta_i)
// from the transmittance the forward pass stored: relative precision even
// far behind a surface, where d sigma / d beta is largest.
// Host and CPU reference: src/geometry/render.rs.
#import dispatch
#import volsdf

@group(0) @binding(0) var<uniform> params: RenderParams;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> samples: array<Sample>;
@group(0) @binding(3) var<storage, read> weights: array<vec2<f32>>;
@group(0) @binding(4) var<storage, read> d_rays: array<RayOut>;
@group(0) @binding(5) var<storage, read_write> d_samples: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> d_beta: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let r = workgroup_linear(wid, nwg) * 64u + li;
    if r >= params.n_rays {
        return;
    }
    let range = ranges[r];
    let g = d_rays[r];
    var suffix = 0.0;
    var beta_grad = 0.0;
    for (var kk = range.y; kk > 0u; kk--) {
        let i = range.x + kk - 1u;
        let s = samples[i];
        let w = weights[i].x;
        let sigma = volsdf_sigma(s.sdf, params.beta);
        let trans_next = weights[i].y * exp(-sigma * s.delta);
        let x = dot(g.color, s.color.xyz) + g.depth * s.t + g.opacity;
        let d_sigma = s.delta * (trans_next * x - suffix);
        d_samples[i] = vec4<f32>(w * g.color, d_sigma * volsdf_dsigma_ds(s.sdf, params.beta));
        beta_grad += d_sigma * volsdf_dsigma_dbeta(s.sdf, params.beta);
        suffix += w * x;
    }
    d_beta[r] = beta_grad;
}
