//! Pose corrections learned with the field (src/geometry/pose_refine.rs;
//! its unit tests check the tangent gradient against finite differences):
//! in a box room seen by four panoramas with exact depth and normal
//! priors, one panorama's pose is given 5 cm and 1.5 degrees off. Training
//! the field with corrections must take out most of that error and move
//! the first panorama not at all.
//!
//! Tolerances, after a similarity alignment onto the truth: the wrong
//! panorama ends within 40% of its shift and 50% of its turn, the right
//! ones within 1 cm and 0.5 degrees (four centres fix the alignment's turn
//! to a few tenths of a degree); with every pose right, none moves
//! more than 1 cm or 0.3 degrees.

use glam::{DMat3, DVec3, Vec3};
use im360::eval::pose::align_similarity;
use im360::geometry::field::{Field, FieldConfig, Prior, RaySet, TrainOptions, Trainer};
use im360::geometry::hash_grid::{Bounds, HashGridConfig};
use im360::geometry::pose_refine::PoseRefineOptions;
use im360::scene::camera::Pose;
use kernels_tests::ctx;

/// Distance from `o` along `d` to the walls of the box [-1, 1]^3, and the
/// wall's inward normal.
fn hit_box(o: Vec3, d: Vec3) -> (f32, Vec3) {
    let mut best = (f32::INFINITY, Vec3::ZERO);
    for a in 0..3 {
        for s in [-1.0f32, 1.0] {
            let t = (s - o[a]) / d[a];
            if t > 0.0 && t < best.0 {
                best = (t, -s * Vec3::AXES[a]);
            }
        }
    }
    best
}

/// A pattern on the walls, so the colour term has something to fit.
fn paint(x: Vec3) -> [f32; 3] {
    let c = ((4.0 * x.x).floor() + (4.0 * x.y).floor() + (4.0 * x.z).floor()).rem_euclid(2.0);
    [0.2 + 0.6 * c, 0.5 + 0.3 * (3.0 * x.y).sin(), 0.4 + 0.3 * (2.0 * x.z).cos()]
}

/// Unit bearings spread over the sphere (a Fibonacci lattice).
fn bearings(n: usize) -> Vec<Vec3> {
    let g = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            Vec3::new(r * (g * i as f32).cos(), y, r * (g * i as f32).sin())
        })
        .collect()
}

/// Metres and degrees.
type Off = (f64, f64);

const CENTRES: [Vec3; 4] =
    [Vec3::new(-0.4, -0.1, -0.3), Vec3::new(0.35, 0.0, -0.35), Vec3::new(0.3, 0.1, 0.4), Vec3::new(-0.3, -0.2, 0.35)];

/// Trains with pose corrections, view `wrong` told `shift` and `turn` off;
/// per view: its error before and after refinement and alignment (metres,
/// degrees), and how far it moved.
fn refine(wrong: usize, shift: DVec3, turn: DMat3) -> Vec<(Off, Off, Off)> {
    let ctx = ctx();
    let centres = CENTRES;
    let mut set = RaySet::default();
    for (v, c) in centres.iter().enumerate() {
        for d in bearings(4000) {
            let (t, n) = hit_box(*c, d);
            let x = *c + t * d;
            // The pose we are told: view `wrong` starts `shift` off and turned.
            let (o, dir, normal) = if v == wrong {
                let r = |u: Vec3| (turn * u.as_dvec3()).as_vec3();
                (*c + shift.as_vec3(), r(d), r(n))
            } else {
                (*c, d, n)
            };
            set.origins.push(o);
            set.dirs.push(dir);
            set.colors.push(paint(x));
            set.depths.push(t);
            set.normals.push(normal.to_array());
            set.views.push(v as u32);
        }
    }
    let bounds = Bounds { min: Vec3::splat(-1.2), size: Vec3::splat(2.4) };
    let config = FieldConfig {
        hash: HashGridConfig { levels: 8, log2_table: 15, base_resolution: 8, max_resolution: 128 },
        hidden: 32,
        colour_hidden: 32,
        prior: Prior::sphere(Vec3::ZERO, 1.0, -1.0),
        seed: 2,
    };
    let field = Field::new(&ctx, config, bounds).unwrap();
    let opts = TrainOptions { rays_per_batch: 512, samples_per_ray: 32, iterations: 300, beta: (0.05, 0.01), ..Default::default() };
    let mut trainer = Trainer::new(&ctx, &field, opts.clone()).unwrap();
    trainer.refine_poses(centres.len(), PoseRefineOptions { start: 0.5, every: 10, window: (0.2, 0.05), normal_scale: 0.05 });
    for _ in 0..opts.iterations {
        trainer.step(&ctx, &field, &set).unwrap();
    }
    let p = trainer.poses.as_ref().expect("set above");
    // What we were told, as a pose (cam_from_world): centre c + shift, world_from_cam = turn.
    let told = |v: usize| {
        let (c, r) = if v == wrong { (centres[v].as_dvec3() + shift, turn) } else { (centres[v].as_dvec3(), DMat3::IDENTITY) };
        Pose::new(r.transpose(), -(r.transpose() * c))
    };
    let error = |v: usize, pose: &Pose| {
        let turned =
            (pose.rotation.transpose().x_axis.x + pose.rotation.transpose().y_axis.y + pose.rotation.transpose().z_axis.z - 1.0) / 2.0;
        ((pose.center() - centres[v].as_dvec3()).length(), turned.clamp(-1.0, 1.0).acos().to_degrees())
    };
    // The field and the views move together, so the views that were right
    // follow the field a little while the wrong one pulls it: score the
    // refined poses after the similarity that best maps them onto the truth,
    // as the evaluation of a model does.
    let refined: Vec<Pose> = (0..centres.len()).map(|v| p.refine(v, &told(v))).collect();
    let (s, r, t) = align_similarity(&refined.iter().map(|q| q.center()).collect::<Vec<_>>(), &centres.map(|c| c.as_dvec3())).unwrap();
    let aligned: Vec<Pose> = refined
        .iter()
        .map(|q| {
            let c = s * (r * q.center()) + t;
            let rot = q.rotation * r.transpose();
            Pose::new(rot, -(rot * c))
        })
        .collect();
    let rows: Vec<_> = (0..centres.len()).map(|v| (error(v, &told(v)), error(v, &aligned[v]), p.moved(v))).collect();
    for (v, r) in rows.iter().enumerate() {
        println!(
            "view {v}: {:.4} m, {:.3} deg off -> {:.4} m, {:.3} deg; moved {:.4} m, {:.3} deg",
            r.0 .0, r.0 .1, r.1 .0, r.1 .1, r.2 .0, r.2 .1
        );
    }
    rows
}

#[test]
fn refining_poses_takes_out_most_of_a_wrong_panoramas_error() {
    let turn = DMat3::from_axis_angle(DVec3::new(0.3, 1.0, -0.2).normalize(), 1.5f64.to_radians());
    let rows = refine(2, DVec3::new(0.03, -0.025, 0.03), turn);
    assert_eq!(rows[0].2, (0.0, 0.0), "the first panorama holds the frame");
    let (before, after) = (rows[2].0, rows[2].1);
    assert!(after.0 < 0.4 * before.0, "shift {:.4} -> {:.4} m", before.0, after.0);
    assert!(after.1 < 0.5 * before.1, "turn {:.3} -> {:.3} degrees", before.1, after.1);
    for v in [0, 1, 3] {
        let (m, deg) = rows[v].1;
        assert!(m < 0.01 && deg < 0.5, "a right panorama, view {v}, ends {m:.4} m and {deg:.3} degrees off");
    }
}

#[test]
fn refining_right_poses_leaves_them_nearly_where_they_are() {
    let rows = refine(2, DVec3::ZERO, DMat3::IDENTITY);
    for (v, r) in rows.iter().enumerate() {
        assert!(r.2 .0 < 0.01 && r.2 .1 < 0.3, "view {v} moved {:.4} m and {:.3} degrees", r.2 .0, r.2 .1);
    }
}
