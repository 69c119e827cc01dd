//! Wavefront OBJ with a material and a texture atlas (`mesh.obj`,
//! `mesh.mtl`, the image beside them), which Blender, MeshLab and
//! nearly every viewer read. OBJ's texture v points up, from the image's
//! bottom row, while our atlas's v (as glTF's) points down, so v is
//! flipped on the way out.

use crate::scene::Mesh;
use anyhow::{bail, Result};
use std::fmt::Write;
use std::path::Path;

/// Writes `dir/NAME.obj` and `dir/NAME.mtl`; `face_uv` holds six values
/// per face, `image` is the texture's file name relative to `dir`.
pub fn write(dir: &Path, name: &str, mesh: &Mesh, face_uv: &[f32], image: &str) -> Result<()> {
    if face_uv.len() != 6 * mesh.faces.len() {
        bail!("obj: {} uv values for {} faces", face_uv.len(), mesh.faces.len());
    }
    let mut obj = format!("# im360-gpu\nmtllib {name}.mtl\nusemtl atlas\n");
    for v in &mesh.vertices {
        writeln!(obj, "v {} {} {}", v.x, v.y, v.z)?;
    }
    for uv in face_uv.chunks_exact(2) {
        writeln!(obj, "vt {} {}", uv[0], 1.0 - uv[1])?;
    }
    for (i, f) in mesh.faces.iter().enumerate() {
        let t = 3 * i + 1;
        writeln!(obj, "f {}/{} {}/{} {}/{}", f[0] + 1, t, f[1] + 1, t + 1, f[2] + 1, t + 2)?;
    }
    let mtl = format!("# im360-gpu\nnewmtl atlas\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {image}\n");
    crate::io::write_atomic(&dir.join(format!("{name}.mtl")), mtl.as_bytes())?;
    crate::io::write_atomic(&dir.join(format!("{name}.obj")), obj.as_bytes())
}

/// Reads back what `write` wrote (or any triangulated OBJ whose faces all
/// carry texture coordinates): the mesh and its six uvs per face, v
/// flipped back to point down.
pub fn read(path: &Path) -> Result<(Mesh, Vec<f32>)> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let (mut vertices, mut uvs, mut faces, mut face_uv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (ln, line) in text.lines().enumerate() {
        let bad =
            || anyhow::anyhow!("{}:{}: cannot read `{line}` (expected `v x y z`, `vt u v` or `f v/vt v/vt v/vt`)", path.display(), ln + 1);
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let c: Vec<f32> = it.take(3).map(str::parse).collect::<Result<_, _>>().map_err(|_| bad())?;
                if c.len() != 3 {
                    return Err(bad());
                }
                vertices.push(glam::Vec3::new(c[0], c[1], c[2]));
            }
            Some("vt") => {
                let c: Vec<f32> = it.take(2).map(str::parse).collect::<Result<_, _>>().map_err(|_| bad())?;
                if c.len() != 2 {
                    return Err(bad());
                }
                uvs.push([c[0], 1.0 - c[1]]);
            }
            Some("f") => {
                let corners: Vec<&str> = it.collect();
                if corners.len() != 3 {
                    bail!("{}:{}: a face of {} corners; only triangles are read", path.display(), ln + 1, corners.len());
                }
                let mut f = [0u32; 3];
                for (k, c) in corners.iter().enumerate() {
                    let mut parts = c.split('/');
                    let v: usize = parts.next().and_then(|v| v.parse().ok()).ok_or_else(bad)?;
                    let t: usize = parts
                        .next()
                        .and_then(|t| t.parse().ok())
                        .ok_or_else(|| anyhow::anyhow!("{}:{}: face corner `{c}` has no texture coordinate", path.display(), ln + 1))?;
                    if v == 0 || v > vertices.len() || t == 0 || t > uvs.len() {
                        bail!("{}:{}: face corner `{c}` names a vertex or uv not defined before it", path.display(), ln + 1);
                    }
                    f[k] = (v - 1) as u32;
                    face_uv.extend_from_slice(&uvs[t - 1]);
                }
                faces.push(f);
            }
            _ => {}
        }
    }
    Ok((Mesh { vertices, faces }, face_uv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn obj_names_its_material_and_flips_v() {
        let dir = std::env::temp_dir().join(format!("im360-obj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mesh = Mesh { vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y], faces: vec![[0, 1, 2]] };
        write(&dir, "mesh", &mesh, &[0.0, 0.25, 1.0, 0.25, 0.0, 1.0], "atlas.png").unwrap();
        let obj = std::fs::read_to_string(dir.join("mesh.obj")).unwrap();
        assert!(
            obj.contains("mtllib mesh.mtl") && obj.contains("vt 0 0.75") && obj.contains("vt 0 0\n") && obj.contains("f 1/1 2/2 3/3"),
            "{obj}"
        );
        assert!(std::fs::read_to_string(dir.join("mesh.mtl")).unwrap().contains("map_Kd atlas.png"));
        assert!(write(&dir, "mesh", &mesh, &[0.0; 5], "atlas.png").is_err());
        let (back, uv) = read(&dir.join("mesh.obj")).unwrap();
        assert_eq!(back.faces, mesh.faces);
        assert_eq!(back.vertices, mesh.vertices);
        assert_eq!(uv, vec![0.0, 0.25, 1.0, 0.25, 0.0, 1.0]);
        std::fs::write(dir.join("bad.obj"), "v 0 0 0\nf 1 1 1\n").unwrap();
        let e = read(&dir.join("bad.obj")).unwrap_err().to_string();
        assert!(e.contains("bad.obj:2") && e.contains("no texture coordinate"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
