//! The texture stage: the TexRecon-style initial texture of the mesh from
//! the posed panoramas, then the optimisation of the diffuse texture, the
//! specular features and their network on the panoramas' views. Writes
//! `texture/mesh.glb` (the diffuse atlas embedded as `baseColor`),
//! `texture/mesh.obj` + `mesh.mtl` + `atlas.png`, the appearance model for
//! rendering (`appearance.json`, `diffuse.exr`, `specular.exr`), renders,
//! and `texture/report.json`. When the capture has held-out views with
//! ground-truth poses (gt.json's `test`), it renders them and scores PSNR
//! and SSIM: with ground-truth poses as they are, with SfM poses carried
//! into the model's frame by the training cameras' similarity.

mod fit;
mod held_out;

use super::fingerprint::{self, Fingerprint};
use super::posed::{Posed, Poses};
use super::Context;
use crate::geometry::simplify::simplify;
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::scene::capture::Capture;
use crate::scene::Mesh;
use crate::texture::atlas::AtlasOptions;
use crate::texture::bake::{BakeView, NO_VIEW};
use crate::texture::init::{self, InitOptions};
use crate::texture::level::{LevelOptions, LevelReport};
use crate::texture::mesh_refine::MeshRefine;
use crate::texture::model;
use crate::texture::optimise::{OptimiseOptions, PoseRefine, Refine};
use crate::texture::photo::LossWeights;
use crate::texture::raster::{self, GpuMesh};
use crate::timing::Table;
use anyhow::{bail, Context as _, Result};
use fit::{Fitted, Optimisation};
use held_out::{HeldOut, ViewScore};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// The mesh to texture instead of OUT/geometry/mesh.ply (such as a
    /// synthetic capture's mesh_gt.ply, with --gt)
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Most faces to texture: a larger mesh is simplified first (quadric
    /// edge collapses; OUT/geometry/mesh.ply stays as it is), and never past
    /// what the GPU's bindings hold (24 bytes of uvs a face)
    #[arg(long, default_value_t = 1_000_000)]
    pub max_faces: usize,
    /// The atlas's largest side, texels
    #[arg(long, default_value_t = 2048)]
    pub atlas_size: u32,
    /// Empty texels around each chart
    #[arg(long, default_value_t = 2)]
    pub gutter: u32,
    /// Texel size in scene units (default: the smallest that fits the atlas)
    #[arg(long)]
    pub texel: Option<f32>,
    /// Potts weight of the view selection (data costs lie in [0, 1]; 1 is
    /// TexRecon's)
    #[arg(long, default_value_t = 1.0)]
    pub lambda: f32,
    /// Belief-propagation rounds of the view selection
    #[arg(long, default_value_t = 10)]
    pub bp_iterations: usize,
    /// Next-best views tried for texels the chosen view cannot see
    #[arg(long, default_value_t = 2)]
    pub fallbacks: usize,
    /// Global seam levelling (TexRecon's colour adjustment between views),
    /// for captures whose exposure changes between panoramas
    #[arg(long)]
    pub level: bool,
    /// Weight of the levelling's smoothness within a patch, against its seam terms
    #[arg(long, default_value_t = 10.0)]
    pub level_smooth: f64,
    /// Texture optimisation iterations after the initialisation, each one
    /// Adam step on `--batch` training views (0: keep the initial texture)
    #[arg(long, default_value_t = 7000)]
    pub iterations: usize,
    /// Training views (cube faces) per iteration, their gradients summed
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Train on the panoramas themselves, in bands of rows of about
    /// --view-size squared pixels, instead of on cube faces resampled from
    /// them (the resampling blurs the targets)
    #[arg(long)]
    pub erp_views: bool,
    /// Side of the square training views (the panoramas' cube faces),
    /// pixels [default: a quarter of the panoramas' width, at most 512
    /// (IM360's): the faces' own resolution]
    #[arg(long)]
    pub view_size: Option<u32>,
    /// Adam's step for the textures; it decays exponentially to
    /// lr * lr-final by the last iteration
    #[arg(long, default_value_t = 5e-3)]
    pub lr: f32,
    #[arg(long, default_value_t = 0.1)]
    pub lr_final: f32,
    /// Adam's step for the specular network
    #[arg(long, default_value_t = 5e-3)]
    pub mlp_lr: f32,
    /// Fit the diffuse texture alone: no specular features or network
    #[arg(long)]
    pub diffuse_only: bool,
    /// Also fit the diffuse-only model and score all three on the held-out
    /// views: IM360's ablation (initial, diffuse-only, diffuse + specular)
    #[arg(long, conflicts_with = "diffuse_only")]
    pub ablation: bool,
    /// Refine the SfM poses as the texture fits: each panorama turns and
    /// shifts to where its pixels agree with the texture, by Gauss-Newton
    /// steps on the photometric loss's pose gradient (the mesh holds the
    /// frame); the refined poses go to texture/poses
    #[arg(long)]
    pub align_poses: bool,
    /// Refine the mesh as the texture fits: each vertex moves along its
    /// normal to where the views' colours agree, against a smoothness
    /// term on the motion; the refined mesh goes to texture/mesh_refined.ply
    /// and into mesh.glb. Experimental, off by default (docs/texture.md)
    #[arg(long)]
    pub refine_mesh: bool,
    /// The mesh refinement's Adam step, mean edge lengths
    #[arg(long, default_value_t = MeshRefine::default().lr)]
    pub mesh_lr: f32,
    /// The mesh refinement's smoothness weight against the photometric gradient
    #[arg(long, default_value_t = MeshRefine::default().smooth)]
    pub mesh_smooth: f32,
    /// Iterations between the mesh refinement's steps
    #[arg(long, default_value_t = MeshRefine::default().every)]
    pub mesh_every: usize,
    /// Weights of the loss's L1 and 1 - SSIM terms
    #[arg(long, default_value_t = 0.8)]
    pub l1_weight: f32,
    #[arg(long, default_value_t = 0.2)]
    pub ssim_weight: f32,
    /// Seed of the network's initial weights and the order of the views
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Mip levels of the textures: 1 looks them up bilinearly, more
    /// trilinearly at each pixel's level of detail, in training and in
    /// every render (the initial texture's scores included)
    #[arg(long, default_value_t = crate::texture::optimise::DEFAULT_MIP_LEVELS)]
    pub mip_levels: u32,
    /// GPU memory for the training views' fragments and targets, MB: past
    /// it, views are dropped and rasterised again when their turn comes
    /// (the same result, more time), so that a large building fits
    #[arg(long, default_value_t = crate::texture::optimise::DEFAULT_VIEW_BUDGET >> 20)]
    pub view_budget_mb: u64,
    /// Rays per pixel along each side of the held-out renders, box-filtered
    /// (the synthetic captures' own `supersample`; 1: one ray per pixel)
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
}

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    fn mesh_refine(&self) -> MeshRefine {
        MeshRefine { lr: self.mesh_lr, smooth: self.mesh_smooth, every: self.mesh_every, ..Default::default() }
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.lambda >= 0.0 && self.lambda.is_finite()) {
            bail!("--lambda must be zero or positive, got {}", self.lambda);
        }
        if !(1..=4).contains(&self.supersample) {
            bail!("--supersample {}: give 1 to 4 rays per pixel along each side", self.supersample);
        }
        if !(self.level_smooth > 0.0 && self.level_smooth.is_finite()) {
            bail!("--level-smooth must be positive, got {}", self.level_smooth);
        }
        self.optimise(2048).check()?;
        if self.refine_mesh {
            self.mesh_refine().check().context("--mesh-lr, --mesh-smooth, --mesh-every")?;
        }
        if self.ablation && self.diffuse_only {
            bail!("--ablation with --diffuse-only: the ablation fits the diffuse-only model and the full one; give one of them");
        }
        if self.max_faces == 0 {
            bail!("--max-faces must be at least 1");
        }
        self.check_sizes()
    }

    /// Sizes within what the atlas packer and the GPU's indices take, before any work.
    fn check_sizes(&self) -> Result<()> {
        use super::options::in_range;
        in_range("--atlas-size", self.atlas_size, 8..=16384, "texels along the atlas's side")?;
        in_range("--gutter", self.gutter, 0..=(self.atlas_size / 8).min(64), "texels (at most an eighth of --atlas-size, and 64)")?;
        if let Some(v) = self.view_size {
            in_range("--view-size", v, 16..=4096, "pixels")?;
        }
        if let Some(t) = self.texel {
            if !(t.is_finite() && t >= 1e-6) {
                bail!("--texel {t}: give a texel size of at least 1e-6 scene units");
            }
        }
        in_range("--mip-levels", self.mip_levels, 1..=16, "levels")?;
        in_range("--batch", self.batch, 0..=4096, "views per step")?;
        // The atlas's texels, its optimiser state and its mips, as f32 features.
        let texels = self.atlas_size as u64 * self.atlas_size as u64;
        crate::memory::check_host(&format!("--atlas-size {}", self.atlas_size), Some(texels * 96), "give a smaller atlas")
    }

    /// The optimisation's options for panoramas of `width`.
    fn optimise(&self, width: u32) -> OptimiseOptions {
        OptimiseOptions {
            iterations: self.iterations,
            batch: self.batch,
            erp_views: self.erp_views,
            size: self.view_size.unwrap_or((width / 4).clamp(16, 512)),
            lr: self.lr,
            lr_final: self.lr_final,
            mlp_lr: self.mlp_lr,
            specular: !self.diffuse_only,
            weights: LossWeights { l1: self.l1_weight, ssim: self.ssim_weight },
            seed: self.seed,
            mip_levels: self.mip_levels,
            view_budget: self.view_budget_mb.saturating_mul(1 << 20),
            ..Default::default()
        }
    }

    fn init(&self) -> InitOptions {
        InitOptions {
            atlas: AtlasOptions { max_size: self.atlas_size, gutter: self.gutter, texel: self.texel },
            lambda: self.lambda,
            bp_iterations: self.bp_iterations,
            fallbacks: self.fallbacks,
            level: self.level.then_some(LevelOptions { smooth_weight: self.level_smooth, ..Default::default() }),
        }
    }
}

/// Where the texture's refined poses go, under the output folder.
pub const POSES_DIR: &str = "texture/poses";
/// The mesh as the texture refined it (`--refine-mesh`), in `texture/`.
pub const REFINED_MESH: &str = "mesh_refined.ply";

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub mesh: String,
    pub poses: Poses,
    pub faces: usize,
    /// When the mesh had more faces than `--max-faces` (or the GPU holds).
    pub simplified: Option<Simplification>,
    pub charts: usize,
    pub atlas: [u32; 2],
    pub texel: f32,
    pub faces_without_view: usize,
    pub faces_per_view: Vec<usize>,
    pub selection_energy: f64,
    pub seam_levelling: Option<LevelReport>,
    pub baked_texels: usize,
    /// The model written: `texrecon`, `diffuse` or `diffuse_specular`.
    pub model: String,
    /// Every model fitted, by name, with its held-out scores.
    pub stages: BTreeMap<String, ModelReport>,
    pub test_views: Vec<ViewScore>,
    pub test_psnr: Option<f64>,
    pub test_ssim: Option<f64>,
    pub test_supersample: u32,
    /// How far the texture moved each panorama, with `--align-poses`.
    pub pose_refinement: Option<super::geometry::poses::PoseRefinement>,
    /// How far the texture moved the mesh, with `--refine-mesh`.
    pub mesh_refinement: Option<crate::texture::mesh_refine::MeshMotion>,
    pub init_seconds: f64,
    pub seconds: f64,
    /// Optimisation iterations (each one submit and wait) and loss readbacks, summed over the runs.
    pub timings: Table,
    #[serde(skip)]
    pub glb: PathBuf,
}

#[derive(Clone, Debug, Serialize)]
pub struct Simplification {
    pub from_faces: usize,
    pub faces: usize,
    pub error: f32,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelReport {
    /// Null for the initial texture, which is not optimised.
    pub optimisation: Option<Optimisation>,
    pub test_psnr: Option<f64>,
    pub test_ssim: Option<f64>,
    pub test_views: Option<Vec<ViewScore>>,
}

/// What the GLB's `extras.im360` says of the atlas.
#[derive(Serialize)]
struct AtlasExtras {
    texel: f32,
    charts: usize,
}

/// Textures the mesh of the context's output folder (or `--mesh`) from
/// `cap`'s posed panoramas into its `texture/`.
pub fn run(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Report> {
    let started = Instant::now();
    crate::timing::take();
    o.validate()?;
    let posed = posed(ctx, cap, poses, o)?;
    let mesh_path = mesh_path(ctx.out(), o);
    let mesh = crate::export::ply::read(&mesh_path)
        .with_context(|| format!("{}: no mesh to texture (run `im360-gpu geometry` first, or pass --mesh)", mesh_path.display()))?;
    if mesh.faces.is_empty() {
        bail!("{}: the mesh has no faces", mesh_path.display());
    }
    let want = fingerprint_of(ctx, cap, &posed, o)?;
    let g = ctx.gpu()?;
    check_atlas(g, o)?;
    let dir = ctx.out().join("texture");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    want.begin(&dir.join(fingerprint::FILE))?;
    let (mesh, simplified) = fit_mesh(g, mesh, o)?;
    let images: Vec<(Raster, bool)> = posed.poses.iter().map(|(i, _)| cap.load(*i)).collect::<Result<_>>()?;
    let oo = o.optimise(images.iter().map(|(img, _)| img.width).max().unwrap_or(2048));
    let views: Vec<BakeView> =
        posed.poses.iter().zip(&images).map(|((_, pose), (img, masked))| BakeView { pose: *pose, image: img, masked: *masked }).collect();
    let bar = ctx.bar(views.len(), "{msg} {bar:30} {pos}/{len} [{elapsed_precise}]");
    let init = init::texrecon(g, &mesh, &views, &o.init(), |stage, k| {
        bar.set_message(stage.to_string());
        bar.set_position(k as u64);
    })?;
    bar.finish_and_clear();
    let init_seconds = started.elapsed().as_secs_f64();
    let gpu_mesh = GpuMesh::upload(g, &raster::mesh_bvh(&mesh)?)?;
    let face_uv = &init.atlas.face_uv;
    let footprints = crate::texture::lod::face_footprints(&mesh, face_uv, init.texture.width, init.texture.height)?;
    let scene = fit::Scene { mesh: &gpu_mesh, face_uv, footprints: &footprints };
    let geo;
    let align = match (o.align_poses, posed.source()) {
        (true, Poses::Sfm) => {
            geo = crate::texture::pose_grad::face_vertices(&mesh)?;
            Some((geo.as_slice(), PoseRefine::default()))
        }
        (true, Poses::Gt) => {
            log::warn!("--align-poses: gt.json's poses are the truth and are not refined");
            None
        }
        (false, _) => None,
    };
    let refine = Refine { poses: align, mesh: o.refine_mesh.then_some((&mesh, o.mesh_refine())) };
    let models = fit::all(ctx, &scene, &init.texture, &views, &oo, o, refine)?;
    let last = models.last().expect("the initial texture at least");
    let refined = last.mesh.as_ref().map(|(m, _)| m);
    if let Some(m) = refined {
        crate::export::ply::write(&dir.join(REFINED_MESH), m)?;
    }
    let pose_refinement = last.poses.as_ref().map(|p| super::geometry::poses::write(ctx.out(), POSES_DIR, cap, &posed, p)).transpose()?;
    let extras = serde_json::to_value(AtlasExtras { texel: init.atlas.texel, charts: init.atlas.charts.len() })?;
    model::save(&dir, refined.unwrap_or(&mesh), face_uv, &last.appearance, last.name, extras)?;
    let scores = held_out::score(g, cap, &posed, &scene, &models, o.supersample, &dir)?;
    if scores.is_empty() {
        let own = last.poses.as_ref().map(|p| posed.moved_to(p));
        held_out::training_renders(g, cap, own.as_ref().unwrap_or(&posed), &scene, last, &images, &dir)?;
    }
    let mut per_view = vec![0usize; views.len()];
    init.labels.iter().filter(|&&l| l != NO_VIEW).for_each(|&l| per_view[l as usize] += 1);
    let final_scores = scores.get(last.name);
    let report = Report {
        mesh: mesh_path.display().to_string(),
        poses: posed.source(),
        faces: mesh.faces.len(),
        simplified,
        charts: init.atlas.charts.len(),
        atlas: [init.atlas.width, init.atlas.height],
        texel: init.atlas.texel,
        faces_without_view: init.labels.iter().filter(|&&l| l == NO_VIEW).count(),
        faces_per_view: per_view,
        selection_energy: init.energy,
        seam_levelling: init.level.clone(),
        baked_texels: init.baked.iter().filter(|&&b| b).count(),
        model: last.name.to_string(),
        stages: model_reports(&models, &scores),
        test_views: final_scores.map(|s| s.views.clone()).unwrap_or_default(),
        test_psnr: final_scores.map(|s| s.psnr),
        test_ssim: final_scores.map(|s| s.ssim),
        test_supersample: o.supersample,
        pose_refinement,
        mesh_refinement: last.mesh.as_ref().map(|(_, motion)| *motion),
        init_seconds,
        seconds: started.elapsed().as_secs_f64(),
        timings: crate::timing::take(),
        glb: dir.join("mesh.glb"),
    }
    .written(&dir)?;
    want.write(&dir.join(fingerprint::FILE))?;
    Ok(report)
}

/// The mesh texture reads: `--mesh`, or geometry's.
fn mesh_path(out: &Path, o: &Options) -> PathBuf {
    o.mesh.clone().unwrap_or_else(|| out.join("geometry/mesh.ply"))
}

/// What texture's outputs depend on: the capture, the options, the poses
/// and the mesh (by content). Geometry's mesh of another capture is refused.
pub fn fingerprint(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Fingerprint> {
    fingerprint_of(ctx, cap, &posed(ctx, cap, poses, o)?, o)
}

/// The poses to texture from: geometry's refined ones with its own mesh,
/// where it refined them.
fn posed(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Posed> {
    let posed = Posed::load(ctx.out(), cap, poses, 0.0)?;
    if o.mesh.is_some() {
        return Ok(posed);
    }
    posed.refined(ctx.out(), cap)
}

fn fingerprint_of(ctx: &Context, cap: &Capture, posed: &Posed, o: &Options) -> Result<Fingerprint> {
    let out = ctx.out();
    let mesh = mesh_path(out, o);
    if o.mesh.is_none() {
        let redo = "run `im360-gpu geometry` on this capture, or pass --mesh";
        fingerprint::check_capture(&out.join("geometry").join(fingerprint::FILE), cap, "the mesh was", redo)?;
    }
    let upstream = [("poses".to_string(), posed.id.clone()), ("mesh".to_string(), fingerprint::files_hash(&[&mesh])?)];
    // The view budget changes how often views are rasterised, not the
    // result; the mesh refinement's settings count only where it runs.
    let mut ignore = vec!["mesh", "view-budget-mb"];
    if !o.refine_mesh {
        ignore.extend(["mesh-lr", "mesh-smooth", "mesh-every"]);
    }
    Ok(Fingerprint::new(ctx, cap, fingerprint::options_hash(o, &ignore), upstream.into()))
}

impl Report {
    fn written(self, dir: &std::path::Path) -> Result<Self> {
        crate::io::write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&self)?.as_bytes())?;
        Ok(self)
    }
}

fn model_reports(models: &[Fitted], scores: &BTreeMap<String, HeldOut>) -> BTreeMap<String, ModelReport> {
    models
        .iter()
        .map(|m| {
            let s = scores.get(m.name);
            let r = ModelReport {
                optimisation: m.optimisation.clone(),
                test_psnr: s.map(|s| s.psnr),
                test_ssim: s.map(|s| s.ssim),
                test_views: s.map(|s| s.views.clone()),
            };
            (m.name.to_string(), r)
        })
        .collect()
}

/// The options against this GPU's limits, before any work.
pub fn check_gpu(g: &GpuContext, o: &Options) -> Result<()> {
    check_atlas(g, o)
}

/// The atlas's texels (16 bytes each as baked, RGBA f32) are bound whole:
/// say so before the view selection rather than after it.
fn check_atlas(g: &GpuContext, o: &Options) -> Result<()> {
    let side = ((g.max_binding_size() / 16) as f64).sqrt() as u32;
    if o.atlas_size > side {
        bail!(
            "--atlas-size {}: its texels are more than this GPU's {} MiB storage binding holds; at most {side} here",
            o.atlas_size,
            g.max_binding_size() >> 20
        );
    }
    Ok(())
}

/// The mesh simplified to `--max-faces`, and to what this GPU holds: the
/// faces' uvs (six f32 a face) are the largest per-face storage binding,
/// and the BVH is textures of its own capacity.
fn fit_mesh(g: &GpuContext, mesh: Mesh, o: &Options) -> Result<(Mesh, Option<Simplification>)> {
    let fit = ((g.max_binding_size() / 24) as usize).min(crate::scene::bvh::gpu_capacity(g));
    let t0 = Instant::now();
    let s = simplify(mesh, o.max_faces.min(fit))?;
    if s.mesh.faces.len() == s.from_faces {
        return Ok((s.mesh, None));
    }
    log::info!(
        "simplified {} -> {} faces in {:.1} s (error about {:.1} mm){}",
        s.from_faces,
        s.mesh.faces.len(),
        t0.elapsed().as_secs_f64(),
        1e3 * s.error,
        if fit < o.max_faces { format!("; {fit} faces is what this GPU's per-face bindings and BVH textures hold") } else { String::new() }
    );
    let report =
        Simplification { from_faces: s.from_faces, faces: s.mesh.faces.len(), error: s.error, seconds: t0.elapsed().as_secs_f64() };
    Ok((s.mesh, Some(report)))
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        // In the order they were fitted.
        let scored: Vec<String> = ["texrecon", "diffuse", "diffuse_specular"]
            .iter()
            .filter_map(|n| self.stages.get(*n).map(|m| (n, m)))
            .filter_map(|(n, m)| Some(format!("{n} {:.2} dB / {:.3}", m.test_psnr?, m.test_ssim?)))
            .collect();
        write!(
            f,
            "{} faces in {} charts on a {}x{} atlas ({:.1} mm texels), {} faces unseen{}{}; {:.0} s -> {}",
            self.faces,
            self.charts,
            self.atlas[0],
            self.atlas[1],
            1e3 * self.texel,
            self.faces_without_view,
            if scored.is_empty() { String::new() } else { format!("; held-out PSNR / SSIM: {}", scored.join(", ")) },
            self.pose_refinement.as_ref().map_or(String::new(), |p| format!(
                "; poses aligned (median move {:.3} m, {:.2} degrees) -> {}",
                p.median_metres, p.median_degrees, p.model
            )) + &self.mesh_refinement.as_ref().map_or(String::new(), |m| format!(
                "; mesh refined in {} steps (median move {:.4}, largest {:.4} scene units)",
                m.steps, m.median_offset, m.max_offset
            )),
            self.seconds,
            self.glb.display()
        )
    }
}
