//! The field's training: rays of every posed view, the hash-grid SDF, and
//! the steps from the checkpoint (when there is one) to the last, with a
//! checkpoint every so many steps and when interrupted.

use super::Options;
use crate::geometry::field::{Field, FieldConfig, Prior, Rays, StepStats, TrainOptions, Trainer};
use crate::geometry::hash_grid::Bounds;
use crate::geometry::occupancy::OccupancyOptions;
use crate::geometry::pose_refine::{PoseCorrections, PoseRefineOptions};
use crate::geometry::views::{PanoramaRays, PriorImage, ViewKind};
use crate::gpu::GpuContext;
use crate::io::write_atomic;
use crate::pipeline::interrupt::Interrupted;
use crate::pipeline::posed::Posed;
use crate::pipeline::Context;
use crate::scene::camera::Pose;
use crate::scene::capture::Capture;
use crate::timing::Table;
use anyhow::{Context as _, Result};
use std::path::Path;
use std::time::Instant;

pub(super) struct Trained {
    pub field: Field,
    pub rays: usize,
    pub step: usize,
    pub last: StepStats,
    /// Whether this run trained any step (a resumed one may only mesh).
    pub steps_this_run: bool,
    /// The checkpoint's step, when it resumed from one.
    pub resumed_from: Option<usize>,
    pub rays_per_second: f64,
    pub occupied_fraction: Option<f32>,
    pub timings: Table,
    /// The learned pose corrections, in `Posed::poses`'s order.
    pub poses: Option<PoseCorrections>,
}

/// Every unmasked pixel of every posed panorama's views, as a ray.
fn rays(g: &GpuContext, cap: &Capture, poses: &[(usize, Pose)], kind: ViewKind, prior_dir: Option<&Path>) -> Result<PanoramaRays> {
    let mut set = PanoramaRays::new(poses.len());
    for (i, pose) in poses {
        let (img, masked) = cap.load(*i)?;
        let prior = prior_dir.map(|d| PriorImage::load(d, &Posed::stem(cap, *i), &cap.names[*i])).transpose()?;
        set.add_panorama(g, &img, masked, pose, kind, prior)?;
    }
    Ok(set)
}

/// Hidden width of the SDF and colour networks.
const HIDDEN: usize = 64;

/// A training step's largest buffer against this GPU's binding limit: the
/// SDF network's activations of every sample and eikonal point, the wider
/// of its inputs (two hash features a level) and its pre-activation
/// gradients (hidden and outputs), words a point (`nn::mlp::GpuBatch`).
pub(super) fn check_gpu(g: &GpuContext, o: &Options) -> Result<()> {
    let points = (o.rays * (o.samples + 12)) as u64;
    let words = (2 * o.levels as u64).max((HIDDEN + crate::geometry::field::SDF_OUTPUTS) as u64);
    let bytes = points * words * 4;
    if bytes > g.max_binding_size() {
        anyhow::bail!(
            "--rays {} --samples {}: a training step's largest buffer would be {} MiB, more than the {} MiB this GPU binds; give fewer rays or samples",
            o.rays,
            o.samples,
            bytes >> 20,
            g.max_binding_size() >> 20
        );
    }
    Ok(())
}

fn field_config(o: &Options, bounds: Bounds) -> FieldConfig {
    let centre = bounds.min + 0.5 * bounds.size;
    FieldConfig {
        hash: o.hash_grid(),
        hidden: HIDDEN,
        colour_hidden: HIDDEN,
        // Cameras see the home from inside: free space inside the box the
        // views see, solid at its faces. A sphere of the box's least side
        // (as before) left an elongated home's far cameras metres deep in
        // solid, and the depth loss stayed high for hundreds of steps.
        prior: Prior { centre, half: 0.5 * bounds.size, radius: 0.0, sign: -1.0 },
        seed: o.seed,
    }
}

fn train_options(o: &Options, bounds: Bounds, with_priors: bool) -> TrainOptions {
    let scale = bounds.size.max_element();
    let prior_weight = |w: f32| if with_priors { w } else { 0.0 };
    TrainOptions {
        rays_per_batch: o.rays,
        samples_per_ray: o.samples,
        iterations: o.iterations,
        eikonal_weight: o.eikonal,
        depth_weight: prior_weight(o.depth_weight),
        normal_weight: prior_weight(o.normal_weight),
        surface_weight: prior_weight(o.surface_weight),
        ssi_weight: prior_weight(o.ssi_weight),
        patch: o.patch,
        occupancy: o.occupancy.then_some(OccupancyOptions {
            resolution: o.occupancy_res,
            warmup: o.occupancy_warmup,
            every: o.occupancy_every,
            ..Default::default()
        }),
        focus_samples: o.focus_samples.min(o.samples),
        focus_width: o.focus_width,
        eikonal_step: 0.5 * scale / o.max_resolution.min(512) as f32,
        beta: (o.beta_start * scale, o.beta_end * scale),
        adam: crate::nn::adam::AdamOptions { lr: o.lr, ..Default::default() },
        seed: o.seed,
    }
}

/// The pose corrections' schedule. The residual window (2% of the
/// bounds' longest side at the start, 0.5% at the end: 20 and 5 cm in a
/// 10 m home) and the normals' weight scale with the scene.
fn pose_options(o: &Options, bounds: Bounds) -> PoseRefineOptions {
    let scale = bounds.size.max_element();
    PoseRefineOptions { start: o.pose_start, every: o.pose_every, window: (0.02 * scale, 0.005 * scale), normal_scale: 0.005 * scale }
}

/// Whether the checkpoint `ckpt` is one to resume from: there, not
/// `force`d away, and made for inputs `id`. Otherwise it
/// is removed, and the checkpoints to come are bound to `id`.
fn resumable(ckpt: &Path, id: &str, force: bool) -> Result<bool> {
    let bound = ckpt.with_extension("fingerprint");
    let made_for = std::fs::read_to_string(&bound).ok();
    if ckpt.is_file() && !force && made_for.as_deref() == Some(id) {
        return Ok(true);
    }
    if ckpt.is_file() {
        if !force {
            log::info!(
                "{}: made for other inputs (another capture, other poses, priors or options): training from the first step",
                ckpt.display()
            );
        }
        std::fs::remove_file(ckpt).with_context(|| format!("{}: cannot remove", ckpt.display()))?;
    }
    write_atomic(&bound, id.as_bytes())?;
    Ok(false)
}

/// Trains, resuming from `dir`'s checkpoint when it was made for inputs
/// `id` (and `force` is off).
pub(super) fn train(
    ctx: &Context,
    cap: &Capture,
    posed: &Posed,
    o: &Options,
    prior_dir: Option<&Path>,
    dir: &Path,
    id: &str,
) -> Result<Trained> {
    let g = ctx.gpu()?;
    let bounds = posed.bounds;
    let data = rays(g, cap, &posed.poses, o.view_kind(), prior_dir)?;
    log::info!("{} rays from {} panoramas; bounds {:?} + {:?}", data.len(), posed.poses.len(), bounds.min, bounds.size);
    let field = Field::new(g, field_config(o, bounds), bounds)?;
    let mut trainer = Trainer::new(g, &field, train_options(o, bounds, prior_dir.is_some()))?;
    if o.refines(posed.source()) {
        match prior_dir {
            Some(_) => trainer.refine_poses(posed.poses.len(), pose_options(o, bounds)),
            None => log::warn!("--refine-poses: without priors no pose is refined (the priors' surface points are what move them)"),
        }
    }
    let ckpt = dir.join("checkpoint.bin");
    if resumable(&ckpt, id, o.force)? {
        let bytes = std::fs::read(&ckpt).with_context(|| format!("{}: cannot read", ckpt.display()))?;
        trainer.resume(g, &field, &bytes).with_context(|| format!("{}: cannot resume (pass --force to start again)", ckpt.display()))?;
        log::info!("resuming from step {} ({})", trainer.step, ckpt.display());
    }
    let bar = ctx.bar(o.iterations, "training {bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]");
    bar.set_position(trainer.step as u64);
    let mut last = StepStats::default();
    let (first_step, started) = (trainer.step, Instant::now());
    let rate = |step: usize| (step - first_step) as f64 * o.rays as f64 / started.elapsed().as_secs_f64().max(1e-9);
    crate::timing::take();
    let stop = ctx.interrupt().listen();
    while trainer.step < o.iterations {
        if stop.requested() {
            write_atomic(&ckpt, &trainer.checkpoint(g, &field)?)?;
            bar.abandon();
            return Err(Interrupted(format!("at step {} of {}; {} written", trainer.step, o.iterations, ckpt.display())).into());
        }
        last = trainer.step(g, &field, &data)?;
        crate::faults::point("geometry.step");
        bar.set_position(trainer.step as u64);
        bar.set_message(format!(
            "L1 {:.4} eikonal {:.4} depth {:.3} ssi {:.4} normal {:.3} surface {:.3}",
            last.color_l1, last.eikonal, last.depth_l1, last.depth_ssi, last.normal, last.surface
        ));
        if trainer.step % o.checkpoint_every.max(1) == 0 || trainer.step == o.iterations {
            write_atomic(&ckpt, &trainer.checkpoint(g, &field)?)?;
            // A line a log file keeps (the bar is invisible without a terminal).
            bar.suspend(|| {
                log::info!(
                    "step {}/{}: colour L1 {:.4}, depth L1 {:.3}, eikonal {:.4}, {:.0} rays/s{}",
                    trainer.step,
                    o.iterations,
                    last.color_l1,
                    last.depth_l1,
                    last.eikonal,
                    rate(trainer.step),
                    trainer.occupancy.as_ref().map_or(String::new(), |o| format!(", {:.1}% of the cells occupied", 100.0 * o.fraction()))
                )
            });
        }
    }
    bar.finish_and_clear();
    drop(stop);
    let timings = crate::timing::take();
    for line in crate::timing::lines(&timings) {
        log::debug!("geometry time: {line}");
    }
    Ok(Trained {
        rays: data.len(),
        step: trainer.step,
        last,
        steps_this_run: trainer.step > first_step,
        resumed_from: (first_step > 0).then_some(first_step),
        rays_per_second: rate(trainer.step),
        occupied_fraction: trainer.occupancy.as_ref().map(|o| o.fraction()),
        timings,
        poses: trainer.poses,
        field,
    })
}
