// 7x7 tangent-plane patches and their NCC, shared by the dense matchers
// (dense_epipolar, patch_refine). Taps sit at u + (i a + j n) * step for
// i, j in -3..3 (gnomonic: no ERP distortion). Twins: `patch_cpu` and
// `ncc_cpu` in src/sfm/dense.rs.
#import lum_erp

const RADIUS: i32 = 3;
const TAPS: u32 = 49u;
// Patches below this coverage touch the mask.
const MIN_ALPHA: f32 = 0.99;

// Fill `pa` with the patch of the panorama in layer `layer` of `images`
// around `u`, zero-mean and unit norm. Returns its sum of squared
// deviations before normalisation, or -1 when the patch touches the mask.
fn query_patch(layer: u32, width: u32, height: u32, u: vec3<f32>, a: vec3<f32>, n: vec3<f32>, step: f32, pa: ptr<function, array<f32, 49>>) -> f32 {
    var sum = 0.0;
    var k = 0u;
    var covered = true;
    for (var j = -RADIUS; j <= RADIUS; j++) {
        for (var i = -RADIUS; i <= RADIUS; i++) {
            let s = sample_lum(layer, width, height, u + (f32(i) * a + f32(j) * n) * step);
            covered = covered && s.y >= MIN_ALPHA;
            (*pa)[k] = s.x;
            sum += s.x;
            k++;
        }
    }
    let mean = sum / f32(TAPS);
    var ss = 0.0;
    for (var m = 0u; m < TAPS; m++) {
        (*pa)[m] -= mean;
        ss += (*pa)[m] * (*pa)[m];
    }
    let inv = inverseSqrt(max(ss, 1e-30));
    for (var m = 0u; m < TAPS; m++) {
        (*pa)[m] *= inv;
    }
    return select(-1.0, ss, covered);
}

// NCC of the normalised query patch `pa` against the patch of the image in `layer`
// around `u`; -1 where that patch touches the mask or is flat.
fn patch_ncc(layer: u32, width: u32, height: u32, u: vec3<f32>, a: vec3<f32>, n: vec3<f32>, step: f32, pa: ptr<function, array<f32, 49>>) -> f32 {
    // Sums are taken relative to the centre tap: the single-pass variance
    // sum(b^2) - sum(b)^2 / n cancels badly in f32 on faint patches otherwise.
    let ref_v = sample_lum(layer, width, height, u).x;
    var sb = 0.0;
    var sbb = 0.0;
    var sab = 0.0;
    var cov = true;
    var m = 0u;
    for (var j = -RADIUS; j <= RADIUS; j++) {
        for (var i = -RADIUS; i <= RADIUS; i++) {
            let v = sample_lum(layer, width, height, u + (f32(i) * a + f32(j) * n) * step);
            let d = v.x - ref_v;
            cov = cov && v.y >= MIN_ALPHA;
            sb += d;
            sbb += d * d;
            sab += (*pa)[m] * d;
            m++;
        }
    }
    let var_b = sbb - sb * sb / f32(TAPS);
    return select(-1.0, sab * inverseSqrt(max(var_b, 1e-20)), cov && var_b > 1e-10);
}
