//! The scene stage: a synthetic indoor capture with exact ground truth
//! (`images/`, `test/`, `depth/`, `normals/`, `gt.json`, `pairs.txt`,
//! `mesh_gt.ply`), from a scene spec or a built-in preset, into the
//! context's output folder.

use super::fingerprint::Fingerprint;
use super::Context;
use crate::synthetic::generate::{self, Scene};
use crate::synthetic::spec::SceneSpec;
use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone, Debug, Default, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// Override the spec's panorama width.
    #[arg(long)]
    pub width: Option<u32>,
    /// Override the spec's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the spec's rays per pixel along each axis (1 renders 4x
    /// faster than the presets' 2, with aliased edges).
    #[arg(long)]
    pub supersample: Option<u32>,
    /// Render only these views (comma-separated names, e.g.
    /// pano_006,pano_017): poses, layout and lighting stay the whole
    /// scene's, and gt.json and pairs.txt cover the kept views.
    #[arg(long, value_delimiter = ',')]
    #[serde(deserialize_with = "names")]
    pub views: Vec<String>,
    /// Render with the CPU reference tracer instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
}

/// A config's `views`: a list of names, or one string of them separated
/// by commas, as the flag takes them.
fn names<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Names {
        One(String),
        Many(Vec<String>),
    }
    Ok(match Names::deserialize(d)? {
        Names::One(s) => s.split(',').map(|v| v.trim().to_string()).filter(|v| !v.is_empty()).collect(),
        Names::Many(v) => v,
    })
}

/// Where the scene comes from.
pub enum Spec<'a> {
    /// A scene spec (TOML); see `scenes/*.toml`.
    File(&'a Path),
    /// `tiny`, `apartment`, `office`, or `corridor8` to `corridor64`.
    Preset(&'a str),
}

impl Options {
    /// The spec with these options' overrides.
    pub fn spec(&self, from: &Spec) -> Result<SceneSpec> {
        let mut spec = match from {
            Spec::File(p) => SceneSpec::load(p)?,
            Spec::Preset(name) => SceneSpec::preset(name)?,
        };
        if let Some(w) = self.width {
            if !(16..=16384).contains(&w) || w % 2 != 0 {
                bail!("--width {w}: give an even width of 16 to 16384 pixels");
            }
            spec.width = w;
        }
        if let Some(s) = self.seed {
            spec.seed = s;
        }
        if let Some(k) = self.supersample {
            if !(1..=8).contains(&k) {
                bail!("--supersample {k}: give 1 to 8 rays per pixel along each axis");
            }
            spec.supersample = k;
        }
        Ok(spec)
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub name: String,
    pub images: usize,
    pub test: usize,
    pub width: u32,
    pub height: u32,
    pub seconds: f64,
    pub seconds_per_image: f64,
    pub capture: PathBuf,
}

/// What a generated capture depends on: the spec (with the options'
/// overrides) and the views kept. Written into the capture folder.
pub fn fingerprint(ctx: &Context, from: &Spec, o: &Options) -> Result<Fingerprint> {
    let spec = super::fingerprint::hash(&format!("{:?}", o.spec(from)?));
    Ok(Fingerprint::of(ctx, spec, super::fingerprint::options_hash(o, &[]), Default::default()))
}

/// Generates the capture into the context's output folder.
pub fn run(ctx: &Context, from: &Spec, o: &Options) -> Result<Report> {
    let want = fingerprint(ctx, from, o)?;
    let path = ctx.out().join(super::fingerprint::FILE);
    let earlier = Fingerprint::read(&path).is_some();
    let mut scene = Scene::build(o.spec(from)?)?;
    if !o.views.is_empty() {
        scene.retain_views(&o.views)?;
    }
    want.begin(&path)?;
    if earlier {
        prune(ctx.out(), &scene)?;
    }
    let g = if o.cpu { None } else { Some(ctx.gpu()?) };
    let bar = ctx.bar(scene.views.len(), "{prefix} [{bar:30}] {pos}/{len} panoramas, {elapsed} (eta {eta})");
    bar.set_prefix(format!("scene {}", scene.spec.name));
    let s = generate::generate(g.map(|g| &**g), &scene, ctx.out(), |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    want.write(&path)?;
    Ok(Report {
        name: scene.spec.name.clone(),
        images: s.images,
        test: s.test,
        width: scene.spec.width,
        height: scene.spec.height(),
        seconds: s.seconds,
        seconds_per_image: s.seconds_per_image,
        capture: ctx.out().to_path_buf(),
    })
}

/// Removes an earlier generation's views that this one does not render
/// (other `views`, another spec), which would otherwise join the capture
/// without poses. Only in a folder a generation made (it has a fingerprint).
fn prune(out: &Path, scene: &Scene) -> Result<()> {
    let stems: std::collections::HashSet<&str> = scene.views.iter().map(|v| v.name.trim_end_matches(".png")).collect();
    for d in ["images", "test", "depth", "normals"] {
        for e in std::fs::read_dir(out.join(d)).into_iter().flatten().flatten() {
            let p = e.path();
            let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            if p.is_file() && !stems.contains(stem.as_str()) {
                std::fs::remove_file(&p).with_context(|| format!("{}: cannot remove an earlier generation's view", p.display()))?;
            }
        }
    }
    Ok(())
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "scene {}: {} panoramas + {} test views of {}x{} in {:.1} s ({:.2} s per image) -> {}",
            self.name,
            self.images,
            self.test,
            self.width,
            self.height,
            self.seconds,
            self.seconds_per_image,
            self.capture.display()
        )
    }
}
