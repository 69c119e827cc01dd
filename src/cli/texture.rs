//! `im360-gpu texture OUT --capture CAPTURE`: the TexRecon-style initial
//! texture of `OUT/geometry/mesh.ply` from the posed panoramas, then the
//! optimisation of the diffuse texture, the specular features and their
//! network on the panoramas' cube faces: `OUT/texture/mesh.glb` (the
//! diffuse atlas embedded as `baseColor`), `OUT/texture/mesh.obj` +
//! `mesh.mtl` + `atlas.png`, the appearance model for `render`
//! (`appearance.json`, `diffuse.exr`, `specular.exr`), and
//! `OUT/texture/report.json`. When the capture has held-out views with
//! ground-truth poses (gt.json's `test`), it renders them and scores PSNR
//! and SSIM: with `--gt` as they are, with SfM poses carried into the
//! model's frame by the training cameras' similarity.

use super::posed::Posed;
use anyhow::{bail, Context, Result};
use clap::Args;
use im360::eval::image::{psnr, ssim};
use im360::export::ply;
use im360::geometry::simplify::simplify;
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::{save_png, write_atomic};
use im360::scene::capture::gt::GroundTruth;
use im360::scene::capture::{load_erp, Capture};

use im360::raster::Raster;
use im360::texture::atlas::AtlasOptions;
use im360::texture::bake::{BakeView, NO_VIEW};
use im360::texture::init::{self, InitOptions};
use im360::texture::level::LevelOptions;
use im360::texture::model;
use im360::texture::optimise::{optimise, Appearance, OptimiseOptions};
use im360::texture::photo::LossWeights;
use im360::texture::raster::{self, GpuMesh, Lens};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct TextureArgs {
    /// Output folder (reads OUT/geometry/mesh.ply and OUT/sfm, writes OUT/texture)
    pub out: PathBuf,
    /// The capture the model was made from (its images/)
    #[arg(long)]
    pub capture: PathBuf,
    /// Ground-truth poses from CAPTURE/gt.json instead of OUT/sfm
    #[arg(long)]
    pub gt: bool,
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
    /// for captures whose exposure changes between panoramas. Off by
    /// default: on the synthetic captures, of one exposure, it lowered the
    /// held-out PSNR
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
    #[arg(long, default_value_t = im360::texture::optimise::DEFAULT_MIP_LEVELS)]
    pub mip_levels: u32,
    /// GPU memory for the training views' fragments and targets, MB: past
    /// it, views are dropped and rasterised again when their turn comes
    /// (the same result, more time), so that a large building fits
    #[arg(long, default_value_t = im360::texture::optimise::DEFAULT_VIEW_BUDGET >> 20)]
    pub view_budget_mb: u64,
    /// Rays per pixel along each side of the held-out renders, box-filtered
    /// (the synthetic captures' own `supersample`; 1: one ray per pixel)
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
}

pub fn run(gpu: &GpuOptions, a: TextureArgs) -> Result<()> {
    let started = Instant::now();
    im360::timing::take();
    if !(a.lambda >= 0.0 && a.lambda.is_finite()) {
        bail!("--lambda must be zero or positive, got {}", a.lambda);
    }
    if !(1..=4).contains(&a.supersample) {
        bail!("--supersample {}: give 1 to 4 rays per pixel along each side", a.supersample);
    }
    if !(a.level_smooth > 0.0 && a.level_smooth.is_finite()) {
        bail!("--level-smooth must be positive, got {}", a.level_smooth);
    }
    let mut oo = OptimiseOptions {
        iterations: a.iterations,
        batch: a.batch,
        erp_views: a.erp_views,
        size: a.view_size.unwrap_or(512),
        lr: a.lr,
        lr_final: a.lr_final,
        mlp_lr: a.mlp_lr,
        specular: !a.diffuse_only,
        weights: LossWeights { l1: a.l1_weight, ssim: a.ssim_weight },
        seed: a.seed,
        mip_levels: a.mip_levels,
        view_budget: a.view_budget_mb.saturating_mul(1 << 20),
        ..Default::default()
    };
    oo.check()?;
    let cap = Capture::open(&a.capture)?;
    let posed = Posed::load(&a.out, &cap, a.gt, 0.0)?;
    let mesh_path = a.mesh.clone().unwrap_or_else(|| a.out.join("geometry/mesh.ply"));
    let mesh = ply::read(&mesh_path)
        .with_context(|| format!("{}: no mesh to texture (run `im360-gpu geometry` first, or pass --mesh)", mesh_path.display()))?;
    if mesh.faces.is_empty() {
        bail!("{}: the mesh has no faces", mesh_path.display());
    }
    if a.max_faces == 0 {
        bail!("--max-faces must be at least 1");
    }
    let dir = a.out.join("texture");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let ctx = GpuContext::new(gpu)?;
    // The atlas's texels (16 bytes each as baked, RGBA f32) are bound
    // whole: say so before the view selection rather than after it.
    let side = ((ctx.max_binding_size() / 16) as f64).sqrt() as u32;
    if a.atlas_size > side {
        bail!(
            "--atlas-size {}: its texels are more than this GPU's {} MiB storage binding holds; at most {side} here",
            a.atlas_size,
            ctx.max_binding_size() >> 20
        );
    }
    // The faces' uvs (six f32 a face) are the largest per-face storage
    // binding; the BVH is textures of its own capacity.
    let fit = ((ctx.max_binding_size() / 24) as usize).min(im360::scene::bvh::gpu_capacity(&ctx));
    let t0 = Instant::now();
    let simplified = simplify(mesh, a.max_faces.min(fit))?;
    let simplification = (simplified.mesh.faces.len() < simplified.from_faces).then(|| {
        println!(
            "simplified {} -> {} faces in {:.1} s (error about {:.1} mm){}",
            simplified.from_faces,
            simplified.mesh.faces.len(),
            t0.elapsed().as_secs_f64(),
            1e3 * simplified.error,
            if fit < a.max_faces { format!("; {fit} faces is what this GPU's per-face bindings and BVH textures hold") } else { String::new() }
        );
        serde_json::json!({"from_faces": simplified.from_faces, "faces": simplified.mesh.faces.len(), "error": simplified.error, "seconds": t0.elapsed().as_secs_f64()})
    });
    let mesh = simplified.mesh;
    let images: Vec<(Raster, bool)> = posed.poses.iter().map(|(i, _)| cap.load(*i)).collect::<Result<_>>()?;
    if a.view_size.is_none() {
        let width = images.iter().map(|(img, _)| img.width).max().unwrap_or(2048);
        oo.size = (width / 4).clamp(16, 512);
    }
    let views: Vec<BakeView> =
        posed.poses.iter().zip(&images).map(|((_, pose), (img, masked))| BakeView { pose: *pose, image: img, masked: *masked }).collect();
    let opts = InitOptions {
        atlas: AtlasOptions { max_size: a.atlas_size, gutter: a.gutter, texel: a.texel },
        lambda: a.lambda,
        bp_iterations: a.bp_iterations,
        fallbacks: a.fallbacks,
        level: a.level.then_some(LevelOptions { smooth_weight: a.level_smooth, ..Default::default() }),
    };
    let bar = ProgressBar::new(views.len() as u64);
    bar.set_style(ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} [{elapsed_precise}]").expect("template"));
    let init = init::texrecon(&ctx, &mesh, &views, &opts, |stage, k| {
        bar.set_message(stage.to_string());
        bar.set_position(k as u64);
    })?;
    bar.finish_and_clear();
    let init_s = started.elapsed().as_secs_f64();
    let gpu_mesh = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh)?)?;
    let face_uv = &init.atlas.face_uv;
    let footprints = im360::texture::lod::face_footprints(&mesh, face_uv, init.texture.width, init.texture.height)?;
    let mip_levels = im360::texture::mip::MipChain::new(init.texture.width, init.texture.height, 3, oo.mip_levels).levels;
    // The models to score: the initial texture, then what the optimisation
    // makes of it (with --ablation, both the diffuse-only and the full one).
    let mut models = vec![("texrecon", Appearance { diffuse: init.texture.clone(), specular: None, mip_levels }, serde_json::Value::Null)];
    let mut runs = Vec::new();
    if a.iterations > 0 {
        if a.ablation {
            runs.push(("diffuse", OptimiseOptions { specular: false, ..oo.clone() }));
        }
        runs.push((if a.diffuse_only { "diffuse" } else { "diffuse_specular" }, oo.clone()));
    }
    for (name, o) in runs {
        let t0 = Instant::now();
        let bar = ProgressBar::new(o.iterations as u64);
        bar.set_style(
            ProgressStyle::with_template("optimising {prefix} {bar:30} {pos}/{len} loss {msg} [{elapsed_precise}<{eta_precise}]")
                .expect("template"),
        );
        bar.set_prefix(name);
        let fit = optimise(&ctx, &gpu_mesh, face_uv, &footprints, &init.texture, &views, &o, |t, l| {
            bar.set_position(t as u64);
            bar.set_message(format!("{l:.4}"));
        })?;
        bar.finish_and_clear();
        let secs = t0.elapsed().as_secs_f64();
        let info = serde_json::json!({
            "iterations": o.iterations,
            "batch": o.batch,
            "view_size": o.size,
            "training_views": if o.erp_views { "panorama bands" } else { "cube faces" },
            "lr": o.lr, "lr_final": o.lr_final, "mlp_lr": o.mlp_lr,
            "l1_weight": o.weights.l1, "ssim_weight": o.weights.ssim,
            "seed": o.seed,
            "mip_levels": mip_levels,
            "training_pixels_per_lod": fit.lod_histogram,
            "view_memory": fit.view_memory,
            "loss": fit.history.iter().map(|(t, l)| serde_json::json!([t, l])).collect::<Vec<_>>(),
            "seconds": secs,
            "iterations_per_second": o.iterations as f64 / secs,
        });
        models.push((name, fit.appearance, info));
    }
    let (final_name, model, _) = models.last().expect("the initial texture at least");
    let extras = serde_json::json!({"texel": init.atlas.texel, "charts": init.atlas.charts.len()});
    model::save(&dir, &mesh, face_uv, model, final_name, extras)?;
    let unseen = init.labels.iter().filter(|&&l| l == NO_VIEW).count();
    let mut per_view = vec![0usize; views.len()];
    init.labels.iter().filter(|&&l| l != NO_VIEW).for_each(|&l| per_view[l as usize] += 1);
    let scores = score_held_out(&ctx, &a, &cap, &posed, &gpu_mesh, face_uv, &footprints, &models, &dir)?;
    if scores.is_empty() {
        // No held-out views to show: a few training views instead, so that
        // report.html shows what the texture looks like.
        let k = posed.poses.len();
        let picks: Vec<usize> = (0..TRAINING_RENDERS.min(k)).map(|j| j * k / TRAINING_RENDERS.min(k)).collect();
        let renders = dir.join("renders");
        std::fs::create_dir_all(&renders).with_context(|| format!("{}: cannot create", renders.display()))?;
        for j in picks {
            let (i, pose) = &posed.poses[j];
            let img = model.render(&ctx, &gpu_mesh, face_uv, &footprints, pose, &Lens::Erp { width: images[j].0.width })?;
            let stem = cap.images[*i].file_stem().and_then(|s| s.to_str()).unwrap_or("view");
            save_png(&renders.join(format!("{stem}.png")), &img.to_rgba8())?;
        }
    }
    let summary = |name: &str, k: &str| scores.get(name).and_then(|s| s[k].as_f64());
    let stages: serde_json::Map<String, serde_json::Value> = models
        .iter()
        .map(|(name, _, info)| {
            (name.to_string(), serde_json::json!({"optimisation": info, "test_psnr": summary(name, "psnr"), "test_ssim": summary(name, "ssim"), "test_views": scores.get(*name).map(|s| s["views"].clone())}))
        })
        .collect();
    let report = serde_json::json!({
        "mesh": mesh_path.display().to_string(),
        "poses": if a.gt { "gt" } else { "sfm" },
        "faces": mesh.faces.len(),
        "simplified": simplification,
        "charts": init.atlas.charts.len(),
        "atlas": [init.atlas.width, init.atlas.height],
        "texel": init.atlas.texel,
        "faces_without_view": unseen,
        "faces_per_view": per_view,
        "selection_energy": init.energy,
        "seam_levelling": init.level,
        "baked_texels": init.baked.iter().filter(|&&b| b).count(),
        "model": final_name,
        "stages": stages,
        "test_views": scores.get(*final_name).map(|s| s["views"].clone()).unwrap_or(serde_json::json!([])),
        "test_psnr": summary(final_name, "psnr"),
        "test_ssim": summary(final_name, "ssim"),
        "test_supersample": a.supersample,
        "init_seconds": init_s,
        "seconds": started.elapsed().as_secs_f64(),
        // Optimisation iterations (each one submit and wait) and loss readbacks, summed over the runs.
        "timings": im360::timing::take(),
    });
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    let scored: Vec<String> =
        models.iter().filter_map(|(n, _, _)| Some(format!("{n} {:.2} dB / {:.3}", summary(n, "psnr")?, summary(n, "ssim")?))).collect();
    println!(
        "{} faces in {} charts on a {}x{} atlas ({:.1} mm texels), {} faces unseen{}; {:.0} s -> {}",
        mesh.faces.len(),
        init.atlas.charts.len(),
        init.atlas.width,
        init.atlas.height,
        1e3 * init.atlas.texel,
        unseen,
        if scored.is_empty() { String::new() } else { format!("; held-out PSNR / SSIM: {}", scored.join(", ")) },
        started.elapsed().as_secs_f64(),
        dir.join("mesh.glb").display()
    );
    Ok(())
}

/// Training views rendered where the capture has no held-out ones.
const TRAINING_RENDERS: usize = 3;

/// Each model's PSNR and SSIM on the held-out views (gt.json's `test`),
/// rendered where ground truth gives their poses; with SfM poses, carried
/// into the model's frame by the similarity that best maps the training
/// cameras' true centres onto the model's. The last model's renders go to
/// `renders/`.
#[allow(clippy::too_many_arguments)]
fn score_held_out(
    ctx: &GpuContext,
    a: &TextureArgs,
    cap: &Capture,
    posed: &Posed,
    gpu_mesh: &GpuMesh,
    face_uv: &[f32],
    footprints: &[[f32; 4]],
    models: &[(&str, Appearance, serde_json::Value)],
    dir: &Path,
) -> Result<std::collections::HashMap<String, serde_json::Value>> {
    let mut out = std::collections::HashMap::new();
    let gt_path = cap.root.join("gt.json");
    if !gt_path.is_file() {
        return Ok(out);
    }
    let gt = GroundTruth::load(&gt_path)?;
    let to_model = if a.gt {
        Some((1.0, glam::DMat3::IDENTITY, glam::DVec3::ZERO))
    } else {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for im in &gt.images {
            if let Some((_, p)) = posed.poses.iter().find(|(i, _)| cap.names[*i] == im.name) {
                x.push(im.pose().center());
                y.push(p.center());
            }
        }
        im360::eval::pose::align_similarity(&x, &y)
    };
    let Some((scale, rot_m, shift)) = to_model else { return Ok(out) };
    let renders = dir.join("renders");
    let mut views = Vec::new();
    for t in &gt.test {
        let path = cap.root.join("test").join(&t.name);
        if !path.is_file() {
            log::warn!("{}: held-out view listed in gt.json is missing; skipped", path.display());
            continue;
        }
        // x_model = s R x_true + t; the camera frame scaled by s, which a
        // panorama does not see.
        let p = t.pose();
        let rot = p.rotation * rot_m.transpose();
        views.push((t.name.clone(), load_erp(&path)?, im360::scene::camera::Pose::new(rot, scale * p.translation - rot * shift)));
    }
    for (k, (name, model, _)) in models.iter().enumerate() {
        let mut scored = Vec::new();
        for (vname, truth, pose) in &views {
            let lens = Lens::Erp { width: truth.width };
            let img = model.render_supersampled(ctx, gpu_mesh, face_uv, footprints, pose, &lens, a.supersample)?;
            let (p, s) = (psnr(&img, truth, None)?, ssim(&img, truth, None)?);
            if k + 1 == models.len() {
                std::fs::create_dir_all(&renders).with_context(|| format!("{}: cannot create", renders.display()))?;
                save_png(&renders.join(vname).with_extension("png"), &img.to_rgba8())?;
            }
            scored.push(serde_json::json!({"name": vname, "psnr": p, "ssim": s}));
        }
        if scored.is_empty() {
            continue;
        }
        let mean = |key: &str| scored.iter().map(|t| t[key].as_f64().unwrap_or(f64::NAN)).sum::<f64>() / scored.len() as f64;
        out.insert(name.to_string(), serde_json::json!({"psnr": mean("psnr"), "ssim": mean("ssim"), "views": scored}));
    }
    Ok(out)
}
