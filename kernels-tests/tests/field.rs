//! The glue kernels (sdf_pack, sdf_unpack, colour_inputs,
//! colour_inputs_backward) against their CPU twins (src/geometry/field.rs),
//! and the whole training loop (hash encoding, SDF and colour networks,
//! volume rendering, losses, Adam) on a synthetic sphere: the loss falls and the zero level
//! set found by marching cubes lies on the sphere.
//!
//! Tolerances: pack/unpack are elementwise f32 (exp in the sigmoid):
//! 1e-6 absolute (1e-5 for the SDF, a length); the other two are copies:
//! exact. Training: colour L1 at least halves in 300 steps; the
//! mesh's vertices lie within 3 cm (RMS) of the true sphere of radius 30 cm,
//! starting from a prior sphere of radius 50 cm.

use glam::Vec3;
use im360::geometry::field::{self, Field, FieldConfig, Prior, TrainOptions, Trainer};
use im360::geometry::hash_grid::{Bounds, HashGridConfig};
use im360::geometry::marching_cubes::{self, Grid, McOptions};
use im360::geometry::occupancy::OccupancyOptions;
use kernels_tests::{ctx, rng};
use rand::Rng;

#[test]
fn glue_kernels_match_cpu() {
    let ctx = ctx();
    let prior = Prior::sphere(Vec3::new(0.2, -0.1, 0.4), 1.5, -1.0);
    let mut r = rng(3);
    for n in [0usize, 1, 65, 1000] {
        let mut v = |k: usize, s: f32| -> Vec<f32> { (0..k).map(|_| r.random_range(-s..s)).collect() };
        let pos: Vec<Vec3> = v(3 * n, 3.0).chunks(3).map(Vec3::from_slice).collect();
        let dirs: Vec<Vec3> = v(3 * n, 1.0).chunks(3).map(|c| Vec3::from_slice(c).normalize_or(Vec3::X)).collect();
        let out = v(n * field::SDF_OUTPUTS, 4.0);
        let colour = v(3 * n, 4.0);
        let d: Vec<[f32; 4]> = v(4 * n, 1.0).chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        let d_in = v(n * field::COLOUR_INPUTS, 1.0);
        let so = |i: usize| &out[i * field::SDF_OUTPUTS..(i + 1) * field::SDF_OUTPUTS];
        let rgb = |i: usize| [colour[3 * i], colour[3 * i + 1], colour[3 * i + 2]];

        // The sphere, and a home's box: samples inside it, on its faces and beyond.
        let home = Prior { centre: Vec3::new(0.5, 0.0, -0.2), half: Vec3::new(2.0, 1.0, 0.7), radius: 0.0, sign: -1.0 };
        for prior in [&prior, &home] {
            let got = field::pack_gpu(&ctx, prior, &pos, &out, &colour).unwrap();
            assert_eq!(got.len(), n);
            for (i, g) in got.iter().enumerate() {
                let (s, c) = field::pack_cpu(prior, pos[i], so(i)[0], rgb(i));
                assert!((g.0 - s).abs() < 1e-5 && (0..3).all(|k| (g.1[k] - c[k]).abs() < 1e-6), "pack {i}: {g:?} vs {s} {c:?}");
            }
        }
        let got = field::unpack_gpu(&ctx, &colour, &d).unwrap();
        for i in 0..n {
            let want = field::unpack_cpu(rgb(i), d[i]);
            assert!((0..3).all(|k| (got[3 * i + k] - want[k]).abs() < 1e-6), "unpack {i}: {:?} vs {want:?}", &got[3 * i..3 * i + 3]);
        }
        // Copies: exact.
        let got = field::colour_inputs_gpu(&ctx, &dirs, &out).unwrap();
        let want: Vec<f32> = (0..n).flat_map(|i| field::colour_inputs_cpu(dirs[i], so(i))).collect();
        assert_eq!(got, want, "colour_inputs, {n} samples");
        let got = field::colour_inputs_backward_gpu(&ctx, &d, &d_in).unwrap();
        let ci = field::COLOUR_INPUTS;
        let want: Vec<f32> = (0..n).flat_map(|i| field::colour_inputs_backward_cpu(d[i][3], &d_in[i * ci..(i + 1) * ci])).collect();
        assert_eq!(got, want, "colour_inputs_backward, {n} samples");
    }
    let e = field::pack_gpu(&ctx, &prior, &[Vec3::ZERO], &[0.0; 3], &[0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("SDF-network"), "{e}");
}

#[test]
fn training_recovers_a_sphere() {
    recover_sphere(None);
}

/// Samples over the occupancy grid's stretches from step 100 on.
#[test]
fn training_on_an_occupancy_grid_recovers_a_sphere() {
    recover_sphere(Some(OccupancyOptions { resolution: 32, warmup: 100, every: 50, margin_cells: 2.0 }));
}

fn recover_sphere(occupancy: Option<OccupancyOptions>) {
    let ctx = ctx();
    let data = field::sphere_rays(12, 48);
    let bounds = Bounds { min: Vec3::splat(-1.0), size: Vec3::splat(2.0) };
    let config = FieldConfig {
        hash: HashGridConfig { levels: 8, log2_table: 15, base_resolution: 8, max_resolution: 128 },
        hidden: 32,
        colour_hidden: 32,
        prior: Prior::sphere(Vec3::ZERO, 0.5, 1.0),
        seed: 1,
    };
    let field = Field::new(&ctx, config, bounds).unwrap();
    let opts =
        TrainOptions { rays_per_batch: 256, samples_per_ray: 48, iterations: 300, beta: (0.05, 0.01), occupancy, ..Default::default() };
    let mut trainer = Trainer::new(&ctx, &field, opts.clone()).unwrap();
    let mut first = 0.0;
    let mut last = vec![];
    for k in 0..opts.iterations {
        let s = trainer.step(&ctx, &field, &data).unwrap();
        if k < 10 {
            first += s.color_l1 / 10.0;
        }
        if k + 10 >= opts.iterations {
            last.push(s.color_l1);
        }
    }
    let end = last.iter().sum::<f32>() / last.len() as f32;
    assert!(end < 0.5 * first, "colour L1 {first} -> {end}");
    // The zero level set on a 64^3 grid.
    let d = 64u32;
    let spacing = 2.0 / (d - 1) as f32;
    let pts: Vec<Vec3> =
        (0..d * d * d).map(|i| Vec3::new((i % d) as f32, ((i / d) % d) as f32, (i / (d * d)) as f32) * spacing - 1.0).collect();
    let values = field.sdf(&ctx, &pts).unwrap();
    let grid = Grid { dims: [d; 3], origin: Vec3::splat(-1.0), spacing, values };
    let mesh = marching_cubes::gpu(&ctx, &grid, &McOptions::default()).unwrap();
    assert!(!mesh.vertices.is_empty());
    let rms = (mesh.vertices.iter().map(|v| (v.length() - 0.3).powi(2)).sum::<f32>() / mesh.vertices.len() as f32).sqrt();
    if occupancy.is_some() {
        let f = trainer.occupancy.as_ref().expect("made at step 100").fraction();
        assert!(f > 0.0 && f < 0.5, "occupied fraction {f}");
    }
    println!(
        "training ({occupancy:?}): colour L1 {first:.4} -> {end:.4}; surface {rms:.4} m RMS from the sphere ({} vertices)",
        mesh.vertices.len()
    );
    // The table's gradient is a fixed-point scatter, so a run is the same
    // bit for bit every time on one adapter: 0.027 m without the occupancy
    // grid and 0.014 m with it on lavapipe (against 0.3 m of radius; the
    // untrained prior sphere is 0.2 m off). With float atomics it had
    // varied run to run, 0.016 to 0.050 m.
    assert!(rms < 0.03, "surface {rms} m RMS from the sphere ({} vertices); colour L1 {first} -> {end}", mesh.vertices.len());
}

/// A small field in a 2 m box, for tests of the training loop's mechanics.
fn tiny_field() -> (Bounds, FieldConfig) {
    let bounds = Bounds { min: Vec3::splat(-1.0), size: Vec3::splat(2.0) };
    let config = FieldConfig {
        hash: HashGridConfig { levels: 4, log2_table: 12, base_resolution: 4, max_resolution: 32 },
        hidden: 16,
        colour_hidden: 16,
        prior: Prior::sphere(Vec3::ZERO, 0.5, 1.0),
        seed: 4,
    };
    (bounds, config)
}

#[test]
fn a_non_finite_loss_stops_training_before_any_weight_moves() {
    let ctx = ctx();
    let mut data = field::sphere_rays(4, 16);
    let (bounds, config) = tiny_field();
    let opts = TrainOptions { rays_per_batch: 64, samples_per_ray: 16, iterations: 4, ..Default::default() };
    let f = Field::new(&ctx, config, bounds).unwrap();
    let mut t = Trainer::new(&ctx, &f, opts).unwrap();
    t.step(&ctx, &f, &data).unwrap();
    let before = t.checkpoint(&ctx, &f).unwrap();
    for c in &mut data.colors {
        *c = [f32::NAN; 3];
    }
    let err = t.step(&ctx, &f, &data).expect_err("a NaN colour target must stop training").to_string();
    assert!(err.contains("diverged at step 1") && err.contains("colour L1"), "{err}");
    assert_eq!(t.step, 1, "the failed step is not counted");
    assert!(t.checkpoint(&ctx, &f).unwrap() == before, "a failed step changed the field or the optimiser");
}

#[test]
fn a_resumed_run_continues_where_it_stopped() {
    let ctx = ctx();
    let data = field::sphere_rays(4, 16);
    let (bounds, config) = tiny_field();
    // With an occupancy grid made at steps 2 and 4: the resumed run must
    // sample from the step-2 grid stored in the checkpoint.
    let occupancy = Some(OccupancyOptions { resolution: 16, warmup: 2, every: 2, margin_cells: 1.0 });
    let opts = TrainOptions { rays_per_batch: 64, samples_per_ray: 16, iterations: 6, occupancy, ..Default::default() };
    let probe: Vec<Vec3> =
        (0..50).map(|i| Vec3::new((i as f32 * 0.37).sin(), (i as f32 * 0.23).cos(), (i as f32 * 0.11).sin()) * 0.6).collect();
    let straight = Field::new(&ctx, config.clone(), bounds).unwrap();
    let mut t = Trainer::new(&ctx, &straight, opts.clone()).unwrap();
    for _ in 0..6 {
        t.step(&ctx, &straight, &data).unwrap();
    }
    // Deterministic: a second run of the same seed is the same, bit for
    // bit (the table's gradient is a fixed-point scatter).
    let straight_bytes = t.checkpoint(&ctx, &straight).unwrap();
    let again = Field::new(&ctx, config.clone(), bounds).unwrap();
    let mut t = Trainer::new(&ctx, &again, opts.clone()).unwrap();
    for _ in 0..6 {
        t.step(&ctx, &again, &data).unwrap();
    }
    assert!(t.checkpoint(&ctx, &again).unwrap() == straight_bytes, "two runs of one seed trained different fields");
    let first = Field::new(&ctx, config.clone(), bounds).unwrap();
    let mut t = Trainer::new(&ctx, &first, opts.clone()).unwrap();
    for _ in 0..3 {
        t.step(&ctx, &first, &data).unwrap();
    }
    let bytes = t.checkpoint(&ctx, &first).unwrap();
    let resumed = Field::new(&ctx, config.clone(), bounds).unwrap();
    let mut t = Trainer::new(&ctx, &resumed, opts.clone()).unwrap();
    t.resume(&ctx, &resumed, &bytes).unwrap();
    assert_eq!(t.step, 3);
    assert!(t.occupancy.is_some(), "the grid travels in the checkpoint");
    for _ in 0..3 {
        t.step(&ctx, &resumed, &data).unwrap();
    }
    let (a, b) = (straight.sdf(&ctx, &probe).unwrap(), resumed.sdf(&ctx, &probe).unwrap());
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x.to_bits(), y.to_bits(), "probe {k}: {x} straight vs {y} resumed");
    }
    // A checkpoint of another configuration, or a truncated one, is refused.
    let other = Field::new(&ctx, FieldConfig { hidden: 8, ..config }, bounds).unwrap();
    let mut t2 = Trainer::new(&ctx, &other, opts).unwrap();
    assert!(t2.resume(&ctx, &other, &bytes).unwrap_err().to_string().contains("another configuration"));
    assert!(t.resume(&ctx, &resumed, &bytes[..bytes.len() / 2]).unwrap_err().to_string().contains("truncated"));
}
