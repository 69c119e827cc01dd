// The specular network's fixed shape, (K_s, v) (6) -> 32 -> 32 -> RGB (3)
// with ReLU, for specular_forward.wgsl and specular_backward.wgsl: the
// parameter offsets of common/mlp.wgsl's layout (each layer W row-major
// [out][in], then b) and the per-point strides of its hidden activations
// and pre-activation gradients. Twin: src/nn/mlp.rs FIXED_DIMS.
struct SpecularParams {
    n_points: u32,
    // Hidden activations (forward) and pre-activation gradients (backward)
    // are stored for every point_stride-th point only (0 or 1: all): the
    // points mlp_weight_grad.wgsl sums at that stride. The backward pass
    // needs only which units are active, which the forward pass stores as
    // MASK_WORDS words of bits per point: on lavapipe each storage access
    // is a per-lane scalar loop, and 64 floats per pixel each way were
    // half of the network's time.
    point_stride: u32,
    _p1: u32,
    _p2: u32,
}

const MASK_WORDS: u32 = 2u; // H * 2 / 32; src/nn/mlp.rs MASK_WORDS

fn kept(pt: u32) -> bool {
    return pt % max(params.point_stride, 1u) == 0u;
}

const D0: u32 = 6u;
const H: u32 = 32u;
const D3: u32 = 3u;
const W1: u32 = 0u;
const B1: u32 = W1 + H * D0;
const W2: u32 = B1 + H;
const B2: u32 = W2 + H * H;
const W3: u32 = B2 + H;
const B3: u32 = W3 + D3 * H;
// Hidden activations per point: layer 1, then layer 2.
const HS: u32 = 2u * H;
// Pre-activation gradients per point: hidden 1, hidden 2, output.
const PS: u32 = 2u * H + D3;
