//! `im360-gpu texture OUT --capture CAPTURE`: the TexRecon-style initial
//! texture of `OUT/geometry/mesh.ply` from the posed panoramas:
//! `OUT/texture/mesh.glb` (the atlas embedded as `baseColor`),
//! `OUT/texture/mesh.obj` + `mesh.mtl` + `atlas.png`, and
//! `OUT/texture/report.json`. When the capture has held-out views with
//! ground-truth poses (gt.json's `test`), it renders them and scores PSNR
//! and SSIM: with `--gt` as they are, with SfM poses carried into the
//! model's frame by the training cameras' similarity.

use super::posed::Posed;
use anyhow::{bail, Context, Result};
use clap::Args;
use im360::capture::gt::GroundTruth;
use im360::capture::{load_erp, Capture};
use im360::eval::image::{psnr, ssim};
use im360::export::{glb, obj, ply};
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::{save_png, write_atomic};

use im360::raster::{PixelFormat, Raster};
use im360::texture::atlas::AtlasOptions;
use im360::texture::bake::{BakeView, NO_VIEW};
use im360::texture::init::{self, InitOptions};
use im360::texture::level::LevelOptions;
use im360::texture::raster::{self, GpuMesh, Lens};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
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
}

pub fn run(gpu: &GpuOptions, a: TextureArgs) -> Result<()> {
    let started = Instant::now();
    if !(a.lambda >= 0.0 && a.lambda.is_finite()) {
        bail!("--lambda must be zero or positive, got {}", a.lambda);
    }
    if !(a.level_smooth > 0.0 && a.level_smooth.is_finite()) {
        bail!("--level-smooth must be positive, got {}", a.level_smooth);
    }
    let cap = Capture::open(&a.capture)?;
    let posed = Posed::load(&a.out, &cap, a.gt, 0.0)?;
    let mesh_path = a.mesh.clone().unwrap_or_else(|| a.out.join("geometry/mesh.ply"));
    let mesh = ply::read(&mesh_path)
        .with_context(|| format!("{}: no mesh to texture (run `im360-gpu geometry` first, or pass --mesh)", mesh_path.display()))?;
    if mesh.faces.is_empty() {
        bail!("{}: the mesh has no faces", mesh_path.display());
    }
    let dir = a.out.join("texture");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let ctx = GpuContext::new(gpu)?;
    let images: Vec<(Raster, bool)> = posed.poses.iter().map(|(i, _)| cap.load(*i)).collect::<Result<_>>()?;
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
    let mut atlas_img = Raster::new(init.atlas.width, init.atlas.height, PixelFormat::Rgba8);
    for (i, w) in atlas_img.words.iter_mut().enumerate() {
        let t = &init.texture.data[3 * i..3 * i + 3];
        *w = im360::raster::pack_rgba8([t[0], t[1], t[2], 1.0]);
    }
    let mut png = Vec::new();
    atlas_img.to_rgba8().write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).context("atlas: cannot encode PNG")?;
    write_atomic(&dir.join("atlas.png"), &png)?;
    obj::write(&dir, "mesh", &mesh, &init.atlas.face_uv, "atlas.png")?;
    let extras = serde_json::json!({"im360": {"texel": init.atlas.texel, "charts": init.atlas.charts.len(), "stage": "texrecon"}});
    glb::write(&dir.join("mesh.glb"), &mesh, &init.atlas.face_uv, &png, Some(&extras))?;
    let unseen = init.labels.iter().filter(|&&l| l == NO_VIEW).count();
    let mut per_view = vec![0usize; views.len()];
    init.labels.iter().filter(|&&l| l != NO_VIEW).for_each(|&l| per_view[l as usize] += 1);
    // Held-out views: rendered and scored where ground truth gives their
    // poses; with SfM poses, carried into the model's frame by the
    // similarity that best maps the training cameras' true centres onto
    // the model's.
    let mut test = Vec::new();
    let gt_path = cap.root.join("gt.json");
    let gt = if gt_path.is_file() { Some(GroundTruth::load(&gt_path)?) } else { None };
    let to_model = match (&gt, a.gt) {
        (Some(_), true) => Some((1.0, glam::DMat3::IDENTITY, glam::DVec3::ZERO)),
        (Some(g), false) => {
            let (mut x, mut y) = (Vec::new(), Vec::new());
            for im in &g.images {
                if let Some((_, p)) = posed.poses.iter().find(|(i, _)| cap.names[*i] == im.name) {
                    x.push(im.pose().center());
                    y.push(p.center());
                }
            }
            im360::eval::pose::align_similarity(&x, &y)
        }
        (None, _) => None,
    };
    if let (Some(gt), Some((scale, rot_m, shift))) = (&gt, to_model) {
        let gpu_mesh = GpuMesh::upload(&ctx, &raster::mesh_bvh(&mesh)?)?;
        let renders = dir.join("renders");
        for t in &gt.test {
            let path = cap.root.join("test").join(&t.name);
            if !path.is_file() {
                log::warn!("{}: held-out view listed in gt.json is missing; skipped", path.display());
                continue;
            }
            let truth = load_erp(&path)?;
            // x_model = s R x_true + t; the camera frame scaled by s, which
            // a panorama does not see.
            let p = t.pose();
            let rot = p.rotation * rot_m.transpose();
            let pose = im360::camera::Pose::new(rot, scale * p.translation - rot * shift);
            let img = init::render(&ctx, &gpu_mesh, &init.atlas.face_uv, &init.texture, &pose, &Lens::Erp { width: truth.width })?;
            let (p, s) = (psnr(&img, &truth, None)?, ssim(&img, &truth, None)?);
            std::fs::create_dir_all(&renders).with_context(|| format!("{}: cannot create", renders.display()))?;
            save_png(&renders.join(&t.name).with_extension("png"), &img.to_rgba8())?;
            test.push(serde_json::json!({"name": t.name, "psnr": p, "ssim": s}));
        }
    }
    let mean =
        |k: &str| (!test.is_empty()).then(|| test.iter().map(|t| t[k].as_f64().unwrap_or(f64::NAN)).sum::<f64>() / test.len() as f64);
    let report = serde_json::json!({
        "mesh": mesh_path.display().to_string(),
        "poses": if a.gt { "gt" } else { "sfm" },
        "faces": mesh.faces.len(),
        "charts": init.atlas.charts.len(),
        "atlas": [init.atlas.width, init.atlas.height],
        "texel": init.atlas.texel,
        "faces_without_view": unseen,
        "faces_per_view": per_view,
        "selection_energy": init.energy,
        "seam_levelling": init.level,
        "baked_texels": init.baked.iter().filter(|&&b| b).count(),
        "test_views": test,
        "test_psnr": mean("psnr"),
        "test_ssim": mean("ssim"),
        "init_seconds": init_s,
        "seconds": started.elapsed().as_secs_f64(),
    });
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!(
        "{} faces in {} charts on a {}x{} atlas ({:.1} mm texels), {} faces unseen{}; {:.0} s -> {}",
        mesh.faces.len(),
        init.atlas.charts.len(),
        init.atlas.width,
        init.atlas.height,
        1e3 * init.atlas.texel,
        unseen,
        mean("psnr").map_or(String::new(), |p| format!("; held-out views PSNR {p:.2} dB, SSIM {:.3}", mean("ssim").unwrap_or(f64::NAN))),
        started.elapsed().as_secs_f64(),
        dir.join("mesh.glb").display()
    );
    Ok(())
}
