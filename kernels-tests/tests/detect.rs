//! dog_extrema against its CPU reference, on the same Gaussian levels (built
//! on the CPU and uploaded), for planes of odd sizes with blobs and noise.
//! Tolerance: the keypoint lists (sorted) have the same length within 1%,
//! and matched keypoints agree to 1e-3 px and 1e-3 in scale. Also: a
//! Gaussian blob is found at its centre.

use im360::sfm::features::detect::{self, DetectOptions, Keypoint};
use im360::sfm::features::planes::{GpuPlanes, Planes};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn blobs(w: u32, h: u32, layers: u32, n: usize, seed: u64) -> (Planes, Vec<(u32, f32, f32, f32)>) {
    let mut r = rng(seed);
    let mut p = Planes::new(w, h, layers);
    let mut list = vec![];
    for l in 0..layers {
        for _ in 0..n {
            let (cx, cy, s, a) = (
                r.random_range(8.0..w as f32 - 8.0),
                r.random_range(8.0..h as f32 - 8.0),
                r.random_range(2.6..4.5f32),
                r.random_range(-0.5..0.5f32),
            );
            list.push((l, cx, cy, s));
            for y in 0..h {
                for x in 0..w {
                    let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    p.data[((l * h + y) * w + x) as usize] += a * (-d2 / (2.0 * s * s)).exp();
                }
            }
        }
    }
    for v in p.data.iter_mut() {
        *v = 0.5 + *v + r.random_range(-0.01..0.01f32);
    }
    (p, list)
}

fn ones(w: u32, h: u32, l: u32) -> Planes {
    let mut p = Planes::new(w, h, l);
    p.data.iter_mut().for_each(|v| *v = 1.0);
    p
}

fn close(a: &Keypoint, b: &Keypoint) -> bool {
    a.layer == b.layer && a.level == b.level && (a.x - b.x).abs() < 1e-3 && (a.y - b.y).abs() < 1e-3 && (a.sigma - b.sigma).abs() < 1e-3
}

/// Per DoG level: the CPU reference's keypoints and the GPU's, on the same
/// uploaded levels and a validity mask of ones.
fn both_per_level(ctx: &im360::gpu::GpuContext, levels: &[Planes], o: &DetectOptions) -> Vec<(Vec<Keypoint>, Vec<Keypoint>)> {
    let gpu_levels: Vec<GpuPlanes> = levels.iter().map(|p| GpuPlanes::upload(ctx, p).unwrap()).collect();
    let valid = ones(levels[0].width, levels[0].height, levels[0].layers);
    let gvalid = GpuPlanes::upload(ctx, &valid).unwrap();
    (1..=o.scales)
        .map(|level| {
            let l = level as usize;
            let c = detect::detect_cpu([&levels[l - 1], &levels[l], &levels[l + 1], &levels[l + 2]], &valid, 0, level, o);
            let g =
                detect::detect_gpu(ctx, [&gpu_levels[l - 1], &gpu_levels[l], &gpu_levels[l + 1], &gpu_levels[l + 2]], &gvalid, 0, level, o)
                    .unwrap();
            (c, g)
        })
        .collect()
}

#[test]
fn dog_extrema_matches_cpu() {
    let ctx = ctx();
    let o = DetectOptions::default();
    let (img, _) = blobs(91, 67, 3, 25, 3);
    let levels = detect::octave_cpu(img, &o).unwrap();
    let mut total = 0;
    for (i, (c, g)) in both_per_level(&ctx, &levels, &o).into_iter().enumerate() {
        let level = i + 1;
        let diff = (c.len() as i64 - g.len() as i64).unsigned_abs() as usize;
        assert!(diff * 100 <= c.len().max(1), "level {level}: cpu {} vs gpu {} keypoints", c.len(), g.len());
        let matched = c.iter().filter(|k| g.iter().any(|m| close(k, m))).count();
        assert!(matched * 100 >= 99 * c.len(), "level {level}: {matched} of {} matched", c.len());
        total += c.len();
    }
    assert!(total > 20, "too few keypoints to compare: {total}");
}

/// Levels quantised to steps of 1/256 have plateaus: equal neighbours, which
/// make a pixel neither a maximum nor a minimum. The kernel decides the
/// kind of extremum by the first neighbour and leaves at the first one that
/// rules it out; the reference tests all 26. Both must keep the same
/// keypoints, and some pixels must have met a tie.
#[test]
fn dog_extrema_agrees_with_cpu_on_plateaus() {
    let ctx = ctx();
    let o = DetectOptions { contrast: 0.002, ..Default::default() };
    let (img, _) = blobs(77, 59, 2, 30, 9);
    let mut levels = detect::octave_cpu(img, &o).unwrap();
    for p in levels.iter_mut() {
        p.data.iter_mut().for_each(|v| *v = (*v * 256.0).round() / 256.0);
    }
    // Ties where the kernel meets them: a pixel past the prefilter whose
    // first neighbour (up and left) has its value.
    let d = |l: usize, i: usize| levels[l + 1].data[i] - levels[l].data[i];
    let (w, h) = (77usize, 59usize);
    let b = o.border as usize;
    let ties = (0..2 * h * w)
        .filter(|&i| {
            let (x, y) = (i % w, (i / w) % h);
            x >= b && y >= b && x + b < w && y + b < h && d(1, i).abs() >= 0.5 * o.contrast && d(1, i) == d(1, i - w - 1)
        })
        .count();
    assert!(ties > 20, "only {ties} ties past the prefilter");
    let mut total = 0;
    for (i, (c, g)) in both_per_level(&ctx, &levels, &o).into_iter().enumerate() {
        let level = i + 1;
        assert_eq!(c.len(), g.len(), "level {level}");
        assert!(c.iter().zip(&g).all(|(a, b)| close(a, b)), "level {level}: the keypoints differ");
        total += c.len();
    }
    assert!(total > 5, "too few keypoints to compare: {total}");
}

#[test]
fn a_gaussian_blob_is_detected_at_its_centre_and_masks_hide_it() {
    let ctx = ctx();
    let o = DetectOptions::default();
    let (w, h) = (64u32, 48u32);
    let mut img = Planes::new(w, h, 1);
    let (cx, cy, s) = (30.3f32, 21.6f32, 3.2f32);
    for y in 0..h {
        for x in 0..w {
            let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
            img.data[(y * w + x) as usize] = 0.3 + 0.5 * (-d2 / (2.0 * s * s)).exp();
        }
    }
    let levels = detect::octave_cpu(img, &o).unwrap();
    let g: Vec<GpuPlanes> = levels.iter().map(|p| GpuPlanes::upload(&ctx, p).unwrap()).collect();
    let valid = GpuPlanes::upload(&ctx, &ones(w, h, 1)).unwrap();
    let found: Vec<Keypoint> = (1..=o.scales as usize)
        .flat_map(|l| detect::detect_gpu(&ctx, [&g[l - 1], &g[l], &g[l + 1], &g[l + 2]], &valid, 0, l as u32, &o).unwrap())
        .collect();
    assert!(found.iter().any(|k| (k.x - cx).abs() < 0.3 && (k.y - cy).abs() < 0.3), "blob not found: {found:?}");
    // Under a mask, nothing is detected.
    let none = GpuPlanes::upload(&ctx, &Planes::new(w, h, 1)).unwrap();
    let hidden: usize = (1..=o.scales as usize)
        .map(|l| detect::detect_gpu(&ctx, [&g[l - 1], &g[l], &g[l + 1], &g[l + 2]], &none, 0, l as u32, &o).unwrap().len())
        .sum();
    assert_eq!(hidden, 0);
}

/// Planes with no pixel inside the border give no keypoints and no error;
/// the shader's run length is the host's.
#[test]
fn dog_extrema_on_planes_within_the_border_finds_nothing() {
    let ctx = ctx();
    let o = DetectOptions::default();
    let p = GpuPlanes::upload(&ctx, &ones(2 * o.border, 40, 1)).unwrap();
    assert!(detect::params(2 * o.border, 40, 1, 0, 1, &o).is_none());
    assert!(detect::detect_gpu(&ctx, [&p, &p, &p, &p], &p, 0, 1, &o).unwrap().is_empty());
    let src = include_str!("../../wgsl/dog_extrema.wgsl");
    assert!(src.contains(&format!("const RUN: u32 = {}u;", detect::CANDIDATE_RUN)), "RUN differs from detect::CANDIDATE_RUN");
}
