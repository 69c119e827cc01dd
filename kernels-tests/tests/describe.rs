//! sift_describe against its CPU reference on the same keypoints and level:
//! 99% of orientations within 1e-3 rad and 99% of descriptors within 2 per
//! byte (a vote that lands on a bin edge may go either way); the window
//! visited by rows' spans gives the same bits as its whole bounding square;
//! plus rotation invariance of the descriptor on an image turned by 90
//! degrees.

use im360::sfm::features::describe::{self, NO_ANGLE};
use im360::sfm::features::detect::{self, DetectOptions, Keypoint};
use im360::sfm::features::planes::{GpuPlanes, Planes};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn texture(w: u32, h: u32, seed: u64) -> Planes {
    let mut r = rng(seed);
    let mut p = Planes::new(w, h, 2);
    let spots: Vec<(f32, f32, f32, f32)> = (0..150)
        .map(|_| (r.random_range(0.0..w as f32), r.random_range(0.0..h as f32), r.random_range(1.5..5.0), r.random_range(-0.4..0.4)))
        .collect();
    for l in 0..2 {
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.5;
                for &(cx, cy, s, a) in &spots {
                    let (dx, dy) = (x as f32 - cx - l as f32 * 3.0, (y as f32 - cy) * 1.7);
                    v += a * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp();
                }
                p.data[((l * h + y) * w + x) as usize] = v;
            }
        }
    }
    p
}

#[test]
fn sift_describe_matches_cpu() {
    let ctx = ctx();
    let o = DetectOptions::default();
    let (w, h) = (129u32, 97u32);
    let levels = detect::octave_cpu(texture(w, h, 4), &o).unwrap();
    let mut valid = Planes::new(w, h, 2);
    valid.data.iter_mut().for_each(|v| *v = 1.0);
    let (mut n, mut angle_ok, mut desc_ok) = (0, 0, 0);
    let mut gl = None;
    for lv in 1..=3usize {
        let kps: Vec<Keypoint> =
            detect::detect_cpu([&levels[lv - 1], &levels[lv], &levels[lv + 1], &levels[lv + 2]], &valid, 0, lv as u32, &o);
        let g_level = GpuPlanes::upload(&ctx, &levels[lv]).unwrap();
        let g = describe::describe_gpu(&ctx, &g_level, &kps).unwrap();
        // Visiting only each row's span of the turned window changes no bit.
        assert_eq!(g, describe::describe_gpu_with(&ctx, &g_level, &kps, true).unwrap(), "level {lv}: the spans lost votes");
        let c = describe::describe_cpu(&levels[lv], &kps);
        assert_eq!(g.angles.len(), c.angles.len());
        for i in 0..g.angles.len() {
            n += 1;
            if (g.angles[i] == NO_ANGLE) == (c.angles[i] == NO_ANGLE) && (g.angles[i] - c.angles[i]).abs() < 1e-3 {
                angle_ok += 1;
            }
            if (0..128).all(|k| (g.descriptors[i * 128 + k] as i32 - c.descriptors[i * 128 + k] as i32).abs() <= 2) {
                desc_ok += 1;
            }
            // Descriptors are unit-length RootSIFT in bytes: sum of squares near 512^2.
            if c.angles[i] != NO_ANGLE {
                let s: f32 = c.descriptors[i * 128..(i + 1) * 128].iter().map(|&b| (b as f32 / 512.0).powi(2)).sum();
                assert!((s - 1.0).abs() < 0.05, "descriptor {i} has squared norm {s}");
            }
        }
        gl = Some(g_level);
    }
    assert!(n >= 20, "{n} oriented slots to compare");
    assert!(angle_ok * 100 >= 99 * n, "{angle_ok}/{n} angles agree");
    assert!(desc_ok * 100 >= 99 * n, "{desc_ok}/{n} descriptors agree");
    let gl = gl.unwrap();
    assert!(describe::describe_gpu(&ctx, &gl, &[]).unwrap().angles.is_empty());
}

#[test]
fn descriptors_are_rotation_invariant() {
    // The same patch turned by 90 degrees: its keypoint's descriptor barely changes.
    let (w, h) = (81u32, 81u32);
    let base = texture(w, h, 9);
    let mut rot = Planes::new(w, h, 1);
    for y in 0..h {
        for x in 0..w {
            // rot(x, y) = base(y, w - 1 - x): a 90-degree turn about the centre.
            rot.data[(y * w + x) as usize] = base.at(0, y, w - 1 - x);
        }
    }
    let mut one = Planes::new(w, h, 1);
    one.data.copy_from_slice(&base.data[..(w * h) as usize]);
    let kp = Keypoint { x: 40.0, y: 40.0, sigma: 3.0, response: 0.1, layer: 0, octave: 0, level: 2, _pad: 0 };
    let a = describe::describe_cpu(&one, &[kp]);
    let b = describe::describe_cpu(&rot, &[kp]);
    let turn = (b.angles[0] - a.angles[0]).rem_euclid(std::f32::consts::TAU);
    assert!(
        (turn - std::f32::consts::FRAC_PI_2).abs() < 0.1 || (turn - 3.0 * std::f32::consts::FRAC_PI_2).abs() < 0.1,
        "orientation turned by {turn}"
    );
    let d: f32 = (0..128).map(|k| (a.descriptors[k] as f32 - b.descriptors[k] as f32).powi(2)).sum::<f32>().sqrt();
    let norm: f32 = (0..128).map(|k| (a.descriptors[k] as f32).powi(2)).sum::<f32>().sqrt();
    assert!(d < 0.25 * norm, "descriptor distance {d} vs norm {norm}");
}
