// Small fully connected networks evaluated one point per invocation
// (src/nn/mlp.rs). Layer k maps dims[k] inputs to dims[k + 1]
// outputs; its parameters are W_k (row-major, [out][in]) then b_k, and the
// layers are concatenated in one f32 buffer. Hidden layers use the
// activation below; the last layer is linear.
struct MlpParams {
    n_points: u32,
    // Number of layers (dims has layers + 1 entries).
    layers: u32,
    // 0: ReLU, 1: softplus with beta.
    activation: u32,
    beta: f32,
    dims: array<vec4<u32>, 2>,
}

const MLP_MAX_WIDTH: u32 = 64u;

fn mlp_dim(p: MlpParams, k: u32) -> u32 {
    return p.dims[k / 4u][k % 4u];
}

// First parameter of layer k.
fn mlp_offset(p: MlpParams, k: u32) -> u32 {
    var o = 0u;
    for (var j = 0u; j < k; j++) {
        o += mlp_dim(p, j + 1u) * (mlp_dim(p, j) + 1u);
    }
    return o;
}

// Hidden activations stored per point: the sum of the hidden widths.
fn mlp_hidden_total(p: MlpParams) -> u32 {
    var s = 0u;
    for (var k = 1u; k < p.layers; k++) {
        s += mlp_dim(p, k);
    }
    return s;
}

fn mlp_act(p: MlpParams, z: f32) -> f32 {
    if p.activation == 0u {
        return max(z, 0.0);
    }
    // log(1 + exp(beta z)) / beta, without overflow for large beta z.
    let bz = p.beta * z;
    return (max(bz, 0.0) + log(1.0 + exp(-abs(bz)))) / p.beta;
}

// The activation's derivative, from its output h.
fn mlp_act_grad(p: MlpParams, h: f32) -> f32 {
    if p.activation == 0u {
        return select(0.0, 1.0, h > 0.0);
    }
    // sigmoid(beta z) = 1 - exp(-beta h).
    return 1.0 - exp(-p.beta * h);
}
