//! The TexRecon-style initial texture, end to end: the atlas, each view's
//! fragments and data term, the view per face by BP, the bake, and the
//! dilation of the gutters. Also `render`, the textured mesh seen from a
//! pose (raster_mesh then texture_sample), which the evaluation and the
//! optimisation share.

use super::atlas::{self, Atlas, AtlasOptions};
use super::bake::{BakeView, GpuBaker};
use super::level::{self, LevelOptions, LevelReport};
use super::raster::{GpuMesh, Lens};
use super::sample::{self, Texture};
use super::{score, select};
use crate::gpu::GpuContext;
use crate::raster::{pack_rgba8, PixelFormat, Raster};
use crate::scene::Mesh;
use anyhow::Result;

#[derive(Clone, Copy, Debug)]
pub struct InitOptions {
    pub atlas: AtlasOptions,
    /// Potts weight between adjacent faces of different views, against data
    /// costs in [0, 1].
    pub lambda: f32,
    pub bp_iterations: usize,
    /// Next-best views tried for texels the chosen view cannot see.
    pub fallbacks: usize,
    /// Global seam levelling; `None` (the default) leaves the views'
    /// colours as they are. On the synthetic captures, whose exposure is
    /// the same in every view, it lowered held-out PSNR (35.2 to 30.8 dB on
    /// the ground-truth mesh, 22.57 to 22.55 on ours), as it spreads
    /// specular and misregistration gaps over whole faces.
    pub level: Option<LevelOptions>,
}

impl Default for InitOptions {
    fn default() -> Self {
        Self { atlas: AtlasOptions::default(), lambda: 1.0, bp_iterations: 10, fallbacks: 2, level: None }
    }
}

pub struct Initial {
    pub atlas: Atlas,
    /// The view each face was given (`NO_VIEW`: none saw it or its
    /// neighbours).
    pub labels: Vec<u32>,
    /// RGB per texel, gutters dilated.
    pub texture: Texture,
    /// Texels a view wrote (before dilation).
    pub baked: Vec<bool>,
    pub energy: f64,
    pub level: Option<LevelReport>,
}

/// The initial texture of `mesh` from `views`; `progress` hears each view
/// as its data term is done, and then each view as it is baked.
pub fn texrecon(
    ctx: &GpuContext,
    mesh: &Mesh,
    views: &[BakeView],
    o: &InitOptions,
    mut progress: impl FnMut(&str, usize),
) -> Result<Initial> {
    let atlas = atlas::build(mesh, &o.atlas)?;
    let bvh = super::raster::mesh_bvh(mesh)?;
    let gpu = GpuMesh::upload(ctx, &bvh)?;
    let mut scores = Vec::with_capacity(views.len());
    for (k, v) in views.iter().enumerate() {
        scores.push(score::view_scores(ctx, &gpu, &v.pose, v.image, v.masked, mesh.faces.len(), ctx.max_binding_size())?);
        progress("scoring", k + 1);
    }
    let cands = select::candidates(&scores, mesh.faces.len());
    let adj = atlas::adjacency(mesh);
    let mut labels = select::select(&cands, &adj, o.lambda, o.bp_iterations);
    let energy = select::energy(&cands, &adj, &labels, o.lambda);
    select::fill_unseen(&mut labels, &adj, 8);
    let frags = atlas.texel_fragments();
    let baker = GpuBaker::new(ctx, mesh, &bvh, &frags)?;
    let passes = select::fallback_passes(&cands, &labels, o.fallbacks);
    let rgba = baker.bake(ctx, &passes, views)?;
    progress("baking", views.len());
    let mut texture = Texture::new(atlas.width, atlas.height, 3);
    let mut baked = vec![false; rgba.len()];
    for (i, t) in rgba.iter().enumerate() {
        // Premultiplied by the mask's coverage where masked; a texel the
        // mask hid wholly stays empty and is filled by dilation.
        if t[3] > 0.0 && frags[i].hit() {
            texture.data[3 * i..3 * i + 3].copy_from_slice(&[t[0], t[1], t[2]]);
            baked[i] = true;
        }
    }
    let level = match &o.level {
        Some(lo) => Some(level::level(mesh, &bvh, &labels, views, &frags, &mut texture, lo)?),
        None => None,
    };
    progress("levelling", views.len());
    let mut covered = baked.clone();
    atlas::dilate(&mut texture, &mut covered, o.atlas.gutter + 1)?;
    Ok(Initial { atlas, labels, texture, baked, energy, level })
}

/// The textured mesh from `pose` as an RGBA8 image (alpha 0 where no face
/// is seen).
pub fn render(
    ctx: &GpuContext,
    gpu: &GpuMesh,
    face_uv: &[f32],
    texture: &Texture,
    pose: &crate::scene::camera::Pose,
    lens: &Lens,
) -> Result<Raster> {
    let view = gpu.rasterize(ctx, pose, lens)?;
    let rgb = sample::gpu_forward(ctx, &view.frags, face_uv, texture, texture.channels)?;
    let c = texture.channels as usize;
    let mut out = Raster::new(view.width, view.height, PixelFormat::Rgba8);
    for (i, w) in out.words.iter_mut().enumerate() {
        let a = if view.frags[i].hit() { 1.0 } else { 0.0 };
        *w = pack_rgba8([rgb[c * i], rgb[c * i + 1.min(c - 1)], rgb[c * i + 2.min(c - 1)], a]);
    }
    Ok(out)
}
