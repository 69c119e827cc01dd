//! Triangle meshes as binary little-endian PLY (welded vertices), and a
//! reader for what this and common tools write (float or double vertices,
//! triangle or polygon faces, binary little-endian or ASCII).

use crate::scene::Mesh;
use anyhow::{bail, Context, Result};
use glam::Vec3;
use std::collections::HashMap;
use std::path::Path;

pub fn write(path: &Path, m: &Mesh) -> Result<()> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\ncomment im360-gpu\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        m.vertices.len(),
        m.faces.len()
    )
    .into_bytes();
    for v in &m.vertices {
        for c in v.to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for f in &m.faces {
        out.push(3);
        for i in f {
            out.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    crate::io::write_atomic(path, &out)
}

/// A coloured point cloud (binary PLY, `x y z` float and `red green blue`
/// uchar per vertex, as MeshLab, CloudCompare and Open3D read it).
pub fn write_points(path: &Path, points: &[([f32; 3], [u8; 3])]) -> Result<()> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\ncomment im360-gpu\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    )
    .into_bytes();
    for (xyz, rgb) in points {
        for c in xyz {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(rgb);
    }
    crate::io::write_atomic(path, &out)
}

/// A header element: name, count and named properties.
type Element = (String, usize, Vec<(String, Prop)>);

struct Prop {
    ty: String,
    list: Option<(String, String)>,
}

fn scalar_size(ty: &str) -> Option<usize> {
    Some(match ty {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

fn read_scalar(b: &[u8], ty: &str) -> f64 {
    match ty {
        "char" | "int8" => b[0] as i8 as f64,
        "uchar" | "uint8" => b[0] as f64,
        "short" | "int16" => i16::from_le_bytes([b[0], b[1]]) as f64,
        "ushort" | "uint16" => u16::from_le_bytes([b[0], b[1]]) as f64,
        "int" | "int32" => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
        "uint" | "uint32" => u32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
        "float" | "float32" => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
        _ => f64::from_le_bytes(b[..8].try_into().unwrap()),
    }
}

pub fn read(path: &Path) -> Result<Mesh> {
    crate::scene::capture::check_input_file(path)?;
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let bad = |what: &str| anyhow::anyhow!("{}: not a PLY mesh this reader understands: {what}", path.display());
    let end = bytes.windows(11).position(|w| w == b"end_header\n").ok_or_else(|| bad("no end_header"))? + 11;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text"))?;
    let mut format = "";
    let mut elements: Vec<Element> = vec![];
    for line in header.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => format = f,
            ["element", name, n] => elements.push((name.to_string(), n.parse().map_err(|_| bad("element count"))?, vec![])),
            ["property", "list", ct, it, name] => elements
                .last_mut()
                .ok_or_else(|| bad("property before element"))?
                .2
                .push((name.to_string(), Prop { ty: String::new(), list: Some((ct.to_string(), it.to_string())) })),
            ["property", ty, name] => elements
                .last_mut()
                .ok_or_else(|| bad("property before element"))?
                .2
                .push((name.to_string(), Prop { ty: ty.to_string(), list: None })),
            _ => {}
        }
    }
    let mut m = Mesh::default();
    let push_face = |m: &mut Mesh, idx: &[u32]| {
        for k in 1..idx.len().saturating_sub(1) {
            m.faces.push([idx[0], idx[k], idx[k + 1]]);
        }
    };
    match format {
        "ascii" => {
            let text = std::str::from_utf8(&bytes[end..]).map_err(|_| bad("ASCII body is not text"))?;
            let mut tok = text.split_whitespace().map(|t| t.parse::<f64>());
            let mut next = || tok.next().ok_or_else(|| bad("body ends early"))?.map_err(|_| bad("number"));
            for (name, n, props) in &elements {
                for _ in 0..*n {
                    let mut vals = HashMap::new();
                    let mut idx = vec![];
                    for (pname, p) in props {
                        if p.list.is_some() {
                            let c = next()? as usize;
                            for _ in 0..c {
                                idx.push(next()? as u32);
                            }
                        } else {
                            vals.insert(pname.as_str(), next()?);
                        }
                    }
                    if name == "vertex" {
                        m.vertices.push(Vec3::new(vals["x"] as f32, vals["y"] as f32, vals["z"] as f32));
                    } else if name == "face" {
                        push_face(&mut m, &idx);
                    }
                }
            }
        }
        "binary_little_endian" => {
            let mut at = end;
            for (name, n, props) in &elements {
                for _ in 0..*n {
                    let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
                    let mut idx = vec![];
                    for (pname, p) in props {
                        if let Some((ct, it)) = &p.list {
                            let cs = scalar_size(ct).ok_or_else(|| bad("list count type"))?;
                            let is = scalar_size(it).ok_or_else(|| bad("list index type"))?;
                            let c = read_scalar(bytes.get(at..at + cs).ok_or_else(|| bad("truncated"))?, ct) as usize;
                            at += cs;
                            for _ in 0..c {
                                idx.push(read_scalar(bytes.get(at..at + is).ok_or_else(|| bad("truncated"))?, it) as u32);
                                at += is;
                            }
                        } else {
                            let s = scalar_size(&p.ty).ok_or_else(|| bad("property type"))?;
                            let v = read_scalar(bytes.get(at..at + s).ok_or_else(|| bad("truncated"))?, &p.ty);
                            at += s;
                            match pname.as_str() {
                                "x" => x = v,
                                "y" => y = v,
                                "z" => z = v,
                                _ => {}
                            }
                        }
                    }
                    if name == "vertex" {
                        m.vertices.push(Vec3::new(x as f32, y as f32, z as f32));
                    } else if name == "face" {
                        push_face(&mut m, &idx);
                    }
                }
            }
        }
        other => bail!("{}: PLY format {other:?} is not supported (binary_little_endian or ascii)", path.display()),
    }
    if m.faces.iter().flatten().any(|&i| i as usize >= m.vertices.len()) {
        bail!("{}: a face refers to a vertex that does not exist", path.display());
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_read_round_trip_welds_vertices() {
        let a = Vec3::ZERO;
        let b = Vec3::X;
        let c = Vec3::Y;
        let d = Vec3::new(1.0, 1.0, 0.5);
        let m = Mesh::from_triangles([[a, b, c], [b, d, c]]);
        assert_eq!((m.vertices.len(), m.faces.len()), (4, 2));
        let p = std::env::temp_dir().join(format!("im360-ply-{}.ply", std::process::id()));
        write(&p, &m).unwrap();
        let r = read(&p).unwrap();
        assert_eq!(r.faces, m.faces);
        assert_eq!(r.vertices, m.vertices);
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n").unwrap();
        let q = read(&p).unwrap();
        assert_eq!(q.faces.len(), 2, "a quad becomes two triangles");
        assert!((q.area() - 1.0).abs() < 1e-6);
        std::fs::remove_file(p).unwrap();
    }
}
