//! Mesh checks and clean-up for extracted surfaces: edge topology
//! (watertight, manifold, consistently oriented), connected components, and
//! removal of small ones (floaters of a neural SDF).

use crate::scene::bvh::Bvh;
use crate::scene::Mesh;
use crate::scene::Tri;
use glam::Vec3;
use std::collections::HashMap;

/// Edge statistics of a triangle mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Topology {
    pub edges: usize,
    /// Edges used by one face: holes (zero for a watertight mesh).
    pub boundary_edges: usize,
    /// Edges used by more than two faces.
    pub non_manifold_edges: usize,
    /// Edges whose two faces traverse them in the same direction.
    pub inconsistent_edges: usize,
    /// Connected components (faces sharing a vertex).
    pub components: usize,
    /// Faces with a repeated vertex index.
    pub degenerate_faces: usize,
}

impl Topology {
    pub fn is_watertight(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.inconsistent_edges == 0
    }
}

pub fn topology(m: &Mesh) -> Topology {
    // Per undirected edge: (uses a->b with a<b, uses b->a).
    let mut uses: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    let mut degenerate_faces = 0;
    for f in &m.faces {
        if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
            degenerate_faces += 1;
            continue;
        }
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                e.0 += 1
            } else {
                e.1 += 1
            }
        }
    }
    let mut t = Topology { edges: uses.len(), degenerate_faces, components: face_components(m).1, ..Default::default() };
    for &(f, b) in uses.values() {
        match f + b {
            1 => t.boundary_edges += 1,
            2 if f != 1 => t.inconsistent_edges += 1,
            2 => {}
            _ => t.non_manifold_edges += 1,
        }
    }
    t
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        parent[i as usize] = parent[parent[i as usize] as usize];
        i = parent[i as usize];
    }
    i
}

/// Component label per face (faces joined through shared vertices), and the
/// number of components. Labels are numbered in order of first face.
pub fn face_components(m: &Mesh) -> (Vec<u32>, usize) {
    let mut parent: Vec<u32> = (0..m.vertices.len() as u32).collect();
    for f in &m.faces {
        let r0 = find(&mut parent, f[0]);
        for &v in &f[1..] {
            let r = find(&mut parent, v);
            if r != r0 {
                parent[r as usize] = r0;
            }
        }
    }
    let mut label: HashMap<u32, u32> = HashMap::new();
    let labels: Vec<u32> = m
        .faces
        .iter()
        .map(|f| {
            let r = find(&mut parent, f[0]);
            let next = label.len() as u32;
            *label.entry(r).or_insert(next)
        })
        .collect();
    (labels, label.len())
}

/// Drop components with fewer than `min_faces` faces, and the vertices only
/// they used (vertex order otherwise kept).
pub fn remove_small_components(m: &Mesh, min_faces: usize) -> Mesh {
    let (labels, n) = face_components(m);
    let mut size = vec![0usize; n];
    for &l in &labels {
        size[l as usize] += 1;
    }
    let keep: Vec<bool> = labels.iter().map(|&l| size[l as usize] >= min_faces).collect();
    keep_faces(m, &keep)
}

/// The faces marked in `keep`, and the vertices they use (order kept).
pub fn keep_faces(m: &Mesh, keep: &[bool]) -> Mesh {
    let mut used = vec![false; m.vertices.len()];
    for (f, _) in m.faces.iter().zip(keep).filter(|(_, &k)| k) {
        for &v in f {
            used[v as usize] = true;
        }
    }
    let mut remap = vec![u32::MAX; m.vertices.len()];
    let mut out = Mesh::default();
    for (i, v) in m.vertices.iter().enumerate() {
        if used[i] {
            remap[i] = out.vertices.len() as u32;
            out.vertices.push(*v);
        }
    }
    out.faces = m.faces.iter().zip(keep).filter(|(_, &k)| k).map(|(f, _)| f.map(|i| remap[i as usize])).collect();
    out
}

/// Which faces some camera at `centres` sees: the segment from the camera
/// to the face's centroid crosses no other face. Panoramas see all round,
/// so a centre is all a camera needs. Surfaces no camera saw (behind
/// walls, outside the rooms) are the field's guesses, not measurements.
pub fn seen_faces(m: &Mesh, centres: &[Vec3]) -> Vec<bool> {
    seen_among(m, centres, 0)
}

/// `seen_faces` for the faces from `first` on (occluded by all of them).
pub fn seen_among(m: &Mesh, centres: &[Vec3], first: usize) -> Vec<bool> {
    let tris: Vec<Tri> = m.triangles().enumerate().map(|(i, v)| Tri { v, material: i as u32 }).collect();
    let bvh = Bvh::build(&tris);
    let seen = |f: usize| {
        let v = tris[f].v;
        let p = (v[0] + v[1] + v[2]) / 3.0;
        centres.iter().any(|c| {
            let d = p - *c;
            let len = d.length();
            len > 1e-6 && !bvh.occluded(*c, d / len, 0.0, len * (1.0 - 1e-4) - 1e-4)
        })
    };
    let n = m.faces.len().saturating_sub(first);
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).min(n.max(1));
    let chunk = n.div_ceil(threads.max(1)).max(1);
    let mut out = vec![false; n];
    std::thread::scope(|s| {
        for (k, part) in out.chunks_mut(chunk).enumerate() {
            let seen = &seen;
            s.spawn(move || {
                for (j, o) in part.iter_mut().enumerate() {
                    *o = seen(first + k * chunk + j);
                }
            });
        }
    });
    out
}

/// Signed volume enclosed (positive when faces wind counter-clockwise seen
/// from outside).
pub fn signed_volume(m: &Mesh) -> f64 {
    m.triangles().map(|[a, b, c]| a.as_dvec3().dot(b.as_dvec3().cross(c.as_dvec3())) / 6.0).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_faces_a_camera_sees_are_seen() {
        // A tetrahedron 2 m in front of a camera at the origin, and a second
        // one hidden right behind a large wall beyond it.
        let mut m = tetra(Vec3::new(2.0, 0.0, 0.0));
        let wall = m.vertices.len() as u32;
        m.vertices.extend([Vec3::new(4.0, -5.0, -5.0), Vec3::new(4.0, 5.0, -5.0), Vec3::new(4.0, 5.0, 5.0), Vec3::new(4.0, -5.0, 5.0)]);
        m.faces.extend([[wall, wall + 1, wall + 2], [wall, wall + 2, wall + 3]]);
        let hidden = m.vertices.len() as u32;
        let t = tetra(Vec3::new(5.0, 0.0, 0.0));
        m.vertices.extend(t.vertices);
        m.faces.extend(t.faces.iter().map(|f| f.map(|i| i + hidden)));
        let seen = seen_faces(&m, &[Vec3::ZERO]);
        // The near tetrahedron's face in x = 2 faces the camera; its slanted
        // face lies behind it (faces 0 and 1 are edge-on, either way); both
        // wall triangles; nothing of the hidden tetrahedron.
        assert!(seen[2] && !seen[3], "the near tetrahedron: {seen:?}");
        assert!(seen[4] && seen[5], "the wall: {seen:?}");
        assert!(seen[6..].iter().all(|s| !s), "behind the wall: {seen:?}");
        // From a second camera behind the wall, the hidden one is seen.
        assert!(seen_faces(&m, &[Vec3::ZERO, Vec3::new(8.0, 0.0, 0.0)])[6..].iter().any(|&s| s));
        let kept = keep_faces(&m, &seen);
        assert_eq!(kept.faces.len(), seen.iter().filter(|&&s| s).count());
        assert!(kept.vertices.len() < m.vertices.len());
        assert!(seen_faces(&Mesh::default(), &[Vec3::ZERO]).is_empty());
    }

    fn tetra(offset: Vec3) -> Mesh {
        let v = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z].map(|p| p + offset);
        Mesh { vertices: v.to_vec(), faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]] }
    }

    #[test]
    fn a_tetrahedron_is_watertight_and_a_flipped_face_is_caught() {
        let m = tetra(Vec3::ZERO);
        let t = topology(&m);
        assert!(t.is_watertight(), "{t:?}");
        assert_eq!((t.edges, t.components), (6, 1));
        assert!((signed_volume(&m) - 1.0 / 6.0).abs() < 1e-9);
        let mut bad = m.clone();
        bad.faces[0] = [0, 1, 2];
        assert_eq!(topology(&bad).inconsistent_edges, 3);
        let mut open = m;
        open.faces.pop();
        assert_eq!(topology(&open).boundary_edges, 3);
    }

    #[test]
    fn small_components_go_and_big_ones_stay() {
        let a = tetra(Vec3::ZERO);
        let mut m = a.clone();
        // A second, smaller component: one triangle.
        m.vertices.extend([Vec3::splat(5.0), Vec3::new(6.0, 5.0, 5.0), Vec3::new(5.0, 6.0, 5.0)]);
        m.faces.push([4, 5, 6]);
        assert_eq!(face_components(&m).1, 2);
        let kept = remove_small_components(&m, 2);
        assert_eq!(kept.faces, a.faces);
        assert_eq!(kept.vertices, a.vertices);
    }
}
