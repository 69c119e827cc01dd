//! `im360-gpu geometry OUT --capture CAPTURE`: train the neural SDF on the
//! panoramas' rays with the SfM poses (or `--gt`), then marching cubes:
//! `OUT/geometry/mesh.ply`. Checkpoints in `OUT/geometry/checkpoint.bin`
//! let an interrupted run resume.

use anyhow::{bail, Context, Result};
use clap::Args;
use glam::{DVec3, Vec3};
use im360::camera::{Erp, Pose};
use im360::capture::gt::GroundTruth;
use im360::capture::Capture;
use im360::export::{colmap, ply};
use im360::geometry::field::{Field, FieldConfig, Prior, RaySet, TrainOptions, Trainer};
use im360::geometry::hash_grid::{Bounds, HashGridConfig};
use im360::geometry::marching_cubes::{self, Grid, McOptions};
use im360::geometry::mesh;
use im360::gpu::{GpuContext, GpuOptions};
use im360::io::write_atomic;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    #[arg(long, default_value_t = 2000)]
    pub iterations: usize,
    /// Rays per step
    #[arg(long, default_value_t = 512)]
    pub rays: usize,
    /// Samples per ray
    #[arg(long, default_value_t = 64)]
    pub samples: usize,
    /// Width of the panoramas the rays are drawn from (downsampled 2x at a time)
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
    /// Depth priors: DIR/<image stem>.exr per panorama, channel Z (or the only
    /// channel), an ERP of any 2:1 size holding the distance along each ray in
    /// scene units (0, inf or NaN: none). From a monocular network run
    /// elsewhere, or a capture's depth/ for a check with exact depth
    #[arg(long, value_name = "DIR")]
    pub depth_priors: Option<PathBuf>,
    /// Weight of the depth term
    #[arg(long, default_value_t = 0.1)]
    pub depth_weight: f32,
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

/// Poses by image name, and the bounds to train in.
fn poses_and_bounds(a: &GeometryArgs, cap: &Capture) -> Result<(Vec<(usize, Pose)>, Bounds)> {
    let mut poses = vec![];
    let mut points: Vec<DVec3> = vec![];
    if a.gt {
        let path = cap.root.join("gt.json");
        let gt = GroundTruth::load(&path)?;
        for im in &gt.images {
            if let Some(i) = cap.names.iter().position(|n| *n == im.name) {
                poses.push((i, im.pose()));
            }
        }
    } else {
        let dir = a.out.join("sfm");
        let model = colmap::read_text(&dir).with_context(|| format!("{}: run `im360-gpu sfm` first, or pass --gt", dir.display()))?;
        for im in &model.images {
            match cap.names.iter().position(|n| *n == im.name) {
                Some(i) => poses.push((i, im.pose)),
                None => bail!("{}: image {} is not in {}", dir.display(), im.name, cap.root.display()),
            }
        }
        points = model.points.iter().map(|p| DVec3::from_array(p.xyz)).collect();
    }
    if poses.is_empty() {
        bail!("no posed images: the model and {} share no image names", cap.root.display());
    }
    let centres: Vec<Vec3> = poses.iter().map(|(_, p)| p.center().as_vec3()).collect();
    let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
    for c in &centres {
        lo = lo.min(*c);
        hi = hi.max(*c);
    }
    if points.len() >= 50 {
        // The 1st to 99th percentile of the sparse points per axis, grown
        // by 10%: stray points do not blow the box up.
        let pct = |axis: usize| {
            let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            (v[v.len() / 100] as f32, v[v.len() - 1 - v.len() / 100] as f32)
        };
        for axis in 0..3 {
            let (a0, a1) = pct(axis);
            let pad = 0.1 * (a1 - a0);
            lo[axis] = lo[axis].min(a0 - pad);
            hi[axis] = hi[axis].max(a1 + pad);
        }
    } else {
        lo -= Vec3::splat(a.margin);
        hi += Vec3::splat(a.margin);
    }
    Ok((poses, Bounds { min: lo, size: hi - lo }))
}

/// Every unmasked pixel of every posed panorama, at `width`, as a ray.
fn rays(ctx: &GpuContext, cap: &Capture, poses: &[(usize, Pose)], width: u32, depth_dir: Option<&Path>) -> Result<RaySet> {
    let mut set = RaySet::default();
    for (i, pose) in poses {
        let (img, masked) = cap.load(*i)?;
        let small = im360::sfm::matcher::working_image(ctx, &img, masked, width)?;
        let depth = match depth_dir {
            Some(d) => {
                let stem = Path::new(&cap.names[*i]).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                let path = d.join(format!("{stem}.exr"));
                if !path.is_file() {
                    bail!("{}: no depth prior for {} (expected DIR/<image stem>.exr)", path.display(), cap.names[*i]);
                }
                let (w, h, z) = im360::export::exr::read_channel(&path, "Z")?;
                if w != 2 * h || w < small.width {
                    bail!("{}: depth is {w}x{h}; it must be a 2:1 ERP at least {} wide", path.display(), small.width);
                }
                Some((w, h, z))
            }
            None => None,
        };
        let erp = Erp::new(small.width, small.height);
        let centre = pose.center().as_vec3();
        let world_from_cam = pose.rotation.transpose();
        for y in 0..small.height {
            for x in 0..small.width {
                let px = small.fetch(x, y);
                if masked && px[3] < 0.5 {
                    continue;
                }
                set.origins.push(centre);
                set.dirs.push((world_from_cam * erp.pixel_center_bearing(x, y)).as_vec3().normalize());
                set.colors.push([px[0], px[1], px[2]]);
                if let Some((w, h, z)) = &depth {
                    // The depth pixel under this ray's pixel centre.
                    let (dx, dy) = (
                        (x as u64 * *w as u64 + *w as u64 / 2) / small.width as u64,
                        (y as u64 * *h as u64 + *h as u64 / 2) / small.height as u64,
                    );
                    let d = z[(dy * *w as u64 + dx) as usize];
                    set.depths.push(if d.is_finite() && d > 0.0 { d } else { f32::NAN });
                }
            }
        }
    }
    Ok(set)
}

pub fn run(gpu: &GpuOptions, a: GeometryArgs) -> Result<()> {
    let started = Instant::now();
    let cap = Capture::open(&a.capture)?;
    let (poses, bounds) = poses_and_bounds(&a, &cap)?;
    let dir = a.out.join("geometry");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let ctx = GpuContext::new(gpu)?;
    let data = rays(&ctx, &cap, &poses, a.ray_width, a.depth_priors.as_deref())?;
    log::info!("{} rays from {} panoramas; bounds {:?} + {:?}", data.origins.len(), poses.len(), bounds.min, bounds.size);
    let centre = bounds.min + 0.5 * bounds.size;
    let config = FieldConfig {
        hash: HashGridConfig { levels: a.levels, log2_table: a.log2_table, base_resolution: 16, max_resolution: a.max_resolution },
        hidden: 64,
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
        depth_weight: if a.depth_priors.is_some() { a.depth_weight } else { 0.0 },
        eikonal_step: 0.5 * scale / a.max_resolution.min(512) as f32,
        beta: (0.01 * scale, 0.001 * scale),
        adam: im360::geometry::adam::AdamOptions { lr: a.lr, ..Default::default() },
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
    while trainer.step < a.iterations {
        last = trainer.step(&ctx, &field, &data)?;
        bar.set_position(trainer.step as u64);
        bar.set_message(format!("L1 {:.4} eikonal {:.4} depth {:.3}", last.color_l1, last.eikonal, last.depth_l1));
        if trainer.step % a.checkpoint_every.max(1) == 0 || trainer.step == a.iterations {
            write_atomic(&ckpt, &trainer.checkpoint(&ctx, &field)?)?;
        }
    }
    bar.finish_and_clear();
    let train_s = started.elapsed().as_secs_f64();
    let mesh = extract(&ctx, &field, bounds, a.voxel, a.min_component)?;
    let path = dir.join("mesh.ply");
    ply::write(&path, &mesh)?;
    let t = mesh::topology(&mesh);
    let report = serde_json::json!({
        "poses": if a.gt { "gt" } else { "sfm" },
        "rays": data.origins.len(),
        "iterations": trainer.step,
        "final_color_l1": last.color_l1,
        "final_eikonal": last.eikonal,
        "final_depth_l1": last.depth_l1,
        "depth_priors": a.depth_priors.as_ref().map(|p| p.display().to_string()),
        "vertices": mesh.vertices.len(),
        "faces": mesh.faces.len(),
        "components": t.components,
        "boundary_edges": t.boundary_edges,
        "seconds": started.elapsed().as_secs_f64(),
        "training_seconds": train_s,
    });
    write_atomic(&dir.join("report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!(
        "{} vertices, {} faces ({} components) after {} steps (colour L1 {:.4}); {:.0} s -> {}",
        mesh.vertices.len(),
        mesh.faces.len(),
        t.components,
        trainer.step,
        last.color_l1,
        started.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(())
}

/// The SDF on a grid of `voxel` over the bounds, then marching cubes.
fn extract(ctx: &GpuContext, field: &Field, b: Bounds, voxel: f32, min_faces: usize) -> Result<ply::Mesh> {
    if voxel.is_nan() || voxel <= 0.0 {
        bail!("--voxel must be positive, got {voxel}");
    }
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
    let m = marching_cubes::gpu(ctx, &grid, &McOptions::default())?;
    Ok(mesh::remove_small_components(&m, min_faces))
}
