//! sift_describe against its CPU reference on the same keypoints and level:
//! 99% of orientations within 1e-3 rad and 99% of descriptors within 2 per
//! byte (a vote that lands on a bin edge may go either way); the window
//! visited by rows' spans gives the same bits as its whole bounding square;
//! plus rotation invariance of the descriptor on an image turned by 90
//! degrees, and upright descriptors that tell a side face's patch from its
//! turned copy while the floor face keeps its invariance. Both
//! orientations are checked, on the four layers that hold a side face
//! (0, 1) and the floor and ceiling faces (2, 3).

use im360::sfm::features::describe::{self, Orientation, NO_ANGLE};
use im360::sfm::features::detect::{self, DetectOptions, Keypoint};
use im360::sfm::features::planes::{GpuPlanes, Planes};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn texture(w: u32, h: u32, seed: u64) -> Planes {
    let mut r = rng(seed);
    let mut p = Planes::new(w, h, 4);
    let spots: Vec<(f32, f32, f32, f32)> = (0..150)
        .map(|_| (r.random_range(0.0..w as f32), r.random_range(0.0..h as f32), r.random_range(1.5..5.0), r.random_range(-0.4..0.4)))
        .collect();
    for l in 0..4 {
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
    for orientation in [Orientation::Dominant, Orientation::Upright] {
        describe_matches_cpu(orientation);
    }
}

fn describe_matches_cpu(orientation: Orientation) {
    let ctx = ctx();
    let o = DetectOptions::default();
    let (w, h) = (129u32, 97u32);
    let levels = detect::octave_cpu(texture(w, h, 4), &o).unwrap();
    let mut valid = Planes::new(w, h, 4);
    valid.data.iter_mut().for_each(|v| *v = 1.0);
    let (mut n, mut angle_ok, mut desc_ok) = (0, 0, 0);
    let mut gl = None;
    for lv in 1..=3usize {
        let kps: Vec<Keypoint> =
            detect::detect_cpu([&levels[lv - 1], &levels[lv], &levels[lv + 1], &levels[lv + 2]], &valid, 0, lv as u32, &o);
        let g_level = GpuPlanes::upload(&ctx, &levels[lv]).unwrap();
        let g = describe::describe_gpu(&ctx, &g_level, &kps, orientation).unwrap();
        // Visiting only each row's span of the turned window changes no bit.
        assert_eq!(g, describe::describe_gpu_with(&ctx, &g_level, &kps, orientation, true).unwrap(), "level {lv}: the spans lost votes");
        let c = describe::describe_cpu(&levels[lv], &kps, orientation);
        if orientation == Orientation::Upright {
            let side = |k: &Keypoint| k.layer != 2 && k.layer != 3;
            let pairs: Vec<_> = kps.iter().zip(c.angles.chunks(2)).collect();
            assert!(
                pairs.iter().filter(|(k, _)| side(k)).all(|(_, a)| a[0] == 0.0 && a[1] == NO_ANGLE),
                "one upright descriptor on a side face"
            );
            assert!(pairs.iter().any(|(k, a)| !side(k) && a[0] != 0.0), "floor and ceiling faces keep their orientations");
        }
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
    assert!(describe::describe_gpu(&ctx, &gl, &[], orientation).unwrap().angles.is_empty());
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
    let a = describe::describe_cpu(&one, &[kp], Orientation::Dominant);
    let b = describe::describe_cpu(&rot, &[kp], Orientation::Dominant);
    let turn = (b.angles[0] - a.angles[0]).rem_euclid(std::f32::consts::TAU);
    assert!(
        (turn - std::f32::consts::FRAC_PI_2).abs() < 0.1 || (turn - 3.0 * std::f32::consts::FRAC_PI_2).abs() < 0.1,
        "orientation turned by {turn}"
    );
    let d: f32 = (0..128).map(|k| (a.descriptors[k] as f32 - b.descriptors[k] as f32).powi(2)).sum::<f32>().sqrt();
    let norm: f32 = (0..128).map(|k| (a.descriptors[k] as f32).powi(2)).sum::<f32>().sqrt();
    assert!(d < 0.25 * norm, "descriptor distance {d} vs norm {norm}");
}

/// Layers 0 and 2 hold a texture, 1 and 3 the same turned by 90 degrees
/// about the centre: rot(x, y) = base(y, w - 1 - x), so base's point (x, y)
/// is rot's (w - 1 - y, x).
fn turned_pairs(w: u32) -> Planes {
    let base = texture(w, w, 9);
    let mut p = Planes::new(w, w, 4);
    for (l, turned) in [(0, false), (1, true), (2, false), (3, true)] {
        for y in 0..w {
            for x in 0..w {
                p.data[((l * w + y) * w + x) as usize] = if turned { base.at(0, y, w - 1 - x) } else { base.at(0, x, y) };
            }
        }
    }
    p
}

fn distance(a: &[u8], b: &[u8]) -> (f32, f32) {
    let d = a.iter().zip(b).map(|(x, y)| (*x as f32 - *y as f32).powi(2)).sum::<f32>().sqrt();
    (d, a.iter().map(|x| (*x as f32).powi(2)).sum::<f32>().sqrt())
}

#[test]
fn upright_descriptors_tell_a_side_patch_from_its_turned_copy_and_the_floor_face_stays_invariant() {
    let w = 81u32;
    let level = turned_pairs(w);
    let ctx = ctx();
    let g_level = GpuPlanes::upload(&ctx, &level).unwrap();
    let kp = |layer, x: f32, y: f32| Keypoint { x, y, sigma: 3.0, response: 0.1, layer, octave: 0, level: 2, _pad: 0 };
    // (55, 30) of the texture is (50, 55) of its turned copy.
    let (p, q) = ((55.0, 30.0), (w as f32 - 1.0 - 30.0, 55.0));
    let kps = [kp(2, p.0, p.1), kp(3, q.0, q.1), kp(0, p.0, p.1), kp(1, q.0, q.1)];
    let c = describe::describe_cpu(&level, &kps, Orientation::Upright);
    let g = describe::describe_gpu(&ctx, &g_level, &kps, Orientation::Upright).unwrap();
    for i in 0..4 {
        assert!((c.angles[2 * i] - g.angles[2 * i]).abs() < 1e-3, "keypoint {i}: {} vs {}", c.angles[2 * i], g.angles[2 * i]);
    }
    let slot = |k: usize| &c.descriptors[2 * k * 128..(2 * k + 1) * 128];
    // On the floor face the dominant angle turns by the quarter turn, and the descriptor stays.
    let turn = (c.angles[2] - c.angles[0]).rem_euclid(std::f32::consts::TAU);
    assert!((turn - std::f32::consts::FRAC_PI_2).abs() < 0.1, "the floor face's angle turned by {turn}");
    let (d, norm) = distance(slot(0), slot(1));
    assert!(d < 0.25 * norm, "floor face: descriptor distance {d} vs norm {norm}");
    // On a side face it is upright, so the turned copy is another patch.
    assert_eq!((c.angles[4], c.angles[6]), (0.0, 0.0));
    let (d, norm) = distance(slot(2), slot(3));
    assert!(d > 0.5 * norm, "side face: descriptor distance {d} vs norm {norm}");
}
