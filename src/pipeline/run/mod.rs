//! The whole pipeline into one output folder, as a mapping team runs it:
//! (a generated capture, from a preset,) sfm, geometry (which makes its
//! priors) and texture, each with its own options. A stage whose outputs
//! were made from these very inputs (its fingerprint says so) is reused,
//! so an interrupted run picks up at the stage it was in (and geometry
//! resumes from its checkpoint); `force` redoes them all from scratch
//! (matching and geometry's checkpoint included). Writes `report.json` and
//! the self-contained `report.html`.

mod config;
mod html;
mod stages;

pub use config::Config;
pub use stages::{Measured, StageReport};

use super::eval::{score_mesh, score_model, MeshScores, PoseScores};
use super::fingerprint;
use super::posed::Poses;
use super::{geometry, scene, sfm, texture, Context};
use crate::scene::capture::Capture;
use anyhow::{bail, Context as _, Result};
use serde::Serialize;
use stages::{Stage, Steps};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the run maps.
pub enum Source {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json).
    Capture(PathBuf),
    /// A built-in synthetic capture, generated into the output folder's
    /// `capture/` first.
    Preset(String),
}

#[derive(Clone, Copy, Debug, Default)]
pub struct Options {
    /// Ground-truth poses from the capture's gt.json: no sfm stage.
    pub gt: bool,
    /// Redo every stage even where its outputs exist.
    pub force: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub capture: PathBuf,
    pub output: PathBuf,
    pub poses: Poses,
    pub config: Option<PathBuf>,
    pub seconds: f64,
    pub stages: Vec<StageReport>,
    pub artifacts: Artifacts,
    /// Null when the capture has no gt.json.
    pub metrics: Option<Metrics>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Artifacts {
    /// The COLMAP model (null with ground-truth poses).
    pub model: Option<PathBuf>,
    pub mesh: PathBuf,
    pub textured_mesh: PathBuf,
    pub report: PathBuf,
}

/// The run's outputs against the capture's ground truth, where it has it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Metrics {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poses: Option<Scored<PoseScores>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geometry: Option<Scored<MeshScores>>,
}

/// A score, or why it could not be made (a model of two images cannot be
/// aligned): the run's outputs stand regardless.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum Scored<T> {
    Score(T),
    Error { error: String },
}

/// Points sampled per mesh when the run scores its mesh (eval's default is
/// 200 000; half keeps this a few seconds on two cores).
const SCORE_SAMPLES: usize = 100_000;

/// Runs every stage into the context's output folder.
pub fn run(ctx: &Context, source: &Source, config: &Config, o: &Options) -> Result<Report> {
    let started = Instant::now();
    let out = ctx.out();
    // Every stage's options before the first runs.
    config.validate()?;
    let capture = match source {
        Source::Capture(c) => c.clone(),
        Source::Preset(_) => out.join("capture"),
    };
    if let Source::Preset(p) = source {
        config.scene.spec(&scene::Spec::Preset(p))?;
    } else if !capture.is_dir() {
        bail!("{}: no such capture folder", capture.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create the output folder", out.display()))?;
    let count = usize::from(matches!(source, Source::Preset(_))) + usize::from(!o.gt) + 2;
    let mut steps = Steps::new(count, o.force, started);
    let there = |files: &[&str]| files.iter().all(|f| out.join(f).is_file());
    if let Source::Preset(p) = source {
        let sctx = ctx.sibling(&capture);
        let spec = scene::Spec::Preset(p);
        let want = scene::fingerprint(&sctx, &spec, &config.scene)?;
        let path = capture.join(fingerprint::FILE);
        let stage = Stage { path: &path, want: &want, present: capture.join("gt.json").is_file(), report: None };
        steps.step("scene", stage, &mut || {
            let r = scene::run(&sctx, &spec, &config.scene)?;
            log::info!("{r}");
            Ok(())
        })?;
    }
    // Every image, mask and request file, before the first mapping stage:
    // a bad file fails the run now, not hours in.
    let cap = Capture::open(&capture)?;
    ctx.verify(&cap)?;
    if !o.gt {
        super::matches::check_inputs(&cap, &config.sfm.matching)?;
    }
    geometry::check_gpu(ctx.gpu()?, &config.geometry)?;
    texture::check_gpu(ctx.gpu()?, &config.texture)?;
    let poses = if o.gt { Poses::Gt } else { Poses::Sfm };
    if !o.gt {
        let s = sfm::Options { rematch: config.sfm.rematch || o.force, ..config.sfm.clone() };
        let (want, path) = (sfm::fingerprint(ctx, &cap, &s)?, sfm::fingerprint_path(out));
        let stage =
            Stage { path: &path, want: &want, present: there(&["sfm/images.txt", "sfm/cameras.txt", "sfm/points3D.txt"]), report: None };
        steps.step("sfm", stage, &mut || {
            let r = sfm::run(ctx, &cap, &s)?;
            log::info!("{r}");
            Ok(())
        })?;
    }
    // Redo means from scratch: not from geometry's checkpoint.
    let g = geometry::Options { force: config.geometry.force || o.force, ..config.geometry.clone() };
    let (want, path) = (geometry::fingerprint(ctx, &cap, poses, &g)?, out.join("geometry").join(fingerprint::FILE));
    let report = Some(out.join("geometry/report.json"));
    let stage = Stage { path: &path, want: &want, present: there(&["geometry/mesh.ply", "geometry/report.json"]), report };
    steps.step("geometry", stage, &mut || {
        let r = geometry::run(ctx, &cap, poses, &g)?;
        log::info!("{r}");
        Ok(())
    })?;
    let (want, path) = (texture::fingerprint(ctx, &cap, poses, &config.texture)?, out.join("texture").join(fingerprint::FILE));
    let present = there(&["texture/mesh.glb", "texture/appearance.json", "texture/report.json"]);
    let stage = Stage { path: &path, want: &want, present, report: Some(out.join("texture/report.json")) };
    steps.step("texture", stage, &mut || {
        let r = texture::run(ctx, &cap, poses, &config.texture)?;
        log::info!("{r}");
        Ok(())
    })?;
    let report = Report {
        metrics: score(&capture, out, o.gt),
        capture: capture.clone(),
        output: out.to_path_buf(),
        poses,
        config: config.path.clone(),
        seconds: started.elapsed().as_secs_f64(),
        stages: steps.reports(&out.join("report.json")),
        artifacts: Artifacts {
            model: (!o.gt).then(|| out.join("sfm")),
            mesh: out.join("geometry/mesh.ply"),
            textured_mesh: out.join("texture/mesh.glb"),
            report: out.join("report.html"),
        },
    };
    let value = serde_json::to_value(&report)?;
    crate::io::write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    html::write_html(out, &capture, &value)?;
    Ok(report)
}

/// The SfM poses and the mesh (moved into the true frame by the SfM
/// cameras) against the capture's gt.json and mesh_gt.ply, where it has
/// them. The texture's held-out scores are in its own report.
fn score(capture: &Path, out: &Path, gt_poses: bool) -> Option<Metrics> {
    let gt = capture.join("gt.json");
    if !gt.is_file() {
        return None;
    }
    fn scored<T>(what: &str, r: Result<T>) -> Scored<T> {
        r.map_or_else(
            |e| {
                log::warn!("cannot score the {what}: {e:#}");
                Scored::Error { error: format!("{e:#}") }
            },
            Scored::Score,
        )
    }
    let model = out.join("sfm");
    let mut m = Metrics::default();
    if !gt_poses {
        m.poses = Some(scored("poses", score_model(&gt, &model)));
    }
    let gt_mesh = capture.join("mesh_gt.ply");
    if gt_mesh.is_file() {
        // The mesh lies in the frame of the poses the field refined, where it did.
        let frame = super::geometry::poses::frame(out);
        let align = (!gt_poses).then(|| (frame.as_path(), gt.clone()));
        m.geometry = Some(scored("mesh", score_mesh(&out.join("geometry/mesh.ply"), &gt_mesh, align, SCORE_SAMPLES, 0.05)));
    }
    Some(m)
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        let ran: Vec<&str> = self.stages.iter().filter(|s| s.status == stages::Status::Ran).map(|s| s.name).collect();
        writeln!(
            f,
            "{} in {:.0} s (ran: {}) -> {}",
            self.output.display(),
            self.seconds,
            if ran.is_empty() { "nothing, every stage's outputs reused".to_string() } else { ran.join(", ") },
            self.artifacts.textured_mesh.display()
        )?;
        write!(f, "report: {}", self.artifacts.report.display())
    }
}
