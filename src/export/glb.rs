//! Binary glTF 2.0 (`.glb`) of a textured mesh: positions, texture
//! coordinates and indices, one material whose `baseColorTexture` is the
//! atlas as an embedded PNG, and optional `extras` on the material (where
//! the texture stage keeps what glTF has no slot for). Written with the
//! `gltf` crate's JSON types and GLB container; the Khronos validator
//! (`tools/validate_gltf.mjs`) accepts it with no errors.
//!
//! A vertex that lies on a chart border has a uv per chart, so vertices are
//! split by (vertex, uv): glTF has one uv per vertex.

use crate::scene::Mesh;
use anyhow::{bail, Context, Result};
use gltf::json::{self, validation::Checked::Valid, validation::USize64};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Pads `bin` with zeros to a multiple of four bytes, as every buffer
/// view's offset must be for f32 and u32 data.
fn align4(bin: &mut Vec<u8>) {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
}

fn view(
    root: &mut json::Root,
    buffer: json::Index<json::Buffer>,
    offset: usize,
    len: usize,
    target: Option<json::buffer::Target>,
) -> json::Index<json::buffer::View> {
    root.push(json::buffer::View {
        buffer,
        byte_length: USize64(len as u64),
        byte_offset: Some(USize64(offset as u64)),
        byte_stride: None,
        name: None,
        target: target.map(Valid),
        extensions: None,
        extras: None,
    })
}

fn accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    bounds: Option<(json::Value, json::Value)>,
) -> json::Index<json::Accessor> {
    let (min, max) = bounds.map_or((None, None), |(a, b)| (Some(a), Some(b)));
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: Some(USize64(0)),
        count: USize64(count as u64),
        component_type: Valid(json::accessor::GenericComponentType(component)),
        extensions: None,
        extras: None,
        type_: Valid(type_),
        min,
        max,
        name: None,
        normalized: false,
        sparse: None,
    })
}

/// The GLB bytes of `mesh` with `face_uv` (six per face, v down as glTF's)
/// and the atlas `png`.
pub fn encode(mesh: &Mesh, face_uv: &[f32], png: &[u8], extras: Option<&serde_json::Value>) -> Result<Vec<u8>> {
    if face_uv.len() != 6 * mesh.faces.len() {
        bail!("glb: {} uv values for {} faces", face_uv.len(), mesh.faces.len());
    }
    if mesh.faces.is_empty() {
        bail!("glb: the mesh has no faces");
    }
    // Split vertices by (vertex, uv).
    let mut index: HashMap<(u32, u32, u32), u32> = HashMap::new();
    let (mut positions, mut uvs, mut indices) = (Vec::new(), Vec::new(), Vec::with_capacity(3 * mesh.faces.len()));
    for (f, face) in mesh.faces.iter().enumerate() {
        for (k, &v) in face.iter().enumerate() {
            let uv = [face_uv[6 * f + 2 * k], face_uv[6 * f + 2 * k + 1]];
            let id = *index.entry((v, uv[0].to_bits(), uv[1].to_bits())).or_insert_with(|| {
                positions.push(mesh.vertices[v as usize]);
                uvs.push(uv);
                positions.len() as u32 - 1
            });
            indices.push(id);
        }
    }
    let (lo, hi) =
        positions.iter().fold((glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)), |(a, b), p| (a.min(*p), b.max(*p)));
    if !(lo.is_finite() && hi.is_finite()) {
        bail!("glb: the mesh has a vertex that is not finite");
    }
    let mut bin: Vec<u8> = Vec::new();
    let pos_off = bin.len();
    positions.iter().for_each(|p| bin.extend_from_slice(bytemuck::cast_slice(&p.to_array())));
    let uv_off = bin.len();
    uvs.iter().for_each(|t| bin.extend_from_slice(bytemuck::cast_slice(t)));
    let idx_off = bin.len();
    bin.extend_from_slice(bytemuck::cast_slice(&indices));
    let img_off = bin.len();
    bin.extend_from_slice(png);
    let img_len = bin.len() - img_off;
    align4(&mut bin);

    let mut root = json::Root::default();
    root.asset.generator = Some(format!("im360-gpu {}", env!("CARGO_PKG_VERSION")));
    let buffer = root.push(json::Buffer { byte_length: USize64(bin.len() as u64), name: None, uri: None, extensions: None, extras: None });
    use json::accessor::{ComponentType as C, Type as T};
    use json::buffer::Target;
    let pv = view(&mut root, buffer, pos_off, uv_off - pos_off, Some(Target::ArrayBuffer));
    let uvv = view(&mut root, buffer, uv_off, idx_off - uv_off, Some(Target::ArrayBuffer));
    let iv = view(&mut root, buffer, idx_off, img_off - idx_off, Some(Target::ElementArrayBuffer));
    let imv = view(&mut root, buffer, img_off, img_len, None);
    let bounds = (json::Value::from(lo.to_array().to_vec()), json::Value::from(hi.to_array().to_vec()));
    let pos = accessor(&mut root, pv, positions.len(), C::F32, T::Vec3, Some(bounds));
    let tex = accessor(&mut root, uvv, uvs.len(), C::F32, T::Vec2, None);
    let idx = accessor(&mut root, iv, indices.len(), C::U32, T::Scalar, None);
    let image = root.push(json::Image {
        buffer_view: Some(imv),
        mime_type: Some(json::image::MimeType("image/png".into())),
        name: Some("atlas".into()),
        uri: None,
        extensions: None,
        extras: None,
    });
    let sampler = root.push(json::texture::Sampler {
        mag_filter: Some(Valid(json::texture::MagFilter::Linear)),
        min_filter: Some(Valid(json::texture::MinFilter::LinearMipmapLinear)),
        wrap_s: Valid(json::texture::WrappingMode::ClampToEdge),
        wrap_t: Valid(json::texture::WrappingMode::ClampToEdge),
        ..Default::default()
    });
    let texture = root.push(json::Texture { name: None, sampler: Some(sampler), source: image, extensions: None, extras: None });
    let extras = extras.map(serde_json::value::to_raw_value).transpose().context("glb: extras")?;
    let material = root.push(json::Material {
        name: Some("atlas".into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_texture: Some(json::texture::Info { index: texture, tex_coord: 0, extensions: None, extras: None }),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(1.0),
            ..Default::default()
        },
        extras,
        ..Default::default()
    });
    let primitive = json::mesh::Primitive {
        attributes: BTreeMap::from([(Valid(json::mesh::Semantic::Positions), pos), (Valid(json::mesh::Semantic::TexCoords(0)), tex)]),
        extensions: None,
        extras: None,
        indices: Some(idx),
        material: Some(material),
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    };
    let gmesh =
        root.push(json::Mesh { extensions: None, extras: None, name: Some("mesh".into()), primitives: vec![primitive], weights: None });
    let node = root.push(json::Node { mesh: Some(gmesh), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: None, name: None, nodes: vec![node] });
    root.scene = Some(scene);
    let json = json::serialize::to_vec(&root).context("glb: JSON")?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: json.into(),
        bin: Some(bin.into()),
    };
    glb.to_vec().context("glb: container")
}

/// Writes `encode`'s bytes to `path`, atomically.
pub fn write(path: &Path, mesh: &Mesh, face_uv: &[f32], png: &[u8], extras: Option<&serde_json::Value>) -> Result<()> {
    crate::io::write_atomic(path, &encode(mesh, face_uv, png, extras)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn glb_reads_back_with_split_vertices_and_its_texture() {
        // Two faces sharing an edge, in different charts: the shared
        // vertices are split.
        let mesh = Mesh { vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::ONE], faces: vec![[0, 1, 2], [1, 3, 2]] };
        let uv = [0.1, 0.1, 0.4, 0.1, 0.1, 0.4, 0.6, 0.6, 0.9, 0.9, 0.6, 0.9];
        let mut png = Vec::new();
        image::RgbaImage::from_pixel(4, 4, image::Rgba([200, 100, 50, 255]))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let bytes = encode(&mesh, &uv, &png, Some(&serde_json::json!({"im360": {"specular": "none"}}))).unwrap();
        assert_eq!(&bytes[..4], b"glTF");
        assert!(bytes.len().is_multiple_of(4));
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let prim = g.meshes().next().unwrap().primitives().next().unwrap();
        assert_eq!(prim.get(&gltf::Semantic::Positions).unwrap().count(), 6);
        assert_eq!(prim.indices().unwrap().count(), 6);
        let tex = prim.material().pbr_metallic_roughness().base_color_texture().unwrap();
        match tex.texture().source().source() {
            gltf::image::Source::View { view, mime_type } => {
                assert_eq!(mime_type, "image/png");
                let bin = g.blob.as_ref().unwrap();
                let data = &bin[view.offset()..view.offset() + view.length()];
                assert_eq!(data, &png[..]);
            }
            _ => panic!("the atlas is not embedded"),
        }
        assert!(prim.material().extras().as_ref().unwrap().get().contains("specular"));
        assert!(encode(&mesh, &uv[..6], &png, None).is_err());
    }
}
