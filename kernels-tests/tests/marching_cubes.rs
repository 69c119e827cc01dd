//! Marching cubes (mc_classify, mc_vertices, mc_triangles) and the prefix sum
//! (scan_blocks, scan_add) against their CPU references
//! (src/geometry/marching_cubes.rs, src/gpu/scan.rs).
//!
//! Tolerances: scans and the mesh topology (face indices) are integers and
//! must match exactly; vertex positions are the same f32 interpolation on
//! both sides and agree within 1e-5 of the grid's extent (FMA contraction
//! may differ). Grid sizes are deliberately not multiples of the 64-wide
//! workgroups or the 1024-word scan blocks. (No ERP seam or poles here: the
//! grid is Cartesian.)

use glam::Vec3;
use im360::geometry::marching_cubes::{self, Grid, McOptions};
use im360::geometry::mesh;
use im360::gpu::scan;
use im360::scene::Mesh;
use kernels_tests::{ctx, rng};
use rand::Rng;

#[test]
fn scan_matches_cpu_on_awkward_lengths() {
    let ctx = ctx();
    let mut r = rng(5);
    // 1024 * 1024 + 3 needs two levels of block sums.
    for n in [0usize, 1, 7, 1023, 1024, 1025, 4097, 1024 * 1024 + 3] {
        let words: Vec<u32> = (0..n).map(|_| r.random_range(0..5)).collect();
        let got = scan::gpu(&ctx, &words).unwrap();
        assert_eq!(got, scan::cpu(&words), "n = {n}");
    }
}

fn sphere(p: Vec3) -> f32 {
    p.length() - 0.7
}

fn rounded_box(p: Vec3) -> f32 {
    let q = p.abs() - Vec3::new(0.6, 0.45, 0.5);
    q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
}

fn torus(p: Vec3) -> f32 {
    let q = glam::Vec2::new(glam::Vec2::new(p.x, p.z).length() - 0.55, p.y);
    q.length() - 0.22
}

fn grid(dims: [u32; 3], f: impl Fn(Vec3) -> f32) -> Grid {
    // The unit cube [-1, 1]^3, offset a little so no sample lands on a
    // symmetry plane by accident.
    // The smallest dimension spans the cube; the others reach beyond it.
    let spacing = 2.0 / (dims[0].min(dims[1]).min(dims[2]).max(2) - 1) as f32;
    Grid::sample(dims, Vec3::splat(-1.0) + 0.013, spacing, f)
}

fn assert_same(gpu: &Mesh, cpu: &Mesh, what: &str) {
    assert_eq!(gpu.faces, cpu.faces, "{what}: faces");
    assert_eq!(gpu.vertices.len(), cpu.vertices.len(), "{what}: vertex count");
    for (k, (a, b)) in gpu.vertices.iter().zip(&cpu.vertices).enumerate() {
        assert!(a.distance(*b) < 2e-5, "{what}: vertex {k} {a} vs {b}");
    }
}

/// Faces as sorted position triples, sorted: the same surface whatever the vertex order.
fn canonical(m: &Mesh) -> Vec<[[u32; 3]; 3]> {
    let mut v: Vec<[[u32; 3]; 3]> = m
        .triangles()
        .map(|t| {
            let mut k = t.map(|p| p.to_array().map(f32::to_bits));
            // Rotate (keeping the winding) so the smallest vertex is first.
            let first = (0..3).min_by_key(|&i| k[i]).unwrap();
            k.rotate_left(first);
            k
        })
        .collect();
    v.sort();
    v
}

#[test]
fn analytic_surfaces_match_cpu_and_are_closed() {
    let ctx = ctx();
    let o = McOptions::default();
    type Case = (&'static str, fn(Vec3) -> f32, i64);
    let cases: [Case; 3] = [("sphere", sphere, 2), ("box", rounded_box, 2), ("torus", torus, 0)];
    for (name, f, euler) in cases {
        let g = grid([37, 29, 41], f);
        let got = marching_cubes::gpu(&ctx, &g, &o).unwrap();
        let want = marching_cubes::cpu(&g, 0.0).unwrap();
        assert!(want.faces.len() > 500, "{name}: {} faces", want.faces.len());
        assert_same(&got, &want, name);
        let t = mesh::topology(&got);
        assert!(t.is_watertight(), "{name}: {t:?}");
        assert_eq!(t.components, 1, "{name}");
        assert_eq!(got.vertices.len() as i64 - t.edges as i64 + got.faces.len() as i64, euler, "{name}: Euler characteristic");
        // Outward winding: positive enclosed volume, near the analytic one.
        let vol = mesh::signed_volume(&got);
        assert!(vol > 0.0, "{name}: volume {vol}");
        if name == "sphere" {
            let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.7f64.powi(3);
            assert!((vol - exact).abs() < 0.02 * exact, "sphere volume {vol} vs {exact}");
        }
        // Vertices lie on the surface to within the interpolation error.
        let worst = got.vertices.iter().map(|p| f(*p).abs()).fold(0.0f32, f32::max);
        assert!(worst < 0.25 * g.spacing, "{name}: |sdf| up to {worst} at vertices");
    }
}

#[test]
fn random_fields_hit_every_case_and_still_match() {
    let ctx = ctx();
    let mut r = rng(9);
    let dims = [19, 23, 17];
    let n = (dims[0] * dims[1] * dims[2]) as usize;
    let mut g = grid(dims, |_| 0.0);
    g.values = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
    // Exact zeros: on the level counts as outside, on both sides.
    for k in (0..n).step_by(11) {
        g.values[k] = 0.0;
    }
    let got = marching_cubes::gpu(&ctx, &g, &McOptions::default()).unwrap();
    let want = marching_cubes::cpu(&g, 0.0).unwrap();
    assert_same(&got, &want, "random");
    let t = mesh::topology(&got);
    // The grid boundary cuts the surface open; inside it every edge is shared
    // by two faces with opposite winding.
    assert_eq!((t.non_manifold_edges, t.inconsistent_edges), (0, 0), "{t:?}");
}

#[test]
fn slabs_weld_into_the_single_pass_mesh() {
    let ctx = ctx();
    let g = grid([33, 27, 45], torus);
    let whole = marching_cubes::gpu(&ctx, &g, &McOptions::default()).unwrap();
    // 33 * 27 * 4 points per slab: 3 layers of cells, 15 slabs.
    let sliced = marching_cubes::gpu(&ctx, &g, &McOptions { max_points_per_slab: 33 * 27 * 4, ..Default::default() }).unwrap();
    assert_eq!(sliced.vertices.len(), whole.vertices.len());
    assert_eq!(canonical(&sliced), canonical(&whole));
    assert!(mesh::topology(&sliced).is_watertight());
}

#[test]
fn empty_and_uniform_grids_give_empty_meshes() {
    let ctx = ctx();
    let o = McOptions::default();
    for dims in [[0, 0, 0], [1, 5, 5], [5, 1, 5], [4, 4, 1]] {
        let g = grid(dims, sphere);
        let m = marching_cubes::gpu(&ctx, &g, &o).unwrap();
        assert!(m.faces.is_empty() && m.vertices.is_empty(), "{dims:?}");
        assert!(marching_cubes::cpu(&g, 0.0).unwrap().faces.is_empty());
    }
    for v in [-1.0f32, 1.0] {
        let g = grid([9, 10, 11], |_| v);
        assert!(marching_cubes::gpu(&ctx, &g, &o).unwrap().faces.is_empty(), "all {v}");
    }
    // A level other than zero: the 0.3 shell of the sphere SDF is a sphere of radius 1.0.
    let g = grid([30, 30, 30], sphere);
    let got = marching_cubes::gpu(&ctx, &g, &McOptions { level: 0.2, ..o }).unwrap();
    assert_same(&got, &marching_cubes::cpu(&g, 0.2).unwrap(), "level 0.2");
    assert!(!got.faces.is_empty());
}
