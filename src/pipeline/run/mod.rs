//! The whole pipeline into one output folder, as a mapping team runs it:
//! (a generated capture, from a preset,) sfm, geometry (which makes its
//! priors) and texture, each with its own options. A stage whose outputs
//! are already there is skipped, so an interrupted run picks up at the
//! stage it was in (and geometry resumes from its checkpoint); `force`
//! redoes them all from scratch (matching and geometry's checkpoint
//! included). Writes `report.json` and the self-contained `report.html`.

mod config;
mod html;
mod stages;

pub use config::Config;
pub use stages::{Measured, StageReport};

use super::eval::{score_mesh, score_model, MeshScores, PoseScores};
use super::posed::Poses;
use super::{geometry, scene, sfm, texture, Context};
use crate::scene::capture::Capture;
use anyhow::{bail, Context as _, Result};
use serde::Serialize;
use stages::Steps;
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
    if let Source::Preset(p) = source {
        let sctx = ctx.sibling(&capture);
        steps.step("scene", capture.join("gt.json").is_file(), None, &mut || {
            log::info!("{}", scene::run(&sctx, &scene::Spec::Preset(p), &config.scene)?);
            Ok(())
        })?;
    }
    // Every image's header, before the first mapping stage: a bad file
    // fails the run now, not hours in.
    let cap = Capture::open(&capture)?;
    let poses = if o.gt { Poses::Gt } else { Poses::Sfm };
    if !o.gt {
        let done = out.join("sfm/images.txt").is_file() && out.join("sfm/cameras.txt").is_file();
        let s = sfm::Options { rematch: config.sfm.rematch || o.force, ..config.sfm.clone() };
        steps.step("sfm", done, None, &mut || {
            log::info!("{}", sfm::run(ctx, &cap, &s)?);
            Ok(())
        })?;
    }
    let g_report = out.join("geometry/report.json");
    let done = out.join("geometry/mesh.ply").is_file() && g_report.is_file();
    // Redo means from scratch: not from geometry's checkpoint.
    let g = geometry::Options { force: config.geometry.force || o.force, ..config.geometry.clone() };
    steps.step("geometry", done, Some(g_report), &mut || {
        log::info!("{}", geometry::run(ctx, &cap, poses, &g)?);
        Ok(())
    })?;
    let t_report = out.join("texture/report.json");
    let done = ["texture/mesh.glb", "texture/appearance.json", "texture/report.json"].iter().all(|f| out.join(f).is_file());
    steps.step("texture", done, Some(t_report), &mut || {
        log::info!("{}", texture::run(ctx, &cap, poses, &config.texture)?);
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
        let align = (!gt_poses).then(|| (model.as_path(), gt.clone()));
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
            if ran.is_empty() { "nothing, all outputs present".to_string() } else { ran.join(", ") },
            self.artifacts.textured_mesh.display()
        )?;
        write!(f, "report: {}", self.artifacts.report.display())
    }
}
