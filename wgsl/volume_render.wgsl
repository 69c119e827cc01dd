// Volume rendering of an SDF with VolSDF density, one ray per invocation:
// alpha_i = 1 - exp(-sigma(sdf_i) delta_i), T_i = prod_{j<i} (1 - alpha_j),
// w_i = T_i alpha_i; colour, depth and opacity are the w-weighted sums.
// Ray r owns samples [ranges[r].x, ranges[r].x + ranges[r].y) (a variable
// count: the occupancy grid skips empty space). Host and CPU reference:
// src/geometry/render.rs.
#import dispatch
#import volsdf

@group(0) @binding(0) var<uniform> params: RenderParams;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> samples: array<Sample>;
@group(0) @binding(3) var<storage, read_write> rays: array<RayOut>;
// Per sample: its weight w_i and the transmittance T_i in front of it (the
// backward pass needs T_{i+1} = T_i exp(-sigma_i delta_i) to relative
// precision far behind a surface, which 1 - sum(w) does not give).
@group(0) @binding(4) var<storage, read_write> weights: array<vec2<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let r = workgroup_linear(wid, nwg) * 64u + li;
    if r >= params.n_rays {
        return;
    }
    let range = ranges[r];
    var trans = 1.0;
    var color = vec3<f32>(0.0);
    var depth = 0.0;
    var opacity = 0.0;
    for (var k = 0u; k < range.y; k++) {
        let s = samples[range.x + k];
        let keep = exp(-volsdf_sigma(s.sdf, params.beta) * s.delta);
        let w = trans * (1.0 - keep);
        weights[range.x + k] = vec2<f32>(w, trans);
        color += w * s.color.xyz;
        depth += w * s.t;
        opacity += w;
        trans *= keep;
    }
    rays[r] = RayOut(color, depth, opacity, 0.0, 0.0, 0.0);
}
