//! The textured model on disk, as the texture stage writes it and `render`
//! reads it back, in `OUT/texture/`:
//! * `mesh.glb`: the mesh with the diffuse atlas embedded as `baseColor`
//!   (what viewers show), its extras naming the sidecar below;
//! * `mesh.obj` + `mesh.mtl` + `atlas.png`: the same for OBJ readers, and
//!   the mesh with its uvs that `load` reads;
//! * `diffuse.exr`: K_d in f32 (the PNG is clamped and 8-bit);
//! * `specular.exr`: K_s, and `appearance.json`: the specular network's
//!   shape and weights, and how the colour is formed from them.

use super::optimise::Appearance;
use super::sample::Texture;
use crate::export::{exr, glb, obj};
use crate::io::write_atomic;
use crate::nn::mlp::{Activation, MlpConfig};
use crate::raster::{PixelFormat, Raster};
use crate::scene::Mesh;
use anyhow::{bail, Context, Result};
use std::path::Path;

fn texels(t: &Texture) -> Vec<[f32; 3]> {
    t.data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// `appearance.json`: the files of the model and how to evaluate it.
#[derive(serde::Serialize)]
struct AppearanceFile<'a> {
    stage: &'a str,
    mesh: &'a str,
    diffuse: &'a str,
    colour: &'a str,
    mip_levels: u32,
    lookup: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    specular: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    network: Option<NetworkFile<'a>>,
}

#[derive(serde::Serialize)]
struct NetworkFile<'a> {
    dims: &'a [usize],
    activation: &'a str,
    layout: &'a str,
    inputs: &'a str,
    weights: &'a [f32],
}

/// Write `model` of `mesh` (with `face_uv`) into `dir`; `stage` names what
/// made it, `extras` goes into the GLB's `extras.im360` with it.
pub fn save(dir: &Path, mesh: &Mesh, face_uv: &[f32], model: &Appearance, stage: &str, mut extras: serde_json::Value) -> Result<()> {
    let d = &model.diffuse;
    let mut atlas = Raster::new(d.width, d.height, PixelFormat::Rgba8);
    for (i, w) in atlas.words.iter_mut().enumerate() {
        let t = &d.data[3 * i..3 * i + 3];
        *w = crate::raster::pack_rgba8([t[0], t[1], t[2], 1.0]);
    }
    let mut png = Vec::new();
    atlas.to_rgba8().write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).context("atlas: cannot encode PNG")?;
    write_atomic(&dir.join("atlas.png"), &png)?;
    obj::write(dir, "mesh", mesh, face_uv, "atlas.png")?;
    exr::write_vectors(&dir.join("diffuse.exr"), d.width, d.height, &texels(d))?;
    let lookup = if model.mip_levels > 1 {
        "trilinear across mip_levels levels (each the 2x2 mean of the last, sizes rounded up), at the level log2 of the texels one pixel covers (src/texture/lod.rs)"
    } else {
        "bilinear, texel centres at (i + 0.5) / size, clamped to the edge"
    };
    let mut appearance = AppearanceFile {
        stage,
        mesh: "mesh.obj",
        diffuse: "diffuse.exr",
        colour: "diffuse(uv) + network(specular(uv), v), v the unit world-space direction from the camera centre to the surface",
        mip_levels: model.mip_levels,
        lookup,
        specular: None,
        network: None,
    };
    match &model.specular {
        Some((ks, cfg, w)) => {
            exr::write_vectors(&dir.join("specular.exr"), ks.width, ks.height, &texels(ks))?;
            appearance.specular = Some("specular.exr");
            appearance.network = Some(NetworkFile {
                dims: &cfg.dims,
                activation: "relu",
                layout: "per layer: W row-major [out][in], then b; the last layer linear",
                inputs: "specular(uv) (3), then v (3)",
                weights: w,
            });
        }
        None => {
            // A specular model left by an earlier run must not be rendered with this one.
            let _ = std::fs::remove_file(dir.join("specular.exr"));
        }
    }
    write_atomic(&dir.join("appearance.json"), serde_json::to_string_pretty(&appearance)?.as_bytes())?;
    if let Some(o) = extras.as_object_mut() {
        o.insert("stage".into(), stage.into());
        o.insert("appearance".into(), "appearance.json".into());
    }
    let extras = serde_json::Value::Object([("im360".to_string(), extras)].into_iter().collect());
    glb::write(&dir.join("mesh.glb"), mesh, face_uv, &png, Some(&extras))
}

/// Read back what `save` wrote: the mesh, its uvs and the appearance.
pub fn load(dir: &Path) -> Result<(Mesh, Vec<f32>, Appearance)> {
    let ap = dir.join("appearance.json");
    let text = std::fs::read_to_string(&ap)
        .with_context(|| format!("{}: no textured model here (run `im360-gpu texture` first)", ap.display()))?;
    let j: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", ap.display()))?;
    let file = |key: &str| j[key].as_str().map(|f| dir.join(f));
    let mesh_path = file("mesh").ok_or_else(|| anyhow::anyhow!("{}: no \"mesh\"", ap.display()))?;
    let (mesh, face_uv) = obj::read(&mesh_path)?;
    let read_tex = |path: &Path| -> Result<Texture> {
        let (width, height, v) = exr::read_vectors(path)?;
        Ok(Texture { width, height, channels: 3, data: v.into_iter().flatten().collect() })
    };
    let diffuse = read_tex(&file("diffuse").ok_or_else(|| anyhow::anyhow!("{}: no \"diffuse\"", ap.display()))?)?;
    let specular = match file("specular") {
        None => None,
        Some(path) => {
            let ks = read_tex(&path)?;
            if (ks.width, ks.height) != (diffuse.width, diffuse.height) {
                bail!(
                    "{}: {}x{} specular texels against {}x{} diffuse",
                    path.display(),
                    ks.width,
                    ks.height,
                    diffuse.width,
                    diffuse.height
                );
            }
            let net = &j["network"];
            let dims: Vec<usize> =
                serde_json::from_value(net["dims"].clone()).with_context(|| format!("{}: network dims", ap.display()))?;
            let weights: Vec<f32> =
                serde_json::from_value(net["weights"].clone()).with_context(|| format!("{}: network weights", ap.display()))?;
            let cfg = MlpConfig { dims, activation: Activation::Relu };
            cfg.check().with_context(|| format!("{}: the network", ap.display()))?;
            if cfg.input_dim() != super::specular::INPUTS || cfg.output_dim() != 3 || weights.len() != cfg.param_count() {
                bail!("{}: a network of {:?} with {} weights is not (K_s, v) -> RGB", ap.display(), cfg.dims, weights.len());
            }
            Some((ks, cfg, weights))
        }
    };
    if face_uv.len() != 6 * mesh.faces.len() {
        bail!("{}: {} uvs for {} faces", mesh_path.display(), face_uv.len(), mesh.faces.len());
    }
    let mip_levels = match j.get("mip_levels") {
        None => 1,
        Some(v) => v
            .as_u64()
            .filter(|&n| n >= 1)
            .ok_or_else(|| anyhow::anyhow!("{}: \"mip_levels\" must be a whole number of at least 1, got {v}", ap.display()))?
            as u32,
    };
    Ok((mesh, face_uv, Appearance { diffuse, specular, mip_levels }))
}
