// SIFT orientation and descriptor for keypoints of one octave level
// (Lowe 2004): a 36-bin gradient-orientation histogram in a Gaussian window
// (1.5 sigma), smoothed; the peak and any other peak above 80% each get a
// 4x4x8 descriptor (bins 3 sigma wide, trilinear votes, Gaussian weight of
// half the window), normalised, clamped at 0.2, renormalised, then RootSIFT
// (L1, square root) quantised to bytes. With `upright`, a keypoint of a
// side face (layers 0, 1, 4, 5) gets one descriptor at angle 0 and no
// histogram (upright_face).
// Host and CPU reference: src/sfm/features/describe.rs.
#import dispatch
#import keypoint
#import erp

struct Params {
    width: u32,
    height: u32,
    count: u32,
    // 1: the descriptor window's whole bounding square (tests)
    whole_window: u32,
    // 1: one upright descriptor per keypoint, no orientation histogram
    upright: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> level: array<f32>;
@group(0) @binding(2) var<storage, read> keypoints: array<Keypoint>;
// Two orientations per keypoint; NO_ANGLE where there is no second one.
@group(0) @binding(3) var<storage, read_write> angles: array<f32>;
// Two descriptors of 32 words per keypoint.
@group(0) @binding(4) var<storage, read_write> descriptors: array<u32>;

const NO_ANGLE: f32 = -100.0;

fn px(layer: u32, x: i32, y: i32) -> f32 {
    return level[(layer * params.height + u32(y)) * params.width + u32(x)];
}

fn inside(x: i32, y: i32) -> bool {
    return x >= 1 && y >= 1 && x + 1 < i32(params.width) && y + 1 < i32(params.height);
}

fn grad(layer: u32, x: i32, y: i32) -> vec2<f32> {
    return vec2<f32>(px(layer, x + 1, y) - px(layer, x - 1, y), px(layer, x, y + 1) - px(layer, x, y - 1));
}

// The dx for which |a dx + b| < h, widened by a pixel each way; all of
// them when a is too small to bound it.
fn slab_span(a: f32, b: f32, h: f32) -> vec2<f32> {
    if abs(a) < 1e-3 {
        return vec2<f32>(-1e9, 1e9);
    }
    let u0 = (-h - b) / a;
    let u1 = (h - b) / a;
    return vec2<f32>(min(u0, u1) - 1.0, max(u0, u1) + 1.0);
}

fn describe(k: Keypoint, theta: f32, slot: u32) {
    var d: array<f32, 128>;
    for (var i = 0u; i < 128u; i++) {
        d[i] = 0.0;
    }
    let bin_w = 3.0 * k.sigma;
    let radius = i32(round(bin_w * 1.41421356 * 2.5));
    let c = cos(theta);
    let s = sin(theta);
    let cx = i32(round(k.x));
    let cy = i32(round(k.y));
    // The window is a turned square of 5 x 5 bins; its bounding square is
    // twice its area. Each row visits only the span that can fall inside
    // (widened, and tested as before), so the sums are the same.
    let h = 2.5 * bin_w;
    for (var yy = cy - radius; yy <= cy + radius; yy++) {
        let dy = f32(yy) - k.y;
        let a = slab_span(c, s * dy, h);
        let b = slab_span(-s, c * dy, h);
        var lo = max(cx - radius, i32(floor(k.x + max(a.x, b.x))));
        var hi = min(cx + radius, i32(ceil(k.x + min(a.y, b.y))));
        if params.whole_window != 0u {
            lo = cx - radius;
            hi = cx + radius;
        }
        for (var xx = lo; xx <= hi; xx++) {
            if !inside(xx, yy) {
                continue;
            }
            let dx = f32(xx) - k.x;
            let rx = (c * dx + s * dy) / bin_w;
            let ry = (-s * dx + c * dy) / bin_w;
            let bx = rx + 1.5;
            let by = ry + 1.5;
            if bx <= -1.0 || bx >= 4.0 || by <= -1.0 || by >= 4.0 {
                continue;
            }
            let g = grad(k.layer, xx, yy);
            let m = sqrt(g.x * g.x + g.y * g.y) * exp(-(rx * rx + ry * ry) / 8.0);
            var o = atan2_accurate(g.y, g.x) - theta;
            o = o - TAU * floor(o / TAU);
            let bo = o * (8.0 / TAU);
            let x0 = floor(bx);
            let y0 = floor(by);
            let o0 = floor(bo);
            let fx = bx - x0;
            let fy = by - y0;
            let fo = bo - o0;
            for (var ix = 0; ix < 2; ix++) {
                let xi = i32(x0) + ix;
                if xi < 0 || xi > 3 {
                    continue;
                }
                let wx = select(1.0 - fx, fx, ix == 1);
                for (var iy = 0; iy < 2; iy++) {
                    let yi = i32(y0) + iy;
                    if yi < 0 || yi > 3 {
                        continue;
                    }
                    let wy = select(1.0 - fy, fy, iy == 1);
                    for (var io = 0; io < 2; io++) {
                        let oi = (i32(o0) + io) % 8;
                        let wo = select(1.0 - fo, fo, io == 1);
                        d[(u32(yi) * 4u + u32(xi)) * 8u + u32(oi)] += m * wx * wy * wo;
                    }
                }
            }
        }
    }
    var n2 = 0.0;
    for (var i = 0u; i < 128u; i++) {
        n2 += d[i] * d[i];
    }
    let inv = 1.0 / max(sqrt(n2), 1e-12);
    var n2b = 0.0;
    for (var i = 0u; i < 128u; i++) {
        d[i] = min(d[i] * inv, 0.2);
        n2b += d[i] * d[i];
    }
    let inv2 = 1.0 / max(sqrt(n2b), 1e-12);
    var l1 = 0.0;
    for (var i = 0u; i < 128u; i++) {
        d[i] *= inv2;
        l1 += d[i];
    }
    let inv1 = 1.0 / max(l1, 1e-12);
    let base = slot * 32u;
    for (var w = 0u; w < 32u; w++) {
        var word = 0u;
        for (var b = 0u; b < 4u; b++) {
            let q = u32(min(floor(sqrt(d[w * 4u + b] * inv1) * 512.0 + 0.5), 255.0));
            word |= q << (8u * b);
        }
        descriptors[base + w] = word;
    }
}

// On a levelled panorama the side faces keep the world's up, so their
// patches need no turn. The floor and ceiling faces (layers 2 and 3, +y
// and -y) turn with the camera's yaw, which is unknown, and a floor point
// lies in another direction from each camera: they keep the histogram.
fn upright_face(k: Keypoint) -> bool {
    return params.upright != 0u && k.layer != 2u && k.layer != 3u;
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.count {
        return;
    }
    let k = keypoints[i];
    if upright_face(k) {
        angles[2u * i] = 0.0;
        angles[2u * i + 1u] = NO_ANGLE;
        describe(k, 0.0, 2u * i);
        return;
    }
    var hist: array<f32, 36>;
    for (var b = 0u; b < 36u; b++) {
        hist[b] = 0.0;
    }
    let sw = 1.5 * k.sigma;
    let radius = i32(round(3.0 * sw));
    let cx = i32(round(k.x));
    let cy = i32(round(k.y));
    for (var yy = cy - radius; yy <= cy + radius; yy++) {
        for (var xx = cx - radius; xx <= cx + radius; xx++) {
            if !inside(xx, yy) {
                continue;
            }
            let dx = f32(xx) - k.x;
            let dy = f32(yy) - k.y;
            let r2 = dx * dx + dy * dy;
            if r2 > f32(radius * radius) {
                continue;
            }
            let g = grad(k.layer, xx, yy);
            let m = sqrt(g.x * g.x + g.y * g.y) * exp(-r2 / (2.0 * sw * sw));
            let o = atan2_accurate(g.y, g.x);
            let b = u32(floor(36.0 * (o + PI) / TAU)) % 36u;
            hist[b] += m;
        }
    }
    for (var it = 0; it < 2; it++) {
        var sm: array<f32, 36>;
        for (var b = 0u; b < 36u; b++) {
            sm[b] = 0.25 * hist[(b + 35u) % 36u] + 0.5 * hist[b] + 0.25 * hist[(b + 1u) % 36u];
        }
        hist = sm;
    }
    var best = 0u;
    for (var b = 1u; b < 36u; b++) {
        if hist[b] > hist[best] {
            best = b;
        }
    }
    // The best peak, and the strongest other local peak above 80% of it.
    var second = 36u;
    for (var b = 0u; b < 36u; b++) {
        let l = hist[(b + 35u) % 36u];
        let r = hist[(b + 1u) % 36u];
        if b != best && hist[b] > l && hist[b] > r && hist[b] >= 0.8 * hist[best] {
            if second == 36u || hist[b] > hist[second] {
                second = b;
            }
        }
    }
    for (var slot = 0u; slot < 2u; slot++) {
        let b = select(second, best, slot == 0u);
        if b == 36u || hist[best] <= 0.0 {
            angles[2u * i + slot] = NO_ANGLE;
            continue;
        }
        let l = hist[(b + 35u) % 36u];
        let r = hist[(b + 1u) % 36u];
        let c = hist[b];
        let denom = l - 2.0 * c + r;
        let off = select(0.0, clamp(0.5 * (l - r) / denom, -0.5, 0.5), denom < 0.0);
        let theta = TAU * (f32(b) + 0.5 + off) / 36.0 - PI;
        angles[2u * i + slot] = theta;
        describe(k, theta, 2u * i + slot);
    }
}
