//! The subcommands of the pipeline's stages: each parses its inputs and
//! its stage's options, runs the stage and prints the report's summary.

use super::Globals;
use anyhow::Result;
use im360::pipeline::posed::Poses;
use im360::pipeline::{geometry, matches, priors, render, run, scene, sfm, texture};
use im360::scene::capture::Capture;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct MatchArgs {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json).
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub options: matches::Options,
}

pub fn run_match(g: &Globals, a: MatchArgs) -> Result<()> {
    a.options.validate()?;
    let cap = Capture::open(&a.capture)?;
    match matches::run(&g.context(&a.output), &cap, &a.options)? {
        matches::Outcome::Matched(r) => println!("{r}"),
        matches::Outcome::Shard(r) => println!("{r}"),
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct SfmArgs {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json).
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub options: sfm::Options,
}

pub fn run_sfm(g: &Globals, a: SfmArgs) -> Result<()> {
    a.options.validate()?;
    let cap = Capture::open(&a.capture)?;
    // The match stage's summary is logged as matching finishes.
    println!("{}", sfm::run(&g.context(&a.output), &cap, &a.options)?);
    Ok(())
}

/// The inputs of the stages after sfm.
#[derive(clap::Args)]
pub struct Posed {
    /// Output folder of `sfm` (reads OUT/sfm; the stage writes its own folder of OUT)
    pub out: PathBuf,
    /// The capture the model was made from (its images/)
    #[arg(long)]
    pub capture: PathBuf,
    /// Ground-truth poses from CAPTURE/gt.json instead of OUT/sfm (for
    /// evaluation; the outputs are then in the ground-truth frame)
    #[arg(long)]
    pub gt: bool,
}

impl Posed {
    fn open(&self) -> Result<(Capture, Poses)> {
        Ok((Capture::open(&self.capture)?, if self.gt { Poses::Gt } else { Poses::Sfm }))
    }
}

#[derive(clap::Args)]
pub struct PriorsArgs {
    #[command(flatten)]
    pub posed: Posed,
    #[command(flatten)]
    pub options: priors::Options,
}

pub fn run_priors(g: &Globals, a: PriorsArgs) -> Result<()> {
    a.options.validate()?;
    let (cap, poses) = a.posed.open()?;
    println!("{}", priors::run(&g.context(&a.posed.out), &cap, poses, &a.options)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct GeometryArgs {
    #[command(flatten)]
    pub posed: Posed,
    #[command(flatten)]
    pub options: geometry::Options,
}

pub fn run_geometry(g: &Globals, a: GeometryArgs) -> Result<()> {
    a.options.validate()?;
    let (cap, poses) = a.posed.open()?;
    println!("{}", geometry::run(&g.context(&a.posed.out), &cap, poses, &a.options)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct TextureArgs {
    #[command(flatten)]
    pub posed: Posed,
    #[command(flatten)]
    pub options: texture::Options,
}

pub fn run_texture(g: &Globals, a: TextureArgs) -> Result<()> {
    a.options.validate()?;
    let (cap, poses) = a.posed.open()?;
    println!("{}", texture::run(&g.context(&a.posed.out), &cap, poses, &a.options)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Output folder of `texture` (reads OUT/texture)
    pub out: PathBuf,
    /// cam_from_world as COLMAP's images.txt writes it: the rotation's
    /// quaternion QW,QX,QY,QZ then the translation TX,TY,TZ
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
    #[command(flatten)]
    pub options: render::Options,
}

pub fn run_render(g: &Globals, a: RenderArgs) -> Result<()> {
    a.options.validate()?;
    let pose = render::parse_pose(&a.pose)?;
    println!("{}", render::run(&g.context(&a.out), &pose, &a.options)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct SceneArgs {
    /// A scene spec (TOML); see scenes/*.toml.
    pub spec: Option<PathBuf>,
    /// A built-in preset instead of a file: tiny, apartment, office, or
    /// corridor8, corridor16, corridor32 and corridor64 (the scaling buildings).
    #[arg(long, conflicts_with = "spec")]
    pub preset: Option<String>,
    /// Output capture folder.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub options: scene::Options,
}

pub fn run_scene(g: &Globals, a: SceneArgs) -> Result<()> {
    let from = match (&a.spec, &a.preset) {
        (Some(p), _) => scene::Spec::File(p),
        (None, Some(name)) => scene::Spec::Preset(name),
        (None, None) => anyhow::bail!("give a scene spec (im360-gpu scene SPEC.toml -o DIR) or --preset tiny|apartment|office"),
    };
    println!("{}", scene::run(&g.context(&a.output), &from, &a.options)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json)
    #[arg(required_unless_present = "preset", conflicts_with = "preset")]
    pub capture: Option<PathBuf>,
    /// Generate a built-in synthetic capture (tiny, apartment, office,
    /// corridor8 to corridor64; see `scene --help`) into
    /// OUT/capture first, and map that
    #[arg(long)]
    pub preset: Option<String>,
    /// Output folder: OUT/sfm, OUT/priors, OUT/geometry, OUT/texture and
    /// OUT/report.json
    #[arg(short, long)]
    pub output: PathBuf,
    /// A TOML file of per-stage flags: [scene], [sfm], [geometry],
    /// [texture] tables, keys the stages' long flags (iterations = 300)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Ground-truth poses from CAPTURE/gt.json: no sfm stage (for
    /// evaluating geometry and texture alone)
    #[arg(long)]
    pub gt: bool,
    /// Redo every stage even where its outputs exist
    #[arg(long)]
    pub force: bool,
}

pub fn run_all(g: &Globals, a: RunArgs) -> Result<()> {
    let config = match &a.config {
        Some(p) => run::Config::load(p)?,
        None => run::Config::default(),
    };
    let source = match (a.capture, a.preset) {
        (Some(c), _) => run::Source::Capture(c),
        (None, Some(p)) => run::Source::Preset(p),
        (None, None) => anyhow::bail!("give a CAPTURE folder or --preset"),
    };
    println!("{}", run::run(&g.context(&a.output), &source, &config, &run::Options { gt: a.gt, force: a.force })?);
    Ok(())
}
