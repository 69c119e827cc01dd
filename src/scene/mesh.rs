//! Triangle meshes: welded vertices and faces (the geometry stage's
//! output, the texture stage's input, the truth of a synthetic scene).
//! Files: `export::ply` (PLY), `export::glb`, `export::obj`.

use glam::Vec3;
use std::collections::HashMap;

#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub vertices: Vec<Vec3>,
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Weld identical positions (bit-exact) into shared vertices.
    pub fn from_triangles(tris: impl IntoIterator<Item = [Vec3; 3]>) -> Self {
        let mut index: HashMap<[u32; 3], u32> = HashMap::new();
        let mut m = Mesh::default();
        for t in tris {
            let mut f = [0u32; 3];
            for (k, v) in t.iter().enumerate() {
                let key = v.to_array().map(f32::to_bits);
                f[k] = *index.entry(key).or_insert_with(|| {
                    m.vertices.push(*v);
                    m.vertices.len() as u32 - 1
                });
            }
            m.faces.push(f);
        }
        m
    }

    pub fn triangles(&self) -> impl Iterator<Item = [Vec3; 3]> + '_ {
        self.faces.iter().map(|f| f.map(|i| self.vertices[i as usize]))
    }

    pub fn area(&self) -> f32 {
        self.triangles().map(|[a, b, c]| 0.5 * (b - a).cross(c - a).length()).sum()
    }
}
