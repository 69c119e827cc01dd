use anyhow::{bail, Result};
use im360::gpu::{GpuContext, GpuOptions};
use im360::synthetic::generate::{self, Scene};
use im360::synthetic::spec::SceneSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SceneArgs {
    /// A scene spec (TOML); see scenes/*.toml.
    spec: Option<PathBuf>,
    /// A built-in preset instead of a file: tiny, apartment, office, or
    /// corridor8, corridor16, corridor32 and corridor64 (the scaling buildings).
    #[arg(long, conflicts_with = "spec")]
    preset: Option<String>,
    /// Output capture folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Override the spec's panorama width.
    #[arg(long)]
    width: Option<u32>,
    /// Override the spec's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the spec's rays per pixel along each axis (1 renders 4x
    /// faster than the presets' 2, with aliased edges).
    #[arg(long)]
    supersample: Option<u32>,
    /// Render only these views (comma-separated names, e.g.
    /// pano_006,pano_017): poses, layout and lighting stay the whole
    /// scene's, and gt.json and pairs.txt cover the kept views.
    #[arg(long, value_delimiter = ',')]
    views: Vec<String>,
    /// Render with the CPU reference tracer instead of the GPU.
    #[arg(long)]
    cpu: bool,
}

pub fn run(gpu: &GpuOptions, a: SceneArgs) -> Result<()> {
    let mut spec = match (&a.spec, &a.preset) {
        (Some(p), _) => SceneSpec::load(p)?,
        (None, Some(name)) => SceneSpec::preset(name)?,
        (None, None) => bail!("give a scene spec (im360-gpu scene SPEC.toml -o DIR) or --preset tiny|apartment|office"),
    };
    if let Some(w) = a.width {
        if w < 16 || w % 2 != 0 {
            bail!("--width {w}: must be even and at least 16");
        }
        spec.width = w;
    }
    if let Some(s) = a.seed {
        spec.seed = s;
    }
    if let Some(k) = a.supersample {
        if !(1..=8).contains(&k) {
            bail!("--supersample {k}: give 1 to 8 rays per pixel along each axis");
        }
        spec.supersample = k;
    }
    let mut scene = Scene::build(spec)?;
    if !a.views.is_empty() {
        scene.retain_views(&a.views)?;
    }
    let ctx = if a.cpu { None } else { Some(GpuContext::new(gpu)?) };
    let n = scene.views.len() as u64;
    let bar = indicatif::ProgressBar::new(n).with_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} panoramas, {elapsed} (eta {eta})")
            .unwrap()
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("scene {}", scene.spec.name));
    let s = generate::generate(ctx.as_deref(), &scene, &a.output, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "scene {}: {} panoramas + {} test views of {}x{} in {:.1} s ({:.2} s per image) -> {}",
        scene.spec.name,
        s.images,
        s.test,
        scene.spec.width,
        scene.spec.height(),
        s.seconds,
        s.seconds_per_image,
        a.output.display()
    );
    Ok(())
}
