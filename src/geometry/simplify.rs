//! Mesh simplification before texturing. Marching cubes tessellates a flat
//! wall as finely as a chair leg, so an office at a 4 cm voxel is 3 M
//! faces, most of them coplanar. Texturing time, the atlas's chart count and
//! the GPU's per-face bindings (the face uvs, 24 bytes a face, in one
//! storage binding) all grow with faces, not with detail; quadric edge collapses (meshoptimizer's,
//! through the `meshopt` crate) remove the faces that carry no shape first.

use crate::geometry::mesh::keep_faces;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use meshopt::SimplifyOptions;

/// What `simplify` made of a mesh.
pub struct Simplified {
    pub mesh: Mesh,
    /// Faces before.
    pub from_faces: usize,
    /// The largest distance the collapses moved the surface, in the mesh's
    /// units (meshoptimizer's quadric error estimate).
    pub error: f32,
}

/// The mesh with at most `max_faces` faces: unchanged when it already has
/// no more, otherwise edge-collapsed until it has, and without the vertices
/// no face uses. Deterministic. Where collapses stall (tiny disconnected
/// pieces hold their last faces), the smallest pieces are pruned too.
pub fn simplify(mesh: Mesh, max_faces: usize) -> Result<Simplified> {
    let from_faces = mesh.faces.len();
    if max_faces == 0 {
        bail!("simplify: a mesh needs at least one face (max_faces = 0)");
    }
    if from_faces <= max_faces {
        return Ok(Simplified { mesh, from_faces, error: 0.0 });
    }
    let n = mesh.vertices.len();
    if let Some(f) = mesh.faces.iter().find(|f| f.iter().any(|&v| v as usize >= n)) {
        bail!("simplify: face {f:?} refers to a vertex past the {n} the mesh has");
    }
    let positions: Vec<[f32; 3]> = mesh.vertices.iter().map(|v| v.to_array()).collect();
    let indices: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    let mut faces = Vec::new();
    let mut error = 0.0f32;
    // No error bound: the face budget is what must be met; the error reached
    // is reported instead.
    for options in [SimplifyOptions::ErrorAbsolute, SimplifyOptions::ErrorAbsolute | SimplifyOptions::Prune] {
        let out = meshopt::simplify_decoder(&indices, &positions, 3 * max_faces, f32::MAX, options, Some(&mut error));
        faces = out.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        if faces.len() <= max_faces {
            break;
        }
    }
    if faces.len() > max_faces {
        log::warn!("simplify: collapses stopped at {} faces, above the {max_faces} asked for", faces.len());
    }
    let simplified = Mesh { vertices: mesh.vertices, faces };
    let keep = vec![true; simplified.faces.len()];
    Ok(Simplified { mesh: keep_faces(&simplified, &keep), from_faces, error })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// A closed box of `k` x `k` quads a side, two triangles each, welded,
    /// wound outwards.
    fn tessellated_box(k: u32) -> Mesh {
        let mut tris = Vec::new();
        for axis in 0..3 {
            for side in [-1.0f32, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let point = |i: u32, j: u32| {
                    let mut p = [0.0f32; 3];
                    p[axis] = side;
                    p[u] = -1.0 + 2.0 * i as f32 / k as f32;
                    p[v] = -1.0 + 2.0 * j as f32 / k as f32;
                    Vec3::from_array(p)
                };
                for i in 0..k {
                    for j in 0..k {
                        let (a, b, c, d) = (point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1));
                        if side > 0.0 {
                            tris.push([a, b, c]);
                            tris.push([a, c, d]);
                        } else {
                            tris.push([a, c, b]);
                            tris.push([a, d, c]);
                        }
                    }
                }
            }
        }
        Mesh::from_triangles(tris)
    }

    #[test]
    fn a_flat_tessellation_collapses_to_the_budget_and_keeps_its_shape() {
        let m = tessellated_box(20);
        assert_eq!(m.faces.len(), 6 * 20 * 20 * 2);
        let s = simplify(m.clone(), 500).unwrap();
        assert_eq!(s.from_faces, 4800);
        assert!(s.mesh.faces.len() <= 500 && s.mesh.faces.len() >= 12, "{} faces", s.mesh.faces.len());
        // A box's faces are planes: collapsing within them moves nothing
        // (meshoptimizer's estimate, 4e-4 measured, counts the corners' quadrics).
        assert!(s.error < 1e-3, "error {}", s.error);
        let used: std::collections::HashSet<u32> = s.mesh.faces.iter().flatten().copied().collect();
        assert_eq!(used.len(), s.mesh.vertices.len(), "unused vertices are dropped");
        assert!(s.mesh.vertices.iter().all(|v| (v.abs().max_element() - 1.0).abs() < 1e-5), "every vertex stays on the box");
        let volume = crate::geometry::mesh::signed_volume(&s.mesh);
        assert!((volume - 8.0).abs() < 1e-3, "volume {volume}");
        // The same input gives the same output.
        let again = simplify(m.clone(), 500).unwrap();
        assert_eq!(again.mesh.faces, s.mesh.faces);
        assert_eq!(again.mesh.vertices, s.mesh.vertices);
    }

    #[test]
    fn a_mesh_within_the_budget_is_returned_as_it_is_and_zero_is_refused() {
        let m = tessellated_box(3);
        let s = simplify(m.clone(), m.faces.len()).unwrap();
        assert_eq!(s.mesh.faces, m.faces);
        assert_eq!(s.error, 0.0);
        assert!(simplify(m.clone(), 0).is_err());
        let bad = Mesh { vertices: vec![Vec3::ZERO; 3], faces: vec![[0, 1, 2], [0, 1, 7], [1, 2, 0], [2, 0, 1]] };
        let e = simplify(bad, 1).err().unwrap().to_string();
        assert!(e.contains("past the 3"), "{e}");
    }

    #[test]
    fn a_curved_surface_reports_the_error_it_accepted() {
        // A sphere of radius 1 from a finely tessellated cube, pushed out:
        // collapsing it must move the surface, and say by how much.
        let mut m = tessellated_box(24);
        for v in &mut m.vertices {
            *v = v.normalize();
        }
        let s = simplify(m, 200).unwrap();
        assert!(s.mesh.faces.len() <= 200);
        assert!(s.error > 1e-3 && s.error < 0.3, "error {}", s.error);
        let worst = s.mesh.vertices.iter().map(|v| (v.length() - 1.0).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "collapses keep vertices on the sphere (vertices are kept, not moved): {worst}");
    }
}
