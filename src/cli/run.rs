//! `im360-gpu run`: the whole pipeline into one output folder, as a mapping
//! team runs it: (the synthetic capture, with `--preset`), `sfm`,
//! `geometry` (which makes its priors) and `texture`, each with its own
//! defaults. A stage whose outputs are already there is skipped, so an
//! interrupted run picks up at the stage it was in (and `geometry` resumes
//! from its checkpoint); `--force` redoes them all from scratch (matching
//! and geometry's checkpoint included).
//!
//! The config file mirrors every stage's flags: a TOML table per stage
//! (`[scene]`, `[sfm]`, `[geometry]`, `[texture]`) whose keys are that
//! stage's long flags without the dashes, parsed by the stage's own
//! parser, so a typo is the stage's own error, named with the file.

use super::{geometry, scene, sfm, texture};
use anyhow::{bail, Context, Result};
use clap::{Args, CommandFactory, FromArgMatches, Parser};
use im360::gpu::GpuOptions;
use im360::io::write_atomic;
use im360::memory;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// Wraps a stage's `clap::Args` so that it parses alone.
#[derive(Parser)]
struct Stage<T: Args> {
    #[command(flatten)]
    args: T,
}

/// Flags set by `run` itself, which a config may not set again.
const RESERVED: &[&str] = &["output", "out", "capture", "gt", "preset", "spec"];

/// `--key=value` per entry of `table`, booleans as a bare flag (or
/// nothing when false).
fn config_flags(config: &Path, stage: &str, table: Option<&toml::Value>) -> Result<Vec<OsString>> {
    let Some(table) = table else { return Ok(Vec::new()) };
    let t = table.as_table().with_context(|| format!("{}: [{stage}] must be a table of flags", config.display()))?;
    let mut out = Vec::new();
    for (k, v) in t {
        if RESERVED.contains(&k.as_str()) {
            bail!("{}: [{stage}] {k}: `run` sets this itself (from its own arguments); remove it", config.display());
        }
        match v {
            toml::Value::Boolean(true) => out.push(format!("--{k}").into()),
            toml::Value::Boolean(false) => {}
            toml::Value::String(s) => out.push(format!("--{k}={s}").into()),
            toml::Value::Integer(_) | toml::Value::Float(_) => out.push(format!("--{k}={v}").into()),
            _ => bail!("{}: [{stage}] {k}: give a number, a string or true/false", config.display()),
        }
    }
    Ok(out)
}

fn parse_stage<T: Args>(stage: &'static str, mut argv: Vec<OsString>, flags: Vec<OsString>, config: Option<&Path>) -> Result<T> {
    argv.insert(0, stage.into());
    argv.extend(flags);
    let cmd = Stage::<T>::command().name(stage);
    let m = cmd.try_get_matches_from(&argv).map_err(|e| {
        let what = e.render().to_string();
        let first = what.lines().next().unwrap_or("invalid flags").trim_start_matches("error: ").to_string();
        match config {
            Some(c) => anyhow::anyhow!("{}: [{stage}]: {first}", c.display()),
            None => anyhow::anyhow!("{stage}: {first}"),
        }
    })?;
    Ok(Stage::<T>::from_arg_matches(&m)?.args)
}

struct StageRun {
    name: &'static str,
    ran: bool,
    seconds: f64,
    peak_rss: Option<u64>,
    /// Resident memory when the stage began, after freed heap went back.
    start_rss: Option<u64>,
    report: Option<PathBuf>,
}

fn read_report(path: &Option<PathBuf>) -> serde_json::Value {
    path.as_ref()
        .and_then(|p| std::fs::read_to_string(p).ok())
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null)
}

pub fn run(gpu: &GpuOptions, a: RunArgs) -> Result<()> {
    let started = Instant::now();
    let config: toml::Table = match &a.config {
        None => toml::Table::new(),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read the config", p.display()))?;
            text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("{}: not TOML: {}", p.display(), e.message()))?
        }
    };
    let cfg = a.config.as_deref();
    let known = ["scene", "sfm", "geometry", "texture"];
    if let Some(k) = config.keys().find(|k| !known.contains(&k.as_str())) {
        bail!("{}: [{k}] is no stage of `run` (tables: scene, sfm, geometry, texture)", cfg.expect("keys come from a file").display());
    }
    let flags = |stage: &str| config_flags(cfg.unwrap_or(Path::new("")), stage, config.get(stage));
    let out = a.output.clone();
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create the output folder", out.display()))?;
    let mut stages = Vec::new();
    let count = usize::from(a.preset.is_some()) + usize::from(!a.gt) + 2;
    let mut step = |name: &'static str, done: bool, report: Option<PathBuf>, f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
        let t0 = Instant::now();
        let ran = a.force || !done;
        let k = stages.len() + 1;
        // Each stage's peak stands on what the earlier ones still hold, not
        // on what they freed.
        memory::release_freed_heap();
        let windowed = memory::reset_peak_rss();
        let start_rss = memory::rss();
        if ran {
            eprintln!("== [{k}/{count}] {name} ({:.0} s into the run)", started.elapsed().as_secs_f64());
            f().with_context(|| format!("`run` stopped in its {name} stage (run it again to resume there)"))?;
        } else {
            eprintln!("== [{k}/{count}] {name}: outputs present, skipped (--force redoes it)");
        }
        let peak_rss = if ran && windowed { memory::peak_rss() } else { None };
        let start_rss = if ran { start_rss } else { None };
        stages.push(StageRun { name, ran, seconds: t0.elapsed().as_secs_f64(), peak_rss, start_rss, report });
        Ok(())
    };
    // Parse every stage's flags before the first runs: a config error
    // should not surface an hour in.
    let capture = match (&a.capture, &a.preset) {
        (Some(c), _) => c.clone(),
        (None, Some(_)) => out.join("capture"),
        (None, None) => bail!("give a CAPTURE folder or --preset"),
    };
    let scene_args = match &a.preset {
        Some(p) => {
            let argv = vec!["--preset".into(), p.into(), "-o".into(), capture.clone().into()];
            Some(parse_stage::<scene::SceneArgs>("scene", argv, flags("scene")?, cfg)?)
        }
        None => None,
    };
    let sfm_args = if a.gt {
        None
    } else {
        Some(parse_stage::<sfm::SfmArgs>("sfm", vec![capture.clone().into(), "-o".into(), out.clone().into()], flags("sfm")?, cfg)?)
    };
    let gt_flag: Vec<OsString> = if a.gt { vec!["--gt".into()] } else { Vec::new() };
    let stage_argv = || -> Vec<OsString> {
        let mut v: Vec<OsString> = vec![out.clone().into(), "--capture".into(), capture.clone().into()];
        v.extend(gt_flag.iter().cloned());
        v
    };
    let mut geometry_args = parse_stage::<geometry::GeometryArgs>("geometry", stage_argv(), flags("geometry")?, cfg)?;
    let mut sfm_args = sfm_args;
    if a.force {
        // Redo means from scratch: not from geometry's checkpoint, nor
        // from the matches an earlier sfm left.
        geometry_args.force = true;
        if let Some(s) = sfm_args.as_mut() {
            s.rematch = true;
        }
    }
    let mut geometry_args = Some(geometry_args);
    let mut texture_args = Some(parse_stage::<texture::TextureArgs>("texture", stage_argv(), flags("texture")?, cfg)?);
    if let Some(s) = scene_args {
        let mut s = Some(s);
        let done = capture.join("gt.json").is_file();
        step("scene", done, None, &mut || scene::run(gpu, s.take().expect("runs once")))?;
    } else if !capture.is_dir() {
        bail!("{}: no such capture folder", capture.display());
    } else {
        // Every image's header, before the first stage: a bad file fails
        // the run now, not hours in.
        im360::scene::capture::Capture::open(&capture)?;
    }
    if let Some(s) = sfm_args {
        let mut s = Some(s);
        let done = out.join("sfm/images.txt").is_file() && out.join("sfm/cameras.txt").is_file();
        step("sfm", done, None, &mut || sfm::run(gpu, s.take().expect("runs once")))?;
    }
    let g_report = out.join("geometry/report.json");
    let done = out.join("geometry/mesh.ply").is_file() && g_report.is_file();
    step("geometry", done, Some(g_report), &mut || geometry::run(gpu, geometry_args.take().expect("runs once")))?;
    let t_report = out.join("texture/report.json");
    let done = ["texture/mesh.glb", "texture/appearance.json", "texture/report.json"].iter().all(|f| out.join(f).is_file());
    step("texture", done, Some(t_report), &mut || texture::run(gpu, texture_args.take().expect("runs once")))?;
    let metrics = score(&capture, &out, a.gt)?;
    // A skipped stage keeps the time and memory of the run that made its
    // outputs, so a report rewritten by a later run still says what each
    // stage cost.
    let previous = read_report(&Some(out.join("report.json")));
    let earlier = |name: &str| {
        previous["stages"].as_array()?.iter().find(|p| p["name"] == name && p["measured_in"] != serde_json::Value::Null).cloned()
    };
    let report = serde_json::json!({
        "capture": capture,
        "output": out,
        "poses": if a.gt { "gt" } else { "sfm" },
        "config": a.config,
        "seconds": started.elapsed().as_secs_f64(),
        "stages": stages.iter().map(|s| {
            let before = if s.ran { None } else { earlier(s.name) };
            serde_json::json!({
                "name": s.name,
                "status": if s.ran { "ran" } else { "skipped" },
                "seconds": before.as_ref().map_or(s.seconds.into(), |p| p["seconds"].clone()),
                "peak_rss_bytes": before.as_ref().map_or(s.peak_rss.into(), |p| p["peak_rss_bytes"].clone()),
                "start_rss_bytes": before.as_ref().map_or(s.start_rss.into(), |p| p["start_rss_bytes"].clone()),
                // "this run", "an earlier run" (a skipped stage's figures,
                // carried), or null (skipped, and no report said what it cost).
                "measured_in": if s.ran { "this run".into() } else { before.as_ref().map_or(serde_json::Value::Null, |_| "an earlier run".into()) },
                "report": read_report(&s.report),
            })
        }).collect::<Vec<_>>(),
        "artifacts": {
            "model": if a.gt { serde_json::Value::Null } else { out.join("sfm").display().to_string().into() },
            "mesh": out.join("geometry/mesh.ply"),
            "textured_mesh": out.join("texture/mesh.glb"),
            "report": out.join("report.html"),
        },
        "metrics": metrics,
    });
    write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    super::report::write_html(&out, &capture, &report)?;
    let ran: Vec<&str> = stages.iter().filter(|s| s.ran).map(|s| s.name).collect();
    println!(
        "{} in {:.0} s (ran: {}) -> {}",
        out.display(),
        started.elapsed().as_secs_f64(),
        if ran.is_empty() { "nothing, all outputs present".to_string() } else { ran.join(", ") },
        out.join("texture/mesh.glb").display()
    );
    println!("report: {}", out.join("report.html").display());
    Ok(())
}

/// Points sampled per mesh when `run` scores its mesh (eval's default is
/// 200 000; half keeps this a few seconds on two cores).
const SCORE_SAMPLES: usize = 100_000;

/// The run's outputs against the capture's ground truth (gt.json, and
/// mesh_gt.ply beside it), where it has them: the SfM poses, and the mesh
/// (moved into the true frame by the SfM cameras). The texture's held-out
/// scores are in its own report.
fn score(capture: &Path, out: &Path, gt_poses: bool) -> Result<serde_json::Value> {
    let gt = capture.join("gt.json");
    if !gt.is_file() {
        return Ok(serde_json::Value::Null);
    }
    // A score that cannot be made (a model of two images cannot be
    // aligned) is reported as such: the run's outputs stand regardless.
    let scored = |what: &str, r: Result<serde_json::Value>| {
        r.unwrap_or_else(|e| {
            log::warn!("cannot score the {what}: {e:#}");
            serde_json::json!({ "error": format!("{e:#}") })
        })
    };
    let mut m = serde_json::Map::new();
    let model = out.join("sfm");
    if !gt_poses {
        m.insert("poses".into(), scored("poses", super::eval::score_model(&gt, &model)));
    }
    let gt_mesh = capture.join("mesh_gt.ply");
    if gt_mesh.is_file() {
        let align = (!gt_poses).then(|| (model.as_path(), gt.clone()));
        let r = super::eval::score_mesh(&out.join("geometry/mesh.ply"), &gt_mesh, align, SCORE_SAMPLES, 0.05);
        m.insert("geometry".into(), scored("mesh", r));
    }
    Ok(m.into())
}
