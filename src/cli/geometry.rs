//! `im360-gpu geometry OUT --capture CAPTURE`: train the neural SDF on the
//! panoramas' rays with the SfM poses (or `--gt`), then marching cubes:
//! `OUT/geometry/mesh.ply`. Checkpoints in `OUT/geometry/checkpoint.bin`
//! let an interrupted run resume.

use super::posed::Posed;
use anyhow::{bail, Context, Result};
use clap::Args;
use glam::Vec3;
use im360::export::ply;
use im360::geometry::field::{Field, FieldConfig, Prior, Rays, TrainOptions, Trainer};
use im360::geometry::hash_grid::{Bounds, HashGridConfig};
use im360::geometry::marching_cubes::{self, Grid, McOptions};
use im360::geometry::mesh;
use im360::geometry::occupancy::OccupancyOptions;
use im360::geometry::views::{PanoramaRays, PriorImage, ViewKind};
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::write_atomic;
use im360::scene::camera::Pose;
use im360::scene::capture::Capture;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Views {
    Cube,
    Erp,
}

#[derive(Args)]
pub struct GeometryArgs {
    /// Output folder of `sfm` (reads OUT/sfm, writes OUT/geometry)
    pub out: PathBuf,
    /// The capture the model was made from (its images/)
    #[arg(long)]
    pub capture: PathBuf,
    /// Ground-truth poses from CAPTURE/gt.json instead of OUT/sfm (for evaluation; the mesh is then in the ground-truth frame)
    #[arg(long)]
    pub gt: bool,
    /// Training steps
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// VolSDF beta at the first and at the last step (linear between), as
    /// fractions of the bounds' longest side. On `apartment`, 2000 steps
    /// of a decay to 0.001 gave a mesh of F 0.63 at 5 cm, while the same
    /// run's mesh at step 1000, where beta had reached 0.0055, scored 0.69
    /// (these defaults are that run's schedule over its first 1000 steps;
    /// it drew 512 rays per step)
    #[arg(long, default_value_t = 0.01)]
    pub beta_start: f32,
    #[arg(long, default_value_t = 0.0055)]
    pub beta_end: f32,
    /// Rays per step. On `apartment` with ground-truth poses 1024 gave F
    /// 0.71 at 5 cm against 0.69 with 512, for twice the time: a step sees
    /// a few thousandths of a percent of the rays, and the finest hash
    /// levels are noise where few rays reached them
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
    /// Bounds: the cameras' box grown by this much, metres, when there are no SfM points to bound the scene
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
    pub prior_settings: super::priors::PriorSettings,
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
    /// (and around its prior depth) instead of uniformly across the bounds.
    /// Off by default: on `apartment` it lowered the F-score (0.32 to 0.22)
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
    /// Keep the faces no camera sees (behind walls, outside the rooms); by
    /// default they are removed, as they are the field's guesses
    #[arg(long)]
    pub keep_unseen: bool,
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

/// Every unmasked pixel of every posed panorama's views, as a ray.
fn rays(ctx: &GpuContext, cap: &Capture, poses: &[(usize, Pose)], kind: ViewKind, prior_dir: Option<&Path>) -> Result<PanoramaRays> {
    let mut set = PanoramaRays::new(poses.len());
    for (i, pose) in poses {
        let (img, masked) = cap.load(*i)?;
        let prior = prior_dir.map(|d| PriorImage::load(d, &Posed::stem(cap, *i), &cap.names[*i])).transpose()?;
        set.add_panorama(ctx, &img, masked, pose, kind, prior)?;
    }
    Ok(set)
}

pub fn run(gpu: &GpuOptions, a: GeometryArgs) -> Result<()> {
    let started = Instant::now();
    validate(&a)?;
    let cap = Capture::open(&a.capture)?;
    let posed = Posed::load(&a.out, &cap, a.gt, a.margin)?;
    let (poses, bounds) = (&posed.poses, posed.bounds);
    let dir = a.out.join("geometry");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let ctx = GpuContext::new(gpu)?;
    let prior_dir = match (&a.priors, a.no_priors) {
        (_, true) => None,
        (Some(d), false) => Some(d.clone()),
        (None, false) => {
            let d = a.out.join("priors");
            let missing = poses.iter().any(|(i, _)| !d.join("depth").join(format!("{}.exr", Posed::stem(&cap, *i))).is_file());
            if missing {
                let line = super::priors::compute(&ctx, &cap, &posed, &a.prior_settings, &d)?;
                eprintln!("{line}");
            }
            Some(d)
        }
    };
    let kind = match a.views {
        Views::Cube => ViewKind::Cube { size: a.face_size },
        Views::Erp => ViewKind::Erp { width: a.ray_width },
    };
    let data = rays(&ctx, &cap, poses, kind, prior_dir.as_deref())?;
    log::info!("{} rays from {} panoramas; bounds {:?} + {:?}", data.len(), poses.len(), bounds.min, bounds.size);
    let centre = bounds.min + 0.5 * bounds.size;
    let config = FieldConfig {
        hash: HashGridConfig { levels: a.levels, log2_table: a.log2_table, base_resolution: 16, max_resolution: a.max_resolution },
        hidden: 64,
        colour_hidden: 64,
        // Cameras see the scene from inside: free space inside a sphere
        // around them, solid outside.
        prior: Prior { centre, radius: 0.5 * bounds.size.min_element(), sign: -1.0 },
        seed: a.seed,
    };
    let field = Field::new(&ctx, config, bounds)?;
    let scale = bounds.size.max_element();
    let opts = TrainOptions {
        rays_per_batch: a.rays,
        samples_per_ray: a.samples,
        iterations: a.iterations,
        eikonal_weight: a.eikonal,
        depth_weight: if prior_dir.is_some() { a.depth_weight } else { 0.0 },
        normal_weight: if prior_dir.is_some() { a.normal_weight } else { 0.0 },
        surface_weight: if prior_dir.is_some() { a.surface_weight } else { 0.0 },
        ssi_weight: if prior_dir.is_some() { a.ssi_weight } else { 0.0 },
        patch: a.patch,
        occupancy: a.occupancy.then_some(OccupancyOptions {
            resolution: a.occupancy_res,
            warmup: a.occupancy_warmup,
            every: a.occupancy_every,
            ..Default::default()
        }),
        focus_samples: a.focus_samples.min(a.samples),
        focus_width: a.focus_width,
        eikonal_step: 0.5 * scale / a.max_resolution.min(512) as f32,
        beta: (a.beta_start * scale, a.beta_end * scale),
        adam: im360::nn::adam::AdamOptions { lr: a.lr, ..Default::default() },
        seed: a.seed,
    };
    let mut trainer = Trainer::new(&ctx, &field, opts)?;
    let ckpt = dir.join("checkpoint.bin");
    if ckpt.is_file() && !a.force {
        let bytes = std::fs::read(&ckpt).with_context(|| format!("{}: cannot read", ckpt.display()))?;
        trainer.resume(&ctx, &field, &bytes).with_context(|| format!("{}: cannot resume (pass --force to start again)", ckpt.display()))?;
        log::info!("resuming from step {} ({})", trainer.step, ckpt.display());
    }
    let bar = ProgressBar::new(a.iterations as u64);
    bar.set_style(
        ProgressStyle::with_template("training {bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]").expect("template"),
    );
    bar.set_position(trainer.step as u64);
    let mut last = Default::default();
    let (first_step, started_training) = (trainer.step, Instant::now());
    im360::timing::take();
    let stop = super::interrupt::Graceful::begin();
    while trainer.step < a.iterations {
        if stop.requested() {
            write_atomic(&ckpt, &trainer.checkpoint(&ctx, &field)?)?;
            bar.abandon();
            return Err(
                super::interrupt::Interrupted(format!("at step {} of {}; {} written", trainer.step, a.iterations, ckpt.display())).into()
            );
        }
        last = trainer.step(&ctx, &field, &data)?;
        bar.set_position(trainer.step as u64);
        bar.set_message(format!(
            "L1 {:.4} eikonal {:.4} depth {:.3} ssi {:.4} normal {:.3} surface {:.3}",
            last.color_l1, last.eikonal, last.depth_l1, last.depth_ssi, last.normal, last.surface
        ));
        if trainer.step % a.checkpoint_every.max(1) == 0 || trainer.step == a.iterations {
            write_atomic(&ckpt, &trainer.checkpoint(&ctx, &field)?)?;
            // A line a log file keeps (the bar is invisible without a terminal).
            let rate = (trainer.step - first_step) as f64 * a.rays as f64 / started_training.elapsed().as_secs_f64();
            bar.suspend(|| {
                log::info!(
                    "step {}/{}: colour L1 {:.4}, depth L1 {:.3}, eikonal {:.4}, {rate:.0} rays/s{}",
                    trainer.step,
                    a.iterations,
                    last.color_l1,
                    last.depth_l1,
                    last.eikonal,
                    trainer.occupancy.as_ref().map_or(String::new(), |o| format!(", {:.1}% of the cells occupied", 100.0 * o.fraction()))
                )
            });
        }
    }
    bar.finish_and_clear();
    drop(stop);
    let timings = im360::timing::take();
    for line in im360::timing::lines(&timings) {
        log::debug!("geometry time: {line}");
    }
    let train_s = started.elapsed().as_secs_f64();
    let rays_per_s = (trainer.step - first_step) as f64 * a.rays as f64 / started_training.elapsed().as_secs_f64().max(1e-9);
    let mut mesh = extract(&ctx, &field, bounds, a.voxel)?;
    let mut unseen = 0;
    if !a.keep_unseen {
        let centres: Vec<Vec3> = poses.iter().map(|(_, p)| p.center().as_vec3()).collect();
        let seen = mesh::seen_faces(&mesh, &centres);
        unseen = seen.iter().filter(|&&s| !s).count();
        mesh = mesh::keep_faces(&mesh, &seen);
    }
    let mesh = mesh::remove_small_components(&mesh, a.min_component);
    let path = dir.join("mesh.ply");
    ply::write(&path, &mesh)?;
    let t = mesh::topology(&mesh);
    // A resumed run that only meshes has no losses or rate of its own.
    let trained = trainer.step > first_step;
    let of_this_run = |v: f64| trained.then_some(v);
    let report = serde_json::json!({
        "poses": if a.gt { "gt" } else { "sfm" },
        "rays": data.len(),
        "iterations": trainer.step,
        "final_color_l1": of_this_run(last.color_l1 as f64),
        "final_eikonal": of_this_run(last.eikonal as f64),
        "final_depth_l1": of_this_run(last.depth_l1 as f64),
        "final_normal": of_this_run(last.normal as f64),
        "final_surface": of_this_run(last.surface as f64),
        "final_depth_ssi": of_this_run(last.depth_ssi as f64),
        "views": format!("{kind:?}"),
        "occupied_fraction": trainer.occupancy.as_ref().map(|o| o.fraction()),
        "priors": prior_dir.as_ref().map(|p| p.display().to_string()),
        "unseen_faces_removed": unseen,
        "vertices": mesh.vertices.len(),
        "faces": mesh.faces.len(),
        "components": t.components,
        "boundary_edges": t.boundary_edges,
        "seconds": started.elapsed().as_secs_f64(),
        "training_seconds": train_s,
        // Per training step's parts, summed over the run's steps.
        "timings": timings,
        "training_rays_per_second": of_this_run(rays_per_s),
    });
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!(
        "{} vertices, {} faces ({} components) after {} steps ({}); {:.0} s -> {}",
        mesh.vertices.len(),
        mesh.faces.len(),
        t.components,
        trainer.step,
        if trained { format!("colour L1 {:.4}", last.color_l1) } else { "resumed from the checkpoint; no step trained".into() },
        started.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(())
}

/// Refuses numbers that would fail or mislead only after the training, so
/// that a typo costs a second rather than the run.
fn validate(a: &GeometryArgs) -> Result<()> {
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
    if a.iterations == 0 {
        bail!("--iterations must be at least 1");
    }
    Ok(())
}

/// The SDF on a grid of `voxel` over the bounds, then marching cubes.
fn extract(ctx: &GpuContext, field: &Field, b: Bounds, voxel: f32) -> Result<im360::scene::Mesh> {
    let dims = (b.size / voxel).ceil().as_uvec3() + 1;
    let n = dims.x as u64 * dims.y as u64 * dims.z as u64;
    if n > 1 << 28 {
        bail!("a {voxel} m voxel over {:?} m is {n} samples; pass a larger --voxel", b.size);
    }
    let mut values = Vec::with_capacity(n as usize);
    // One z layer at a time keeps the point list small.
    for z in 0..dims.z {
        let pts: Vec<Vec3> =
            (0..dims.x * dims.y).map(|i| b.min + voxel * Vec3::new((i % dims.x) as f32, (i / dims.x) as f32, z as f32)).collect();
        values.extend(field.sdf(ctx, &pts)?);
    }
    let grid = Grid { dims: dims.to_array(), origin: b.min, spacing: voxel, values };
    marching_cubes::gpu(ctx, &grid, &McOptions::default())
}
