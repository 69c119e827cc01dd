//! The sfm stage: the match stage's outputs (made first when missing or
//! made from other options, pairs or images), then incremental mapping
//! with bundle adjustment. Writes a COLMAP text model in `sfm/` (with
//! `points3D.ply` and, by default, the PINHOLE cube-face rig in
//! `sfm/cubemap/`), further components of the pair graph in
//! `sfm_components/1`, `2`, ..., `transforms.json` and `sfm_report.json`.

mod model;

use super::fingerprint::{self, Fingerprint, Standing};
use super::matches::{self, files::TwoView, Outcome};
use super::Context;
use crate::export::colmap;
use crate::gpu::GpuContext;
use crate::scene::camera::Erp;
use crate::scene::capture::Capture;
use crate::scene::colmap::ColmapModel;
use crate::sfm::external;
use crate::sfm::mapper::{self, MapperOptions, MapperStats, PairBearings, PairGeometry, Reconstruction};
use crate::sfm::{bundle, tracks};
use anyhow::{bail, Context as _, Result};
use model::{adjustment_seconds, colmap_model, colour_points, ModelStats};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    #[command(flatten)]
    #[serde(flatten)]
    pub matching: matches::Options,
    /// Match every pair again even when OUT already holds the matches of
    /// these options, pairs and images (and not from OUT/pair_cache or
    /// OUT/feature_cache: implies --fresh).
    #[arg(long)]
    pub rematch: bool,
    /// Cube face size of the PINHOLE rig export in OUT/sfm/cubemap (0: no export) [default: width / 4].
    #[arg(long)]
    pub cubemap_size: Option<u32>,
}

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    pub fn validate(&self) -> Result<()> {
        if let Some(s) = self.matching.shard {
            bail!(
                "--shard {}/{}: sharding is for `im360-gpu match`; run the shards with `match`, then `sfm` (or `run`) without --shard",
                s.index,
                s.count
            );
        }
        if let Some(s) = self.cubemap_size.filter(|s| *s > 0) {
            super::options::in_range("--cubemap-size", s, 16..=16384, "pixels (0: no rig export)")?;
            // One panorama's six faces at a time, and their PNGs.
            crate::memory::check_host(&format!("--cubemap-size {s}"), Some(6 * s as u64 * s as u64 * 12), "give a smaller face")?;
        }
        self.matching.validate()
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub images: usize,
    pub registered: usize,
    /// Images of the capture not in the main model.
    pub unregistered: Vec<String>,
    /// Images registered in each model (the main one first).
    pub models: Vec<usize>,
    /// Connected components of the verified pairs' graph, by image name.
    pub components: Vec<Vec<String>>,
    pub points: usize,
    pub observations: usize,
    pub mean_track_length: f64,
    pub reprojection_error_deg: f64,
    pub reprojection_error_px: f64,
    pub median_reprojection_error_deg: f64,
    pub mapper: MapperStats,
    /// Verified pairs whose rotation contradicts most loops they close.
    pub vetoed_pairs: Vec<[String; 2]>,
    pub pure_rotation_pairs: usize,
    /// `mapper.from_pairs` by name: the doorways a model was joined across.
    pub registered_from_pairs: Vec<FromPair>,
    /// Where the matches came from.
    pub matches: MatchSource,
    pub seconds: Seconds,
    /// The match stage's report, when this run matched.
    #[serde(skip)]
    pub matching: Option<matches::Report>,
    #[serde(skip)]
    pub model: PathBuf,
}

/// Whether sfm matched, and why.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MatchSource {
    /// The output folder held the match stage's outputs for these options, pairs and images.
    Reused,
    /// There were none (or `--rematch`): matched.
    Matched,
    /// The folder's matches were made with other options, pairs or images: matched again.
    Stale,
}

#[derive(Clone, Debug, Serialize)]
pub struct FromPair {
    pub image: String,
    pub from: String,
    pub scale_from: mapper::ScaleSource,
    pub support: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Seconds {
    pub matching: f64,
    pub mapping: f64,
    pub writing: f64,
    pub local_adjustments: f64,
    pub global_adjustments: f64,
}

/// What sfm's outputs depend on: the capture, the mapper's options and the matches'.
pub fn fingerprint(ctx: &Context, cap: &Capture, o: &Options) -> Result<Fingerprint> {
    let mut ignore: Vec<String> = super::options::keys::<matches::Options>();
    ignore.push("rematch".into());
    let options = fingerprint::options_hash(o, &ignore.iter().map(String::as_str).collect::<Vec<_>>());
    let m = matches::files::fingerprint(ctx, &o.matching, cap)?;
    Ok(Fingerprint::new(ctx, cap, options, [("matches".to_string(), m.id)].into()))
}

/// Where sfm writes its fingerprint.
pub fn fingerprint_path(out: &Path) -> PathBuf {
    out.join("sfm").join(fingerprint::FILE)
}

/// Maps `cap` into the context's output folder, matching first where needed.
pub fn run(ctx: &Context, cap: &Capture, o: &Options) -> Result<Report> {
    o.validate()?;
    let t0 = Instant::now();
    let want = fingerprint(ctx, cap, o)?;
    let (matches, matching) = ensure_matches(ctx, cap, o)?;
    let t_match = t0.elapsed().as_secs_f64();
    let out = ctx.out();
    want.begin(&fingerprint_path(out))?;
    let size = cap.size()?;
    let erp = Erp::new(size.0, size.1);
    let trk = tracks::load(&out.join("tracks.txt"), &cap.names)?;
    let (pairs, rotations) = load_two_view(&out.join("two_view.json"), &cap.names)?;
    // Wrong pairs in well-connected rooms contradict the loops they close.
    let (pairs, vetoed) = mapper::veto_inconsistent_pairs(&pairs, 5.0);
    for g in &vetoed {
        log::warn!(
            "{} - {}: verified, but its rotation contradicts most loops it closes (a symmetric view matched the wrong way round?); not mapped",
            cap.names[g.a],
            cap.names[g.b]
        );
    }
    let t1 = Instant::now();
    let models = map(ctx, cap, erp, &trk, &pairs, o)?;
    let t_map = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let (model, stats) = write_models(ctx, cap, erp, &trk, &models, o)?;
    let rec = &models[0];
    let names = |v: &[usize]| v.iter().map(|&i| cap.names[i].clone()).collect::<Vec<_>>();
    let report = Report {
        images: cap.names.len(),
        registered: rec.registered(),
        unregistered: names(&(0..cap.names.len()).filter(|&i| rec.poses[i].is_none()).collect::<Vec<_>>()),
        models: models.iter().map(|m| m.registered()).collect(),
        components: rec.components.iter().map(|c| names(c)).collect(),
        points: model.points.len(),
        observations: stats.observations,
        mean_track_length: stats.mean_track_length,
        reprojection_error_deg: stats.mean_error_deg,
        reprojection_error_px: stats.mean_error_deg * erp.width as f64 / 360.0,
        median_reprojection_error_deg: stats.median_error_deg,
        mapper: rec.stats.clone(),
        vetoed_pairs: vetoed.iter().map(|g| [cap.names[g.a].clone(), cap.names[g.b].clone()]).collect(),
        pure_rotation_pairs: rotations,
        registered_from_pairs: rec
            .stats
            .from_pairs
            .iter()
            .map(|r| FromPair {
                image: cap.names[r.image].clone(),
                from: cap.names[r.from].clone(),
                scale_from: r.scale,
                support: r.support,
            })
            .collect(),
        matches,
        seconds: Seconds {
            matching: t_match,
            mapping: t_map,
            writing: t2.elapsed().as_secs_f64(),
            local_adjustments: adjustment_seconds(rec, false),
            global_adjustments: adjustment_seconds(rec, true),
        },
        matching,
        model: out.join("sfm"),
    };
    crate::io::write_atomic(&out.join("sfm_report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    want.write(&fingerprint_path(out))?;
    Ok(report)
}

/// The match stage's outputs for these options, pairs and images: reused
/// when the folder holds them, made (or remade) otherwise.
fn ensure_matches(ctx: &Context, cap: &Capture, o: &Options) -> Result<(MatchSource, Option<matches::Report>)> {
    let out = ctx.out();
    let have = out.join("tracks.txt").is_file() && out.join("two_view.json").is_file();
    let standing = matches::standing(ctx, cap, &o.matching)?;
    if !o.rematch && have && standing == Standing::Current {
        log::info!("reusing the matches in {} (--rematch to redo them)", out.display());
        return Ok((MatchSource::Reused, None));
    }
    let stale = have && !o.rematch;
    if stale {
        let why = match standing {
            Standing::Stale(why) => why,
            _ => "were left by a stopped run".into(),
        };
        log::info!("the matches in {} {why}: matching (pairs and features from its caches where they still hold)", out.display());
    }
    let m = matches::Options { fresh: o.matching.fresh || o.rematch, ..o.matching.clone() };
    match matches::run(ctx, cap, &m)? {
        Outcome::Matched(r) => {
            log::info!("{r}");
            Ok((if stale { MatchSource::Stale } else { MatchSource::Matched }, Some(*r)))
        }
        Outcome::Shard(_) => unreachable!("sfm refuses --shard"),
    }
}

/// The verified pairs, and how many were left out as pure rotations.
fn load_two_view(path: &Path, names: &[String]) -> Result<(Vec<PairGeometry>, usize)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let list: Vec<TwoView> = serde_json::from_str(&text).with_context(|| format!("{}: not a list of verified pairs", path.display()))?;
    let idx = |n: &str| names.iter().position(|x| x == n).with_context(|| format!("{}: unknown image {n:?}", path.display()));
    let (mut out, mut rotations) = (vec![], 0);
    for p in list {
        if p.pure_rotation {
            rotations += 1;
            log::warn!("{} - {}: the cameras only turned (or moved too little), so the pair gives no relative pose to map from", p.a, p.b);
            continue;
        }
        out.push(PairGeometry { a: idx(&p.a)?, b: idx(&p.b)?, rel: p.b_from_a.pose(), support: p.support });
    }
    if out.is_empty() && rotations > 0 {
        bail!(
            "{}: the only verified pairs ({rotations}) are pure rotations (cameras that turned without moving), which give no depth; \
             capture panoramas from different positions",
            path.display()
        );
    }
    if out.is_empty() {
        bail!("{}: no pair of images was verified, so nothing can be mapped; check the images overlap, or give --pairs", path.display());
    }
    Ok((out, rotations))
}

/// Every component of the pair graph that could be mapped, the largest first.
fn map(ctx: &Context, cap: &Capture, erp: Erp, trk: &[tracks::Track], pairs: &[PairGeometry], o: &Options) -> Result<Vec<Reconstruction>> {
    let matches: Vec<PairBearings> = external::load_dir(&ctx.out().join("matches"), &cap.names, (erp.width, erp.height))?
        .into_iter()
        .map(|p| PairBearings {
            a: p.a,
            b: p.b,
            matches: p
                .matches
                .iter()
                .map(|m| (erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64), erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64)))
                .collect(),
        })
        .collect();
    let g = ctx.gpu()?;
    let bar = ctx.bar(cap.names.len(), "mapping [{bar:30}] {pos}/{len} registered, {elapsed}");
    let opts = MapperOptions { progress: Some(bar.clone()), levelled: !o.matching.no_upright, ..Default::default() };
    let models = mapper::run_components(cap.names.len(), erp, trk, pairs, &matches, &opts, bundle::Backend::Gpu(g))?;
    bar.finish_and_clear();
    for r in models.iter().flat_map(|m| &m.stats.adjustments) {
        log::debug!(
            "{} bundle adjustment: {} cameras, {} points, {} observations, {} iterations in {:.3} s",
            if r.global { "global" } else { "local" },
            r.cameras,
            r.points,
            r.observations,
            r.iterations,
            r.seconds
        );
    }
    if models.is_empty() {
        bail!("no component of the pair graph could be mapped");
    }
    Ok(models)
}

/// Further components into `sfm_components/K`, then the main model with
/// its point cloud, `transforms.json` and the cube-face rig.
fn write_models(
    ctx: &Context,
    cap: &Capture,
    erp: Erp,
    trk: &[tracks::Track],
    models: &[Reconstruction],
    o: &Options,
) -> Result<(ColmapModel, ModelStats)> {
    let out = ctx.out();
    // Further components become further models, as COLMAP does: OUT/sfm_components/1, 2, ...
    for (k, m) in models.iter().enumerate().skip(1) {
        let (mut model, _) = colmap_model(m, trk, &cap.names, erp);
        colour_points(&mut model, cap)?;
        colmap::write_text(&out.join("sfm_components").join(k.to_string()), &model)?;
    }
    let rec = &models[0];
    warn_unmapped(cap, models, out);
    let (mut model, stats) = colmap_model(rec, trk, &cap.names, erp);
    colour_points(&mut model, cap)?;
    colmap::write_text(&out.join("sfm"), &model)?;
    let cloud: Vec<([f32; 3], [u8; 3])> = model.points.iter().map(|p| (p.xyz.map(|v| v as f32), p.rgb)).collect();
    crate::export::ply::write_points(&out.join("sfm").join("points3D.ply"), &cloud)?;
    let frames: Vec<(PathBuf, crate::scene::camera::Pose)> = model
        .images
        .iter()
        .map(|im| {
            let i = im.id as usize - 1;
            (std::fs::canonicalize(&cap.images[i]).unwrap_or_else(|_| cap.images[i].clone()), im.pose)
        })
        .collect();
    crate::export::transforms::write(&out.join("transforms.json"), erp.width, erp.height, &frames)?;
    let face_size = o.cubemap_size.unwrap_or_else(|| crate::resample::erp_to_cubemap::default_face_size(erp.width));
    if face_size > 0 {
        write_rig(ctx.gpu()?, cap, &model, erp, face_size, &out.join("sfm").join("cubemap"))?;
    }
    Ok((model, stats))
}

fn write_rig(g: &GpuContext, cap: &Capture, model: &ColmapModel, erp: Erp, face_size: u32, dir: &Path) -> Result<()> {
    crate::export::cubemap_rig::write(dir, model, erp, face_size, |name| {
        let i = cap.names.iter().position(|n| n == name).expect("model images come from the capture");
        let (img, masked) = cap.load(i)?;
        crate::resample::erp_to_cubemap::gpu(g, &img, face_size, masked)
    })
}

/// Warns of the pair graph's components and the images left out of the main model.
fn warn_unmapped(cap: &Capture, models: &[Reconstruction], out: &Path) {
    let rec = &models[0];
    if rec.components.len() > 1 {
        for (k, c) in rec.components.iter().enumerate() {
            let names: Vec<&str> = c.iter().map(|&i| cap.names[i].as_str()).collect();
            log::warn!("pair graph component {} of {}: {} images: {}", k + 1, rec.components.len(), c.len(), names.join(" "));
        }
    }
    let unregistered: Vec<&str> = (0..cap.names.len()).filter(|&i| rec.poses[i].is_none()).map(|i| cap.names[i].as_str()).collect();
    if !unregistered.is_empty() {
        let more = match models.len() {
            1 => String::new(),
            n => format!(" ({} more models in {})", n - 1, out.join("sfm_components").display()),
        };
        log::warn!("{} images are not in the main model: {}{more}", unregistered.len(), unregistered.join(" "));
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "registered {}/{} images, {} points (mean track length {:.2}), reprojection error {:.3} deg ({:.2} px); \
             {} local and {} global bundle adjustments; matching {:.1} s, mapping {:.1} s -> {}",
            self.registered,
            self.images,
            self.points,
            self.mean_track_length,
            self.reprojection_error_deg,
            self.reprojection_error_px,
            self.mapper.local_adjustments,
            self.mapper.global_adjustments,
            self.seconds.matching,
            self.seconds.mapping,
            self.model.display()
        )
    }
}
