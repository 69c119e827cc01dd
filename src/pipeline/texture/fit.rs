//! The models fitted from the initial texture: the optimisation's (with
//! the ablation, the diffuse-only one too), after the initial one itself.

use super::Options;
use crate::gpu::GpuContext;
use crate::pipeline::Context;
use crate::scene::camera::Pose;
use crate::scene::Mesh;
use crate::texture::bake::BakeView;
use crate::texture::mesh_refine::{MeshMotion, MeshRefine};
use crate::texture::mip::MipChain;
use crate::texture::optimise::{optimise_posed, Appearance, LodHistogram, OptimiseOptions, PoseRefine, Refine, ViewMemory};
use crate::texture::raster::GpuMesh;
use crate::texture::sample::Texture;
use anyhow::Result;
use serde::Serialize;
use std::time::Instant;

/// The textured mesh on the GPU, as every render takes it.
pub(super) struct Scene<'a> {
    pub mesh: &'a GpuMesh,
    pub face_uv: &'a [f32],
    pub footprints: &'a [[f32; 4]],
}

pub(super) struct Fitted {
    pub name: &'static str,
    pub appearance: Appearance,
    pub optimisation: Option<Optimisation>,
    /// The panoramas' poses as the optimisation refined them, in the
    /// views' order (`None`: as given).
    pub poses: Option<Vec<Pose>>,
    /// The mesh as it refined it (`None`: as given).
    pub mesh: Option<(Mesh, MeshMotion)>,
}

impl Fitted {
    /// The model's own mesh on the GPU where it refined it, else `s`'s.
    pub fn gpu_mesh<'a>(&self, g: &GpuContext, s: &'a Scene, own: &'a mut Option<GpuMesh>) -> Result<&'a GpuMesh> {
        match &self.mesh {
            Some((m, _)) => Ok(own.insert(GpuMesh::upload(g, &crate::texture::raster::mesh_bvh(m)?)?)),
            None => Ok(s.mesh),
        }
    }
}

/// One optimisation as it ran.
#[derive(Clone, Debug, Serialize)]
pub struct Optimisation {
    pub iterations: usize,
    pub batch: usize,
    pub view_size: u32,
    pub training_views: &'static str,
    pub lr: f32,
    pub lr_final: f32,
    pub mlp_lr: f32,
    pub l1_weight: f32,
    pub ssim_weight: f32,
    pub seed: u64,
    pub mip_levels: u32,
    /// How the poses were refined with the texture, where they were.
    pub pose_refinement: Option<PoseRefine>,
    /// How the mesh was refined with the texture, where it was.
    pub mesh_refinement: Option<MeshRefine>,
    pub training_pixels_per_lod: LodHistogram,
    pub view_memory: ViewMemory,
    /// (iteration, loss) along the way.
    pub loss: Vec<(usize, f64)>,
    pub seconds: f64,
    pub iterations_per_second: f64,
}

/// The initial texture, then what the optimisation makes of it, with the
/// poses or the mesh refined as it fits where `refine` says so.
pub(super) fn all(
    ctx: &Context,
    s: &Scene,
    init: &Texture,
    views: &[BakeView],
    oo: &OptimiseOptions,
    o: &Options,
    refine: Refine,
) -> Result<Vec<Fitted>> {
    let mip_levels = MipChain::new(init.width, init.height, 3, oo.mip_levels).levels;
    let mut models = vec![Fitted {
        name: "texrecon",
        appearance: Appearance { diffuse: init.clone(), specular: None, mip_levels },
        optimisation: None,
        poses: None,
        mesh: None,
    }];
    let mut runs = Vec::new();
    if o.iterations > 0 {
        if o.ablation {
            runs.push(("diffuse", OptimiseOptions { specular: false, ..oo.clone() }));
        }
        runs.push((if o.diffuse_only { "diffuse" } else { "diffuse_specular" }, oo.clone()));
    }
    for (name, run) in runs {
        let t0 = Instant::now();
        let bar = ctx.bar(run.iterations, "optimising {prefix} {bar:30} {pos}/{len} loss {msg} [{elapsed_precise}<{eta_precise}]");
        bar.set_prefix(name);
        let fit = optimise_posed(ctx.gpu()?, s.mesh, s.face_uv, s.footprints, init, views, &run, refine, |t, l| {
            bar.set_position(t as u64);
            bar.set_message(format!("{l:.4}"));
        })?;
        bar.finish_and_clear();
        let seconds = t0.elapsed().as_secs_f64();
        let optimisation = Optimisation {
            iterations: run.iterations,
            batch: run.batch,
            view_size: run.size,
            training_views: if run.erp_views { "panorama bands" } else { "cube faces" },
            lr: run.lr,
            lr_final: run.lr_final,
            mlp_lr: run.mlp_lr,
            l1_weight: run.weights.l1,
            ssim_weight: run.weights.ssim,
            seed: run.seed,
            mip_levels,
            pose_refinement: refine.poses.map(|(_, p)| p),
            mesh_refinement: refine.mesh.map(|(_, p)| p),
            training_pixels_per_lod: fit.lod_histogram,
            view_memory: fit.view_memory,
            loss: fit.history,
            seconds,
            iterations_per_second: run.iterations as f64 / seconds,
        };
        models.push(Fitted { name, appearance: fit.appearance, optimisation: Some(optimisation), poses: fit.poses, mesh: fit.mesh });
    }
    Ok(models)
}
