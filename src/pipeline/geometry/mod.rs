//! The geometry stage: the neural SDF trained on the posed panoramas'
//! rays (with depth and normal priors, made by the priors stage when the
//! output folder has none), then marching cubes: `geometry/mesh.ply` and
//! `geometry/report.json`. A checkpoint (`geometry/checkpoint.bin`) lets
//! an interrupted run resume.

mod mesh;
pub mod poses;
mod train;

use super::fingerprint::{self, Fingerprint, Standing};
use super::posed::{Posed, Poses};
use super::Context;
use crate::geometry::views::ViewKind;
use crate::scene::capture::Capture;
use crate::timing::Table;
use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::PathBuf;
use std::time::Instant;

/// Which poses the field refines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RefinePoses {
    /// SfM poses (gt.json's are the truth, and are never refined)
    Sfm,
    /// No pose is refined
    Off,
}

/// What the rays are drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Views {
    Cube,
    Erp,
}

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// Training steps
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// VolSDF beta at the first step, as a fraction of the bounds' longest
    /// side (it falls linearly to --beta-end at the last; docs/method.md
    /// has how the schedule was chosen)
    #[arg(long, default_value_t = 0.01)]
    pub beta_start: f32,
    /// VolSDF beta at the last step, as a fraction of the bounds' longest side
    #[arg(long, default_value_t = 0.0055)]
    pub beta_end: f32,
    /// Rays per step
    #[arg(long, default_value_t = 1024)]
    pub rays: usize,
    /// Samples per ray
    #[arg(long, default_value_t = 64)]
    pub samples: usize,
    /// What the rays are drawn from: the panoramas' six cube faces (as in the paper), or the ERP pixels
    #[arg(long, value_enum, default_value_t = Views::Cube)]
    pub views: Views,
    /// Cube face size, pixels (with --views cube)
    #[arg(long, default_value_t = 384)]
    pub face_size: u32,
    /// Width of the panoramas the rays are drawn from, downsampled 2x at a time (with --views erp)
    #[arg(long, default_value_t = 512)]
    pub ray_width: u32,
    /// Hash-grid levels (2 features each) and log2 of the entries per level
    #[arg(long, default_value_t = 16)]
    pub levels: u32,
    #[arg(long, default_value_t = 19)]
    pub log2_table: u32,
    /// Finest hash-grid resolution across the scene's bounds
    #[arg(long, default_value_t = 2048)]
    pub max_resolution: u32,
    /// Learning rate (Adam)
    #[arg(long, default_value_t = 1e-2)]
    pub lr: f32,
    /// Weight of the eikonal term
    #[arg(long, default_value_t = 0.1)]
    pub eikonal: f32,
    /// Marching-cubes voxel size, metres (scene units with SfM poses)
    #[arg(long, default_value_t = 0.04)]
    pub voxel: f32,
    /// Bounds: the cameras' box grown by this much, metres (and to the SfM points' 1st-99th percentiles), is
    /// what the priors search; the field and the mesh then span what the priors see within it
    #[arg(long, default_value_t = 3.0)]
    pub margin: f32,
    /// Imported priors instead of the built-in ones: DIR/depth/<image stem>.exr
    /// per panorama (channel Z, or the only channel: distance along each ray
    /// in scene units; 0, inf or NaN: none) and optionally
    /// DIR/normals/<image stem>.exr (R G B: world-space unit normal; zero:
    /// none), each a 2:1 ERP of any size. From a monocular network run
    /// elsewhere, or a synthetic capture's own folder for a check with exact
    /// priors. Without it: OUT/priors, made by `priors` first when missing
    #[arg(long, value_name = "DIR", conflicts_with = "no_priors")]
    pub priors: Option<PathBuf>,
    /// Train on colour alone (no depth or normal priors)
    #[arg(long)]
    pub no_priors: bool,
    #[command(flatten)]
    #[serde(flatten)]
    pub prior_settings: super::priors::Options,
    /// Weight of the depth term (L1 between rendered and prior depth)
    #[arg(long, default_value_t = 0.1)]
    pub depth_weight: f32,
    /// Weight of the normal term (L1 + 1 - cos between the SDF's normal at the prior's surface point and the prior normal)
    #[arg(long, default_value_t = 0.05)]
    pub normal_weight: f32,
    /// Weight of |SDF| at the prior's surface point
    #[arg(long, default_value_t = 0.1)]
    pub surface_weight: f32,
    /// Weight of the scale-and-shift-invariant depth term, fitted per patch of
    /// --patch x --patch rays (for imported priors of unknown scale, such as a
    /// monocular network's; 0: off)
    #[arg(long, default_value_t = 0.0)]
    pub ssi_weight: f32,
    #[arg(long, default_value_t = 8)]
    pub patch: usize,
    /// Sample each ray over an occupancy grid's stretches near the surface
    /// (and around its prior depth) instead of uniformly across the bounds
    #[arg(long)]
    pub occupancy: bool,
    /// Of each ray's samples, this many within --focus-width of its prior
    /// depth, the rest across the bounds (0: all across the bounds)
    #[arg(long, default_value_t = 0, conflicts_with = "occupancy")]
    pub focus_samples: usize,
    /// Half-width of the stretch around the prior depth, metres (scene units with SfM poses)
    #[arg(long, default_value_t = 0.2)]
    pub focus_width: f32,
    /// Occupancy grid cells along the bounds' longest side
    #[arg(long, default_value_t = 64)]
    pub occupancy_res: u32,
    /// Steps of uniform sampling before the first occupancy grid, and between its updates
    #[arg(long, default_value_t = 200)]
    pub occupancy_warmup: usize,
    #[arg(long, default_value_t = 100)]
    pub occupancy_every: usize,
    /// Learn a rigid correction of each panorama's pose with the field (the
    /// first panorama and the scale stay) and write the refined poses to
    /// OUT/geometry/poses, which the texture then uses. Experimental, off by
    /// default: on our own SfM poses it has made them worse so far
    /// (docs/geometry.md)
    #[arg(long, value_enum, default_value_t = RefinePoses::Off)]
    pub refine_poses: RefinePoses,
    /// Fraction of the steps before the pose corrections move
    #[arg(long, default_value_t = 0.5)]
    pub pose_start: f32,
    /// Steps between the pose corrections' Gauss-Newton steps
    #[arg(long, default_value_t = 10)]
    pub pose_every: usize,
    /// Keep the faces no camera sees (behind walls, outside the rooms); by
    /// default they are removed, as they are the field's guesses
    #[arg(long)]
    pub keep_unseen: bool,
    /// Leave open the holes that no camera sees through (by default they
    /// are closed: the field never saw what is there)
    #[arg(long)]
    pub keep_holes: bool,
    /// Drop mesh components with fewer faces than this
    #[arg(long, default_value_t = 200)]
    pub min_component: usize,
    /// Write a checkpoint every this many steps
    #[arg(long, default_value_t = 250)]
    pub checkpoint_every: usize,
    /// Start again instead of resuming from OUT/geometry/checkpoint.bin
    #[arg(long)]
    pub force: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Rays per step and samples per ray that `--rays` and `--samples` may ask
/// for: their product (about a million at most) stays far inside the u32
/// indices and the GPU's binding limits.
const MAX_RAYS: usize = 1 << 16;
const MAX_SAMPLES: usize = 1 << 10;
/// Host and (on a CPU driver, host) GPU memory per point of a training
/// step, an upper estimate: the samples' records, positions, directions,
/// and the activations and gradients of both MLPs.
const STEP_BYTES_PER_POINT: u64 = 512;

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    /// Refuses numbers that would fail or mislead only after the training, so
    /// that a typo costs a second rather than the run.
    pub fn validate(&self) -> Result<()> {
        let a = self;
        if !(a.beta_start > 0.0 && a.beta_end > 0.0 && a.beta_start.is_finite() && a.beta_end.is_finite()) {
            bail!(
                "--beta-start {} and --beta-end {} must both be positive (fractions of the scene's size, such as 0.01 and 0.0055)",
                a.beta_start,
                a.beta_end
            );
        }
        let positive = [("--voxel", a.voxel), ("--lr", a.lr), ("--focus-width", a.focus_width)];
        for (flag, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                bail!("{flag} must be a positive number, got {v}");
            }
        }
        let weights = [
            ("--eikonal", a.eikonal),
            ("--depth-weight", a.depth_weight),
            ("--normal-weight", a.normal_weight),
            ("--surface-weight", a.surface_weight),
            ("--ssi-weight", a.ssi_weight),
        ];
        for (flag, v) in weights {
            if !(v >= 0.0 && v.is_finite()) {
                bail!("{flag} must be zero or positive, got {v}");
            }
        }
        if a.priors.is_some() && a.no_priors {
            bail!("--priors DIR with --no-priors: give one of them");
        }
        if a.occupancy && a.focus_samples > 0 {
            bail!("--focus-samples with --occupancy: the occupancy grid places the samples; give one of them");
        }
        if a.iterations == 0 {
            bail!("--iterations must be at least 1");
        }
        if !(0.0..1.0).contains(&a.pose_start) {
            bail!("--pose-start must be a fraction of the steps, at least 0 and below 1, got {}", a.pose_start);
        }
        a.prior_settings.validate()?;
        self.check_sizes()
    }

    /// Sizes within what the kernels index (u32) and the host can hold,
    /// before any work: a typo's billion rays is refused in a second, not
    /// aborted after the priors.
    fn check_sizes(&self) -> Result<()> {
        use super::options::in_range;
        in_range("--rays", self.rays, 1..=MAX_RAYS, "rays per step")?;
        in_range("--samples", self.samples, 1..=MAX_SAMPLES, "samples per ray")?;
        in_range("--face-size", self.face_size, 8..=4096, "pixels")?;
        in_range("--ray-width", self.ray_width, 16..=16384, "pixels")?;
        in_range("--patch", self.patch, 1..=64, "rays along a side")?;
        in_range("--pose-every", self.pose_every, 1..=10_000, "steps")?;
        in_range("--focus-samples", self.focus_samples, 0..=self.samples, "samples (at most --samples)")?;
        in_range("--occupancy-res", self.occupancy_res, 4..=1024, "cells")?;
        in_range("--max-resolution", self.max_resolution, 16..=1 << 16, "cells")?;
        self.hash_grid().check().map_err(|e| anyhow::anyhow!("--levels {} --log2-table {}: {e}", self.levels, self.log2_table))?;
        // The step's samples and eikonal points, with their MLP activations.
        let points = (self.rays * (self.samples + 12)) as u64;
        crate::memory::check_host(
            &format!("--rays {} --samples {}", self.rays, self.samples),
            Some(points * STEP_BYTES_PER_POINT),
            "give fewer rays or samples",
        )
    }

    pub(crate) fn hash_grid(&self) -> crate::geometry::hash_grid::HashGridConfig {
        crate::geometry::hash_grid::HashGridConfig {
            levels: self.levels,
            log2_table: self.log2_table,
            base_resolution: 16,
            max_resolution: self.max_resolution,
        }
    }

    /// Whether the field refines poses from `source`.
    pub(crate) fn refines(&self, source: Poses) -> bool {
        match self.refine_poses {
            RefinePoses::Sfm => source == Poses::Sfm,
            RefinePoses::Off => false,
        }
    }

    fn view_kind(&self) -> ViewKind {
        match self.views {
            Views::Cube => ViewKind::Cube { size: self.face_size },
            Views::Erp => ViewKind::Erp { width: self.ray_width },
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub poses: Poses,
    pub rays: usize,
    /// The step training reached (a resumed run counts the earlier steps).
    pub iterations: usize,
    /// The checkpoint's step this run resumed from (null: trained from the first).
    pub resumed_from_step: Option<usize>,
    /// The last step's losses; null when this run trained no step (it
    /// resumed from a finished checkpoint).
    pub final_color_l1: Option<f64>,
    pub final_eikonal: Option<f64>,
    pub final_depth_l1: Option<f64>,
    pub final_normal: Option<f64>,
    pub final_surface: Option<f64>,
    pub final_depth_ssi: Option<f64>,
    pub views: String,
    pub occupied_fraction: Option<f32>,
    /// The priors' folder, when it trained with priors.
    pub priors: Option<String>,
    pub unseen_faces_removed: usize,
    /// The box the field and the mesh span, `[min, max]`: what the priors
    /// see (each view's 1st to 99th percentiles, grown by 5%), within the
    /// cameras' box grown by `--margin` and the sparse points.
    pub bounds: [[f32; 3]; 2],
    /// The holes found and closed after the unseen faces went.
    pub holes: crate::geometry::holes::HoleFill,
    pub vertices: usize,
    pub faces: usize,
    pub components: usize,
    pub boundary_edges: usize,
    pub seconds: f64,
    pub training_seconds: f64,
    /// Per training step's parts, summed over the run's steps.
    pub timings: Table,
    /// How far the field moved each panorama, when it refined the poses.
    pub pose_refinement: Option<poses::PoseRefinement>,
    pub training_rays_per_second: Option<f64>,
    #[serde(skip)]
    pub mesh: PathBuf,
}

/// The options against this GPU's limits, before any work.
pub fn check_gpu(g: &crate::gpu::GpuContext, o: &Options) -> Result<()> {
    train::check_gpu(g, o)
}

/// What geometry's outputs depend on: the capture, the options, the poses
/// and the priors (made here, imported, or none).
pub fn fingerprint(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Fingerprint> {
    Ok(fingerprint_of(ctx, cap, &Posed::load(ctx.out(), cap, poses, o.margin)?, o))
}

fn fingerprint_of(ctx: &Context, cap: &Capture, posed: &Posed, o: &Options) -> Fingerprint {
    let priors = match (&o.priors, o.no_priors) {
        (_, true) => "none".to_string(),
        (Some(d), false) => format!("imported {}", fingerprint::listing_hash(d)),
        (None, false) => super::priors::fingerprint(ctx, cap, posed, &o.prior_settings).id,
    };
    // The prior options count only where the stage makes its priors.
    let mut ignore: Vec<String> = ["force", "checkpoint-every", "priors"].map(String::from).to_vec();
    if !o.refines(posed.source()) {
        ignore.extend(["pose-start", "pose-every"].map(String::from));
    }
    if o.no_priors || o.priors.is_some() {
        ignore.extend(super::options::keys::<super::priors::Options>());
    }
    let options = fingerprint::options_hash(o, &ignore.iter().map(String::as_str).collect::<Vec<_>>());
    Fingerprint::new(ctx, cap, options, [("poses".to_string(), posed.id.clone()), ("priors".to_string(), priors)].into())
}

/// Trains the field on `cap`'s posed panoramas and meshes it into the
/// context's `geometry/`.
pub fn run(ctx: &Context, cap: &Capture, poses: Poses, o: &Options) -> Result<Report> {
    let started = Instant::now();
    o.validate()?;
    let posed = Posed::load(ctx.out(), cap, poses, o.margin)?;
    mesh::grid_dims(posed.bounds, o.voxel)?;
    check_gpu(ctx.gpu()?, o)?;
    let want = fingerprint_of(ctx, cap, &posed, o);
    let dir = ctx.out().join("geometry");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    want.begin(&dir.join(fingerprint::FILE))?;
    let prior_dir = priors(ctx, cap, &posed, o)?;
    // The field and the mesh span what the priors see, not the cameras'
    // margin: below the floor and beyond the outer walls the field is
    // unconstrained, and it put surface there.
    let posed = match &prior_dir {
        Some(d) => posed.bounded_by_priors(cap, d, o.voxel)?,
        None => posed,
    };
    // A checkpoint resumes only the training of these very inputs (the
    // number of steps too: the beta schedule runs over all of them).
    let trained = train::train(ctx, cap, &posed, o, prior_dir.as_deref(), &dir, &want.id)?;
    let training_seconds = started.elapsed().as_secs_f64();
    let g = ctx.gpu()?;
    let centres: Vec<glam::Vec3> = (0..posed.poses.len())
        .map(|k| {
            let pose = &posed.poses[k].1;
            trained.poses.as_ref().map_or(*pose, |p| p.refine(k, pose)).center().as_vec3()
        })
        .collect();
    let (m, unseen, holes) = mesh::extract(g, &trained.field, &posed, &centres, o)?;
    let path = dir.join("mesh.ply");
    // The poses only after the mesh they belong to: an interruption between
    // the two leaves none beside an older mesh.
    poses::forget(ctx.out())?;
    crate::export::ply::write(&path, &m)?;
    let refined = |p: &crate::geometry::pose_refine::PoseCorrections| -> Vec<crate::scene::camera::Pose> {
        posed.poses.iter().enumerate().map(|(k, (_, pose))| p.refine(k, pose)).collect()
    };
    let pose_refinement = trained.poses.as_ref().map(|p| poses::write(ctx.out(), poses::DIR, cap, &posed, &refined(p))).transpose()?;
    let t = crate::geometry::mesh::topology(&m);
    let l = trained.last;
    let of_this_run = |v: f32| trained.steps_this_run.then_some(v as f64);
    let report = Report {
        poses: posed.source(),
        rays: trained.rays,
        iterations: trained.step,
        resumed_from_step: trained.resumed_from,
        final_color_l1: of_this_run(l.color_l1),
        final_eikonal: of_this_run(l.eikonal),
        final_depth_l1: of_this_run(l.depth_l1),
        final_normal: of_this_run(l.normal),
        final_surface: of_this_run(l.surface),
        final_depth_ssi: of_this_run(l.depth_ssi),
        views: format!("{:?}", o.view_kind()),
        occupied_fraction: trained.occupied_fraction,
        priors: prior_dir.as_ref().map(|p| p.display().to_string()),
        unseen_faces_removed: unseen,
        bounds: [posed.bounds.min.to_array(), (posed.bounds.min + posed.bounds.size).to_array()],
        holes,
        vertices: m.vertices.len(),
        faces: m.faces.len(),
        components: t.components,
        boundary_edges: t.boundary_edges,
        seconds: started.elapsed().as_secs_f64(),
        training_seconds,
        timings: trained.timings,
        pose_refinement,
        training_rays_per_second: trained.steps_this_run.then_some(trained.rays_per_second),
        mesh: path,
    };
    crate::io::write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    want.write(&dir.join(fingerprint::FILE))?;
    Ok(report)
}

/// The priors' folder to train with: imported, none, or the output
/// folder's `priors/` (made first when a posed view has none).
fn priors(ctx: &Context, cap: &Capture, posed: &Posed, o: &Options) -> Result<Option<PathBuf>> {
    match (&o.priors, o.no_priors) {
        (_, true) => Ok(None),
        (Some(d), false) => Ok(Some(d.clone())),
        (None, false) => {
            let d = ctx.out().join("priors");
            let want = super::priors::fingerprint(ctx, cap, posed, &o.prior_settings);
            let standing = fingerprint::standing(&d.join(fingerprint::FILE), &want);
            if let Standing::Stale(why) = &standing {
                log::info!("priors: the maps in {} {why}: making them again", d.display());
            }
            let whole = posed.poses.iter().all(|(i, _)| d.join("depth").join(format!("{}.exr", Posed::stem(cap, *i))).is_file());
            if !whole && standing == Standing::Current {
                log::info!("priors: a depth map in {} is missing: making them again", d.display());
            }
            if standing != Standing::Current || !whole {
                let r = super::priors::make(ctx, cap, posed, &o.prior_settings, &d)?;
                log::info!("{r}");
            }
            Ok(Some(d))
        }
    }
}

impl Report {
    fn trained(&self) -> bool {
        self.final_color_l1.is_some()
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        let loss = match self.final_color_l1 {
            Some(l) if self.trained() => format!("colour L1 {l:.4}"),
            _ => "resumed from the checkpoint; no step trained".into(),
        };
        write!(
            f,
            "{} vertices, {} faces ({} components) after {} steps ({loss}); {:.0} s -> {}",
            self.vertices,
            self.faces,
            self.components,
            self.iterations,
            self.seconds,
            self.mesh.display()
        )?;
        if let Some(p) = &self.pose_refinement {
            write!(f, "; poses refined (median move {:.3} m, {:.2} degrees) -> {}", p.median_metres, p.median_degrees, p.model)?;
            if let (Some(b), Some(a)) = (&p.before, &p.after) {
                let show = |r: &crate::eval::pose::PoseReport| {
                    format!(
                        "{:.3} m, {:.2} degrees",
                        r.median_position_error.unwrap_or(f64::NAN),
                        r.median_rotation_error_deg.unwrap_or(f64::NAN)
                    )
                };
                write!(f, "; median pose error against gt.json {} before, {} after", show(b), show(a))?;
            }
        }
        Ok(())
    }
}
