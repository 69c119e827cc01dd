// VolSDF density from signed distance (Yariv et al. 2021), shared by
// volume_render.wgsl and volume_render_backward.wgsl (src/geometry/render.rs):
// sigma(s) = Psi_beta(-s) / beta, Psi_beta the Laplace CDF with scale beta.
fn volsdf_sigma(s: f32, beta: f32) -> f32 {
    let x = -s;
    var psi: f32;
    if x <= 0.0 {
        psi = 0.5 * exp(x / beta);
    } else {
        psi = 1.0 - 0.5 * exp(-x / beta);
    }
    return psi / beta;
}

// d sigma / d s.
fn volsdf_dsigma_ds(s: f32, beta: f32) -> f32 {
    return -0.5 * exp(-abs(s) / beta) / (beta * beta);
}

// d sigma / d beta.
fn volsdf_dsigma_dbeta(s: f32, beta: f32) -> f32 {
    let x = -s;
    let e = exp(-abs(x) / beta);
    // Psi = 0.5 e (x <= 0) or 1 - 0.5 e (x > 0); d e / d beta = e |x| / beta^2.
    var psi: f32;
    var dpsi: f32;
    if x <= 0.0 {
        psi = 0.5 * e;
        dpsi = 0.5 * e * abs(x) / (beta * beta);
    } else {
        psi = 1.0 - 0.5 * e;
        dpsi = -0.5 * e * abs(x) / (beta * beta);
    }
    return dpsi / beta - psi / (beta * beta);
}

struct RenderParams {
    n_rays: u32,
    beta: f32,
    _pad0: u32,
    _pad1: u32,
}

// Per sample: distance along the ray, interval length, SDF, colour.
struct Sample {
    t: f32,
    delta: f32,
    sdf: f32,
    _pad: f32,
    color: vec4<f32>,
}

// Per ray: colour (rgb), depth, opacity; and which samples are its.
struct RayOut {
    color: vec3<f32>,
    depth: f32,
    opacity: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
}
