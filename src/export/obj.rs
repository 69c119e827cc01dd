//! Wavefront OBJ with a material and a texture atlas (`mesh.obj`,
//! `mesh.mtl`, the image beside them), which Blender, MeshLab and
//! nearly every viewer read. OBJ's texture v points up, from the image's
//! bottom row, while our atlas's v (as glTF's) points down, so v is
//! flipped on the way out.

use super::ply::Mesh;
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
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
